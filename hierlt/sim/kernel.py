"""The compiled closed loop: holding an input for a period, and re-orienting.

The loops of :mod:`hierlt.sim.closed_loop` that step the true ODE many times
per sample run here in numba, on the RK4 step generated from the model
(:func:`hierlt.dynamics.codegen.step_source`), with the same floating-point
operations as the numpy code they replace, so trajectories are bit-identical:

* :meth:`LoopKernels.hold`: one sampling period under a disturbance signal,
  every substep folded into the periodic ranges;
* :meth:`LoopKernels.rotate`: a re-orientation toward a target symbol,
  integration step after integration step, until the (measured) state enters
  the target (a thin target that is stepped over is hit by bisection on the
  last step), passes it, or runs out of its disturbance signal, of its block
  of noise draws or of time. Drawing the random numbers and aiming again
  stay in Python, between calls.

The generated module is cached on disk like the point kernels, keyed by the
hash of its text.
"""

from __future__ import annotations

import time
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ..dynamics.codegen import load_module, step_source

if TYPE_CHECKING:
    from ..dynamics import Dynamics
    from ..problem import Problem

__all__ = ["ENTERED", "LIMIT", "LoopKernels", "NOISE", "PASSED", "Rotation", "SIGNAL", "loop_kernels",
           "problem_kernels"]

Array = NDArray[np.float64]

#: Why :meth:`LoopKernels.rotate` stopped a row.
LIMIT, SIGNAL, NOISE, ENTERED, PASSED = range(5)

# The loops, appended to the model's step. ``_fold`` is numpy's float
# remainder (sign of the divisor), ``_wrap`` the simulator's ``wrap`` and
# ``_ahead`` the signed progress ``wrapdiff(centre - z)[o] . aim``.
_LOOPS = f"""

LIMIT, SIGNAL, NOISE, ENTERED, PASSED = {LIMIT}, {SIGNAL}, {NOISE}, {ENTERED}, {PASSED}


@njit(error_model='numpy')
def _fold(x, P):
    r = np.fmod(x, P)
    if r != 0.0:
        if (P < 0.0) != (r < 0.0):
            r += P
    else:
        r = math.copysign(0.0, P)
    return r


@njit(error_model='numpy')
def _wrap(z, periodic, lo, period):
    for k in range(z.shape[0]):
        if periodic[k]:
            z[k] = lo[k] + _fold(z[k] - lo[k], period[k])


@njit(error_model='numpy')
def _ahead(z, centre, aim, other, periodic, period):
    s = 0.0
    for j in range(other.shape[0]):
        o = other[j]
        a = centre[o] - z[o]
        if periodic[o]:
            a = _fold(a + period[o] / 2, period[o]) - period[o] / 2
        s += a * aim[j]
    return s


@njit(error_model='numpy')
def _inside(z, lo, hi, tol):
    for k in range(z.shape[0]):
        if not (z[k] >= lo[k] - tol[k] and z[k] <= hi[k] + tol[k]):
            return False
    return True


@njit(cache=True, nogil=True, error_model='numpy')
def first_inside(lo, hi, z, dims):
    for j in range(lo.shape[0]):
        inside = True
        for k in dims:
            if not (lo[j, k] <= z[k] and z[k] <= hi[j, k]):
                inside = False
                break
        if inside:
            return j
    return -1


@njit(cache=True, nogil=True, error_model='numpy')
def hold(z, u, D, h, periodic, lo, period, pts):
    N, m = D.shape[0], D.shape[1]
    for i in range(m):
        for k in range(z.shape[1]):  # (element by element: a slice assignment compiles slowly)
            pts[0, i, k] = z[i, k]
        for s in range(N):
            advance(pts[s, i], u[i], D[s, i], h, pts[s + 1, i])
            _wrap(pts[s + 1, i], periodic, lo, period)


@njit(cache=True, nogil=True, error_model='numpy')
def rotate(z, t, u, sig, pos, elapsed, lo, hi, tol, aim, other, active, periodic, zlo, period,
           h, limit, bisect, noisy, noise, box_lo, box_hi, vlo, vhi, nbuf, npos, zm,
           pts, tms, count, status):
    m, n = z.shape
    N, B = sig.shape[1], nbuf.shape[1]
    z0 = np.empty(n)
    zb = np.empty(n)
    centre = np.empty(n)
    dims = np.arange(n)
    for i in range(m):
        if not active[i]:
            continue
        for k in range(n):
            centre[k] = (lo[i, k] + hi[i, k]) / 2
        c = 0
        why = LIMIT
        while elapsed[i] < limit:
            if pos[i] >= N:
                why = SIGNAL
                break
            if noisy and npos[i] >= B:
                why = NOISE
                break
            d = sig[i, pos[i]]
            pos[i] += 1
            for k in range(n):
                z0[k] = z[i, k]
            z1 = pts[i, c]
            advance(z0, u[i], d, h, z1)
            _wrap(z1, periodic, zlo, period)
            entered = _inside(z1, lo[i], hi[i], tol)
            passed = not entered and _ahead(z1, centre, aim[i], other, periodic, period) <= 0.0
            dt = h
            if passed:  # stepped over the target: bisect for the time it passes the centre
                s_lo, s_hi = 0.0, h
                for _ in range(bisect):
                    mid = (s_lo + s_hi) / 2
                    advance(z0, u[i], d, mid, zb)
                    if _ahead(zb, centre, aim[i], other, periodic, period) <= 0.0:
                        s_hi = mid
                    else:
                        s_lo = mid
                advance(z0, u[i], d, s_hi, z1)
                _wrap(z1, periodic, zlo, period)
                dt = s_hi
                entered = _inside(z1, lo[i], hi[i], tol)
            t[i] = t[i] + dt
            tms[i, c] = t[i]
            for k in range(n):
                z[i, k] = z1[k]
            c += 1
            elapsed[i] += h
            if noisy:  # the controller sees the measured state, in the step's box
                r = nbuf[i, npos[i]]
                npos[i] += 1
                for k in range(n):
                    v = z1[k] + noise[k] * (2.0 * r[k] - 1.0)
                    if periodic[k]:
                        v = zlo[k] + _fold(v - zlo[k], period[k])
                    else:
                        if v < box_lo[k]:
                            v = box_lo[k]
                        if v > box_hi[k]:
                            v = box_hi[k]
                    zm[i, k] = v
                entered = first_inside(vlo, vhi, zm[i], dims) >= 0
            else:
                for k in range(n):
                    zm[i, k] = z1[k]
            if entered:
                why = ENTERED
                break
            if passed:
                why = PASSED
                break
        count[i] = c
        status[i] = why
"""


