"""Synthesis budgets that hold: the time limit inside an iteration and in workers,
the memory budget (peak RSS), and an iteration budget that scales with the route.

Each test asserts the wall time or the peak memory it promises. The problems are
written by the tests: ``SLOW`` has a first iteration of more than 10 s (300,000
symbols per step, 14 inputs), ``HOPELESS`` a disturbance too large to ever solve.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import helpers
import numpy as np
import pytest

SLOW = helpers.corridor_text(4, name="slow", state="  z: {range: [0, 1]}\n", dynamics="  z: 0\n",
                              synthesis=("valid_set: full", "routes_per_pair: 1",
                                         "initial_split: {z: SPLIT}"))

HOPELESS = """\
name: hopeless
state:
  x: {range: [0, 6]}
  y: {range: [0, 4]}
input:
  u1: [-1, -0.5, 0, 0.5, 1]
  u2: [-1, -0.5, 0, 0.5, 1]
disturbance:
  d1: [-5, 5]
  d2: [-5, 5]
dynamics:
  x: u1 + 0.1*sin(y) + d1
  y: u2 + d2
tau: 1.2
workspace:
  dims: [x, y]
  cells: [6, 4]
  regions: {p1: [0, 0], p2: [5, 3]}
spec:
  formula: "G F p2 & G F p1"
  start: p1
synthesis:
  valid_set: full
  max_iterations: 1000000
  max_depth: 30
  routes_per_pair: 1
