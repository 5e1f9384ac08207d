"""The results of Algorithm 1 on one route: :class:`RouteResult` (the controller and
its status) and :class:`RefinerState` (a resumable snapshot)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import artifacts
from .partition import StepController

__all__ = ["RefinerState", "RouteResult"]

@dataclass(frozen=True)
class RouteResult:
    """The outcome of Algorithm 1 on one route (a result, also when it failed).

    Attributes
    ----------
    route : ndarray of int, shape (r+1, w)
    steps : list of StepController
        Controllers of steps 0 .. r-1.
    success : bool
    status : str
        ``solved``, ``max_iterations``, ``time_limit``, ``max_memory``, ``max_symbols`` or
        ``max_depth``.
    message : str
    iterations : int
    reach_pairs : int
    seconds : float
    empty_steps : tuple of int
        Steps whose valid set was empty when the run stopped.
    alternative : int
        Which route of the pair this is: 0 the shortest, k the k-th
        alternative tried by plan revision.
    """

    route: np.ndarray
    steps: list[StepController]
    success: bool
    status: str
    message: str
    iterations: int
    reach_pairs: int
    seconds: float
    empty_steps: tuple[int, ...] = ()
    alternative: int = 0

    @property
    def symbols(self) -> int:
        return sum(s.size for s in self.steps)

    @property
    def valid_symbols(self) -> int:
        return sum(int(s.valid.sum()) for s in self.steps)

    @property
    def margin(self) -> float:
        """The smallest margin achieved over the steps (NaN when not recorded)."""
        m = [s.margin for s in self.steps if np.isfinite(s.margin)]
        return float(min(m)) if m else float("nan")


@dataclass(frozen=True)
class RefinerState:
    """A resumable snapshot of Algorithm 1, taken between two iterations.

    The reach caches are not kept: on resume, the invalid symbols of the
    steps already visited are known to be invalid against the current valid
    sets (that is the loop invariant), and their reach boxes are recomputed
    only if a target grows. So a resumed run makes the same decisions as an
    uninterrupted one.

    Attributes
    ----------
    route : ndarray of int, shape (r+1, w)
    k : int
        The step the outer loop of Algorithm 1 is at (its valid set computed).
    iterations, clock, reach_pairs : int
    seconds : float
        Time spent before the snapshot.
    steps : list of dict
        Per step: ``level``, ``index``, ``depth``, ``valid``, ``control``
        arrays and the ``refinements``, ``touched`` and ``version`` counters.
    """

    route: np.ndarray
    k: int
    iterations: int
    clock: int
    reach_pairs: int
    seconds: float
    steps: list[dict[str, Any]]

    def to_payload(self) -> dict[str, Any]:
        """The ``hierlt.checkpoint.state`` group (codec in :mod:`hierlt.artifacts.kinds`)."""
        return artifacts.encode("hierlt.checkpoint.state", self)

    @classmethod
    def from_payload(cls, tree: dict[str, Any]) -> RefinerState:
        """Inverse of :meth:`to_payload`."""
        state: RefinerState = artifacts.decode_tree(tree, "hierlt.checkpoint.state")
        return state
