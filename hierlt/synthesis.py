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

import dataclasses
import hashlib
import os
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import artifacts
from .errors import ArtifactError
from .problem import Problem
from .refinement import (
    Layer3,
    Progress,
    RefinerState,
    RouteResult,
    StepController,
    make_reach,
    refine_route,
    tube_admissible,
)

__all__ = [
    "Certificate",
    "SynthesisResult",
    "synthesize_routes",
    "certify",
    "route_name",
    "route_tree",
    "route_from_tree",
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

# ---------------------------------------------------------------------------
# One route as an artifact tree (synth.h5 and the checkpoints share it)
# ---------------------------------------------------------------------------

def route_tree(r: RouteResult, cert: Certificate | None) -> dict[str, Any]:
    """The ``synth.h5`` group of one route (see docs/artifacts.md)."""
    return {
        "encoding-type": "hierlt.synth.route",
        "route": np.asarray(r.route, dtype=np.int64),
        "success": bool(r.success), "status": r.status, "message": r.message,
        "iterations": int(r.iterations), "reach_pairs": int(r.reach_pairs),
        "seconds": float(r.seconds), "empty_steps": [int(k) for k in r.empty_steps],
        "alternative": int(r.alternative),
        "certificate_ok": bool(cert.ok) if cert else False,
        "certificate_checked": int(cert.checked) if cert else 0,
        "certificate_message": cert.message if cert else "not certified",
        "steps": {"encoding-type": "hierlt.synth.steps",
                  **{f"{k:04d}": {"encoding-type": "hierlt.synth.step",
                                  "cell": [int(c) for c in s.cell],
                                  "lower": s.lower, "upper": s.upper,
                                  "level": s.level.astype(np.int8),
                                  "index": s.index.astype(np.int64),
                                  "depth": s.depth.astype(np.int16),
                                  "valid": s.valid.astype(np.bool_),
                                  "control": s.control.astype(np.int32)}
                     for k, s in enumerate(r.steps)}},
    }


def route_from_tree(g: Mapping[str, Any]) -> tuple[RouteResult, Certificate | None]:
    """Inverse of :func:`route_tree`."""
    steps = []
    for key in sorted(k for k, v in g["steps"].items() if isinstance(v, Mapping)):
        s = g["steps"][key]
        steps.append(StepController(
            tuple(int(c) for c in s["cell"]), np.asarray(s["lower"], float),
            np.asarray(s["upper"], float), np.asarray(s["level"], np.int64),
            np.asarray(s["index"], np.int64), np.asarray(s["depth"], np.int64),
            np.asarray(s["valid"], bool), np.asarray(s["control"], np.int64)))
    res = RouteResult(np.asarray(g["route"], np.int64), steps, bool(g["success"]),
                      str(g["status"]), str(g["message"]), int(g["iterations"]),
                      int(g["reach_pairs"]), float(g["seconds"]),
                      tuple(int(k) for k in g.get("empty_steps", ())),
                      int(g.get("alternative", 0)))
    cert = None
    if g["success"]:
        cert = Certificate(bool(g["certificate_ok"]), int(g["certificate_checked"]),
                           0 if g["certificate_ok"] else 1, str(g["certificate_message"]))
    return res, cert


class _Checkpoints:
    """Per-route checkpoint files in one folder: ``<route>.done.h5`` for a finished
    route, ``<route>.partial.h5`` for a snapshot of a running one."""

    def __init__(self, folder: Path, problem: Problem) -> None:
        self.folder = folder
        self.key = problem.stage_hash("synth")
        self.problem = problem.name

    def _path(self, name: str, kind: str) -> Path:
        return self.folder / f"{name.replace('->', '__to__')}.{kind}.h5"

    def _meta(self, route: np.ndarray) -> artifacts.Meta:
        digest = hashlib.sha256(np.ascontiguousarray(route, dtype=np.int64).tobytes()).hexdigest()
        return artifacts.Meta("checkpoint", self.key, digest, self.problem)

    def save_done(self, name: str, res: RouteResult, cert: Certificate | None) -> None:
        artifacts.write(self._path(name, "done"), {"route": route_tree(res, cert)},
                        self._meta(res.route))
        self._path(name, "partial").unlink(missing_ok=True)

    def save_partial(self, name: str, state: RefinerState) -> None:
        artifacts.write(self._path(name, "partial"), {"state": state.to_payload()},
                        self._meta(state.route))

    def _load(self, name: str, kind: str, route: np.ndarray) -> dict[str, Any] | None:
        path = self._path(name, kind)
        if not path.exists():
            return None
        try:
            art = artifacts.read(path, "checkpoint")
        except ArtifactError:
            return None
        want = self._meta(route)
        if (art.meta.inputs_sha256, art.meta.upstream_sha256) != (want.inputs_sha256,
                                                                  want.upstream_sha256):
            return None
        return art.payload

    def load_done(self, name: str, route: np.ndarray
                  ) -> tuple[RouteResult, Certificate | None] | None:
        tree = self._load(name, "done", route)
        return route_from_tree(tree["route"]) if tree else None

    def load_partial(self, name: str, route: np.ndarray) -> RefinerState | None:
        tree = self._load(name, "partial", np.asarray(route, dtype=np.int64))
        return RefinerState.from_payload(tree["state"]) if tree else None


_WORKER_L3: dict[str, Layer3] = {}


def _layer3(problem: Problem) -> Layer3:
    key = problem.stage_hash("synth")
    if key not in _WORKER_L3:
        _WORKER_L3.clear()
        _WORKER_L3[key] = Layer3(problem)
    return _WORKER_L3[key]


def _solve(problem: Problem, route: np.ndarray, deadline: float | None, queue: Any = None,
           name: str = "", folder: Path | None = None, resume: bool = False,
           every: float = 30.0, local: Callable[[str, Progress], None] | None = None,
           alternatives: Sequence[np.ndarray] = (),
           ) -> tuple[RouteResult, Certificate | None, bool]:
    """Solve (or resume) one route and certify it; returns (result, certificate, resumed).

    When the route fails within its budget, the ``alternatives`` are tried in
    order (plan revision); the result records which one succeeded.
    """
    store = _Checkpoints(folder, problem) if folder is not None else None
    state = None
    if store is not None and resume:
        for cells in (route, *alternatives):
            state = state or store.load_partial(name, np.asarray(cells))
    resumed = False

    def progress(p: Progress) -> None:
        if queue is not None:
            queue.put((name, p))
        if local is not None:
            local(name, p)

    candidates = [np.asarray(route, dtype=np.int64), *map(np.asarray, alternatives)]
    first = res = None
    for alt, cells in enumerate(candidates):
        if state is not None and not np.array_equal(state.route, cells):
            continue  # the checkpoint is of a later alternative
        res = refine_route(_layer3(problem), cells, deadline=deadline, progress=progress,
                           resume=state,
                           checkpoint=(lambda st: store.save_partial(name, st)) if store else None,
                           checkpoint_every=every)
        resumed, state = state is not None, None
        res = dataclasses.replace(res, alternative=alt)
        first = first or res
        if res.success or res.status == "time_limit":
            break
    assert res is not None and first is not None
    if not res.success:
        res = dataclasses.replace(first, message=first.message if len(candidates) == 1 else
                                  f"{first.message}; {len(candidates) - 1} alternative routes "
                                  f"failed too")
    cert = certify(problem, res.route, res.steps) if res.success else None
    if store is not None:
        store.save_done(name, res, cert)
    return res, cert, resumed


def synthesize_routes(
    problem: Problem,
    routes: Mapping[str, np.ndarray],
    *,
    jobs: int | None = None,
    time_limit: float | None = None,
    progress: Callable[[str, Progress], None] | None = None,
    executor: Executor | None = None,
    checkpoint_dir: str | Path | None = None,
    resume: bool = False,
    checkpoint_every: float = 30.0,
    notify: Callable[[str], None] | None = None,
    alternatives: Mapping[str, Sequence[np.ndarray]] | None = None,
) -> SynthesisResult:
    """Run Algorithm 1 on every route, then certify each controller.

    Parameters
    ----------
    problem : Problem
    routes : mapping of str to ndarray of int, shape (r+1, w)
        Route name (``"p1->p2"``) to its cells.
    jobs : int, optional
        Worker processes (default: the number of cores; 1 runs in-process).
        The results do not depend on it.
    time_limit : float, optional
        Seconds for the whole synthesis.
    progress : callable, optional
        ``progress(name, Progress)`` after every refinement iteration.
    executor : Executor, optional
        Use this executor (for example ``dask.distributed.Client(...).get_executor()``) instead
        of a local process pool.
    checkpoint_dir : str or Path, optional
        Folder for per-route checkpoints: each route is saved as soon as it is
        done, and a running route every ``checkpoint_every`` seconds.
    resume : bool
        Continue from the checkpoints in ``checkpoint_dir``.
    notify : callable, optional
        ``notify(message)`` for resumed routes.
    alternatives : mapping of str to list of ndarray, optional
        Routes to try, in order, when a route fails (plan revision).

    Returns
    -------
    SynthesisResult
    """
    t0 = time.perf_counter()
    deadline = None if time_limit is None else time.monotonic() + time_limit
    jobs = jobs or os.cpu_count() or 1
    folder = Path(checkpoint_dir) if checkpoint_dir is not None else None
    store = _Checkpoints(folder, problem) if folder is not None else None
    alts = alternatives or {}
    results: dict[str, RouteResult] = {}
    certificates: dict[str, Certificate] = {}
    todo = {}
    for name, route in routes.items():
        route = np.asarray(route, dtype=np.int64)
        done = store.load_done(name, route) if store is not None and resume else None
        if done is not None:
            results[name], cert = done
            if cert is not None:
                certificates[name] = cert
            if notify:
                notify(f"{name}: resumed from its finished checkpoint")
        else:
            todo[name] = route

    def finish(name: str, out: tuple[RouteResult, Certificate | None, bool]) -> None:
        results[name] = out[0]
        if out[1] is not None:
            certificates[name] = out[1]
        if out[2] and notify:
            notify(f"{name}: resumed from its checkpoint")
        if out[0].alternative and notify:
            notify(f"{name}: solved on alternative route {out[0].alternative} (plan revision)")

    if executor is None and (jobs == 1 or len(todo) <= 1):
        for name, route in todo.items():
            finish(name, _solve(problem, route, deadline, None, name, folder, resume,
                                checkpoint_every, progress, alts.get(name, ())))
    elif todo:
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, wait

        own = executor is None
        manager = mp.Manager() if own and progress is not None else None
        queue = manager.Queue() if manager is not None else None
        pool = executor or ProcessPoolExecutor(max_workers=min(jobs, len(todo)),
                                               mp_context=mp.get_context("spawn"))
        try:
            futures = {pool.submit(_solve, problem, route, deadline, queue, name, folder,
                                   resume, checkpoint_every, None, alts.get(name, ())): name
                       for name, route in todo.items()}
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                while queue is not None and not queue.empty():
                    progress(*queue.get())  # type: ignore[misc]
                for fut in finished:
                    finish(futures[fut], fut.result())
        finally:
            if own:
                pool.shutdown(wait=True, cancel_futures=True)
            if manager is not None:
                manager.shutdown()
    ordered = {name: results[name] for name in routes}
    return SynthesisResult(ordered, {n: certificates[n] for n in routes if n in certificates},
                           time.perf_counter() - t0)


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
        if cfg.intersample:
            rlo, rhi, tlo, thi = reach.reach_with_tube(step.lower[valid], step.upper[valid],
                                                       inputs[ctrl])
        else:
            rlo, rhi = reach.reach(step.lower[valid], step.upper[valid], inputs[ctrl])
        tbox = _step_box(problem, route[k + 1])
        ok = (rlo[:, bounded] >= tbox[0][bounded]).all(axis=1) & \
             (rhi[:, bounded] <= tbox[1][bounded]).all(axis=1)
        if cfg.intersample:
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
