"""Symbolic model: parsing, safety, Jacobians, sparsity, vectorized f."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from hierlt.dynamics import Dynamics
from hierlt.errors import HierltError, InputError, ProblemFileError

STATES, INPUTS, DISTS = ["x", "y", "theta"], ["v", "omega"], ["d1", "d2", "d3"]
UNICYCLE = {"x": "v*cos(theta) + d1", "y": "v*sin(theta) + d2", "theta": "omega + d3"}


@pytest.fixture(scope="module")
def unicycle() -> Dynamics:
    return Dynamics.from_expressions(STATES, INPUTS, DISTS, UNICYCLE)


def test_attributes(unicycle):
    assert (unicycle.n, unicycle.p, unicycle.q) == (3, 2, 3)
    assert unicycle.state_names == ("x", "y", "theta")
    assert unicycle.input_names == ("v", "omega")
    assert unicycle.disturbance_names == ("d1", "d2", "d3")
    th, v = sp.Symbol("theta", real=True), sp.Symbol("v", real=True)
    assert sp.simplify(unicycle.exprs[0] - (v * sp.cos(th) + sp.Symbol("d1", real=True))) == 0


def test_jacobians_and_sparsity(unicycle):
    th, v = sp.Symbol("theta", real=True), sp.Symbol("v", real=True)
    assert unicycle.jac_z == sp.Matrix([[0, 0, -v * sp.sin(th)], [0, 0, v * sp.cos(th)], [0, 0, 0]])
    assert unicycle.jac_d == sp.eye(3)
    want = np.array(
        [[0, 0, 1, 1, 0, 0], [0, 0, 1, 0, 1, 0], [0, 0, 0, 0, 0, 1]], dtype=bool
    )
    np.testing.assert_array_equal(unicycle.sparsity(), want)
    assert unicycle.sparsity().dtype == bool


def test_f_is_vectorized(unicycle):
    rng = np.random.default_rng(0)
    N = 50
    z, u, d = rng.normal(size=(N, 3)), rng.normal(size=(N, 2)), rng.normal(size=(N, 3))
    out = unicycle.f(z, u, d)
    assert out.shape == (N, 3)
    want = np.stack(
        [u[:, 0] * np.cos(z[:, 2]) + d[:, 0], u[:, 0] * np.sin(z[:, 2]) + d[:, 1], u[:, 1] + d[:, 2]], axis=1
    )
    np.testing.assert_allclose(out, want, rtol=1e-15, atol=0)


@pytest.mark.parametrize("expr", ["1.5", "pi", "d", "u + d", "2*E"], ids=str)
def test_constant_and_partial_expressions_broadcast(expr):
    dyn = Dynamics.from_expressions(["x", "y"], ["u"], ["d"], {"x": expr, "y": "-y"})
    N = 7
    out = dyn.f(np.ones((N, 2)), np.full((N, 1), 2.0), np.full((N, 1), 3.0))
    assert out.shape == (N, 2)
    assert np.all(out[:, 0] == out[0, 0])
    np.testing.assert_array_equal(out[:, 1], -1.0)


def test_empty_batch(unicycle):
    assert unicycle.f(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 3))).shape == (0, 3)


def test_no_inputs_no_disturbances():
    dyn = Dynamics.from_expressions(["x"], [], [], {"x": "-x**3 + x"})
    assert (dyn.p, dyn.q) == (0, 0)
    assert dyn.sparsity().shape == (1, 1)
    np.testing.assert_allclose(dyn.f(np.array([[2.0]]), np.zeros((1, 0)), np.zeros((1, 0))), [[-6.0]])


def test_caret_is_power_and_numbers_are_accepted():
    dyn = Dynamics.from_expressions(["x"], [], [], {"x": "x^2 + 1e-3"})
    assert dyn.exprs[0] == sp.Symbol("x", real=True) ** 2 + sp.Float("1e-3")
    dyn = Dynamics.from_expressions(["x"], [], [], {"x": 2})
    assert dyn.exprs[0] == 2


def test_unknown_symbol_is_named():
    with pytest.raises(ProblemFileError, match="unknown symbol 'z'") as info:
        Dynamics.from_expressions(STATES, INPUTS, DISTS, {**UNICYCLE, "x": "v*cos(z)"})
    assert info.value.field == "dynamics.x"


def test_field_prefix():
    with pytest.raises(ProblemFileError) as info:
        Dynamics.from_expressions(["x"], [], [], {"x": "q"}, field="model.f")
    assert info.value.field == "model.f.x"


@pytest.mark.parametrize(
    "expr",
    ["abs(x)", "Abs(x)", "sign(x)", "floor(x)", "ceiling(x)", "Min(x, 1)", "Max(x, 1)",
     "Piecewise((x, x > 0), (0, True))", "Heaviside(x)", "Mod(x, 2)", "x % 2", "sqrt(x**2)"],
)
def test_non_c1_functions_are_rejected_with_reason(expr):
    with pytest.raises(ProblemFileError, match="not continuously differentiable|unexpected"):
        Dynamics.from_expressions(["x"], [], [], {"x": expr})


@pytest.mark.parametrize(
    "expr",
    ["__import__('os').system('true')", "x.__class__", "(lambda: 1)()", "'a'", "[x][0]",
     "x if x else 1", "exec('1')", "x; y", "x = 1", "1j * x", "x > 0", "sin(x"],
)
def test_no_code_runs_and_bad_syntax_is_reported(expr):
    with pytest.raises(ProblemFileError):
        Dynamics.from_expressions(["x"], [], [], {"x": expr})


@pytest.mark.parametrize(
    ("states", "exprs", "match"),
    [
        (["x", "y"], {"x": "y"}, "no expression for state"),
        (["x"], {"x": "x", "y": "1"}, "undeclared state"),
        (["x", "x"], {"x": "x"}, "declared twice"),
        (["sin"], {"sin": "1"}, "clashes"),
        (["pi"], {"pi": "1"}, "clashes"),
        (["Integer"], {"Integer": "2"}, "clashes"),
        (["1x"], {"1x": "1"}, "invalid variable name"),
        (["x"], {"x": ""}, "empty"),
        (["x"], {"x": "1/0"}, "not finite and real"),
        (["x"], {"x": "sec(x)"}, "unknown symbol 'sec'"),
    ],
)
def test_bad_declarations(states, exprs, match):
    with pytest.raises(ProblemFileError, match=match):
        Dynamics.from_expressions(states, [], [], exprs)


def test_shape_errors(unicycle):
    """Bad shapes raise InputError (exit 2), which callers may still catch as ValueError."""
    with pytest.raises(InputError, match="shape") as info:
        unicycle.f(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 3)))
    assert isinstance(info.value, ValueError) and isinstance(info.value, HierltError)
    with pytest.raises(InputError, match="batch"):
        unicycle.f(np.zeros((2, 3)), np.zeros((3, 2)), np.zeros((2, 3)))
