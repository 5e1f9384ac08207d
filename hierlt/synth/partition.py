"""The refined partition of one step of a route (Section V of the paper, Algorithm 1).

Layer 3 partitions the box ``sigma_k x (other dimensions)`` of each step ``k``
of a route into symbols. A symbol is an axis-aligned box kept as integers: per
dimension a refinement ``level`` and a position ``index``, so that its width is
``extent / (initial_split * 2**level)``. :class:`StepPartition` is the
partition during the refinement, with the reach cache of its invalid symbols
(:class:`PendingCache`); :class:`StepController` is the finished controller of
the step, the valid symbols and their inputs.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..problem import Problem

__all__ = ["step_box", "PendingCache", "StepPartition", "StepController"]


def step_box(problem: Problem, cell: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of ``cell x (other dimensions)`` in the full state space, shape (n,) each."""
    lo, hi = problem.state_lower.copy(), problem.state_upper.copy()
    clo, chi = problem.workspace.cell_box(cell)
    axes = list(problem.workspace.axes)
    lo[axes], hi[axes] = clo, chi
    return lo, hi


def _slots(M: int, K: int) -> type:
    """The integer type of the slots of M inputs of K symbols: a slot per pair at most."""
    return np.int32 if M * K < 2**31 else np.int64


@dataclass
class PendingCache:
    """The reach cache of a step's pending symbols (K of them, M inputs, n dimensions).

    A round computes a few of the M boxes of a symbol (about a tenth on the mazes), so the
    boxes are kept in a pool, in the order they were computed, and ``slot`` tells where.

    Attributes
    ----------
    ids : ndarray of int, shape (K,)
        Symbols that were invalid at the last split, the only ones with a reach
        cache; ``live`` tells which of them are still invalid.
    slot : ndarray of int32 (int64 from 2**31 pairs), shape (M, K)
        Where the reach box of each (input, symbol) is in the pool, -1 where none is.
    have : ndarray of bool, shape (M, K)
        ``slot >= 0``.
    ok : ndarray of bool, shape (M, K)
        Intersample admissibility of each (input, symbol).
    seen : ndarray of int, shape (K,)
        Version of the target's valid set they were last checked against.
    live : ndarray of bool, shape (K,)
    lo, hi : ndarray, shape (capacity, n)
        The pool of reach boxes; its first ``count`` rows are in use.
    count : int
    """

    ids: np.ndarray
    slot: np.ndarray = field(repr=False)
    have: np.ndarray = field(repr=False)
    ok: np.ndarray = field(repr=False)
    seen: np.ndarray = field(repr=False)
    live: np.ndarray = field(repr=False)
    lo: np.ndarray = field(repr=False)
    hi: np.ndarray = field(repr=False)
    count: int = 0

    @classmethod
    def empty(cls, ids: np.ndarray, M: int, n: int) -> PendingCache:
        """A cache of the symbols ``ids`` with nothing computed yet, all live."""
        K = len(ids)
        return cls(ids, np.full((M, K), -1, dtype=_slots(M, K)), np.zeros((M, K), dtype=bool),
                   np.ones((M, K), dtype=bool), np.full(K, -1, dtype=np.int64),
                   np.ones(K, dtype=bool), np.empty((0, n)), np.empty((0, n)))

    def __len__(self) -> int:
        return len(self.ids)

    def boxes(self, m: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The cached reach boxes of inputs ``m`` and rows ``rows`` (L,), where ``have``:
        bounds (L, n)."""
        at = self.slot[m, rows]
        return self.lo[at], self.hi[at]

    def _capacity(self, boxes: int) -> int:
        """The pool's rows once ``boxes`` more are stored: it doubles, a copy per doubling."""
        end = self.count + boxes
        return len(self.lo) if end <= len(self.lo) else max(end, 2 * len(self.lo), 1024)

    def growth(self, boxes: int) -> int:
        """Bytes that storing ``boxes`` more boxes allocates (the new pool, 0 when they fit)."""
        cap = self._capacity(boxes)
        return 0 if cap == len(self.lo) else 2 * cap * self.lo.shape[1] * self.lo.itemsize

    def store(self, m: np.ndarray, rows: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        """Cache the reach boxes (L, n) of inputs ``m`` and rows ``rows`` (L,), none cached."""
        end = self.count + len(rows)
        cap = self._capacity(len(rows))
        if cap > len(self.lo):
            for name in ("lo", "hi"):
                grown = np.empty((cap, self.lo.shape[1]))
                grown[:self.count] = getattr(self, name)[:self.count]
                setattr(self, name, grown)
        self.lo[self.count:end], self.hi[self.count:end] = lo, hi
        self.slot[m, rows] = np.arange(self.count, end, dtype=self.slot.dtype)
        self.have[m, rows] = True
        self.count = end

    def extend(self, stay: np.ndarray, ids: np.ndarray, new: PendingCache) -> PendingCache:
        """The rows ``stay`` of this cache, renumbered to ``ids``, followed by ``new``
        (``new`` itself when no row stays: a split leaves none below ``max_depth``); the
        pool keeps the boxes of the rows that stay."""
        if len(stay) == 0:
            return new
        slot = self.slot[:, stay]
        kept = slot >= 0
        old = slot[kept]
        slot[kept] = np.arange(len(old), dtype=slot.dtype)
        return PendingCache(
            np.concatenate([ids, new.ids]),
            np.concatenate([slot, new.slot], axis=1,
                           dtype=_slots(len(slot), len(ids) + len(new.ids))),
            np.concatenate([self.have[:, stay], new.have], axis=1),
            np.concatenate([self.ok[:, stay], new.ok], axis=1),
            np.concatenate([self.seen[stay], new.seen]),
            np.concatenate([self.live[stay], new.live]),
            self.lo[old], self.hi[old], len(old))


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
    cache : PendingCache
        The pending (invalid at the last split) symbols and their reach boxes.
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
    cache: PendingCache
    version: int = 0

    @classmethod
    def initial(cls, cell: Sequence[int], lo: np.ndarray, hi: np.ndarray,
                init: np.ndarray, n_inputs: int) -> StepPartition:
        n = len(init)  # every index, the last dimension varying fastest
        index = np.indices(tuple(int(k) for k in init), dtype=np.int64).reshape(n, -1).T.copy()
        N = len(index)
        level = np.zeros((N, n), dtype=np.int64)
        blo, bhi = _boxes(lo, hi, init, level, index)
        return cls(tuple(int(c) for c in cell), lo, hi, init.copy(), level, index, blo, bhi,
                   np.zeros(N, dtype=np.int64), np.zeros(N, dtype=bool),
                   np.full(N, -1, dtype=np.int64), PendingCache.empty(np.arange(N), n_inputs, n))

    @property
    def size(self) -> int:
        return len(self.valid)

    def split(self, max_depth: int, rule: str) -> int:
        """Split every pending symbol below ``max_depth``; return how many were split."""
        pend = self.cache
        rows = np.flatnonzero(pend.live & (self.depth[pend.ids] < max_depth))
        if len(rows) == 0:
            return 0
        which = np.zeros(self.size, dtype=bool)
        which[pend.ids[rows]] = True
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
        stay = np.flatnonzero(pend.live & (self.depth[pend.ids] >= max_depth))
        self.level = np.concatenate([self.level[keep], c_lvl])
        self.index = np.concatenate([self.index[keep], c_idx])
        self.lower = np.concatenate([self.lower[keep], c_lo])
        self.upper = np.concatenate([self.upper[keep], c_hi])
        self.depth = np.concatenate([self.depth[keep], np.repeat(dep + 1, nc // len(lvl))])
        self.valid = np.concatenate([self.valid[keep], np.zeros(nc, dtype=bool)])
        self.control = np.concatenate([self.control[keep], np.full(nc, -1, dtype=np.int64)])
        first = int(keep.sum())
        kids = np.arange(first, first + nc)
        self.cache = pend.extend(stay, new_id[pend.ids[stay]],
                                 PendingCache.empty(kids, pend.slot.shape[0], n))
        return len(rows)



def _boxes(lo: np.ndarray, hi: np.ndarray, init: np.ndarray, level: np.ndarray,
           index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Float boxes of integer symbols, two arrays of shape (N, n)."""
    pieces = init * (2 ** level)
    w = (hi - lo) / pieces
    blo = lo + index * w
    bhi = np.where(index + 1 == pieces, hi, lo + (index + 1) * w)  # close the box exactly
    return blo, bhi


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
    margin : float
        The smallest margin achieved by the reach boxes of the valid symbols
        (see ``synthesis.margin``; NaN: not recorded or no valid symbol).
    """

    cell: tuple[int, ...]
    lower: np.ndarray
    upper: np.ndarray
    level: np.ndarray
    index: np.ndarray
    depth: np.ndarray
    valid: np.ndarray
    control: np.ndarray
    margin: float = float("nan")

    @property
    def size(self) -> int:
        return len(self.valid)

    @classmethod
    def of(cls, step: StepPartition, margin: float = float("nan")) -> StepController:
        return cls(step.cell, step.lower, step.upper, step.level, step.index, step.depth,
                   step.valid, step.control, margin)

