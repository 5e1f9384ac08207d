"""The compiled closed loop (hierlt.sim.kernel) against numpy loops of ``Dynamics.rk4_step``.

The references below step one row at a time with the point kernels' RK4
step and numpy's remainder, as the simulator did before its loops were
compiled; the kernels must give the same bits.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hierlt.problem import load_problem
from hierlt.sim.kernel import ENTERED, LIMIT, NOISE, PASSED, SIGNAL, Rotation, loop_kernels
from hierlt.sim.sensor import NoiseStream

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def unicycle():
    p = load_problem(ROOT / "problems" / "office.yaml")
    periodic, lo = p.periodic, p.state_lower
    period = np.where(periodic, p.state_upper - lo, np.inf)
    return p, loop_kernels(p.vector_field, periodic, lo, period)


def _wrap(z, p):
    per = p.periodic
    z = z.copy()
    z[..., per] = p.state_lower[per] + np.mod(z[..., per] - p.state_lower[per],
                                              (p.state_upper - p.state_lower)[per])
    return z


def _ahead(z, centre, aim, other, p):
    a = centre - z
    per = p.periodic
    P = (p.state_upper - p.state_lower)[per]
    a[..., per] = np.mod(a[..., per] + P / 2, P) - P / 2
    return (a[..., other] * aim).sum(axis=-1)


def test_hold_gives_the_bits_of_wrapped_rk4_steps(unicycle):
    p, kernels = unicycle
    rng = np.random.default_rng(1)
    m, N, h = 9, 13, p.tau / 13
    z = rng.uniform(p.state_lower, p.state_upper, (m, 3))
    z[0, 2] = 1e7           # beyond the own sine's range: libm's, as in rk4_step
    z[1, 2] = 3 * np.pi     # wrapped after the first step
    u = p.input_values[rng.integers(len(p.input_values), size=m)]
    D = rng.uniform(p.d_lower, p.d_upper, (N, m, 3))
    ref = [z]
    for s in range(N):
        ref.append(_wrap(p.vector_field.rk4_step(ref[-1], u, D[s], h), p))
    got = kernels.hold(z, u, D, h)
    assert got.shape == (N + 1, m, 3)
    np.testing.assert_array_equal(got, np.array(ref))


def _reference(p, z, t, u, draw, lo, hi, tol, aim, other, h, limit, bisect, sensor=None):
    """One rotation, step by step: its points, times, measured states and why it stopped.
    ``sensor = (noise, box_lo, box_hi, valid_lo, valid_hi, draws)`` measures with noise."""
    dyn = p.vector_field
    centre = (lo + hi) / 2
    pts, tms, seen, elapsed, sig, pos = [], [], [], 0.0, None, 0
    while elapsed < limit:
        if sig is None or pos >= len(sig):
            sig, pos = draw(), 0
        d = sig[pos][None]
        pos += 1
        z1 = _wrap(dyn.rk4_step(z[None], u[None], d, h), p)[0]
        entered = bool(((z1 >= lo - tol) & (z1 <= hi + tol)).all())
        passed = not entered and _ahead(z1, centre, aim, other, p) <= 0
        dt = h
        if passed:
            s_lo, s_hi = 0.0, h
            for _ in range(bisect):
                mid = (s_lo + s_hi) / 2
                zb = dyn.rk4_step(z[None], u[None], d, np.array([mid]))[0]
                if _ahead(zb, centre, aim, other, p) <= 0:
                    s_hi = mid
                else:
                    s_lo = mid
            z1 = _wrap(dyn.rk4_step(z[None], u[None], d, np.array([s_hi])), p)[0]
            dt = s_hi
            entered = bool(((z1 >= lo - tol) & (z1 <= hi + tol)).all())
        t = t + dt
        z = z1
        zm = z1
        if sensor is not None:  # as the simulator's ``measured``, then a valid symbol?
            noise, box_lo, box_hi, vlo, vhi, draws = sensor
            zm = z1 + noise * (2 * draws.draw() - 1)
            b = ~p.periodic
            zm[b] = np.clip(zm[b], box_lo[b], box_hi[b])
            zm = _wrap(zm, p)
            entered = bool(((vlo <= zm) & (zm <= vhi)).all(axis=1).any())
        pts.append(z)
        tms.append(t)
        seen.append(zm)
        elapsed += h
        if entered:
            return np.array(pts), np.array(tms), np.array(seen), ENTERED
        if passed:
            return np.array(pts), np.array(tms), np.array(seen), PASSED
    return np.array(pts).reshape(-1, 3), np.array(tms), np.array(seen).reshape(-1, 3), LIMIT


def _targets(p, rng, m):
    """Start states and target symbols in heading: wide ones, thin ones (stepped over,
    found by bisection) and some behind a long way (out of time)."""
    z = rng.uniform(p.state_lower, p.state_upper, (m, 3))
    lo, hi = z.copy(), z.copy()
    lo[:, :2] -= 0.1
    hi[:, :2] += 0.1
    turn = rng.uniform(-2.5, 2.5, m)
    width = np.where(rng.random(m) < 0.5, 1e-7, rng.uniform(0.01, 0.3, m))
    lo[:, 2] = z[:, 2] + turn - width / 2
    hi[:, 2] = z[:, 2] + turn + width / 2
    aim = np.sign(turn)[:, None]
    omega = np.where(turn > 0, 1.0, -1.0)
    u = np.stack([np.zeros(m), omega], axis=1)
    return z, lo, hi, aim, u


@pytest.mark.parametrize("noisy", [False, True])
def test_rotate_gives_the_bits_of_a_step_by_step_rotation(unicycle, noisy):
    p, kernels = unicycle
    rng = np.random.default_rng(7)
    m, N, h, limit, bisect = 24, 17, p.tau / 17, 2.0, 50
    z, lo, hi, aim, u = _targets(p, rng, m)
    tol = np.full(3, 1e-12)
    other = np.array([2])
    dfix = np.array([True, True, False])
    noise = np.array([0.02, 0.02, 0.01])
    box_lo, box_hi = np.quantile(z, 0.1, axis=0), np.quantile(z, 0.9, axis=0)  # some clip
    vlo, vhi = lo - 0.02, hi + 0.02  # valid symbols: the targets, measured with noise
    vlo[: m // 2, 2] -= 0.3          # and some wider
    valid = (vlo, vhi) if noisy else None

    def drawer(seed):
        g = np.random.default_rng(seed)
        return lambda: np.where(dfix, 0.0, g.uniform(p.d_lower, p.d_upper, (N, 3)))

    def sensor(i):
        if not noisy:
            return None
        return (noise, box_lo, box_hi, *valid, NoiseStream(np.random.default_rng(100 + i), 3, 5))

    refs = [_reference(p, z[i], 0.0, u[i], drawer(i), lo[i], hi[i], tol, aim[i], other, h,
                       limit, bisect, sensor(i)) for i in range(m)]
    assert {r[3] for r in refs} == {ENTERED, PASSED, LIMIT}  # every way of stopping is tried

    rows = Rotation(z, np.zeros(m), u, lo, hi, tol, aim, other, N, 3)
    draws = [drawer(i) for i in range(m)]
    streams = [NoiseStream(np.random.default_rng(100 + i), 3, 5) for i in range(m)]
    for s in streams:
        s.refill()
    if noisy:
        rows.sense(noise, box_lo, box_hi, *valid, np.array([s.buf for s in streams]),
                   np.zeros(m, dtype=np.int64))
    active = np.ones(m, dtype=bool)
    pts = [[] for _ in range(m)]
    tms = [[] for _ in range(m)]
    why = np.full(m, -1)
    refills = 0
    while active.any():
        new_pts, new_t, count, status = kernels.rotate(rows, active, h, limit, bisect)
        assert (status[~active] == -1).all() and (count[~active] == 0).all()
        assert (count[active] <= N).all()
        for i in np.flatnonzero(active):
            pts[i].append(new_pts[i, :count[i]])
            tms[i].append(new_t[i, :count[i]])
            if status[i] == SIGNAL:
                assert count[i] == 0 or rows.pos[i] == N
                rows.sig[i], rows.pos[i] = draws[i](), 0
            elif status[i] == NOISE:
                assert noisy and rows.npos[i] == 5
                streams[i].refill()
                rows.nbuf[i], rows.npos[i] = streams[i].buf, 0
                refills += 1
            else:
                active[i] = False
                why[i] = status[i]
    for i, (rp, rt, rzm, rwhy) in enumerate(refs):
        np.testing.assert_array_equal(np.concatenate(pts[i]).reshape(-1, 3), rp)
        np.testing.assert_array_equal(np.concatenate(tms[i]), rt)
        np.testing.assert_array_equal(rows.z[i], rp[-1])
        np.testing.assert_array_equal(rows.zm[i], rzm[-1])
        assert rows.t[i] == rt[-1]
        assert why[i] == rwhy
    assert (refills > 0) == noisy


def test_noise_streams_read_ahead_give_the_draws_one_by_one():
    a, b = np.random.default_rng(3), NoiseStream(np.random.default_rng(3), 3, block=4)
    for _ in range(11):
        np.testing.assert_array_equal(b.draw(), a.random(3))


def test_rotate_leaves_inactive_rows_alone(unicycle):
    p, kernels = unicycle
    rng = np.random.default_rng(3)
    z, lo, hi, aim, u = _targets(p, rng, 4)
    rows = Rotation(z, np.zeros(4), u, lo, hi, np.zeros(3), aim, np.array([2]), 5, 3)
    rows.pos[:] = 0
    before = rows.z.copy()
    active = np.array([True, False, True, False])
    kernels.rotate(rows, active, 0.01, 1.0, 10)
    np.testing.assert_array_equal(rows.z[~active], before[~active])
    assert (rows.pos[~active] == 0).all() and (rows.pos[active] > 0).all()


def test_warm_compiles_both_loops_into_the_disk_cache(tmp_path, monkeypatch):
    """A model new to the cache: not cached, then warmed, then cached (its loops load)."""
    from hierlt.dynamics import Dynamics
    from hierlt.sim.kernel import loop_kernels

    monkeypatch.setenv("HIERLTL_CACHE_DIR", str(tmp_path))
    dyn = Dynamics.from_expressions(["a"], ["u"], ["d"],  # small: quick to compile
                                    {"a": f"u + d + {tmp_path.stat().st_ino % 997}e-9"})
    kernels = loop_kernels(dyn, np.array([True]), np.array([-np.pi]), np.array([2 * np.pi]))
    assert str(tmp_path) in kernels.module.__file__
    assert not kernels.is_cached()
    assert kernels.warm() > 0
    assert kernels.is_cached()


def test_simulate_says_when_it_compiles_the_closed_loop(toy2d_folder, toy2d_path, monkeypatch):
    from hierlt.pipeline import Run
    from hierlt.sim.kernel import LoopKernels

    warmed = []
    monkeypatch.setattr(LoopKernels, "is_cached", lambda self: False)
    monkeypatch.setattr(LoopKernels, "warm", lambda self: warmed.append(self) or 0.0)
    messages: list[str] = []
    Run(load_problem(toy2d_path), toy2d_folder, notify=messages.append).simulate(runs=1, force=True)
    assert len(warmed) == 1
    assert any("compiling the closed-loop kernels" in m for m in messages), messages


def test_first_inside_is_the_first_closed_box_holding_the_point(unicycle):
    _, kernels = unicycle
    rng = np.random.default_rng(5)
    lo = rng.uniform(0, 1, (300, 3))
    hi = lo + rng.uniform(0, 0.5, (300, 3))
    pts = np.concatenate([rng.uniform(0, 1.5, (200, 3)), lo[:20], hi[20:40]])  # and on facets
    for dims in (np.arange(3), np.array([0, 1]), np.array([2])):
        for z in pts:
            holds = np.flatnonzero(((lo[:, dims] <= z[dims]) & (z[dims] <= hi[:, dims])).all(axis=1))
            assert kernels.first_inside(lo, hi, z, dims) == (holds[0] if len(holds) else -1)
