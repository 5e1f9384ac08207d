"""Theorem 1 engine: the paper's unicycle equations, exactness on monotone and
linear systems, tightness against the paper's analytic method, edge cases."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from helpers import office_boxes
from scipy.integrate import quad_vec, solve_ivp
from scipy.linalg import expm

from hierlt.dynamics import Dynamics
from hierlt.errors import DomainError, InputError
from hierlt.reach import ReachConfig, ReachSystem
from hierlt.reach.engine import _cases

TAU = 4.0
D_LO, D_HI = np.array([-0.05, -0.05, -0.03]), np.array([0.05, 0.05, 0.03])
Z_LO, Z_HI = np.array([0.0, 0.0, -np.pi]), np.array([33.0, 20.0, np.pi])


@pytest.fixture(scope="module")
def unicycle() -> Dynamics:
    return Dynamics.from_expressions(
        ["x", "y", "theta"], ["v", "omega"], ["d1", "d2", "d3"],
        {"x": "v*cos(theta) + d1", "y": "v*sin(theta) + d2", "theta": "omega + d3"},
    )


# ------------------------------------------------ the paper's analytic method
def _paper_extrema(th_lo, th_hi):
    """Equation (max sin): extrema of cos and sin on [th_lo, th_hi] (within (-3pi, 3pi))."""
    def hits(points):
        return np.any([(th_lo <= p) & (p <= th_hi) for p in points], axis=0)

    pi = np.pi
    c_lo, c_hi, s_lo, s_hi = np.cos(th_lo), np.cos(th_hi), np.sin(th_lo), np.sin(th_hi)
    cmin = np.where(hits([-pi, pi]), -1.0, np.minimum(c_lo, c_hi))
    cmax = np.where(hits([-2 * pi, 0.0, 2 * pi]), 1.0, np.maximum(c_lo, c_hi))
    smin = np.where(hits([-5 * pi / 2, -pi / 2, 3 * pi / 2]), -1.0, np.minimum(s_lo, s_hi))
    smax = np.where(hits([-3 * pi / 2, pi / 2, 5 * pi / 2]), 1.0, np.maximum(s_lo, s_hi))
    return cmin, cmax, smin, smax


def paper_orientation(lo, hi, u, tau=TAU):
    """Equation (simu orientation)."""
    om = u[:, 1]
    return lo[:, 2] + np.minimum(0.0, tau * (om + D_LO[2])), hi[:, 2] + np.maximum(0.0, tau * (om + D_HI[2]))


def paper_bounds(lo, hi, u, tau=TAU, global_bounds=False):
    """Equation (simu bounds): [a13, b13], [a23, b23]."""
    v = u[:, 0]
    if global_bounds:
        return -np.abs(v), np.abs(v), -np.abs(v), np.abs(v)
    cmin, cmax, smin, smax = _paper_extrema(*paper_orientation(lo, hi, u, tau))
    pos = v >= 0
    a13 = np.where(pos, -v * smax, -v * smin)
    b13 = np.where(pos, -v * smin, -v * smax)
    a23 = np.where(pos, v * cmin, v * cmax)
    b23 = np.where(pos, v * cmax, v * cmin)
    return a13, b13, a23, b23


def paper_reach(lo, hi, u, tau=TAU, global_bounds=False):
    """Theorem 1 for the unicycle with the paper's g (simu decomposition), in closed form."""
    v, om = u[:, 0], u[:, 1]
    a13, b13, a23, b23 = paper_bounds(lo, hi, u, tau, global_bounds)

    def case(a, b):  # (C1)-(C4) in the paper's order
        c1, c4 = a >= 0, b <= 0
        c2 = ~c1 & ~c4 & (np.abs(a) <= np.abs(b))
        c3 = ~c1 & ~c4 & ~c2
        return c1 | c2, np.where(c2, -a, np.where(c3, b, 0.0))

    own13, al13 = case(a13, b13)
    own23, al23 = case(a23, b23)
    c_lo, c_hi = om + D_LO[2], om + D_HI[2]  # theta_lo(t) = th0_lo + c_lo t, theta_hi likewise

    def integral(fn, th0, c):  # int_0^tau fn(th0 + c t) dt
        return tau * fn(th0 + c * tau / 2) * np.sinc(c * tau / (2 * np.pi))

    spread = (hi[:, 2] - lo[:, 2]) * tau + (D_HI[2] - D_LO[2]) * tau**2 / 2  # int theta_hi - theta_lo
    out_lo, out_hi = np.empty_like(lo), np.empty_like(hi)
    for i, (fn, own, al) in enumerate(((np.cos, own13, al13), (np.sin, own23, al23))):
        ilo = np.where(own, integral(fn, lo[:, 2], c_lo), integral(fn, hi[:, 2], c_hi))
        ihi = np.where(own, integral(fn, hi[:, 2], c_hi), integral(fn, lo[:, 2], c_lo))
        out_lo[:, i] = lo[:, i] + v * ilo + D_LO[i] * tau - al * spread
        out_hi[:, i] = hi[:, i] + v * ihi + D_HI[i] * tau + al * spread
    out_lo[:, 2], out_hi[:, 2] = lo[:, 2] + c_lo * tau, hi[:, 2] + c_hi * tau
    return out_lo, out_hi


