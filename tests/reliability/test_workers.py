"""The parent's side of the process pool (hierlt.synth.parallel): it kills the workers
that overrun ``time_limit`` by ``GRACE`` seconds, and its workers use one numba thread,
whether they were forked or spawned (``start_method``).

The workers run a stand-in for the per-route task (``_solve``, replaced in the parent
by a function of this module, which spawned workers import by name): one that hangs
far past the deadline, one that reports the worker's numba threads.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from hierlt.synth import parallel

#: Seconds the hanging stand-in sleeps: far past the deadline and the grace.
HANG = 20.0


def _hang(*args: object) -> None:
    """A route whose worker never checks the deadline (a stuck C call, say)."""
    time.sleep(HANG)


def _terminated(*args: object) -> None:
    """A worker that gets SIGTERM (from outside: a batch system stopping the job)."""
    import signal

    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(HANG)


def _half_sent(*args: object) -> None:
    """A worker killed while it sends its result: it writes the header and the first
    bytes of a 1 MB message on the pool's result pipe, then hangs."""
    import struct
    import sys

    frame = sys._getframe()
    while "result_queue" not in frame.f_locals:  # concurrent.futures' _process_worker
        frame = frame.f_back
    pipe = frame.f_locals["result_queue"]._writer
    os.write(pipe.fileno(), struct.pack("!i", 1 << 20) + b"x" * 64)
    time.sleep(HANG)


def _threads(*args: object) -> None:
    """Report the worker's numba threads (as an error, the cheapest way back)."""
    import numba

    raise RuntimeError(f"numba threads: {numba.get_num_threads()}")


