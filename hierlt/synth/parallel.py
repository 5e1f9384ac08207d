"""Layer 3 over all routes: Algorithm 1 on every route in parallel, then the certificate.

:func:`synthesize_routes` runs Algorithm 1 (:mod:`hierlt.synth.refine`) on
each route, in parallel processes through the
:class:`concurrent.futures.Executor` interface (so a ``dask.distributed``
client can stand in for the local pool), tries the alternative routes of a
pair that fails (plan revision), and certifies each controller
(:mod:`hierlt.synth.certificate`). Finished and running routes are saved as
per-route checkpoints; :func:`route_tree` is the artifact form of one route
that ``synth.h5`` and the checkpoints share.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import artifacts
from ..errors import ArtifactError
from ..problem import Problem
from .certificate import Certificate, certify
from .partition import StepController
from .refine import Layer3, Progress, RefinerState, RouteResult, refine_route

__all__ = [
    "SynthesisResult",
    "synthesize_routes",
    "route_name",
    "route_tree",
    "route_from_tree",
]


def route_name(pair: Sequence[str]) -> str:
    """The key of a route, ``"p1->p2"``."""
    return f"{pair[0]}->{pair[1]}"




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
        return artifacts.Meta("checkpoint", self.key, problem=self.problem, route_sha256=digest)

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
        if (art.meta.inputs_sha256, art.meta.route_sha256) != (want.inputs_sha256,
                                                               want.route_sha256):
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


def _in_pool(todo: Mapping[str, Callable[[Any], tuple[Any, ...]]], jobs: int,
             executor: Executor | None, progress: Callable[[str, Progress], None] | None,
             finish: Callable[[str, Any], None]) -> None:
    """Run :func:`_solve` on every route of ``todo`` (name to its arguments, given the
    progress queue) in ``executor`` or a new spawn pool; ``finish(name, out)`` each result."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, wait

    own = executor is None
    manager = mp.Manager() if own and progress is not None else None
    queue = manager.Queue() if manager is not None else None
    pool = executor or ProcessPoolExecutor(max_workers=min(jobs, len(todo)),
                                           mp_context=mp.get_context("spawn"))
    try:
        futures = {pool.submit(_solve, *args(queue)): name for name, args in todo.items()}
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


def _load_finished(routes: Mapping[str, np.ndarray], store: _Checkpoints | None,
                   results: dict[str, RouteResult], certificates: dict[str, Certificate],
                   notify: Callable[[str], None] | None) -> dict[str, np.ndarray]:
    """Fill in the routes finished in checkpoints (none without ``store``); return the others."""
    todo = {}
    for name, route in routes.items():
        route = np.asarray(route, dtype=np.int64)
        done = store.load_done(name, route) if store is not None else None
        if done is not None:
            results[name], cert = done
            if cert is not None:
                certificates[name] = cert
            if notify:
                notify(f"{name}: resumed from its finished checkpoint")
        else:
            todo[name] = route
    return todo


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
    todo = _load_finished(routes, store if resume else None, results, certificates, notify)

    def finish(name: str, out: tuple[RouteResult, Certificate | None, bool]) -> None:
        results[name] = out[0]
        if out[1] is not None:
            certificates[name] = out[1]
        if out[2] and notify:
            notify(f"{name}: resumed from its checkpoint")
        if out[0].alternative and notify:
            notify(f"{name}: solved on alternative route {out[0].alternative} (plan revision)")

    def args(name: str, route: np.ndarray, queue: Any, local: Any = None) -> tuple[Any, ...]:
        return (problem, route, deadline, queue, name, folder, resume, checkpoint_every, local,
                alts.get(name, ()))

    if executor is None and (jobs == 1 or len(todo) <= 1):
        for name, route in todo.items():
            finish(name, _solve(*args(name, route, None, progress)))
    elif todo:
        _in_pool({name: functools.partial(args, name, route) for name, route in todo.items()},
                 jobs, executor, progress, finish)
    ordered = {name: results[name] for name in routes}
    return SynthesisResult(ordered, {n: certificates[n] for n in routes if n in certificates},
                           time.perf_counter() - t0)
