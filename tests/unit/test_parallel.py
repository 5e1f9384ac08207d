"""All routes in parallel (hierlt.synth.parallel): plan revision that skips what cannot
do better and computes alternatives lazily, the pool's start method (a clear error for
a script without the ``__main__`` guard when it spawns), and progress through a
dask.distributed executor."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import helpers
import numpy as np
import pytest

from hierlt.synth.parallel import _worth_trying
from hierlt.synth.refine import RouteResult

CORRIDOR = helpers.corridor_text(5)


@pytest.fixture
def corridor(tmp_path: Path):
    path = tmp_path / "corridor.yaml"
    path.write_text(CORRIDOR)
    return (path, *helpers.plan_and_routes(path))


def _failed(status: str, cells: int) -> RouteResult:
    return RouteResult(np.zeros((cells, 1), dtype=np.int64), [], False, status, "", 0, 0, 0.0)


@pytest.mark.parametrize("status, length, tried", [
    ("max_depth", 5, True),          # a geometric failure: any alternative may do better
    ("max_iterations", 5, False),    # the same budget on as many steps
    ("max_symbols", 5, False),
    ("max_iterations", 4, True),     # a shorter route
    ("max_iterations", 7, True),     # a longer one (its per-step budget is larger)
    ("time_limit", 4, False),        # the deadline and the memory are shared
    ("max_memory", 7, False),
])
def test_plan_revision_skips_alternatives_that_cannot_do_better(status, length, tried):
    assert _worth_trying(_failed(status, 5), np.zeros((length, 1))) is tried


def test_alternatives_are_computed_only_when_a_route_fails(corridor):
    from hierlt.synth import synthesize_routes

    _, problem, routes = corridor
    asked: list[str] = []

    def alternatives(name: str):
        asked.append(name)
        return iter(())

    res = synthesize_routes(problem, routes.routes, jobs=1, alternatives=alternatives)
    assert res.success and asked == []
    tight = problem.with_changes("synthesis", max_iterations=1)
    res = synthesize_routes(tight, routes.routes, jobs=1, alternatives=alternatives)
    assert not res.success and sorted(asked) == sorted(routes.routes)


def test_the_pool_starts_the_longest_route_first(monkeypatch, toy2d_path: Path):
    """Routes go to the pool longest first (a long route started last runs alone at the
    end), and the results keep the order of the routes."""
    import hierlt.synth.parallel as parallel

    sent: list[str] = []

    def fake_pool(todo, jobs, executor, progress, finish, deadline, overrun):
        sent.extend(todo)
        for name in todo:
            finish(name, (_failed("max_iterations", 1), None, False))

    monkeypatch.setattr(parallel, "_in_pool", fake_pool)
    monkeypatch.setattr(parallel, "_starting_worker", lambda: False)
    routes = {"a": np.zeros((3, 1)), "b": np.zeros((7, 1)), "c": np.zeros((5, 1)),
              "d": np.zeros((7, 1))}
    res = parallel.synthesize_routes(helpers.cached_problem(toy2d_path), routes, jobs=2)
    assert sent == ["b", "d", "c", "a"]             # by length, ties in the routes' order
    assert list(res.routes) == ["a", "b", "c", "d"]


@pytest.mark.timeout(120)
def test_progress_reaches_the_caller_from_the_local_pool_through_a_pipe(corridor, monkeypatch):
    """With jobs=2, every route's reports reach ``progress``, its last iteration among
    them before its result, through the pipe the workers get at their start: no Manager
    process (which takes 0.3 to 0.4 s to start) is started for a local pool."""
    import hierlt.synth.parallel as parallel

    def no_manager(parent: int):
        raise AssertionError("a Manager was started for the local pool")

    monkeypatch.setattr(parallel, "_manager", no_manager)
    _, problem, routes = corridor
    assert len(routes.routes) >= 2
    last: dict[str, int] = {}
    res = parallel.synthesize_routes(
        problem, routes.routes, jobs=2,
        progress=lambda name, p: last.__setitem__(name, max(last.get(name, 0), p.iteration)))
    assert res.success
    assert last == {name: r.iterations for name, r in res.routes.items()}


UNGUARDED = """\
import threading
import hierlt
from hierlt.pipeline import plan, route

