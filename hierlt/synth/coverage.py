"""Coverage tests of layer 3: "does this box meet an invalid place?" (Algorithm 1, ValidSet).

Integer symbols make the valid-set coverage test exact: the footprints of
symbols of any depth are unions of cells of the finest dyadic grid of the
step, and a summed-area table (:class:`SummedArea`) of the *invalid* fine
cells answers the question in O(1) per box, in a numba kernel over all boxes
(:class:`Coverage`). :func:`tube_admissible` is the intersample check of the
synthesis, against a summed-area table of the obstacle cells.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from ..errors import InputError
from ..problem import Problem
from .partition import StepPartition

__all__ = ["SummedArea", "Coverage", "tube_admissible", "unique_rows", "TOUCH"]

_EPS = 1e-9  # relative slack of the fine-grid index maps; always widens the query


_KERNEL: ModuleType | None = None


def _kernel() -> ModuleType:
    """The compiled coverage test (:mod:`hierlt.synth._coverage_kernel`), loaded once per
    process from the kernel cache folder, where numba can write its machine code even when
    the package folder is read-only (:func:`hierlt.dynamics.codegen.load_module`)."""
    global _KERNEL
    if _KERNEL is None:
        from ..dynamics.codegen import load_module

        _KERNEL = load_module(Path(__file__).with_name("_coverage_kernel.py").read_text(), "coverage")
    return _KERNEL


def _rows(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


class SummedArea:
    """Summed-area table of a d-dimensional grid: counts over index boxes in O(2**d).

    Parameters
    ----------
    cells : ndarray of int or bool, shape ``res`` (d dimensions)
        What to count per grid cell (True counts 1).
    """

    def __init__(self, cells: np.ndarray) -> None:
        sat = np.asarray(cells).astype(np.int64)
        for ax in range(sat.ndim):
            sat = np.cumsum(sat, axis=ax)
        self.table = np.pad(sat, [(1, 0)] * sat.ndim)

    @property
    def total(self) -> int:
        """The sum over the whole grid."""
        return int(self.table[(-1,) * self.table.ndim])

    def count(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Sums over the index boxes ``[a, b]`` (inclusive), shapes (K, d) -> (K,)."""
        total = np.zeros(len(a), dtype=np.int64)
        d = a.shape[1]
        low, high = a.T, (b + 1).T  # the table is padded by one row in front
        for corner in itertools.product((0, 1), repeat=d):
            idx = tuple(high[i] if c else low[i] for i, c in enumerate(corner))
            if (d - sum(corner)) % 2:
                total -= self.table[idx]
            else:
                total += self.table[idx]
        return total


