"""Layer 3: abstraction refinement along one route (Algorithm 1 of the paper).

For a route ``sigma_0 ... sigma_r`` of workspace cells, each step ``k < r``
holds a partition of the box ``sigma_k x (other dimensions)`` into symbols.
A symbol is an axis-aligned box kept as integers: per dimension a refinement
``level`` and a position ``index``, so that its width is
``extent / (initial_split * 2**level)``. Integer boxes make the valid-set
coverage test exact: footprints of symbols of any depth are unions of cells
of the finest dyadic grid of the step, and a summed-area table of the
*invalid* fine cells answers "does this reach box meet an invalid place?" in
O(1) per box, vectorized over all boxes.

Validity (``ValidSet`` in the paper): symbol ``s`` of step ``k`` is valid if,
for some input ``u`` (the first in U_a order, as in the paper), the reach box
``R(s, u)`` lies in the state space, inside the next cell ``sigma_{k+1}``,
and meets only valid places of step ``k+1`` -- valid symbols in ``full``
mode, valid positions (some valid symbol over them, any value of the other
dimensions) in ``projection`` mode (the paper's V_2D). Step ``r`` is valid
everywhere.

Beyond the paper, three things keep the work small without changing the
answer:

- Reach boxes are computed lazily, in vectorized rounds: every symbol tries
  its next candidate input in U_a order, and boxes are cached per (symbol,
  input) for the symbols still invalid. Splitting computes only the children,
  and a symbol is rechecked only when the valid set of the next step grew.
- An input is a candidate only if the nominal successor of the symbol's
  centre lands on a valid place: the reach box contains that point, so
  otherwise the box cannot be valid either.
- In ``projection`` mode, a symbol over positions that are all valid already
  is retired (never checked or split again): it cannot enlarge V_2D. The
  route is solved when V_2D covers the first cell, since the system
  re-orients at the first sampling instant as at every other.
"""

from __future__ import annotations

import itertools
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputError
from .problem import Problem

__all__ = [
    "Layer3",
    "StepPartition",
    "StepController",
    "RouteResult",
    "Progress",
    "RefinerState",
    "refine_route",
    "Coverage",
    "tube_admissible",
    "make_reach",
]

log = logging.getLogger(__name__)

_EPS = 1e-9  # relative slack of the fine-grid index maps; always widens the query


@dataclass(frozen=True)
class Progress:
    """A progress report of one route, passed to the ``progress`` callback."""

    iteration: int
    step: int
    steps: int
    symbols: int
    valid: int
    reach_pairs: int
    elapsed: float


