"""How the CLI shows layer 3: the progress bar, the table and the JSON of a synthesis, a
route's cells, and the one-line error of a route without a controller."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rich.table import Table

from hierlt.errors import SynthesisFailed, VerificationFailed

from .output import err

__all__ = ["cells_text", "progress_display", "raise_if_failed", "route_text", "synth_json",
           "synth_table"]


def progress_display(quiet: bool, force: bool) -> tuple[Any, Callable[..., None] | None]:
    """A progress bar on stderr when it is a terminal (or ``force``), and its update function."""
    if quiet or not (err.is_terminal or force):
        return None, None
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    # No refresh thread: redrawn by the updates, at most 10 times a second, so that the
    # process stays single-threaded and its worker pool can fork (hierlt.synth.start_method).
    bar = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
                   TimeElapsedColumn(), console=err, transient=False, auto_refresh=False)
    tasks: dict[str, Any] = {}
    drawn = [0.0]

    def update(name: str, p: Any) -> None:
        if name not in tasks:
            tasks[name] = bar.add_task(f"{name:>10}", total=p.steps, info="")
        share = p.valid / max(p.symbols, 1)
        bar.update(tasks[name], completed=p.steps - p.step,
                   info=f"it {p.iteration:3d}  step {p.step:2d}/{p.steps}  {p.symbols:7d} symbols  "
                        f"{share:5.1%} valid")
        if time.monotonic() - drawn[0] >= 0.1 or p.step == 0:
            drawn[0] = time.monotonic()
            bar.refresh()

    return bar, update


def synth_table(res: Any) -> Table:
    t = Table(title="Layer 3: abstraction refinement", box=None)
    for col in ("route", "status", "iterations", "symbols", "valid", "reach pairs", "margin",
                "seconds", "certificate"):
        t.add_column(col, justify="right" if col not in ("route", "status") else "left")
    for name, r in res.routes.items():
        cert = res.certificates.get(name)
        t.add_row(name, r.status, str(r.iterations), f"{r.symbols:,}", f"{r.valid_symbols:,}",
                  f"{r.reach_pairs:,}", f"{r.margin:.4g}" if r.margin == r.margin else "-",
                  f"{r.seconds:.1f}",
                  "ok" if cert and cert.ok else ("FAILED" if cert else "-"))
    return t


def synth_json(res: Any, path: Path) -> dict[str, Any]:
    return {"success": res.success, "seconds": res.seconds, "file": str(path),
            "routes": {name: {"success": r.success, "status": r.status, "message": r.message,
                              "iterations": r.iterations, "symbols": r.symbols,
                              "valid_symbols": r.valid_symbols, "reach_pairs": r.reach_pairs,
                              "seconds": r.seconds, "cells": r.route.tolist(),
                              "empty_steps": list(r.empty_steps),
                              "margin": r.margin if r.margin == r.margin else None,
                              "certificate": (res.certificates[name].ok
                                              if name in res.certificates else None)}
                       for name, r in res.routes.items()}}


def route_text(cells: Any, ends: int = 4) -> str:
    """A route's cells as ``(i,j) ...``; beyond ``6 * ends`` cells the first and last ``ends``
    around the count of the others (``--json`` and route.h5 have them all)."""
    text = [f"({','.join(map(str, c))})" for c in cells.tolist()]
    if len(text) <= 6 * ends:
        return " ".join(text)
    return f"{' '.join(text[:ends])} ... {len(text) - 2 * ends} more ... {' '.join(text[-ends:])}"


def cells_text(route: Any, steps: Any, shown: int = 5) -> str:
    """The first ``shown`` cells ``route[k]`` for ``k`` in ``steps``, and their count."""
    cells = [str(list(map(int, route[k]))) for k in steps]
    if len(cells) <= shown:
        return ", ".join(cells) or "none"
    return (f"{', '.join(cells[:shown])} and {len(cells) - shown} more ({len(cells)} in all: "
            f"the route's empty_steps in synth.h5)")


#: What to try when a route ends with this status.
_HINTS = {
    "time_limit": "a larger --time-limit (--resume continues from the checkpoints), or fewer "
                  "symbols: a coarser synthesis.initial_split or synthesis.max_depth",
    "max_memory": "a larger --max-memory (or HIERLTL_MAX_MEMORY), fewer --jobs (each worker "
                  "gets an equal share), or fewer symbols: synthesis.split: longest, a smaller "
                  "synthesis.max_depth, a smaller disturbance or another tau",
    "max_symbols": "a larger synthesis.max_symbols, or synthesis.split: longest",
}


def raise_if_failed(res: Any) -> None:
    bad = [(n, r) for n, r in res.routes.items() if not r.success]
    if bad:
        n, r = bad[0]
        hint = _HINTS.get(r.status, "a larger synthesis.max_iterations or --time-limit, a "
                                    "finer synthesis.initial_split, or another tau")
        raise SynthesisFailed(f"no controller for route {n} ({r.status}): {r.message}; cells "
                              f"where V stayed empty: {cells_text(r.route, r.empty_steps)}. "
                              f"Try {hint}")
    for n, c in res.certificates.items():
        if not c.ok:
            raise VerificationFailed(f"certificate failed for route {n}: {c.message}")
