"""Layer 3 over all routes: parallel refinement and the controller certificate.

:func:`synthesize_routes` runs Algorithm 1 (:mod:`hierlt.refinement`) on each
route, in parallel processes through the :class:`concurrent.futures.Executor`
interface (so a ``dask.distributed`` client can stand in for the local pool).
:func:`certify` then checks every valid symbol's chosen input again with a
fresh reach computation that shares nothing with the refinement's cache, and
a coverage test rebuilt from the stored float boxes alone: the reach box must
lie in the next cell and meet only valid places there. ``hierltl verify``
runs the same check on a ``synth.h5`` read back from disk.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .problem import Problem
from .refinement import Layer3, Progress, RouteResult, StepController, make_reach, refine_route

__all__ = [
    "Certificate",
    "SynthesisResult",
    "synthesize_routes",
    "certify",
    "route_name",
]


def route_name(pair: Sequence[str]) -> str:
    """The key of a route, ``"p1->p2"``."""
    return f"{pair[0]}->{pair[1]}"


@dataclass(frozen=True)
class Certificate:
    """Result of re-checking one route's controller.

    Attributes
    ----------
    ok : bool
    checked : int
        Valid symbols whose transition was re-checked.
    failures : int
    message : str
    failure : tuple of (int, int), optional
        (step, symbol) of the first failure.
    """

    ok: bool
    checked: int
    failures: int
    message: str
    failure: tuple[int, int] | None = None


@dataclass(frozen=True)
class SynthesisResult:
    """Controllers of all routes, with their certificates."""

    routes: dict[str, RouteResult]
    certificates: dict[str, Certificate] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def success(self) -> bool:
        return all(r.success for r in self.routes.values()) and all(
            c.ok for c in self.certificates.values())


# ---------------------------------------------------------------------------
# Parallel refinement
# ---------------------------------------------------------------------------

_WORKER_L3: dict[str, Layer3] = {}


def _layer3(problem: Problem) -> Layer3:
    key = problem.stage_hash("synth")
    if key not in _WORKER_L3:
        _WORKER_L3.clear()
        _WORKER_L3[key] = Layer3(problem)
    return _WORKER_L3[key]


def _solve(problem: Problem, route: np.ndarray, deadline: float | None,
           queue: Any = None, name: str = "") -> RouteResult:
    def progress(p: Progress) -> None:
        if queue is not None:
            queue.put((name, p))

    return refine_route(_layer3(problem), route, deadline=deadline, progress=progress)


def synthesize_routes(
    problem: Problem,
    routes: Mapping[str, np.ndarray],
    *,
    jobs: int | None = None,
    time_limit: float | None = None,
    progress: Callable[[str, Progress], None] | None = None,
    executor: Executor | None = None,
    on_route: Callable[[str, RouteResult], None] | None = None,
) -> SynthesisResult:
    """Run Algorithm 1 on every route, then certify each controller.

    Parameters
    ----------
    problem : Problem
    routes : mapping of str to ndarray of int, shape (r+1, w)
        Route name (``"p1->p2"``) to its cells.
    jobs : int, optional
        Worker processes (default: the number of cores; 1 runs in-process).
    time_limit : float, optional
        Seconds for the whole synthesis.
    progress : callable, optional
        ``progress(name, Progress)`` after every refinement iteration.
    executor : Executor, optional
        Use this executor instead of a local process pool.
    on_route : callable, optional
        Called with ``(name, result)`` as soon as a route is done (checkpointing).

    Returns
    -------
    SynthesisResult
    """
    t0 = time.perf_counter()
    deadline = None if time_limit is None else time.monotonic() + time_limit
    jobs = jobs or os.cpu_count() or 1
    results: dict[str, RouteResult] = {}

    def finish(name: str, res: RouteResult) -> None:
        results[name] = res
        if on_route is not None:
            on_route(name, res)

    if executor is None and (jobs == 1 or len(routes) == 1):
        for name, route in routes.items():
            res = refine_route(_layer3(problem), route, deadline=deadline,
                               progress=(lambda p, n=name: progress(n, p)) if progress else None)
            finish(name, res)
    else:
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, wait

        own = executor is None
        manager = mp.Manager() if own and progress is not None else None
        queue = manager.Queue() if manager is not None else None
        pool = executor or ProcessPoolExecutor(max_workers=min(jobs, len(routes)),
                                               mp_context=mp.get_context("spawn"))
        try:
            futures = {pool.submit(_solve, problem, np.asarray(route), deadline, queue, name): name
                       for name, route in routes.items()}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                while queue is not None and not queue.empty():
                    progress(*queue.get())  # type: ignore[misc]
                for fut in done:
                    finish(futures[fut], fut.result())
        finally:
            if own:
                pool.shutdown(wait=True, cancel_futures=True)
            if manager is not None:
                manager.shutdown()
    ordered = {name: results[name] for name in routes}
    certificates = {name: certify(problem, res.route, res.steps)
                    for name, res in ordered.items() if res.success}
    return SynthesisResult(ordered, certificates, time.perf_counter() - t0)


# ---------------------------------------------------------------------------
# Certificate
# ---------------------------------------------------------------------------

def _step_box(problem: Problem, cell: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = problem.state_lower.copy(), problem.state_upper.copy()
    clo, chi = problem.workspace.cell_box(cell)
    axes = list(problem.workspace.axes)
    lo[axes], hi[axes] = clo, chi
    return lo, hi


class _FloatCoverage:
    """Valid places of one step, rebuilt from the float boxes of its symbols.

    The edges of all symbols along the coverage dimensions form a rectilinear
    grid; every symbol is a union of its cells. A query box meets grid cell
    ``i`` (closed) when ``lo <= e[i+1]`` and ``hi >= e[i]``.
    """

    def __init__(self, step: StepController, dims: list[int], periodic: np.ndarray,
                 box: tuple[np.ndarray, np.ndarray]) -> None:
        self.dims = dims
        self.periodic = periodic[dims]
        self.box_lo, self.box_hi = box[0][dims], box[1][dims]
        lo, hi = step.lower[:, dims], step.upper[:, dims]
        self.edges = [np.unique(np.concatenate([lo[:, i], hi[:, i]])) for i in range(len(dims))]
        self.mask = np.zeros(tuple(len(e) - 1 for e in self.edges), dtype=bool)
        for s in np.flatnonzero(step.valid):
            sl = tuple(slice(np.searchsorted(e, lo[s, i]), np.searchsorted(e, hi[s, i]))
                       for i, e in enumerate(self.edges))
            self.mask[sl] = True

    def _ranges(self, i: int, a: float, b: float) -> list[slice]:
        e = self.edges[i]
        ncell = len(e) - 1
        if self.periodic[i]:
            P = self.box_hi[i] - self.box_lo[i]
            if b - a >= P:
                return [slice(0, ncell)]
            k = np.floor((a - self.box_lo[i]) / P)
            a, b = a - k * P, b - k * P
            slack = 1e-12 * P
            a, b = a - slack, b + slack
            if b > self.box_hi[i]:
                return self._ranges_plain(e, a, self.box_hi[i]) + \
                    self._ranges_plain(e, self.box_lo[i], b - P)
            if a < self.box_lo[i]:
                return self._ranges_plain(e, self.box_lo[i], b) + \
                    self._ranges_plain(e, a + P, self.box_hi[i])
        return self._ranges_plain(e, a, b)

    @staticmethod
    def _ranges_plain(e: np.ndarray, a: float, b: float) -> list[slice]:
        first = max(int(np.searchsorted(e, a, side="left")) - 1, 0)
        last = min(int(np.searchsorted(e, b, side="right")) - 1, len(e) - 2)
        return [slice(first, last + 1)] if last >= first else []

    def covers(self, lo: np.ndarray, hi: np.ndarray) -> bool:
        """True if the box (n,) meets only valid places."""
        import itertools

        per_dim = [self._ranges(i, lo[d], hi[d]) for i, d in enumerate(self.dims)]
        return all(self.mask[sl].all() for sl in itertools.product(*per_dim))


def certify(problem: Problem, route: np.ndarray, steps: Sequence[StepController],
            *, reach: Any = None) -> Certificate:
    """Check a route's controller with fresh reach computations.

    For every valid symbol ``s`` of step ``k`` with input ``u = C(s)``, the
    reach box ``R(s, u)`` (recomputed, no cache) must lie in the state space
    and in cell ``sigma_{k+1}``, and meet only valid places of step ``k+1``
    (symbols in ``full`` mode, positions in ``projection`` mode). Every
    place of step 0 must be valid (every symbol in ``full`` mode, every position
    in ``projection`` mode), and each step's symbols must tile its box.

    Parameters
    ----------
    problem : Problem
    route : ndarray of int, shape (r+1, w)
    steps : sequence of StepController
        Steps 0 .. r-1.
    reach : object, optional
        A reach system; by default a new one is built from the problem.

    Returns
    -------
    Certificate
    """
    route = np.asarray(route)
    if len(steps) != len(route) - 1:
        return Certificate(False, 0, 1, f"{len(steps)} steps stored for a route of "
                                        f"{len(route) - 1} steps")
    reach = reach if reach is not None else make_reach(problem)
    cfg = problem.synthesis
    periodic = problem.periodic
    bounded = ~periodic
    inputs = problem.input_values
    dims = list(problem.workspace.axes) if cfg.valid_set == "projection" else \
        list(range(len(problem.state)))
    first = _step_box(problem, route[0])
    if cfg.valid_set == "projection":  # every position of sigma_0 has a valid symbol
        start_ok = _FloatCoverage(steps[0], dims, periodic, first).covers(*first)
    else:
        start_ok = bool(steps[0].valid.all())
    if not start_ok:
        return Certificate(False, 0, 1, "the valid set does not cover the first cell", (0, 0))
    checked = 0
    for k, step in enumerate(steps):
        box = _step_box(problem, route[k])
        if not np.array_equal(np.asarray(step.cell), route[k]):
            return Certificate(False, checked, 1, f"step {k} is stored for cell "
                                                  f"{list(step.cell)}, the route has "
                                                  f"{route[k].tolist()}", (k, 0))
        vol = np.prod(step.upper - step.lower, axis=1).sum()
        inside = (step.lower >= box[0] - 1e-12).all() and (step.upper <= box[1] + 1e-12).all()
        if not inside or not np.isclose(vol, np.prod(box[1] - box[0]), rtol=1e-9):
            return Certificate(False, checked, 1, f"the symbols of step {k} do not tile "
                                                  f"its cell", (k, 0))
        valid = np.flatnonzero(step.valid)
        if len(valid) == 0:
            return Certificate(False, checked, 1, f"step {k} has no valid symbol", (k, 0))
        ctrl = step.control[valid]
        if (ctrl < 0).any() or (ctrl >= len(inputs)).any():
            return Certificate(False, checked, 1, f"step {k} has a control index outside U_a",
                               (k, int(valid[np.flatnonzero((ctrl < 0) | (ctrl >= len(inputs)))[0]])))
        rlo, rhi = reach.reach(step.lower[valid], step.upper[valid], inputs[ctrl])
        tbox = _step_box(problem, route[k + 1])
        ok = (rlo[:, bounded] >= tbox[0][bounded]).all(axis=1) & \
             (rhi[:, bounded] <= tbox[1][bounded]).all(axis=1)
        if cfg.intersample:
            from .refinement import tube_admissible

            tlo, thi = reach.tube(step.lower[valid], step.upper[valid], inputs[ctrl])
            ok &= tube_admissible(problem, tlo, thi)
        if k + 1 < len(steps):
            cov = _FloatCoverage(steps[k + 1], dims, periodic, tbox)
            for i in np.flatnonzero(ok):
                ok[i] = cov.covers(rlo[i], rhi[i])
        checked += len(valid)
        if not ok.all():
            bad = int(valid[np.flatnonzero(~ok)[0]])
            return Certificate(False, checked, int((~ok).sum()),
                               f"step {k}, symbol {bad}: the reach box of its input leaves the "
                               f"valid set of the next cell", (k, bad))
    return Certificate(True, checked, 0, f"{checked} transitions re-checked, all inside the "
                                         f"valid sets")
