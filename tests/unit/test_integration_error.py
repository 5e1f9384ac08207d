"""The integration of the duplicated system against DOP853 on the same ODE.

Two claims of the engine that its numerical integration carries: the padded
result encloses the exact solution, and a box accepted by the stage-point
validity check has its exact duplicated trajectory inside the region of the
Jacobian bounds for the whole step (where Kamke's condition is proven).

Theorem 1 bounds the reachable set by the solution of the duplicated system
``h``; the engine integrates ``h`` numerically and pads the result by its error
estimate (:func:`hierlt.reach.integrator.integrate`). On a monotone system the
reach box *is* that solution, so a pad below the true integration error leaves
reachable states out. Here every call of the integration step is recorded, the
same ODE (the engine's field and context, so only the integration is under
test) is solved by scipy's DOP853 at rtol 1e-12, and that solution must lie
inside the padded bounds in every coordinate of both halves.

Until 17 December the pad was the step-doubling difference coordinate by
coordinate, and this test failed on the unicycle and the gain system: the
coarse and the fine solution can agree by chance in one coordinate. It is now
the weighted max norm of that difference over the box's coordinates
(``bench/bench_reach.py`` prints both against DOP853).
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import office_boxes
from scipy.integrate import solve_ivp

from hierlt.dynamics import Dynamics
from hierlt.reach import ReachConfig, ReachSystem

TAU = 4.0
D_LO, D_HI = np.array([-0.05, -0.05, -0.03]), np.array([0.05, 0.05, 0.03])
Z_LO, Z_HI = np.array([0.0, 0.0, -np.pi]), np.array([33.0, 20.0, np.pi])


class Recording(ReachSystem):
    """A reach system that keeps every integration step's data, Jacobian region and result."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.calls: list = []
        self._region_of_call = None

    def _context(self, jlo, jhi, u):
        self._region_of_call = (jlo.copy(), jhi.copy())
        return super()._context(jlo, jhi, u)

    def _solve(self, ctx, y0, parts):
        out = super()._solve(ctx, y0, parts)
        self.calls.append((ctx, y0.copy(), self._length(parts), out, self._region_of_call))
        return out


def exact(rs: ReachSystem, ctx, y0: np.ndarray, h: float, times: np.ndarray | None = None
          ) -> np.ndarray:
    """The duplicated system's solution from y0 (2n, M), by DOP853 on all boxes at once:
    at ``h``, shape (2n, M), or at ``times``, shape (2n, M, T)."""
    shape = y0.shape

    def rhs(_t, flat):
        out = np.empty(shape)
        rs._field(flat.reshape(shape), ctx, out)
        return out.ravel()

    sol = solve_ivp(rhs, (0.0, h), y0.ravel(), method="DOP853", rtol=1e-12, atol=1e-13,
                    dense_output=times is not None)
    assert sol.success
    if times is None:
        return sol.y[:, -1].reshape(shape)
    return sol.sol(times).reshape(*shape, len(times))


def random_boxes(N: int, n: int, p: int, centre: float, log_width: tuple[float, float], seed: int):
    rng = np.random.default_rng(seed)
    c = rng.uniform(-centre, centre, (N, n))
    w = 10.0 ** rng.uniform(*log_width, (N, n))
    return c - w / 2, c + w / 2, rng.uniform(-1.0, 1.0, (N, p))


SYSTEMS = {
    "unicycle": (
        (["x", "y", "theta"], ["v", "omega"], ["d1", "d2", "d3"],
         {"x": "v*cos(theta) + d1", "y": "v*sin(theta) + d2", "theta": "omega + d3"}),
        (D_LO, D_HI, Z_LO, Z_HI, TAU),
        lambda N, seed: office_boxes(N // 25, seed),
    ),
    "pendulum": (
        (["th", "om"], ["u"], ["d"], {"th": "om", "om": "-sin(th) - 0.2*om + u + 0.5*d + 0.3*d**2"}),
        (np.array([-1.0]), np.array([1.0]), -4 * np.ones(2), 4 * np.ones(2), 1.0),
        lambda N, seed: random_boxes(N, 2, 1, 3.0, (-3.0, np.log10(0.5)), seed),
    ),
    "gain": (
        (["x", "y"], ["u1", "u2"], ["d1", "d2"],
         {"x": "(1 + 0.5*sin(y))*u1 + d1", "y": "u2 + 0.3*cos(x) - 0.1*y + d2"}),
        (np.array([-0.1, -0.1]), np.array([0.1, 0.1]), -10 * np.ones(2), 10 * np.ones(2), 2.0),
        lambda N, seed: random_boxes(N, 2, 2, 4.0, (-3.0, 0.0), seed),
    ),
}


@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_padded_integration_encloses_the_exact_solution(name):
    model, (d_lo, d_hi, z_lo, z_hi, tau), boxes = SYSTEMS[name]
    rs = Recording(Dynamics.from_expressions(*model), d_lo, d_hi, z_lo, z_hi, ReachConfig(tau=tau))
    rs.reach(*boxes(2000, seed=1))
    assert rs.calls
    checked = 0
    for ctx, y0, h, (lo, hi, _, _, ok), _ in rs.calls:
        n = lo.shape[0]
        ref = exact(rs, ctx, y0, h)
        good = ok & np.all(np.isfinite(ref), axis=0)
        below = (ref[:n] < lo) & good
        above = (ref[n:] > hi) & good
        assert not below.any() and not above.any(), (
            f"{int(below.sum() + above.sum())} coordinates outside the padded bounds; worst excess "
            f"{max(np.max(lo - ref[:n], initial=0), np.max(ref[n:] - hi, initial=0)):.3g}"
        )
        checked += int(good.sum())
    assert checked >= 1000


@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_duplicated_trajectory_stays_in_the_jacobian_region_between_stage_points(name):
    """Kamke's condition holds on the region of the Jacobian bounds only; the engine checks
    that both halves stay in it at the integrator's stage points (plus their error). Here
    the exact duplicated trajectory, at 401 times per step, must stay in it too, for every
    box the engine accepted."""
    model, (d_lo, d_hi, z_lo, z_hi, tau), boxes = SYSTEMS[name]
    rs = Recording(Dynamics.from_expressions(*model), d_lo, d_hi, z_lo, z_hi, ReachConfig(tau=tau))
    rs.reach(*boxes(1000, seed=3))
    n, rows, accepted = rs.n, rs._jac_idx, 0
    for ctx, y0, h, (_, _, hull_lo, hull_hi, ok), (jlo, jhi) in rs.calls:
        took = ok & np.all((hull_lo >= jlo[rows]) & (hull_hi <= jhi[rows]), axis=0)
        if not took.any():
            continue
        path = exact(rs, ctx.take(took), y0[:, took], h, np.linspace(0.0, h, 401))
        for j in rows:
            low = np.minimum(path[j], path[n + j]).min(axis=1)
            high = np.maximum(path[j], path[n + j]).max(axis=1)
            assert np.all(low >= jlo[j, took]) and np.all(high <= jhi[j, took])
        accepted += int(took.sum())
    assert accepted >= 900
