"""Option values the CLI parses itself: number checks, sizes, boxes and input vectors.

Every check here fails with exit 2 and one line: the callbacks raise
``typer.BadParameter`` (a usage error), the parsers :class:`InputError`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from typing import Any

import typer

from hierlt.errors import InputError

__all__ = ["positive_finite", "parse_size", "size_option", "parse_values", "parse_box"]

_UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}
_SIZE = re.compile(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([KMGT]?)(?:i?B)?\s*", re.IGNORECASE)


def positive_finite(value: float | None) -> float | None:
    """Option callback: a finite number > 0 (or the option left out)."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise typer.BadParameter(f"must be a finite number > 0, got {value:g}")
    return value


def parse_size(text: str) -> int:
    """A memory size in bytes from ``"8G"``, ``"512M"``, ``"1.5GiB"`` or ``"1000000"``.

    The units are binary: K = 1024 bytes, M = 1024 K, G = 1024 M, T = 1024 G.

    >>> parse_size("8G"), parse_size("1.5k"), parse_size("4096")
    (8589934592, 1536, 4096)
    """
    m = _SIZE.fullmatch(text)
    size = float(m.group(1)) * _UNITS[m.group(2).upper()] if m else math.nan
    if not (math.isfinite(size) and size >= 1):
        raise ValueError(f"expected a size such as 8G, 512M or 1000000 (bytes), got {text!r}")
    return int(size)


def size_option(value: str | None) -> int | None:
    """Option callback for a size: bytes, or None when the option is left out."""
    if value is None:
        return None
    try:
        return parse_size(value)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None


def _number(text: str, what: str, key: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"{what}: {key}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise InputError(f"{what}: {key}: expected a finite number, got {text.strip()!r}")
    return value


def _pairs(text: str, names: tuple[str, ...], what: str, form: str,
           parse: Callable[[str, str], Any]) -> list[Any]:
    """``name=value`` parts of ``text``, one per name, in the order of ``names``."""
    vals: dict[str, Any] = {}
    for part in filter(None, (s.strip() for s in text.split(","))):
        key, sep, value = part.partition("=")
        key = key.strip()
        if not sep or key not in names:
            raise InputError(f"{what}: expected {form} with names {', '.join(names)}, got {part!r}")
        vals[key] = parse(key, value)
    missing = [n for n in names if n not in vals]
    if missing:
        raise InputError(f"{what}: missing {', '.join(missing)}")
    return [vals[n] for n in names]


def parse_values(text: str, names: tuple[str, ...], what: str) -> Any:
    """A vector from ``'v=0.5,omega=0.15'``: finite numbers, one per name; shape (len(names),)."""
    import numpy as np

    return np.array(_pairs(text, names, what, "name=value",
                           lambda key, value: _number(value, what, key)))


def parse_box(text: str, names: tuple[str, ...]) -> tuple[Any, Any]:
    """The corners ``(lo, hi)``, each of shape (len(names),), of ``'x=0:1,y=2:3'``.

    Every bound must be a finite number and ``lo <= hi``.
    """
    import numpy as np

    def bounds(key: str, rng: str) -> tuple[float, float]:
        a, colon, b = rng.partition(":")
        if not colon:
            raise InputError(f"--box: expected name=lo:hi with names {', '.join(names)}, "
                             f"got {key}={rng!r}")
        try:
            lo, hi = float(a), float(b)
        except ValueError:
            raise InputError(f"--box: {key}: {rng!r} is not lo:hi") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise InputError(f"--box: {key}: expected finite bounds, got {rng!r}")
        if lo > hi:
            raise InputError(f"--box: {key}: lo > hi")
        return lo, hi

    pairs = _pairs(text, names, "--box", "name=lo:hi", bounds)
    return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
