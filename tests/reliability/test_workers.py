"""The parent's side of the process pool (hierlt.synth.parallel): it kills the workers
that overrun ``time_limit`` by ``GRACE`` seconds, and its workers use one numba thread.

The workers run a stand-in for the per-route task (``_solve``, replaced in the parent
by a function of this module, which the spawned workers import by name): one that
hangs far past the deadline, one that reports the worker's numba threads.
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


def _threads(*args: object) -> None:
    """Report the worker's numba threads (as an error, the cheapest way back)."""
    import numba

    raise RuntimeError(f"numba threads: {numba.get_num_threads()}")


def _spawned_workers() -> list[int]:
    """Live child processes of this one that run a multiprocessing spawn worker."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
        except OSError:
            continue
        if int(stat[1]) == os.getpid() and stat[0] not in "ZX" and b"spawn_main" in cmdline:
            found.append(int(entry))
    return found


@pytest.fixture(scope="module")
def toy(toy2d_path: Path):
    from hierlt.pipeline import plan, route
    from hierlt.problem import load_problem

    problem = load_problem(toy2d_path)
    routes = route(problem, plan(problem)).routes
    assert len(routes) >= 2
    return problem, routes


@pytest.mark.timeout(120)
def test_the_parent_kills_workers_that_overrun_the_time_limit(toy, monkeypatch,
                                                              tmp_path: Path) -> None:
    """Every route hangs: the run ends GRACE seconds after its 2 s limit (not HANG), each
    route with status time_limit and its initial partition, and no worker lives on."""
    problem, routes = toy
    monkeypatch.setattr(parallel, "_solve", _hang)
    assert not _spawned_workers()
    t0 = time.monotonic()
    res = parallel.synthesize_routes(problem, routes, jobs=2, time_limit=2.0,
                                     checkpoint_dir=tmp_path / "ckpt")
    wall = time.monotonic() - t0
    assert wall < 2.0 + parallel.GRACE + 3.0, wall
    assert not _spawned_workers()
    assert set(res.routes) == set(routes)
    for r in res.routes.values():
        assert r.status == "time_limit" and not r.success
        assert "its worker overran the deadline" in r.message
        assert r.symbols > 0                        # the partition it had (the initial one)


@pytest.mark.timeout(120)
def test_pool_workers_use_one_numba_thread(toy, monkeypatch) -> None:
    """Each of ``--jobs N`` workers runs numba kernels on one thread, not on every core."""
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread here anyway")
    problem, routes = toy
    monkeypatch.setattr(parallel, "_solve", _threads)
    with pytest.raises(RuntimeError, match=r"^numba threads: 1$"):
        parallel.synthesize_routes(problem, routes, jobs=2)
    assert not _spawned_workers()