def system(dyn, cfg, d_lo=D_LO, d_hi=D_HI, z_lo=Z_LO, z_hi=Z_HI) -> ReachSystem:
    return ReachSystem(dyn, d_lo, d_hi, z_lo, z_hi, cfg)


def tolerance(cfg: ReachConfig, width):
    """What the integration error control may add: rtol * width + atol (plus rounding)."""
    return cfg.rtol * np.abs(width) + 2 * cfg.atol


# ------------------------------------------------------------------- paper
def test_orientation_enclosure_is_the_papers(unicycle):
    lo, hi, u = office_boxes(8, 0)
    rs = system(unicycle, ReachConfig(tau=TAU, substeps=1))
    _, _, tlo, thi = rs.reach_with_tube(lo, hi, u)
    plo, phi = paper_orientation(lo, hi, u)
    assert np.all(tlo[:, 2] <= plo) and np.all(thi[:, 2] >= phi)  # outward rounding only
    np.testing.assert_allclose(tlo[:, 2], plo, rtol=0, atol=1e-13)
    np.testing.assert_allclose(thi[:, 2], phi, rtol=0, atol=1e-13)
    # x, y: X0 + [0, tau] (v [cos range] + D)
    cmin, cmax, smin, smax = _paper_extrema(plo, phi)
    v = u[:, 0]
    fx_lo = np.minimum(v * cmin, v * cmax) + D_LO[0]
    fx_hi = np.maximum(v * cmin, v * cmax) + D_HI[0]
    np.testing.assert_allclose(tlo[:, 0], lo[:, 0] + TAU * np.minimum(fx_lo, 0), atol=1e-9)
    np.testing.assert_allclose(thi[:, 0], hi[:, 0] + TAU * np.maximum(fx_hi, 0), atol=1e-9)