def _pool_workers() -> list[int]:
    """Live child processes of this one, but multiprocessing's resource tracker (forked
    workers have this process's command line, spawned ones ``spawn_main``)."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
        except OSError:
            continue
        if int(stat[1]) == os.getpid() and stat[0] not in "ZX" and b"resource_tracker" not in cmdline:
            found.append(int(entry))
    return found


@pytest.fixture(params=["fork", "spawn"])
def start(request, monkeypatch) -> str:
    """Each test under both start methods of the pool."""
    monkeypatch.setattr(parallel, "start_method", lambda: request.param)
    return request.param


@pytest.fixture(scope="module")
def toy(toy2d_path: Path):
    from hierlt.pipeline import plan, route
    from hierlt.problem import load_problem

    problem = load_problem(toy2d_path)
    routes = route(problem, plan(problem)).routes
    assert len(routes) >= 2
    return problem, routes


@pytest.mark.timeout(120)
def test_the_parent_kills_workers_that_overrun_the_time_limit(toy, monkeypatch, start,
                                                              tmp_path: Path) -> None:
    """Every route hangs: the run ends GRACE seconds after its 2 s limit (not HANG), each
    route with status time_limit and its initial partition, and no worker lives on."""
    problem, routes = toy
    monkeypatch.setattr(parallel, "_solve", _hang)
    monkeypatch.setattr(parallel, "GRACE", 1.0)   # the default 3 s only makes the test wait
    assert not _pool_workers()
    t0 = time.monotonic()
    res = parallel.synthesize_routes(problem, routes, jobs=2, time_limit=2.0,
                                     checkpoint_dir=tmp_path / "ckpt")
    wall = time.monotonic() - t0
    assert wall < 2.0 + parallel.GRACE + 3.0, wall
    assert not _pool_workers()
    assert set(res.routes) == set(routes)
    for r in res.routes.values():
        assert r.status == "time_limit" and not r.success
        assert "its worker overran the deadline" in r.message
        assert r.symbols > 0                        # the partition it had (the initial one)


@pytest.mark.timeout(60)
@pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")
def test_a_worker_killed_while_it_sends_its_result_cannot_hang_the_pool(
        toy, monkeypatch, start, capfd) -> None:
    """The pool's reader waits for the rest of the half-sent message: the parent must
    still end GRACE seconds after the limit, silently (no thread traceback), with
    every route time_limit, the two that never reached a worker included."""
    problem, routes = toy
    first = next(iter(routes.values()))
    routes = {**routes, **{f"queued{k}": first for k in range(2)}}
    monkeypatch.setattr(parallel, "_solve", _half_sent)
    monkeypatch.setattr(parallel, "GRACE", 1.0)
    t0 = time.monotonic()
    res = parallel.synthesize_routes(problem, routes, jobs=2, time_limit=1.0)
    assert time.monotonic() - t0 < 1.0 + parallel.GRACE + 3.0
    assert not _pool_workers()
    assert {r.status for r in res.routes.values()} == {"time_limit"}
    err = capfd.readouterr().err
    assert "Traceback" not in err and "Exception" not in err, err


def test_solve_counts_its_route_while_it_runs(toy, monkeypatch) -> None:
    """What :func:`parallel.share_cores` divides the cores by: ``_solve`` counts its route
    in the pool's shared count while it runs (in this process: forking a test worker,
    which has other threads, could hang)."""
    import multiprocessing as mp

    problem, routes = toy
    running = mp.get_context("spawn").Value("i", 0)
    seen: list[int] = []

    def body(*args: object) -> None:
        seen.append(running.value)
        raise RuntimeError("stop")

    monkeypatch.setattr(parallel, "_RUNNING", running)
    monkeypatch.setattr(parallel, "_solve_counted", body)
    name, route = next(iter(routes.items()))
    with pytest.raises(RuntimeError, match="stop"):
        parallel._solve(problem, route, None, None, name)
    assert seen == [1] and running.value == 0


def test_the_local_pool_gives_its_workers_a_shared_count(toy, monkeypatch) -> None:
    """The count :func:`_solve` keeps reaches every worker through the initializer (and
    an executor's workers get none)."""
    problem, routes = toy
    given: list[tuple] = []

    class Recorded:
        def __init__(self, *args: object, initargs: tuple = (), **kwargs: object) -> None:
            given.append(initargs)
            raise RuntimeError("recorded")

    monkeypatch.setattr(parallel, "ProcessPoolExecutor", Recorded)
    with pytest.raises(RuntimeError, match="recorded"):
        parallel.synthesize_routes(problem, routes, jobs=2)
    running = given[0][2]
    assert running.value == 0 and hasattr(running, "get_lock")


@pytest.mark.timeout(120)
def test_pool_workers_use_one_numba_thread(toy, monkeypatch, start) -> None:
    """Each of ``--jobs N`` workers starts with one numba thread, not one per core (its
    route's progress reports then set its share, :func:`parallel.share_cores`)."""
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread here anyway")
    problem, routes = toy
    monkeypatch.setattr(parallel, "_solve", _threads)
    with pytest.raises(RuntimeError, match=r"^numba threads: 1$"):
        parallel.synthesize_routes(problem, routes, jobs=2)
    assert not _pool_workers()


@pytest.mark.timeout(120)
def test_only_a_parent_that_forks_loads_the_kernels_first(toy, monkeypatch, start) -> None:
    """Spawned workers import everything again: loading in the parent would be waste."""
    from hierlt.reach import kernel

    problem, routes = toy
    calls: list[int] = []
    monkeypatch.setattr(kernel, "warm", lambda: calls.append(1))
    monkeypatch.setattr(parallel, "_solve", _threads)
    with pytest.raises(RuntimeError, match="numba threads"):
        parallel.synthesize_routes(problem, routes, jobs=2)
    assert len(calls) == (start == "fork")
    if start == "fork":  # nor does one that hands the routes to an executor's workers
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as ex, \
                pytest.raises(RuntimeError, match="numba threads"):
            parallel.synthesize_routes(problem, routes, jobs=2, executor=ex)
        assert len(calls) == 1


@pytest.mark.timeout(60)
def test_a_worker_that_gets_sigterm_dies_and_the_parent_says_so(toy, monkeypatch, start) -> None:
    """Not the KeyboardInterrupt of the parent's SIGTERM handler, which a forked worker
    inherits: the worker dies, the parent raises an error that names the cause, and no
    worker lives on."""
    from hierlt.errors import HierltError

    problem, routes = toy
    monkeypatch.setattr(parallel, "_solve", _terminated)
    # (a spawned worker may also have died at its start: that error names the main guard)
    with pytest.raises(HierltError, match="killed by a signal" if start == "fork" else "died"):
        parallel.synthesize_routes(problem, routes, jobs=2)
    assert not _pool_workers()


@pytest.mark.timeout(60)
def test_the_pool_stops_the_idle_kernel_threads_before_it_starts(toy, monkeypatch) -> None:
    """A process that ran a large batch on the kernel threads can still fork its pool."""
    import threading

    import numba
    import numpy as np

    from hierlt.dynamics.codegen import in_blocks

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread here anyway")
    in_blocks(lambda a, b: b - a, 4, threads_from=2)
    assert any(t.name.startswith("hierlt-kernel") for t in threading.enumerate())
    seen: list[list[str]] = []

    def recorded() -> str:
        seen.append([t.name for t in threading.enumerate()])
        return "fork"

    problem, routes = toy
    monkeypatch.setattr(parallel, "start_method", recorded)
    monkeypatch.setattr(parallel, "_solve", _threads)
    with pytest.raises(RuntimeError, match=r"^numba threads: 1$"):
        parallel.synthesize_routes(problem, routes, jobs=2)
    assert seen and not any(name.startswith("hierlt-kernel") for name in seen[0]), seen
    assert np.sum(in_blocks(lambda a, b: b - a, 4, threads_from=2)) == 4  # they start again


@pytest.mark.timeout(120)
def test_a_forked_pool_leaves_no_thread_so_the_next_one_forks_too(toy, monkeypatch) -> None:
    """The pool's own threads (its manager, its queue's feeder) are joined when it ends:
    one left behind would make the next pool of this process spawn."""
    import threading

    problem, routes = toy
    monkeypatch.setattr(parallel, "start_method", lambda: "fork")
    for _ in range(2):
        before = {t.ident for t in threading.enumerate()}  # (the kernel threads are stopped)
        assert parallel.synthesize_routes(problem, routes, jobs=2).success
        assert {t.ident for t in threading.enumerate()} <= before


_FORKED_LOADS = """
import sys
from hierlt.pipeline import plan, route
from hierlt.problem import load_problem
from hierlt.synth import parallel

def loads(*args):  # what the worker's first kernel call would import (numba's array support)
    raise RuntimeError(f"loaded: {'numba.np.arraymath' in sys.modules}")

problem = load_problem(sys.argv[1])
assert "numba.np.arraymath" not in sys.modules
parallel.start_method = lambda: "fork"
parallel._solve = loads
try:
    parallel.synthesize_routes(problem, route(problem, plan(problem)).routes, jobs=2)
except RuntimeError as err:
    print(err)
"""


@pytest.mark.timeout(120)
def test_forked_workers_start_with_the_kernels_loaded(toy2d_path: Path) -> None:
    """The parent loads numba's kernel support once before it forks (0.6 s that each
    worker of each pool paid), in a fresh process, where nothing loaded it before."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _FORKED_LOADS, str(toy2d_path)],
                         capture_output=True, text=True, timeout=100)
    assert out.stdout.strip() == "loaded: True", (out.stdout, out.stderr[-2000:])
