"""The compiled reach engine against the numpy reference (``ReachConfig(compiled=False)``).

The compiled engine repeats the reference's floating-point operations box by box, so
where numba's libm and numpy agree (``sin``, ``cos`` and arithmetic on this machine) the
answers are the same to the last bit; elsewhere they differ by the last ulp of a libm
function. Every other reach test (soundness against sampled trajectories, the paper's
closed form, the certificate) runs on the compiled engine, the default.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numba
import numpy as np
import pytest
import sympy as sp
from helpers import office_boxes

from hierlt.dynamics import Dynamics, intervals, trig
from hierlt.errors import DomainError
from hierlt.reach import ReachConfig, ReachSystem, _tapes
from hierlt.reach import kernel as K

D3 = (np.array([-0.05, -0.05, -0.03]), np.array([0.05, 0.05, 0.03]))
Z3 = (np.array([0.0, 0.0, -np.pi]), np.array([33.0, 20.0, np.pi]))

#: numpy's sin and cos are numba's (libm's) on this machine, so the answers must be equal
_PROBE = np.random.default_rng(5).uniform(-30, 30, 10_000)
SAME_TRIG = bool(np.array_equal(np.sin(_PROBE), [math.sin(x) for x in _PROBE])
                 and np.array_equal(np.cos(_PROBE), [math.cos(x) for x in _PROBE]))


def unicycle() -> Dynamics:
    return Dynamics.from_expressions(
        ["x", "y", "theta"], ["v", "omega"], ["d1", "d2", "d3"],
        {"x": "v*cos(theta) + d1", "y": "v*sin(theta) + d2", "theta": "omega + d3"})


def pair(dyn: Dynamics, d, z, **cfg) -> tuple[ReachSystem, ReachSystem]:
    """The compiled and the reference engine of one system."""
    return tuple(ReachSystem(dyn, *d, *z, ReachConfig(compiled=c, **cfg))  # type: ignore[return-value]
                 for c in (True, False))


def answers(rs: ReachSystem, lo, hi, u) -> np.ndarray:
    return np.stack(rs.reach_with_tube(lo, hi, u))


def assert_same(got: np.ndarray, want: np.ndarray, exact: bool) -> None:
    if exact:
        np.testing.assert_array_equal(got, want)
    else:
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


#: every operation and function of the interval arithmetic, in a 2-state system
ZOO = {
    "x": "-x + 0.5*tanh(y) + atan(x)/3 + u + d + sqrt(x**2 + 1) - 1 + (x**2 + 2)**(1/3)",
    "y": "-2*y + 0.1*exp(-x**2) + log(2 + y**2)/4 - x**3/9 + 1/(3 + cosh(x)) + sinh(y)/8"
         " + asinh(x)/5 + atanh(y/9)/7 + asin(x/9)/6 + acos(y/9)/6 + acosh(2 + x**2)/9"
         " + tan(x/9)/5 + u*sin(y) - cos(x)/7 + x**u/9",
}


def zoo_boxes(N: int, seed: int):
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.001, 0.3, (N, 2))
    lo = rng.uniform(0.2, 1.5, (N, 2))
    return lo, lo + w, rng.choice([0.5, 1.0, 2.0], (N, 1))


@pytest.fixture(scope="module")
def office():
    return pair(unicycle(), D3, Z3, tau=4.0)


def test_the_office_unicycle_gives_the_references_boxes(office):
    compiled, reference = office
    assert compiled._compiled() is not None and reference._compiled() is None
    lo, hi, u = office_boxes(40, 3)
    w = hi - lo  # and boxes four times larger than a cell, which need halved steps
    hi[:25] = lo[:25] + 4 * w[:25] + np.array([0, 0, 2.0])
    assert_same(answers(compiled, lo, hi, u), answers(reference, lo, hi, u), SAME_TRIG)


def test_headings_beyond_the_polynomials_range_give_the_references_boxes(office):
    """theta near 6e5, beyond TRIG_MAX (2**19): the point tape's sine and cosine fall back
    to libm's there, in the kernel as in the numpy reference."""
    compiled, reference = office
    lo, hi, u = office_boxes(30, 5)
    lo[:, 2] += 6e5
    hi[:, 2] += 6e5
    assert_same(answers(compiled, lo, hi, u), answers(reference, lo, hi, u), SAME_TRIG)


def test_every_function_of_the_interval_arithmetic():
    dyn = Dynamics.from_expressions(["x", "y"], ["u"], ["d"], ZOO)
    compiled, reference = pair(dyn, (np.array([-0.05]), np.array([0.05])),
                               (np.array([-5.0, -5.0]), np.array([5.0, 5.0])), tau=0.5)
    assert compiled._compiled() is not None
    lo, hi, u = zoo_boxes(300, 1)
    got, want = answers(compiled, lo, hi, u), answers(reference, lo, hi, u)
    assert np.isfinite(want).all()
    assert_same(got, want, exact=False)


@pytest.mark.parametrize("cfg", [
    {"substeps": 3}, {"global_bounds": True}, {"max_splits": 0}, {"max_splits": 2},
    {"rtol": 1e-9, "max_steps": 8}, {"steps": 2}])
