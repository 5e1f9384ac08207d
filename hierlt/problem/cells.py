"""The workspace section: the map, obstacle boxes to cells, regions, and the memory estimate.

A cell is an obstacle when it overlaps an obstacle box with positive volume
beyond a tolerance: along every dimension the overlap must exceed
:data:`OBSTACLE_TOL` times the cell's edge. So a box corner that lies on a
cell facet up to rounding (``4.6 / 0.2 = 22.999999999999996``) marks no extra
row of cells.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

from ..limits import check_memory
from .fields import Reader, check_keys, integer, interval, mapping, name
from .model import Cell, StateVar, Workspace

__all__ = ["OBSTACLE_TOL", "box_spans", "memory_estimate", "read_workspace"]

#: Overlap, as a fraction of the cell edge, below which a box does not touch a cell.
OBSTACLE_TOL = 1e-6

#: Bytes per grid cell over the stages (free mask, routing distances and parents, labels).
_GRID_BYTES = 32
#: Bytes per obstacle cell held in a Python frozenset of index tuples.
_SET_BYTES = 200
#: Most cells one region may have (its cells are held as Python tuples).
_MAX_REGION_CELLS = 1_000_000
#: Bytes per input value of U_a held as an (M, p) float array, with a temporary copy.
_INPUT_BYTES = 16


def box_spans(box: Sequence[tuple[float, float]], lower: Sequence[float],
              upper: Sequence[float], cells: Sequence[int]) -> list[range]:
    """Index ranges, one per dimension, of the cells a box overlaps with positive volume.

    Parameters
    ----------
    box : sequence of (lo, hi), length d
        The box; any finite corners (it is clipped to the workspace first).
    lower, upper : sequence of float, length d
        Workspace bounds.
    cells : sequence of int, length d
        Cells per dimension.

    Returns
    -------
    list of range, length d
        Empty ranges if the box misses the workspace.
    """
    spans = []
    for (a, b), lo, hi, n in zip(box, lower, upper, cells, strict=True):
        h = (hi - lo) / n
        ta = (min(max(a, lo), hi) - lo) / h
        tb = (min(max(b, lo), hi) - lo) / h
        first = max(0, math.floor(ta + OBSTACLE_TOL))
        last = min(n - 1, math.ceil(tb - OBSTACLE_TOL) - 1)
        spans.append(range(first, max(first, last + 1)))
    return spans


def memory_estimate(cells: Sequence[int], obstacle_cells: int, input_sizes: Sequence[int],
                    n: int, q: int, symbols_per_cell: int) -> tuple[float, str]:
    """Bytes the stages need at least, from the problem's sizes, and the largest part's name.

    The parts: the grid (``_GRID_BYTES`` per cell), the obstacle set, the input set
    U_a as an array, and one refinement step over one cell: every initial symbol
    with every input holds a reach box and its Jacobian bounds.

    Parameters
    ----------
    cells : sequence of int
        Cells per workspace dimension.
    obstacle_cells : int
        Obstacle cells to store.
    input_sizes : sequence of int
        Number of values of each input (their product is M).
    n, q : int
        Numbers of states and disturbances.
    symbols_per_cell : int
        Symbols over one cell in the initial partition (product of ``initial_split``).

    Returns
    -------
    bytes : float
    part : str
        A description of the largest part, for the message.
    """
    m = math.prod(input_sizes)
    pair_bytes = 8 * (2 * n + 2 * n * (n + q))
    parts = {
        f"the {' x '.join(map(str, cells))} grid": float(math.prod(cells)) * _GRID_BYTES,
        f"{obstacle_cells} obstacle cells": float(obstacle_cells) * _SET_BYTES,
        f"the input set of {m} values": float(m) * len(input_sizes) * _INPUT_BYTES,
        f"one step of {symbols_per_cell} symbols x {m} inputs":
            float(symbols_per_cell) * float(m) * pair_bytes,
    }
    return sum(parts.values()), max(parts, key=lambda k: parts[k])


_MAP_CHARS = "#.123456789"


def _read_map(r: Reader, path: tuple[Any, ...], text: Any, cells: Cell,
              obstacles: set[Cell], regions: dict[str, set[Cell]]) -> None:
    """The 2D character map: ``#`` obstacle, ``.`` free, digit k = a cell of region pk (top row
    first); the cells of one digit must be facet-connected."""
    if len(cells) != 2:
        raise r.fail(path, "a character map needs exactly 2 workspace dims")
    if not isinstance(text, str):
        raise r.fail(path, "expected a block of text")
    leading = len(text) - len(text.lstrip("\n"))
    rows = [line.rstrip() for line in text.strip("\n").splitlines()]
    if len(rows) != cells[1]:
        raise r.fail(path, f"map has {len(rows)} rows, expected {cells[1]} (cells[1])")
    for k, line in enumerate(rows):
        at = r.block_line(path, leading + k)
        if len(line) != cells[0]:
            raise r.fail(path, f"map row {k + 1} has {len(line)} columns, expected "
                               f"{cells[0]} (cells[0])", line=at)
        for i, ch in enumerate(line):
            if ch not in _MAP_CHARS:
                raise r.fail(path, f"map row {k + 1}, column {i + 1}: unknown character "
                                   f"{ch!r} (expected one of '#', '.', '1'..'9')", line=at)
            cell = (i, cells[1] - 1 - k)
            if ch == "#":
                obstacles.add(cell)
            elif ch.isdigit():
                regions.setdefault(f"p{ch}", set()).add(cell)
    for region, area in regions.items():
        apart = _apart(area)
        if apart is not None:
            first = cells[1] - max(c[1] for c in area)  # the region's top row
            raise r.fail(path, f"region {region} is defined twice in the map (rows {first} and "
                               f"{cells[1] - apart[1]}): the cells of a region must be "
                               f"connected", line=r.block_line(path, leading + cells[1] - 1
                                                               - apart[1]))


def _apart(area: set[Cell] | frozenset[Cell]) -> Cell | None:
    """A cell not facet-connected to the first cell of ``area`` in top-row-first order, or None."""
    if not area:
        return None
    order = sorted(area, key=lambda c: (-c[1], *c)) if len(next(iter(area))) == 2 else sorted(area)
    seen, todo = {order[0]}, [order[0]]
    while todo:
        c = todo.pop()
        for k in range(len(c)):
            for s in (-1, 1):
                nb = (*c[:k], c[k] + s, *c[k + 1:])
                if nb in area and nb not in seen:
                    seen.add(nb)
                    todo.append(nb)
    return next((c for c in order if c not in seen), None)


def _read_obstacles(r: Reader, path: tuple[Any, ...], raw: Any, dims: Sequence[str],
                    ws: tuple[Cell, tuple[float, ...], tuple[float, ...]],
                    max_memory: int | None) -> set[Cell]:
    """Obstacle cells ``[i, j]`` and boxes ``{dim: [lo, hi]}`` (counted before they are built)."""
    cells, lower, upper = ws
    if not isinstance(raw, list):
        raise r.fail(path, "expected a list of cells [i, j] or boxes {dim: [lo, hi]}")
    out: set[Cell] = set()
    boxes = []
    for k, obs in enumerate(raw):
        opath = (*path, k)
        if isinstance(obs, list):
            ocell = tuple(integer(r, (*opath, i), c, minimum=0) for i, c in enumerate(obs))
            if len(ocell) != len(dims) or not all(0 <= c < n for c, n in zip(ocell, cells)):
                raise r.fail(opath, f"obstacle cell {list(obs)} is outside the {list(cells)} "
                                    f"grid"[:200])
            out.add(ocell)
        elif isinstance(obs, dict):
            check_keys(r, opath, obs, list(dims))
            box = [interval(r, (*opath, d), obs[d], magnitude=math.inf) if d in obs else (lo, hi)
                   for d, lo, hi in zip(dims, lower, upper, strict=True)]
            boxes.append(box_spans(box, lower, upper, cells))
        else:
            raise r.fail(opath, "expected a cell [i, j] or a box {dim: [lo, hi]}")
    count = sum(math.prod(len(s) for s in spans) for spans in boxes)
    check_memory(count * _SET_BYTES, f"{r.file or 'the problem'}: {count} obstacle cells",
                 max_memory)
    for spans in boxes:
        out.update(itertools.product(*spans))
    return out


def _region_cell(r: Reader, path: tuple[Any, ...], raw: Any, cells: Cell, key: str) -> Cell:
    if not isinstance(raw, list) or len(raw) != len(cells):
        raise r.fail(path, f"expected a cell of {len(cells)} integers")
    c = tuple(integer(r, (*path, i), v, minimum=0) for i, v in enumerate(raw))
    if not all(0 <= i < n for i, n in zip(c, cells)):
        raise r.fail(path, f"region {key} at {list(c)} is outside the {list(cells)} grid")
    return c


def _region_area(r: Reader, path: tuple[Any, ...], raw: Any, dims: Sequence[str],
                 ws: tuple[Cell, tuple[float, ...], tuple[float, ...]], key: str) -> set[Cell]:
    """One region: a cell ``[i, j]``, a list of cells, or a box ``{dim: [lo, hi]}`` (the cells
    it overlaps with positive volume, with the tolerance of the obstacle boxes)."""
    cells, lower, upper = ws
    if isinstance(raw, dict):
        check_keys(r, path, raw, list(dims))
        box = [interval(r, (*path, d), raw[d], magnitude=math.inf) if d in raw else (lo, hi)
               for d, lo, hi in zip(dims, lower, upper, strict=True)]
        spans = box_spans(box, lower, upper, cells)
        if math.prod(len(s) for s in spans) > _MAX_REGION_CELLS:
            raise r.fail(path, f"region {key} covers more than {_MAX_REGION_CELLS} cells")
        area = set(itertools.product(*spans))
        if not area:
            raise r.fail(path, f"region {key}: the box covers no cell of the workspace")
        return area
    if isinstance(raw, list) and raw and all(isinstance(c, list) for c in raw):
        if len(raw) > _MAX_REGION_CELLS:
            raise r.fail(path, f"region {key} has more than {_MAX_REGION_CELLS} cells")
        return {_region_cell(r, (*path, i), c, cells, key) for i, c in enumerate(raw)}
    if isinstance(raw, list) and raw and not all(isinstance(c, int) for c in raw):
        raise r.fail(path, f"expected a cell of {len(cells)} integers or a list of cells")
    return {_region_cell(r, path, raw, cells, key)}


def _read_regions(r: Reader, path: tuple[Any, ...], raw: Any, dims: Sequence[str],
                  ws: tuple[Cell, tuple[float, ...], tuple[float, ...]],
                  regions: dict[str, set[Cell]]) -> None:
    if not isinstance(raw, dict):
        raise r.fail(path, "expected a mapping name -> a cell, a list of cells or a box")
    for key, value in raw.items():
        rpath = (*path, key)
        name(r, rpath, key)
        area = _region_area(r, rpath, value, dims, ws, key)
        if key in regions:
            raise r.fail(rpath, f"region {key} is defined twice")
        apart = _apart(area)
        if apart is not None:
            raise r.fail(rpath, f"region {key} is not connected: cell {list(apart)} does not "
                                f"share a facet path with the others")
        regions[key] = area


def read_workspace(r: Reader, raw: Any, state: Sequence[StateVar],
                   max_memory: int | None = None) -> Workspace:
    """The ``workspace`` section: dims, cells, map, obstacles and regions.

    Raises
    ------
    ProblemFileError
        On a schema violation.
    BudgetExceeded
        If the grid or its obstacle cells would not fit ``max_memory``.
    """
    path = ("workspace",)
    raw = mapping(r, path, raw)
    check_keys(r, path, raw, Workspace.KEYS)
    names = [s.name for s in state]
    for key in ("dims", "cells"):
        if key not in raw:
            raise r.fail(path, f"missing '{key}'")
    dims = raw["dims"]
    if not isinstance(dims, list) or not dims:
        raise r.fail((*path, "dims"), "expected a non-empty list of state variables")
    for i, d in enumerate(dims):
        if d not in names:
            raise r.fail((*path, "dims", i), f"'{d}' is not a state variable ({', '.join(names)})")
    if len(set(dims)) != len(dims):
        raise r.fail((*path, "dims"), "dimensions must be distinct")
    cells = raw["cells"]
    if not isinstance(cells, list) or len(cells) != len(dims):
        raise r.fail((*path, "cells"), f"expected a list of {len(dims)} positive integers")
    cells_t = tuple(integer(r, (*path, "cells", i), c, maximum=2**64)
                    for i, c in enumerate(cells))
    check_memory(float(math.prod(cells_t)) * _GRID_BYTES,
                 f"{r.file or 'the problem'}: the {' x '.join(map(str, cells_t))} grid",
                 max_memory)
    axes = tuple(names.index(d) for d in dims)
    lower = tuple(state[a].lo for a in axes)
    upper = tuple(state[a].hi for a in axes)
    obstacles: set[Cell] = set()
    regions: dict[str, set[Cell]] = {}
    if raw.get("map") is not None:
        _read_map(r, (*path, "map"), raw["map"], cells_t, obstacles, regions)
        regions = dict(sorted(regions.items()))
    obstacles |= _read_obstacles(r, (*path, "obstacles"), raw.get("obstacles") or [], dims,
                                 (cells_t, lower, upper), max_memory)
    raw_regions = raw.get("regions") or {}
    _read_regions(r, (*path, "regions"), raw_regions, dims, (cells_t, lower, upper), regions)
    seen: dict[Cell, str] = {}
    for key, area in regions.items():
        where = (*path, "regions", key) if key in raw_regions else (*path, "map")
        on = sorted(area & obstacles)
        if on:
            raise r.fail(where, f"region {key} at {list(on[0])} lies on an obstacle")
        for c in sorted(area):
            if c in seen:
                raise r.fail((*path, "regions"),
                             f"regions {seen[c]} and {key} share cell {list(c)}")
            seen[c] = key
    if not regions:
        raise r.fail(path, "no regions of interest (digits in the map or 'regions')")
    return Workspace(tuple(dims), axes, cells_t, lower, upper, frozenset(obstacles),
                     tuple((k, min(a)) for k, a in regions.items()),
                     tuple((k, frozenset(a)) for k, a in regions.items()))