if THREAD:  # another thread alive: the pool spawns its workers
    threading.Thread(target=threading.Event().wait, daemon=True).start()
problem = hierlt.load_problem(PATH)
routes = route(problem, plan(problem))
hierlt.synthesize(problem, routes, jobs=2)
print("done")
"""


def _unguarded(path: Path, tmp_path: Path, thread: bool) -> subprocess.CompletedProcess[str]:
    script = tmp_path / "unguarded.py"
    script.write_text(UNGUARDED.replace("PATH", repr(str(path))).replace("THREAD", str(thread)))
    return subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=110, cwd=tmp_path)


@pytest.mark.slow  # 20 s: every worker re-imports hierlt
@pytest.mark.timeout(120)
def test_a_script_without_the_main_guard_gets_a_clear_error(corridor, tmp_path: Path):
    """Issue 10: under the spawn start method every worker re-imports the script, which
    calls synthesize again: a HierltError that names the guard, not BrokenProcessPool."""
    proc = _unguarded(corridor[0], tmp_path, thread=True)
    assert proc.returncode != 0 and "done" not in proc.stdout
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("hierlt.errors.HierltError") and 'if __name__ == "__main__":' in last
    assert "BrokenProcessPool" not in last


@pytest.mark.skipif(sys.platform != "linux", reason="the pool forks on Linux only")
@pytest.mark.timeout(120)
def test_a_single_threaded_script_needs_no_main_guard_on_linux(corridor, tmp_path: Path):
    """The pool forks its workers there, so they do not import the script again."""
    proc = _unguarded(corridor[0], tmp_path, thread=False)
    assert proc.returncode == 0 and proc.stdout.strip() == "done", proc.stderr


def test_the_pool_spawns_when_another_thread_runs():
    """Forking a multi-threaded process could copy a lock that another thread holds (a
    new process here: a test before this one may have left a thread in this one)."""
    import threading

    from hierlt.synth import start_method

    alone = subprocess.run([sys.executable, "-c", "from hierlt.synth import start_method; "
                            "print(start_method())"], capture_output=True, text=True, timeout=60)
    assert alone.stdout.strip() == ("fork" if sys.platform == "linux" else "spawn"), alone.stderr
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        assert start_method() == "spawn"
    finally:
        stop.set()
        other.join()


@pytest.mark.timeout(180)
@pytest.mark.parametrize("processes", [
    False,                                                 # a thread worker: 2 to 3 s
    pytest.param(True, marks=pytest.mark.slow),            # a worker process: 7 to 9 s
])
def test_progress_and_results_through_a_dask_local_cluster(corridor, processes):
    """The routes run on a real distributed.LocalCluster; progress reaches the caller
    through the Manager queue (in make test with a thread worker, in make test-slow
    with a worker process too)."""
    distributed = pytest.importorskip("distributed")
    from hierlt.synth import synthesize_routes

    _, problem, routes = corridor
    seen: list[str] = []
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=processes,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        res = synthesize_routes(problem, routes.routes, executor=client.get_executor(),
                                progress=lambda name, p: seen.append(name))
    assert res.success and set(res.certificates) == set(routes.routes)
    assert set(seen) == set(routes.routes)


@pytest.mark.slow  # 20 to 30 s: a cluster and a CLI process
@pytest.mark.timeout(240)
def test_cli_scheduler_runs_on_a_dask_cluster(corridor, tmp_path: Path):
    """``hierltl synthesize --scheduler ADDRESS`` on a real LocalCluster."""
    import json

    distributed = pytest.importorskip("distributed")
    path, _, routes = corridor
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        proc = subprocess.run(
            [sys.executable, "-c", "from hierltl_cli.main import main; main()", "synthesize",
             str(path), "--scheduler", cluster.scheduler_address, "--json", "-o",
             str(tmp_path / "run")], capture_output=True, text=True, timeout=200)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["success"] and set(out["routes"]) == set(routes.routes)


def _shares() -> tuple[int, int, int, int]:
    """In a pool worker: the numba threads of one route alone, of one among two, after
    the other ended, and what a progress report sets while two run."""
    import numba

    from hierlt.synth import parallel

    with parallel._counted():
        alone = parallel.share_cores()
        with parallel._counted():
            two = parallel.share_cores()
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
            parallel._Sink(None, "r", None)(None)  # type: ignore[arg-type]
            reported = numba.get_num_threads()
        after = parallel.share_cores()
    return alone, two, after, reported


@pytest.mark.timeout(60)
def test_a_route_left_alone_in_the_pool_takes_the_idle_cores():
    """In a real worker (spawned: forking a test worker, which has other threads, could
    hang; a forked worker inherits the count all the same)."""
    import multiprocessing as mp
    import os
    from concurrent.futures import ProcessPoolExecutor

    import numba

    from hierlt.synth import parallel

    cores = min(numba.config.NUMBA_NUM_THREADS, len(os.sched_getaffinity(0)))
    assert parallel.share_cores() == 0  # not in a worker: untouched
    ctx = mp.get_context("spawn")
    running = ctx.Value("i", 0)
    with ProcessPoolExecutor(1, mp_context=ctx, initializer=parallel._init_worker,
                             initargs=(os.getpid(), None, running)) as pool:
        alone, two, after, reported = pool.submit(_shares).result()
    assert (alone, two, after, reported) == (cores, max(1, cores // 2), cores, max(1, cores // 2))
    assert running.value == 0


def test_a_worker_releases_the_refiners_memory_before_the_certificate(monkeypatch, corridor):
    """The refinement frees its caches when it returns; _solve gives the pages back
    (release_memory) before the certificate and the checkpoint allocate theirs."""
    from hierlt.synth import parallel

    path, problem, routes = corridor
    calls = []
    monkeypatch.setattr(parallel, "release_memory", lambda: calls.append("release"))
    certify = parallel.certify
    monkeypatch.setattr(parallel, "certify",
                        lambda *a, **k: calls.append("certify") or certify(*a, **k))
    cells = next(iter(routes.routes.values()))
    res, cert, _ = parallel._solve(problem, cells, None)
    assert res.success and cert is not None and cert.ok
    assert calls == ["release", "certify"]


@pytest.mark.timeout(60)
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc_trim")
def test_release_memory_gives_freed_heap_pages_back():
    """200 MB of small objects freed stay in the C heap (RSS barely falls); after
    release_memory, most of them are gone from the RSS. In a fresh process, under a cap."""
    code = """
import resource
resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))
from hierlt.limits import release_memory
def rss():
    return int([l for l in open("/proc/self/status") if l.startswith("VmRSS")][0].split()[1]) >> 10
base = rss()
junk = [bytes(1000) + bytes([i % 256]) for i in range(200_000)]
keep = junk[-1]                       # the top of the heap stays in use
full = rss()
del junk
freed = rss()
ok = release_memory()
print(base, full, freed, rss(), ok)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=50, check=True).stdout.split()
    base, full, freed, released = map(int, out[:4])
    if out[4] != "True":
        pytest.skip("no malloc_trim in this C library")
    assert full - base > 150 and freed - base > 150, out      # freed, still resident
    assert released - base < 50, out


def test_release_memory_without_malloc_trim(monkeypatch):
    """Another C library (musl, macOS): nothing to call, nothing fails."""
    from hierlt import limits

    monkeypatch.setattr(limits, "_malloc_trim", lambda: None)
    assert limits.release_memory() is False