class LoopKernels:
    """The compiled loops of one model's closed loop (see :func:`loop_kernels`).

    Parameters
    ----------
    module : module
        The generated module.
    periodic : ndarray of bool, shape (n,)
    lower, period : ndarray, shape (n,)
        The lower bound and the period of each periodic state (the simulator's
        ``wrap``; other entries are not read).
    """

    def __init__(self, module: ModuleType, periodic: np.ndarray, lower: np.ndarray,
                 period: np.ndarray) -> None:
        self.module = module
        self.periodic = np.ascontiguousarray(periodic, dtype=np.bool_)
        self.lower = np.ascontiguousarray(lower, dtype=np.float64)
        self.period = np.ascontiguousarray(period, dtype=np.float64)

    def is_cached(self) -> bool:
        """Whether numba's cache holds the kernels' machine code (else the first call compiles
        them, about 6 s)."""
        folder = Path(self.module.__file__ or "").parent / "__pycache__"
        return all(any(folder.glob(f"{self.module.__name__}.{f}-*.nbi"))
                   for f in ("hold", "rotate", "first_inside"))

    def warm(self) -> float:
        """Compile the kernels, or load them from the cache; returns the seconds it took."""
        t0 = time.perf_counter()
        n = len(self.periodic)
        p, q = self.module.P, self.module.Q
        z = np.zeros((1, n))
        self.hold(z, np.zeros((1, p)), np.zeros((1, 1, q)), 1e-3)
        rows = Rotation(z, np.zeros(1), np.zeros((1, p)), z, z, np.zeros(n), np.zeros((1, 0)),
                        np.zeros(0, dtype=np.int64), 1, q)
        self.rotate(rows, np.ones(1, dtype=bool), 1e-3, 1e-3, 1)  # (noise is a run-time flag)
        self.first_inside(z, z, z[0], np.arange(n))
        return time.perf_counter() - t0

    def first_inside(self, lo: Array, hi: Array, z: Array, dims: np.ndarray) -> int:
        """The first row ``j`` of the boxes ``[lo, hi]`` (K, n) whose closed box holds ``z``
        (n,) along ``dims`` (int64), or -1."""
        return int(self.module.first_inside(lo, hi, z, dims))

    def hold(self, z: Array, u: Array, D: Array, h: float) -> Array:
        """Hold the inputs ``u`` (m, p) from the states ``z`` (m, n) for ``N`` RK4 steps of
        size ``h`` under the disturbances ``D`` (N, m, q), each step wrapped; returns the
        points, shape (N + 1, m, n), the first being ``z``."""
        z, u, D = (np.ascontiguousarray(a, dtype=np.float64) for a in (z, u, D))
        pts = np.empty((D.shape[0] + 1, *z.shape))
        self.module.hold(z, u, D, float(h), self.periodic, self.lower, self.period, pts)
        return pts

    def rotate(self, rows: Rotation, active: np.ndarray, h: float, limit: float, bisect: int
               ) -> tuple[Array, Array, np.ndarray, np.ndarray]:
        """Step the ``active`` (m,) rotations of ``rows`` (updated in place) until each stops.

        After each integration step the measured state ``rows.zm`` is the true
        one, or with :meth:`Rotation.sense` the true one plus the next noise
        draw, clipped to the step's box along the bounded dimensions and
        wrapped; it has entered when it lies in the target box (without
        noise) or in a valid symbol (with noise). A row stops when it has
        entered (``ENTERED``), when the true state passes the target's centre
        along its aim without entering (``PASSED``), before a step that needs
        a new disturbance signal (``SIGNAL``) or noise block (``NOISE``), and
        after ``limit`` seconds of rotation (``LIMIT``).

        Returns
        -------
        pts : ndarray, shape (m, N, n)
            The true states after each step (``count[i]`` of them in row ``i``).
        tms : ndarray, shape (m, N)
            Their times.
        count : ndarray of int, shape (m,)
        status : ndarray of int, shape (m,)
            -1 where not ``active``.
        """
        m, N = rows.z.shape[0], rows.sig.shape[1]
        pts, tms = np.empty((m, N, rows.z.shape[1])), np.empty((m, N))
        count, status = np.zeros(m, dtype=np.int64), np.full(m, -1, dtype=np.int64)
        self.module.rotate(rows.z, rows.t, rows.u, rows.sig, rows.pos, rows.elapsed, rows.lo,
                           rows.hi, rows.tol, rows.aim, rows.other,
                           np.ascontiguousarray(active, dtype=np.bool_), self.periodic, self.lower,
                           self.period, float(h), float(limit), int(bisect), rows.noisy,
                           rows.noise, rows.box_lo, rows.box_hi, rows.valid_lo, rows.valid_hi,
                           rows.nbuf, rows.npos, rows.zm, pts, tms, count, status)
        return pts, tms, count, status


