"""The stages of hierlt and their artifacts.

The functions :func:`plan`, :func:`route`, :func:`synthesize` and
:func:`simulate` compute one stage each and return its result; they touch no
file. :class:`Run` adds the HDF5 artifacts of an output folder: it loads a
stage that is fresh, reruns one that is missing or stale (its problem
sections or its upstream artifact changed), and reports what it did through
a callback, since nothing in the library prints.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import artifacts
from .errors import ArtifactError, InputError, Unsatisfiable
from .planning import Plan, RoiSystem, build_roi_system
from .planning import plan as plan_lasso
from .problem import Problem
from .routing import Grid, all_region_routes
from .synth import (
    Certificate,
    Progress,
    SynthesisResult,
    certify,
    checkpoint_file,
    make_reach,
    route_name,
    synthesize_routes,
)
from .verification import mismatch

__all__ = [
    "PlanResult",
    "RouteSet",
    "plan",
    "route",
    "synthesize",
    "simulate",
    "revision_routes",
    "RevisionRoutes",
    "Run",
    "STAGES",
]

STAGES = ("plan", "route", "synth", "sim")
_UPSTREAM = {"plan": None, "route": "plan", "synth": "route", "sim": "synth"}


@dataclass(frozen=True)
class PlanResult:
    """Layer 1: the optimal accepting lasso and how it was found.

    Attributes
    ----------
    plan : Plan
    backend : str
        LTL backend that translated the formula.
    hoa : str
        The Büchi automaton in HOA v1.
    automaton_states : int
    roi : RoiSystem or None
        S_Pi (None when read back from ``plan.h5``).
    seconds : float
    """

    plan: Plan
    backend: str
    hoa: str
    automaton_states: int
    roi: RoiSystem | None = None
    seconds: float = 0.0


@dataclass(frozen=True)
class RouteSet:
    """Layer 2: one cell route per pair of the plan.

    Attributes
    ----------
    routes : dict of str to ndarray of int, shape (r+1, w)
        ``"p1->p2"`` -> cells, in the plan's pair order.
    costs : dict of str to float
    seconds : float
    """

    routes: dict[str, np.ndarray]
    costs: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0

    def pair_routes(self) -> dict[tuple[str, str], tuple[tuple[int, ...], ...]]:
        """Routes keyed by region pair, as tuples of cells."""
        return {tuple(k.split("->")): tuple(map(tuple, v.tolist()))  # type: ignore[misc]
                for k, v in self.routes.items()}


def _grid(problem: Problem) -> Grid:
    ws = problem.workspace
    return Grid(ws.cells, ws.obstacles, problem.routing.obstacle_penalty)


def plan(problem: Problem, *, backend: str | None = None) -> PlanResult:
    """Layer 1: translate the formula, build S_Pi x A, find the optimal lasso.

    Parameters
    ----------
    problem : Problem
    backend : {"auto", "spot", "builtin"}, optional
        Overrides ``spec.backend``.

    Raises
    ------
    Unsatisfiable
        No accepting lasso from the start region (the message also names the
        pairs that have no route in the workspace).
    NoRoute
        An explicit S_Pi edge whose regions cannot be joined.
    """
    from .ltl import translate

    t0 = time.perf_counter()
    spec = problem.spec
    grid = _grid(problem)
    regions = problem.workspace.region_areas
    pair_routes = all_region_routes(grid, regions)
    roi = build_roi_system(regions, pair_routes, spec.transitions, spec.exclude, spec.directed,
                           grid=grid)
    buchi = translate(spec.formula, backend=backend or spec.backend)
    try:
        lasso = plan_lasso(buchi, roi, spec.start, spec.beta)
    except Unsatisfiable as err:
        hints = []
        if roi.unreachable:
            hints.append("pairs with no route in the workspace: "
                         + ", ".join(f"{a}->{b}" for a, b in roi.unreachable))
        if not any(e.src == e.dst for e in roi.edges):
            hints.append("S_Pi has no self-loops; list [r, r] in spec.transitions to let the "
                         "system stay in region r")
        if hints:
            raise Unsatisfiable(f"{err}; {'; '.join(hints)}") from err
        raise
    return PlanResult(lasso, buchi.backend, buchi.to_hoa(name=spec.formula), buchi.n_states, roi,
                      time.perf_counter() - t0)


def route(problem: Problem, planned: PlanResult | Plan) -> RouteSet:
    """Layer 2: a shortest route of cells for each pair of the plan.

    Each route avoids the obstacles and the cells of the other regions, and
    is the same route whose length weighted S_Pi in layer 1.

    Raises
    ------
    NoRoute
        A pair of the plan cannot be joined (names the pair).
    """
    from .routing import route as shortest
    from .routing import route_cost

    t0 = time.perf_counter()
    lasso = planned.plan if isinstance(planned, PlanResult) else planned
    grid = _grid(problem)
    cells = problem.workspace.region_areas
    out: dict[str, np.ndarray] = {}
    costs: dict[str, float] = {}
    for a, b in lasso.pairs:
        avoid = frozenset(c for n, area in cells.items() if n not in (a, b) for c in area)
        r = shortest(grid, cells[a], cells[b], avoid=avoid)
        out[route_name((a, b))] = np.array(r, dtype=np.int64)
        costs[route_name((a, b))] = float(route_cost(grid, r))
    return RouteSet(out, costs, time.perf_counter() - t0)


@dataclass(frozen=True)
class RevisionRoutes:
    """The alternative routes of each pair for plan revision, computed lazily.

    ``RevisionRoutes(problem, routes)(name)`` yields up to
    ``synthesis.routes_per_pair - 1`` alternatives to the route ``name``, admissible
    for the formula: an alternative changes the observed word only by the number
    of ∅ letters between the two regions, so it has the same length, or, when
    the formula has no ``X`` (X-free LTL is stutter-invariant) and the route
    already has an intermediate cell, it may be longer (it only repeats a ∅
    letter). It is picklable, and only called in the worker when a route fails
    (:func:`hierlt.routing.iter_alternatives` finds each in O(its length)).
    """

    problem: Problem
    routes: Mapping[str, np.ndarray]

    def __call__(self, name: str) -> Iterator[np.ndarray]:
        from itertools import islice

        from .ltl import parse
        from .routing import iter_alternatives

        k = self.problem.synthesis.routes_per_pair
        if k <= 1:
            return
        primary = self.routes[name]
        has_next = any(f.op == "X" for f in parse(self.problem.spec.formula).subformulas())
        ends = tuple(primary[0]), tuple(primary[-1])  # the ends of the primary route
        avoid = frozenset(c for area in self.problem.workspace.region_areas.values()
                          for c in area) - set(ends)
        longer = not has_next and len(primary) >= 3
        found = iter_alternatives(_grid(self.problem), *ends, avoid=avoid, longer=longer)
        same = (r for r in found if longer or len(r) == len(primary))
        for r in islice(same, k - 1):
            yield np.array(r, dtype=np.int64)


def revision_routes(problem: Problem, routes: RouteSet) -> dict[str, list[np.ndarray]]:
    """All the alternative routes of :class:`RevisionRoutes`, per pair (an empty
    mapping when ``synthesis.routes_per_pair`` is 1). The synthesis does not use
    this: it computes a pair's alternatives only when its route fails."""
    if problem.synthesis.routes_per_pair <= 1:
        return {}
    lazy = RevisionRoutes(problem, routes.routes)
    return {name: list(lazy(name)) for name in routes.routes}


