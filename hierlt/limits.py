"""Resource limits: the memory budget and its parsing.

The memory budget is ``--max-memory`` on the command line, else the
environment variable ``HIERLTL_MAX_MEMORY``, else :func:`default_max_memory`
(three quarters of the physical memory). Sizes are written like ``8G``,
``512M``, ``1.5GiB`` or a plain number of bytes.

Examples
--------
>>> parse_size("8G")
8589934592
>>> parse_size("512k")
524288
"""

from __future__ import annotations

import ctypes
import functools
import math
import os
import re
from collections.abc import Callable

from .errors import BudgetExceeded, InputError

__all__ = ["ENV_MAX_MEMORY", "parse_size", "format_size", "default_max_memory",
           "check_memory", "release_memory", "request_interrupt", "interrupt_requested"]

_interrupt = {"requested": False}


def request_interrupt() -> None:
    """Ask long loops of this process to stop with KeyboardInterrupt at their next check.

    A signal handler's own KeyboardInterrupt can be swallowed inside a C extension
    (h5py); the flag makes the request stick until a loop honours it.
    """
    _interrupt["requested"] = True


def interrupt_requested() -> bool:
    """Whether :func:`request_interrupt` was called in this process."""
    return _interrupt["requested"]

#: Environment variable that sets the memory budget.
ENV_MAX_MEMORY = "HIERLTL_MAX_MEMORY"

_UNITS = {"": 1, "b": 1, "k": 2**10, "m": 2**20, "g": 2**30, "t": 2**40}
_SIZE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*([kKmMgGtT]?)(?:i?[bB])?\s*$")


def parse_size(text: str) -> int:
    """Bytes in a size such as ``"8G"``, ``"512M"``, ``"1.5GiB"`` or ``"1000000"`` (powers of 1024).

    Raises
    ------
    InputError
        If the text is not a positive finite size.
    """
    match = _SIZE.match(str(text))
    if match is None:
        raise InputError(f"not a memory size: {text!r} (expected e.g. 8G, 512M or bytes)")
    value = float(match[1]) * _UNITS[match[2].lower()]
    if not math.isfinite(value) or value < 1 or value > 2**62:
        raise InputError(f"memory size out of range: {text!r}")
    return int(value)


def format_size(n: float) -> str:
    """A byte count for messages: ``"1.5 GiB"``."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError("unreachable")


def _physical_memory() -> int:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 8 * 2**30


def default_max_memory() -> int:
    """The memory budget in bytes: ``HIERLTL_MAX_MEMORY`` if set, else 3/4 of physical memory.

    Raises
    ------
    InputError
        If ``HIERLTL_MAX_MEMORY`` is not a size.
    """
    env = os.environ.get(ENV_MAX_MEMORY)
    if env:
        return parse_size(env)
    return _physical_memory() * 3 // 4


def check_memory(estimate: float, what: str, max_memory: int | None = None) -> None:
    """Raise :class:`BudgetExceeded` if ``estimate`` bytes would not fit the budget.

    Parameters
    ----------
    estimate : float
        Estimated bytes (may be huge or inf).
    what : str
        What needs them, for the message (e.g. ``"the 100000 x 100000 grid"``).
    max_memory : int, optional
        The budget; :func:`default_max_memory` if None.
    """
    limit = default_max_memory() if max_memory is None else max_memory
    if estimate > limit:
        raise BudgetExceeded(
            f"{what} needs about {format_size(estimate)}, over the memory budget of "
            f"{format_size(limit)} (raise it with --max-memory / {ENV_MAX_MEMORY})",
            budget="max_memory")


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    """glibc's ``malloc_trim`` among the symbols this process has loaded, or None (another
    C library)."""
    try:
        return ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError, TypeError):  # TypeError: Windows has no dlopen(NULL)
        return None


def release_memory() -> bool:
    """Give the heap memory that this process freed back to the system (glibc's
    ``malloc_trim``; elsewhere nothing); whether it could.

    The refinement of a route frees most of what it allocated when it returns, but the
    C heap keeps those pages: what the certificate and the checkpoint allocate next
    came on top of them (35 and 33 MB more peak RSS on the 0.2 m maze with
    ``lookahead: 3``). Returning them takes about 50 ms there and lets the later work
    reuse the same memory.
    """
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True