def test_jacobian_bounds_are_the_papers(unicycle):
    lo, hi, u = office_boxes(8, 1)
    rs = system(unicycle, ReachConfig(tau=TAU, substeps=1))
    th_lo, th_hi = paper_orientation(lo, hi, u)
    box_lo, box_hi = lo.copy(), hi.copy()
    box_lo[:, 2], box_hi[:, 2] = th_lo, th_hi
    a, b = rs.jacobian_bounds(box_lo, box_hi, u)
    assert a.shape == b.shape == (len(lo), 3, 6)
    a13, b13, a23, b23 = paper_bounds(lo, hi, u)
    for got, want in ((a[:, 0, 2], a13), (b[:, 0, 2], b13), (a[:, 1, 2], a23), (b[:, 1, 2], b23)):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)
    assert np.all(a[:, 0, 2] <= a13) and np.all(b[:, 0, 2] >= b13)
    # structural zeros are exactly zero, df_i/dd_i = 1 exactly
    zero = np.ones((3, 6), dtype=bool)
    zero[0, 2] = zero[1, 2] = zero[0, 3] = zero[1, 4] = zero[2, 5] = False
    assert np.all(a[:, zero] == 0) and np.all(b[:, zero] == 0)
    for i in range(3):
        assert np.all(a[:, i, 3 + i] == 1) and np.all(b[:, i, 3 + i] == 1)


@pytest.mark.parametrize("global_bounds", [False, True], ids=["local", "global"])
def test_matches_the_papers_analytic_method(unicycle, global_bounds):
    """substeps=1: the same box as the paper's closed form, never wider (up to integration tolerance)."""
    cfg = ReachConfig(tau=TAU, substeps=1, global_bounds=global_bounds)
    lo, hi, u = office_boxes(40, 2)
    rlo, rhi = system(unicycle, cfg).reach(lo, hi, u)
    plo, phi = paper_reach(lo, hi, u, global_bounds=global_bounds)
    tol = tolerance(cfg, phi - plo)
    assert np.all(rlo >= plo - tol) and np.all(rhi <= phi + tol)  # no wider
    assert np.all(rlo <= plo + tol) and np.all(rhi >= phi - tol)  # the same method
    assert np.all(rhi - rlo <= (phi - plo) * (1 + cfg.rtol) + 4 * cfg.atol)


def test_substeps_and_local_bounds_are_tighter(unicycle):
    lo, hi, u = office_boxes(20, 3)
    widths = {}
    for name, cfg in {
        "global": ReachConfig(tau=TAU, substeps=1, global_bounds=True),
        "k1": ReachConfig(tau=TAU, substeps=1),
        "k4": ReachConfig(tau=TAU, substeps=4),
    }.items():
        rlo, rhi = system(unicycle, cfg).reach(lo, hi, u)
        widths[name] = rhi - rlo
    # (not box by box: a narrower Jacobian interval may switch the case C2 <-> C3)
    mean = {k: w.mean(axis=0) for k, w in widths.items()}
    assert np.all(mean["k1"][:2] < 0.9 * mean["global"][:2])
    assert np.all(mean["k4"][:2] < 0.95 * mean["k1"][:2])
    # theta is exact up to the padding, at most rtol of the width per sub-step
    np.testing.assert_allclose(mean["k4"][2], mean["k1"][2], rtol=4 * ReachConfig(tau=TAU).rtol)


# ------------------------------------------------------------- exactness
def _flow(fun, z0, tau):
    return solve_ivp(fun, (0, tau), z0, method="DOP853", rtol=1e-12, atol=1e-13).y[:, -1]


def test_cooperative_system_is_exact():
    """Monotone system: the box is spanned by the successors of the two corners."""
    dyn = Dynamics.from_expressions(
        ["a", "b"], ["u"], ["p", "q"],
        {"a": "-a + 0.5*tanh(b) + u + p", "b": "0.4*a + 0.2*a**3 - 0.8*b + q + 0.2*q**3"},
    )
    d_lo, d_hi = np.array([-0.1, -0.2]), np.array([0.1, 0.3])
    cfg = ReachConfig(tau=1.5, substeps=1)
    rs = system(dyn, cfg, d_lo, d_hi, np.array([-5.0, -5.0]), np.array([5.0, 5.0]))
    lo, hi, u = np.array([[0.2, -0.4]]), np.array([[0.6, 0.1]]), np.array([[0.3]])
    rlo, rhi = rs.reach(lo, hi, u)

    def fun(dd):
        return lambda t, z: [-z[0] + 0.5 * np.tanh(z[1]) + 0.3 + dd[0],
                             0.4 * z[0] + 0.2 * z[0] ** 3 - 0.8 * z[1] + dd[1] + 0.2 * dd[1] ** 3]

    elo, ehi = _flow(fun(d_lo), lo[0], 1.5), _flow(fun(d_hi), hi[0], 1.5)
    tol = tolerance(cfg, ehi - elo)
    assert np.all(rlo[0] <= elo + 1e-12) and np.all(rhi[0] >= ehi - 1e-12)
    np.testing.assert_array_less(np.abs(rlo[0] - elo), tol)
    np.testing.assert_array_less(np.abs(rhi[0] - ehi), tol)