def synthesize(problem: Problem, routes: RouteSet, **kwargs: Any) -> SynthesisResult:
    """Layer 3: abstraction refinement on every route, then the certificate.

    A route that fails is retried on its alternatives (:class:`RevisionRoutes`,
    computed only then; plan revision), except those that cannot do better: after
    a budget ran out (``max_iterations``, ``time_limit``, ``max_memory``,
    ``max_symbols``), an alternative of the same length is not tried. Keyword
    arguments go to :func:`hierlt.synth.synthesize_routes` (``jobs``,
    ``time_limit``, ``max_memory``, ``progress``, ``executor``, ``checkpoint_dir``,
    ``resume``).
    """
    kwargs.setdefault("alternatives", RevisionRoutes(problem, routes.routes))
    return synthesize_routes(problem, routes.routes, **kwargs)


def simulate(problem: Problem, planned: PlanResult | Plan, routes: RouteSet,
             synth: SynthesisResult, **kwargs: Any) -> Any:
    """Closed loop of the true system under random disturbances; see :mod:`hierlt.sim`."""
    from .sim import simulate as run_closed_loop

    lasso = planned.plan if isinstance(planned, PlanResult) else planned
    return run_closed_loop(problem, lasso, routes, synth, **kwargs)


# ---------------------------------------------------------------------------
# Run: artifacts, staleness and reruns
# ---------------------------------------------------------------------------

