"""The mission of the closed-loop simulation: the plan's lasso driven leg by leg.

:func:`simulate` checks its options, builds the mission (one leg per route
along ``prefix + suffix * cycles + suffix[:1]``, see :mod:`hierlt.sim`),
runs the closed loop of :mod:`hierlt.sim.closed_loop` on batches of runs and
sums up the checks into a :class:`~hierlt.sim.result.SimulationResult`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ..errors import InputError
from ..limits import check_memory
from ..problem import Problem
from ..synth.context import pads
from ..synth.parallel import route_name
from .closed_loop import _Leg, _Loop
from .result import VIOLATION_KINDS, RunTrace, SimulationCounts, SimulationResult, Violation

__all__ = ["simulate"]

log = logging.getLogger(__name__)


def _mission(plan: Any, cycles: int) -> tuple[list[str], int]:
    path = tuple(plan.prefix) + tuple(plan.suffix) * cycles + tuple(plan.suffix[:1])
    return [route_name(ab) for ab in zip(path, path[1:])], len(plan.prefix)


def _options(problem: Problem, runs: Any, seed: Any, cycles: Any, batch: Any, dense_dt: Any,
             max_reorient: Any, initial: Any) -> tuple[Any, Any, Any, int, float | None, Any]:
    """Check the options of :func:`simulate`, with the problem's defaults.

    Returns ``(runs, seed, cycles, substeps, max_reorient, initial)``,
    ``initial`` as an array of shape (runs, n) or None.
    """
    sim = problem.simulation
    runs = sim.runs if runs is None else runs
    seed = sim.seed if seed is None else seed
    cycles = sim.cycles if cycles is None else cycles
    for name, v in (("runs", runs), ("cycles", cycles), ("batch", batch)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
            raise InputError(f"{name} must be an integer >= 1, got {v!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InputError(f"seed must be an integer >= 0, got {seed!r}")
    tau = problem.tau
    dense_dt = tau / 100 if dense_dt is None else dense_dt
    if not (isinstance(dense_dt, int | float) and math.isfinite(dense_dt) and 0 < dense_dt <= tau):
        raise InputError(f"dense_dt must be in (0, tau = {tau:g}], got {dense_dt!r}")
    substeps = max(1, math.ceil(tau / dense_dt - 1e-9))
    if max_reorient is not None and not (isinstance(max_reorient, int | float) and math.isfinite(
            max_reorient) and max_reorient > 0):
        raise InputError(f"max_reorient must be > 0, got {max_reorient!r}")
    n = len(problem.state)
    if initial is not None:
        initial = np.asarray(initial, dtype=float)
        if initial.shape == (n,):
            initial = np.broadcast_to(initial, (runs, n))
        if initial.shape != (runs, n) or not np.isfinite(initial).all():
            raise InputError(f"initial must be a finite array of shape ({n},) or ({runs}, {n}), "
                             f"got shape {initial.shape}")
    return runs, seed, cycles, substeps, max_reorient, initial


def _legs(problem: Problem, names: list[str], synth: Any) -> list[_Leg]:
    """The legs of the mission from the synthesized routes; checks that they chain (a route
    ends in the region the next one starts from)."""
    from ..synth.steps import route_steps

    legs = []
    ws = problem.workspace
    for name in names:
        res = synth.routes[name]
        legs.append(_Leg(name, np.asarray(res.route, dtype=np.int64), list(res.steps)))
        want = len(route_steps(ws, legs[-1].route))
        if len(res.steps) != want:
            raise InputError(f"route {name}: {len(res.steps)} step controllers for "
                             f"{want} steps")
    for a, b in zip(legs, legs[1:]):
        end, start = ws.region_of(a.route[-1]), ws.region_of(b.route[0])
        if not np.array_equal(a.route[-1], b.route[0]) and (end is None or end != start):
            raise InputError(f"routes {a.name} and {b.name} do not chain: {a.route[-1].tolist()} "
                             f"!= {b.route[0].tolist()}")
    return legs


def _run_batches(loop: _Loop, runs: int, batch: int, initial: np.ndarray | None, seed: int,
                 progress: Callable[[int, int], None] | None
                 ) -> tuple[list[RunTrace], list[Violation], dict[str, int]]:
    """All runs, ``batch`` at a time: their traces, violations and summed statistics."""
    traces: list[RunTrace] = []
    violations: list[Violation] = []
    stats: dict[str, int] = {}
    for start in range(0, runs, batch):
        ids = list(range(start, min(start + batch, runs)))
        tr, vi, st = loop.batch(ids, None if initial is None else initial[ids], seed)
        traces += tr
        violations += vi
        for key, val in st.items():
            stats[key] = stats.get(key, 0) + val
        if progress is not None:
            progress(len(traces), runs)
        log.debug("simulated %d/%d runs", len(traces), runs)
    return traces, violations, stats


def _counts(runs: int, traces: list[RunTrace], violations: list[Violation],
            stats: dict[str, int]) -> SimulationCounts:
    kinds = {k: sum(1 for v in violations if v.kind == k) for k in VIOLATION_KINDS}
    return SimulationCounts(
        runs=runs, runs_ok=sum(tr.ok for tr in traces),
        runs_completed=sum(tr.completed for tr in traces), steps=stats.get("steps", 0),
        samples_checked=stats.get("samples_checked", 0), left_cell=kinds["left_cell"],
        left_state_space=kinds["left_state_space"], obstacle=kinds["obstacle"],
        no_valid_symbol=kinds["no_valid_symbol"],
        reorientations=sum(tr.reorientations for tr in traces),
        reorient_failed=kinds["reorient_failed"],
        intersample_contacts=stats.get("intersample_contacts", 0),
        intersample_violations=stats.get("intersample_violations", 0),
        formula_checked=stats.get("formula_checked", 0), formula_violations=kinds["formula"],
        cycle_mismatch=kinds["cycle_mismatch"], word_differs=stats.get("word_differs", 0))


def _summary(counts: SimulationCounts, violations: list[Violation], formula: str
             ) -> tuple[str, str]:
    """The status and message of a finished simulation."""
    runs = counts.runs
    if violations:
        first = violations[0]
        return "violations", (f"{counts.violations} violation(s) on {runs - counts.runs_ok} of "
                              f"{runs} runs; first: {first.message}")
    msg = (f"{runs} runs, {counts.steps} steps, {counts.reorientations} re-orientations: "
           f"every run followed its routes and satisfied {formula}")
    if counts.intersample_contacts:
        msg += (f" ({counts.intersample_contacts} intersample contact(s); "
                f"synthesis.intersample is off)")
    return "ok", msg


def simulate(problem: Problem, plan: Any, routes: Any, synth: Any, *, runs: int | None = None,
             seed: int | None = None, cycles: int | None = None,
             initial: np.ndarray | None = None, dense_dt: float | None = None,
             max_reorient: float | None = None, batch: int = 64,
             measurement_noise: dict[str, float] | None = None, adversarial: bool | None = None,
             progress: Callable[[int, int], None] | None = None,
             max_memory: int | None = None) -> SimulationResult:
    """Simulate the closed loop of the true system along the plan's lasso.

    Parameters
    ----------
    problem : Problem
    plan : Plan
        The lasso ``prefix · suffix^ω`` (a ``PlanResult`` is accepted too).
    routes : RouteSet
        One route per pair of the plan.
    synth : SynthesisResult
        The controllers of those routes.
    runs : int, optional
        Number of runs (default ``simulation.runs``).
    seed : int, optional
        Seed of the random streams (default ``simulation.seed``).
    cycles : int, optional
        Laps of the suffix (default ``simulation.cycles``).
    initial : ndarray, shape (n,) or (runs, n), optional
        Initial state(s); by default uniform in the start cell times the full
        range of the other dimensions.
    dense_dt : float, optional
        Integration step and resolution of the intersample check (default
        ``tau / 100``; rounded down so that ``tau`` is a whole number of steps).
    max_reorient : float, optional
        Longest re-orientation before it counts as failed (default: the proven
        bound of :func:`hierlt.synth.rotation.rotation_bound`, half a turn at the
        slowest guaranteed rate, plus one integration step).
    measurement_noise : mapping of str to float, optional
        Overrides ``simulation.measurement_noise``: the controller sees the
        state plus uniform noise within this bound per state variable.
    adversarial : bool, optional
        Overrides ``simulation.adversarial``: the measured state (within the
        noise) and a constant disturbance are chosen against the controller
        at each sample (:mod:`hierlt.sim.sensor`).
    batch : int
        Runs integrated together (results do not depend on it).
    progress : callable, optional
        ``progress(done_runs, total_runs)`` after every batch.
    max_memory : int, optional
        Bytes for the traces (default :func:`hierlt.limits.default_max_memory`),
        checked before the first run: every run keeps its dense trajectory.

    Returns
    -------
    SimulationResult
        ``success`` is False on any violation (see :mod:`hierlt.sim`).

    Raises
    ------
    InputError
        Bad options, a route of the mission missing from ``routes`` or
        ``synth``, or routes that do not chain.
    BudgetExceeded
        If the traces of the runs would not fit ``max_memory``.
    """
    t0 = time.perf_counter()
    plan = getattr(plan, "plan", plan)
    if measurement_noise is not None:
        problem = _with_noise(problem, measurement_noise)
    if adversarial is not None:
        problem = problem.with_changes("simulation", adversarial=bool(adversarial))
    runs, seed, cycles, substeps, max_reorient, initial = _options(
        problem, runs, seed, cycles, batch, dense_dt, max_reorient, initial)
    names, prefix_legs = _mission(plan, cycles)
    for name in dict.fromkeys(names):
        if name not in routes.routes or name not in synth.routes:
            missing = "is not in the route set" if name not in routes.routes else \
                "has no synthesis result"
            raise InputError(f"the plan's route {name} {missing}")
    common = _settings(problem, plan, names, prefix_legs, seed, cycles, substeps)
    failed = [name for name in dict.fromkeys(names) if not synth.routes[name].success]
    if failed:
        return _no_controller(failed, synth, common, time.perf_counter() - t0)
    legs = _legs(problem, names, synth)
    leg_steps = tuple(len(leg.steps) for leg in legs)
    check_memory(runs * _trace_bytes(problem, sum(leg_steps), substeps),
                 f"keeping the traces of {runs} runs ({sum(leg_steps)} steps of {substeps} "
                 f"integration points each)", max_memory)
    loop = _loop(problem, plan, synth, legs, substeps, max_reorient, prefix_legs, cycles)
    log.info("simulating %d runs of %d legs (%d steps, %d substeps per step)", runs, len(legs),
             sum(leg_steps), substeps)
    traces, violations, stats = _run_batches(loop, runs, batch, initial, int(seed), progress)
    counts = _counts(runs, traces, violations, stats)
    violations.sort(key=lambda v: (v.run, v.time))
    status, msg = _summary(counts, violations, problem.spec.formula)
    log.info(msg)
    return SimulationResult(not violations, status, msg, counts, tuple(traces), tuple(violations),
                            leg_steps=leg_steps, seconds=time.perf_counter() - t0, **common)


def _trace_bytes(problem: Problem, steps: int, substeps: int) -> int:
    """Bytes of one run's trace at least (the arrays of a :class:`~hierlt.sim.result.RunTrace`;
    its re-orientations add to them): per step, ``substeps`` dense states and their times,
    the sample and its time, the input and its index, the leg and the step."""
    n, p = len(problem.state), len(problem.input_names)
    return 8 * steps * (substeps * (n + 1) + n + p + 4)


def _settings(problem: Problem, plan: Any, names: list[str], prefix_legs: int, seed: int,
              cycles: int, substeps: int) -> dict[str, Any]:
    """The fields of a :class:`SimulationResult` that describe the mission and its settings."""
    return dict(
        mission=tuple(names), prefix_legs=prefix_legs, prefix=tuple(plan.prefix),
        suffix=tuple(plan.suffix), formula=problem.spec.formula, seed=int(seed),
        cycles=int(cycles), tau=problem.tau, dense_dt=problem.tau / substeps,
        valid_set=problem.synthesis.valid_set, intersample=problem.synthesis.intersample,
        state_names=problem.state_names, input_names=problem.input_names,
        measurement_noise=tuple(float(x) for x in pads(problem, problem.simulation.measurement_noise)),
        adversarial=bool(problem.simulation.adversarial))


def _no_controller(failed: list[str], synth: Any, common: dict[str, Any], seconds: float
                   ) -> SimulationResult:
    """The result of a mission with routes that have no controller (nothing simulated)."""
    first = synth.routes[failed[0]]
    msg = f"no controller for route {', '.join(failed)} ({first.status}: {first.message})"
    return SimulationResult(False, "no_controller", msg, SimulationCounts(runs=0), (), (),
                            leg_steps=tuple(len(synth.routes[x].steps) for x in common["mission"]),
                            seconds=seconds, **common)


def _with_noise(problem: Problem, noise: Mapping[str, float]) -> Problem:
    """The problem with ``simulation.measurement_noise`` set to ``noise`` (checked)."""
    bad = [k for k, v in noise.items() if k not in problem.state_names
           or not (isinstance(v, int | float) and math.isfinite(v) and v >= 0)]
    if bad:
        raise InputError(f"measurement_noise: {bad[0]!r} is not a state variable with a "
                         f"bound >= 0")
    return problem.with_changes("simulation", measurement_noise=tuple(
        (k, float(v)) for k, v in noise.items()))


def _loop(problem: Problem, plan: Any, synth: Any, legs: list[_Leg], substeps: int,
          max_reorient: float | None, prefix_legs: int, cycles: int) -> _Loop:
    """The closed loop of the mission, with the plan's word for the ``word_differs`` count."""
    from ..planning import observed_word

    leg_steps = tuple(len(leg.steps) for leg in legs)
    # the synthesized routes: plan revision may have replaced a shortest route
    planned = observed_word(plan, {tuple(n.split("->")): tuple(map(tuple, r.route.tolist()))
                                   for n, r in synth.routes.items()})
    return _Loop(problem, legs, substeps, max_reorient,
                 prefix_steps=int(sum(leg_steps[:prefix_legs])),
                 loop_steps=int(sum(leg_steps[prefix_legs:prefix_legs + len(plan.suffix)])),
                 cycles=int(cycles), planned=planned, prefix_legs=prefix_legs)
