"""Interval over-approximation of reachable sets (Theorem 1 of the paper), compiled.

For a batch of boxes ``[lower, upper]`` and constant inputs ``u``,
:meth:`ReachSystem.reach` returns boxes that provably contain every state
reached at time ``tau`` from any initial state in the box, under any
(measurable, time-varying) disturbance with values in ``D = [d_lower, d_upper]``.
The work is done by a numba kernel generated from the symbolic model
(:mod:`hierlt.reach.kernel`), one box at a time and in parallel over the boxes
(``numba.prange``; every box is independent, so the results do not depend on
the number of threads). :mod:`hierlt.reach.reference` keeps the vectorized
numpy implementation of the same method, which the tests compare against.

The method, per (sub)step ``[0, h]`` and for each box:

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
   step doubling and padded outward, see :class:`ReachConfig`.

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

import numpy as np
from numpy.typing import NDArray

from hierlt.dynamics.intervals import compile_interval_many
from hierlt.dynamics.model import Dynamics
from hierlt.errors import DomainError, InputError
from hierlt.reach.config import ReachConfig, check_batch
from hierlt.reach.kernel import load_kernel

__all__ = ["ReachSystem"]

Array = NDArray[np.float64]


def _vector(x, m: int, name: str) -> Array:
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (m,):
        raise InputError(f"{name} must have shape ({m},), got {np.shape(x)}")
    return a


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

    Notes
    -----
    The kernel is generated when the system is built and compiled on the
    first call of :meth:`reach` (or :meth:`compile`); numba caches the
    machine code on disk (see :mod:`hierlt.dynamics.codegen`), so later
    processes load it.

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
    """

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
        self.d_lower, self.d_upper = _vector(d_lower, q, "d_lower"), _vector(d_upper, q, "d_upper")
        self.z_lower, self.z_upper = _vector(z_lower, n, "z_lower"), _vector(z_upper, n, "z_upper")
        if np.any(self.d_lower > self.d_upper) or not np.all(np.isfinite(self.d_lower + self.d_upper)):
            raise InputError("need finite d_lower <= d_upper")
        if np.any(self.z_lower > self.z_upper):
            raise InputError("need z_lower <= z_upper")
        c = config
        self._cfg = np.array([c.steps, c.rtol, c.atol, c.max_steps, float(c.global_bounds), c.max_splits])
        self._kernel = self._validated = None
        if config.validated:  # the proven integration bound (numpy), see hierlt.reach.validated
            self._validated_system()

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_kernel": None, "_validated": None}  # rebuilt on use

    def _validated_system(self):
        if self._validated is None:
            from hierlt.reach.validated import ValidatedReachSystem

            self._validated = ValidatedReachSystem(self.dynamics, self.d_lower, self.d_upper, self.z_lower,
                                                   self.z_upper, self.config)
        return self._validated

    def compile(self) -> None:
        """Load (and if needed compile) the kernel now rather than on the first :meth:`reach`."""
        if self._kernel is None:
            kernel = load_kernel(self.dynamics)
            n = self.n
            kernel.reach_batch(np.zeros((0, n)), np.zeros((0, n)), np.zeros((0, self.p)), self.d_lower,
                               self.d_upper, self.z_lower, self.z_upper, 1.0, 1, self._cfg,
                               np.empty((4, 0, n)))
            self._kernel = kernel

    # ------------------------------------------------------------------ API
    def reach(self, lower: Array, upper: Array, inputs: Array) -> tuple[Array, Array]:
        """Boxes containing every state reachable at time ``tau``.

        Parameters
        ----------
        lower, upper : ndarray, shape (N, n)
            Initial boxes (infinite bounds allowed: the result is then
            ``[-inf, inf]``).
        inputs : ndarray, shape (N, p)
            Constant input applied to each box.

        Returns
        -------
        lower, upper : ndarray, shape (N, n)
            Not wrapped in periodic dimensions.

        Raises
        ------
        InputError
            On wrong shapes, NaN bounds, inverted boxes or non-finite inputs.
        DomainError
            Where ``f`` itself has no finite bound on a box.
        """
        lo, hi, _, _ = self.reach_with_tube(lower, upper, inputs)
        return lo, hi

    def reach_with_tube(
        self, lower: Array, upper: Array, inputs: Array
    ) -> tuple[Array, Array, Array, Array]:
        """:meth:`reach` and the tube in one pass: ``(lower, upper, tube_lower, tube_upper)``.

        The tube, shape (N, n), contains every trajectory on the whole
        period ``[0, tau]``: the hull over the (sub)steps of the a priori
        enclosures.
        """
        if self.config.validated:
            return self._validated_system().reach_with_tube(lower, upper, inputs)
        lower, upper, inputs = check_batch(lower, upper, inputs, self.n, self.p)
        self.compile()
        N, n = lower.shape
        out = np.empty((4, N, n))
        cfg = self.config
        status = self._kernel.reach_batch(
            np.ascontiguousarray(lower), np.ascontiguousarray(upper), np.ascontiguousarray(inputs),
            self.d_lower, self.d_upper, self.z_lower, self.z_upper, float(cfg.tau), int(cfg.substeps),
            self._cfg, out,
        )
        bad = np.flatnonzero(status >= 2)
        if bad.size:
            raise self._domain_error(int(bad[0]), int(status[bad[0]]) - 2, out[0, bad[0]], out[1, bad[0]],
                                     inputs[bad[0]])
        return out[0], out[1], out[2], out[3]

    def _domain_error(self, k: int, i: int, lo: Array, hi: Array, u: Array) -> DomainError:
        dyn = self.dynamics
        box = ", ".join(f"{s} in [{lo[j]:.6g}, {hi[j]:.6g}]" for j, s in enumerate(dyn.state_names))
        uu = ", ".join(f"{s} = {u[j]:.6g}" for j, s in enumerate(dyn.input_names))
        return DomainError(
            f"f_{dyn.state_names[i]} = {dyn.exprs[i]} has no finite bounds on the box {box} "
            f"with {uu or 'no input'} (from box {k} of the batch): it leaves the domain of a function there"
        )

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
        lower, upper, inputs = check_batch(lower, upper, inputs, self.n, self.p)
        N, n, q = lower.shape[0], self.n, self.q
        dyn = self.dynamics
        jac = dyn.jac_z.row_join(dyn.jac_d) if q else dyn.jac_z
        entries = [(i, j) for i in range(n) for j in range(n + q) if jac[i, j] != 0]
        fn = compile_interval_many([jac[i, j] for i, j in entries], dyn.symbols, strict=False)
        a, b = np.zeros((N, n, n + q)), np.zeros((N, n, n + q))
        us = list(inputs.T)
        vals = fn.eval([*lower.T, *us, *self.d_lower], [*upper.T, *us, *self.d_upper])
        for (i, j), (lo, hi) in zip(entries, vals, strict=True):
            a[:, i, j], b[:, i, j] = lo, hi
        return a, b