class Rotation:
    """The state of m re-orientations, as contiguous arrays :meth:`LoopKernels.rotate`
    updates in place.

    Attributes
    ----------
    z, zm : ndarray, shape (m, n)
        True and measured states.
    t, elapsed : ndarray, shape (m,)
        Times, and the time spent rotating (in whole integration steps).
    u : ndarray, shape (m, p)
        The rotation inputs.
    sig : ndarray, shape (m, N, q)
        Each rotation's disturbance signal, ``pos`` (m,) its next substep.
    lo, hi : ndarray, shape (m, n)
        The target symbols.
    tol : ndarray, shape (n,)
        Closed-box tolerance of the target test.
    aim : ndarray, shape (m, r)
        Directions of the targets along the ``other`` (r,) dimensions.
    noisy : bool
        Whether :meth:`sense` set a measurement noise.
    """

    def __init__(self, z: Array, t: Array, u: Array, lo: Array, hi: Array, tol: Array,
                 aim: Array, other: np.ndarray, substeps: int, q: int) -> None:
        m, n = np.shape(z)
        self.z, self.zm, self.t, self.u = _own(z), _own(z), _own(t), _own(u)
        self.lo, self.hi, self.tol, self.aim = _own(lo), _own(hi), _own(tol), _own(aim)
        self.other = _own(other, np.int64)
        self.sig = np.zeros((m, substeps, q))
        self.pos = np.full(m, substeps, dtype=np.int64)  # every row draws a signal first
        self.elapsed = np.zeros(m)
        self.sense(np.zeros(n), np.zeros(n), np.zeros(n), np.zeros((0, n)), np.zeros((0, n)),
                   np.zeros((m, 0, n)), np.zeros(m, dtype=np.int64))
        self.noisy = False

    def sense(self, noise: Array, box_lo: Array, box_hi: Array, valid_lo: Array,
              valid_hi: Array, nbuf: Array, npos: np.ndarray) -> None:
        """Measure with noise: its bound ``noise`` (n,), the step's box ``box_lo, box_hi``
        (n,), its valid symbols ``[valid_lo, valid_hi]`` (V, n) (closed, with their
        tolerance), and each row's block of noise draws ``nbuf`` (m, B, n) uniform in
        [0, 1), read from ``npos`` (m,) on."""
        self.noise, self.box_lo, self.box_hi = _own(noise), _own(box_lo), _own(box_hi)
        self.valid_lo, self.valid_hi = _own(valid_lo), _own(valid_hi)
        self.nbuf, self.npos = _own(nbuf), _own(npos, np.int64)
        self.noisy = True


def _own(a: np.ndarray, dtype: type = np.float64) -> np.ndarray:
    """A C-contiguous copy of ``a``, for a kernel to write in place."""
    return np.array(a, dtype=dtype, order="C")


def loop_kernels(dynamics: Dynamics, periodic: np.ndarray, lower: np.ndarray,
                 period: np.ndarray) -> LoopKernels:
    """Compile (or load from the cache) the closed-loop kernels of ``dynamics``.

    Parameters
    ----------
    dynamics : Dynamics
    periodic : ndarray of bool, shape (n,)
    lower, period : ndarray, shape (n,)
        As in :class:`LoopKernels`.

    Returns
    -------
    LoopKernels
    """
    source = step_source(dynamics) + f"\nP, Q = {dynamics.p}, {dynamics.q}\n" + _LOOPS
    return LoopKernels(load_module(source, "loop"), periodic, lower, period)


def problem_kernels(problem: Problem) -> LoopKernels:
    """The closed-loop kernels of ``problem``: its model, folded into its periodic ranges."""
    periodic, lower = problem.periodic, problem.state_lower
    period = np.where(periodic, problem.state_upper - lower, np.inf)
    return loop_kernels(problem.vector_field, periodic, lower, period)
