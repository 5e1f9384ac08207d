"""Fixtures of the CLI tests."""

from __future__ import annotations

import os
import resource
from collections.abc import Iterator

import pytest

#: What an in-process hostile test may add to the test process's address space.
HEADROOM = 2 * 2**30


@pytest.fixture
def memory_cap() -> Iterator[None]:
    """Cap this process's address space at its current size plus :data:`HEADROOM`.

    A regression that allocates without bound then fails the test with a
    MemoryError instead of exhausting the machine. The cap is lifted afterwards.
    """
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    with open("/proc/self/statm") as f:
        size = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    cap = size + HEADROOM if hard == resource.RLIM_INFINITY else min(size + HEADROOM, hard)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