class Layer3:
    """Everything about a problem that layer 3 needs, built once.

    Parameters
    ----------
    problem : Problem
        The validated problem.
    reach : object, optional
        Anything with ``reach(lower, upper, inputs)`` (and ``reach_with_tube``
        when ``synthesis.intersample`` is on); by default a
        :class:`hierlt.reach.ReachSystem` built from the problem.
    """

    def __init__(self, problem: Problem, reach: Any = None) -> None:
        self.problem = problem
        cfg = problem.synthesis
        self.config = cfg
        self.n = len(problem.state)
        self.lower = problem.state_lower
        self.upper = problem.state_upper
        self.periodic = problem.periodic
        self.inputs = problem.input_values  # (M, p)
        self.ws = problem.workspace
        self.axes = np.array(self.ws.axes)
        self.is_ws = np.zeros(self.n, dtype=bool)
        self.is_ws[self.axes] = True
        split = dict(cfg.initial_split)
        self.init = np.array([1 if self.is_ws[i] else split.get(s.name, 1)
                              for i, s in enumerate(problem.state)], dtype=np.int64)
        self.grid_dims = self.axes if cfg.valid_set == "projection" else np.arange(self.n)
        self.reach = reach if reach is not None else make_reach(problem)
        self.free = self.ws.free_mask()
        #: Dynamics for the point prefilter (None: compute every reach box).
        self.dynamics = getattr(self.reach, "dynamics", None)
        self.d_mid = (problem.d_lower + problem.d_upper) / 2

    def step_box(self, cell: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of ``cell x (other dimensions)`` in the full state space, shape (n,) each."""
        lo, hi = self.lower.copy(), self.upper.copy()
        clo, chi = self.ws.cell_box(cell)
        lo[self.axes], hi[self.axes] = clo, chi
        return lo, hi


def make_reach(problem: Problem) -> Any:
    """The :class:`hierlt.reach.ReachSystem` of a problem, from its synthesis options."""
    from .dynamics import Dynamics
    from .reach import ReachConfig, ReachSystem

    dyn = Dynamics.from_expressions(problem.state_names, problem.input_names,
                                    problem.disturbance_names, dict(problem.dynamics))
    kw: dict[str, Any] = {"tau": problem.tau, "global_bounds": problem.synthesis.global_bounds}
    if problem.synthesis.substeps is not None:
        kw["substeps"] = problem.synthesis.substeps
    return ReachSystem(dyn, problem.d_lower, problem.d_upper, problem.state_lower,
                       problem.state_upper, ReachConfig(**kw))


@dataclass
class StepPartition:
    """The refined partition of one step of a route, with its reach cache.

    Attributes
    ----------
    cell : tuple of int
        The workspace cell sigma_k.
    box_lower, box_upper : ndarray, shape (n,)
        The step's box in the full state space.
    init : ndarray of int, shape (n,)
        Initial number of pieces per dimension.
    level : ndarray of int, shape (N, n)
        Refinement level of each symbol per dimension.
    index : ndarray of int, shape (N, n)
        Position of each symbol on the grid of its level.
    lower, upper : ndarray, shape (N, n)
        The symbols as float boxes.
    depth : ndarray of int, shape (N,)
        Number of splits from the initial partition.
    valid : ndarray of bool, shape (N,)
    control : ndarray of int, shape (N,)
        Index into U_a of the chosen input, -1 where invalid.
    pending : ndarray of int, shape (K,)
        Symbols that were invalid at the last split, the only ones with a reach
        cache; ``p_live`` tells which of them are still invalid.
    p_lo, p_hi : ndarray, shape (M, K, n)
        Their reach boxes per input (input-major, so a batch is contiguous),
        meaningful where ``p_have``.
    p_have : ndarray of bool, shape (M, K)
    p_ok : ndarray of bool, shape (M, K)
        Intersample admissibility of each (input, symbol).
    p_seen : ndarray of int, shape (K,)
        Version of the target's valid set they were last checked against.
    p_live : ndarray of bool, shape (K,)
    p_pt : ndarray, shape (M, K, n)
        Nominal successors of their centres per input (the prefilter),
        meaningful where ``p_pthave``.
    p_pthave : ndarray of bool, shape (K,)
    version : int
        Bumped whenever the valid set of this step grows.
    """

    cell: tuple[int, ...]
    box_lower: np.ndarray
    box_upper: np.ndarray
    init: np.ndarray
    level: np.ndarray
    index: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    depth: np.ndarray
    valid: np.ndarray
    control: np.ndarray
    pending: np.ndarray
    p_lo: np.ndarray = field(repr=False)
    p_hi: np.ndarray = field(repr=False)
    p_have: np.ndarray = field(repr=False)
    p_ok: np.ndarray = field(repr=False)
    p_seen: np.ndarray = field(repr=False)
    p_live: np.ndarray = field(repr=False)
    p_pt: np.ndarray = field(repr=False)
    p_pthave: np.ndarray = field(repr=False)
    version: int = 0
    refinements: int = 0
    touched: int = 0

    @classmethod
    def initial(cls, cell: Sequence[int], lo: np.ndarray, hi: np.ndarray,
                init: np.ndarray, n_inputs: int) -> StepPartition:
        index = np.array(list(itertools.product(*[range(k) for k in init])), dtype=np.int64)
        N, n = index.shape
        level = np.zeros((N, n), dtype=np.int64)
        blo, bhi = _boxes(lo, hi, init, level, index)
        (pending, p_lo, p_hi, p_have, p_ok, p_seen, p_live, p_pt,
         p_pthave) = _pending(np.arange(N), n_inputs, n)
        return cls(tuple(int(c) for c in cell), lo, hi, init.copy(), level, index, blo, bhi,
                   np.zeros(N, dtype=np.int64), np.zeros(N, dtype=bool),
                   np.full(N, -1, dtype=np.int64), pending, p_lo, p_hi, p_have, p_ok, p_seen,
                   p_live, p_pt, p_pthave)

    @property
    def size(self) -> int:
        return len(self.valid)

    def split(self, max_depth: int, rule: str) -> int:
        """Split every pending symbol below ``max_depth``; return how many were split."""
        rows = np.flatnonzero(self.p_live & (self.depth[self.pending] < max_depth))
        if len(rows) == 0:
            return 0
        which = np.zeros(self.size, dtype=bool)
        which[self.pending[rows]] = True
        lvl, idx, dep = self.level[which], self.index[which], self.depth[which]
        n = lvl.shape[1]
        if rule == "all":
            offsets = np.array(list(itertools.product((0, 1), repeat=n)), dtype=np.int64)
            c_lvl = np.repeat(lvl + 1, len(offsets), axis=0)
            c_idx = np.repeat(idx * 2, len(offsets), axis=0) + np.tile(offsets, (len(idx), 1))
        else:  # longest, relative to the step box: the dimension with the fewest pieces
            d = np.argmin(self.init * (2 ** lvl), axis=1)
            bump = np.zeros_like(lvl)
            bump[np.arange(len(d)), d] = 1
            c_lvl = np.repeat(lvl + bump, 2, axis=0)
            c_idx = np.repeat(idx + bump * idx, 2, axis=0)
            c_idx[1::2] += bump
        nc = len(c_lvl)
        c_lo, c_hi = _boxes(self.box_lower, self.box_upper, self.init, c_lvl, c_idx)
        keep = ~which
        # renumber: kept symbols first, then the children
        new_id = np.cumsum(keep) - 1
        stay = np.flatnonzero(self.p_live & (self.depth[self.pending] >= max_depth))
        old = self.pending[stay]
        M = self.p_lo.shape[0]
        self.level = np.concatenate([self.level[keep], c_lvl])
        self.index = np.concatenate([self.index[keep], c_idx])
        self.lower = np.concatenate([self.lower[keep], c_lo])
        self.upper = np.concatenate([self.upper[keep], c_hi])
        self.depth = np.concatenate([self.depth[keep], np.repeat(dep + 1, nc // len(lvl))])
        self.valid = np.concatenate([self.valid[keep], np.zeros(nc, dtype=bool)])
        self.control = np.concatenate([self.control[keep], np.full(nc, -1, dtype=np.int64)])
        first = int(keep.sum())
        kids = np.arange(first, first + nc)
        p_new = _pending(kids, M, n)
        self.pending = np.concatenate([new_id[old], p_new[0]])
        self.p_lo = np.concatenate([self.p_lo[:, stay], p_new[1]], axis=1)
        self.p_hi = np.concatenate([self.p_hi[:, stay], p_new[2]], axis=1)
        self.p_have = np.concatenate([self.p_have[:, stay], p_new[3]], axis=1)
        self.p_ok = np.concatenate([self.p_ok[:, stay], p_new[4]], axis=1)
        self.p_seen = np.concatenate([self.p_seen[stay], p_new[5]])
        self.p_live = np.concatenate([self.p_live[stay], p_new[6]])
        self.p_pt = np.concatenate([self.p_pt[:, stay], p_new[7]], axis=1)
        self.p_pthave = np.concatenate([self.p_pthave[stay], p_new[8]])
        return len(rows)


def _boxes(lo: np.ndarray, hi: np.ndarray, init: np.ndarray, level: np.ndarray,
           index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Float boxes of integer symbols, two arrays of shape (N, n)."""
    pieces = init * (2 ** level)
    w = (hi - lo) / pieces
    blo = lo + index * w
    bhi = np.where(index + 1 == pieces, hi, lo + (index + 1) * w)  # close the box exactly
    return blo, bhi


def _pending(ids: np.ndarray, M: int, n: int) -> tuple[np.ndarray, ...]:
    K = len(ids)
    return (ids, np.empty((M, K, n)), np.empty((M, K, n)), np.zeros((M, K), dtype=bool),
            np.ones((M, K), dtype=bool), np.full(K, -1, dtype=np.int64),
            np.ones(K, dtype=bool), np.empty((M, K, n)), np.zeros(K, dtype=bool))


@dataclass(frozen=True)
class StepController:
    """The controller of one step, without the refinement caches.

    Attributes
    ----------
    cell : tuple of int
        The workspace cell sigma_k.
    lower, upper : ndarray, shape (N, n)
        The symbols.
    level, index : ndarray of int, shape (N, n)
        Their integer description (see :class:`StepPartition`).
    depth : ndarray of int, shape (N,)
    valid : ndarray of bool, shape (N,)
    control : ndarray of int, shape (N,)
        Index into U_a, -1 where invalid.
    """

    cell: tuple[int, ...]
    lower: np.ndarray
    upper: np.ndarray
    level: np.ndarray
    index: np.ndarray
    depth: np.ndarray
    valid: np.ndarray
    control: np.ndarray

    @property
    def size(self) -> int:
        return len(self.valid)

    @classmethod
    def of(cls, step: StepPartition) -> StepController:
        return cls(step.cell, step.lower, step.upper, step.level, step.index, step.depth,
                   step.valid, step.control)


class Coverage:
    """Exact test "the box meets only valid places" against one step's partition.

    The valid footprints (over ``dims``) are painted on the finest dyadic grid
    of the step; a summed-area table of the invalid fine cells counts, for a
    batch of boxes, the invalid fine cells each box meets (closed boxes; a box
    that touches a fine cell's facet counts as meeting it).

    Parameters
    ----------
    step : StepPartition or None
        ``None`` means the final cell: everything is valid.
    dims : ndarray of int
        The state dimensions the coverage lives on.
    periodic : ndarray of bool, shape (n,)
    """

    def __init__(self, step: StepPartition | None, dims: np.ndarray, periodic: np.ndarray,
                 lo: np.ndarray, hi: np.ndarray) -> None:
        self.dims = dims
        self.lo, self.hi = lo[dims], hi[dims]
        self.periodic = periodic[dims]
        if step is None:
            self.res = np.ones(len(dims), dtype=np.int64)
            self.sat = np.zeros((2,) * len(dims), dtype=np.int64)
            return
        lvl = step.level[:, dims]
        top = lvl.max(axis=0)
        init = step.init[dims]
        self.init_dims = init
        self.res = init * (2 ** top)
        if np.prod(self.res) > 2**26:
            raise InputError(f"valid-set grid of cell {list(step.cell)} would need "
                             f"{int(np.prod(self.res))} fine cells; lower synthesis.max_depth")
        mask = np.zeros(tuple(self.res), dtype=bool)
        v_lvl, v_idx = lvl[step.valid], step.index[step.valid][:, dims]
        for L in np.unique(v_lvl, axis=0):
            sel = (v_lvl == L).all(axis=1)
            coarse = np.zeros(tuple(init * (2 ** L)), dtype=bool)
            coarse[tuple(v_idx[sel].T)] = True
            for ax, f in enumerate(2 ** (top - L)):
                if f > 1:
                    coarse = np.repeat(coarse, f, axis=ax)
            mask |= coarse
        sat = (~mask).astype(np.int64)
        for ax in range(sat.ndim):
            sat = np.cumsum(sat, axis=ax)
        self.sat = np.pad(sat, [(1, 0)] * sat.ndim)

    def complete(self) -> bool:
        """True if every place of the step is valid."""
        return bool(self.sat[(-1,) * self.sat.ndim] == 0)

    def covered(self, level: np.ndarray, index: np.ndarray) -> np.ndarray:
        """True where the footprint of a symbol (integer form, (K, n)) is all valid.

        The footprint is the exact block of fine cells of the symbol (its
        interior), unlike :meth:`clear`, which treats boxes as closed.
        """
        if len(level) == 0:
            return np.zeros(0, dtype=bool)
        top = np.log2(self.res // self.init_dims).astype(np.int64)
        f = 2 ** (top - level[:, self.dims])
        a = index[:, self.dims] * f
        return self._count(a, a + f - 1) == 0

    def _count(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Invalid fine cells in index boxes [a, b] (inclusive), shapes (K, d) -> (K,)."""
        total = np.zeros(len(a), dtype=np.int64)
        d = a.shape[1]
        for corner in itertools.product((0, 1), repeat=d):
            idx = tuple(np.where(c, b[:, i] + 1, a[:, i]) for i, c in enumerate(corner))
            sign = (-1) ** (d - sum(corner))
            total += sign * self.sat[idx]
        return total

    def clear(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """True where the boxes meet no invalid place.

        Parameters
        ----------
        lo, hi : ndarray, shape (K, n)
            Boxes in the full state space, already checked to lie inside the
            step's box along the non-periodic grid dimensions.

        Returns
        -------
        ndarray of bool, shape (K,)
        """
        K = len(lo)
        if K == 0 or (self.res == 1).all() and self.sat[(-1,) * self.sat.ndim] == 0:
            return np.ones(K, dtype=bool)
        h = (self.hi - self.lo) / self.res
        a = np.ceil((lo[:, self.dims] - self.lo) / h - _EPS).astype(np.int64) - 1
        b = np.floor((hi[:, self.dims] - self.lo) / h + _EPS).astype(np.int64)
        # Ranges per dimension: up to two (a wrapped periodic range), as [start, stop] pairs.
        ranges: list[list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = []
        for i in range(len(self.dims)):
            r = self.res[i]
            ai, bi = a[:, i], b[:, i]
            if not self.periodic[i]:
                ranges.append([(np.clip(ai, 0, r - 1), np.clip(bi, 0, r - 1),
                                np.ones(K, dtype=bool))])
                continue
            full = bi - ai + 1 >= r
            shift = np.floor_divide(ai, r) * r
            ai, bi = ai - shift, bi - shift  # ai in [0, r)
            wraps = ~full & (bi >= r)
            first = (np.where(full, 0, ai), np.where(full | wraps, r - 1, bi), np.ones(K, bool))
            second = (np.zeros(K, dtype=np.int64), np.clip(bi - r, 0, r - 1), wraps)
            ranges.append([first, second])
        bad = np.zeros(K, dtype=np.int64)
        for combo in itertools.product(*ranges):
            use = np.logical_and.reduce([c[2] for c in combo])
            if not use.any():
                continue
            aa = np.stack([c[0] for c in combo], axis=1)[use]
            bb = np.stack([c[1] for c in combo], axis=1)[use]
            bad[use] += self._count(aa, bb)
        return bad == 0


@dataclass(frozen=True)
class RouteResult:
    """The outcome of Algorithm 1 on one route (a result, also when it failed).

    Attributes
    ----------
    route : ndarray of int, shape (r+1, w)
    steps : list of StepController
        Controllers of steps 0 .. r-1.
    success : bool
    status : str
        ``solved``, ``max_iterations``, ``time_limit``, ``max_depth`` or ``stuck``.
    message : str
    iterations : int
    reach_pairs : int
    seconds : float
    empty_steps : tuple of int
        Steps whose valid set was empty when the run stopped.
    alternative : int
        Which route of the pair this is: 0 the shortest, k the k-th
        alternative tried by plan revision.
    """

    route: np.ndarray
    steps: list[StepController]
    success: bool
    status: str
    message: str
    iterations: int
    reach_pairs: int
    seconds: float
    empty_steps: tuple[int, ...] = ()
    alternative: int = 0

    @property
    def symbols(self) -> int:
        return sum(s.size for s in self.steps)

    @property
    def valid_symbols(self) -> int:
        return sum(int(s.valid.sum()) for s in self.steps)


@dataclass(frozen=True)
class RefinerState:
    """A resumable snapshot of Algorithm 1, taken between two iterations.

    The reach caches are not kept: on resume, the invalid symbols of the
    steps already visited are known to be invalid against the current valid
    sets (that is the loop invariant), and their reach boxes are recomputed
    only if a target grows. So a resumed run makes the same decisions as an
    uninterrupted one.

    Attributes
    ----------
    route : ndarray of int, shape (r+1, w)
    k : int
        The step the outer loop of Algorithm 1 is at (its valid set computed).
    iterations, clock, reach_pairs : int
    seconds : float
        Time spent before the snapshot.
    steps : list of dict
        Per step: ``level``, ``index``, ``depth``, ``valid``, ``control``
        arrays and the ``refinements``, ``touched`` and ``version`` counters.
    """

    route: np.ndarray
    k: int
    iterations: int
    clock: int
    reach_pairs: int
    seconds: float
    steps: list[dict[str, Any]]

    def to_payload(self) -> dict[str, Any]:
        return {"route": self.route, "k": self.k, "iterations": self.iterations,
                "clock": self.clock, "reach_pairs": self.reach_pairs, "seconds": self.seconds,
                "steps": {f"{i:04d}": dict(st) for i, st in enumerate(self.steps)}}

    @classmethod
    def from_payload(cls, tree: dict[str, Any]) -> RefinerState:
        steps = [tree["steps"][key] for key in sorted(tree["steps"])
                 if isinstance(tree["steps"][key], dict)]
        return cls(np.asarray(tree["route"]), int(tree["k"]), int(tree["iterations"]),
                   int(tree["clock"]), int(tree["reach_pairs"]), float(tree["seconds"]),
                   [{key: st[key] for key in _STATE_KEYS} for st in steps])


_STATE_KEYS = ("level", "index", "depth", "valid", "control", "refinements", "touched", "version")


class _Refiner:
    """State of Algorithm 1 on one route."""

    def __init__(self, l3: Layer3, route: np.ndarray) -> None:
        self.l3 = l3
        self.route = np.asarray(route, dtype=np.int64)
        M = len(l3.inputs)
        self.steps = []
        for cell in self.route[:-1]:
            lo, hi = l3.step_box(cell)
            self.steps.append(StepPartition.initial(cell, lo, hi, l3.init, M))
        self.final_box = l3.step_box(self.route[-1])
        self._coverage: dict[int, Coverage] = {}
        self.reach_pairs = 0
        self.point_pairs = 0
        self.clock = 0

    def coverage(self, k: int) -> Coverage:
        """Coverage of step ``k`` (the target of step ``k-1``), cached until it changes."""
        if k not in self._coverage:
            step = self.steps[k] if k < len(self.steps) else None
            lo, hi = (step.box_lower, step.box_upper) if step else self.final_box
            self._coverage[k] = Coverage(step, self.l3.grid_dims, self.l3.periodic, lo, hi)
        return self._coverage[k]

    def _compute(self, step: StepPartition, rows: np.ndarray, m: np.ndarray) -> None:
        """Fill the reach cache of pending rows ``rows`` for inputs ``m`` (one each)."""
        ids = step.pending[rows]
        u = self.l3.inputs[m]
        lo, hi = step.lower[ids], step.upper[ids]
        if self.l3.config.intersample:
            rlo, rhi, tlo, thi = self.l3.reach.reach_with_tube(lo, hi, u)
            step.p_ok[m, rows] = tube_admissible(self.l3.problem, tlo, thi)
        else:
            rlo, rhi = self.l3.reach.reach(lo, hi, u)
        step.p_lo[m, rows], step.p_hi[m, rows] = rlo, rhi
        step.p_have[m, rows] = True
        self.reach_pairs += len(rows)

    def _centre_successors(self, step: StepPartition, rows: np.ndarray) -> np.ndarray:
        """Nominal successors of the centres of pending rows under every input, (M, K, n)."""
        from .reach import flow

        assert self.l3.dynamics is not None
        ids = step.pending[rows]
        M, K = len(self.l3.inputs), len(ids)
        z = np.tile((step.lower[ids] + step.upper[ids]) / 2, (M, 1))
        u = np.repeat(self.l3.inputs, K, axis=0)
        d = np.broadcast_to(self.l3.d_mid, (M * K, len(self.l3.d_mid)))
        self.point_pairs += M * K
        return flow(self.l3.dynamics, z, u, d, self.l3.problem.tau).reshape(M, K, -1)

    def point_ok(self, k: int, pts: np.ndarray) -> np.ndarray:
        """Necessary condition for validity: the point (with a margin for its own
        integration error) lies in the next cell and on valid places only."""
        e = 1e-6 * (1.0 + np.abs(pts))
        return self.target_ok(k, pts - e, pts + e)

    def _depth(self, k: int, rlo: np.ndarray, rhi: np.ndarray) -> np.ndarray:
        """How deep reach boxes (K, n) lie inside the next cell: the smallest margin to its
        facets over the workspace dimensions, relative to the cell size, shape (K,)."""
        tlo, thi = self.final_box if k + 1 == len(self.steps) else (
            self.steps[k + 1].box_lower, self.steps[k + 1].box_upper)
        ax = self.l3.axes
        size = thi[ax] - tlo[ax]
        return np.minimum((rlo[:, ax] - tlo[ax]) / size, (thi[ax] - rhi[:, ax]) / size).min(axis=1)

    def target_version(self, k: int) -> int:
        return self.steps[k + 1].version if k + 1 < len(self.steps) else 0

    def target_ok(self, k: int, rlo: np.ndarray, rhi: np.ndarray) -> np.ndarray:
        """Validity of reach boxes (K, n) of step ``k`` against step ``k+1``."""
        l3 = self.l3
        tgt = self.steps[k + 1] if k + 1 < len(self.steps) else None
        tlo, thi = (tgt.box_lower, tgt.box_upper) if tgt else self.final_box
        bounded = ~l3.periodic
        ok = (rlo[:, bounded] >= tlo[bounded]).all(axis=1) & \
             (rhi[:, bounded] <= thi[bounded]).all(axis=1)
        if tgt is not None and ok.any():
            ok[ok] = self.coverage(k + 1).clear(rlo[ok], rhi[ok])
        return ok

    def valid_set(self, k: int) -> bool:
        """Update V(sigma_k); True if it grew.

        Only pending symbols not yet checked against the current valid set of
        step k+1 are looked at. Each input is a candidate unless the nominal
        successor of the symbol's centre already misses the valid places (the
        reach box contains that successor, so it would miss them too). Then, in
        rounds, every symbol tries its next candidate input in U_a order, all
        symbols' reach boxes of a round in one batch, so each symbol gets the
        first valid input, as in the paper.
        """
        step = self.steps[k]
        version = self.target_version(k)
        rows = np.flatnonzero(step.p_live & (step.p_seen != version))
        step.p_seen[rows] = version
        if len(rows) == 0:
            return False
        M = len(self.l3.inputs)
        if self.l3.dynamics is not None:
            need = rows[~step.p_pthave[rows]]
            if len(need):
                step.p_pt[:, need] = self._centre_successors(step, need)
                step.p_pthave[need] = True
            pts = step.p_pt[:, rows].reshape(-1, self.l3.n)
            cand = self.point_ok(k, pts).reshape(M, len(rows)).T  # (R, M)
        else:
            cand = np.ones((len(rows), M), dtype=bool)
        choice = np.full(len(rows), -1)
        robust = self.l3.config.control == "robust"
        depth = np.full(len(rows), -np.inf)
        while True:
            live = cand.any(axis=1)
            if not live.any():
                break
            idx = np.flatnonzero(live)
            m = np.argmax(cand[idx], axis=1)
            r = rows[idx]
            todo = ~step.p_have[m, r]
            if todo.any():
                self._compute(step, r[todo], m[todo])
            rlo, rhi = step.p_lo[m, r], step.p_hi[m, r]
            ok = self.target_ok(k, rlo, rhi) & step.p_ok[m, r]
            cand[idx, m] = False
            if robust:  # every valid input is looked at; keep the deepest inside sigma_{k+1}
                better = ok & (self._depth(k, rlo, rhi) > depth[idx])
                choice[idx[better]] = m[better]
                depth[idx[better]] = self._depth(k, rlo[better], rhi[better])
            else:  # the first valid input in U_a order, as in the paper
                choice[idx[ok]] = m[ok]
                cand[idx[ok]] = False
        hit = choice >= 0
        if not hit.any():
            return False
        ids = step.pending[rows[hit]]
        step.valid[ids] = True
        step.control[ids] = choice[hit]
        step.p_live[rows[hit]] = False
        step.version += 1
        self._coverage.pop(k, None)
        if self.l3.config.valid_set == "projection":
            # A symbol over positions that are all valid already cannot enlarge V_2D:
            # never check or split it again.
            alive = np.flatnonzero(step.p_live)
            ids = step.pending[alive]
            step.p_live[alive[self.coverage(k).covered(step.level[ids], step.index[ids])]] = False
        return True

    def snapshot(self, k: int, iterations: int, seconds: float) -> RefinerState:
        steps = [{"level": st.level.astype(np.int8), "index": st.index, "depth": st.depth,
                  "valid": st.valid, "control": st.control, "refinements": st.refinements,
                  "touched": st.touched, "version": st.version} for st in self.steps]
        return RefinerState(self.route, k, iterations, self.clock, self.reach_pairs, seconds,
                            steps)

    def restore(self, state: RefinerState) -> None:
        M, n = len(self.l3.inputs), self.l3.n
        for step, saved in zip(self.steps, state.steps, strict=True):
            step.level = np.asarray(saved["level"], dtype=np.int64)
            step.index = np.asarray(saved["index"], dtype=np.int64)
            step.lower, step.upper = _boxes(step.box_lower, step.box_upper, step.init,
                                            step.level, step.index)
            step.depth = np.asarray(saved["depth"], dtype=np.int64)
            step.valid = np.asarray(saved["valid"], dtype=bool).copy()
            step.control = np.asarray(saved["control"], dtype=np.int64).copy()
            step.refinements, step.touched = int(saved["refinements"]), int(saved["touched"])
            step.version = int(saved["version"])
            (step.pending, step.p_lo, step.p_hi, step.p_have, step.p_ok, step.p_seen,
             step.p_live, step.p_pt, step.p_pthave) = _pending(np.flatnonzero(~step.valid), M, n)
        for l, step in enumerate(self.steps):
            if l >= state.k:  # visited: its invalid symbols are invalid against the current targets
                step.p_seen[:] = self.target_version(l)
            if self.l3.config.valid_set == "projection" and step.valid.any():
                ids = step.pending
                step.p_live &= ~self.coverage(l).covered(step.level[ids], step.index[ids])
        self.clock, self.reach_pairs = state.clock, state.reach_pairs

    def pick(self, k: int) -> int | None:
        """The oldest among the least refined steps k..r-1 that still have invalid symbols."""
        best, key = None, None
        for j in range(k, len(self.steps)):
            s = self.steps[j]
            if not (s.p_live & (s.depth[s.pending] < self.l3.config.max_depth)).any():
                continue
            cand = (s.refinements, s.touched)
            if key is None or cand < key:
                best, key = j, cand
        return best

    def refine(self, j: int) -> None:
        step = self.steps[j]
        step.split(self.l3.config.max_depth, self.l3.config.split)
        step.refinements += 1
        self.clock += 1
        step.touched = self.clock
        self._coverage.pop(j, None)


def refine_route(
    l3: Layer3,
    route: np.ndarray,
    *,
    max_iterations: int | None = None,
    deadline: float | None = None,
    progress: Callable[[Progress], None] | None = None,
    resume: RefinerState | None = None,
    checkpoint: Callable[[RefinerState], None] | None = None,
    checkpoint_every: float = 30.0,
) -> RouteResult:
    """Run Algorithm 1 on one route.

    Parameters
    ----------
    l3 : Layer3
        The problem's layer-3 context.
    route : ndarray of int, shape (r+1, w)
        Cells sigma_0 .. sigma_r (a stay is two equal cells).
    max_iterations : int, optional
        Refinement budget (default ``synthesis.max_iterations``).
    deadline : float, optional
        ``time.monotonic()`` value after which the run stops with status ``time_limit``.
    progress : callable, optional
        Called with a :class:`Progress` after every iteration.
    resume : RefinerState, optional
        Continue from this snapshot (of the same route and problem).
    checkpoint : callable, optional
        Called with a :class:`RefinerState` every ``checkpoint_every`` seconds.
    checkpoint_every : float
        Seconds between two checkpoints.

    Returns
    -------
    RouteResult
        ``success`` is True when ``V(sigma_0) = P_a(sigma_0)``.
    """
    budget = l3.config.max_iterations if max_iterations is None else max_iterations
    R = _Refiner(l3, route)
    r = len(R.steps)
    iterations, first = 0, r - 1
    if resume is not None:
        if not np.array_equal(resume.route, R.route) or len(resume.steps) != r:
            raise InputError("the checkpoint belongs to another route")
        R.restore(resume)
        iterations, first = resume.iterations, resume.k
    t0 = time.perf_counter() - (resume.seconds if resume is not None else 0.0)
    last_save = time.perf_counter()
    status, message = "solved", "the valid set covers the first cell"

    def report(k: int) -> None:
        if progress is not None:
            progress(Progress(iterations, k, r, sum(s.size for s in R.steps),
                              sum(int(s.valid.sum()) for s in R.steps), R.reach_pairs,
                              time.perf_counter() - t0))

    def done(k: int) -> bool:
        s = R.steps[k]
        if k > 0:
            return bool(s.valid.any())
        if l3.config.valid_set == "projection":  # V_2D(sigma_0) covers the cell
            return R.coverage(0).complete()
        return bool(s.valid.all())

    for k in range(first, -1, -1):
        if resume is None or k < first:
            R.clock += 1
            R.steps[k].touched = R.clock
            R.valid_set(k)
            report(k)
        while not done(k):
            if checkpoint is not None and time.perf_counter() - last_save > checkpoint_every:
                checkpoint(R.snapshot(k, iterations, time.perf_counter() - t0))
                last_save = time.perf_counter()
            if iterations >= budget:
                status, message = "max_iterations", f"ran out of {budget} iterations"
                break
            if deadline is not None and time.monotonic() > deadline:
                status, message = "time_limit", "ran out of time"
                break
            if sum(s.size for s in R.steps) > l3.config.max_symbols:
                status, message = "max_symbols", (f"the partition exceeds synthesis.max_symbols "
                                                   f"= {l3.config.max_symbols}")
                break
            j = R.pick(k)
            if j is None:
                status, message = "max_depth", (f"every invalid symbol of steps {k}..{r - 1} "
                                                f"is at synthesis.max_depth")
                break
            R.refine(j)
            iterations += 1
            for l in range(j, k - 1, -1):
                grew = R.valid_set(l)
                if not grew and l < j:
                    break  # nothing upstream can change
            report(k)
        if status != "solved":
            break
    empty = tuple(k for k, s in enumerate(R.steps) if not s.valid.any())
    return RouteResult(R.route, [StepController.of(s) for s in R.steps], status == "solved",
                       status, message, iterations, R.reach_pairs, time.perf_counter() - t0, empty)


#: Tolerance of the intersample check, relative to the cell size (or the range of a
#: non-workspace dimension): closer contacts count as touching, not entering. Outward
#: rounding alone pushes an enclosure of a trajectory that starts on a facet past it.
TOUCH = 1e-9


def tube_admissible(problem: Problem, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Intersample check: trajectory enclosures stay in Z and enter no obstacle cell.

    Z is closed and obstacle cells are open: touching a wall is allowed, as in
    the closed-loop simulation; contacts within :data:`TOUCH` count as touching.

    Parameters
    ----------
    problem : Problem
    lo, hi : ndarray, shape (K, n)
        Enclosures of the trajectories over [0, tau].

    Returns
    -------
    ndarray of bool, shape (K,)
    """
    ws = problem.workspace
    axes = list(ws.axes)
    scale = problem.state_upper - problem.state_lower
    scale[axes] = ws.cell_size
    tol = TOUCH * scale
    bounded = ~problem.periodic
    ok = (lo[:, bounded] >= problem.state_lower[bounded] - tol[bounded]).all(axis=1) & \
         (hi[:, bounded] <= problem.state_upper[bounded] + tol[bounded]).all(axis=1)
    # cells whose open interior meets the enclosure shrunk by the tolerance
    size, origin = ws.cell_size, np.array(ws.lower)
    a = np.floor((lo[:, axes] + tol[axes] - origin) / size).astype(np.int64)
    b = np.ceil((hi[:, axes] - tol[axes] - origin) / size).astype(np.int64) - 1
    cells = np.array(ws.cells)
    a, b = np.clip(a, 0, cells - 1), np.clip(b, 0, cells - 1)
    empty = (b < a).any(axis=1)  # thinner than the tolerance: it only touches
    b = np.maximum(a, b)
    blocked = (~ws.free_mask()).astype(np.int64)
    for ax in range(blocked.ndim):
        blocked = np.cumsum(blocked, axis=ax)
    sat = np.pad(blocked, [(1, 0)] * blocked.ndim)
    d = a.shape[1]
    count = np.zeros(len(lo), dtype=np.int64)
    for corner in itertools.product((0, 1), repeat=d):
        idx = tuple(np.where(c, b[:, i] + 1, a[:, i]) for i, c in enumerate(corner))
        count += (-1) ** (d - sum(corner)) * sat[idx]
    return ok & ((count == 0) | empty)
