"""Workers die with their parent: ``hierltl synthesize --jobs 2`` on a problem with two
long routes is killed (kill -9), terminated (SIGTERM) or interrupted (SIGINT)
mid-run (``HOPELESS``, under a 1G memory budget); every process it started is gone
within a few seconds, and no checkpoint is written after the signal.

The descendants are read from ``/proc`` while the run is alive (after kill -9 they
are re-parented, so they must be known before).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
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


@pytest.mark.slow  # 20 to 30 s each on the loaded 2-core machine
@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT],
                         ids=["kill-9", "sigterm", "sigint"])
def test_workers_die_with_their_parent(tmp_path: Path, sig: int) -> None:
    path = tmp_path / "hopeless.yaml"  # two routes that never end before the memory budget
    path.write_text(HOPELESS)
    out = tmp_path / "run"
    proc = subprocess.Popen([*CLI, "--max-memory", "1G", "synthesize", str(path), "--jobs", "2",
                             "-q", "-o", str(out), "--checkpoint-every", "0.5", "--progress"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        kids: set[int] = set()
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # two workers (and the progress manager) running
            kids |= _descendants(proc.pid)
            if len(kids) >= 3 and list((out / ".synth-checkpoints").glob("*.partial.h5")):
                break
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            time.sleep(0.2)
        else:
            pytest.fail("the workers did not start in 60 s")
        kids |= _descendants(proc.pid)
        t_signal = time.time()
        os.kill(proc.pid, sig)
        t0 = time.monotonic()
        code = proc.wait(timeout=10)
        parent_seconds = time.monotonic() - t0
        while any(_alive(k) for k in kids) and time.monotonic() - t0 < 10:
            time.sleep(0.1)
        gone = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not [k for k in kids if _alive(k)], "children outlived the run"
    assert gone < 5.0, gone
    if sig != signal.SIGKILL:
        # the interrupt takes effect at once; the rest is the interpreter's exit
        assert code == 130 and parent_seconds < 3.0, (code, parent_seconds)
    late = [p.name for p in (out / ".synth-checkpoints").glob("*.h5")
            if p.stat().st_mtime > t_signal + 0.3]
    assert not late, late
