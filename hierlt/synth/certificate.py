"""The controller certificate of layer 3: every transition re-checked (Lemma 5 of the paper).

:func:`certify` checks every valid symbol's chosen input again with a fresh
reach computation that shares nothing with the refinement's cache, and a
coverage test rebuilt from the stored float boxes alone (:class:`_FloatCoverage`,
independent of the integer coverage of :mod:`hierlt.synth.coverage`): the
reach box must lie in the next cell and meet only valid places there.
``hierltl verify`` runs the same check on a ``synth.h5`` read back from disk.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..problem import Problem
from .coverage import tube_admissible
from .partition import StepController, step_box
from .refine import make_reach

__all__ = ["Certificate", "certify"]


@dataclass(frozen=True)
class Certificate:
    """Result of re-checking one route's controller.

    Attributes
    ----------
    ok : bool
    checked : int
        Valid symbols whose transition was re-checked.
    failures : int
    message : str
    failure : tuple of (int, int), optional
        (step, symbol) of the first failure.
    """

    ok: bool
    checked: int
    failures: int
    message: str
    failure: tuple[int, int] | None = None



class _FloatCoverage:
    """Valid places of one step, rebuilt from the float boxes of its symbols.

    The edges of all symbols along the coverage dimensions form a rectilinear
    grid; every symbol is a union of its cells. A query box meets grid cell
    ``i`` (closed) when ``lo <= e[i+1]`` and ``hi >= e[i]``.
    """

    def __init__(self, step: StepController, dims: list[int], periodic: np.ndarray,
                 box: tuple[np.ndarray, np.ndarray]) -> None:
        self.dims = dims
        self.periodic = periodic[dims]
        self.box_lo, self.box_hi = box[0][dims], box[1][dims]
        lo, hi = step.lower[:, dims], step.upper[:, dims]
        self.edges = [np.unique(np.concatenate([lo[:, i], hi[:, i]])) for i in range(len(dims))]
        self.mask = np.zeros(tuple(len(e) - 1 for e in self.edges), dtype=bool)
        for s in np.flatnonzero(step.valid):
            sl = tuple(slice(np.searchsorted(e, lo[s, i]), np.searchsorted(e, hi[s, i]))
                       for i, e in enumerate(self.edges))
            self.mask[sl] = True

    def _ranges(self, i: int, a: float, b: float) -> list[slice]:
        e = self.edges[i]
        ncell = len(e) - 1
        if self.periodic[i]:
            P = self.box_hi[i] - self.box_lo[i]
            if b - a >= P:
                return [slice(0, ncell)]
            k = np.floor((a - self.box_lo[i]) / P)
            a, b = a - k * P, b - k * P
            slack = 1e-12 * P
            a, b = a - slack, b + slack
            if b > self.box_hi[i]:
                return self._ranges_plain(e, a, self.box_hi[i]) + \
                    self._ranges_plain(e, self.box_lo[i], b - P)
            if a < self.box_lo[i]:
                return self._ranges_plain(e, self.box_lo[i], b) + \
                    self._ranges_plain(e, a + P, self.box_hi[i])
        return self._ranges_plain(e, a, b)

    @staticmethod
    def _ranges_plain(e: np.ndarray, a: float, b: float) -> list[slice]:
        first = max(int(np.searchsorted(e, a, side="left")) - 1, 0)
        last = min(int(np.searchsorted(e, b, side="right")) - 1, len(e) - 2)
        return [slice(first, last + 1)] if last >= first else []

    def covers(self, lo: np.ndarray, hi: np.ndarray) -> bool:
        """True if the box (n,) meets only valid places."""
        per_dim = [self._ranges(i, lo[d], hi[d]) for i, d in enumerate(self.dims)]
        return all(self.mask[sl].all() for sl in itertools.product(*per_dim))


def _malformed(problem: Problem, k: int, step: StepController, cell: Any,
               n_inputs: int) -> tuple[str, int] | None:
    """Why stored step ``k`` cannot be a controller of ``cell`` (ndarray of int, shape (w,)),
    and the symbol to blame; None if it can."""
    box = step_box(problem, cell)
    if not np.array_equal(np.asarray(step.cell), cell):
        return f"step {k} is stored for cell {list(step.cell)}, the route has {cell.tolist()}", 0
    vol = np.prod(step.upper - step.lower, axis=1).sum()
    inside = (step.lower >= box[0] - 1e-12).all() and (step.upper <= box[1] + 1e-12).all()
    if not inside or not np.isclose(vol, np.prod(box[1] - box[0]), rtol=1e-9):
        return f"the symbols of step {k} do not tile its cell", 0
    valid = np.flatnonzero(step.valid)
    if len(valid) == 0:
        return f"step {k} has no valid symbol", 0
    ctrl = step.control[valid]
    if (ctrl < 0).any() or (ctrl >= n_inputs).any():
        return (f"step {k} has a control index outside U_a",
                int(valid[np.flatnonzero((ctrl < 0) | (ctrl >= n_inputs))[0]]))
    return None


def certify(problem: Problem, route: np.ndarray, steps: Sequence[StepController],
            *, reach: Any = None) -> Certificate:
    """Check a route's controller with fresh reach computations.

    For every valid symbol ``s`` of step ``k`` with input ``u = C(s)``, the
    reach box ``R(s, u)`` (recomputed, no cache) must lie in the state space
    and in cell ``sigma_{k+1}``, and meet only valid places of step ``k+1``
    (symbols in ``full`` mode, positions in ``projection`` mode). Every
    place of step 0 must be valid (every symbol in ``full`` mode, every position
    in ``projection`` mode), and each step's symbols must tile its box.

    Parameters
    ----------
    problem : Problem
    route : ndarray of int, shape (r+1, w)
    steps : sequence of StepController
        Steps 0 .. r-1.
    reach : object, optional
        A reach system; by default a new one is built from the problem.

    Returns
    -------
    Certificate
    """
    route = np.asarray(route)
    if len(steps) != len(route) - 1:
        return Certificate(False, 0, 1, f"{len(steps)} steps stored for a route of "
                                        f"{len(route) - 1} steps")
    reach = reach if reach is not None else make_reach(problem)
    cfg = problem.synthesis
    periodic = problem.periodic
    bounded = ~periodic
    inputs = problem.input_values
    dims = list(problem.workspace.axes) if cfg.valid_set == "projection" else \
        list(range(len(problem.state)))
    first = step_box(problem, route[0])
    if cfg.valid_set == "projection":  # every position of sigma_0 has a valid symbol
        start_ok = _FloatCoverage(steps[0], dims, periodic, first).covers(*first)
    else:
        start_ok = bool(steps[0].valid.all())
    if not start_ok:
        return Certificate(False, 0, 1, "the valid set does not cover the first cell", (0, 0))
    checked = 0
    for k, step in enumerate(steps):
        bad_step = _malformed(problem, k, step, route[k], len(inputs))
        if bad_step is not None:
            return Certificate(False, checked, 1, bad_step[0], (k, bad_step[1]))
        valid = np.flatnonzero(step.valid)
        ctrl = step.control[valid]
        if cfg.intersample:
            rlo, rhi, tlo, thi = reach.reach_with_tube(step.lower[valid], step.upper[valid],
                                                       inputs[ctrl])
        else:
            rlo, rhi = reach.reach(step.lower[valid], step.upper[valid], inputs[ctrl])
        tbox = step_box(problem, route[k + 1])
        ok = (rlo[:, bounded] >= tbox[0][bounded]).all(axis=1) & \
             (rhi[:, bounded] <= tbox[1][bounded]).all(axis=1)
        if cfg.intersample:
            ok &= tube_admissible(problem, tlo, thi)
        if k + 1 < len(steps):
            cov = _FloatCoverage(steps[k + 1], dims, periodic, tbox)
            for i in np.flatnonzero(ok):
                ok[i] = cov.covers(rlo[i], rhi[i])
        checked += len(valid)
        if not ok.all():
            bad = int(valid[np.flatnonzero(~ok)[0]])
            return Certificate(False, checked, int((~ok).sum()),
                               f"step {k}, symbol {bad}: the reach box of its input leaves the "
                               f"valid set of the next cell", (k, bad))
    return Certificate(True, checked, 0, f"{checked} transitions re-checked, all inside the "
                                         f"valid sets")
