"""Soundness of the reach boxes against accurately simulated trajectories.

The judge is independent of the code under test: its own numpy vector fields,
scipy's DOP853 (rtol 1e-12, atol 1e-12, integrated piece by piece between the
switching times of the disturbance, max_step tau/20), initial states at every
corner, the centre and random points of the box, disturbance signals that are
piecewise constant with random switching times (random values, bang-bang,
the interior extremum of a term nonlinear in d) or constant corners.

No escape is allowed beyond 1e-11 (1 + |z|): far below the padding of a reach
box (at least ``atol = 1e-9``) and far above the error of the judge.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from hierlt.dynamics import Dynamics
from hierlt.reach import ReachConfig, ReachSystem


@dataclass(frozen=True)
class Spec:
    states: list[str]
    inputs: list[str]
    dists: list[str]
    exprs: dict[str, str]
    f: Callable  # judge's own f(z (n, M), u (p,), d (q,)) -> (n, M)
    d_lo: np.ndarray
    d_hi: np.ndarray
    z_lo: np.ndarray
    z_hi: np.ndarray
    tau: float
    center: tuple[float, float]  # range of box centres (every dim)
    width: tuple[float, float]  # range of log10 of box widths
    u_range: tuple[float, float]
    special_d: tuple[float, ...] = ()  # interior disturbance values worth trying


A_LIN = np.array([[-0.3, 1.0, 0.2], [-1.0, -0.3, 0.5], [0.4, -0.6, -0.5]])
B_LIN = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, -0.5]])

SPECS = {
    "unicycle": Spec(
        ["x", "y", "theta"], ["v", "omega"], ["d1", "d2", "d3"],
        {"x": "v*cos(theta) + d1", "y": "v*sin(theta) + d2", "theta": "omega + d3"},
        lambda z, u, d: np.stack(
            [u[0] * np.cos(z[2]) + d[0], u[0] * np.sin(z[2]) + d[1], (u[1] + d[2]) * np.ones_like(z[0])]
        ),
        np.array([-0.05, -0.05, -0.03]), np.array([0.05, 0.05, 0.03]),
        np.array([0.0, 0.0, -np.pi]), np.array([33.0, 20.0, np.pi]),
        4.0, (-3.2, 30.0), (np.log10(1.65 / 64), np.log10(np.pi / 2)), (-0.5, 0.5),
    ),
    "pendulum": Spec(
        ["th", "om"], ["u"], ["d"],
        {"th": "om", "om": "-sin(th) - 0.2*om + u + 0.5*d + 0.3*d**2"},
        lambda z, u, d: np.stack([z[1], -np.sin(z[0]) - 0.2 * z[1] + u[0] + 0.5 * d[0] + 0.3 * d[0] ** 2]),
        np.array([-1.0]), np.array([1.0]), np.array([-4.0, -4.0]), np.array([4.0, 4.0]),
        1.0, (-3.0, 3.0), (-3.0, np.log10(0.5)), (-1.0, 1.0), special_d=(-0.5 / 0.6,),
    ),
    "linear": Spec(
        ["x1", "x2", "x3"], ["u"], ["p", "q"],
        {
            f"x{i + 1}": " + ".join(
                [f"({A_LIN[i, j]})*x{j + 1}" for j in range(3)]
                + [f"({B_LIN[i, 0]})*p", f"({B_LIN[i, 1]})*q", f"({0.3 * (i + 1)})*u"]
            )
            for i in range(3)
        },
        lambda z, u, d: A_LIN @ z + (B_LIN @ d)[:, None] + np.array([0.3, 0.6, 0.9])[:, None] * u[0],
        np.array([-0.1, -0.2]), np.array([0.1, 0.1]), -5 * np.ones(3), 5 * np.ones(3),
        1.5, (-2.0, 2.0), (-3.0, 0.0), (-1.0, 1.0),
    ),
    "gain": Spec(
        ["x", "y"], ["u1", "u2"], ["d1", "d2"],
        {"x": "(1 + 0.5*sin(y))*u1 + d1", "y": "u2 + 0.3*cos(x) - 0.1*y + d2"},
        lambda z, u, d: np.stack(
            [(1 + 0.5 * np.sin(z[1])) * u[0] + d[0], u[1] + 0.3 * np.cos(z[0]) - 0.1 * z[1] + d[1]]
        ),
        np.array([-0.1, -0.1]), np.array([0.1, 0.1]), -10 * np.ones(2), 10 * np.ones(2),
        2.0, (-4.0, 4.0), (-3.0, 0.0), (-1.0, 1.0),
    ),
}

_SYSTEMS: dict[tuple, ReachSystem] = {}


def reach_system(name: str, substeps: int, global_bounds: bool) -> ReachSystem:
    key = (name, substeps, global_bounds)
    if key not in _SYSTEMS:
        s = SPECS[name]
        dyn = Dynamics.from_expressions(s.states, s.inputs, s.dists, s.exprs)
        cfg = ReachConfig(tau=s.tau, substeps=substeps, global_bounds=global_bounds)
        _SYSTEMS[key] = ReachSystem(dyn, s.d_lo, s.d_hi, s.z_lo, s.z_hi, cfg)
    return _SYSTEMS[key]


def disturbance_signals(spec: Spec, rng: np.random.Generator):
    """Three signals: lists of (t0, t1, d) pieces covering [0, tau]."""
    q = len(spec.d_lo)

    def switches(k):
        return np.concatenate([[0.0], np.sort(rng.uniform(0, spec.tau, k)), [spec.tau]])

    def value(kind):
        if kind == "bang":
            return np.where(rng.random(q) < 0.5, spec.d_lo, spec.d_hi)
        pick = rng.integers(0, 4 if spec.special_d else 3, q)
        options = [spec.d_lo, spec.d_hi, rng.uniform(spec.d_lo, spec.d_hi),
                   np.full(q, spec.special_d[0] if spec.special_d else 0.0)]
        return np.array([options[p][k] for k, p in enumerate(pick)])

    signals = []
    for kind in ("random", "bang"):
        t = switches(int(rng.integers(1, 6)))
        signals.append([(a, b, value(kind)) for a, b in zip(t[:-1], t[1:], strict=True) if b > a])
    corner = np.where(rng.random(q) < 0.5, spec.d_lo, spec.d_hi)
    signals.append([(0.0, spec.tau, corner)])
    return signals


def simulate(spec: Spec, z0: np.ndarray, u: np.ndarray, signal):
    """Final states (n, M) and dense samples (n, K) of M trajectories under one signal."""
    n, M = z0.shape
    z = z0.reshape(-1).copy()
    dense = [z0]
    for t0, t1, d in signal:
        def rhs(t, y, d=d):
            return spec.f(y.reshape(n, M), u, d).reshape(-1)

        sol = solve_ivp(rhs, (t0, t1), z, method="DOP853", rtol=1e-12, atol=1e-12,
                        max_step=spec.tau / 20, dense_output=True)
        assert sol.success
        z = sol.y[:, -1]
        dense.append(sol.sol(np.linspace(t0, t1, 8)).reshape(n, M, 8).reshape(n, -1))
    return z.reshape(n, M), np.concatenate(dense, axis=1)


def initial_states(lo, hi, rng):
    corners = np.array(list(itertools.product(*zip(lo, hi, strict=True)))).T
    inner = rng.uniform(lo[:, None], hi[:, None], (len(lo), 4))
    return np.concatenate([corners, ((lo + hi) / 2)[:, None], inner], axis=1)


def check(name: str, data, n_boxes: int = 2) -> None:
    spec = SPECS[name]
    substeps = data.draw(st.sampled_from([1, 2, 3]), label="substeps")
    global_bounds = data.draw(st.booleans(), label="global_bounds")
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1), label="seed"))
    n = len(spec.states)
    lows, highs, us = [], [], []
    for _ in range(n_boxes):
        w = 10 ** rng.uniform(*spec.width, n)
        lo = rng.uniform(*spec.center, n)
        lows.append(lo)
        highs.append(lo + w)
        us.append(rng.uniform(*spec.u_range, len(spec.inputs)))
    if name == "unicycle":  # inputs of the office problem
        us = [np.array([rng.choice([-0.5, -0.25, 0, 0.25, 0.5]), rng.choice([-0.3, -0.15, 0, 0.15, 0.3])])
              for _ in us]
    lows, highs, us = np.array(lows), np.array(highs), np.array(us)
    rs = reach_system(name, substeps, global_bounds)
    rlo, rhi, tlo, thi = rs.reach_with_tube(lows, highs, us)
    assert np.all(np.isfinite(rlo)) and np.all(np.isfinite(rhi)), "no vacuous boxes here"
    for b in range(n_boxes):
        z0 = initial_states(lows[b], highs[b], rng)
        for signal in disturbance_signals(spec, rng):
            zt, dense = simulate(spec, z0, us[b], signal)
            tol = 1e-11 * (1 + np.abs(zt))
            esc = np.maximum(rlo[b][:, None] - zt, zt - rhi[b][:, None]) - tol
            assert esc.max() <= 0, (
                f"{name} substeps={substeps} global={global_bounds}: escape {esc.max():.3g} "
                f"from [{rlo[b]}, {rhi[b]}], box [{lows[b]}, {highs[b]}], u={us[b]}, signal={signal}"
            )
            tol = 1e-11 * (1 + np.abs(dense))
            esc = np.maximum(tlo[b][:, None] - dense, dense - thi[b][:, None]) - tol
            assert esc.max() <= 0, f"{name}: trajectory leaves the tube by {esc.max():.3g}"


FAST = settings(max_examples=15, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])
SLOW = settings(max_examples=150, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.parametrize("name", sorted(SPECS))
@FAST
@given(data=st.data())
def test_reach_boxes_contain_all_trajectories(name, data):
    check(name, data)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SPECS))
@SLOW
@given(data=st.data())
def test_reach_boxes_contain_all_trajectories_many(name, data):
    check(name, data, n_boxes=4)


@pytest.mark.parametrize("name", sorted(SPECS))
def test_large_batch_against_sampled_trajectories(name):
    """One batch of 200 boxes, each with one random point and one random signal."""
    spec = SPECS[name]
    rng = np.random.default_rng(7)
    n, N = len(spec.states), 200
    lo = rng.uniform(*spec.center, (N, n))
    hi = lo + 10 ** rng.uniform(*spec.width, (N, n))
    u = rng.uniform(*spec.u_range, (N, len(spec.inputs)))
    rlo, rhi = reach_system(name, 2, False).reach(lo, hi, u)
    assert np.all(np.isfinite(rlo)) and np.all(np.isfinite(rhi))
    for b in range(0, N, 10):  # a sample of the batch, to keep the run short
        z0 = rng.uniform(lo[b], hi[b])[:, None]
        zt, _ = simulate(spec, z0, u[b], disturbance_signals(spec, rng)[int(rng.integers(0, 2))])
        assert np.all(zt[:, 0] >= rlo[b] - 1e-11 * (1 + np.abs(zt[:, 0])))
        assert np.all(zt[:, 0] <= rhi[b] + 1e-11 * (1 + np.abs(zt[:, 0])))