def test_scalar_system_uses_own_variable_on_the_diagonal():
    """df/dx changes sign on the box; with the own variable on the diagonal
    (our deviation) the result is the exact interval [phi(lo, d_lo), phi(hi, d_hi)]."""
    dyn = Dynamics.from_expressions(["x"], [], ["d"], {"x": "x - x**3 + d"})
    cfg = ReachConfig(tau=2.0, substeps=1)
    rs = system(dyn, cfg, np.array([-0.1]), np.array([0.2]), np.array([-3.0]), np.array([3.0]))
    rlo, rhi = rs.reach(np.array([[-0.5]]), np.array([[0.8]]), np.zeros((1, 0)))
    elo = _flow(lambda t, z: z - z**3 - 0.1, [-0.5], 2.0)[0]
    ehi = _flow(lambda t, z: z - z**3 + 0.2, [0.8], 2.0)[0]
    tol = tolerance(cfg, ehi - elo)
    assert rlo[0, 0] <= elo + 1e-12 and rhi[0, 0] >= ehi - 1e-12
    assert abs(rlo[0, 0] - elo) < tol and abs(rhi[0, 0] - ehi) < tol


def linear_hull(A, B, lo, hi, d_lo, d_hi, tau):
    """Exact interval hull of the reachable set of x' = A x + B d at tau."""
    E = expm(A * tau)
    c, r = (lo + hi) / 2, (hi - lo) / 2
    dm, dr = (d_lo + d_hi) / 2, (d_hi - d_lo) / 2
    mean, _ = quad_vec(lambda s: expm(A * s) @ B @ dm, 0, tau, epsabs=1e-13, epsrel=1e-13)
    spread, _ = quad_vec(lambda s: np.abs(expm(A * s) @ B) @ dr, 0, tau, epsabs=1e-13, epsrel=1e-13)
    mid = E @ c + mean
    rad = np.abs(E) @ r + spread
    return mid - rad, mid + rad


LINEAR = {
    "metzler": (np.array([[-1.0, 0.5, 0.0], [0.2, -0.7, 0.3], [0.0, 0.4, -0.5]]), 1.0 + 1e-4),  # rtol
    "rotation": (np.array([[-0.3, 1.0], [-1.0, -0.3]]), 3.0),
    "mixed": (np.array([[-1.0, -0.6, 0.2], [0.5, -0.4, -0.8], [0.3, 0.2, -0.9]]), 3.0),
}


