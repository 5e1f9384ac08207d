"""The budgets of Algorithm 1 on one route: iterations, memory, and the chunking that
lets the deadline and the memory budget be checked inside an iteration."""

from __future__ import annotations

import os
from typing import Any

from .partition import StepPartition

__all__ = ["iteration_budget", "pending_bytes", "rss_bytes", "symbol_bytes"]

#: Boxes per reach call and points per flow call: the deadline and the memory
#: budget are checked between two such chunks.
_CHUNK = 16384
_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


_STATM: tuple[int, int] | None = None  # (pid, fd of its /proc/self/statm)


def rss_bytes() -> int:
    """Resident memory of this process (``/proc/self/statm``; 0 where unavailable).

    The file stays open, and is read again from its start each call (4 µs against 26 µs
    for opening it each time); a forked child opens its own.
    """
    global _STATM
    try:
        if _STATM is None or _STATM[0] != os.getpid():
            _STATM = (os.getpid(), os.open("/proc/self/statm", os.O_RDONLY | os.O_CLOEXEC))
        return int(os.pread(_STATM[1], 128, 0).split()[1]) * _PAGE
    except (OSError, IndexError, ValueError, AttributeError):
        return 0


def symbol_bytes(n: int) -> int:
    """Bytes of one symbol of an n-dimensional partition (level, index, lower, upper: n
    each; depth, valid, control)."""
    return 32 * n + 17


def pending_bytes(n: int, M: int) -> int:
    """Bytes of the reach cache of one pending symbol with M inputs, before any box is
    computed (slot: M int32; have, ok: M flags; ids, seen, live). A computed box adds
    ``16 * n`` to the pool (:class:`~hierlt.synth.partition.PendingCache`)."""
    return 6 * M + 17


class _Stop(Exception):
    """A budget ran out inside an iteration: ``args`` are the status and the message."""


def _nbytes(step: StepPartition) -> int:
    """Bytes of a step's partition arrays and reach cache."""
    c = step.cache
    return sum(a.nbytes for a in (step.level, step.index, step.lower, step.upper, step.depth,
                                  step.valid, step.control, c.ids, c.slot, c.have, c.ok,
                                  c.seen, c.live, c.lo, c.hi))


def iteration_budget(config: Any, steps: int) -> int:
    """The refinement budget of a route of ``steps`` steps: ``synthesis.max_iterations``,
    or by default ``synthesis.max_iterations_per_step * steps`` (at least that per step)."""
    if config.max_iterations is not None:
        return int(config.max_iterations)
    return int(config.max_iterations_per_step) * max(int(steps), 1)
