"""The margin bisections (hierlt.synth.margins) on a monotone test with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from hierlt.synth import margins


def _passes(threshold: np.ndarray):
    """A box (one row) passes while it grows by at most its threshold; counts the calls."""
    calls = []

    def passes(lo: np.ndarray, hi: np.ndarray, grow: np.ndarray) -> np.ndarray:
        calls.append(len(lo))
        return grow <= threshold[lo[:, 0].astype(int)]

    return passes, calls


@pytest.mark.parametrize("seed, boxes", [(0, 1), (1, 7), (2, 64), (3, 65), (4, 500)])
def test_both_bisections_find_the_largest_passing_margin(seed, boxes):
    rng = np.random.default_rng(seed)
    size = 1.65
    threshold = rng.uniform(0, size, boxes)
    threshold[rng.integers(boxes)] = 0.0  # one that passes only without growing
    lo = np.arange(boxes, dtype=float)[:, None].repeat(2, axis=1)
    passes, calls = _passes(threshold)
    each = margins.clearance(passes, size, lo, lo + 1)
    assert np.all(each <= threshold) and np.all(threshold - each <= size * 2.0**-margins.ROUNDS)
    passes, calls = _passes(threshold)
    assert margins.min_clearance(passes, size, lo, lo + 1) == each.min()
    assert len(calls) < margins.ROUNDS  # several rounds per call once few boxes are left


def test_a_margin_beyond_the_largest_trial_is_the_largest_trial():
    passes, _ = _passes(np.array([10.0]))
    lo = np.zeros((1, 2))
    got = margins.min_clearance(passes, 1.0, lo, lo + 1)
    assert got == margins.clearance(passes, 1.0, lo, lo + 1)[0] == 1.0 - 2.0**-margins.ROUNDS
