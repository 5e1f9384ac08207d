"""The integrator of the duplicated system (step 5 of :mod:`hierlt.reach.engine`).

Fixed-step Dormand-Prince 5 on the ``2n``-dimensional duplicated system
``h``, vectorized over a batch of M boxes (arrays ``(2n, M)``), with the
error estimated by step doubling: the number of steps is doubled, per box,
until the two solutions agree within ``rtol * width + atol`` or
``config.max_steps`` is reached. The estimate is not a proof: the validated
engine (:mod:`hierlt.reach.validated`) encloses the integration instead.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hierlt.reach.config import ReachConfig

__all__ = ["dormand_prince", "error_bound", "integrate"]

Array = NDArray[np.float64]
#: ``field(y, ctx, out)``: the duplicated vector field, y (2n, M) -> out (2n, M).
Field = Callable[[Array, Any, Array], None]

# Dormand-Prince 5(4), fifth-order weights. The embedded pair is not used: it
# would save 10 of the 17 field evaluations of a box, but on 4,000 office boxes
# (17 December) one step's embedded estimate was below the step's true error by
# up to 560 times in single coordinates, and only 2.4 times above it at worst
# in the weighted max norm (step doubling: 28 times).
_DP_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
)
_DP_B = (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84)


def dormand_prince(field: Field, ctx: Any, y0: Array, k0: Array, h: float, m: int,
                   rows: Sequence[int]) -> tuple[Array, Array, Array]:
    """``m`` Dormand-Prince 5 steps of size ``h/m`` from y0 (2n, M), ``k0 = field(y0)``.

    Returns
    -------
    y : ndarray, shape (2n, M)
    hull_lo, hull_hi : ndarray, shape (r, M)
        Hull of both halves over all stage points in the r states ``rows``
        (empty when ``rows`` is).
    """
    n = y0.shape[0] // 2
    dt = h / m
    y = y0.copy()
    K = [np.empty_like(y) for _ in _DP_B]
    tmp, scr = np.empty_like(y), np.empty_like(y)
    hlo = np.empty((len(rows), y.shape[1]))
    hhi = np.empty_like(hlo)
    for r, j in enumerate(rows):
        np.minimum(y[j], y[n + j], out=hlo[r])
        np.maximum(y[j], y[n + j], out=hhi[r])

    def track(x: Array) -> None:
        for r, j in enumerate(rows):
            np.minimum(hlo[r], np.minimum(x[j], x[n + j]), out=hlo[r])
            np.maximum(hhi[r], np.maximum(x[j], x[n + j]), out=hhi[r])

    def combine(coefs: Sequence[float], out: Array) -> None:  # out = sum_j dt coefs_j K_j
        np.multiply(K[0], dt * coefs[0], out=out)
        for c, k in zip(coefs[1:], K[1:]):
            if c:
                np.multiply(k, dt * c, out=scr)
                out += scr

    for step in range(m):
        if step:
            field(y, ctx, K[0])
        else:
            K[0][...] = k0
        for s in range(1, len(_DP_A)):
            combine(_DP_A[s], tmp)
            tmp += y
            track(tmp)
            field(tmp, ctx, K[s])
        combine(_DP_B, tmp)
        y += tmp
        track(y)
    return y, hlo, hhi


def _tolerance(y: Array, config: ReachConfig) -> Array:
    """``rtol * width + atol`` (n, M): the error allowed in each coordinate of both halves."""
    n = y.shape[0] // 2
    tol = np.abs(y[n:] - y[:n])
    tol *= config.rtol
    tol += config.atol
    return tol


def error_bound(y: Array, delta: Array, config: ReachConfig) -> Array:
    """The padding (2n, M) of the finer solution y (2n, M) for its step-doubling ``delta``.

    The weighted max norm of ``delta`` over the box's coordinates, in units of
    the tolerance: ``tol * max_j delta_j / tol_j`` with ``tol = rtol * width
    + atol``, the same in both halves. ``delta`` itself, coordinate by
    coordinate, is not enough: the coarse and the fine solution can agree by
    chance in one coordinate far beyond its error (``bench/bench_reach.py``: on
    4,000 office boxes, 24 coordinates had an error up to 34 times their
    ``delta + atol``; the norm is at least 28 times the error there).
    A converged box has a padding of at most ``tol``.
    """
    n = y.shape[0] // 2
    tol = _tolerance(y, config)
    ratio = np.maximum(np.max(delta[:n] / tol, axis=0), np.max(delta[n:] / tol, axis=0))
    tol *= ratio
    return np.concatenate([tol, tol])


def integrate(field: Field, ctx: Any, y0: Array, h: float, config: ReachConfig,
              rows: Sequence[int]) -> tuple[Array, Array, Array, Array, NDArray[np.bool_]]:
    """Step-doubling integration of the duplicated system over ``[0, h]``.

    ``ctx`` is the field's context; it must have ``take(mask)`` (the context
    of the boxes in ``mask``).

    Returns
    -------
    y : ndarray, shape (2n, M)
        The finer solution.
    delta : ndarray, shape (2n, M)
        ``|fine - coarse|``; :func:`error_bound` turns it into the padding.
    hull_lo, hull_hi : ndarray, shape (r, M)
        The stage-point hull in the states ``rows``.
    converged : ndarray of bool, shape (M,)
        Boxes meeting the tolerance.
    """
    n = y0.shape[0] // 2
    m = config.steps
    k0 = np.empty_like(y0)
    field(y0, ctx, k0)
    coarse, _, _ = dormand_prince(field, ctx, y0, k0, h, m, ())
    out = None  # (y, delta, hull_lo, hull_hi, conv), filled when some boxes need more steps
    idx = np.arange(0)
    while True:
        fine, hl, hh = dormand_prince(field, ctx, y0, k0, h, 2 * m, rows)
        d = np.abs(fine - coarse, out=coarse)
        tol = _tolerance(fine, config)
        ok = np.all((d[:n] <= tol) & (d[n:] <= tol), axis=0)
        last = 4 * m > config.max_steps
        if out is None and (last or ok.all()):
            return fine, d, hl, hh, ok
        if out is None:
            M = y0.shape[1]
            out = (
                np.empty_like(y0), np.empty_like(y0), np.empty((len(hl), M)),
                np.empty((len(hh), M)), np.zeros(M, dtype=bool),
            )
            idx = np.arange(M)
        keep = np.ones(ok.shape, dtype=bool) if last else ok
        k = idx[keep]
        for dst, src in zip(out[:4], (fine, d, hl, hh), strict=True):
            dst[:, k] = src[:, keep]
        out[4][k] = ok[keep]
        if last or ok.all():
            return out
        rest = ~ok
        idx, coarse, ctx = idx[rest], fine[:, rest], ctx.take(rest)
        y0, k0 = y0[:, rest], k0[:, rest]
        m *= 2
