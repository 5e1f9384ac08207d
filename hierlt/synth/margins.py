"""Robustness margins: how far reach boxes can grow along the workspace dimensions and
still land on valid places only (the ``margin`` of each step in ``synth.h5``).

Both functions bisect on a test ``passes(lower, upper, grow)`` that is monotone in
the margin (a box that passes at some margin passes at every smaller one); for a step
of a route it is the refinement's :meth:`~hierlt.synth.targets.Targets.ok`.
Each is a lower bound within ``size / 2**ROUNDS`` of the largest margin that passes.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["MARGIN_BATCH", "MARGIN_LEVELS", "ROUNDS", "clearance", "min_clearance"]

#: ``passes(lower (K, n), upper (K, n), grow (K,)) -> ok (K,)``
Test = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

#: Rounds of each bisection: within 1e-9 of the cell size.
ROUNDS = 32
#: Rounds of the smallest-margin bisection that one test decides once at most
#: MARGIN_BATCH boxes are left (:func:`min_clearance`): 15 trial margins a call.
MARGIN_LEVELS = 4
MARGIN_BATCH = 64


def clearance(passes: Test, size: float, rlo: np.ndarray, rhi: np.ndarray) -> np.ndarray:
    """The margin of each box (K, n) in ``[0, size]``, by one bisection per box, shape (K,)."""
    good, bad = np.zeros(len(rlo)), np.full(len(rlo), size)
    for _ in range(ROUNDS):
        mid = (good + bad) / 2
        ok = passes(rlo, rhi, mid)
        good, bad = np.where(ok, mid, good), np.where(ok, bad, mid)
    return good


def min_clearance(passes: Test, size: float, rlo: np.ndarray, rhi: np.ndarray) -> float:
    """``clearance(passes, size, rlo, rhi).min()`` by one bisection on the smallest margin.

    A box that passes at a trial margin the others fail cannot hold the minimum and is
    dropped, so later rounds test only the few nearest boxes. It follows the bisection
    of the box with the smallest margin, so it agrees with the minimum over boxes up to
    the precision of either.

    Once few boxes are left, one call of ``passes`` decides the next
    :data:`MARGIN_LEVELS` rounds: it tests every trial margin they could reach (the
    bisection's tree, 2**L - 1 of them), and the rounds follow the answers. The test is
    monotone in the margin, so the boxes that an earlier round would have dropped pass
    the smaller margins of later ones and change no answer: the rounds are those of
    the bisection one round at a time (tested), at 32 rounds in about 9 calls.
    """
    good, bad = 0.0, size
    act = np.arange(len(rlo))
    rounds = ROUNDS
    while rounds:
        levels = min(rounds, 1 if len(act) > MARGIN_BATCH else MARGIN_LEVELS)
        rounds -= levels
        # the trial margins of the next rounds, in heap order: node i's trial is the
        # middle of its interval; 2i+1 follows a failure (bad = mid), 2i+2 a pass
        spans: list[tuple[float, float]] = [(good, bad)]
        mids: list[float] = []
        while len(mids) < 2 ** levels - 1:
            g, b = spans[len(mids)]
            mids.append((g + b) / 2)
            spans += [(g, mids[-1]), (mids[-1], b)]
        trial = np.repeat(mids, len(act))
        ok = passes(np.tile(rlo[act], (len(mids), 1)), np.tile(rhi[act], (len(mids), 1)),
                    trial).reshape(len(mids), len(act))
        node, failed = 0, -1
        for _ in range(levels):
            if ok[node].all():
                good, node = mids[node], 2 * node + 2
            else:
                bad, failed, node = mids[node], node, 2 * node + 1
        if failed >= 0:  # the boxes failing at the smallest margin that failed
            act = act[~ok[failed]]
    return good
