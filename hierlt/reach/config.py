"""Settings of the reachability analysis (:class:`ReachConfig`) and the batch checks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hierlt.errors import InputError

__all__ = ["ReachConfig", "check_batch", "MAX_SPLITS"]

#: Largest ``max_splits``: 2^62 steps of ``tau / 2^62`` still count in an int64.
MAX_SPLITS = 62


@dataclass(frozen=True)
class ReachConfig:
    """Settings of the reachability analysis.

    Parameters
    ----------
    tau : float
        Sampling period: the time horizon of :meth:`ReachSystem.reach`.
    substeps : int
        ``[0, tau]`` is cut into this many pieces, each with a fresh a priori
        enclosure and fresh Jacobian bounds from the current box (beyond the
        paper, which uses 1). Measured on the office's box sizes
        (``bench/bench_reach.py``): 2 pieces narrow x and y by about 4 % and
        8 pieces by about 6 %, for 2.2 and 8.4 times the cost; the gain falls
        to 2 % on the finest boxes the refinement makes. The default 1 keeps
        the paper's method; raise it where tightness matters more than time.
    global_bounds : bool
        Bound the Jacobians over the whole state space ``[z_lower, z_upper]``
        (hull with the local enclosure, so that it stays sound when a box
        leaves the state space) instead of the local enclosure (Remark 4).
        Needs a bounded state space in the states the Jacobian depends on.
        On the unicycle this gives boxes 40 % wider than local bounds.
    steps : int
        Dormand-Prince 5 steps per (sub)step of the coarse solution; the
        result is the solution with ``2 steps``. The default 1 suffices on the
        office unicycle (``tau = 4``, one sub-step): the 2-step solution is
        within 6e-7 box widths of the exact one and every box meets the
        default ``rtol`` at once (``|delta| <= 2.5e-5`` widths).
    rtol, atol : float
        Integration error control. The difference ``delta`` between the
        solutions with ``m`` and ``2m`` steps must satisfy
        ``|delta| <= rtol * width + atol`` in every coordinate of both halves
        (``width`` of the resulting box), otherwise ``m`` is doubled for that
        box (up to ``max_steps``). The result is padded outward by
        ``tol * max_j(|delta_j| / tol_j) + atol + 64 eps |y|`` with ``tol =
        rtol * width + atol``: the weighted max norm of ``delta`` over the
        box's coordinates (:func:`hierlt.reach.integrator.error_bound`). For a
        method of order 5 the error of the finer solution is about
        ``|delta| / 31``; the padding was at least 28 times the true error on
        4,000 office boxes. ``rtol = 1e-4`` keeps the padding below 1e-4 box
        widths.
    max_steps : int
        Largest number of steps per (sub)step; a box that does not meet the
        tolerance then is handled on two half steps.
    max_splits : int
        Largest number of recursive halvings of a (sub)step (when the Picard
        iteration does not contract or the validity check keeps failing);
        beyond it the box gets ``[-inf, inf]``. At most :data:`MAX_SPLITS`.
    validated : bool
        Replace the padded error estimate by a proven enclosure of the
        duplicated system's solution (interval Taylor method with its
        Lagrange remainder over an a priori enclosure of the duplicated
        trajectory, :mod:`hierlt.reach.validated`, argument in
        ``docs/validated-integration.md``). ``steps``, ``rtol``, ``atol`` and
        ``max_steps`` then drive its sub-stepping rule. Slower (numpy).
    chunk : int
        Boxes processed at a time by the numpy engine (keeps the working
        set in cache).
    compiled : bool
        Run the compiled engine (:mod:`hierlt.reach.kernel`, the default).
        False runs the numpy reference that the tests compare it with; the
        two agree to the last bits of the libm functions. The validated
        engine is numpy only.
    """

    tau: float
    substeps: int = 1
    global_bounds: bool = False
    steps: int = 1
    rtol: float = 1e-4
    atol: float = 1e-9
    max_steps: int = 64
    max_splits: int = 8
    validated: bool = False
    chunk: int = 8192
    compiled: bool = True

    def __post_init__(self) -> None:
        if not (np.isfinite(self.tau) and self.tau > 0):
            raise InputError(f"tau must be positive and finite, got {self.tau}")
        for name in ("substeps", "steps", "max_steps", "chunk"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.max_splits < 0 or self.rtol < 0 or self.atol <= 0:
            raise InputError("need max_splits >= 0, rtol >= 0 and atol > 0")
        if self.max_splits > MAX_SPLITS:
            raise InputError(f"max_splits must be <= {MAX_SPLITS} (a step of tau / 2^max_splits; "
                             f"the kernel counts steps in int64), got {self.max_splits}")


def check_batch(lower, upper, inputs, n: int, p: int) -> tuple[NDArray, NDArray, NDArray]:
    """Validate a batch of boxes and inputs; returns them as float arrays.

    Parameters
    ----------
    lower, upper : array_like, shape (N, n)
        Boxes; infinite bounds are allowed (their results are ``[-inf, inf]``).
    inputs : array_like, shape (N, p)

    Raises
    ------
    InputError
        On a wrong shape, differing batch sizes, a NaN bound, an inverted box
        (``lower > upper``) or a non-finite input.
    """
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    inputs = np.asarray(inputs, dtype=float)
    if inputs.ndim == 2 and inputs.shape[1] == 0 and lower.ndim == 2:
        inputs = inputs.reshape(lower.shape[0], 0)
    for name, arr, m in (("lower", lower, n), ("upper", upper, n), ("inputs", inputs, p)):
        if arr.ndim != 2 or arr.shape[1] != m:
            raise InputError(f"{name} must have shape (N, {m}), got {arr.shape}")
    if not lower.shape[0] == upper.shape[0] == inputs.shape[0]:
        raise InputError(f"batch sizes differ: {lower.shape[0]}, {upper.shape[0]}, {inputs.shape[0]}")
    if np.isnan(lower).any() or np.isnan(upper).any():
        k = int(np.flatnonzero(np.isnan(lower).any(axis=1) | np.isnan(upper).any(axis=1))[0])
        raise InputError(f"box {k} has a NaN bound")
    if np.any(lower > upper):
        k = int(np.flatnonzero((lower > upper).any(axis=1))[0])
        raise InputError(f"need lower <= upper in every box (box {k} is inverted)")
    if not np.all(np.isfinite(inputs)):
        k = int(np.flatnonzero(~np.isfinite(inputs).all(axis=1))[0])
        raise InputError(f"inputs must be finite (input {k} is not)")
    return lower, upper, inputs