@pytest.mark.parametrize("name", sorted(LINEAR))
def test_linear_system_against_matrix_exponential(name):
    A, max_ratio = LINEAR[name]
    n = len(A)
    names = [f"x{i}" for i in range(n)]
    B = np.eye(n)[:, :2] * np.array([1.0, 0.5]) if n == 3 else np.eye(2)
    exprs = {
        names[i]: " + ".join(
            [f"({A[i, j]})*x{j}" for j in range(n)] + [f"({B[i, k]})*d{k}" for k in range(B.shape[1])]
        )
        for i in range(n)
    }
    dyn = Dynamics.from_expressions(names, [], [f"d{k}" for k in range(B.shape[1])], exprs)
    d_lo, d_hi = -0.1 * np.ones(B.shape[1]), 0.2 * np.ones(B.shape[1])
    lo, hi = -0.3 * np.ones(n) + np.arange(n) * 0.1, 0.4 * np.ones(n)
    cfg = ReachConfig(tau=1.0, substeps=1)
    rs = system(dyn, cfg, d_lo, d_hi, -10 * np.ones(n), 10 * np.ones(n))
    rlo, rhi = rs.reach(lo[None], hi[None], np.zeros((1, 0)))
    elo, ehi = linear_hull(A, B, lo, hi, d_lo, d_hi, 1.0)
    assert np.all(rlo[0] <= elo + 1e-12) and np.all(rhi[0] >= ehi - 1e-12), (rlo, elo, rhi, ehi)
    ratio = (rhi[0] - rlo[0]) / (ehi - elo)
    print(f"{name}: width ratio Theorem 1 / exact hull = {np.round(ratio, 4)}")
    assert np.all(ratio <= max_ratio)


def test_stiff_system_halves_the_step_and_stays_tight():
    """x' = -20 x + d: the Picard iteration needs h < 1/20, found by halving."""
    dyn = Dynamics.from_expressions(["x"], [], ["d"], {"x": "-20*x + d"})
    cfg = ReachConfig(tau=1.0, substeps=1)
    rs = system(dyn, cfg, np.array([-1.0]), np.array([1.0]), np.array([-5.0]), np.array([5.0]))
    rlo, rhi = rs.reach(np.array([[1.0]]), np.array([[2.0]]), np.zeros((1, 0)))
    e = np.exp(-20.0)
    elo, ehi = e * 1.0 - (1 - e) / 20, e * 2.0 + (1 - e) / 20
    assert rlo[0, 0] <= elo and rhi[0, 0] >= ehi
    assert abs(rlo[0, 0] - elo) < 1e-6 and abs(rhi[0, 0] - ehi) < 1e-6


# ------------------------------------------------------------ the cases
@pytest.mark.parametrize(
    ("a", "b", "own", "alpha"),
    [(0.5, 2.0, True, 0.0), (0.0, 1.0, True, 0.0), (-1.0, 2.0, True, 1.0), (-1.0, 1.0, True, 1.0),
     (-2.0, 1.0, False, 1.0), (-2.0, -1.0, False, 0.0), (-1.0, 0.0, False, 0.0), (0.0, 0.0, True, 0.0)],
    ids=["C1", "C1-edge", "C2", "C2-tie", "C3", "C4", "C4-edge", "zero"],
)
def test_cases(a, b, own, alpha):
    got_own, got_alpha = _cases(np.array([a]), np.array([b]))
    assert bool(got_own[0]) is own and got_alpha[0] == alpha


# ------------------------------------------------------------ edge cases
def test_reach_with_tube_is_reach_and_tube(unicycle):
    lo, hi, u = office_boxes(2, 4)
    rs = system(unicycle, ReachConfig(tau=TAU))
    a, b, c, d = rs.reach_with_tube(lo, hi, u)
    for x, y in zip((a, b), rs.reach(lo, hi, u), strict=True):
        np.testing.assert_array_equal(x, y)
    assert np.all(c <= lo) and np.all(d >= hi)  # the tube holds the initial box


def test_chunking_does_not_change_results(unicycle):
    lo, hi, u = office_boxes(4, 5)
    a = system(unicycle, ReachConfig(tau=TAU, chunk=7)).reach(lo, hi, u)
    b = system(unicycle, ReachConfig(tau=TAU)).reach(lo, hi, u)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_empty_batch_and_point_boxes(unicycle):
    rs = system(unicycle, ReachConfig(tau=TAU))
    lo, hi = rs.reach(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 2)))
    assert lo.shape == hi.shape == (0, 3)
    z = np.array([[10.0, 10.0, 0.3]])
    lo, hi = rs.reach(z, z, np.array([[0.5, 0.1]]))
    assert np.all(np.isfinite(lo)) and np.all(lo < hi)


