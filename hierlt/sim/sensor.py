"""The adversary of the closed loop (``simulation.adversarial: true``).

A measurement-error bound (``synthesis.measurement_error``) promises that the
controller works from *any* measured state within the bound and under *any*
disturbance in D, so the simulator can test it against the worst ones, not
only against random noise. At each sample with true state ``z``:

* **the sensor**: the adversary looks at every valid symbol of the step that
  meets the noise box ``z ± simulation.measurement_noise`` (clipped to the
  step's box along the bounded dimensions, where the true state is known to
  lie). Measuring the centre of that intersection makes the controller use
  that symbol's input. It measures the point whose input can put the
  successor least deep into the cells the step may land on;
* **the disturbance**: over the period it holds the corner of D that puts the
  successor of the input in use least deep there.

The depth of a point is its distance to the nearest facet of those cells
(negative outside), judged on the nominal RK4 successor under each constant
corner of D. This is a heuristic worst case, not an exhaustive search: a
controller that passes it is not proven by it, but a controller without the
bound fails it where random noise almost never finds the thin margins.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ..problem import Problem

__all__ = ["MAX_CORNERS", "MAX_POINTS", "Adversary", "NoiseStream", "corners", "depth_in_cells",
           "worst_measurement"]

#: Disturbance corners tried per input at most (all 2^q up to q = 6, else a fixed sample).
MAX_CORNERS = 64
#: Successors the adversary flows at once (bounded memory with many inputs in reach).
MAX_POINTS = 4096


def corners(d_lower: np.ndarray, d_upper: np.ndarray) -> np.ndarray:
    """The constant disturbances the adversary tries: the corners of D, shape (C, q).

    With more than :data:`MAX_CORNERS` corners, a fixed pseudo-random sample of
    that many (the same in every run).
    """
    q = len(d_lower)
    if 2 ** q <= MAX_CORNERS:
        pick = np.array(list(itertools.product((0, 1), repeat=q)), dtype=bool).reshape(2 ** q, q)
    else:
        pick = np.random.default_rng(0).random((MAX_CORNERS, q)) < 0.5
    return np.where(pick, d_upper, d_lower)


def depth_in_cells(points: np.ndarray, cell_lo: np.ndarray, cell_hi: np.ndarray) -> np.ndarray:
    """Depth of points (m, w) among the cells ``[cell_lo, cell_hi]`` (C, w): the distance
    to the nearest facet of the deepest single cell holding it (a facet two cells share
    counts too), negative outside all of them.

    Returns
    -------
    ndarray, shape (m,)
    """
    w = points[:, None, :]
    return np.minimum(w - cell_lo, cell_hi - w).min(axis=2).max(axis=1)


class Adversary:
    """The adversary's view of one problem: nominal successors under the corners of D.

    Parameters
    ----------
    problem : Problem
    wrap : callable
        Folds states (..., n) into the periodic ranges (the simulator's ``wrap``).
    """

    def __init__(self, problem: Problem, wrap: Callable[[np.ndarray], np.ndarray]) -> None:
        self.dyn, self.inputs, self.tau = problem.vector_field, problem.input_values, problem.tau
        self.corners = corners(problem.d_lower, problem.d_upper)
        self.axes = np.asarray(problem.workspace.axes, dtype=np.int64)
        self.wrap = wrap

    def depths(self, z: np.ndarray, ctrls: np.ndarray, target: tuple[np.ndarray, np.ndarray]
               ) -> np.ndarray:
        """Depths (m, C) in the ``target`` cells (bounds (C', w)) of the nominal successors
        of ``z`` (n,) under the control indices ``ctrls`` (m,) and each of the C corners."""
        m, C = len(ctrls), len(self.corners)
        out = np.empty((m, C))
        per = max(1, MAX_POINTS // C)
        for a in range(0, m, per):
            c = ctrls[a:a + per]
            succ = self.dyn.flow(np.repeat(z[None], len(c) * C, 0), np.repeat(self.inputs[c], C, 0),
                                 np.tile(self.corners, (len(c), 1)), self.tau)
            out[a:a + per] = depth_in_cells(self.wrap(succ)[:, self.axes], *target).reshape(len(c), C)
        return out

    def worst_corner(self, z: np.ndarray, ctrl: int, target: tuple[np.ndarray, np.ndarray]
                     ) -> np.ndarray:
        """The corner of D (q,) that puts the successor of ``z`` under ``ctrl`` least deep."""
        return self.corners[int(np.argmin(self.depths(z, np.array([ctrl]), target)[0]))]


def _overlaps(z: np.ndarray, noise: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray,
              lower: np.ndarray, upper: np.ndarray, periodic: np.ndarray, period: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The intersections of the symbols ``[lower, upper]`` (K, n) with the noise box.

    Periodic dimensions shift each symbol by the whole periods that bring it
    nearest to ``z``. Returns ``(lo, hi, ok)``: the intersections (K, n) and
    a (K,) mask of those that have an interior along every noisy dimension.
    """
    per = np.where(periodic, period, 1.0)
    shift = np.where(periodic, per * np.round((z - 0.5 * (lower + upper)) / per), 0.0)
    near_lo = np.where(periodic, z - noise, np.maximum(z - noise, box_lo))
    near_hi = np.where(periodic, z + noise, np.minimum(z + noise, box_hi))
    lo = np.maximum(lower + shift, near_lo)
    hi = np.minimum(upper + shift, near_hi)
    ok = np.where(noise > 0, hi > lo, hi >= lo).all(axis=1)
    return lo, hi, ok


def worst_measurement(z: np.ndarray, noise: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray,
                      lower: np.ndarray, upper: np.ndarray, control: np.ndarray,
                      candidates: np.ndarray, periodic: np.ndarray, period: np.ndarray,
                      depth: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """The measured state the adversary reports for the true state ``z``.

    Parameters
    ----------
    z : ndarray, shape (n,)
        The true state.
    noise : ndarray, shape (n,)
        The bound of the measurement error per state variable.
    box_lo, box_hi : ndarray, shape (n,)
        The step's box (it clips the measurement along the bounded dimensions).
    lower, upper : ndarray, shape (n, K)
        The symbols of the step, one column each (contiguous rows are fastest).
    control : ndarray of int, shape (K,)
        Their control indices.
    candidates : ndarray of int
        The symbols the controller may use (the valid ones).
    periodic, period : ndarray, shape (n,)
        Periodic dimensions and their periods.
    depth : callable
        ``depth(controls)`` -> (m,): the smallest depth of the successor of
        ``z`` under each control index of ``controls`` (m,).

    Returns
    -------
    ndarray, shape (n,)
        A point within ``noise`` of ``z`` (not wrapped); ``z`` itself when no
        valid symbol meets the noise box.
    """
    near = np.asarray(candidates)
    for d in np.flatnonzero(~periodic).tolist():  # a cheap first cut, one column at a time
        near = near[(lower[d][near] <= z[d] + noise[d]) & (upper[d][near] >= z[d] - noise[d])]
    lo, hi, ok = _overlaps(z, noise, box_lo, box_hi, lower[:, near].T, upper[:, near].T,
                           periodic, period)
    idx = np.flatnonzero(ok)
    if not len(idx):
        return z.copy()
    ctrls, first = np.unique(control[near[idx]], return_index=True)
    k = idx[first[int(np.argmin(depth(ctrls)))]]
    return 0.5 * (lo[k] + hi[k])


class NoiseStream:
    """One run's stream of measurement-noise draws, read ahead in blocks.

    ``random(n)`` draw after draw gives the same numbers as one
    ``random((k, n))``, so the blocks do not change what a run measures; the
    compiled re-orientation reads them in place.

    Parameters
    ----------
    rng : numpy.random.Generator
        The run's own noise generator (used by nothing else).
    n : int
        Values per draw.
    block : int
        Draws read ahead at a time.
    """

    def __init__(self, rng: np.random.Generator, n: int, block: int = 256) -> None:
        self.rng, self.n, self.block = rng, n, block
        self.buf = np.empty((0, n))
        self.pos = 0

    def refill(self) -> None:
        """Read the next block (after the current one is used up)."""
        self.buf, self.pos = self.rng.random((self.block, self.n)), 0

    def ready(self) -> None:
        """Make sure the current block has a draw left (read the next one if not)."""
        if self.pos >= len(self.buf):
            self.refill()

    def draw(self) -> np.ndarray:
        """The next draw, uniform in [0, 1), shape (n,)."""
        self.ready()
        self.pos += 1
        return self.buf[self.pos - 1]
