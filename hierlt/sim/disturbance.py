"""Random disturbance signals of the closed-loop simulation (paper, Section VI-B).

Between two sampling instants the true system runs under a time-varying
disturbance in ``D``: a piecewise-constant signal on the integration grid,
half of the time bang-bang (each component at a bound of ``D``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["DisturbanceSignal", "disturbance_signal"]

_MAX_PIECES = 4       # pieces of a disturbance signal per sampling period


@dataclass(frozen=True)
class DisturbanceSignal:
    """One piecewise-constant disturbance over ``substeps`` grid intervals.

    Attributes
    ----------
    values : ndarray, shape (substeps, q)
        Value on each integration substep.
    switches : ndarray of int, shape (pieces - 1,)
        Substeps at which a new piece starts (sorted, in ``1 .. substeps-1``).
    bang : bool
        True if every component of every piece is at ``lo`` or ``hi``.
    """

    values: np.ndarray
    switches: np.ndarray
    bang: bool


def disturbance_signal(rng: np.random.Generator, lower: np.ndarray, upper: np.ndarray,
                       substeps: int, *, max_pieces: int = _MAX_PIECES) -> DisturbanceSignal:
    """Draw a random disturbance signal with values in ``D = [lower, upper]``.

    The number of pieces is uniform in ``1 .. max_pieces`` (at most
    ``substeps``), the switching instants are distinct random points of the
    integration grid, and with probability 1/2 the signal is bang-bang
    (each component of each piece at ``lo`` or ``hi``, independently);
    otherwise each piece is uniform in ``D``.

    Parameters
    ----------
    rng : numpy.random.Generator
    lower, upper : ndarray, shape (q,)
    substeps : int
        Number of integration substeps the signal covers.
    max_pieces : int

    Returns
    -------
    DisturbanceSignal
    """
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    pieces = int(rng.integers(1, min(max_pieces, substeps) + 1))
    switches = np.sort(rng.choice(np.arange(1, substeps), pieces - 1, replace=False)) \
        if pieces > 1 else np.zeros(0, dtype=np.int64)
    bang = bool(rng.random() < 0.5)
    q = len(lower)
    if bang:
        vals = np.where(rng.integers(0, 2, (pieces, q)).astype(bool), upper, lower)
    else:
        vals = lower + (upper - lower) * rng.random((pieces, q))
    piece = np.searchsorted(switches, np.arange(substeps), side="right")
    return DisturbanceSignal(vals[piece], switches.astype(np.int64), bang)
