"""What the CLI prints: the consoles, JSON on stdout, tables, and an ASCII fallback.

JSON is strict (``allow_nan=False``): a non-finite float is written as one of
the strings ``"inf"``, ``"-inf"`` or ``"nan"``, everywhere, so that every JSON
parser reads the output.
"""

from __future__ import annotations

import json
import math
import sys
from typing import Any

from rich.console import Console
from rich.markup import escape

__all__ = ["out", "err", "esc", "emit", "plain_json", "print_table", "sym"]

out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)

# Unicode in the text output, and what to print where stdout cannot encode it.
_ASCII = {"ω": "w", "β": "beta", "·": "*", "→": "->"}

# A table printed to a pipe or a file is not cut to the terminal's 80 columns.
_UNLIMITED = 100_000


def esc(text: object) -> str:
    """Escape rich markup in plain text (file names, messages, formulas)."""
    return escape(str(text))


def sym(char: str) -> str:
    """``char`` if stdout can encode it, else its ASCII spelling (``ω`` -> ``w``)."""
    try:
        char.encode(out.encoding)
    except (UnicodeEncodeError, LookupError):
        return _ASCII[char]
    return char


def plain_json(value: Any) -> Any:
    """``value`` as plain JSON types, with non-finite floats as ``"inf"``, ``"-inf"``, ``"nan"``.

    numpy arrays become (nested) lists and numpy scalars Python numbers; any
    other object becomes its ``str``.
    """
    import numpy as np

    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return value if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, dict):
        return {str(k): plain_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain_json(v) for v in value]
    return str(value)


def emit(data: Any) -> None:
    """Print ``data`` as strict JSON on stdout (see :func:`plain_json`)."""
    sys.stdout.write(json.dumps(plain_json(data), indent=2, allow_nan=False) + "\n")


def print_table(table: Any) -> None:
    """Print a rich table; at its natural width, not the 80 columns, when stdout is not a terminal."""
    if out.is_terminal:
        out.print(table)
    else:
        Console(file=out.file, width=_UNLIMITED, highlight=False, soft_wrap=True).print(table)