def unique_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(a, axis=0, return_inverse=True)`` for non-negative int rows (K, d).

    Rows are packed into one int64 key each (C order, so the unique rows come out in
    the same lexicographic order) when their ranges fit, which sorts 1-D keys
    instead of rows: several times faster on the steps of a route (the certificate's
    tiling check) and on a step's level vectors (:class:`Coverage`).
    """
    span = a.max(axis=0) + 1 if len(a) else np.ones(a.shape[1], dtype=np.int64)
    if float(np.prod(span.astype(float))) >= 2.0**62:
        rows, inverse = np.unique(a, axis=0, return_inverse=True)
        return rows, inverse.reshape(-1)
    keys = np.ravel_multi_index(tuple(a.T), tuple(int(s) for s in span))
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return a[first], inverse.reshape(-1)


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
        self._args: tuple[Any, ...] | None = None
        self.lo, self.hi = lo[dims], hi[dims]
        self.periodic = periodic[dims]
        if step is None:
            self.res = np.ones(len(dims), dtype=np.int64)
            self.invalid = SummedArea(np.zeros((1,) * len(dims), dtype=np.int64))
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
        levels, group = unique_rows(v_lvl)
        for g, L in enumerate(levels):
            sel = group == g
            coarse = np.zeros(tuple(init * (2 ** L)), dtype=bool)
            coarse[tuple(v_idx[sel].T)] = True
            for ax, f in enumerate(2 ** (top - L)):
                if f > 1:
                    coarse = np.repeat(coarse, f, axis=ax)
            mask |= coarse
        self.invalid = SummedArea(~mask)

    def complete(self) -> bool:
        """True if every place of the step is valid."""
        return self.invalid.total == 0

    def covered(self, level: np.ndarray, index: np.ndarray) -> np.ndarray:
        """True where the footprint of a symbol (integer form, (K, n)) is all valid.

        The footprint is the exact block of fine cells of the symbol (its
        interior), unlike :meth:`avoids_invalid`, which treats boxes as closed.
        """
        if len(level) == 0:
            return np.zeros(0, dtype=bool)
        top = np.log2(self.res // self.init_dims).astype(np.int64)
        f = 2 ** (top - level[:, self.dims])
        a = index[:, self.dims] * f
        return self.invalid.count(a, a + f - 1) == 0

    def avoids_invalid(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """True where the boxes meet no invalid place (compiled; the answers of
        :meth:`_avoids_invalid_numpy`, the reference).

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
        if K == 0 or self._trivial():
            return np.ones(K, dtype=bool)
        out = np.empty(K, dtype=bool)
        _kernel().avoids_invalid(_rows(lo), _rows(hi), *self._grid(), out)
        return out

    def padded_ok(self, rlo: np.ndarray, rhi: np.ndarray, cell: np.ndarray, cover: np.ndarray,
                  bounded: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray) -> np.ndarray:
        """True where the boxes grown by ``cell`` lie in ``[box_lo, box_hi]`` along the
        ``bounded`` dimensions and, grown by ``cover``, meet no invalid place (compiled, in
        one pass).

        Parameters
        ----------
        rlo, rhi : ndarray, shape (K, n)
        cell, cover : ndarray, shape (n,) or (K, n)
            The pads, for every box or per box.
        bounded : ndarray of int
            The dimensions of the cell test.
        box_lo, box_hi : ndarray, shape (n,)

        Returns
        -------
        ndarray of bool, shape (K,)
        """
        out = np.empty(len(rlo), dtype=bool)
        _kernel().target_ok(_rows(rlo), _rows(rhi), _rows(np.atleast_2d(cell)),
                            _rows(np.atleast_2d(cover)), np.asarray(bounded, dtype=np.int64),
                            _rows(box_lo), _rows(box_hi), self._trivial(), *self._grid(), out)
        return out

    def _trivial(self) -> bool:
        """Everything valid on a one-cell grid: every box avoids the invalid places."""
        return bool((self.res == 1).all() and self.invalid.total == 0)

    def _grid(self) -> tuple[Any, ...]:
        """The grid arguments of the kernels (:mod:`hierlt.synth._coverage_kernel`)."""
        if self._args is None:
            table = self.invalid.table
            self._args = (np.asarray(self.dims, dtype=np.int64), _rows(self.lo),
                          (self.hi - self.lo) / self.res, self.res.astype(np.int64),
                          np.asarray(self.periodic, dtype=np.bool_), np.float64(_EPS),
                          table.reshape(-1), np.array(table.strides, dtype=np.int64) // table.itemsize)
        return self._args

    def _avoids_invalid_numpy(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """:meth:`avoids_invalid` in numpy, the reference the tests compare it with."""
        K = len(lo)
        if K == 0 or (self.res == 1).all() and self.invalid.total == 0:
            return np.ones(K, dtype=bool)
        h = (self.hi - self.lo) / self.res
        a = np.ceil((lo[:, self.dims] - self.lo) / h - _EPS).astype(np.int64) - 1
        b = np.floor((hi[:, self.dims] - self.lo) / h + _EPS).astype(np.int64)
        if not self.periodic.any():
            top = self.res - 1
            return self.invalid.count(np.clip(a, 0, top), np.clip(b, 0, top)) == 0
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
            bad[use] += self.invalid.count(aa, bb)
        return bad == 0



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
    count = SummedArea(~ws.free_mask()).count(a, b)
    return ok & ((count == 0) | empty)
