"""The order in which a pool of workers takes the routes.

A pool's workers take the routes in the order they were submitted, each one the
next when it is free (list scheduling). A route's time grows about linearly with
its length, so the order is chosen for the smallest makespan under that model:
every order is tried up to :data:`EXHAUSTIVE` routes, longest first beyond.
Longest first alone can lose: the office's routes of 22, 19, 17, 17 and 12 steps
on 2 workers end at 48 step-times that way, and at 46 in the order 22, 17, 17, 19, 12.

>>> order({"a": 22, "b": 19, "c": 17, "d": 17, "e": 12}, 2)
['a', 'c', 'd', 'b', 'e']
>>> makespan([22, 19, 17, 17, 12], 2), makespan([22, 17, 17, 19, 12], 2)
(48.0, 46.0)
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Mapping, Sequence

#: Routes up to which every order is tried (7! = 5,040 orders, about 20 ms).
EXHAUSTIVE = 7


def makespan(costs: Sequence[float], workers: int) -> float:
    """When the last of ``workers`` ends, each taking the next of ``costs`` when free."""
    free = [0.0] * max(1, workers)
    for cost in costs:
        heapq.heapreplace(free, free[0] + cost)
    return max(free)


def order(costs: Mapping[str, float], workers: int) -> list[str]:
    """The names of ``costs`` in the order to submit them to ``workers``: longest
    first, unless another order (searched up to :data:`EXHAUSTIVE` names) ends sooner;
    ties keep the earlier order."""
    best = sorted(costs, key=lambda name: -costs[name])
    if len(best) > EXHAUSTIVE or workers < 2 or len(best) <= workers:
        return best
    end = makespan([costs[n] for n in best], workers)
    for perm in itertools.permutations(best):
        span = makespan([costs[n] for n in perm], workers)
        if span < end:
            best, end = list(perm), span
    return best