class Run:
    """A problem and its output folder of stage artifacts.

    Parameters
    ----------
    problem : Problem
    out : str or Path, optional
        Output folder (default ``runs/<name>/``).
    force : bool
        Rerun the requested stage even if its artifact is fresh.
    notify : callable, optional
        ``notify(message)`` for what the run does (reruns, loads, writes).
    """

    FILES = {"plan": "plan.h5", "route": "route.h5", "synth": "synth.h5", "sim": "sim.h5"}

    def __init__(self, problem: Problem, out: str | Path | None = None, *, force: bool = False,
                 notify: Callable[[str], None] | None = None) -> None:
        self.problem = problem
        self.out = Path(out) if out is not None else Path("runs") / problem.name
        self.force = force
        self.notify = notify or (lambda msg: None)
        self._cache: dict[str, tuple[Any, str, str]] = {}  # stage: value, content, inputs
        self._depth = 0  # nesting of stage calls: > 1 while running an upstream stage

    def path(self, stage: str) -> Path:
        return self.out / self.FILES[stage]

    def status(self, stage: str) -> str:
        """``fresh``, ``missing`` or ``stale: <why>`` for a stage's artifact.

        Reads root attributes only (:func:`hierlt.artifacts.read_head`); the
        content itself is checked against its hash when a stage loads it.
        """
        path = self.path(stage)
        if not path.exists():
            return "missing"
        try:
            meta = artifacts.read_meta(path, stage)
        except ArtifactError as err:
            return f"stale: {err}"
        if meta.inputs_sha256 != self.problem.stage_hash(stage):
            return "stale: the problem sections it depends on changed"
        up = _UPSTREAM[stage]
        if up is not None:
            up_status = self.status(up)
            if up_status != "fresh":
                return f"stale: upstream {self.FILES[up]} is {up_status.split(':')[0]}"
            if meta.upstream_sha256 != self._content_hash(up):
                return f"stale: upstream {self.FILES[up]} changed"
        return "fresh"

    def _content_hash(self, stage: str) -> str:
        """The content hash of a stage: from the cache if loaded, else its root attributes."""
        cached = self._cached(stage)
        if cached is not None:
            return cached[1]
        return artifacts.read_head(self.path(stage), stage).content_sha256

    def _cached(self, stage: str) -> tuple[Any, str] | None:
        """The decoded artifact of a stage loaded or written by this Run, if still current:
        made for the same problem sections and with the content hash the file has."""
        entry = self._cache.get(stage)
        if entry is None or entry[2] != self.problem.stage_hash(stage):
            return None
        return entry[0], entry[1]

    def _load_or(self, stage: str, compute: Callable[[], Any], force: bool) -> Any:
        """The stage's result: cached, read from its fresh artifact, or computed and saved.

        The artifact is decoded by the codecs registered for its group types
        (:mod:`hierlt.artifacts.kinds`)."""
        cached = self._cached(stage)
        if cached is not None and not force:
            return cached[0]
        path = self.path(stage)
        state = self.status(stage)
        if state == "fresh" and not force:
            try:
                art = artifacts.read(path, stage, verify=True)
            except ArtifactError:
                if not self.force:
                    raise
                state = "stale: its content does not match its content-sha256"
            else:
                self.notify(f"using {path}")
                value = artifacts.decode(art)
                self._remember(stage, value, art.content_sha256)
                return value
        if not (force or self.force) and artifacts.is_newer(path):
            raise ArtifactError(f"{path}: written by a newer hierlt; refusing to overwrite it "
                                f"(use --force)")
        if not force and (state != "missing" or self._depth > 1):  # say why, for upstream
            verb = "running" if state == "missing" else "rerunning"
            self.notify(f"{self.FILES[stage]} is {state}; {verb} {stage}")
        value = compute()
        self.save(stage, value)
        return value

    def _remember(self, stage: str, value: Any, content_sha256: str) -> None:
        self._cache[stage] = (value, content_sha256, self.problem.stage_hash(stage))

    @contextlib.contextmanager
    def _stage(self) -> Iterator[None]:
        """Count nested stage calls, so that an upstream rerun says why."""
        self._depth += 1
        try:
            yield
        finally:
            self._depth -= 1

    def save(self, stage: str, value: Any) -> Path:
        """Write a stage's result atomically as its artifact and remember its content hash."""
        up = _UPSTREAM[stage]
        cached = self._cached(up) if up is not None else None
        upstream = cached[1] if cached is not None else ""
        tree = artifacts.encode(f"hierlt.{stage}", (value, self.problem))
        meta = artifacts.Meta(stage, self.problem.stage_hash(stage), upstream, self.problem.name)
        # the routes that their checkpoints hold already are copied from there
        copies = {f"routes/{name}": (checkpoint_file(self.checkpoint_dir, name), "route")
                  for name in getattr(value, "routes", {})} if stage == "synth" else None
        path = artifacts.write(self.path(stage), tree, meta, copies=copies)
        self._remember(stage, value, artifacts.content_hash(tree))
        self.notify(f"wrote {path}")
        return path

    def plan(self, *, backend: str | None = None, force: bool | None = None) -> PlanResult:
        """Layer 1, loaded from ``plan.h5`` when fresh."""
        with self._stage():
            return self._load_or("plan", lambda: plan(self.problem, backend=backend),
                                 self.force if force is None else force)

    def route(self, *, force: bool | None = None) -> RouteSet:
        """Layer 2 for the plan's pairs, loaded from ``route.h5`` when fresh."""
        with self._stage():
            planned = self.plan(force=False)
            return self._load_or("route", lambda: route(self.problem, planned),
                                 self.force if force is None else force)

    @property
    def checkpoint_dir(self) -> Path:
        """Per-route checkpoints of a running synthesis, removed once synth.h5 is written."""
        return self.out / ".synth-checkpoints"

    def synthesize(self, *, force: bool | None = None, jobs: int | None = None,
                   time_limit: float | None = None, max_memory: int | None = None,
                   resume: bool = False, checkpoint_every: float = 30.0,
                   progress: Callable[[str, Progress], None] | None = None,
                   executor: Any = None) -> SynthesisResult:
        """Layer 3 on every route, loaded from ``synth.h5`` when fresh.

        Every route is checkpointed as soon as it is done, and a running route
        every ``checkpoint_every`` seconds; ``resume`` continues from them. A
        synthesis that failed on some route is still saved (the partial
        partitions are kept) and returned; the caller decides the exit code.
        ``jobs``, ``time_limit``, ``max_memory`` and ``executor`` are those of
        :func:`hierlt.synth.synthesize_routes`.
        """
        with self._stage():
            import shutil

            routes = self.route(force=False)

            def compute() -> SynthesisResult:
                return synthesize(self.problem, routes, jobs=jobs, time_limit=time_limit,
                                  max_memory=max_memory, executor=executor,
                                  progress=progress, checkpoint_dir=self.checkpoint_dir,
                                  resume=resume, checkpoint_every=checkpoint_every,
                                  notify=self.notify)

            res = self._load_or("synth", compute, self.force if force is None else force)
            shutil.rmtree(self.checkpoint_dir, ignore_errors=True)
            return res

    def simulate(self, *, force: bool | None = None, runs: int | None = None,
                 seed: int | None = None, cycles: int | None = None, initial: Any = None,
                 progress: Callable[[int, int], None] | None = None,
                 max_memory: int | None = None,
                 measurement_noise: Mapping[str, float] | None = None,
                 adversarial: bool | None = None) -> Any:
        """The closed loop, loaded from ``sim.h5`` when fresh for these options.

        ``runs``, ``seed``, ``cycles``, ``measurement_noise`` and
        ``adversarial`` override the problem's ``simulation``
        section (and are part of the staleness hash); an ``initial`` state
        always reruns. ``max_memory`` is the budget of a synthesis this reruns and
        of the simulation's traces.
        """
        with self._stage():
            planned = self.plan(force=False)
            routes = self.route(force=False)
            synth = self.synthesize(force=False, max_memory=max_memory)
            noise = tuple(measurement_noise.items()) if measurement_noise is not None else None
            changes = {k: v for k, v in (("runs", runs), ("seed", seed), ("cycles", cycles),
                                         ("measurement_noise", noise),
                                         ("adversarial", adversarial)) if v is not None}
            problem = self.problem.with_changes("simulation", **changes) if changes else self.problem
            view = self if problem is self.problem else self._view(problem)

            def compute() -> Any:
                from .sim.kernel import problem_kernels

                kernels = problem_kernels(problem)
                if not kernels.is_cached():
                    self.notify("compiling the closed-loop kernels of this model: once per "
                                "model, about 6 s")
                    kernels.warm()
                return simulate(problem, planned, routes, synth, initial=initial,
                                progress=progress, max_memory=max_memory)

            return view._load_or("sim", compute,
                                 (self.force if force is None else force) or initial is not None)

    def simulation_on_disk(self) -> Any:
        """``sim.h5`` if it was made from the current controllers (whatever its run options)."""
        self.synthesize(force=False)
        try:
            art = artifacts.read(self.path("sim"), "sim")
        except ArtifactError:
            return None
        if art.meta.upstream_sha256 != self._cache["synth"][1]:
            return None
        return artifacts.decode(art)

    def _view(self, problem: Problem) -> Run:
        """The same folder and cache, seen with other problem options."""
        other = Run(problem, self.out, force=self.force, notify=self.notify)
        other._cache = self._cache
        return other

    def verify(self) -> dict[str, Certificate]:
        """Re-check every route's controller stored in ``synth.h5`` against the problem.

        The file must be the one of this problem (its inputs U_a in order, tau,
        the state space and the synthesis options), hold a controller for every
        route of ``route.h5``, and its content must match its content hash;
        then :func:`hierlt.synth.certify` re-checks every controller.

        Raises
        ------
        ArtifactError
            A malformed synth.h5 (exit 2).
        InputError
            synth.h5 was made for other problem settings or another route.h5.
        VerificationFailed
            The file does not match the problem or the routes (names the key).
        """
        from .errors import VerificationFailed

        path = self.path("synth")
        art = artifacts.read(path, "synth")
        if art.meta.inputs_sha256 != self.problem.stage_hash("synth"):
            raise InputError(f"{path} was made for other problem settings; rerun synthesize")
        routes = self.route(force=False)
        if art.meta.upstream_sha256 != self._content_hash("route"):
            raise InputError(f"{path} was made from another {self.path('route')}; "
                             f"rerun synthesize")
        wrong = mismatch(self.problem, art.payload, routes)
        if wrong is not None:
            raise VerificationFailed(f"{path}:{wrong}")
        if artifacts.content_hash(art.payload) != art.content_sha256:
            raise VerificationFailed(f"{path}: its content does not match its content-sha256 "
                                     f"(edited after it was written)")
        res = artifacts.decode(art)
        reach = make_reach(self.problem)
        return {name: certify(self.problem, r.route, r.steps, reach=reach) if r.success else
                Certificate(False, 0, 1, f"no controller ({r.status}: {r.message})")
                for name, r in res.routes.items()}
