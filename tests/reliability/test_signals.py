"""Interrupts and workers: ``hierltl synthesize --jobs 2`` on a problem with two long
routes (``HOPELESS``, under a 2G memory budget) ends, with every process it started,
within one second of SIGINT or SIGTERM (exit 130, its checkpoints kept), and its
workers die with it after kill -9.

The descendants are read from ``/proc`` while the run is alive (after kill -9 they
are re-parented, so they must be known before).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from test_budgets import HOPELESS  # the same directory (rootdir-relative imports)

CLI = [sys.executable, "-c", "from hierltl_cli.main import main; main()"]


def _children() -> dict[int, list[int]]:
    """Parent pid -> child pids, from /proc."""
    tree: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            tree.setdefault(ppid, []).append(int(entry))
    return tree


def _descendants(pid: int) -> set[int]:
    tree, out, todo = _children(), set(), [pid]
    while todo:
        for child in tree.get(todo.pop(), []):
            out.add(child)
            todo.append(child)
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


@dataclass
class Stopped:
    """How a run ended after a signal: its exit code, the seconds from the signal until
    the parent ended and until every process it started had ended, and its stderr."""

    code: int
    parent: float
    everything: float
    stderr: str
    survivors: list[int]
    late: list[str]


@pytest.fixture(scope="module")
def routed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with the problem, plan.h5 and route.h5 (each run copies them)."""
    from hierlt.pipeline import Run
    from hierlt.problem import load_problem

    folder = tmp_path_factory.mktemp("hopeless")
    (folder / "hopeless.yaml").write_text(HOPELESS)  # two routes that never end
    Run(load_problem(folder / "hopeless.yaml"), folder / "run").route()
    return folder


def _signalled(routed: Path, work: Path, sig: int) -> Stopped:
    """Start ``synthesize --jobs 2 --progress``, wait for its two workers (forked, so
    without multiprocessing's resource tracker) and a checkpoint, then send ``sig``."""
    out = shutil.copytree(routed / "run", work / "run")
    log = work / "stderr"
    with log.open("wb") as stderr:
        proc = subprocess.Popen([*CLI, "--max-memory", "2G", "synthesize",
                                 str(routed / "hopeless.yaml"), "--jobs", "2", "-o", str(out),
                                 "--checkpoint-every", "0.2", "--progress"],
                                stdout=subprocess.DEVNULL, stderr=stderr)
    try:
        kids: set[int] = set()
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            kids |= _descendants(proc.pid)
            if len(kids) >= 2 and list((out / ".synth-checkpoints").glob("*.partial.h5")):
                break
            assert proc.poll() is None, log.read_text()
            time.sleep(0.1)
        else:
            pytest.fail("the workers did not start in 90 s")
        kids |= _descendants(proc.pid)
        t_signal = time.time()
        t0 = time.monotonic()
        os.kill(proc.pid, sig)
        code = proc.wait(timeout=10)
        parent = time.monotonic() - t0
        while any(_alive(k) for k in kids) and time.monotonic() - t0 < 10:
            time.sleep(0.005)
        everything = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    late = [p.name for p in (out / ".synth-checkpoints").glob("*.h5")
            if p.stat().st_mtime > t_signal + 0.3]
    return Stopped(code, parent, everything, log.read_text(), [k for k in kids if _alive(k)],
                   late)


def _median_within_a_second(routed: Path, work: Path, signals: list[int]) -> None:
    """Send ``signals[k]`` to run ``k``: the median time from the signal until the parent
    and all its workers ended is at most 1 s (the runs stop once the median is known: the
    machine is loaded); every run exits 130 with one line, "interrupted", and keeps its
    checkpoints, all readable."""
    from hierlt import artifacts

    fast, slow = [], []
    for trial, sig in enumerate(signals):
        stopped = _signalled(routed, work / str(trial), sig)
        assert stopped.code == 130, stopped
        assert not stopped.survivors and not stopped.late, stopped
        lines = [x for x in stopped.stderr.splitlines() if "error" in x or "Trace" in x]
        assert stopped.stderr.splitlines()[-1] == "interrupted" and not lines, stopped.stderr
        for path in (work / str(trial) / "run" / ".synth-checkpoints").glob("*.h5"):
            artifacts.read(path, "checkpoint")
        (fast if stopped.everything <= 1.0 else slow).append(stopped.everything)
        if max(len(fast), len(slow)) > len(signals) // 2:
            break
    assert len(fast) > len(signals) // 2, \
        f"from the signal to the end of every process: {fast + slow} s"


@pytest.mark.slow  # 20 s: make test keeps tests/cli's SIGTERM test and tests/reliability/test_workers
@pytest.mark.timeout(300)
def test_an_interrupt_ends_every_process_within_a_second(routed: Path, tmp_path: Path) -> None:
    """SIGINT, SIGTERM, SIGINT: the median of the three runs (two when they agree)."""
    _median_within_a_second(routed, tmp_path, [signal.SIGINT, signal.SIGTERM, signal.SIGINT])


@pytest.mark.slow  # 5 runs, 10 to 30 s each on the loaded 2-core machine
@pytest.mark.timeout(600)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["sigint", "sigterm"])
def test_each_interrupt_ends_every_process_within_a_second(routed: Path, tmp_path: Path,
                                                           sig: int) -> None:
    """The median of 5 runs of one signal."""
    _median_within_a_second(routed, tmp_path, [sig] * 5)


@pytest.mark.slow  # 20 to 30 s on the loaded 2-core machine
@pytest.mark.timeout(120)
def test_workers_die_with_their_parent_after_kill_9(routed: Path, tmp_path: Path) -> None:
    stopped = _signalled(routed, tmp_path, signal.SIGKILL)
    assert stopped.code == -signal.SIGKILL
    assert not stopped.survivors, "children outlived the run"
    assert stopped.everything < 5.0, stopped
    assert not stopped.late, stopped.late
