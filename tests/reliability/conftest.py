"""Load a problem file under a memory cap: the ``load_capped`` fixture.

The cap is an address-space limit (``RLIMIT_AS``) of the test process: its current
size plus :data:`HEADROOM`, restored after the load, so a regression that allocates
fails the test with a ``MemoryError`` rather than taking the machine. Each test
also has a timeout (``pytest.mark.timeout``).
"""

from __future__ import annotations

import resource
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from hierlt.errors import HierltError
from hierlt.problem import load_problem

#: Address space a load may add to the test process.
HEADROOM = 1 * 2**30


@dataclass
class Outcome:
    """How a load ended: exit code (0 = loaded), the one-line message, the time."""

    exit: int
    message: str
    seconds: float
    budget: str | None = None
    obstacles: int = 0


def _address_space() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmSize in /proc/self/status")


def _load_capped(path: Path, **kwargs: object) -> Outcome:
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    cap = _address_space() + HEADROOM
    resource.setrlimit(resource.RLIMIT_AS, (cap if hard < 0 else min(cap, hard), hard))
    t0 = time.perf_counter()
    try:
        problem = load_problem(path, **kwargs)
        return Outcome(0, "", time.perf_counter() - t0,
                       obstacles=problem.workspace.obstacle_count)
    except HierltError as err:
        return Outcome(err.exit_code, str(err), time.perf_counter() - t0,
                       budget=getattr(err, "budget", None))
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


@pytest.fixture
def load_capped() -> Callable[..., Outcome]:
    """``load_capped(path, **load_problem_kwargs) -> Outcome`` under the memory cap."""
    return _load_capped
