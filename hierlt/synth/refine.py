"""Layer 3: abstraction refinement along one route (Algorithm 1 of the paper, Section V).

For a route ``sigma_0 ... sigma_r`` of workspace cells, each step ``k < r``
holds a partition of the box ``sigma_k x (other dimensions)`` into symbols
(:mod:`hierlt.synth.partition`); whether a reach box meets only valid places
of the next step is answered exactly by :mod:`hierlt.synth.coverage`.

Validity (``ValidSet`` in the paper): symbol ``s`` of step ``k`` is valid if,
for some input ``u`` (the first in U_a order, as in the paper), the reach box
``R(s, u)`` lies in the state space, inside the next cell ``sigma_{k+1}``,
and meets only valid places of step ``k+1`` -- valid symbols in ``full``
mode, valid positions (some valid symbol over them, any value of the other
dimensions) in ``projection`` mode (the paper's V_2D). Step ``r`` is valid
everywhere.

Beyond the paper, three things keep the work small without changing the
answer:

- Reach boxes are computed lazily, in vectorized rounds: every symbol tries
  its next candidate input in U_a order, and boxes are cached per (symbol,
  input) for the symbols still invalid. Splitting computes only the children,
  and a symbol is rechecked only when the valid set of the next step grew.
- An input is a candidate only if the nominal successor of the symbol's
  centre lands on a valid place: the reach box contains that point, so
  otherwise the box cannot be valid either.
- In ``projection`` mode, a symbol over positions that are all valid already
  is retired (never checked or split again): it cannot enlarge V_2D. The
  route is solved when V_2D covers the first cell, since the system
  re-orients at the first sampling instant as at every other.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError
from ..problem import Problem
from .coverage import Coverage, tube_admissible
from .partition import PendingCache, StepController, StepPartition, _boxes, step_box

__all__ = [
    "Layer3",
    "RouteResult",
    "Progress",
    "RefinerState",
    "refine_route",
    "make_reach",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Progress:
    """A progress report of one route, passed to the ``progress`` callback."""

    iteration: int
    step: int
    steps: int
    symbols: int
    valid: int
    reach_pairs: int
    elapsed: float


class Layer3:
    """Everything about a problem that layer 3 needs, built once.

    Parameters
    ----------
    problem : Problem
        The validated problem.
    reach : object, optional
        Anything with ``reach(lower, upper, inputs)`` (and ``reach_with_tube``
        when ``synthesis.intersample`` is on); by default a
        :class:`hierlt.reach.ReachSystem` built from the problem.
    """

    def __init__(self, problem: Problem, reach: Any = None) -> None:
        self.problem = problem
        cfg = problem.synthesis
        self.config = cfg
        self.n = len(problem.state)
        self.lower = problem.state_lower
        self.upper = problem.state_upper
        self.periodic = problem.periodic
        self.inputs = problem.input_values  # (M, p)
        self.ws = problem.workspace
        self.axes = np.array(self.ws.axes)
        self.is_ws = np.zeros(self.n, dtype=bool)
        self.is_ws[self.axes] = True
        split = dict(cfg.initial_split)
        self.init = np.array([1 if self.is_ws[i] else split.get(s.name, 1)
                              for i, s in enumerate(problem.state)], dtype=np.int64)
        self.grid_dims = self.axes if cfg.valid_set == "projection" else np.arange(self.n)
        self.reach = reach if reach is not None else make_reach(problem)
        self.free = self.ws.free_mask()
        #: Dynamics for the point prefilter (None: compute every reach box).
        self.dynamics = getattr(self.reach, "dynamics", None)
        self.d_mid = (problem.d_lower + problem.d_upper) / 2


def make_reach(problem: Problem) -> Any:
    """The :class:`hierlt.reach.ReachSystem` of a problem, from its synthesis options."""
    from ..dynamics import Dynamics
    from ..reach import ReachConfig, ReachSystem

    dyn = Dynamics.from_expressions(problem.state_names, problem.input_names,
                                    problem.disturbance_names, dict(problem.dynamics))
    kw: dict[str, Any] = {"tau": problem.tau, "global_bounds": problem.synthesis.global_bounds,
                          "validated": problem.synthesis.validated}
    if problem.synthesis.substeps is not None:
        kw["substeps"] = problem.synthesis.substeps
    return ReachSystem(dyn, problem.d_lower, problem.d_upper, problem.state_lower,
                       problem.state_upper, ReachConfig(**kw))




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
        ``solved``, ``max_iterations``, ``time_limit``, ``max_symbols`` or ``max_depth``.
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
        return {"route": self.route, "k": self.k, "iterations": self.iterations,
                "clock": self.clock, "reach_pairs": self.reach_pairs, "seconds": self.seconds,
                "steps": {f"{i:04d}": dict(st) for i, st in enumerate(self.steps)}}

    @classmethod
    def from_payload(cls, tree: dict[str, Any]) -> RefinerState:
        steps = [tree["steps"][key] for key in sorted(tree["steps"])
                 if isinstance(tree["steps"][key], dict)]
        return cls(np.asarray(tree["route"]), int(tree["k"]), int(tree["iterations"]),
                   int(tree["clock"]), int(tree["reach_pairs"]), float(tree["seconds"]),
                   [{key: st[key] for key in _STATE_KEYS} for st in steps])


_STATE_KEYS = ("level", "index", "depth", "valid", "control", "refinements", "touched", "version")


class _Refiner:
    """State of Algorithm 1 on one route."""

    def __init__(self, l3: Layer3, route: np.ndarray) -> None:
        self.l3 = l3
        self.route = np.asarray(route, dtype=np.int64)
        M = len(l3.inputs)
        self.steps = []
        for cell in self.route[:-1]:
            lo, hi = step_box(l3.problem, cell)
            self.steps.append(StepPartition.initial(cell, lo, hi, l3.init, M))
        self.final_box = step_box(l3.problem, self.route[-1])
        self._coverage: dict[int, Coverage] = {}
        self.reach_pairs = 0
        self.point_pairs = 0
        self.clock = 0

    def coverage(self, k: int) -> Coverage:
        """Coverage of step ``k`` (the target of step ``k-1``), cached until it changes."""
        if k not in self._coverage:
            step = self.steps[k] if k < len(self.steps) else None
            lo, hi = (step.box_lower, step.box_upper) if step else self.final_box
            self._coverage[k] = Coverage(step, self.l3.grid_dims, self.l3.periodic, lo, hi)
        return self._coverage[k]

    def _compute(self, step: StepPartition, rows: np.ndarray, m: np.ndarray) -> None:
        """Fill the reach cache of pending rows ``rows`` for inputs ``m`` (one each)."""
        ids = step.cache.ids[rows]
        u = self.l3.inputs[m]
        lo, hi = step.lower[ids], step.upper[ids]
        if self.l3.config.intersample:
            rlo, rhi, tlo, thi = self.l3.reach.reach_with_tube(lo, hi, u)
            step.cache.ok[m, rows] = tube_admissible(self.l3.problem, tlo, thi)
        else:
            rlo, rhi = self.l3.reach.reach(lo, hi, u)
        step.cache.lo[m, rows], step.cache.hi[m, rows] = rlo, rhi
        step.cache.have[m, rows] = True
        self.reach_pairs += len(rows)

    def _centre_successors(self, step: StepPartition, rows: np.ndarray) -> np.ndarray:
        """Nominal successors of the centres of pending rows under every input, (M, K, n)."""
        from ..reach import flow

        assert self.l3.dynamics is not None
        ids = step.cache.ids[rows]
        M, K = len(self.l3.inputs), len(ids)
        z = np.tile((step.lower[ids] + step.upper[ids]) / 2, (M, 1))
        u = np.repeat(self.l3.inputs, K, axis=0)
        d = np.broadcast_to(self.l3.d_mid, (M * K, len(self.l3.d_mid)))
        self.point_pairs += M * K
        return flow(self.l3.dynamics, z, u, d, self.l3.problem.tau).reshape(M, K, -1)

    def point_ok(self, k: int, pts: np.ndarray) -> np.ndarray:
        """Necessary condition for validity: the point (with a margin for its own
        integration error) lies in the next cell and on valid places only."""
        e = 1e-6 * (1.0 + np.abs(pts))
        return self.target_ok(k, pts - e, pts + e)

    def _clearance(self, k: int, rlo: np.ndarray, rhi: np.ndarray) -> np.ndarray:
        """Clearance of reach boxes (K, n) inside the next cell: the smallest margin to its
        facets over the workspace dimensions, relative to the cell size, shape (K,)."""
        tlo, thi = self.final_box if k + 1 == len(self.steps) else (
            self.steps[k + 1].box_lower, self.steps[k + 1].box_upper)
        ax = self.l3.axes
        size = thi[ax] - tlo[ax]
        return np.minimum((rlo[:, ax] - tlo[ax]) / size, (thi[ax] - rhi[:, ax]) / size).min(axis=1)

    def target_version(self, k: int) -> int:
        return self.steps[k + 1].version if k + 1 < len(self.steps) else 0

    def target_ok(self, k: int, rlo: np.ndarray, rhi: np.ndarray) -> np.ndarray:
        """Validity of reach boxes (K, n) of step ``k`` against step ``k+1``."""
        l3 = self.l3
        tgt = self.steps[k + 1] if k + 1 < len(self.steps) else None
        tlo, thi = (tgt.box_lower, tgt.box_upper) if tgt else self.final_box
        bounded = ~l3.periodic
        ok = (rlo[:, bounded] >= tlo[bounded]).all(axis=1) & \
             (rhi[:, bounded] <= thi[bounded]).all(axis=1)
        if tgt is not None and ok.any():
            ok[ok] = self.coverage(k + 1).avoids_invalid(rlo[ok], rhi[ok])
        return ok

    def valid_set(self, k: int) -> bool:
        """Update V(sigma_k); True if it grew.

        Only pending symbols not yet checked against the current valid set of
        step k+1 are looked at. Each input is a candidate unless the nominal
        successor of the symbol's centre already misses the valid places (the
        reach box contains that successor, so it would miss them too). Then, in
        rounds, every symbol tries its next candidate input in U_a order, all
        symbols' reach boxes of a round in one batch, so each symbol gets the
        first valid input, as in the paper.
        """
        step = self.steps[k]
        version = self.target_version(k)
        rows = np.flatnonzero(step.cache.live & (step.cache.seen != version))
        step.cache.seen[rows] = version
        if len(rows) == 0:
            return False
        M = len(self.l3.inputs)
        if self.l3.dynamics is not None:
            need = rows[~step.cache.pthave[rows]]
            if len(need):
                step.cache.pt[:, need] = self._centre_successors(step, need)
                step.cache.pthave[need] = True
            pts = step.cache.pt[:, rows].reshape(-1, self.l3.n)
            cand = self.point_ok(k, pts).reshape(M, len(rows)).T  # (R, M)
        else:
            cand = np.ones((len(rows), M), dtype=bool)
        choice = np.full(len(rows), -1)
        robust = self.l3.config.control == "robust"
        clearance = np.full(len(rows), -np.inf)
        while True:
            live = cand.any(axis=1)
            if not live.any():
                break
            idx = np.flatnonzero(live)
            m = np.argmax(cand[idx], axis=1)
            r = rows[idx]
            todo = ~step.cache.have[m, r]
            if todo.any():
                self._compute(step, r[todo], m[todo])
            rlo, rhi = step.cache.lo[m, r], step.cache.hi[m, r]
            ok = self.target_ok(k, rlo, rhi) & step.cache.ok[m, r]
            cand[idx, m] = False
            if robust:  # every valid input is looked at; keep the largest clearance in sigma_{k+1}
                better = ok & (self._clearance(k, rlo, rhi) > clearance[idx])
                choice[idx[better]] = m[better]
                clearance[idx[better]] = self._clearance(k, rlo[better], rhi[better])
            else:  # the first valid input in U_a order, as in the paper
                choice[idx[ok]] = m[ok]
                cand[idx[ok]] = False
        hit = choice >= 0
        if not hit.any():
            return False
        ids = step.cache.ids[rows[hit]]
        step.valid[ids] = True
        step.control[ids] = choice[hit]
        step.cache.live[rows[hit]] = False
        step.version += 1
        self._coverage.pop(k, None)
        if self.l3.config.valid_set == "projection":
            # A symbol over positions that are all valid already cannot enlarge V_2D:
            # never check or split it again.
            alive = np.flatnonzero(step.cache.live)
            ids = step.cache.ids[alive]
            step.cache.live[alive[self.coverage(k).covered(step.level[ids], step.index[ids])]] = False
        return True

    def snapshot(self, k: int, iterations: int, seconds: float) -> RefinerState:
        steps = [{"level": st.level.astype(np.int8), "index": st.index, "depth": st.depth,
                  "valid": st.valid, "control": st.control, "refinements": st.refinements,
                  "touched": st.touched, "version": st.version} for st in self.steps]
        return RefinerState(self.route, k, iterations, self.clock, self.reach_pairs, seconds,
                            steps)

    def restore(self, state: RefinerState) -> None:
        M, n = len(self.l3.inputs), self.l3.n
        for step, saved in zip(self.steps, state.steps, strict=True):
            step.level = np.asarray(saved["level"], dtype=np.int64)
            step.index = np.asarray(saved["index"], dtype=np.int64)
            step.lower, step.upper = _boxes(step.box_lower, step.box_upper, step.init,
                                            step.level, step.index)
            step.depth = np.asarray(saved["depth"], dtype=np.int64)
            step.valid = np.asarray(saved["valid"], dtype=bool).copy()
            step.control = np.asarray(saved["control"], dtype=np.int64).copy()
            step.refinements, step.touched = int(saved["refinements"]), int(saved["touched"])
            step.version = int(saved["version"])
            step.cache = PendingCache.empty(np.flatnonzero(~step.valid), M, n)
        for l, step in enumerate(self.steps):
            if l >= state.k:  # visited: its invalid symbols are invalid against the current targets
                step.cache.seen[:] = self.target_version(l)
            if self.l3.config.valid_set == "projection" and step.valid.any():
                ids = step.cache.ids
                step.cache.live &= ~self.coverage(l).covered(step.level[ids], step.index[ids])
        self.clock, self.reach_pairs = state.clock, state.reach_pairs

    def done(self, k: int) -> bool:
        """True when step ``k`` is solved: some valid symbol (step 0: the whole cell)."""
        s = self.steps[k]
        if k > 0:
            return bool(s.valid.any())
        if self.l3.config.valid_set == "projection":  # V_2D(sigma_0) covers the cell
            return self.coverage(0).complete()
        return bool(s.valid.all())

    def out_of_budget(self, iterations: int, budget: int, deadline: float | None
                      ) -> tuple[str, str] | None:
        """The status and message of an exhausted budget, or None to go on."""
        if iterations >= budget:
            return "max_iterations", f"ran out of {budget} iterations"
        if deadline is not None and time.monotonic() > deadline:
            return "time_limit", "ran out of time"
        if sum(s.size for s in self.steps) > self.l3.config.max_symbols:
            return "max_symbols", (f"the partition exceeds synthesis.max_symbols "
                                   f"= {self.l3.config.max_symbols}")
        return None

    def pick(self, k: int) -> int | None:
        """The oldest among the least refined steps k..r-1 that still have invalid symbols."""
        best, key = None, None
        for j in range(k, len(self.steps)):
            s = self.steps[j]
            if not (s.cache.live & (s.depth[s.cache.ids] < self.l3.config.max_depth)).any():
                continue
            cand = (s.refinements, s.touched)
            if key is None or cand < key:
                best, key = j, cand
        return best

    def refine(self, j: int, k: int) -> None:
        """Split the invalid symbols of step ``j``, then update the valid sets of steps
        ``j`` down to ``k`` (the step the outer loop is at) as long as they grow."""
        step = self.steps[j]
        step.split(self.l3.config.max_depth, self.l3.config.split)
        step.refinements += 1
        self.clock += 1
        step.touched = self.clock
        self._coverage.pop(j, None)
        for l in range(j, k - 1, -1):
            grew = self.valid_set(l)
            if not grew and l < j:
                break  # nothing upstream can change


def refine_route(
    l3: Layer3,
    route: np.ndarray,
    *,
    max_iterations: int | None = None,
    deadline: float | None = None,
    progress: Callable[[Progress], None] | None = None,
    resume: RefinerState | None = None,
    checkpoint: Callable[[RefinerState], None] | None = None,
    checkpoint_every: float = 30.0,
) -> RouteResult:
    """Run Algorithm 1 on one route.

    Parameters
    ----------
    l3 : Layer3
        The problem's layer-3 context.
    route : ndarray of int, shape (r+1, w)
        Cells sigma_0 .. sigma_r (a stay is two equal cells).
    max_iterations : int, optional
        Refinement budget (default ``synthesis.max_iterations``).
    deadline : float, optional
        ``time.monotonic()`` value after which the run stops with status ``time_limit``.
    progress : callable, optional
        Called with a :class:`Progress` after every iteration.
    resume : RefinerState, optional
        Continue from this snapshot (of the same route and problem).
    checkpoint : callable, optional
        Called with a :class:`RefinerState` every ``checkpoint_every`` seconds.
    checkpoint_every : float
        Seconds between two checkpoints.

    Returns
    -------
    RouteResult
        ``success`` is True when ``V(sigma_0) = P_a(sigma_0)``.
    """
    budget = l3.config.max_iterations if max_iterations is None else max_iterations
    R = _Refiner(l3, route)
    r = len(R.steps)
    iterations, first = 0, r - 1
    if resume is not None:
        if not np.array_equal(resume.route, R.route) or len(resume.steps) != r:
            raise InputError("the checkpoint belongs to another route")
        R.restore(resume)
        iterations, first = resume.iterations, resume.k
    t0 = time.perf_counter() - (resume.seconds if resume is not None else 0.0)
    last_save = time.perf_counter()
    status, message = "solved", "the valid set covers the first cell"

    def report(k: int) -> None:
        if progress is not None:
            progress(Progress(iterations, k, r, sum(s.size for s in R.steps),
                              sum(int(s.valid.sum()) for s in R.steps), R.reach_pairs,
                              time.perf_counter() - t0))

    for k in range(first, -1, -1):
        if resume is None or k < first:
            R.clock += 1
            R.steps[k].touched = R.clock
            R.valid_set(k)
            report(k)
        while not R.done(k):
            if checkpoint is not None and time.perf_counter() - last_save > checkpoint_every:
                checkpoint(R.snapshot(k, iterations, time.perf_counter() - t0))
                last_save = time.perf_counter()
            stop = R.out_of_budget(iterations, budget, deadline)
            if stop is not None:
                status, message = stop
                break
            j = R.pick(k)
            if j is None:
                status, message = "max_depth", (f"every invalid symbol of steps {k}..{r - 1} "
                                                f"is at synthesis.max_depth")
                break
            R.refine(j, k)
            iterations += 1
            report(k)
        if status != "solved":
            break
    empty = tuple(k for k, s in enumerate(R.steps) if not s.valid.any())
    return RouteResult(R.route, [StepController.of(s) for s in R.steps], status == "solved",
                       status, message, iterations, R.reach_pairs, time.perf_counter() - t0, empty)

