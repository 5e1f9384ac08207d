"""The compiled coverage test behind :meth:`hierlt.synth.coverage.Coverage.avoids_invalid`.

One box at a time, the integer arithmetic of the numpy reference
(``Coverage._avoids_invalid_numpy``): the fine-grid index ranges of the box
(a periodic one split in two where it wraps), then the summed-area count of
the invalid fine cells over each combination of ranges. The answers are the
reference's, box for box (tested).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["avoids_invalid"]


@njit(cache=True, nogil=True, error_model="numpy")
def avoids_invalid(lo, hi, dims, glo, h, res, periodic, eps, table, strides, out):
    """``out[k]``: the box ``[lo[k], hi[k]]`` (along ``dims``) meets no invalid fine cell.

    ``glo`` (d,) is the grid's lower corner, ``h`` (d,) its fine cell size,
    ``res`` (d,) its resolution, ``table`` the flattened summed-area table
    (padded by one in front per dimension) and ``strides`` (d,) its strides
    in elements. A box whose index range comes out empty or outside the grid (lo
    > hi, or NaN) counts as meeting an invalid place, without reading the table.
    """
    d = dims.shape[0]
    A = np.empty((2, d), dtype=np.int64)
    B = np.empty((2, d), dtype=np.int64)
    two = np.zeros(d, dtype=np.bool_)
    for k in range(lo.shape[0]):
        for i in range(d):
            r = res[i]
            a = np.int64(math.ceil((lo[k, dims[i]] - glo[i]) / h[i] - eps)) - 1
            b = np.int64(math.floor((hi[k, dims[i]] - glo[i]) / h[i] + eps))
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
        inverted = False  # (a box with lo > hi, or NaN: never in the synthesis) meets all
        for i in range(d):
            inverted |= not (0 <= A[0, i] <= B[0, i] < res[i])
        if inverted:
            out[k] = False
            continue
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
        out[k] = bad == 0