def test_the_options_of_the_engine(cfg):
    compiled, reference = pair(unicycle(), D3, Z3, tau=4.0, **cfg)
    lo, hi, u = office_boxes(8, 11)
    hi[::3] += np.array([1.0, 1.0, 1.5])  # some need halved steps, some get no answer
    assert_same(answers(compiled, lo, hi, u), answers(reference, lo, hi, u), SAME_TRIG)


def test_stiff_and_input_free_systems():
    for exprs, inputs, dist, exact in (({"x": "-20*x + d"}, [], ["d"], True),
                                       ({"x": "-x", "y": "-2*y + x"}, [], [], True),
                                       ({"x": "x - x**3 + u"}, ["u"], [], False)):  # numpy's pow
        dyn = Dynamics.from_expressions(list(exprs), inputs, dist, exprs)
        n, q = dyn.n, dyn.q
        compiled, reference = pair(dyn, (np.full(q, -0.1), np.full(q, 0.1)),
                                   (np.full(n, -3.0), np.full(n, 3.0)), tau=1.0)
        rng = np.random.default_rng(2)
        lo = rng.uniform(-1, 1, (50, n))
        hi = lo + rng.uniform(0, 0.5, (50, n))
        u = rng.uniform(-1, 1, (50, dyn.p))
        assert_same(answers(compiled, lo, hi, u), answers(reference, lo, hi, u), exact)


def test_infinite_boxes_and_a_jacobian_unbounded_on_one_box():
    dyn = Dynamics.from_expressions(["x"], [], ["d"], {"x": "sqrt(x) + d"})
    compiled, reference = pair(dyn, (np.array([-0.1]), np.array([0.1])),
                               (np.array([0.0]), np.array([9.0])), tau=0.5)
    lo = np.array([[0.0], [1.0], [-np.inf], [2.0]])
    hi = np.array([[1.0], [2.0], [1.0], [np.inf]])
    u = np.zeros((4, 0))
    got, want = answers(compiled, lo, hi, u), answers(reference, lo, hi, u)
    np.testing.assert_array_equal(got, want)
    assert np.isinf(got[:2, [0, 2, 3]]).all() and np.isfinite(got[:, 1]).all()


def test_a_box_whose_jacobian_has_no_bound_is_given_up_without_a_halving(monkeypatch):
    """Halving the step cannot bound d sqrt(y) / dy at y = 0, an off-diagonal entry of the
    Jacobian: the reference gives such a box [-inf, inf] after its one step (each halving
    would cost two more), and the kernel gives the reference's answers, beside a box that
    is halved."""
    from hierlt.reach import engine

    dyn = Dynamics.from_expressions(["x", "y"], [], ["d"], {"x": "sqrt(y) + d", "y": "-y"})
    compiled, reference = pair(dyn, (np.array([-0.1]), np.array([0.1])),
                               (np.array([-9.0, 0.0]), np.array([9.0, 9.0])), tau=0.5)
    lo, hi = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[1.0, 2.0], [1.0, 1.0]])
    u = np.zeros((2, 0))
    steps = []
    advance = engine.ReachSystem._advance
    monkeypatch.setattr(engine.ReachSystem, "_advance",
                        lambda self, *a: steps.append(a[-1]) or advance(self, *a))
    want = answers(reference, lo[1:], hi[1:], u[1:])
    assert np.isinf(want[:2]).all() and steps == [0]  # one step, no halving
    want = answers(reference, lo, hi, u)
    assert np.isfinite(want[:2, 0]).all() and np.isinf(want[:2, 1]).all()
    np.testing.assert_array_equal(answers(compiled, lo, hi, u), want)


def test_leaving_the_domain_of_f_raises_the_references_error():
    dyn = Dynamics.from_expressions(["x"], [], ["d"], {"x": "log(x) + d"})
    compiled, _ = pair(dyn, (np.array([-0.1]), np.array([0.1])),
                       (np.array([0.0]), np.array([9.0])), tau=0.5)
    lo, hi = np.array([[1.0], [0.0]]), np.array([[2.0], [1.0]])
    with pytest.raises(DomainError, match="log"):
        compiled.reach(lo, hi, np.zeros((2, 0)))
    out, status = compiled._compiled().run(lo, hi, np.zeros((2, 0)))
    assert status.tolist() == [0, 1]  # the second box goes to the reference, which raises


def test_a_box_does_not_depend_on_its_batch_block_or_thread(office):
    compiled, _ = office
    lo, hi, u = office_boxes(50, 4)  # 1,250 boxes: threads and several blocks
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = answers(compiled, lo, hi, u)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        two = answers(compiled, lo, hi, u)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(one, two)
    idx = np.random.default_rng(0).permutation(len(lo))[:97]
    np.testing.assert_array_equal(answers(compiled, lo[idx], hi[idx], u[idx]), one[:, idx])
    np.testing.assert_array_equal(answers(compiled, lo[idx[:1]], hi[idx[:1]], u[idx[:1]]),
                                  one[:, idx[:1]])


