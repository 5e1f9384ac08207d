"""Where the vector field or its Jacobian is unbounded on the state space Z.

Theorem 1 needs f to be C^1 on Z; ``sqrt(x)``, ``x**(1/3)``, ``1/(x - 5)`` or
``log(x)`` on a Z that reaches the singular point are not, and a synthesis on
them runs its whole budget for nothing. :func:`check_domain` evaluates f and
its Jacobians ``df/dz``, ``df/dd`` in interval arithmetic over boxes of Z (every
input value as a point, the disturbance box as an interval), bisects the
boxes where a bound is not finite, and raises :class:`DomainError` naming the
expression and a small box where it stays unbounded. Bisection removes the
false alarms of interval arithmetic (``1/(x**2 - 2*x + 2)`` over a wide box);
a true singularity stays in every box around it.
"""

from __future__ import annotations

import numpy as np
import sympy as sp
from numpy.typing import ArrayLike

from hierlt.dynamics.intervals import compile_interval_many
from hierlt.dynamics.model import Dynamics
from hierlt.errors import DomainError

__all__ = ["check_domain"]

#: Input combinations evaluated as points; beyond this, their hull is used.
_MAX_POINTS = 256


def _entries(dyn: Dynamics) -> tuple[list[str], list[sp.Expr]]:
    """Labels and expressions: every f_i, then every non-zero entry of df/dz and df/dd."""
    labels, exprs = [], []
    for i, s in enumerate(dyn.state_names):
        labels.append(f"dynamics.{s} = {dyn.exprs[i]}")
        exprs.append(dyn.exprs[i])
    for i, s in enumerate(dyn.state_names):
        for var in dyn.state_symbols + dyn.disturbance_symbols:
            entry = dyn.exprs[i].diff(var)
            if entry != 0 and not entry.is_number:
                labels.append(f"the Jacobian entry d({s})/d{var} = {entry} (of dynamics.{s})")
                exprs.append(entry)
    return labels, exprs


def _bad(fn, lo: np.ndarray, hi: np.ndarray, u_lo: np.ndarray, u_hi: np.ndarray,
         d_lo: np.ndarray, d_hi: np.ndarray) -> np.ndarray:
    """Bool array (B, E): entry e is not finitely bounded on box b for some input."""
    b, m = lo.shape[0], u_lo.shape[0]

    def rep(a: np.ndarray, k: int) -> list[np.ndarray]:
        return [np.repeat(a[:, k], m)] if a.ndim == 2 else []

    z_lo = [np.repeat(lo[:, k], m) for k in range(lo.shape[1])]
    z_hi = [np.repeat(hi[:, k], m) for k in range(hi.shape[1])]
    ul = [np.tile(u_lo[:, k], b) for k in range(u_lo.shape[1])]
    uh = [np.tile(u_hi[:, k], b) for k in range(u_hi.shape[1])]
    dl = [np.full(b * m, x) for x in d_lo]
    dh = [np.full(b * m, x) for x in d_hi]
    with np.errstate(all="ignore"):
        out = fn.eval(z_lo + ul + dl, z_hi + uh + dh)
    bad = np.stack([~(np.isfinite(np.broadcast_to(elo, (b * m,)))
                      & np.isfinite(np.broadcast_to(ehi, (b * m,)))) for elo, ehi in out], axis=1)
    return np.asarray(bad.reshape(b, m, -1).any(axis=1))


def check_domain(dyn: Dynamics, z_lower: ArrayLike, z_upper: ArrayLike,
                 inputs: np.ndarray, d_lower: ArrayLike, d_upper: ArrayLike, *,
                 depth: int = 30, max_boxes: int = 512) -> None:
    """Raise :class:`DomainError` if f or its Jacobian is unbounded somewhere on Z.

    Parameters
    ----------
    dyn : Dynamics
        The vector field.
    z_lower, z_upper : array_like, shape (n,)
        The state space Z.
    inputs : ndarray, shape (M, p)
        The input values U_a.
    d_lower, d_upper : array_like, shape (q,)
        The disturbance box D.
    depth : int
        Bisections of a box where a bound is not finite before it is reported.
    max_boxes : int
        Boxes kept per bisection level.

    Raises
    ------
    DomainError
        Naming the expression (f_i or a Jacobian entry) and a box of Z on which
        its interval bound is not finite.
    """
    labels, exprs = _entries(dyn)
    fn = compile_interval_many(exprs, dyn.symbols, strict=False)
    inputs = np.asarray(inputs, dtype=float).reshape(-1, dyn.p)
    if inputs.shape[0] > _MAX_POINTS:
        u_lo, u_hi = inputs.min(axis=0, keepdims=True), inputs.max(axis=0, keepdims=True)
    else:
        u_lo = u_hi = inputs
    span = np.asarray(z_upper, float) - np.asarray(z_lower, float)
    lo = np.asarray(z_lower, float).reshape(1, -1)
    hi = np.asarray(z_upper, float).reshape(1, -1)
    d_lo, d_hi = np.asarray(d_lower, float), np.asarray(d_upper, float)
    for level in range(depth + 1):
        bad = _bad(fn, lo, hi, u_lo, u_hi, d_lo, d_hi)
        rows = bad.any(axis=1)
        if not rows.any():
            return
        if level == depth:
            e = int(np.argmax(bad[rows][0]))
            box = ", ".join(f"{s} in [{a:.9g}, {b:.9g}]"
                            for s, a, b in zip(dyn.state_names, lo[rows][0], hi[rows][0]))
            raise DomainError(f"{labels[e]} is unbounded near {box}: f must be C^1 on Z "
                              f"(Theorem 1); shrink the state range or change the expression")
        lo, hi = lo[rows][:max_boxes], hi[rows][:max_boxes]
        k = np.argmax((hi - lo) / span, axis=1)
        mid = (lo[np.arange(len(k)), k] + hi[np.arange(len(k)), k]) / 2
        lo2, hi2 = lo.copy(), hi.copy()
        hi[np.arange(len(k)), k] = mid
        lo2[np.arange(len(k)), k] = mid
        lo, hi = np.concatenate([lo, lo2]), np.concatenate([hi, hi2])
