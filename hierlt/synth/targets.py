"""Where the reach boxes of a route's steps must land: the test of ``ValidSet`` in
Algorithm 1 (Section V of the paper), and the margins by which they land there.

A reach box of step ``k`` must lie, grown by the cell pad (drift, measurement error,
margin), inside the cell of the step it leads to, and meet, grown by the cover pad, only
valid places of that step (:class:`~hierlt.synth.coverage.Coverage`); or lie in the
goal's cells; or, with ``synthesis.lookahead > 1``, in the cells of the next steps,
each part on valid places of its own step (:mod:`hierlt.synth.steps`).
"""

from __future__ import annotations

import functools

import numpy as np

from . import margins
from .context import POINT_TOL, Layer3
from .coverage import Coverage
from .partition import StepPartition
from .steps import Goal, RouteSteps

__all__ = ["Targets"]


class Targets:
    """The targets of the steps of one route, with a coverage per step kept until the
    step changes (:meth:`forget`).

    Parameters
    ----------
    l3 : Layer3
    plan : RouteSteps
        The steps of the route and where each leads.
    steps : list of StepPartition
        The partitions of the steps, shared with the refinement (changed in place).
    """

    def __init__(self, l3: Layer3, plan: RouteSteps, steps: list[StepPartition]) -> None:
        self.l3, self.plan, self.steps = l3, plan, steps
        self.goal = Goal(l3.problem, plan.goal)
        self._areas: dict[int, Goal] = {}  # step -> the cells ahead of it, lookahead > 1
        self._coverage: dict[int, Coverage] = {}
        self._bounded = np.flatnonzero(l3.bounded)  # the dimensions of the cell test

    def forget(self, j: int) -> None:
        """Step ``j``'s partition or valid set changed: its coverage is stale."""
        self._coverage.pop(j, None)

    def coverage(self, k: int) -> Coverage:
        """Coverage of step ``k`` (the target of the steps leading to it), cached until it
        changes."""
        if k not in self._coverage:
            step = self.steps[k]
            self._coverage[k] = Coverage(step, self.l3.grid_dims, self.l3.periodic,
                                         step.box_lower, step.box_upper)
        return self._coverage[k]

    def version(self, k: int) -> int:
        """Grows whenever a valid set that step ``k`` may land on grows."""
        return sum(self.steps[j].version for j in self.plan.ahead(k) if j >= 0)

    def ok(self, k: int, rlo: np.ndarray, rhi: np.ndarray,
           extra: np.ndarray | float | None = None) -> np.ndarray:
        """Validity of reach boxes (K, n) of step ``k`` against the step it leads to: grown by
        the cell pad they lie in its cell, grown by the cover pad they meet only valid places
        there; against the goal, grown by the final pad they lie in the goal's cells.
        ``extra`` (K,), or one float for all, grows them further along the workspace
        dimensions."""
        j, cell, cover = self._pads(k, extra)
        if len(self.plan.ahead(k)) > 1:
            return self._ahead_ok(k, rlo, rhi, cell, cover)
        if j < 0:
            return self.goal.contains(rlo, rhi, cell)
        tgt = self.steps[j]
        return self.coverage(j).padded_ok(rlo, rhi, cell, cover, self._bounded, tgt.box_lower,
                                          tgt.box_upper)

    def _pads(self, k: int, extra: np.ndarray | float | None
              ) -> tuple[int, np.ndarray, np.ndarray]:
        """The step that step ``k`` leads to (-1: the goal) and the cell and cover pads of
        :meth:`ok`, grown by ``extra`` along the workspace dimensions: pads of
        shape (n,) for a float, (K, n) for ``extra`` of shape (K,)."""
        l3 = self.l3
        j = int(self.plan.target[k])
        cell, cover = (l3.cell_pad, l3.cover_pad) if j >= 0 else (l3.final_pad, l3.cover_pad)
        if extra is not None:
            grow = np.multiply.outer(extra, l3.is_ws)
            cell, cover = cell + grow, cover + grow
        return j, cell, cover

    def _ahead_ok(self, k: int, rlo: np.ndarray, rhi: np.ndarray,
                  cell: np.ndarray, cover: np.ndarray) -> np.ndarray:
        """:meth:`ok` against several steps (``synthesis.lookahead > 1``, without
        drift or measurement error, so ``cell`` and ``cover`` are the margin): grown by
        ``cell`` the boxes lie in the cells ahead of step ``k`` (the goal's for -1), and
        grown by ``cover`` their part in each step's cell meets only valid places of that
        step."""
        ahead = self.plan.ahead(k)
        if k not in self._areas:
            self._areas[k] = Goal(self.l3.problem, self.plan.ahead_cells(k))
        ok = self._areas[k].contains(rlo, rhi, cell)
        if not ok.any():
            return ok
        if np.ndim(cover) == 2:
            cover = cover[ok]
        lo, hi, ax = rlo[ok] - cover, rhi[ok] + cover, self.l3.axes
        good = np.ones(len(lo), dtype=bool)
        for j in (j for j in ahead if j >= 0):
            tgt = self.steps[j]
            clo = np.maximum(lo[:, ax], tgt.box_lower[ax])
            chi = np.minimum(hi[:, ax], tgt.box_upper[ax])
            meets = good & (clo <= chi).all(axis=1)
            if meets.any():
                blo, bhi = lo[meets], hi[meets]
                blo[:, ax], bhi[:, ax] = clo[meets], chi[meets]
                good[meets] = self.coverage(j).avoids_invalid(blo, bhi)
        ok[ok] = good
        return ok

    def point_ok(self, k: int, pts: np.ndarray) -> np.ndarray:
        """Necessary condition for validity: the point (with a margin for its own
        integration error) lies in the next cell and on valid places only."""
        e = np.abs(pts)  # POINT_TOL * (1 + |pts|), in place: the arrays are (R * M, n)
        e += 1.0
        e *= POINT_TOL
        return self.ok(k, pts - e, np.add(pts, e, out=e))

    def clearance(self, k: int, rlo: np.ndarray, rhi: np.ndarray) -> np.ndarray:
        """Margin achieved by valid reach boxes (K, n) of step ``k``, shape (K,)
        (:func:`hierlt.synth.margins.clearance`, plus the smallest required margin)."""
        got = margins.clearance(functools.partial(self.ok, k), self._size(), rlo, rhi)
        return got + self.l3.margin[self.l3.axes].min()

    def min_clearance(self, k: int, rlo: np.ndarray, rhi: np.ndarray) -> float:
        """``clearance(k, rlo, rhi).min()`` (:func:`hierlt.synth.margins.min_clearance`)."""
        got = margins.min_clearance(functools.partial(self.ok, k), self._size(), rlo, rhi)
        return got + float(self.l3.margin[self.l3.axes].min())

    def _size(self) -> float:
        """The largest margin a bisection tries: the largest cell size."""
        return float(self.l3.ws.cell_size.max())