"""


CLI = [sys.executable, "-c", "from hierltl_cli.main import main; main()"]
#: The CLI, writing its peak RSS (KiB, :data:`helpers.PEAK_KIB`) at exit to the file
#: $HIERLTL_TEST_PEAK.
PEAK_CLI = [sys.executable, "-c", (
    "import atexit, os\n"
    "def peak():\n"
    "    with open(os.environ['HIERLTL_TEST_PEAK'], 'w') as o:\n"
    f"        o.write(str({helpers.PEAK_KIB}))\n"
    "atexit.register(peak)\n" + CLI[2])]


def _problem(tmp_path: Path, text: str, name: str = "problem.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.timeout(120)
@pytest.mark.parametrize("jobs", [1, 2])
def test_time_limit_holds_inside_an_iteration(tmp_path: Path, jobs: int) -> None:
    """Its first iteration alone takes seconds (the valid set of 200,000 symbols with 7
    candidate inputs takes 2.2 to 2.8 s on 22 December, then it splits them into
    800,000); a 1 s limit stops it inside that batch, in-process and in worker processes
    (the parent stops a worker that overruns the limit by GRACE seconds). Under a 2 s
    limit, a fast run finished the batch in time and reached the split."""
    import hierlt
    from hierlt.synth.parallel import GRACE

    problem, routes = helpers.plan_and_routes(_problem(tmp_path, SLOW.replace("SPLIT", "200000")))
    assert len(routes.routes) == 2
    t0 = time.monotonic()
    res = hierlt.synthesize(problem, routes, jobs=jobs, time_limit=1.0)
    wall = time.monotonic() - t0
    assert wall < 1.0 + (3.0 if jobs == 1 else GRACE + 3.0), wall
    for r in res.routes.values():
        assert r.status == "time_limit" and not r.success
        assert r.iterations == 0                    # stopped inside the first iteration
        assert r.symbols == 3 * 200000              # the partial partition is kept
        assert r.reach_pairs < 3 * 200000 * 7       # ... and inside its first batch


def _run_capped(args: list[str], cwd: Path, cap: int) -> tuple[int, str, str, int]:
    """Run the CLI with ``args`` under RLIMIT_AS = cap; (exit code, stdout, stderr, peak RSS
    bytes)."""
    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))

    out, err, peak = cwd / "stdout", cwd / "stderr", cwd / "peak"
    with out.open("wb") as fo, err.open("wb") as fe:
        proc = subprocess.run([*PEAK_CLI, *args], cwd=cwd, stdout=fo, stderr=fe,
                              preexec_fn=limit, env={**os.environ, "HIERLTL_TEST_PEAK": str(peak)},
                              timeout=170)
    return proc.returncode, out.read_text(), err.read_text(), int(peak.read_text()) * 1024


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_max_memory_stops_a_hopeless_route_under_its_budget(tmp_path: Path) -> None:
    """A 2D toy that can never be solved grows until the memory budget: 300M ends it
    with status max_memory (exit 1), its peak RSS under 1.5 x the budget. A hard
    RLIMIT_AS of 3 GiB makes a regression fail here rather than take the machine."""
    path = _problem(tmp_path, HOPELESS)
    code, out, err, peak = _run_capped(
        ["--max-memory", "300M", "synthesize", str(path), "--jobs", "1", "--json",
         "-o", str(tmp_path / "run")], tmp_path, 3 * 2**30)
    assert code == 1, err
    routes = json.loads(out)["routes"]
    assert {r["status"] for r in routes.values()} == {"max_memory"}, routes
    assert all(r["symbols"] > 1000 for r in routes.values())  # the partial partition is kept
    assert "max_memory" in err and "--max-memory" in err
    assert peak < 1.5 * 300 * 2**20, peak


def test_max_memory_from_the_library_is_checked_before_a_split(tmp_path: Path) -> None:
    """The split that would pass the budget is not made: the partition stays small."""
    from hierlt.synth import Layer3, refine_route
    from hierlt.synth.refine import pending_bytes, rss_bytes, symbol_bytes

    problem, routes = helpers.plan_and_routes(_problem(tmp_path, HOPELESS))
    l3 = Layer3(problem)
    route = next(iter(routes.routes.values()))
    extra = 20 * 2**20
    res = refine_route(l3, route, max_memory=rss_bytes() + extra)
    assert res.status == "max_memory" and "memory budget" in res.message
    per = symbol_bytes(2) + pending_bytes(2, 25)   # every symbol of a hopeless route is pending
    assert res.symbols * per <= extra, res.symbols * per / extra


def _corridor(tmp_path: Path, cells: int):
    from hierlt.problem import load_problem

    text = helpers.corridor_text(cells, synthesis=("valid_set: full", "routes_per_pair: 1"))
    return load_problem(_problem(tmp_path, text))


def test_iteration_budget_scales_with_the_route(tmp_path: Path) -> None:
    """30 steps needing 2 iterations each: the default (4 per step) solves them, a fixed
    budget of 40 does not."""
    from hierlt.synth import Layer3, iteration_budget, refine_route

    problem = _corridor(tmp_path, 31)
    assert problem.synthesis.max_iterations is None
    assert iteration_budget(problem.synthesis, 30) == 4 * 30
    l3 = Layer3(problem)
    route = np.arange(31)[:, None]
    res = refine_route(l3, route)
    assert res.success and res.iterations == 60
    assert refine_route(l3, route, max_iterations=40).status == "max_iterations"


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_300_cell_corridor_solves_with_the_default_budget(tmp_path: Path) -> None:
    """Issue 14: a 300-step route needing 600 iterations (the old default was 500)."""
    from hierlt.synth import Layer3, refine_route

    problem = _corridor(tmp_path, 301)
    res = refine_route(Layer3(problem), np.arange(301)[:, None])
    assert res.success and res.iterations > 500


def test_a_requested_interrupt_sticks(tmp_path: Path, monkeypatch) -> None:
    """A signal handler's KeyboardInterrupt may be swallowed inside h5py; the request made
    through hierlt.limits stops refinement at its next check all the same."""
    from hierlt import limits
    from hierlt.synth import Layer3, refine_route

    problem = _corridor(tmp_path, 31)
    monkeypatch.setitem(limits._interrupt, "requested", True)
    with pytest.raises(KeyboardInterrupt):
        refine_route(Layer3(problem), np.arange(31)[:, None])


def test_rss_bytes_follows_this_process_and_a_forked_child():
    """The kept-open /proc/self/statm is read afresh each call, and a forked child reads
    its own (after allocating 100 MB there, as a fresh open of the file says)."""
    import mmap
    import os

    import numpy as np

    from hierlt.synth.budget import rss_bytes

    def fresh() -> int:
        with open("/proc/self/statm", "rb") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

    def touched(size: int) -> np.ndarray:
        """``size`` bytes of new pages, written: mapped for this call, where heap memory
        that an earlier test freed (and that is still resident) could be reused."""
        block = np.frombuffer(mmap.mmap(-1, size), dtype=np.uint8)
        block[:] = 1
        return block

    before = rss_bytes()
    big = touched(50_000_000)
    assert rss_bytes() - before > 40_000_000
    assert abs(rss_bytes() - fresh()) < 8_000_000
    del big
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: its 100 MB show in what it reads, as in a fresh open
        os.close(r)
        start = rss_bytes()
        blob = touched(100_000_000)
        os.write(w, f"{rss_bytes() - start} {rss_bytes()} {fresh()} {blob.size}".encode())
        os._exit(0)
    os.close(w)
    grown, seen, own, _ = (int(v) for v in os.read(r, 128).decode().split())
    os.waitpid(pid, 0)
    assert grown > 80_000_000 and abs(seen - own) < 8_000_000, (grown, seen, own)
