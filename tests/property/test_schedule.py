"""The pool's route order (hierlt.synth.schedule) against brute force: a permutation of
the routes whose makespan under list scheduling is never above longest-first, and is
the least of all orders when they are few enough to be searched."""

from __future__ import annotations

import itertools

from hypothesis import given, settings
from hypothesis import strategies as st

from hierlt.synth import schedule

costs = st.dictionaries(st.text("abcdefghij", min_size=1, max_size=3),
                        st.integers(1, 60), min_size=1, max_size=9)


def _simulated(order: list[str], costs: dict[str, int], workers: int) -> int:
    """The makespan by hand: each route goes to the worker that is free first (the
    lowest-numbered on a tie), as a pool's workers take the next task."""
    ends = [0] * workers
    for name in order:
        k = ends.index(min(ends))
        ends[k] += costs[name]
    return max(ends)


@settings(max_examples=150, deadline=None)
@given(costs, st.integers(1, 4))
def test_the_order_ends_no_later_than_longest_first(costs: dict[str, int], workers: int) -> None:
    got = schedule.order(costs, workers)
    assert sorted(got) == sorted(costs)
    lpt = sorted(costs, key=lambda n: -costs[n])
    assert schedule.makespan([costs[n] for n in got], workers) == _simulated(got, costs, workers)
    assert _simulated(got, costs, workers) <= _simulated(lpt, costs, workers)
    if len(costs) <= 6:
        best = min(_simulated(list(p), costs, workers) for p in itertools.permutations(costs))
        assert _simulated(got, costs, workers) == best