def test_bad_shapes_raise(unicycle):
    rs = system(unicycle, ReachConfig(tau=TAU))
    with pytest.raises(ValueError, match="shape"):
        rs.reach(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="batch"):
        rs.reach(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((1, 2)))
    with pytest.raises(InputError, match="lower <= upper"):
        rs.reach(np.ones((1, 3)), np.zeros((1, 3)), np.zeros((1, 2)))
    with pytest.raises(InputError, match="shape"):
        ReachSystem(unicycle, D_LO[:2], D_HI, Z_LO, Z_HI, ReachConfig(tau=TAU))


@pytest.mark.parametrize(
    "kwargs", [{"tau": 0.0}, {"tau": -1.0}, {"tau": 1.0, "substeps": 0}, {"tau": 1.0, "atol": 0.0},
               {"tau": 1.0, "max_splits": -1}, {"tau": 1.0, "max_splits": 63}]
)
def test_config_validation(kwargs):
    with pytest.raises(InputError):
        ReachConfig(**kwargs)


def test_the_deepest_halving_allowed_runs_on_both_engines():
    """``max_splits`` = 62 (the largest) on a box that fails at every step length."""
    dyn = Dynamics.from_expressions(["x"], [], ["d"], {"x": "sqrt(x) + d"})
    for compiled in (True, False):
        rs = system(dyn, ReachConfig(tau=1.0, max_splits=62, compiled=compiled), np.array([-0.1]),
                    np.array([0.1]), np.array([0.0]), np.array([9.0]))
        assert np.isinf(rs.reach(np.array([[0.0]]), np.array([[1.0]]), np.zeros((1, 0)))).all()


def test_leaving_the_domain_of_f_raises():
    dyn = Dynamics.from_expressions(["x"], [], ["d"], {"x": "log(x) + d"})
    rs = system(dyn, ReachConfig(tau=1.0), np.array([0.0]), np.array([0.1]), np.array([0.0]), np.array([9.0]))
    with pytest.raises(DomainError, match="log"):
        rs.reach(np.array([[-1.0]]), np.array([[1.0]]), np.zeros((1, 0)))


def test_unbounded_jacobian_gives_the_whole_space_for_that_box_only():
    """sqrt is not C^1 at 0: no Theorem 1 bound there, a sound [-inf, inf]."""
    dyn = Dynamics.from_expressions(["x"], [], ["d"], {"x": "sqrt(x) + d"})
    rs = system(dyn, ReachConfig(tau=1.0), np.array([0.0]), np.array([0.1]), np.array([0.0]), np.array([9.0]))
    lo, hi = rs.reach(np.array([[0.0], [1.0]]), np.array([[1.0], [2.0]]), np.zeros((2, 0)))
    assert lo[0, 0] == -np.inf and hi[0, 0] == np.inf
    assert np.isfinite(lo[1, 0]) and np.isfinite(hi[1, 0])
    assert lo[1, 0] <= 2.25 and hi[1, 0] >= 2.0 + np.sqrt(2.0) + 0.1  # x(1) from 1 with d = 0 is 2.25


def test_infinite_boxes_give_infinite_results(unicycle):
    rs = system(unicycle, ReachConfig(tau=TAU))
    lo = np.array([[-np.inf, 0.0, 0.0], [1.0, 1.0, 0.0]])
    hi = np.array([[1.0, 1.0, 0.5], [2.0, 2.0, 0.5]])
    rlo, rhi = rs.reach(lo, hi, np.zeros((2, 2)))
    assert np.all(rlo[0] == -np.inf) and np.all(rhi[0] == np.inf)
    assert np.all(np.isfinite(rlo[1])) and np.all(np.isfinite(rhi[1]))


