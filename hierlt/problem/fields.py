"""Field access for the problem-file reader: the line of every field, and checked scalars.

Every check raises a :class:`~hierlt.errors.ProblemFileError` naming the file,
the line and the field.
"""

from __future__ import annotations

import difflib
import math
import sys
import unicodedata
from collections.abc import Mapping, Sequence
from typing import Any

import yaml

from ..errors import ProblemFileError
from .loader import Overlong, read_yaml

__all__ = ["Reader", "RENAMED", "MAX_MAGNITUDE", "MAX_INTEGER", "kind", "check_keys",
           "mapping", "number", "integer", "boolean", "choice", "interval", "name"]

#: Old file keys -> their new names (a one-line error says so).
RENAMED = {("synthesis", "route_alternatives"): "routes_per_pair"}
#: Largest magnitude of a number in the file (ranges, inputs, disturbances, tau, ...).
MAX_MAGNITUDE = 1e15
#: Largest integer option (an int64).
MAX_INTEGER = 2**63 - 1


class Reader:
    """Field access with errors that carry the file, the line and the field."""

    def __init__(self, text: str, file: str | None) -> None:
        self.file = file
        self.lines: dict[tuple[Any, ...], int] = {}
        #: path -> 1-based line of the first content line of a literal block scalar (``|``).
        self.blocks: dict[tuple[Any, ...], int] = {}
        self.data, node = read_yaml(text, file)
        if node is not None:
            self._index(node, ())

    def _index(self, node: yaml.Node, path: tuple[Any, ...]) -> None:
        self.lines[path] = node.start_mark.line + 1
        if isinstance(node, yaml.ScalarNode) and node.style == "|":
            self.blocks[path] = node.start_mark.line + 2
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key, _ in node.value:
                if not isinstance(key, yaml.ScalarNode) or key.value == "<<":
                    continue
                if key.value in seen:
                    # PyYAML keeps the last value silently; a repeated key is always a mistake.
                    self.lines[(*path, key.value)] = key.start_mark.line + 1
                    raise self.fail((*path, key.value), f"duplicate key '{key.value}' (first "
                                                        f"given at line {seen[key.value]})")
                seen[key.value] = key.start_mark.line + 1
            for key, value in node.value:
                self.lines[(*path, key.value)] = key.start_mark.line + 1
                self._index(value, (*path, key.value))
                self.lines[(*path, key.value)] = key.start_mark.line + 1
        elif isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                self._index(item, (*path, i))

    def line(self, path: tuple[Any, ...]) -> int | None:
        while path:
            if path in self.lines:
                return self.lines[path]
            path = path[:-1]
        return self.lines.get(())

    def block_line(self, path: tuple[Any, ...], k: int) -> int | None:
        """Line of the k-th (0-based) text line of a literal block scalar, else the field's line."""
        if path in self.blocks:
            return self.blocks[path] + k
        return self.line(path)

    def fail(self, path: tuple[Any, ...], message: str, *, line: int | None = None) -> ProblemFileError:
        name = ".".join(str(p) if not isinstance(p, int) else f"[{p}]" for p in path)
        return ProblemFileError(message, file=self.file, line=line or self.line(path),
                                field=name.replace(".[", "[") or None)


# ---------------------------------------------------------------------------
# Scalars
# ---------------------------------------------------------------------------

def kind(value: Any) -> str:
    if isinstance(value, Overlong):
        return "an integer"
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "a mapping", type(None): "empty"}.get(type(value),
                                                                        type(value).__name__)


def check_keys(r: Reader, path: tuple[Any, ...], value: Mapping[str, Any],
               allowed: Sequence[str]) -> None:
    for key in value:
        renamed = RENAMED.get((*path, key))  # type: ignore[arg-type]  # a path of any length
        if renamed is not None:
            raise r.fail((*path, key), f"'{key}' was renamed '{renamed}' (it "
                                       f"counts the primary route too)")
        if key not in allowed:
            close = difflib.get_close_matches(str(key), list(allowed), n=1)
            hint = (f"; did you mean '{close[0]}'?" if close
                    else f"; expected one of {', '.join(allowed)}")
            raise r.fail((*path, key), f"unknown key '{key}'{hint}")


def mapping(r: Reader, path: tuple[Any, ...], value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise r.fail(path, f"expected a mapping, got {kind(value)}")
    return value


def number(r: Reader, path: tuple[Any, ...], value: Any, *,
           magnitude: float = MAX_MAGNITUDE) -> float:
    """A finite number with ``|value| <= magnitude`` (a huge integer is refused, not overflowed)."""
    ok = not isinstance(value, bool) and isinstance(value, int | float)
    if not ok or (isinstance(value, int) and abs(value) > sys.float_info.max) or not math.isfinite(
            value):
        raise r.fail(path, f"expected a finite number, got {kind(value)} {value!r}"[:200])
    if abs(value) > magnitude:
        raise r.fail(path, f"expected a number of magnitude at most {magnitude:g}, got {value:g}")
    return float(value)


def integer(r: Reader, path: tuple[Any, ...], value: Any, *, minimum: int = 1,
            maximum: int = MAX_INTEGER) -> int:
    if isinstance(value, Overlong):
        raise r.fail(path, f"expected an integer <= {maximum}, got an integer {value!r}")
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise r.fail(path, f"expected an integer >= {minimum}, got {value!r}"[:200])
    if value > maximum:
        shown = f"an integer of {len(str(value))} digits" if value > 10**20 else value
        raise r.fail(path, f"expected an integer <= {maximum}, got {shown}")
    return int(value)


def boolean(r: Reader, path: tuple[Any, ...], value: Any) -> bool:
    if not isinstance(value, bool):
        raise r.fail(path, f"expected true or false, got {value!r}")
    return value


def choice(r: Reader, path: tuple[Any, ...], value: Any, options: Sequence[str]) -> Any:
    if value not in options:
        raise r.fail(path, f"expected one of {', '.join(options)}, got {value!r}")
    return value


def interval(r: Reader, path: tuple[Any, ...], value: Any, *,
             magnitude: float = MAX_MAGNITUDE) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise r.fail(path, f"expected a range [lo, hi], got {value!r}"[:200])
    lo, hi = (number(r, (*path, i), v, magnitude=magnitude) for i, v in enumerate(value))
    if lo > hi:
        raise r.fail(path, f"range [{lo:g}, {hi:g}] has lo > hi")
    return lo, hi


def name(r: Reader, path: tuple[Any, ...], value: Any) -> str:
    """An identifier in NFKC normal form (so ``ｘ`` cannot pose as ``x``)."""
    if not isinstance(value, str) or not value.isidentifier():
        raise r.fail(path, f"expected an identifier, got {value!r}"[:200])
    normal = unicodedata.normalize("NFKC", value)
    if normal != value:
        raise r.fail(path, f"name {value!r} is not in NFKC normal form (it reads as "
                           f"{normal!r}); write it as {normal!r}")
    return value
