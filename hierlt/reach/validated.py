"""Theorem 1 with a proven integration bound (``ReachConfig(validated=True)``).

The engine of :mod:`hierlt.reach.engine` integrates the duplicated system
``h`` by Dormand-Prince 5 and pads the result by a step-doubling *estimate* of
the error. Here the solution of ``h`` at the end of each (sub)step is
*enclosed*: an interval Taylor method of order ``K`` (:data:`ORDER`) with its
Lagrange remainder evaluated over a proven a priori enclosure of the
duplicated trajectory. The argument, each inequality and the handling of
rounding are in ``docs/validated-integration.md``.

Per (sub)step ``[0, H]`` and box (vectorized over the batch, arrays (n, M)):

1. The a priori enclosure ``B`` of the original system over ``[0, H]`` and
   the Jacobian region around it, as in the engine (:mod:`hierlt.reach.engine`).
2. Cases C1-C4 and alphas from the Jacobian bounds over the region; they are
   fixed for the whole (sub)step, so ``h`` is one autonomous ODE on ``R^2n``.
3. ``[0, H]`` is cut into ``m`` pieces. On each piece, from the enclosure
   ``Y0`` of the duplicated state at its start (a point at the first piece):
   interval Picard ``E = Y0 + [0, dt] H(E)`` on ``h`` itself, the Taylor
   coefficients ``y_0..y_K`` over ``Y0`` and ``y_{K+1}`` over ``E``, and
   ``Y1 = (sum_k y_k [dt]^k + y_{K+1} [dt]^{K+1}) ∩ E``.
4. Validity: the union of the ``E`` (both halves) must lie in the Jacobian
   region, which proves the sign conditions along the whole continuous
   trajectory. Otherwise the region is widened and the step redone.
5. Sub-stepping rule: ``m`` starts at ``config.steps`` and is doubled (up to
   ``config.max_steps``) while some coordinate of the enclosure of the
   duplicated state is wider than ``rtol * width + atol`` (``width`` of the
   resulting box) or a Picard iteration fails; at ``max_steps`` a sound but
   wider enclosure is accepted. Boxes whose Picard iteration or validity
   check still fails are handled on two half steps (``max_splits``), then get
   ``[-inf, inf]``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from hierlt.dynamics.intervals import _add, _Domain, _down, _mul, _up
from hierlt.dynamics.model import Dynamics
from hierlt.reach._series import ZERO, SeriesFunction, s_add, s_mul, s_sub, series_const
from hierlt.reach.config import ReachConfig
from hierlt.reach.engine import ReachSystem, mixed_arguments

__all__ = ["ORDER", "ValidatedReachSystem"]

Array = NDArray[np.float64]

#: Order K of the Taylor polynomial (the remainder is of order K + 1).
ORDER = 5
_EPS = np.finfo(float).eps
_TINY = np.finfo(float).tiny
_PICARD_ITERS = 10
_PICARD_INFLATE = 0.1


def _time(tau: float, parts: int) -> tuple[float, float]:
    """An interval containing the exact real ``tau / parts`` (one correctly rounded division)."""
    x = tau / parts
    return float(_down(x)), float(_up(x))


class ValidatedReachSystem(ReachSystem):
    """:class:`~hierlt.reach.ReachSystem` with an enclosure of the integration.

    Parameters are those of :class:`hierlt.reach.ReachSystem`.

    Raises
    ------
    InputError
        If the dynamics use a function without series arithmetic (see
        :class:`hierlt.reach._series.SeriesFunction`).
    """

    def __init__(self, dynamics: Dynamics, d_lower: Array, d_upper: Array, z_lower: Array,
                 z_upper: Array, config: ReachConfig) -> None:
        super().__init__(dynamics, d_lower, d_upper, z_lower, z_upper, config)
        self._series = SeriesFunction(dynamics.exprs, dynamics.symbols)
        self._dom = _Domain(strict=False)

    def reach_with_tube(self, lower: Array, upper: Array, inputs: Array
                        ) -> tuple[Array, Array, Array, Array]:
        """:meth:`reach` and the tube (hull of the a priori enclosures) in one pass.

        Returns ``(lower, upper, tube_lower, tube_upper)``, each (N, n).
        """
        with np.errstate(all="ignore"):
            return super().reach_with_tube(lower, upper, inputs)

    # ---------------------------------------------------------- one (sub)step
    def _length(self, parts: int) -> float:
        """An upper bound of the exact real ``tau / parts``."""
        return _time(self.config.tau, parts)[1]

    def _solve(self, ctx: Any, y0: Array, parts: int
               ) -> tuple[Array, Array, Array, Array, NDArray[np.bool_]]:
        """Step 5 proven: the enclosure of the duplicated solution (steps 3-5 above)."""
        n = self.n
        ylo, yhi, hull_lo, hull_hi, proven = self._integrate_validated(ctx, y0, parts)
        finite = np.all(np.isfinite(ylo) & np.isfinite(yhi), axis=0)
        return ylo[:n], yhi[n:], hull_lo, hull_hi, proven & finite

    # ------------------------------------------------------------ integrator
    def _integrate_validated(self, ctx, y0: Array, parts: int):
        """Enclosure of the duplicated solution from the point y0 (2n, M) at time ``tau / parts``.

        Returns ``(lower, upper, hull_lo, hull_hi, proven)``: the enclosure
        (2n, M), the hull (r, M) of both halves of the a priori enclosures in
        the r states the Jacobian bounds depend on, and a (M,) mask of boxes
        whose Picard iterations all succeeded.
        """
        cfg, n, M = self.config, self.n, y0.shape[1]
        r = len(self._jac_idx)
        out = (np.empty_like(y0), np.empty_like(y0), np.empty((r, M)), np.empty((r, M)),
               np.zeros(M, dtype=bool))
        idx = np.arange(M)
        m = cfg.steps
        while True:
            res = self._pieces(ctx, y0, parts, m)
            ylo, yhi, _, _, proven = res
            tol = cfg.rtol * np.maximum(yhi[n:] - ylo[:n], 0.0) + cfg.atol
            tight = np.all((yhi[:n] - ylo[:n] <= tol) & (yhi[n:] - ylo[n:] <= tol), axis=0)
            last = 2 * m > cfg.max_steps
            keep = np.ones(M, dtype=bool) if last else proven & tight
            for dst, src in zip(out, res, strict=True):
                dst[..., idx[keep]] = src[..., keep]
            if last or keep.all():
                return out
            rest = ~keep
            idx, y0, ctx = idx[rest], y0[:, rest], ctx.take(rest)
            M = int(rest.sum())
            m *= 2

    def _pieces(self, ctx, y0: Array, parts: int, m: int):
        """``m`` Taylor steps of exact length ``tau / (parts m)`` from the point y0 (2n, M)."""
        n, rows = self.n, self._jac_idx
        dt = _time(self.config.tau, parts * m)
        y = [(y0[c], y0[c]) for c in range(2 * n)]
        hull_lo = np.full((len(rows), y0.shape[1]), np.inf)
        hull_hi = -hull_lo
        proven = np.ones(y0.shape[1], dtype=bool)
        powers: list[tuple[Any, Any]] = [(1.0, 1.0), dt]
        for _ in range(ORDER):
            powers.append(_mul(powers[-1], dt))
        for _ in range(m):
            ok, enc = self._dup_enclose(ctx, y, dt[1], y0.shape[1])
            proven &= ok
            for k, j in enumerate(rows):
                for c in (j, n + j):
                    np.minimum(hull_lo[k], enc[c][0], out=hull_lo[k])
                    np.maximum(hull_hi[k], enc[c][1], out=hull_hi[k])
            poly = self._taylor(ctx, y, ORDER)
            rem = self._taylor(ctx, enc, ORDER + 1)
            new = []
            for c in range(2 * n):
                acc = _mul(rem[c][ORDER + 1], powers[ORDER + 1])
                for k in range(ORDER, -1, -1):
                    if poly[c][k] is not ZERO:
                        acc = _add(acc, _mul(poly[c][k], powers[k]))
                new.append((np.maximum(acc[0], enc[c][0]), np.minimum(acc[1], enc[c][1])))
            y = new
        ylo = np.array([np.broadcast_to(c[0], y0.shape[1]) for c in y])
        yhi = np.array([np.broadcast_to(c[1], y0.shape[1]) for c in y])
        return ylo, yhi, hull_lo, hull_hi, proven

    def _dup_enclose(self, ctx, y: list, t_hi: float, M: int):
        """Interval Picard iteration ``E = Y0 + [0, t_hi] H(E)`` on the duplicated system.

        Returns ``(ok, E)``: a (M,) mask and E as 2n intervals; where ok,
        every solution of ``h`` from ``Y0`` stays in E on ``[0, t_hi]``.
        """
        def image(cand):
            hval = self._field_series(ctx, [[c] for c in cand], 1)
            out = []
            for y0c, hc in zip(y, hval):
                flo, fhi = hc[0]
                lo = _down(y0c[0] + _down(np.minimum(flo, 0.0) * t_hi))
                hi = _up(y0c[1] + _up(np.maximum(fhi, 0.0) * t_hi))
                out.append((lo, hi))
            return out

        cand = image(y)
        cand = [(lo - 1e-12 * (1 + np.abs(lo)), hi + 1e-12 * (1 + np.abs(hi))) for lo, hi in cand]
        ok = np.zeros(M, dtype=bool)
        enc = [(np.full(M, -np.inf), np.full(M, np.inf)) for _ in y]
        for it in range(_PICARD_ITERS):
            new = image(cand)
            inside = np.ones(M, dtype=bool)
            for (nlo, nhi), (clo, chi) in zip(new, cand):
                inside &= (nlo > clo) & (nhi < chi)
            fresh = inside & ~ok
            for c, (nlo, nhi) in enumerate(new):
                enc[c][0][fresh] = np.broadcast_to(nlo, M)[fresh]
                enc[c][1][fresh] = np.broadcast_to(nhi, M)[fresh]
            ok |= inside
            if ok.all():
                break
            grown = []
            for (nlo, nhi), (clo, chi) in zip(new, cand):
                eps = _PICARD_INFLATE * (1 + it) * (np.maximum(chi, nhi) - np.minimum(clo, nlo))
                eps = eps + 1e-12 * (1.0 + np.abs(nlo) + np.abs(nhi))
                grown.append((np.where(ok, clo, np.minimum(clo, nlo) - eps),
                              np.where(ok, chi, np.maximum(chi, nhi) + eps)))
            cand = grown
        return ok & np.all([np.isfinite(lo) & np.isfinite(hi) for lo, hi in enc], axis=0), enc

    def _taylor(self, ctx, y0: list, order: int) -> list:
        """Taylor coefficients ``y_0..y_order`` of the solutions of ``h`` from the box ``y0`` (2n intervals).

        ``y_{k+1} = h(y)_k / (k + 1)``: coefficient k of ``h`` along the series
        truncated after ``y_k`` depends only on ``y_0..y_k``.
        """
        ys = [[c] for c in y0]
        for k in range(order):
            hk = self._field_series(ctx, ys, k + 1)
            for c, series in enumerate(hk):
                x = series[k]
                ys[c].append(x if x is ZERO else (_down(x[0] / (k + 1)), _up(x[1] / (k + 1))))
        return ys

    def _field_series(self, ctx, y: list, L: int) -> list:
        """Duplicated field ``h`` on series: y, 2n series of L coefficients -> 2n series.

        ``h_i = f_i(Z_i, u, D_i) - s_i`` and ``h_{n+i} = f_i(Z*_i, u, D*_i) + s_i``
        with ``s_i = sum_k alpha^d_ik (d*_k - d_k) + sum_j alpha_ij (z*_j - z_j)``
        (see :meth:`ReachSystem._field`); the constant part is
        widened to cover the rounding of its computation.
        """
        n, q = self.n, self.q
        lo_rows, hi_rows = y[:n], y[n:]
        us = [series_const((x, x), L) for x in ctx.u]
        out_lo, out_hi = [], []
        for i in range(n):
            alo, ahi = mixed_arguments(ctx.zmix[i], lo_rows, hi_rows, _select)
            dl = [series_const((x, x), L) for x in ctx.dlo[i]]
            dh = [series_const((x, x), L) for x in ctx.dhi[i]]
            flo = self._series.eval(i, [*alo, *us, *dl], L, self._dom)
            fhi = self._series.eval(i, [*ahi, *us, *dh], L, self._dom)
            c = ctx.c[i]  # computed in floats from nonnegative terms: relative error <= (q + 2) eps
            wid = 4 * (q + 2) * _EPS * np.abs(c) + _TINY
            s = series_const((c - wid, c + wid), L) if np.any(c) else series_const(ZERO, L)
            for j, a in ctx.alpha[i]:
                s = s_add(s, s_mul(series_const((a, a), L), s_sub(hi_rows[j], lo_rows[j])))
            out_lo.append(s_sub(flo, s))
            out_hi.append(s_add(fhi, s))
        return out_lo + out_hi


def _select(mask, a: list, b: list) -> list:
    """Series ``a`` where mask, else ``b`` (per box)."""
    return [x if x is y else (np.where(mask, x[0], y[0]), np.where(mask, x[1], y[1])) for x, y in zip(a, b)]
