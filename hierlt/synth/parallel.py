"""Layer 3 over all routes: Algorithm 1 on every route in parallel, then the certificate.

:func:`synthesize_routes` runs Algorithm 1 (:mod:`hierlt.synth.refine`) on
each route, in parallel processes through the
:class:`concurrent.futures.Executor` interface (so a ``dask.distributed``
client can stand in for the local pool), tries the alternative routes of a
pair that fails (plan revision), and certifies each controller
(:mod:`hierlt.synth.certificate`). Finished and running routes are saved as
per-route checkpoints (:mod:`hierlt.synth.checkpoints`); :func:`route_tree` is
the artifact form of one route that ``synth.h5`` and the checkpoints share.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..artifacts.kinds import route_from_tree, route_tree  # the file format's owner
from ..errors import HierltError
from ..limits import default_max_memory, release_memory
from ..problem import Problem
from . import schedule
from .certificate import Certificate, certify
from .checkpoints import RouteCheckpoints
from .refine import Layer3, Progress, RouteResult, refine_route

__all__ = [
    "SynthesisResult",
    "synthesize_routes",
    "route_name",
    "route_tree",
    "route_from_tree",
    "die_with_parent",
    "BUDGET_STATUSES",
    "GRACE",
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


_WORKER_L3: dict[str, Layer3] = {}

#: Statuses of a budget: an alternative route of the same length (and the same
#: budget) cannot do better, so plan revision does not try it.
BUDGET_STATUSES = ("max_iterations", "time_limit", "max_memory", "max_symbols")

#: Seconds a worker may overrun the deadline before the parent kills it.
GRACE = 3.0


def _layer3(problem: Problem) -> Layer3:
    key = problem.stage_hash("synth")
    if key not in _WORKER_L3:
        _WORKER_L3.clear()
        _WORKER_L3[key] = Layer3(problem)
    return _WORKER_L3[key]


def _worth_trying(failed: RouteResult, cells: np.ndarray) -> bool:
    """Plan revision after ``failed``: may the alternative ``cells`` do better?

    After a geometric failure (``max_depth``) every alternative may. After a
    budget ran out (``max_iterations``, ``max_symbols``), one of the same length
    is not tried (the same budget on as many steps); a shorter or longer one is.
    ``time_limit`` and ``max_memory`` end the pair: the deadline and the memory
    are the same for every route.
    """
    if failed.status not in BUDGET_STATUSES:
        return True
    return failed.status not in ("time_limit", "max_memory") and \
        len(cells) != len(failed.route)


def _candidates(route: np.ndarray, alternatives: Any, name: str) -> Iterator[np.ndarray]:
    """The route, then its alternatives (a sequence, or a callable ``name -> iterable``
    evaluated only when the route fails)."""
    yield np.asarray(route, dtype=np.int64)
    alts = alternatives(name) if callable(alternatives) else alternatives
    for cells in alts:
        yield np.asarray(cells, dtype=np.int64)


def _solve(problem: Problem, route: np.ndarray, deadline: float | None, queue: Any = None,
           name: str = "", folder: Path | None = None, resume: bool = False,
           every: float = 30.0, local: Callable[[str, Progress], None] | None = None,
           alternatives: Any = (), max_memory: int | None = None,
           ) -> tuple[RouteResult, Certificate | None, bool]:
    """Solve (or resume) one route and certify it; returns (result, certificate, resumed).

    When the route fails, its alternatives are tried in order (plan revision)
    while :func:`_worth_trying`; the result records which one succeeded.
    """
    with _counted():
        return _solve_counted(problem, route, deadline, queue, name, folder, resume, every, local,
                              alternatives, max_memory)


def _solve_counted(problem: Problem, route: np.ndarray, deadline: float | None, queue: Any,
                   name: str, folder: Path | None, resume: bool, every: float,
                   local: Callable[[str, Progress], None] | None, alternatives: Any,
                   max_memory: int | None) -> tuple[RouteResult, Certificate | None, bool]:
    """The body of :func:`_solve`, with its route counted in :data:`_RUNNING`."""
    store = RouteCheckpoints(folder, problem) if folder is not None else None
    cands: Iterable[np.ndarray] = _candidates(route, alternatives, name)
    state, start = None, 0
    if store is not None and resume:  # find the route of the checkpoint (the alternatives too)
        cands = list(cands)
        for start, cells in enumerate(cands):  # noqa: B007
            state = store.load_partial(name, cells)
            if state is not None:
                break
        else:
            start = 0
    resumed = False
    sink = _Sink(_WORKER_QUEUE if queue == _POOL_QUEUE else queue, name, local)
    first = res = None
    tried = 0
    for alt, cells in enumerate(cands):
        if alt < start or (res is not None and not _worth_trying(res, cells)):
            continue
        res = refine_route(_layer3(problem), cells, deadline=deadline, max_memory=max_memory,
                           progress=sink, resume=state,
                           checkpoint=(lambda st: store.save_partial(name, st)) if store else None,
                           checkpoint_every=every)
        resumed, state, tried = resumed or state is not None, None, tried + 1
        res = dataclasses.replace(res, alternative=alt)
        first = first or res
        if res.success or res.status in ("time_limit", "max_memory"):
            break
    assert res is not None and first is not None
    if not res.success:
        res = dataclasses.replace(first, message=first.message if tried == 1 else
                                  f"{first.message}; {tried - 1} alternative routes "
                                  f"failed too")
    release_memory()  # the refiner's pages: the certificate and the checkpoint reuse them
    cert = certify(problem, res.route, res.steps) if res.success else None
    if store is not None:
        store.save_done(name, res, cert)
    return res, cert, resumed


class _Sink:
    """The progress callback of a route in a worker: to the parent's queue (the local
    pool's, given to each worker at its start, or a multiprocessing Manager queue,
    which pickles to any worker of an executor that can reach the parent) and/or a
    local callable. A queue that fails is dropped: progress never fails a route."""

    def __init__(self, queue: Any, name: str, local: Callable[[str, Progress], None] | None
                 ) -> None:
        self.queue, self.name, self.local = queue, name, local

    def __call__(self, p: Progress) -> None:
        share_cores()
        if self.queue is not None:
            try:
                self.queue.put((self.name, p))
            except Exception:  # noqa: BLE001  # the parent's queue is unreachable from here
                self.queue = None
        if self.local is not None:
            self.local(self.name, p)


def die_with_parent(parent: int) -> None:
    """Initializer of worker processes: die as soon as the process ``parent`` does.

    ``PR_SET_PDEATHSIG`` (Linux) has the kernel send SIGKILL when the parent
    dies, and a watchdog thread exits when ``os.getppid()`` changes (other
    systems, and a parent that died before the call). SIGINT is ignored: the
    parent stops its workers itself, so a Ctrl-C gives one clean message. SIGTERM
    kills, whatever a forked worker inherited.
    """
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover  # not Linux
        pass
    if os.getppid() != parent:
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.25)
        os._exit(1)

    threading.Thread(target=watch, name="hierlt-parent-watchdog", daemon=True).start()


#: The ``queue`` argument of :func:`_solve` in the local pool: the progress queue that
#: the worker got at its start (a queue of the pool cannot be pickled with each task)
_POOL_QUEUE = "hierlt:pool-queue"
_WORKER_QUEUE: Any = None
#: In a worker of the local pool: the pool's count of routes being solved (shared memory),
#: and the cores this process may run on
_RUNNING: Any = None
_CORES = 1


def share_cores() -> int:
    """In a worker of the local pool, set this thread's numba threads to its share of the
    cores, ``cores // routes being solved`` (at least 1): a route left alone at the end
    of a pool takes the idle cores' kernel threads. Returns the count set (0: not in such
    a worker). The results do not depend on it (:func:`hierlt.dynamics.codegen.in_blocks`)."""
    if _RUNNING is None:
        return 0
    import numba

    count = max(1, _CORES // max(1, _RUNNING.value))
    if count != numba.get_num_threads():
        numba.set_num_threads(count)
    return count


@contextlib.contextmanager
def _counted() -> Iterator[None]:
    """Count this worker's route in :data:`_RUNNING` while it is solved."""
    if _RUNNING is None:
        yield
        return
    with _RUNNING.get_lock():
        _RUNNING.value += 1
    try:
        yield
    finally:
        with _RUNNING.get_lock():
            _RUNNING.value -= 1