def test_validity_check_widens_the_jacobian_region(monkeypatch):
    """Pendulum: the alpha terms push the duplicated trajectory out of the a priori
    enclosure; the region of the Jacobian bounds is widened and the step redone."""
    dyn = Dynamics.from_expressions(
        ["th", "om"], ["u"], ["d"], {"th": "om", "om": "-sin(th) - 0.2*om + u + 0.5*d + 0.3*d**2"}
    )
    args = (dyn, np.array([-1.0]), np.array([1.0]), np.array([-4.0, -4.0]), np.array([4.0, 4.0]))
    rs = ReachSystem(*args, ReachConfig(tau=1.0, compiled=False))  # its steps can be spied on
    sizes = []
    context = rs._context

    def spy(jlo, jhi, u):
        sizes.append(jlo.shape[1])
        return context(jlo, jhi, u)

    monkeypatch.setattr(rs, "_context", spy)
    lo, hi, u = np.array([[1.88, 2.47]]), np.array([[2.03, 2.49]]), np.array([[0.42]])
    rlo, rhi = rs.reach(lo, hi, u)
    assert sizes == [1, 1]  # one widening round, no halving
    clo, chi = ReachSystem(*args, ReachConfig(tau=1.0)).reach(lo, hi, u)  # the compiled engine
    np.testing.assert_allclose(clo, rlo, rtol=1e-12)
    np.testing.assert_allclose(chi, rhi, rtol=1e-12)
    rlo, rhi = np.maximum(rlo, clo), np.minimum(rhi, chi)  # both engines: the narrower bounds
    for z0 in itertools.product(*zip(lo[0], hi[0], strict=True)):
        for d in (-1.0, 1.0, -0.5 / 0.6):
            z = _flow(
                lambda t, z, d=d: [z[1], -np.sin(z[0]) - 0.2 * z[1] + 0.42 + 0.5 * d + 0.3 * d**2],
                list(z0), 1.0,
            )
            assert np.all(rlo[0] <= z) and np.all(z <= rhi[0])


def test_no_inputs_no_disturbances_is_the_exact_flow():
    dyn = Dynamics.from_expressions(["x", "y"], [], [], {"x": "-x", "y": "-2*y + x"})
    cfg = ReachConfig(tau=1.0)
    rs = system(dyn, cfg, np.zeros(0), np.zeros(0), -5 * np.ones(2), 5 * np.ones(2))
    rlo, rhi = rs.reach(np.array([[1.0, 1.0]]), np.array([[2.0, 1.5]]), np.zeros((1, 0)))
    E = expm(np.array([[-1.0, 0.0], [1.0, -2.0]]))  # Metzler: the corners map to the corners
    want_lo, want_hi = E @ [1.0, 1.0], E @ [2.0, 1.5]
    assert np.all(rlo[0] <= want_lo) and np.all(rhi[0] >= want_hi)
    tol = tolerance(cfg, want_hi - want_lo)
    assert np.all(want_lo - rlo[0] <= tol) and np.all(rhi[0] - want_hi <= tol)


@pytest.mark.parametrize("tube", [False, True])
def test_reach_of_several_steps_in_one_call_equals_separate_calls(unicycle, tube):
    """:func:`hierlt.synth.context.reach_steps` (margins and certificate: one call per route)."""
    from hierlt.synth.context import reach_steps

    rs = system(unicycle, ReachConfig(tau=TAU))
    lo, hi, u = office_boxes(3, 6)
    batches = [(lo[:30], hi[:30], u[:30]), (lo[:0], hi[:0], u[:0]), (lo[30:], hi[30:], u[30:])]
    got = reach_steps(rs, batches, tube)
    assert len(got) == 3
    for (a, b, c), boxes in zip(batches, got, strict=True):
        want = rs.reach_with_tube(a, b, c) if tube else rs.reach(a, b, c)
        assert len(boxes) == len(want)
        for x, y in zip(boxes, want, strict=True):
            np.testing.assert_array_equal(x, y)