def test_a_model_without_point_code_runs_on_the_reference():
    dyn = unicycle()
    odd = Dynamics(dyn.state_names, dyn.input_names, dyn.disturbance_names, dyn.exprs, dyn.functions)
    odd.__dict__["point_functions"] = tuple((lambda *a, f=f: f(*a)) for f in dyn.point_functions)
    compiled = ReachSystem(odd, *D3, *Z3, ReachConfig(tau=4.0))
    assert compiled._compiled() is None
    with pytest.raises(K.Unsupported, match="not one return statement"):
        K.point_tape(odd.point_functions, 8)
    lo, hi, u = office_boxes(2, 0)
    np.testing.assert_array_equal(answers(compiled, lo, hi, u),
                                  answers(pair(dyn, D3, Z3, tau=4.0)[1], lo, hi, u))


def test_the_point_tape_is_numpys_code():
    dyn = Dynamics.from_expressions(["x", "y"], ["u"], ["d"], ZOO)
    code, par, start, stop, out = K.point_tape(dyn.point_functions, 4)
    mod = K._module()
    rng = np.random.default_rng(8)
    B = 50
    v = np.zeros((4 + len(code), B))
    v[:2] = rng.uniform(0.2, 1.5, (2, B))
    v[2], v[3] = rng.choice([0.5, 2.0], B), rng.uniform(-0.05, 0.05, B)
    for i, fn in enumerate(dyn.point_functions):
        mod._point(code, par, start[i], stop[i], 4, v, B)
        np.testing.assert_allclose(v[out[i]], fn(*v[:4]), rtol=1e-14)
    arith = Dynamics.from_expressions(["x"], ["u"], [], {"x": "(x - u)/(1 + x**2) - x**(-1) + 2.5"})
    code, par, start, stop, out = K.point_tape(arith.functions, 2)
    v = np.zeros((2 + len(code), B))
    v[:2] = rng.uniform(0.5, 2.0, (2, B))
    mod._point(code, par, start[0], stop[0], 2, v, B)
    np.testing.assert_array_equal(v[out[0]], arith.functions[0](*v[:2]))


def test_the_function_numbers_agree_with_the_interval_arithmetic():
    for f, name in intervals.FUNCTION_NAMES.items():
        numpy_fn = getattr(trig if name in ("sin", "cos") else np,
                           {"atan": "arctan", "asin": "arcsin", "acos": "arccos", "asinh": "arcsinh",
                            "acosh": "arccosh", "atanh": "arctanh"}.get(name, name))
        assert K._FUNCS[numpy_fn] == intervals._FUNC_IDS[f]
        assert getattr(_tapes, f"F_{name.upper()}") == intervals._FUNC_IDS[f]  # the kernel's
    x = sp.Symbol("x")
    code, _, _ = intervals.compile_interval(sp.cos(x) + sp.exp(x), [x]).tape()
    assert [c[3] for c in code if c[0] == intervals.OP_FUNC] == [
        intervals._FUNC_IDS[sp.cos], intervals._FUNC_IDS[sp.exp]]


def test_a_changed_constant_is_a_new_kernel_file(monkeypatch):
    """numba's cache does not see a changed import: the loaded names are keyed by the values."""
    first = K._sources()
    monkeypatch.setattr(intervals, "_REL", intervals._REL * 2)
    assert K._sources()[0] != first[0]
    assert first[1].count(K._TAPES_IMPORT) == 1


def test_the_cache_test_looks_for_numbas_index_of_the_kernel(tmp_path):
    K.warm()
    assert K.is_cached()
    fake = SimpleNamespace(__file__=str(tmp_path / "m.py"), __name__="hierltl_kernel_reach_x")
    assert not K._has_cache(fake)
    (tmp_path / "__pycache__").mkdir()
    (tmp_path / "__pycache__" / "hierltl_kernel_reach_x.reach_rows-479.py311.nbi").write_text("")
    assert K._has_cache(fake)


def test_the_field_fills_exactly_the_variables_each_function_reads():
    dyn = Dynamics.from_expressions(["x", "y", "z"], ["u"], ["d1", "d2"],
                                    {"x": "x*y + d2", "y": "1.5", "z": "z"})
    zread, zptr, dread, dptr = K._reads(K.point_tape(dyn.point_functions, 6), 3, 1, 2)
    assert [zread[zptr[i]:zptr[i + 1]].tolist() for i in range(3)] == [[0, 1], [], [2]]
    assert [dread[dptr[i]:dptr[i + 1]].tolist() for i in range(3)] == [[1], [], []]
    # the boxes are the reference's (a state or disturbance left unfilled would differ)
    lo, hi, u = np.array([[0.1, -0.2, 0.3]]), np.array([[0.2, 0.1, 0.4]]), np.array([[0.5]])
    compiled, reference = pair(dyn, (np.array([-0.1, -0.2]), np.array([0.1, 0.3])),
                               (-np.ones(3), np.ones(3)), tau=0.5)
    np.testing.assert_array_equal(answers(compiled, lo, hi, u), answers(reference, lo, hi, u))