def _init_worker(parent: int, queue: Any = None, running: Any = None) -> None:
    """Initializer of the pool's workers: :func:`die_with_parent`, the pool's progress
    ``queue`` (see :data:`_POOL_QUEUE`), its count of routes being solved (``running``,
    for :func:`share_cores`), and one numba thread per worker until then (the pool's
    processes already share the cores)."""
    global _WORKER_QUEUE, _RUNNING, _CORES
    die_with_parent(parent)
    _WORKER_QUEUE, _RUNNING = queue, running
    try:
        import numba
    except ImportError:  # pragma: no cover  # numba is a dependency
        return
    mine = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else range(os.cpu_count() or 1)
    _CORES = min(numba.config.NUMBA_NUM_THREADS, len(mine))  # type: ignore[attr-defined]
    numba.set_num_threads(1)


def start_method() -> str:
    """How the local pool starts its workers: ``fork`` on Linux from a process with no
    other Python thread, else ``spawn``.

    A forked worker starts with the parent's imports and loaded kernels (the office with
    ``--jobs 2``: 1.1 s less in all, out of 5.5) and needs no ``__main__`` guard. Forking
    a process with other threads can copy a lock that one of them holds (a rich display
    writing to stderr, a thread pool) into a child that then waits for it forever, so
    such a process, and any other system, spawns: each worker imports hierlt again.
    """
    import sys
    import threading

    return "fork" if sys.platform == "linux" and threading.active_count() == 1 else "spawn"


