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
everywhere. Between regions of several cells the steps are those of
:mod:`hierlt.synth.steps`: each step leads to a later one or to any cell of the
target region, and every cell of the source region must be covered.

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

import numpy as np

from ..errors import InputError
from ..limits import interrupt_requested
from .budget import (
    _CHUNK,
    _nbytes,
    _Stop,
    iteration_budget,
    pending_bytes,
    rss_bytes,
    symbol_bytes,
)
from .context import Layer3, make_reach, pads, reach_steps
from .coverage import tube_admissible
from .partition import PendingCache, StepController, StepPartition, _boxes, step_box
from .result import RefinerState, RouteResult
from .steps import route_steps, source_pads
from .targets import Targets

__all__ = [
    "Layer3",
    "RouteResult",
    "Progress",
    "RefinerState",
    "refine_route",
    "iteration_budget",
    "make_reach",
    "rss_bytes",
    "symbol_bytes",
    "pending_bytes",
    "pads",
]

log = logging.getLogger(__name__)

#: A round of :meth:`_Refiner.valid_set` computing fewer reach boxes than this adds the next
#: candidates of its symbols, up to this many (numpy's cost per box falls with the batch).
_BATCH = 1024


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


class _Refiner:
    """State of Algorithm 1 on one route."""

    def __init__(self, l3: Layer3, route: np.ndarray, deadline: float | None = None,
                 max_memory: int | None = None) -> None:
        self.l3 = l3
        self.deadline, self.max_memory = deadline, max_memory
        self.route = np.asarray(route, dtype=np.int64)
        M = len(l3.inputs)
        self.plan = route_steps(l3.ws, self.route, l3.config.lookahead)
        self.steps = []
        for cell in self.plan.cells:
            lo, hi = step_box(l3.problem, cell)
            self.steps.append(StepPartition.initial(tuple(int(i) for i in cell), lo, hi,
                                                    l3.init, M))
        self.targets = Targets(l3, self.plan, self.steps)
        self.reach_pairs = 0
        self.point_pairs = 0
        self.clock = 0
        r = len(self.steps)
        # Per step, current for every step not in _dirty (see stats()): its symbols and
        # valid symbols, and whether it has a pending symbol below max_depth to split.
        self._counts = np.zeros((r, 2), dtype=np.int64)
        self._splittable = np.zeros(r, dtype=bool)
        self._dirty: set[int] = set(range(r))
        # Per step, for pick(): how often it was split, and the clock when it was last
        # started or split.
        self.refinements = np.zeros(r, dtype=np.int64)
        self.touched = np.zeros(r, dtype=np.int64)

    def stats(self, j: int) -> tuple[int, int, bool]:
        """Step ``j``'s symbol count, valid count and whether it has a symbol to split.

        Cached until the step changes: its symbols change only in a split and
        its valid and pending sets only when its valid set grows, and both mark
        the step (:meth:`_changed`). Without this, every iteration looked at
        every symbol of every step (for :meth:`pick`, the budget and the
        progress report): quadratic in the route's length.
        """
        if j in self._dirty:
            s = self.steps[j]
            live = s.cache.live & (s.depth[s.cache.ids] < self.l3.config.max_depth)
            self._counts[j] = s.size, int(s.valid.sum())
            self._splittable[j] = live.any()
            self._dirty.discard(j)
        return int(self._counts[j, 0]), int(self._counts[j, 1]), bool(self._splittable[j])

    def _changed(self, j: int) -> None:
        """Step ``j``'s partition or valid set changed: its counts and its coverage are stale."""
        self._dirty.add(j)
        self.targets.forget(j)

    def _fresh(self) -> None:
        """Bring the counts of every changed step up to date (:meth:`stats`)."""
        for j in list(self._dirty):
            self.stats(j)

    def totals(self) -> tuple[int, int]:
        """Symbols and valid symbols over all steps (from the cached counts: a route of 500
        steps asked for them at every iteration)."""
        self._fresh()
        symbols, valid = self._counts.sum(axis=0)
        return int(symbols), int(valid)

    def check(self, extra: int = 0) -> None:
        """Raise :class:`_Stop` past the deadline, or when the resident memory plus
        ``extra`` bytes about to be allocated exceeds ``max_memory``; re-raise an
        interrupt that a signal handler requested (:func:`hierlt.limits.request_interrupt`)."""
        if interrupt_requested():
            raise KeyboardInterrupt
        if self.deadline is not None and time.monotonic() > self.deadline:
            raise _Stop("time_limit", "ran out of time")
        if self.max_memory is not None:
            need = rss_bytes() + extra
            if need > self.max_memory:
                from ..limits import format_size

                raise _Stop("max_memory", f"would need about {format_size(need)}, over the "
                            f"memory budget of {format_size(self.max_memory)}")

    def split_bytes(self, j: int) -> int:
        """Bytes that splitting step ``j`` allocates: its children (partition and reach
        cache) and a copy of the step's arrays during the concatenation."""
        s, cfg = self.steps[j], self.l3.config
        n, M = self.l3.n, len(self.l3.inputs)
        split = int((s.cache.live & (s.depth[s.cache.ids] < cfg.max_depth)).sum())
        children = split * (2 ** n if cfg.split == "all" else 2)
        return children * (symbol_bytes(n) + pending_bytes(n, M)) + _nbytes(s)

    def _compute(self, step: StepPartition, rows: np.ndarray, m: np.ndarray) -> None:
        """Fill the reach cache of pending rows ``rows`` for inputs ``m`` (one each)."""
        for a in range(0, len(rows), _CHUNK):
            self.check(step.cache.growth(len(rows[a:a + _CHUNK])))
            self._compute_chunk(step, rows[a:a + _CHUNK], m[a:a + _CHUNK])

    def _compute_chunk(self, step: StepPartition, rows: np.ndarray, m: np.ndarray) -> None:
        ids = step.cache.ids[rows]
        u = self.l3.inputs[m]
        lo, hi = self.inflated(step, step.lower[ids], step.upper[ids])
        if self.l3.config.intersample:
            rlo, rhi, tlo, thi = self.l3.reach.reach_with_tube(lo, hi, u)
            step.cache.ok[m, rows] = tube_admissible(self.l3.problem, tlo, thi)
        else:
            rlo, rhi = self.l3.reach.reach(lo, hi, u)
        step.cache.store(m, rows, rlo, rhi)
        self.reach_pairs += len(rows)

    def inflated(self, step: StepPartition, lo: np.ndarray, hi: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Symbols (K, n) grown by the measurement error, within the step's box along the
        bounded dimensions (the true state is known to be in the box)."""
        e = self.l3.error
        if not e.any():
            return lo, hi
        b = self.l3.bounded
        return (np.where(b, np.maximum(lo - e, step.box_lower), lo - e),
                np.where(b, np.minimum(hi + e, step.box_upper), hi + e))

    def _centre_successors(self, step: StepPartition, rows: np.ndarray) -> np.ndarray:
        """Nominal successors of the centres of pending rows under every input, (K, M, n),
        in the RK4 steps that the problem needs (:func:`~hierlt.synth.context.point_steps`)."""
        assert self.l3.dynamics is not None
        M = len(self.l3.inputs)
        per = max(1, _CHUNK // M)
        out = np.empty((len(rows), M, self.l3.n))
        for a in range(0, len(rows), per):
            self.check()
            ids = step.cache.ids[rows[a:a + per]]
            K = len(ids)
            z = np.repeat((step.lower[ids] + step.upper[ids]) / 2, M, axis=0)
            u, d = (t[:M * K] for t in self.l3.point_inputs)
            self.point_pairs += M * K
            out[a:a + K] = self.l3.dynamics.flow(z, u, d, self.l3.problem.tau,
                                                 self.l3.point_steps).reshape(K, M, -1)
        return out

    def _ahead_of_round(self, step: StepPartition, cand: np.ndarray, idx: np.ndarray,
                        rows: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The (row, input) pairs to compute in a round of :meth:`valid_set`: the round's own
        (``rows[idx]`` with inputs ``m``, none of them cached), and up to :data:`_BATCH` in
        all with the next candidates of the same rows that have no box yet, which later
        rounds may ask for: each row's first such candidate before any row's second, and so
        on, in the order of the rows.

        A reach box does not depend on the batch it is computed in, so this changes no
        decision; it trades a few boxes that may never be needed for fewer, larger batches
        (the engine's cost per box falls steeply with the batch size).
        """
        own = rows[idx]
        room = _BATCH - len(m)
        if room <= 0:
            return own, m
        need = cand[idx]  # a copy
        need[np.arange(len(idx)), m] = False
        need &= ~step.cache.have[:, own].T
        r, c = np.nonzero(need)  # by row, then by input: each row's candidates in U_a order
        if len(r) > room:
            rank = np.arange(len(r)) - np.searchsorted(r, r)  # 0 for a row's first, ...
            keep = np.lexsort((r, rank))[:room]
            r, c = r[keep], c[keep]
        return np.concatenate([own, own[r]]), np.concatenate([m, c])

    def valid_set(self, k: int) -> bool:
        """Update V(sigma_k); True if it grew.

        Only pending symbols not yet checked against the current valid set of
        step k+1 are looked at. Each input is a candidate unless the nominal
        successor of the symbol's centre already misses the valid places (the
        reach box contains that successor, so it would miss them too). Then each
        symbol gets the first valid input in U_a order, as in the paper
        (:meth:`_first_valid`), or the deepest (:meth:`_deepest_valid`).
        """
        step = self.steps[k]
        version = self.targets.version(k)
        rows = np.flatnonzero(step.cache.live & (step.cache.seen != version))
        step.cache.seen[rows] = version
        if len(rows) == 0:
            return False
        M = len(self.l3.inputs)
        if self.l3.dynamics is not None:  # computed anew: most rows are checked once
            pts = self._centre_successors(step, rows).reshape(-1, self.l3.n)
            cand = self.targets.point_ok(k, pts).reshape(len(rows), M)
        else:
            cand = np.ones((len(rows), M), dtype=bool)
        if self.l3.config.control == "robust":
            choice = self._deepest_valid(step, k, rows, cand)
        else:
            choice = self._first_valid(step, k, rows, cand)
        hit = choice >= 0
        if not hit.any():
            return False
        ids = step.cache.ids[rows[hit]]
        step.valid[ids] = True
        step.control[ids] = choice[hit]
        step.cache.live[rows[hit]] = False
        step.version += 1
        self._changed(k)
        if self.l3.config.valid_set == "projection":
            # A symbol over positions that are all valid already cannot enlarge V_2D:
            # never check or split it again.
            alive = np.flatnonzero(step.cache.live)
            ids = step.cache.ids[alive]
            step.cache.live[alive[self.targets.coverage(k).covered(step.level[ids], step.index[ids])]] = False
        return True

    def _first_valid(self, step: StepPartition, k: int, rows: np.ndarray, cand: np.ndarray
                     ) -> np.ndarray:
        """The first valid input of each pending row ``rows`` (R,) in U_a order, as in the
        paper (-1: none), among its candidates ``cand`` (R, M), which this clears.

        In rounds: every candidate whose reach box is cached and untested is tested, all
        in one batch; a row whose first remaining candidate passed takes it; the rows whose
        first remaining candidate has no box yet get it computed, with the next candidates
        of the same rows (:meth:`_ahead_of_round`), for the next round. A box and its test
        do not depend on the batch, so each row gets the input that trying its candidates
        one by one would give.
        """
        choice = np.full(len(rows), -1)
        passed = np.zeros_like(cand)  # tested and valid, still candidates
        while True:
            ri, mi = np.nonzero(cand & ~passed & step.cache.have[:, rows].T)
            if len(ri):
                r = rows[ri]
                ok = self.targets.ok(k, *step.cache.boxes(mi, r)) & step.cache.ok[mi, r]
                passed[ri[ok], mi[ok]] = True
                cand[ri[~ok], mi[~ok]] = False
            idx = np.flatnonzero(cand.any(axis=1))
            if len(idx) == 0:
                return choice
            m = np.argmax(cand[idx], axis=1)
            won = passed[idx, m]
            choice[idx[won]] = m[won]
            cand[idx[won]] = False
            if won.all():
                return choice
            self._compute(step, *self._ahead_of_round(step, cand, idx[~won], rows, m[~won]))

    def _deepest_valid(self, step: StepPartition, k: int, rows: np.ndarray, cand: np.ndarray
                       ) -> np.ndarray:
        """The valid input of each pending row ``rows`` (R,) with the largest margin
        (``synthesis.control: robust``; -1: none), among its candidates ``cand`` (R, M),
        which this clears: in rounds, every row tries its next candidate, all rows' reach
        boxes of a round in one batch."""
        choice = np.full(len(rows), -1)
        clearance = np.full(len(rows), -np.inf)
        while True:
            live = cand.any(axis=1)
            if not live.any():
                return choice
            idx = np.flatnonzero(live)
            m = np.argmax(cand[idx], axis=1)
            r = rows[idx]
            todo = ~step.cache.have[m, r]
            if todo.any():
                self._compute(step, *self._ahead_of_round(step, cand, idx[todo], rows, m[todo]))
            rlo, rhi = step.cache.boxes(m, r)
            ok = self.targets.ok(k, rlo, rhi) & step.cache.ok[m, r]
            cand[idx, m] = False
            depth = np.full(len(idx), -np.inf)
            if ok.any():
                depth[ok] = self.targets.clearance(k, rlo[ok], rhi[ok])
            better = ok & (depth > clearance[idx])
            choice[idx[better]] = m[better]
            clearance[idx[better]] = depth[better]

    def margins(self) -> list[float]:
        """The smallest margin achieved per step by the final controller (NaN: no valid
        symbol), against the final valid sets."""
        out, boxes = [], []
        for st in self.steps:
            ids = np.flatnonzero(st.valid)
            boxes.append((*self.inflated(st, st.lower[ids], st.upper[ids]),
                          self.l3.inputs[st.control[ids]]))
        for k, (rlo, rhi, *_) in enumerate(reach_steps(self.l3.reach, boxes,
                                                      self.l3.config.intersample)):
            out.append(self.targets.min_clearance(k, rlo, rhi) if len(rlo) else float("nan"))
        return out

    def snapshot(self, k: int, iterations: int, seconds: float) -> RefinerState:
        steps = [{"level": st.level.astype(np.int8), "index": st.index, "depth": st.depth,
                  "valid": st.valid, "control": st.control,
                  "refinements": int(self.refinements[j]), "touched": int(self.touched[j]),
                  "version": st.version} for j, st in enumerate(self.steps)]
        return RefinerState(self.route, k, iterations, self.clock, self.reach_pairs, seconds,
                            steps)

    def restore(self, state: RefinerState) -> tuple[int, int]:
        """Continue from a snapshot of this route; returns its (iterations, step). The
        counts and coverages of every step are made anew, so the refiner need not be fresh."""
        if not np.array_equal(state.route, self.route) or len(state.steps) != len(self.steps):
            raise InputError("the checkpoint belongs to another route")
        M, n = len(self.l3.inputs), self.l3.n
        for j, (step, saved) in enumerate(zip(self.steps, state.steps, strict=True)):
            self._changed(j)
            step.level = np.asarray(saved["level"], dtype=np.int64)
            step.index = np.asarray(saved["index"], dtype=np.int64)
            step.lower, step.upper = _boxes(step.box_lower, step.box_upper, step.init,
                                            step.level, step.index)
            step.depth = np.asarray(saved["depth"], dtype=np.int64)
            step.valid = np.asarray(saved["valid"], dtype=bool).copy()
            step.control = np.asarray(saved["control"], dtype=np.int64).copy()
            self.refinements[j], self.touched[j] = int(saved["refinements"]), int(saved["touched"])
            step.version = int(saved["version"])
            step.cache = PendingCache.empty(np.flatnonzero(~step.valid), M, n)
        for l, step in enumerate(self.steps):
            if l >= state.k:  # visited: its invalid symbols are invalid against the current targets
                step.cache.seen[:] = self.targets.version(l)
            if self.l3.config.valid_set == "projection" and step.valid.any():
                ids = step.cache.ids
                step.cache.live &= ~self.targets.coverage(l).covered(step.level[ids], step.index[ids])
        self.clock, self.reach_pairs = state.clock, state.reach_pairs
        return state.iterations, state.k

    def done(self, k: int) -> bool:
        """True when step ``k`` is solved: some valid symbol (a cell of the source region:
        the whole cell)."""
        s = self.steps[k]
        if not self.plan.full[k]:
            return bool(s.valid.any())
        if self.l3.config.valid_set == "projection":  # V_2D covers the cell
            if not self.l3.start_pad.any():
                return self.targets.coverage(k).complete()
            plo, phi = source_pads(self.plan, k, self.l3.start_pad, self.l3.axes)
            lo, hi = s.box_lower + plo, s.box_upper - phi
            return bool(self.targets.coverage(k).avoids_invalid(lo[None], hi[None])[0])
        return bool(s.valid.all())

    def out_of_budget(self, iterations: int, budget: int, deadline: float | None
                      ) -> tuple[str, str] | None:
        """The status and message of an exhausted budget, or None to go on."""
        if iterations >= budget:
            return "max_iterations", f"ran out of {budget} iterations"
        if deadline is not None and time.monotonic() > deadline:
            return "time_limit", "ran out of time"
        if self.totals()[0] > self.l3.config.max_symbols:
            return "max_symbols", (f"the partition exceeds synthesis.max_symbols "
                                   f"= {self.l3.config.max_symbols}")
        return None

    def pick(self, k: int) -> int | None:
        """The oldest among the least refined steps k..r-1 that still have invalid symbols
        (the first of equals), from per-step arrays: a loop over the steps at every
        iteration was quadratic in the route's length."""
        self._fresh()
        cand = np.flatnonzero(self._splittable[k:])
        if len(cand) == 0:
            return None
        first = np.lexsort((self.touched[k:][cand], self.refinements[k:][cand]))[0]
        return k + int(cand[first])

    def report(self, progress: Callable[[Progress], None] | None, iterations: int, k: int,
               t0: float) -> None:
        """Call ``progress`` (if any) with the state of the run."""
        if progress is not None:
            symbols, valid = self.totals()
            progress(Progress(iterations, k, len(self.steps), symbols, valid, self.reach_pairs,
                              time.perf_counter() - t0))

    def start(self, k: int) -> None:
        """Begin step ``k`` of the outer loop: mark it touched and compute its valid set."""
        self.clock += 1
        self.touched[k] = self.clock
        self.valid_set(k)

    def refine_some(self, k: int) -> tuple[str, str] | None:
        """Refine the step :meth:`pick` chooses; the status and message when none can be."""
        j = self.pick(k)
        if j is None:
            return "max_depth", (f"every invalid symbol of steps {k}..{len(self.steps) - 1} "
                                 f"is at synthesis.max_depth")
        self.refine(j, k)
        return None

    def refine(self, j: int, k: int) -> None:
        """Split the invalid symbols of step ``j``, then update the valid sets of steps
        ``j`` down to ``k`` (the step the outer loop is at) as long as they grow."""
        self.check(self.split_bytes(j))
        step = self.steps[j]
        step.split(self.l3.config.max_depth, self.l3.config.split)
        self.refinements[j] += 1
        self._changed(j)
        self.clock += 1
        self.touched[j] = self.clock
        grown = {j}
        for l in range(j, k - 1, -1):  # a step changes only if the step it leads to grew
            if (l == j or not grown.isdisjoint(self.plan.ahead(l))) and self.valid_set(l) \
                    and l < j:
                grown.add(l)


def refine_route(
    l3: Layer3,
    route: np.ndarray,
    *,
    max_iterations: int | None = None,
    deadline: float | None = None,
    max_memory: int | None = None,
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
        Refinement budget (default :func:`iteration_budget`).
    deadline : float, optional
        ``time.monotonic()`` value after which the run stops with status ``time_limit``;
        checked between chunks of reach computations too, so it holds within a
        fraction of a second.
    max_memory : int, optional
        Bytes of resident memory this process may use: the run stops with status
        ``max_memory`` when a split would allocate past it (estimated from the bytes
        per symbol, :func:`symbol_bytes` and :func:`pending_bytes`), or when the
        resident memory (``/proc/self/statm``) exceeds it between two chunks.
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
        ``success`` is True when the valid sets cover the source region's cells
        (:mod:`hierlt.synth.steps`; one-cell regions: ``V(sigma_0) = P_a(sigma_0)``).
    """
    R = _Refiner(l3, route, deadline, max_memory)
    r = len(R.steps)
    budget = iteration_budget(l3.config, r) if max_iterations is None else max_iterations
    iterations, first = R.restore(resume) if resume is not None else (0, r - 1)
    t0 = time.perf_counter() - (resume.seconds if resume is not None else 0.0)
    last_save = time.perf_counter()
    status, message = "solved", ("the valid set covers the first cell" if len(R.plan.source) == 1
                                 else "the valid set covers the source region")

    try:
        for k in range(first, -1, -1):
            if resume is None or k < first:
                R.start(k)
                R.report(progress, iterations, k, t0)
            while not R.done(k):
                if checkpoint is not None and time.perf_counter() - last_save > checkpoint_every:
                    checkpoint(R.snapshot(k, iterations, time.perf_counter() - t0))
                    last_save = time.perf_counter()
                stop = R.out_of_budget(iterations, budget, deadline) or R.refine_some(k)
                if stop is not None:
                    status, message = stop
                    break
                iterations += 1
                R.report(progress, iterations, k, t0)
            if status != "solved":
                break
    except _Stop as halt:  # a budget ran out inside an iteration; the partition is consistent
        status, message = halt.args
    empty = tuple(k for k, s in enumerate(R.steps) if not s.valid.any())
    margins = R.margins() if status == "solved" else [float("nan")] * r
    return RouteResult(R.route, [StepController.of(s, m) for s, m in zip(R.steps, margins)],
                       status == "solved",
                       status, message, iterations, R.reach_pairs, time.perf_counter() - t0, empty)
