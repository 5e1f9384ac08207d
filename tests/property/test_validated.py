"""The validated integration (``ReachConfig(validated=True)``): soundness, a case the padded
estimate misses, exact answers of monotone linear systems, widths against the default engine."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from hierlt.dynamics import Dynamics
from hierlt.reach import ReachConfig, ReachSystem
from tests.property.test_reach_soundness import SPECS, disturbance_signals, initial_states, simulate


def _system(name: str, **kw) -> ReachSystem:
    s = SPECS[name]
    dyn = Dynamics.from_expressions(s.states, s.inputs, s.dists, s.exprs)
    return ReachSystem(dyn, s.d_lo, s.d_hi, s.z_lo, s.z_hi, ReachConfig(tau=s.tau, validated=True, **kw))


def _batch(name: str, N: int, seed: int):
    s = SPECS[name]
    rng = np.random.default_rng(seed)
    n = len(s.states)
    lo = rng.uniform(*s.center, (N, n))
    hi = lo + 10 ** rng.uniform(*s.width, (N, n))
    u = rng.uniform(*s.u_range, (N, len(s.inputs)))
    return lo, hi, u, rng


def _check_sound(name: str, N: int, seed: int, substeps: int = 1) -> None:
    spec = SPECS[name]
    lo, hi, u, rng = _batch(name, N, seed)
    rlo, rhi, tlo, thi = _system(name, substeps=substeps).reach_with_tube(lo, hi, u)
    assert np.all(np.isfinite(rlo)) and np.all(np.isfinite(rhi))
    for b in range(N):
        z0 = initial_states(lo[b], hi[b], rng)
        for signal in disturbance_signals(spec, rng):
            zt, dense = simulate(spec, z0, u[b], signal)
            tol = 1e-11 * (1 + np.abs(zt))
            assert np.all(zt >= rlo[b][:, None] - tol) and np.all(zt <= rhi[b][:, None] + tol), (name, b)
            tol = 1e-11 * (1 + np.abs(dense))
            assert np.all(dense >= tlo[b][:, None] - tol) and np.all(dense <= thi[b][:, None] + tol)


@pytest.mark.parametrize("name", ["unicycle", "linear"])
def test_validated_boxes_contain_all_trajectories(name):
    _check_sound(name, 3, 11)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SPECS))
@pytest.mark.parametrize("substeps", [1, 2])
def test_validated_boxes_contain_all_trajectories_many(name, substeps):
    _check_sound(name, 6, 100 + substeps, substeps)


def test_validated_encloses_where_the_padded_estimate_fails():
    """theta turns 37 rad in one step: DOP5 with two steps (no error control) misses the endpoint."""
    dyn = Dynamics.from_expressions(["x", "th"], ["u"], ["d"], {"x": "cos(th) + d", "th": "10 + u"})
    tau = 3.7
    kw = dict(tau=tau, steps=1, max_steps=1, rtol=1e6)
    lo, u = np.zeros((1, 2)), np.zeros((1, 1))
    hi = lo + 1e-6
    sol = solve_ivp(lambda t, z: [np.cos(z[1]), 10.0], (0, tau), [0.0, 0.0], method="DOP853",
                    rtol=1e-12, atol=1e-12)
    x = sol.y[0, -1]
    args = ([0.0], [0.0], [-5.0, -5.0], [5.0, 5.0])
    elo, ehi = ReachSystem(dyn, *args, ReachConfig(**kw)).reach(lo, hi, u)
    assert not elo[0, 0] <= x <= ehi[0, 0], "the padded estimate was meant to fail here"
    vlo, vhi = ReachSystem(dyn, *args, ReachConfig(**kw, validated=True)).reach(lo, hi, u)
    assert vlo[0, 0] <= x <= vhi[0, 0]
    # with its own sub-stepping (max_steps 64) the validated box is tight again
    vlo, vhi = ReachSystem(dyn, *args, ReachConfig(tau=tau, validated=True)).reach(lo, hi, u)
    assert vlo[0, 0] <= x <= vhi[0, 0] and vhi[0, 0] - vlo[0, 0] < 1e-3


def test_monotone_linear_system_exact_corners():
    """Metzler A, B >= 0: the exact reach box is spanned by the corner successors (expm)."""
    A = np.array([[-1.0, 0.5], [0.3, -0.8]])
    dyn = Dynamics.from_expressions(["x", "y"], ["u"], ["d"],
                                    {"x": "-x + 0.5*y + u + d", "y": "0.3*x - 0.8*y + d"})
    tau = 1.5
    rs = ReachSystem(dyn, [-0.1], [0.1], [-5.0, -5.0], [5.0, 5.0], ReachConfig(tau=tau, validated=True))
    lo, hi, u = np.array([[0.1, -0.2]]), np.array([[0.3, 0.1]]), np.array([[0.5]])
    rlo, rhi = rs.reach(lo, hi, u)

    def corner(z0, d):  # exact: augmented matrix exponential of (z, 1)
        M = np.zeros((3, 3))
        M[:2, :2], M[:2, 2] = A, [0.5 + d, d]
        return (scipy.linalg.expm(M * tau) @ np.array([*z0, 1.0]))[:2]

    exact_lo, exact_hi = corner(lo[0], -0.1), corner(hi[0], 0.1)
    w = exact_hi - exact_lo
    assert np.all(rlo[0] <= exact_lo) and np.all(rhi[0] >= exact_hi)
    # sub-stepping keeps each spread below rtol * width + atol (rtol = 1e-4)
    assert np.all(exact_lo - rlo[0] <= 2e-4 * w) and np.all(rhi[0] - exact_hi <= 2e-4 * w)


def test_office_unicycle_widths_match_the_engine():
    lo, hi, u, _ = _batch("unicycle", 40, 3)
    s = SPECS["unicycle"]
    dyn = Dynamics.from_expressions(s.states, s.inputs, s.dists, s.exprs)
    elo, ehi = ReachSystem(dyn, s.d_lo, s.d_hi, s.z_lo, s.z_hi, ReachConfig(tau=s.tau)).reach(lo, hi, u)
    vlo, vhi = _system("unicycle").reach(lo, hi, u)
    ratio = (vhi - vlo) / (ehi - elo)
    assert np.all(np.abs(ratio - 1) < 0.01)


def test_unsupported_function_is_an_input_error():
    from hierlt.errors import InputError

    dyn = Dynamics.from_expressions(["x"], [], [], {"x": "asin(x/10)"})
    with pytest.raises(InputError, match="validated"):
        ReachSystem(dyn, [], [], [-1.0], [1.0], ReachConfig(tau=1.0, validated=True))


def test_picard_enclosure_of_the_duplicated_system():
    """x' = x^2 from 1 blows up at t = 1: no enclosure over [0, 2]; over [0, 0.1] it holds 1/(1 - t)."""
    from hierlt.reach.validated import ValidatedReachSystem

    dyn = Dynamics.from_expressions(["x"], ["u"], ["d"], {"x": "x**2 + u + d"})
    rs = ValidatedReachSystem(dyn, [0.0], [0.0], [-5.0], [5.0], ReachConfig(tau=1.0))
    one, u = np.ones((1, 1)), np.zeros((1, 1))
    ctx, _ = rs._context(one - 0.5, one + 0.5, u)
    y = [(np.ones(1), np.ones(1))] * 2
    ok, _ = rs._dup_enclose(ctx, y, 2.0, 1)
    assert not ok[0]
    ok, enc = rs._dup_enclose(ctx, y, 0.1, 1)
    assert ok[0] and enc[0][0][0] <= 1.0 and enc[1][1][0] >= 1 / 0.9


@pytest.mark.parametrize("name", ["unicycle", "gain"])
def test_validity_check_repairs_a_too_small_jacobian_region(name, monkeypatch):
    """The Jacobian region comes from an a priori enclosure; when that enclosure is too
    small (here: the initial box itself), only the validity check of step 4 (the hull of
    the Picard enclosures inside the region) keeps the boxes sound. Without it, trajectories
    of both systems escape."""
    system = _system(name)
    enclose = type(system)._enclose

    def initial_box(self, lo, hi, u, t):
        ok, _, _ = enclose(self, lo, hi, u, t)
        return ok, lo.copy(), hi.copy()

    monkeypatch.setattr(type(system), "_enclose", initial_box)
    spec = SPECS[name]
    lo, hi, u, rng = _batch(name, 8, 5)
    rlo, rhi = system.reach(lo, hi, u)
    for b in range(len(lo)):
        z0 = initial_states(lo[b], hi[b], rng)
        for signal in disturbance_signals(spec, rng):
            zt, _ = simulate(spec, z0, u[b], signal)
            tol = 1e-11 * (1 + np.abs(zt))
            assert np.all(zt >= rlo[b][:, None] - tol) and np.all(zt <= rhi[b][:, None] + tol), b
