"""The compiled coverage tests of layer 3 (:class:`hierlt.synth.coverage.Coverage`).

One box at a time, the integer arithmetic of the numpy reference
(``Coverage._avoids_invalid_numpy``): the fine-grid index ranges of the box
(a periodic one split in two where it wraps), then the summed-area count of
the invalid fine cells over each combination of ranges. The answers are the
reference's, box for box (tested). :func:`target_ok` fuses it with the test
that a padded box lies in its target cell (:meth:`hierlt.synth.targets.Targets.ok`).

The grid arguments ``grid = (dims, glo, h, res, periodic, eps, table,
strides)`` are the coverage's dimensions, the grid's lower corner, fine cell
size and resolution (d,), whether each dimension is periodic, the relative
slack of the index maps, the flattened summed-area table (padded by one in
front per dimension) and its strides in elements (d,).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["avoids_invalid", "target_ok"]


@njit(nogil=True, error_model="numpy")
def _avoids(xl, xh, glo, h, res, periodic, eps, table, strides, A, B, two):
    """True if the box ``[xl, xh]`` (along the grid's d dimensions) meets no invalid fine
    cell. A box whose index range comes out empty or outside the grid (lo > hi, or NaN)
    counts as meeting one, without reading the table. ``A, B`` (2, d) and ``two`` (d,)
    are scratch."""
    d = xl.shape[0]
    for i in range(d):
        r = res[i]
        a = np.int64(math.ceil((xl[i] - glo[i]) / h[i] - eps)) - 1
        b = np.int64(math.floor((xh[i] - glo[i]) / h[i] + eps))
        two[i] = False
        if not periodic[i]:
            A[0, i] = min(max(a, 0), r - 1)
            B[0, i] = min(max(b, 0), r - 1)
            continue
        full = b - a + 1 >= r
        shift = (a // r) * r
        a -= shift
        b -= shift
        wraps = not full and b >= r
        A[0, i] = 0 if full else a
        B[0, i] = r - 1 if (full or wraps) else b
        A[1, i] = 0
        B[1, i] = min(max(b - r, 0), r - 1)
        two[i] = wraps
    for i in range(d):
        if not (0 <= A[0, i] <= B[0, i] < res[i]):
            return False
    bad = 0
    for combo in range(1 << d):
        use = True
        for i in range(d):
            if (combo >> i) & 1 and not two[i]:
                use = False
                break
        if not use:
            continue
        for corner in range(1 << d):
            idx = 0
            high = 0
            for i in range(d):
                s = (combo >> i) & 1
                if (corner >> i) & 1:
                    idx += (B[s, i] + 1) * strides[i]
                    high += 1
                else:
                    idx += A[s, i] * strides[i]
            if (d - high) % 2:
                bad -= table[idx]
            else:
                bad += table[idx]
    return bad == 0


@njit(cache=True, nogil=True, error_model="numpy")
def avoids_invalid(lo, hi, dims, glo, h, res, periodic, eps, table, strides, out):
    """``out[k]``: the box ``[lo[k], hi[k]]`` (K, n) meets no invalid fine cell."""
    d = dims.shape[0]
    A, B = np.empty((2, d), dtype=np.int64), np.empty((2, d), dtype=np.int64)
    two = np.zeros(d, dtype=np.bool_)
    xl, xh = np.empty(d), np.empty(d)
    for k in range(lo.shape[0]):
        for i in range(d):
            xl[i] = lo[k, dims[i]]
            xh[i] = hi[k, dims[i]]
        out[k] = _avoids(xl, xh, glo, h, res, periodic, eps, table, strides, A, B, two)


@njit(cache=True, nogil=True, error_model="numpy")
def target_ok(rlo, rhi, cell, cover, bounded, box_lo, box_hi, trivial,
              dims, glo, h, res, periodic, eps, table, strides, out):
    """``out[k]``: the box ``[rlo[k], rhi[k]]`` (K, n) grown by ``cell`` lies in the box
    ``[box_lo, box_hi]`` along the ``bounded`` dimensions, and grown by ``cover`` meets no
    invalid fine cell (not tested when ``trivial``). ``cell`` and ``cover`` have one row,
    for every box, or one row per box."""
    d = dims.shape[0]
    A, B = np.empty((2, d), dtype=np.int64), np.empty((2, d), dtype=np.int64)
    two = np.zeros(d, dtype=np.bool_)
    xl, xh = np.empty(d), np.empty(d)
    cs, vs = int(cell.shape[0] > 1), int(cover.shape[0] > 1)
    for k in range(rlo.shape[0]):
        ok = True
        for i in bounded:
            c = cell[k * cs, i]
            if not (rlo[k, i] - c >= box_lo[i] and rhi[k, i] + c <= box_hi[i]):
                ok = False
                break
        if ok and not trivial:
            for i in range(d):
                xl[i] = rlo[k, dims[i]] - cover[k * vs, dims[i]]
                xh[i] = rhi[k, dims[i]] + cover[k * vs, dims[i]]
            ok = _avoids(xl, xh, glo, h, res, periodic, eps, table, strides, A, B, two)
        out[k] = ok
