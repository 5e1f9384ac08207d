"""The compiled reach engine against the numpy reference, thread independence, the kernel's
statuses and the generated source.

The two engines run the same steps in the same order; they differ in the outward rounding
(1-2 ulp per operation instead of one ``np.nextafter`` step) and in the libm/SIMD versions
of the transcendental functions (a few ulp). So every bound agrees to ``1e-12 (1 + |bound|)``
(measured: at most 3e-15 relative on the office unicycle); the test also allows the two
paddings of the integration error, ``2 (rtol width + 2 atol)``, in case a tolerance decision
falls differently at the last ulp.
"""

from __future__ import annotations

from pathlib import Path

import numba
import numpy as np
import pytest

from hierlt.dynamics import Dynamics
from hierlt.errors import DomainError, InputError
from hierlt.problem import load_problem
from hierlt.reach import ReachConfig, ReachSystem
from hierlt.reach.kernel import kernel_source
from hierlt.reach.reference import ReferenceReachSystem
from hierlt.refinement import make_reach

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"
ROOT_PROBLEMS = ("office", "campus", "drone3d", "toy2d")

A_LIN = np.array([[-0.3, 1.0, 0.2], [-1.0, -0.3, 0.5], [0.4, -0.6, -0.5]])
B_LIN = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, -0.5]])

#: name -> (states, inputs, disturbances, exprs, d_lo, d_hi, z_lo, z_hi, tau, centres, log10 widths, u range)
SYSTEMS = {
    "unicycle": (
        ["x", "y", "theta"], ["v", "omega"], ["d1", "d2", "d3"],
        {"x": "v*cos(theta) + d1", "y": "v*sin(theta) + d2", "theta": "omega + d3"},
        [-0.05, -0.05, -0.03], [0.05, 0.05, 0.03], [0.0, 0.0, -np.pi], [33.0, 20.0, np.pi],
        4.0, (-3.0, 30.0), (-1.4, 0.2), (-0.5, 0.5),
    ),
    "pendulum": (
        ["th", "om"], ["u"], ["d"], {"th": "om", "om": "-sin(th) - 0.2*om + u + 0.5*d + 0.3*d**2"},
        [-1.0], [1.0], [-4.0, -4.0], [4.0, 4.0], 1.0, (-3.0, 3.0), (-3.0, -0.3), (-1.0, 1.0),
    ),
    "linear": (  # the soundness suite's, with the same text (so the same kernel)
        ["x1", "x2", "x3"], ["u"], ["p", "q"],
        {f"x{i + 1}": " + ".join([f"({A_LIN[i, j]})*x{j + 1}" for j in range(3)]
                                 + [f"({B_LIN[i, 0]})*p", f"({B_LIN[i, 1]})*q", f"({0.3 * (i + 1)})*u"])
         for i in range(3)},
        [-0.1, -0.2], [0.1, 0.1], [-5.0] * 3, [5.0] * 3, 1.5, (-2.0, 2.0), (-3.0, 0.0), (-1.0, 1.0),
    ),
    "gain": (
        ["x", "y"], ["u1", "u2"], ["d1", "d2"],
        {"x": "(1 + 0.5*sin(y))*u1 + d1", "y": "u2 + 0.3*cos(x) - 0.1*y + d2"},
        [-0.1, -0.1], [0.1, 0.1], [-10.0] * 2, [10.0] * 2, 2.0, (-4.0, 4.0), (-3.0, 0.0), (-1.0, 1.0),
    ),
}


def build(name: str, **cfg) -> tuple[ReachSystem, ReferenceReachSystem]:
    states, inputs, dists, exprs, dlo, dhi, zlo, zhi, tau, *_ = SYSTEMS[name]
    dyn = Dynamics.from_expressions(states, inputs, dists, exprs)
    config = ReachConfig(tau=tau, **cfg)
    args = (dyn, np.array(dlo), np.array(dhi), np.array(zlo), np.array(zhi), config)
    return ReachSystem(*args), ReferenceReachSystem(*args)


def boxes(name: str, N: int, seed: int):
    states, inputs, *_, centre, width, urange = SYSTEMS[name]
    rng = np.random.default_rng(seed)
    lo = rng.uniform(*centre, (N, len(states)))
    hi = lo + 10 ** rng.uniform(*width, (N, len(states)))
    return lo, hi, rng.uniform(*urange, (N, len(inputs)))


