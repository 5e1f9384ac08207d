"""The controller certificate of layer 3: every transition re-checked (Lemma 5 of the paper).

:func:`certify` checks every valid symbol's chosen input again with a fresh
reach computation that shares nothing with the refinement's cache, and a
coverage test rebuilt from the stored float boxes alone (:class:`_FloatCoverage`,
independent of the integer coverage of :mod:`hierlt.synth.coverage`): the
reach box must lie in the next cell and meet only valid places there.
``hierltl verify`` runs the same check on a ``synth.h5`` read back from disk.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..problem import Problem
from .context import make_reach, reach_steps
from .coverage import SummedArea, tube_admissible, unique_rows
from .partition import StepController, step_box
from .steps import Goal, RouteSteps, route_steps, source_pads

__all__ = ["Certificate", "certify", "symbol_margins"]

#: A box's lower and upper corners, each (n,).
Box = tuple[np.ndarray, np.ndarray]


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
        valid = np.flatnonzero(step.valid)
        self.mask = _union(self.edges, lo[valid], hi[valid])
        self.invalid = SummedArea(~self.mask)

    def _ranges(self, i: int, a: np.ndarray, b: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Grid cells of dimension ``i`` met by the intervals ``[a, b]`` (K,): one or two
        ranges ``(first, last)`` (inclusive) per interval, empty where ``last < first``
        (a periodic interval that wraps around the box has two; one of a period or more
        wraps onto every cell)."""
        e = self.edges[i]
        if not self.periodic[i]:
            return [self._plain(e, a, b)]
        lo, hi = self.box_lo[i], self.box_hi[i]
        P = hi - lo
        k = np.floor((a - lo) / P)
        slack = 1e-12 * P
        a, b = a - k * P - slack, b - k * P + slack
        over, under = b > hi, (a < lo) & ~(b > hi)
        one = self._plain(e, np.where(under, lo, a), np.where(over, hi, b))
        two = self._plain(e, np.where(over, lo, a + P), np.where(over, b - P, hi))
        none = ~(over | under)
        return [one, (two[0], np.where(none, two[0] - 1, two[1]))]

    @staticmethod
    def _plain(e: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        first = np.maximum(np.searchsorted(e, a, side="left") - 1, 0)
        last = np.minimum(np.searchsorted(e, b, side="right") - 1, len(e) - 2)
        return first, last

    def covers(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Which boxes meet only valid places: bounds (K, n) -> (K,) of bool."""
        lo, hi = np.atleast_2d(lo), np.atleast_2d(hi)
        ok = np.ones(len(lo), dtype=bool)
        per_dim = [self._ranges(i, lo[:, d], hi[:, d]) for i, d in enumerate(self.dims)]
        for pieces in itertools.product(*per_dim):
            first = np.stack([p[0] for p in pieces], axis=1)
            last = np.stack([p[1] for p in pieces], axis=1)
            met = (last >= first).all(axis=1)
            if met.any():
                ok[met] &= self.invalid.count(first[met], last[met]) == 0
        return ok


def _union(edges: list[np.ndarray], lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The grid cells (between consecutive ``edges`` per dimension) that the boxes
    ``[lo, hi]`` (K, d), whose bounds are edges, cover: a bool array of the grid's shape.

    Each box adds +1 and -1 at the corners of its index range (an inclusion-exclusion
    difference array); the prefix sums along every axis then count the boxes over each
    cell.
    """
    shape = tuple(len(e) - 1 for e in edges)
    first = [np.searchsorted(e, lo[:, i]) for i, e in enumerate(edges)]
    last = [np.searchsorted(e, hi[:, i]) for i, e in enumerate(edges)]
    count = np.zeros(tuple(n + 1 for n in shape), dtype=np.int32)  # K < 2**31 boxes
    for corner in itertools.product((0, 1), repeat=len(edges)):
        at = tuple(b if c else a for a, b, c in zip(first, last, corner, strict=True))
        np.add.at(count, at, -1 if sum(corner) % 2 else 1)
    for axis in range(len(edges)):
        np.cumsum(count, axis=axis, out=count)
    return count[tuple(slice(0, n) for n in shape)] > 0


def _initial_pieces(problem: Problem) -> np.ndarray:
    """Pieces of the initial partition per dimension, shape (n,): 1 along the workspace."""
    split = dict(problem.synthesis.initial_split)
    axes = set(problem.workspace.axes)
    return np.array([1 if i in axes else split.get(s.name, 1)
                     for i, s in enumerate(problem.state)], dtype=np.int64)


def _shapes(step: StepController, n: int) -> str | None:
    """Why the arrays of a step do not describe N symbols of n dimensions; None if they do."""
    N = len(np.asarray(step.valid))
    for name in ("lower", "upper", "level", "index"):
        if np.shape(getattr(step, name)) != (N, n):
            return f"{name} has shape {np.shape(getattr(step, name))}, expected ({N}, {n})"
    for name in ("depth", "valid", "control"):
        if np.shape(getattr(step, name)) != (N,):
            return f"{name} has shape {np.shape(getattr(step, name))}, expected ({N},)"
    return None


def _overlap(level: np.ndarray, index: np.ndarray) -> int | None:
    """A symbol that overlaps another one, or None.

    Two dyadic intervals overlap exactly when the finer one, shifted to the
    coarser level, is the coarser one. When the level vectors of the symbols
    form a chain (every refinement hierlt makes: ``all`` splits every
    dimension, ``longest`` one dimension fixed by the depth), every symbol
    shifted to the levels of a coarser group must miss that group's symbols.
    """
    groups, inverse = unique_rows(level)
    order = np.argsort(groups.sum(axis=1), kind="stable")
    groups = groups[order]
    rank = np.argsort(order)[inverse]
    if (np.diff(groups, axis=0) < 0).any():
        return -1
    for g, lv in enumerate(groups):
        own, later = np.flatnonzero(rank == g), np.flatnonzero(rank > g)
        keys = np.concatenate([index[own], index[later] >> (level[later] - lv)])
        _, ids = unique_rows(keys)
        mine, theirs = ids[:len(own)], ids[len(own):]
        twice = np.flatnonzero(np.bincount(mine)[mine] > 1)
        if twice.size:
            return int(own[twice[-1]])
        hit = np.flatnonzero(np.isin(theirs, mine))
        if hit.size:
            return int(later[hit[0]])
    return None


def _grid_boxes(blo: np.ndarray, bhi: np.ndarray, pieces: np.ndarray, index: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """The float boxes (K, n) of grid indices ``index`` among ``pieces`` per dimension of
    the boxes ``[blo, bhi]`` ((n,) or (K, n)), the last piece closed on ``bhi`` exactly."""
    w = (bhi - blo) / pieces
    return blo + index * w, np.where(index + 1 == pieces, bhi, blo + (index + 1) * w)


def _tiling(problem: Problem, k: int, step: StepController,
            box: tuple[np.ndarray, np.ndarray]) -> tuple[str, int] | None:
    """Why the symbols of step ``k`` do not tile its box exactly on the dyadic grid."""
    init = _initial_pieces(problem)
    level = np.asarray(step.level, dtype=np.int64)
    index = np.asarray(step.index, dtype=np.int64)
    if len(level) == 0:
        return f"step {k} has no symbol", 0
    deep = np.flatnonzero(((level < 0) | (level + np.ceil(np.log2(init)) > 62)).any(axis=1))
    if deep.size:
        return f"step {k}, symbol {deep[0]}: refinement level out of range", int(deep[0])
    pieces = init << level
    out = np.flatnonzero(((index < 0) | (index >= pieces)).any(axis=1))
    if out.size:
        return f"step {k}, symbol {out[0]}: grid index outside its cell", int(out[0])
    lo, hi = _grid_boxes(box[0], box[1], pieces, index)
    moved = np.flatnonzero(((lo != step.lower) | (hi != step.upper)).any(axis=1))
    if moved.size:
        return (f"step {k}, symbol {moved[0]}: its box is not the grid box of its level and "
                f"index", int(moved[0]))
    sums, counts = np.unique(level.sum(axis=1), return_counts=True)
    top = int(sums[-1])
    volume = sum(int(c) << (top - int(s)) for s, c in zip(sums, counts, strict=True))
    if volume != int(np.prod(init)) << top:
        return f"the symbols of step {k} do not tile its cell (volume)", 0
    bad = _overlap(level, index)
    if bad is not None:
        what = "are not a partition made by splits" if bad < 0 else \
            f"overlap at symbol {bad} (a hole elsewhere)"
        return f"the symbols of step {k} {what}", max(bad, 0)
    return None


def _malformed(problem: Problem, k: int, step: StepController, cell: Any,
               n_inputs: int) -> tuple[str, int] | None:
    """Why stored step ``k`` cannot be a controller of ``cell`` (ndarray of int, shape (w,)),
    and the symbol to blame; None if it can."""
    if not np.array_equal(np.asarray(step.cell), cell):
        return f"step {k} is stored for cell {list(step.cell)}, the route has {cell.tolist()}", 0
    shapes = _shapes(step, len(problem.state))
    if shapes is not None:
        return f"step {k}: {shapes}", 0
    bad = _tiling(problem, k, step, step_box(problem, cell))
    if bad is not None:
        return bad
    valid = np.flatnonzero(step.valid)
    ctrl = np.asarray(step.control)[valid]
    wrong = np.flatnonzero((ctrl < 0) | (ctrl >= n_inputs))
    if wrong.size:
        return f"step {k}, symbol {valid[wrong[0]]}: control index outside U_a", int(valid[wrong[0]])
    return None


#: Symbol rows of the steps that :func:`_all_well_formed` checks together (memory: about
#: 0.4 KB a row on the unicycle).
_STACK_ROWS = 1 << 14


def _all_well_formed(problem: Problem, cells: Any, steps: Sequence[StepController],
                     n_inputs: int) -> bool:
    """Whether no step is :func:`_malformed` (``steps[k]`` a controller of ``cells[k]``,
    an int array of shape (S, w)), by the same checks on many steps at once.

    The rows of consecutive steps are stacked, about :data:`_STACK_ROWS` at a time, with
    the step's number as the first key of the overlap test. False when a check fails,
    and also when the stacked form does not apply (the level vectors of the stacked
    steps are not one chain, or the volume counts could overflow int64): the caller
    then runs :func:`_malformed` step by step, which finds and words the first failure.
    On the 0.2 m maze's route (305 steps, 146,064 symbols) it takes 0.06 s against 0.25 s.
    """
    n = len(problem.state)
    if any(not np.array_equal(np.asarray(st.cell), c) or _shapes(st, n) is not None
           or len(st.valid) == 0 for st, c in zip(steps, cells, strict=True)):
        return False
    ends = np.cumsum([len(st.valid) for st in steps])
    a = 0
    while a < len(steps):
        b = max(a + 1, int(np.searchsorted(ends, (ends[a - 1] if a else 0) + _STACK_ROWS)))
        if not _stack_well_formed(problem, cells[a:b], steps[a:b], n_inputs):
            return False
        a = b
    return True


def _stack_well_formed(problem: Problem, cells: Any, steps: Sequence[StepController],
                       n_inputs: int) -> bool:
    """:func:`_all_well_formed` on steps of the right cells and shapes, all stacked."""
    sizes = np.array([len(st.valid) for st in steps])
    sid = np.repeat(np.arange(len(steps)), sizes)
    level = np.concatenate([np.asarray(st.level, dtype=np.int64) for st in steps])
    index = np.concatenate([np.asarray(st.index, dtype=np.int64) for st in steps])
    init = _initial_pieces(problem)
    pieces = init << level      # a level out of range gives 0 (numpy shifts past 63 bits) or
    if ((index < 0) | (index >= pieces)).any():      # trips the guard of the volume's int64
        return False
    boxes = [step_box(problem, c) for c in cells]
    blo, bhi = (np.array([b[i] for b in boxes])[sid] for i in (0, 1))
    lo, hi = _grid_boxes(blo, bhi, pieces, index)   # the bits of _tiling, step by step
    if ((lo != np.concatenate([st.lower for st in steps]))
            | (hi != np.concatenate([st.upper for st in steps]))).any():
        return False
    sums = level.sum(axis=1)
    first = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    top = np.maximum.reduceat(sums, first)
    # Symbols that do not overlap (checked below) count at most prod(init) << top: no
    # int64 overflow below 2**61; larger counts are left to the step-by-step check.
    if top.max() + int(np.prod(init)).bit_length() > 60:
        return False
    volume = np.add.reduceat(np.left_shift(1, top[sid] - sums), first)
    if (volume != int(np.prod(init)) << top).any():
        return False
    if _overlap(np.column_stack([np.zeros_like(sid), level]),
                np.column_stack([sid, index])) is not None:
        return False
    control = np.concatenate([np.asarray(st.control)[np.asarray(st.valid, dtype=bool)]
                              for st in steps])
    return not ((control < 0) | (control >= n_inputs)).any()


class _Target:
    """Where the reach boxes of step ``k`` must land: the cell of the step it leads to,
    meeting only valid places there, or the goal's cells; with ``synthesis.lookahead >
    1`` the cells of the steps ahead (and the goal's), meeting only valid places of the
    step whose cell each part lies in."""

    def __init__(self, problem: Problem, plan: RouteSteps, goal: Goal,
                 coverage: Callable[[int], tuple[Box, _FloatCoverage]], k: int) -> None:
        ahead = plan.ahead(k)
        self.goal, self.bounded = goal, ~problem.periodic
        self.axes = list(problem.workspace.axes)
        self.parts = [coverage(j) for j in ahead if j >= 0]
        self.area = Goal(problem, plan.ahead_cells(k)) if len(ahead) > 1 else None

    def accepts(self, lo: np.ndarray, hi: np.ndarray, pad: Any = 0.0, cover: Any = 0.0
                ) -> np.ndarray:
        """Boxes (K, n) that, grown by ``pad`` ((n,) or (K, n)), lie in the target, and grown
        by ``pad + cover`` meet only valid places there; shape (K,)."""
        if not self.parts:
            return self.goal.contains(lo, hi, pad)
        if self.area is not None:
            return self._accepts_ahead(lo, hi, pad, cover)
        (box, cov), = self.parts
        lo, hi, b = lo - pad, hi + pad, self.bounded
        ok = (lo[:, b] >= box[0][b]).all(axis=1) & (hi[:, b] <= box[1][b]).all(axis=1)
        ok[ok] = cov.covers((lo - cover)[ok], (hi + cover)[ok])
        return ok

    def _accepts_ahead(self, lo: np.ndarray, hi: np.ndarray, pad: Any, cover: Any
                       ) -> np.ndarray:
        assert self.area is not None
        ok = self.area.contains(lo, hi, pad)
        lo, hi, ax = (lo - pad - cover)[ok], (hi + pad + cover)[ok], self.axes
        good = np.ones(len(lo), dtype=bool)
        for box, cov in self.parts:  # each part of a box in a step's cell, on its own
            plo, phi = lo.copy(), hi.copy()
            plo[:, ax] = np.maximum(lo[:, ax], box[0][ax])
            phi[:, ax] = np.minimum(hi[:, ax], box[1][ax])
            meets = (plo[:, ax] <= phi[:, ax]).all(axis=1)
            good[meets] &= cov.covers(plo[meets], phi[meets])
        ok[ok] = good
        return ok


def _coverages(problem: Problem, plan: RouteSteps, steps: Sequence[StepController]
               ) -> Callable[[int], tuple[Box, _FloatCoverage]]:
    """Step ``j`` -> its box and the float coverage of its valid places, each built once."""
    dims = _coverage_dims(problem)

    @functools.cache
    def coverage(j: int) -> tuple[Box, _FloatCoverage]:
        box = step_box(problem, plan.cells[j])
        return box, _FloatCoverage(steps[j], dims, problem.periodic, box)

    return coverage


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
    if route.ndim != 2 or len(route) < 2:
        return Certificate(False, 0, 1, f"a route of shape {route.shape} has no step")
    plan = route_steps(problem.workspace, route, problem.synthesis.lookahead)
    if len(steps) != len(plan):
        return Certificate(False, 0, 1, f"{len(steps)} steps stored for a route of "
                                        f"{len(plan)} steps")
    inputs = problem.input_values
    if not _all_well_formed(problem, plan.cells, steps, len(inputs)):
        for k, step in enumerate(steps):
            bad_step = _malformed(problem, k, step, plan.cells[k], len(inputs))
            if bad_step is not None:
                return Certificate(False, 0, 1, bad_step[0], (k, bad_step[1]))
    reach = reach if reach is not None else make_reach(problem)
    cfg = problem.synthesis
    coverage = _coverages(problem, plan, steps)
    uncovered = _uncovered(problem, plan, steps, coverage)
    if uncovered is not None:
        return Certificate(False, 0, 1, f"the valid set does not cover the {uncovered[1]}",
                           (uncovered[0], 0))
    goal = Goal(problem, plan.goal)
    checked, reached, targets = 0, [], []
    valids = [np.flatnonzero(step.valid) for step in steps]
    fresh = reach_steps(reach, [(s.lower[v], s.upper[v], inputs[s.control[v]])
                                for s, v in zip(steps, valids, strict=True)], cfg.intersample)
    for k, (valid, boxes) in enumerate(zip(valids, fresh, strict=True)):
        rlo, rhi = boxes[:2]
        reached.append((rlo, rhi))
        targets.append(_Target(problem, plan, goal, coverage, k))
        ok = targets[k].accepts(rlo, rhi)
        if cfg.intersample:
            ok &= tube_admissible(problem, *boxes[2:])
        checked += len(valid)
        if not ok.all():
            bad = int(valid[np.flatnonzero(~ok)[0]])
            return Certificate(False, checked, int((~ok).sum()),
                               f"step {k}, symbol {bad}: the reach box of its input leaves the "
                               f"valid set of the next cell", (k, bad))
    robust = _robustness_failure(problem, plan, steps, reach, reached, targets)
    if robust is not None:
        return Certificate(False, checked, 1, robust[1], robust[0])
    recorded = [s.margin for s in steps if np.isfinite(s.margin)]
    shown = f"; smallest margin {min(recorded):.4g} checked" if recorded else ""
    return Certificate(True, checked, 0, f"{checked} transitions re-checked, all inside the "
                                         f"valid sets{shown}")


def _coverage_dims(problem: Problem) -> list[int]:
    """The state dimensions valid places live on: the workspace in projection mode."""
    return list(problem.workspace.axes) if problem.synthesis.valid_set == "projection" else \
        list(range(len(problem.state)))


def _uncovered(problem: Problem, plan: RouteSteps, steps: Sequence[StepController],
               coverage: Callable[[int], tuple[Box, _FloatCoverage]]) -> tuple[int, str] | None:
    """The first step of the source region whose cell is not covered by valid places (its
    cell eroded by the re-orientation drift on the region's boundary), and what it is."""
    from .rotation import rotation_bound

    rot = rotation_bound(problem)
    pad = rot.drift if rot is not None else np.zeros(len(problem.state))
    for k in np.flatnonzero(plan.full).tolist():
        what = "first cell" if len(plan.source) == 1 else \
            f"source region's cell {plan.cells[k].tolist()}"
        if problem.synthesis.valid_set != "projection":
            if not steps[k].valid.all():
                return k, what
            continue
        box, cov = coverage(k)
        plo, phi = source_pads(plan, k, pad, problem.workspace.axes)
        if not cov.covers(box[0] + plo, box[1] - phi)[0]:
            return k, what
    return None


def _robustness_failure(problem: Problem, plan: RouteSteps, steps: Sequence[StepController],
                        reach: Any, reached: Sequence[tuple[np.ndarray, np.ndarray]],
                        targets: Sequence[_Target]) -> tuple[tuple[int, int], str] | None:
    """Re-check ``synthesis.margin``, ``measurement_error``, the re-orientation drift and the
    margins recorded per step; the first failure ((step, symbol), message) or None.

    Every valid symbol, grown by the measurement error within its step's box, is
    re-reached with its input (without a measurement error, ``reached`` holds those
    boxes already: the first pass's ``(lower, upper)`` per step, each (V_k, n)), and
    lands on the first pass's ``targets``. The
    reach box grown by the margin, the drift and the recorded margin beyond the
    required one must lie in the next cell, and grown by the measurement error as well
    it must meet only valid places there.
    """
    from .refine import pads
    from .rotation import rotation_bound

    margin = pads(problem, problem.synthesis.margin)
    error = pads(problem, problem.synthesis.measurement_error)
    rot = rotation_bound(problem)
    drift = rot.drift if rot is not None else np.zeros(len(margin))
    recorded = [s.margin for s in steps]
    if not (margin.any() or error.any() or drift.any() or np.isfinite(recorded).any()):
        return None
    ws = np.zeros(len(margin), dtype=bool)
    ws[list(problem.workspace.axes)] = True
    base = margin[ws].min()
    bounded = ~problem.periodic
    for k, step in enumerate(steps):
        valid = np.flatnonzero(step.valid)
        if error.any():
            box = step_box(problem, plan.cells[k])
            lo = np.where(bounded, np.maximum(step.lower[valid] - error, box[0]),
                          step.lower[valid] - error)
            hi = np.where(bounded, np.minimum(step.upper[valid] + error, box[1]),
                          step.upper[valid] + error)
            rlo, rhi = reach.reach(lo, hi, problem.input_values[step.control[valid]])
        else:
            rlo, rhi = reached[k]
        extra = max(recorded[k] - base, 0.0) * (1 - 1e-9) if np.isfinite(recorded[k]) else 0.0
        cell = margin + drift + extra * ws
        if plan.ahead(k)[-1] < 0 and drift.any():  # the next leg's rotation starts there
            cell = cell + drift + error
        ok = targets[k].accepts(rlo, rhi, cell, error)
        if not ok.all():
            bad = int(valid[np.flatnonzero(~ok)[0]])
            return (k, bad), (f"step {k}, symbol {bad}: the reach box of its input, grown by "
                              f"the margin, measurement error and re-orientation drift, leaves "
                              f"the valid set of the next cell (recorded margin "
                              f"{recorded[k]:.4g})")
    return None


def symbol_margins(problem: Problem, route: np.ndarray, steps: Sequence[StepController],
                   *, reach: Any = None, rounds: int = 40) -> list[np.ndarray]:
    """The margin of every valid symbol, recomputed from the stored float boxes alone.

    The margin of a symbol is the largest ``m`` such that the reach box of its
    input, grown by ``m`` along the workspace dimensions, lies in the cell of the
    step it leads to and meets only valid places there (a step that leads to the
    goal: lies in the goal's cells). It is found by bisection on ``[0, largest cell edge]`` (a lower
    bound within ``2**-rounds`` of that edge); it does not include the pads of
    ``synthesis.margin``, the measurement error or the drift.

    Parameters
    ----------
    problem : Problem
    route : ndarray of int, shape (r+1, w)
    steps : sequence of StepController
        The steps of a controller that :func:`certify` accepts
        (:func:`hierlt.synth.steps.route_steps` orders them).
    reach : object, optional
        A reach system; by default a new one is built from the problem.
    rounds : int

    Returns
    -------
    list of ndarray of float, shape (V_k,)
        Per step, the margins of its valid symbols in their stored order.
    """
    reach = reach if reach is not None else make_reach(problem)
    plan = route_steps(problem.workspace, np.asarray(route), problem.synthesis.lookahead)
    goal = Goal(problem, plan.goal)
    coverage = _coverages(problem, plan, steps)
    ws = np.zeros(len(problem.state))
    ws[list(problem.workspace.axes)] = 1.0
    size = float(np.max(problem.workspace.cell_size))
    out = []
    for k, step in enumerate(steps):
        valid = np.flatnonzero(step.valid)
        rlo, rhi = reach.reach(step.lower[valid], step.upper[valid],
                               problem.input_values[step.control[valid]])
        target = _Target(problem, plan, goal, coverage, k)
        good, bad = np.zeros(len(valid)), np.full(len(valid), size)
        for _ in range(rounds):
            mid = (good + bad) / 2
            ok = target.accepts(rlo, rhi, mid[:, None] * ws)
            good, bad = np.where(ok, mid, good), np.where(ok, bad, mid)
        out.append(good)
    return out
