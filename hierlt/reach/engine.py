"""Interval over-approximation of reachable sets (Theorem 1 of the paper).

For a batch of boxes ``[lower, upper]`` and constant inputs ``u``,
:meth:`ReachSystem.reach` returns boxes that provably contain every state
reached at time ``tau`` from any initial state in the box, under any
(measurable, time-varying) disturbance with values in ``D = [d_lower, d_upper]``.
Every step is vectorized over the batch of boxes (shape ``(N, n)``).

The method, per (sub)step ``[0, h]`` and fully vectorized over the batch:

1. **A priori enclosure** (Remark 4). Interval Picard iteration
   ``B' = X0 + [0, h] F(B, u, D)`` with ``F`` the interval extension of ``f``,
   started from ``X0 + [0, h] F(X0)`` inflated; once ``B' ⊂ B`` all
   trajectories stay in ``B`` (hence in ``B'``) on ``[0, h]``. Boxes for which
   this fails within a few iterations are handled on two half steps.
2. **Jacobian bounds** ``[a, b]`` of ``df/dz`` and ``df/dd`` over ``B x D``
   by interval evaluation of the symbolic entries (structural zeros are
   exactly 0). With ``global_bounds`` they are taken over the whole state
   space (hull of ``B`` and ``[z_lower, z_upper]``) instead.
3. **Decomposition function** ``g`` by cases C1-C4 and the duplicated system
   ``h`` of equation (system duplicated), integrated as one ``2n``-dimensional
   ODE from ``(lower, upper)``.
4. **Validity**: Kamke's condition is only proven on the region of the
   Jacobian bounds, so both halves of the duplicated trajectory must stay in
   it (checked at every stage point, in the states the used Jacobian entries
   depend on). Otherwise the region is widened to the hull of the trajectory
   plus a margin and the step is redone (a few times, then the step is
   halved).
5. **Integration error**: fixed-step Dormand-Prince 5, error estimated by
   step doubling and padded outward (:mod:`hierlt.reach.integrator`), see
   :class:`ReachConfig`. :mod:`hierlt.reach.validated` replaces this step
   (the hook :meth:`ReachSystem._solve`) by a proven enclosure.

This module is the numpy implementation, vectorized over the batch. By
default :meth:`ReachSystem.reach_with_tube` runs the compiled engine
(:mod:`hierlt.reach.kernel`), which repeats these operations box by box in
the same order and gives the same boxes (to the last bit where numba's libm
and numpy agree); ``ReachConfig(compiled=False)`` runs this one, the
reference the tests compare it with. Both evaluate ``f`` at points (the
duplicated system) with the branch-free sine and cosine of
:mod:`hierlt.dynamics.trig` (:attr:`~hierlt.dynamics.Dynamics.point_functions`),
which the kernel runs on several boxes per SIMD instruction; the interval
bounds use libm's, widened.

Deviation from the paper: for a *diagonal* entry ``df_i/dz_i`` Kamke's
condition puts no sign requirement, so the own variable ``z_i`` is always used
with ``alpha = 0`` (never looser than cases C1-C4, still sound). Inputs are
constant and identical in both halves (``u = u*``) so their terms vanish.

Boxes for which no enclosure can be proven (a stiff system beyond
``max_splits`` halvings, a Jacobian that is unbounded on the box, such as
``sqrt`` at 0) get the sound answer ``[-inf, inf]``. A box on which ``f``
itself has no finite interval bound (``log`` of a box reaching 0) raises
:class:`~hierlt.errors.DomainError`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hierlt.dynamics.intervals import IntervalFunction, compile_interval_many
from hierlt.dynamics.model import Dynamics
from hierlt.errors import DomainError, InputError
from hierlt.reach.config import ReachConfig, check_batch
from hierlt.reach.integrator import error_bound, integrate

__all__ = ["ReachSystem", "mixed_arguments"]

log = logging.getLogger(__name__)

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_EPS = np.finfo(float).eps
_PICARD_ITERS = 8  # interval Picard iterations before a step is halved
_PICARD_INFLATE = 0.05  # relative inflation of the Picard candidate per iteration
_JAC_INFLATE_REL, _JAC_INFLATE_ABS = 1e-9, 1e-12  # region of the Jacobian bounds around B
_VALIDITY_ROUNDS = 4  # widenings of that region before a step is halved
_VALIDITY_MARGIN = 0.1  # relative margin of a widening
_ROUND_REL = 64 * _EPS  # rounding of the RK arithmetic, relative to |y|



class _Context:
    """Decomposition data of one (sub)step for a batch of M boxes.

    ``zmix[i]``: ``(j, mode, own)`` for the off-diagonal z-entries of row i,
    mode 0 own variable everywhere, 1 starred everywhere, 2 per box (``own``
    bool array). ``alpha[i]``: ``(j, alpha_ij)`` with nonzero alpha.
    ``dlo[i]``/``dhi[i]``: disturbance arguments of f_i for the lower/upper
    half; ``c[i]``: ``sum_k alpha^d_ik (d_hi_k - d_lo_k)``.
    """

    __slots__ = ("u", "zmix", "alpha", "dlo", "dhi", "c")

    def __init__(self, u, zmix, alpha, dlo, dhi, c) -> None:
        self.u, self.zmix, self.alpha, self.dlo, self.dhi, self.c = u, zmix, alpha, dlo, dhi, c

    def take(self, sel: BoolArray | NDArray[np.intp]) -> _Context:
        def t(x):
            return x[sel] if isinstance(x, np.ndarray) and x.ndim else x

        return _Context(
            [t(x) for x in self.u],
            [[(j, mode, t(own)) for j, mode, own in row] for row in self.zmix],
            [[(j, t(a)) for j, a in row] for row in self.alpha],
            [[t(x) for x in row] for row in self.dlo],
            [[t(x) for x in row] for row in self.dhi],
            [t(x) for x in self.c],
        )


def _cases(a, b):
    """Cases C1-C4 of a Jacobian entry with bounds ``[a, b]`` (``a <= b``).

    Returns ``(own, alpha)``: ``own`` is True for C1 (``a >= 0``) and C2
    (``a <= 0 <= b``, ``|a| <= |b|``), where the own variable is used, False
    for C3 and C4 (starred variable); ``alpha`` is ``-a`` for C2, ``b`` for
    C3 and 0 otherwise. With ``a <= b``, C1 or C2 holds iff ``a + b >= 0``.
    """
    own = a + b >= 0
    return own, np.where(own, np.maximum(-a, 0.0), np.maximum(b, 0.0))


def _narrow(act: slice | NDArray[np.intp], mask: BoolArray) -> slice | NDArray[np.intp]:
    """The columns ``act`` (a full slice or indices) restricted to ``mask``, without copies when all."""
    if mask.all():
        return act
    return np.flatnonzero(mask) if isinstance(act, slice) else act[mask]


def _cols(x: Array, mask: BoolArray) -> Array:
    return x if mask.all() else x[:, mask]


def mixed_arguments(zmix: list, lo: list, hi: list, select: Callable[[Any, Any, Any], Any]
                    ) -> tuple[list, list]:
    """The state arguments of ``f_i`` in the lower and in the upper half of ``h``.

    ``lo``, ``hi``: the n rows of ``z`` and ``z*``; ``zmix``: row i of
    :attr:`_Context.zmix`, the off-diagonal entries that take the other half's
    variable (mode 1) or take it per box (mode 2, ``select(own, a, b)`` is
    ``a`` where own, else ``b``).
    """
    alo, ahi = list(lo), list(hi)
    for j, mode, own in zmix:
        if mode == 1:
            alo[j], ahi[j] = hi[j], lo[j]
        elif mode == 2:
            alo[j], ahi[j] = select(own, lo[j], hi[j]), select(own, hi[j], lo[j])
    return alo, ahi


def _bcast(x, m: int) -> Array:
    return np.broadcast_to(np.asarray(x, dtype=float), (m,))


class ReachSystem:
    """Reachable-set over-approximation of ``dz/dt = f(z, u, d)`` over one period.

    Parameters
    ----------
    dynamics : Dynamics
    d_lower, d_upper : ndarray, shape (q,)
        Bounds of the disturbance set ``D``.
    z_lower, z_upper : ndarray, shape (n,)
        State space; only used with ``config.global_bounds``.
    config : ReachConfig

    Examples
    --------
    >>> import numpy as np
    >>> from hierlt.dynamics import Dynamics
    >>> dyn = Dynamics.from_expressions(["x"], ["u"], ["d"], {"x": "-x + u + d"})
    >>> rs = ReachSystem(dyn, np.array([-0.1]), np.array([0.1]), np.array([-5.0]),
    ...                  np.array([5.0]), ReachConfig(tau=1.0))
    >>> lo, hi = rs.reach(np.array([[0.0]]), np.array([[1.0]]), np.array([[0.5]]))
    >>> bool(lo[0, 0] < 0.5 * (1 - np.exp(-1)) - 0.1 * (1 - np.exp(-1)) + 1e-6)
    True

    With ``config.validated`` the instance is a
    :class:`hierlt.reach.validated.ValidatedReachSystem` (the proven
    integration bound, ``docs/validated-integration.md``).
    """

    def __new__(cls, *args: Any, **kwargs: Any) -> ReachSystem:
        config = kwargs.get("config", args[5] if len(args) > 5 else None)
        if cls is ReachSystem and getattr(config, "validated", False):
            from hierlt.reach.validated import ValidatedReachSystem

            cls = ValidatedReachSystem
        return super().__new__(cls)

    def __init__(
        self,
        dynamics: Dynamics,
        d_lower: Array,
        d_upper: Array,
        z_lower: Array,
        z_upper: Array,
        config: ReachConfig,
    ) -> None:
        n, q = dynamics.n, dynamics.q
        self.dynamics, self.config = dynamics, config
        self.n, self.p, self.q = n, dynamics.p, q
        self.d_lower, self.d_upper = self._vec(d_lower, q, "d_lower"), self._vec(d_upper, q, "d_upper")
        self.z_lower, self.z_upper = self._vec(z_lower, n, "z_lower"), self._vec(z_upper, n, "z_upper")
        if np.any(self.d_lower > self.d_upper) or not np.all(np.isfinite(self.d_lower + self.d_upper)):
            raise InputError("need finite d_lower <= d_upper")
        if np.any(self.z_lower > self.z_upper):
            raise InputError("need z_lower <= z_upper")
        syms = dynamics.symbols
        zs = dynamics.state_symbols
        self._F = compile_interval_many(dynamics.exprs, syms, strict=False)
        jz, jd = dynamics.jac_z, dynamics.jac_d
        # off-diagonal z-entries and d-entries that are not structurally zero
        self._zent = [(i, j) for i in range(n) for j in range(n) if j != i and jz[i, j] != 0]
        self._dent = [(i, k) for i in range(n) for k in range(q) if jd[i, k] != 0]
        entries = [jz[i, j] for i, j in self._zent] + [jd[i, k] for i, k in self._dent]
        self._J = compile_interval_many(entries, syms, strict=False)
        used = set().union(*(e.free_symbols for e in entries)) if entries else set()
        #: states on which the used Jacobian entries depend: only there is validity checked
        self._jac_rows = np.array([s in used for s in zs], dtype=bool)
        self._jac_idx = [int(j) for j in np.flatnonzero(self._jac_rows)]
        deps = set().union(*(e.free_symbols for e in dynamics.exprs))
        #: states on which f depends: only a change there needs a new F(B) in the Picard iteration
        self._f_rows = np.array([s in deps for s in zs], dtype=bool)
        self._fun = dynamics.point_functions
        self._J_all: IntervalFunction | None = None  # all Jacobian entries, compiled on first use
        self._dl = [float(x) for x in self.d_lower]
        self._dh = [float(x) for x in self.d_upper]
        self._kernel: Any = False  # the compiled engine: not built yet

    @staticmethod
    def _vec(x, m: int, name: str) -> Array:
        a = np.asarray(x, dtype=float).reshape(-1)
        if a.shape != (m,):
            raise InputError(f"{name} must have shape ({m},), got {np.shape(x)}")
        return a

    # ------------------------------------------------------------------ API
    def reach(self, lower: Array, upper: Array, inputs: Array) -> tuple[Array, Array]:
        """Boxes containing every state reachable at time ``tau``.

        Parameters
        ----------
        lower, upper : ndarray, shape (N, n)
            Initial boxes.
        inputs : ndarray, shape (N, p)
            Constant input applied to each box.

        Returns
        -------
        lower, upper : ndarray, shape (N, n)
            Not wrapped in periodic dimensions.
        """
        lo, hi, _, _ = self.reach_with_tube(lower, upper, inputs)
        return lo, hi

    def reach_with_tube(
        self, lower: Array, upper: Array, inputs: Array
    ) -> tuple[Array, Array, Array, Array]:
        """:meth:`reach` and the tube (hull of the a priori enclosures) in one pass."""
        lower, upper, inputs = self._check(lower, upper, inputs)
        kernel = self._compiled()
        if kernel is None:
            return self._reference(lower, upper, inputs)
        out, status = kernel.run(lower, upper, inputs)
        back = np.flatnonzero(status)
        if back.size:  # f unbounded on a box: the reference raises the DomainError
            for o, v in zip(out, self._reference(lower[back], upper[back], inputs[back])):
                o[back] = v
        return out[0], out[1], out[2], out[3]

    def _compiled(self) -> Any:
        """The compiled engine of this system (None: the numpy one runs), built on first use."""
        if self._kernel is False:
            self._kernel = None
            same = type(self)._solve is ReachSystem._solve and type(self)._length is ReachSystem._length
            if self.config.compiled and same:
                from hierlt.reach.kernel import ReachKernel, Unsupported

                try:
                    self._kernel = ReachKernel(self)
                except Unsupported as err:
                    log.debug("numpy reach engine: %s", err)
        return self._kernel

    def _reference(self, lower: Array, upper: Array, inputs: Array
                   ) -> tuple[Array, Array, Array, Array]:
        """:meth:`reach_with_tube` by the numpy engine, on a checked batch."""
        N, n = lower.shape
        cfg = self.config
        out = [np.empty((N, n)) for _ in range(4)]
        for start in range(0, N, cfg.chunk):
            sl = slice(start, min(N, start + cfg.chunk))
            lo = np.ascontiguousarray(lower[sl].T)
            hi = np.ascontiguousarray(upper[sl].T)
            u = np.ascontiguousarray(inputs[sl].T)
            tlo, thi = lo.copy(), hi.copy()
            for _ in range(cfg.substeps):
                lo, hi, blo, bhi = self._advance(lo, hi, u, cfg.substeps, 0)
                np.minimum(tlo, blo, out=tlo)
                np.maximum(thi, bhi, out=thi)
            for o, v in zip(out, (lo, hi, tlo, thi)):
                o[sl] = v.T
        return out[0], out[1], out[2], out[3]

    def jacobian_bounds(self, lower: Array, upper: Array, inputs: Array) -> tuple[Array, Array]:
        """Interval bounds of ``[df/dz, df/dd]`` over each box, its input and ``D``.

        Parameters
        ----------
        lower, upper : ndarray, shape (N, n)
        inputs : ndarray, shape (N, p)

        Returns
        -------
        a, b : ndarray, shape (N, n, n + q)
            Structural zeros are exactly 0; NaN where an entry leaves its domain.
        """
        lower, upper, inputs = self._check(lower, upper, inputs)
        N, n, q = lower.shape[0], self.n, self.q
        if self._J_all is None:
            jac = self.dynamics.jac_z.row_join(self.dynamics.jac_d) if q else self.dynamics.jac_z
            self._J_entries = [(i, j) for i in range(n) for j in range(n + q) if jac[i, j] != 0]
            self._J_all = compile_interval_many(
                [jac[i, j] for i, j in self._J_entries], self.dynamics.symbols, strict=False
            )
        a, b = np.zeros((N, n, n + q)), np.zeros((N, n, n + q))
        vals = self._J_all.eval(*self._args(lower.T.copy(), upper.T.copy(), inputs.T.copy()))
        for (i, j), (lo, hi) in zip(self._J_entries, vals, strict=True):
            a[:, i, j], b[:, i, j] = lo, hi
        return a, b

    def _check(self, lower, upper, inputs) -> tuple[Array, Array, Array]:
        return check_batch(lower, upper, inputs, self.n, self.p)

    # ---------------------------------------------------------- one (sub)step
    def _advance(self, lo: Array, hi: Array, u: Array, parts: int, depth: int
                 ) -> tuple[Array, Array, Array, Array]:
        """One step of length ``tau / parts`` for M boxes, rows first: arrays (n, M), u (p, M).

        Steps 1-4 of the module docstring; the integration of step 5 is the
        hook :meth:`_solve`, and :meth:`_length` the step length the a priori
        enclosure covers. Returns ``(lower, upper, tube_lower, tube_upper)``,
        each (n, M).
        """
        n, M = self.n, lo.shape[1]
        rows = self._jac_idx
        rlo, rhi = np.full((n, M), -np.inf), np.full((n, M), np.inf)
        tlo, thi = rlo.copy(), rhi.copy()
        done = np.zeros(M, dtype=bool)
        finite = np.all(np.isfinite(lo) & np.isfinite(hi), axis=0)
        act = _narrow(slice(None), finite)  # columns still in work: a slice or indices
        if finite.any():
            ok, elo, ehi = self._enclose(lo[:, act], hi[:, act], u[:, act], self._length(parts))
            act, elo, ehi = _narrow(act, ok), _cols(elo, ok), _cols(ehi, ok)
            tlo[:, act], thi[:, act] = elo, ehi
            jlo, jhi = self._region(elo, ehi)
            y0 = np.concatenate([lo[:, act], hi[:, act]])
            for _ in range(_VALIDITY_ROUNDS):
                if not y0.shape[1]:
                    break
                ctx, bad = self._context(jlo, jhi, u[:, act])
                ylo, yhi, hull_lo, hull_hi, conv = self._solve(ctx, y0, parts)
                inside = np.all((hull_lo >= jlo[rows]) & (hull_hi <= jhi[rows]), axis=0)
                sound = conv & ~bad & np.all(np.isfinite(ylo) & np.isfinite(yhi), axis=0)
                good = inside & sound
                g = _narrow(act, good)
                rlo[:, g], rhi[:, g] = _cols(ylo, good), _cols(yhi, good)
                done[g] = True
                retry = ~inside & sound
                if not retry.any():
                    break
                act, y0 = _narrow(act, retry), y0[:, retry]
                hull_lo, hull_hi = hull_lo[:, retry], hull_hi[:, retry]
                jlo, jhi = jlo[:, retry], jhi[:, retry]
                margin = _VALIDITY_MARGIN * (hull_hi - hull_lo)
                margin += 1e-9 * (1.0 + np.abs(hull_lo) + np.abs(hull_hi))
                jlo[rows] = np.where(hull_lo < jlo[rows], hull_lo - margin, jlo[rows])
                jhi[rows] = np.where(hull_hi > jhi[rows], hull_hi + margin, jhi[rows])
        failed = np.flatnonzero(finite & ~done)
        if failed.size:
            flo, fhi, fu = lo[:, failed], hi[:, failed], u[:, failed]
            hopeless = self._singular(flo, fhi, fu)
            if depth < self.config.max_splits and not hopeless.all():
                keep, s = failed[~hopeless], ~hopeless
                alo, ahi, blo, bhi = self._advance(flo[:, s], fhi[:, s], fu[:, s], 2 * parts, depth + 1)
                clo, chi, dlo, dhi = self._advance(alo, ahi, fu[:, s], 2 * parts, depth + 1)
                rlo[:, keep], rhi[:, keep] = clo, chi
                tlo[:, keep], thi[:, keep] = np.minimum(blo, dlo), np.maximum(bhi, dhi)
            if depth == 0:
                log.debug("%d of %d boxes needed a halved step or have no enclosure", failed.size, M)
        return rlo, rhi, tlo, thi

    def _length(self, parts: int) -> float:
        """The length ``tau / parts`` of a step (an upper bound of it)."""
        return self.config.tau / parts

    def _solve(self, ctx: _Context, y0: Array, parts: int
               ) -> tuple[Array, Array, Array, Array, BoolArray]:
        """Step 5: the duplicated system from y0 (2n, M) over a step of ``tau / parts``.

        Returns ``(lower, upper, hull_lo, hull_hi, ok)``: bounds (n, M) of the
        lower and of the upper half at the end of the step, the hull (r, M)
        of both halves along the step in the r states the Jacobian bounds
        depend on, and a (M,) mask of the boxes whose bounds hold. Here: the
        step-doubling estimate (:func:`hierlt.reach.integrator.integrate`),
        padded outward.
        """
        n, rows = self.n, self._jac_idx
        y, delta, hull_lo, hull_hi, conv = integrate(self._field, ctx, y0, self._length(parts),
                                                     self.config, rows)
        pad = error_bound(y, delta, self.config)
        pad += self.config.atol
        pad += _ROUND_REL * np.abs(y)
        # the hull at the stage points (a check, not a bound: the validated engine proves it)
        slack = np.maximum(delta[rows], delta[[n + j for j in rows]])
        slack += _ROUND_REL * (np.abs(hull_lo) + np.abs(hull_hi))
        return y[:n] - pad[:n], y[n:] + pad[n:], hull_lo - slack, hull_hi + slack, conv

    def _singular(self, lo: Array, hi: Array, u: Array) -> BoolArray:
        """Boxes whose Jacobian bounds are not finite already on the initial box.

        Raises DomainError if ``f`` itself leaves its domain there.
        """
        flo, fhi = self._field_bounds(lo, hi, u)
        for i, (a, b) in enumerate(zip(flo, fhi, strict=True)):
            bad = ~(np.isfinite(a) & np.isfinite(b))
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                names = self.dynamics.state_names
                box = ", ".join(f"{s} in [{lo[j, k]:.6g}, {hi[j, k]:.6g}]" for j, s in enumerate(names))
                uu = ", ".join(f"{s} = {u[j, k]:.6g}" for j, s in enumerate(self.dynamics.input_names))
                expr = self.dynamics.exprs[i]
                raise DomainError(
                    f"f_{self.dynamics.state_names[i]} = {expr} has no finite bounds on the box "
                    f"{box} with {uu or 'no input'}: it leaves the domain of a function there"
                )
        _, bad = self._context(lo, hi, u)
        return bad

    # --------------------------------------------------- a priori enclosure
    def _args(self, lo: Array, hi: Array, u: Array):
        rows = list(u)  # the same objects as lower and upper bound: points
        return [*lo, *rows, *self._dl], [*hi, *rows, *self._dh]

    def _field_bounds(self, blo: Array, bhi: Array, u: Array) -> tuple[Array, Array]:
        """Interval extension ``F(B, u, D)``: bounds (n, M) of ``f`` over the boxes."""
        flo, fhi = np.empty_like(blo), np.empty_like(bhi)
        for i, (a, b) in enumerate(self._F.eval(*self._args(blo, bhi, u))):
            flo[i], fhi[i] = a, b  # broadcasts constants
        return flo, fhi

    def _image(self, x0lo: Array, x0hi: Array, flo: Array, fhi: Array, h: float):
        """``X0 + [0, h] [flo, fhi]``, outward rounded; arrays (n, M)."""
        nlo = np.minimum(flo, 0.0)
        nlo *= h
        nlo = np.nextafter(nlo, -np.inf, out=nlo)
        nlo += x0lo
        nhi = np.maximum(fhi, 0.0)
        nhi *= h
        nhi = np.nextafter(nhi, np.inf, out=nhi)
        nhi += x0hi
        return np.nextafter(nlo, -np.inf, out=nlo), np.nextafter(nhi, np.inf, out=nhi)

    def _enclose(self, lo: Array, hi: Array, u: Array, h: float):
        """Interval Picard iteration. Returns ``(ok, lower, upper)``, ok (M,), bounds (n, M).

        ``F`` is re-evaluated only when the candidate changed in a state on
        which ``f`` depends (for the unicycle: theta, which converges at once).
        """
        M = lo.shape[1]
        ok = np.zeros(M, dtype=bool)
        elo, ehi = np.empty_like(lo), np.empty_like(hi)
        act: slice | NDArray[np.intp] = slice(None)  # columns of the arrays below
        x0lo, x0hi, uu = lo, hi, u
        flo, fhi = self._field_bounds(lo, hi, u)
        clo, chi = self._image(lo, hi, flo, fhi, h)
        tiny = 1e-12 * (1.0 + np.abs(clo) + np.abs(chi))  # strict inclusion
        clo -= tiny
        chi += tiny
        active = np.ones(M, dtype=bool)
        changed = True
        for it in range(_PICARD_ITERS):
            if changed:
                flo, fhi = self._field_bounds(clo, chi, uu)
            nlo, nhi = self._image(x0lo, x0hi, flo, fhi, h)
            contained = (nlo > clo) & (nhi < chi)
            inside = np.all(contained, axis=0) & active
            if isinstance(act, slice):
                np.copyto(elo, nlo, where=inside)
                np.copyto(ehi, nhi, where=inside)
                ok |= inside
            else:
                idx = act[inside]
                elo[:, idx], ehi[:, idx] = nlo[:, inside], nhi[:, inside]
                ok[idx] = True
            active &= ~inside & np.all(np.isfinite(nlo) & np.isfinite(nhi), axis=0)
            if not active.any():
                break
            grow = ~contained
            if active.sum() < active.size // 2:  # compact the arrays
                act = np.flatnonzero(active) if isinstance(act, slice) else act[active]
                x0lo, x0hi, uu = x0lo[:, active], x0hi[:, active], uu[:, active]
                flo, fhi, nlo, nhi = flo[:, active], fhi[:, active], nlo[:, active], nhi[:, active]
                clo, chi, grow = clo[:, active], chi[:, active], grow[:, active]
                active = np.ones(active.sum(), dtype=bool)
            grow &= active
            # hull with the image, inflated where the image was not contained
            eps = _PICARD_INFLATE * (1 + it) * (np.maximum(chi, nhi) - np.minimum(clo, nlo))
            eps += 1e-12 * (1.0 + np.abs(nlo) + np.abs(nhi))
            clo = np.where(grow, np.minimum(clo, nlo) - eps, clo)
            chi = np.where(grow, np.maximum(chi, nhi) + eps, chi)
            changed = bool(grow[self._f_rows].any())
        return ok, elo, ehi

    def _region(self, elo: Array, ehi: Array) -> tuple[Array, Array]:
        """Region where the Jacobian bounds are taken: ``B`` slightly inflated
        (or its hull with the state space), unbounded in the states on which no
        used Jacobian entry depends."""
        w = _JAC_INFLATE_REL * (ehi - elo) + _JAC_INFLATE_ABS * (1.0 + np.abs(elo) + np.abs(ehi))
        jlo, jhi = elo - w, ehi + w
        if self.config.global_bounds:
            jlo = np.minimum(jlo, self.z_lower[:, None])
            jhi = np.maximum(jhi, self.z_upper[:, None])
        free = ~self._jac_rows
        jlo[free], jhi[free] = -np.inf, np.inf
        return jlo, jhi

    # ------------------------------------------------- decomposition function
    def _context(self, jlo: Array, jhi: Array, u: Array) -> tuple[_Context, BoolArray]:
        """Cases C1-C4 from the Jacobian bounds over ``[jlo, jhi] x u x D``.

        Returns the context and a (M,) mask of boxes with non-finite bounds.
        """
        n, M = self.n, jlo.shape[1]
        # states on which nothing depends may be unbounded: pass a finite value
        jlo = np.where(self._jac_rows[:, None], jlo, 0.0)
        jhi = np.where(self._jac_rows[:, None], jhi, 0.0)
        vals = self._J.eval(*self._args(jlo, jhi, u))
        bad = np.zeros(M, dtype=bool)
        zmix: list[list] = [[] for _ in range(n)]
        alpha: list[list] = [[] for _ in range(n)]
        dlo: list[list] = [list(self._dl) for _ in range(n)]
        dhi: list[list] = [list(self._dh) for _ in range(n)]
        c: list = [0.0] * n
        nz = len(self._zent)
        for e, (a, b) in enumerate(vals):
            if np.ndim(a) or np.ndim(b):
                a, b = _bcast(a, M), _bcast(b, M)
                bad |= ~(np.isfinite(a) & np.isfinite(b))
            own, al = _cases(a, b)
            if e < nz:
                i, j = self._zent[e]
                mode = 0 if np.all(own) else 1 if not np.any(own) else 2
                zmix[i].append((j, mode, own if mode == 2 else None))
                if np.any(al > 0):
                    alpha[i].append((j, al if np.ndim(al) else float(al)))
            else:
                i, k = self._dent[e - nz]
                lo_k, hi_k = self._dl[k], self._dh[k]
                if np.ndim(own) and not (np.all(own) or not np.any(own)):
                    dlo[i][k], dhi[i][k] = np.where(own, lo_k, hi_k), np.where(own, hi_k, lo_k)
                elif not np.all(own):
                    dlo[i][k], dhi[i][k] = hi_k, lo_k
                if np.any(al > 0):
                    c[i] = c[i] + al * (hi_k - lo_k)
        urows = [np.ascontiguousarray(r) for r in u]
        return _Context(urows, zmix, alpha, dlo, dhi, c), bad

    def _field(self, y: Array, ctx: _Context, out: Array) -> None:
        """Duplicated vector field ``h``: y (2n, M) -> out (2n, M).

        ``out[:n] = g(z, u, d_lo, z*, u, d_hi)`` and
        ``out[n:] = g(z*, u, d_hi, z, u, d_lo)`` with ``z = y[:n]``, ``z* = y[n:]``.
        """
        n = self.n
        rows_lo, rows_hi = list(y[:n]), list(y[n:])
        width: dict[int, Array] = {}
        for i in range(n):
            alo, ahi = mixed_arguments(ctx.zmix[i], rows_lo, rows_hi, np.where)
            flo = self._fun[i](*alo, *ctx.u, *ctx.dlo[i])
            fhi = self._fun[i](*ahi, *ctx.u, *ctx.dhi[i])
            s = ctx.c[i]  # alpha^d (d_hi - d_lo) + sum_j alpha_ij (z*_j - z_j)
            for j, a in ctx.alpha[i]:
                if j not in width:
                    width[j] = rows_hi[j] - rows_lo[j]
                s = s + a * width[j]
            np.subtract(flo, s, out=out[i])
            np.add(fhi, s, out=out[n + i])