def assert_close(got, want, cfg: ReachConfig) -> None:
    """Reach boxes within the two paddings, tubes to rounding, finite where the reference is."""
    rlo, rhi, tlo, thi = want
    np.testing.assert_array_equal(np.isfinite(got[0]), np.isfinite(rlo))
    fin = np.isfinite(rlo) & np.isfinite(rhi)
    width = np.where(fin, rhi - rlo, 0.0)
    for g, w in ((got[0], rlo), (got[1], rhi)):
        tol = 2 * (cfg.rtol * width + 2 * cfg.atol) + 1e-12 * (1 + np.abs(np.where(fin, w, 0.0)))
        assert np.all(np.abs(np.where(fin, g - w, 0.0)) <= tol), np.max(np.abs(np.where(fin, g - w, 0)) - tol)
    for g, w in ((got[2], tlo), (got[3], thi)):
        ok = np.isfinite(w)
        np.testing.assert_array_equal(np.isfinite(g), ok)
        np.testing.assert_allclose(g[ok], w[ok], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("substeps", [1, 2])
@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_compiled_matches_the_reference(name, substeps):
    rs, ref = build(name, substeps=substeps, global_bounds=name == "linear")
    lo, hi, u = boxes(name, 300, 11)
    assert_close(rs.reach_with_tube(lo, hi, u), ref.reach_with_tube(lo, hi, u), rs.config)


@pytest.mark.parametrize("problem", ROOT_PROBLEMS)
def test_compiled_matches_the_reference_on_the_problems(problem):
    prob = load_problem(PROBLEMS / f"{problem}.yaml")
    rs = make_reach(prob)
    ref = ReferenceReachSystem(rs.dynamics, rs.d_lower, rs.d_upper, rs.z_lower, rs.z_upper, rs.config)
    rng = np.random.default_rng(3)
    N, span = 200, prob.state_upper - prob.state_lower
    lo = rng.uniform(prob.state_lower, prob.state_upper - span / 8, (N, rs.n))
    hi = lo + span / 2.0 ** rng.integers(4, 10, (N, rs.n))
    u = prob.input_values[rng.integers(0, len(prob.input_values), N)]
    assert_close(rs.reach_with_tube(lo, hi, u), ref.reach_with_tube(lo, hi, u), rs.config)


def test_results_do_not_depend_on_the_number_of_threads():
    rs, _ = build("unicycle")
    lo, hi, u = boxes("unicycle", 1000, 5)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = rs.reach_with_tube(lo, hi, u)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        two = rs.reach_with_tube(lo, hi, u)
    finally:
        numba.set_num_threads(before)
    for a, b in zip(one, two, strict=True):
        np.testing.assert_array_equal(a, b)
    # and a box's result does not depend on its neighbours in the batch
    part = rs.reach_with_tube(lo[7:9], hi[7:9], u[7:9])
    for a, b in zip(one, part, strict=True):
        np.testing.assert_array_equal(a[7:9], b)


def test_halving_and_no_enclosure_match_the_reference():
    """x' = -20 x + d needs halved steps; sqrt(x) at 0 has no enclosure ([-inf, inf])."""
    for expr, lo, hi in (("-20*x + d", [[1.0], [-3.0]], [[2.0], [0.5]]),
                         ("sqrt(x) + d", [[0.0], [1.0]], [[1.0], [2.0]])):
        dyn = Dynamics.from_expressions(["x"], [], ["d"], {"x": expr})
        args = (dyn, np.array([0.0]), np.array([0.1]), np.array([-5.0]), np.array([5.0]),
                ReachConfig(tau=1.0))
        rs, ref = ReachSystem(*args), ReferenceReachSystem(*args)
        lo, hi, u = np.array(lo), np.array(hi), np.zeros((2, 0))
        assert_close(rs.reach_with_tube(lo, hi, u), ref.reach_with_tube(lo, hi, u), rs.config)


def test_domain_error_names_the_expression_and_the_box():
    dyn = Dynamics.from_expressions(["x"], [], ["d"], {"x": "log(x) + d"})
    rs = ReachSystem(dyn, np.array([0.0]), np.array([0.1]), np.array([0.0]), np.array([9.0]),
                     ReachConfig(tau=1.0))
    with pytest.raises(DomainError, match=r"f_x = d \+ log\(x\).*x in \[-1, 1\].*box 1 of the batch"):
        rs.reach(np.array([[1.0], [-1.0]]), np.array([[2.0], [1.0]]), np.zeros((2, 0)))
    lo, hi = rs.reach(np.array([[1.0]]), np.array([[2.0]]), np.zeros((1, 0)))
    assert np.isfinite(lo).all() and lo[0, 0] < 1.0 + np.log(2.0) < hi[0, 0] + 1.0


@pytest.mark.parametrize(
    ("lo", "hi", "u", "match"),
    [([[np.nan, 0, 0]], [[1, 1, 1]], [[0, 0]], "NaN"),
     ([[0, 0, 0]], [[1, np.nan, 1]], [[0, 0]], "NaN"),
     ([[0, 2, 0]], [[1, 1, 1]], [[0, 0]], "inverted"),
     ([[0, 0, 0]], [[1, 1, 1]], [[np.inf, 0]], "inputs must be finite"),
     ([[0, 0, 0]], [[1, 1, 1]], [[np.nan, 0]], "inputs must be finite")],
    ids=["nan-lower", "nan-upper", "inverted", "inf-input", "nan-input"],
)
def test_bad_batches_raise_input_errors(lo, hi, u, match):
    rs, ref = build("unicycle")
    for engine in (rs, ref):
        with pytest.raises(InputError, match=match):
            engine.reach(np.array(lo, float), np.array(hi, float), np.array(u, float))


def test_generated_source_is_stable_and_keyed_by_the_model():
    a = Dynamics.from_expressions(["x"], ["u"], ["d"], {"x": "-x + u + d"})
    b = Dynamics.from_expressions(["x"], ["u"], ["d"], {"x": "-x + u + 2*d"})
    assert kernel_source(a) == kernel_source(a)
    assert kernel_source(a) != kernel_source(b)
    assert "iv.scale(2.0" in kernel_source(b)


def test_kernel_constants_are_the_references():
    from hierlt.reach import _driver, reference

    for name in ("PICARD_ITERS", "PICARD_INFLATE", "JAC_INFLATE_REL", "JAC_INFLATE_ABS",
                 "VALIDITY_ROUNDS", "VALIDITY_MARGIN", "ROUND_REL"):
        assert getattr(_driver, name) == getattr(reference, f"_{name}"), name
    np.testing.assert_array_equal(_driver.DP_B, reference._DP_B)