def _starting_worker() -> bool:
    """True while this process is a spawned child re-importing the main module."""
    import multiprocessing as mp

    return bool(getattr(mp.current_process(), "_inheriting", False))


_UNGUARDED = ("a worker process died before it could run: a script that calls hierlt with "
              "jobs > 1 must do so under `if __name__ == \"__main__\":` (the spawn start "
              "method re-imports the script in every worker), or pass jobs=1")


_DIED = ("a worker process died: killed by a signal, or by the kernel when the machine ran "
         "out of memory")


@contextlib.contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt, like SIGINT, while the pool runs (main thread,
    default handler only: an application's own handler is left alone)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        yield
        return

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _kill_workers(pool: Any, manager: Any = None) -> None:
    """Kill the worker processes of a local pool (None: none) and the process of a
    ``manager`` now (no checkpoint is written after; a manager's own shutdown takes a
    second, and an interrupt must take effect within one)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    procs += [manager._process] if getattr(manager, "_process", None) is not None else []
    for proc in procs:
        proc.kill()
    for proc in procs:
        proc.join(1.0)
    # A worker killed while it sent its result leaves the pool's reader thread waiting
    # for the rest of the message (and shutdown() waiting for that thread) forever, as
    # this process holds the write end of the result pipe too. Closing it gives the
    # reader EOF; the pool then ends as broken. The futures must not be cancelled
    # by hand first: the broken pool sets an error on each, and a cancelled one raises.
    results = getattr(pool, "_result_queue", None)
    if results is not None:
        results._writer.close()


def _manager(parent: int) -> Any:
    """A started multiprocessing Manager (for the progress queue) that dies with us."""
    import multiprocessing as mp
    from multiprocessing.managers import SyncManager

    manager = SyncManager(ctx=mp.get_context("spawn"))
    manager.start(die_with_parent, (parent,))
    return manager


def _in_pool(todo: Mapping[str, Callable[[Any], tuple[Any, ...]]], jobs: int,
             executor: Executor | None, progress: Callable[[str, Progress], None] | None,
             finish: Callable[[str, Any], None], deadline: float | None,
             overrun: Callable[[str], Any]) -> None:
    """Run :func:`_solve` on every route of ``todo`` (name to its arguments, given the
    progress queue) in ``executor`` or a new pool (:func:`start_method`); ``finish(name,
    out)`` each result.

    Past ``deadline + GRACE`` the routes still running get ``overrun(name)`` and the
    pool's workers are killed. An interrupt (SIGINT, or SIGTERM) kills them at once.
    """
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    from ..dynamics.codegen import stop_threads
    from ..reach.kernel import warm

    own = executor is None
    if own:
        stop_threads()  # this process's idle kernel threads, so that the pool can fork
    ctx = mp.get_context(start_method())
    forked = ctx.get_start_method() == "fork"
    if own and forked:
        # numba's first load of a cached kernel (0.6 s: it imports its array support)
        # happens here, once, for every worker forked now and later, not in each of them
        # (one box: no kernel thread starts)
        warm()
    # Progress: a pipe that the local pool's workers get at their start (put() writes
    # each small message at once, so it is in the pipe before the route's result), or
    # a Manager queue for an executor's workers (a process of its own: 0.3 to 0.4 s to
    # start, which the local pool does not wait for).
    manager = queue = None
    if progress is not None and own:
        queue = ctx.SimpleQueue()
    elif progress is not None:
        manager = _manager(os.getpid())
        queue = manager.Queue()
    pool = executor or ProcessPoolExecutor(max_workers=min(jobs, len(todo)), mp_context=ctx,
                                           initializer=_init_worker,
                                           initargs=(os.getpid(), queue if own else None,
                                                     ctx.Value("i", 0) if own else None))
    task_queue = _POOL_QUEUE if own and queue is not None else queue
    clean = False

    def drain() -> None:
        while queue is not None and not queue.empty():
            progress(*queue.get())  # type: ignore[misc]

    try:
        with _sigterm_interrupts():
            futures = {pool.submit(_solve, *args(task_queue)): name
                       for name, args in todo.items()}
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                drain()
                for fut in finished:
                    try:
                        finish(futures[fut], fut.result())
                    except BrokenProcessPool:
                        raise HierltError(_DIED if forked else _UNGUARDED) from None
                if pending and deadline is not None and time.monotonic() > deadline + GRACE:
                    if own:
                        _kill_workers(pool)
                    for fut in pending:
                        if not own:
                            fut.cancel()
                        finish(futures[fut], overrun(futures[fut]))
                    pending = set()
            clean = True
    finally:
        if not clean:
            _kill_workers(pool if own else None, manager)
        if own:  # forked workers exit at once (0.02 s on the office): joined, so that no thread
            # of this pool is left to make the next one spawn; spawned ones take 0.5 s, which
            # the parent does not wait for (Python does, at exit)
            pool.shutdown(wait=forked, cancel_futures=True)
        if manager is not None:
            manager.shutdown()
        elif queue is not None:
            queue.close()


def _overrun(problem: Problem, name: str, route: np.ndarray, store: RouteCheckpoints | None
             ) -> tuple[RouteResult, None, bool]:
    """The result of a route whose worker was stopped past the deadline: its last
    partial checkpoint (or its initial partition), with status ``time_limit``."""
    state = store.load_partial(name, route) if store is not None else None
    res = refine_route(_layer3(problem), route, deadline=0.0, resume=state)
    return dataclasses.replace(res, status="time_limit",
                               message=f"ran out of time (its worker overran the deadline by "
                                       f"{GRACE:g} s and was stopped)"), None, state is not None


def _load_finished(routes: Mapping[str, np.ndarray], store: RouteCheckpoints | None,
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
    max_memory: int | None = None,
    progress: Callable[[str, Progress], None] | None = None,
    executor: Executor | None = None,
    checkpoint_dir: str | Path | None = None,
    resume: bool = False,
    checkpoint_every: float = 30.0,
    notify: Callable[[str], None] | None = None,
    alternatives: Mapping[str, Iterable[np.ndarray]] | Callable[[str], Iterable[np.ndarray]]
    | None = None,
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
        Seconds for the whole synthesis. It holds within a few seconds: the
        refinement checks it between chunks of work, and the parent stops a
        worker that overruns it by :data:`GRACE` seconds. The routes still
        running end with status ``time_limit``, their partial partitions kept.
    max_memory : int, optional
        Bytes for the whole synthesis (default :func:`hierlt.limits.default_max_memory`),
        shared evenly by the worker processes (each gets ``max_memory / workers`` of
        resident memory; with an ``executor``, each task gets all of it). A route
        that would exceed its share ends with status ``max_memory``.
    progress : callable, optional
        ``progress(name, Progress)`` after every refinement iteration, also from
        worker processes (through a pipe) and executors (through a multiprocessing
        Manager queue).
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
    alternatives : mapping of str to iterable of ndarray, or callable, optional
        Routes to try, in order, when a route fails (plan revision): per route
        name, or ``alternatives(name)`` (picklable), called only when the route
        fails. An alternative that cannot do better is skipped (see
        :func:`_worth_trying`).

    Returns
    -------
    SynthesisResult

    Raises
    ------
    HierltError
        When a worker process dies (for example a script without the
        ``if __name__ == "__main__":`` guard under the spawn start method,
        :func:`start_method`).
    """
    t0 = time.perf_counter()
    deadline = None if time_limit is None else time.monotonic() + time_limit
    jobs = jobs or os.cpu_count() or 1
    folder = Path(checkpoint_dir) if checkpoint_dir is not None else None
    store = RouteCheckpoints(folder, problem) if folder is not None else None
    alts = alternatives if alternatives is not None else {}
    results: dict[str, RouteResult] = {}
    certificates: dict[str, Certificate] = {}
    todo = _load_finished(routes, store if resume else None, results, certificates, notify)
    local = executor is None and (jobs == 1 or len(todo) <= 1)
    if not local and executor is None and _starting_worker():
        raise HierltError(_UNGUARDED)
    budget = default_max_memory() if max_memory is None else int(max_memory)
    share = budget if local or executor is not None else budget // min(jobs, len(todo))

    def finish(name: str, out: tuple[RouteResult, Certificate | None, bool]) -> None:
        results[name] = out[0]
        if out[1] is not None:
            certificates[name] = out[1]
        if out[2] and notify:
            notify(f"{name}: resumed from its checkpoint")
        if out[0].alternative and notify:
            notify(f"{name}: solved on alternative route {out[0].alternative} (plan revision)")

    def args(name: str, route: np.ndarray, queue: Any, local: Any = None) -> tuple[Any, ...]:
        route_alts = alts if callable(alts) else alts.get(name, ())
        return (problem, route, deadline, queue, name, folder, resume, checkpoint_every, local,
                route_alts, share)

    if local:
        for name, route in todo.items():
            finish(name, _solve(*args(name, route, None, progress)))
    elif todo:
        # The order of the smallest makespan if a route's time is its length (a long
        # route started last would run alone at the end); results keep that of ``routes``.
        order = schedule.order({name: len(todo[name]) for name in todo},
                               jobs if executor is None else len(todo))
        _in_pool({name: functools.partial(args, name, todo[name]) for name in order},
                 jobs, executor, progress, finish, deadline,
                 lambda name: _overrun(problem, name, todo[name], store))
    ordered = {name: results[name] for name in routes}
    return SynthesisResult(ordered, {n: certificates[n] for n in routes if n in certificates},
                           time.perf_counter() - t0)
