"""The problem file: schema, validation and the typed :class:`Problem`.

A problem is one YAML file (see ``docs/problem-format.md``). :func:`load_problem`
reads it, checks every field, and returns a frozen :class:`Problem` that every
stage reads; there is no second copy of any option. Every error is a
:class:`~hierlt.errors.ProblemFileError` naming the file, the line and the
field.

Example
-------
>>> from hierlt.problem import load_problem
>>> problem = load_problem("problems/office.yaml")
>>> problem.workspace.cells
(20, 12)
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from .errors import FormulaSyntaxError, InputError, ProblemFileError

__all__ = [
    "Cell",
    "StateVar",
    "Workspace",
    "Spec",
    "RoutingConfig",
    "SynthesisConfig",
    "SimulationConfig",
    "Problem",
    "load_problem",
    "parse_problem",
    "STAGE_SECTIONS",
]

Cell = tuple[int, ...]

#: Problem sections each stage depends on; their hashes decide staleness.
STAGE_SECTIONS: dict[str, tuple[str, ...]] = {
    "plan": ("workspace", "spec", "routing"),
    "route": ("workspace", "spec", "routing"),
    "synth": ("state", "input", "disturbance", "dynamics", "tau", "workspace", "synthesis"),
    "sim": ("state", "input", "disturbance", "dynamics", "tau", "workspace", "synthesis",
            "simulation", "spec"),
}


@dataclass(frozen=True)
class StateVar:
    """One state variable: its name, range, and whether it is periodic (an angle)."""

    name: str
    lo: float
    hi: float
    periodic: bool = False

    @property
    def period(self) -> float:
        """Length of the range, the period of a periodic variable."""
        return self.hi - self.lo


@dataclass(frozen=True)
class Workspace:
    """The uniform partition P of the workspace dimensions.

    Attributes
    ----------
    dims : tuple of str
        State variables the partition lives on.
    axes : tuple of int
        Their indices in the state vector.
    cells : tuple of int
        Number of cells per dimension.
    lower, upper : tuple of float
        Bounds of the workspace along ``dims``.
    obstacles : frozenset of Cell
        Obstacle cells (integer index tuples).
    regions : tuple of (str, Cell)
        Regions of interest in file order.
    """

    dims: tuple[str, ...]
    axes: tuple[int, ...]
    cells: tuple[int, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    obstacles: frozenset[Cell]
    regions: tuple[tuple[str, Cell], ...]

    @property
    def cell_size(self) -> np.ndarray:
        """Edge lengths of one cell, shape (len(dims),)."""
        return (np.array(self.upper) - np.array(self.lower)) / np.array(self.cells)

    @property
    def region_cells(self) -> dict[str, Cell]:
        """Region name -> cell."""
        return dict(self.regions)

    @property
    def region_names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.regions)

    def cell_box(self, cell: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of one cell, two arrays of shape (len(dims),)."""
        lo = np.array(self.lower) + np.asarray(cell) * self.cell_size
        return lo, lo + self.cell_size

    def cell_of(self, points: np.ndarray) -> np.ndarray:
        """Cell indices of points, shape (N, len(dims)) -> (N, len(dims)) int.

        Points on a shared facet go to the upper cell; points outside the
        workspace get indices outside ``[0, cells)``.
        """
        idx = np.floor((np.asarray(points) - np.array(self.lower)) / self.cell_size)
        return idx.astype(np.int64)

    def free_mask(self) -> np.ndarray:
        """Boolean array of shape ``cells``, True on cells that are not obstacles."""
        mask = np.ones(self.cells, dtype=bool)
        for c in self.obstacles:
            mask[c] = False
        return mask


@dataclass(frozen=True)
class Spec:
    """The LTL specification and the RoI transition system S_Pi."""

    formula: str
    start: str
    transitions: Literal["all", "auto"] | tuple[tuple[str, str], ...] = "all"
    exclude: tuple[tuple[str, str], ...] = ()
    directed: bool = False
    beta: float = 1.0
    backend: Literal["auto", "spot", "builtin"] = "auto"


@dataclass(frozen=True)
class RoutingConfig:
    """Layer 2 options: ``obstacle_penalty`` is an extra cost for entering a cell
    that shares a facet with an obstacle (0 gives plain BFS)."""

    obstacle_penalty: float = 0.0


@dataclass(frozen=True)
class SynthesisConfig:
    """Layer 3 options (Algorithm 1). See ``docs/problem-format.md``."""

    initial_split: tuple[tuple[str, int], ...] = ()
    split: Literal["all", "longest"] = "all"
    valid_set: Literal["projection", "full"] = "projection"
    reorient_input: tuple[tuple[str, float], ...] = ()
    reorient_disturbance: tuple[tuple[str, float], ...] = ()
    max_iterations: int = 500
    control: Literal["first", "robust"] = "first"
    substeps: int | None = None
    global_bounds: bool = False
    route_alternatives: int = 3
    intersample: bool = False
    max_depth: int = 10
    max_symbols: int = 2_000_000


@dataclass(frozen=True)
class SimulationConfig:
    """Closed-loop simulation options."""

    seed: int = 0
    cycles: int = 2
    runs: int = 100


@dataclass(frozen=True)
class Problem:
    """A validated problem; every stage reads this one object.

    Attributes
    ----------
    name : str
        Used for the default output folder ``runs/<name>/``.
    state : tuple of StateVar
        The state space Z, in state order.
    inputs : tuple of (str, tuple of float)
        The finite input set U_a is the product of these value lists.
    disturbance : tuple of (str, float, float)
        The disturbance box D.
    dynamics : tuple of (str, str)
        One expression per state variable, in state order.
    tau : float
        Sampling period.
    """

    name: str
    path: str
    state: tuple[StateVar, ...]
    inputs: tuple[tuple[str, tuple[float, ...]], ...]
    disturbance: tuple[tuple[str, float, float], ...]
    dynamics: tuple[tuple[str, str], ...]
    tau: float
    workspace: Workspace
    spec: Spec
    routing: RoutingConfig = RoutingConfig()
    synthesis: SynthesisConfig = SynthesisConfig()
    simulation: SimulationConfig = SimulationConfig()

    # -- derived arrays ---------------------------------------------------------
    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.state)

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.inputs)

    @property
    def disturbance_names(self) -> tuple[str, ...]:
        return tuple(name for name, _, _ in self.disturbance)

    @property
    def state_lower(self) -> np.ndarray:
        """Lower bounds of Z, shape (n,)."""
        return np.array([s.lo for s in self.state])

    @property
    def state_upper(self) -> np.ndarray:
        """Upper bounds of Z, shape (n,)."""
        return np.array([s.hi for s in self.state])

    @property
    def periodic(self) -> np.ndarray:
        """Boolean mask of periodic state variables, shape (n,)."""
        return np.array([s.periodic for s in self.state])

    @property
    def input_values(self) -> np.ndarray:
        """U_a as an array of shape (M, p), in product order (last name fastest)."""
        values = [vals for _, vals in self.inputs]
        return np.array(list(itertools.product(*values)), dtype=float).reshape(-1, len(values))

    @property
    def d_lower(self) -> np.ndarray:
        """Lower corner of D, shape (q,)."""
        return np.array([lo for _, lo, _ in self.disturbance])

    @property
    def d_upper(self) -> np.ndarray:
        """Upper corner of D, shape (q,)."""
        return np.array([hi for _, _, hi in self.disturbance])

    def with_changes(self, section: str, **changes: Any) -> Problem:
        """A copy with some fields of one option section changed.

        Example: ``problem.with_changes("synthesis", intersample=True)``.
        """
        import dataclasses

        if section not in ("spec", "routing", "synthesis", "simulation"):
            raise InputError(f"with_changes: no option section {section!r}")
        return dataclasses.replace(
            self, **{section: dataclasses.replace(getattr(self, section), **changes)})

    def section_hash(self, *names: str) -> str:
        """sha256 of the canonical JSON of the given sections, derived from the typed fields
        (so a copy made with :meth:`with_changes` or ``dataclasses.replace`` hashes right)."""
        payload = json.dumps({n: _canonical(getattr(self, _FIELDS[n])) for n in names},
                             sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(payload.encode()).hexdigest()

    def stage_hash(self, stage: str) -> str:
        """Hash of the sections ``stage`` depends on (see :data:`STAGE_SECTIONS`)."""
        return self.section_hash(*STAGE_SECTIONS[stage])


#: Problem section -> the Problem field that holds it.
_FIELDS = {"state": "state", "input": "inputs", "disturbance": "disturbance",
           "dynamics": "dynamics", "tau": "tau", "workspace": "workspace", "spec": "spec",
           "routing": "routing", "synthesis": "synthesis", "simulation": "simulation"}


def _canonical(obj: Any) -> Any:
    """A JSON-ready, order-independent form of a field: dataclasses by field, sets sorted."""
    import dataclasses

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _canonical(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, frozenset | set):
        return sorted((_canonical(x) for x in obj), key=json.dumps)
    if isinstance(obj, tuple | list):
        return [_canonical(x) for x in obj]
    if isinstance(obj, Mapping):
        return {str(k): _canonical(v) for k, v in obj.items()}
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


# ---------------------------------------------------------------------------
# Reading YAML with line numbers
# ---------------------------------------------------------------------------

_SCHEMA: dict[str, Any] = {
    "name": None,
    "state": None,
    "input": None,
    "disturbance": None,
    "dynamics": None,
    "tau": None,
    "workspace": {"dims": None, "cells": None, "map": None, "obstacles": None, "regions": None},
    "spec": {"formula": None, "start": None, "transitions": None, "exclude": None,
             "directed": None, "beta": None, "backend": None},
    "routing": {"obstacle_penalty": None},
    "synthesis": {"initial_split": None, "split": None, "valid_set": None, "reorient": None,
                  "max_iterations": None, "control": None, "substeps": None,
                  "global_bounds": None, "route_alternatives": None, "intersample": None,
                  "max_depth": None, "max_symbols": None},
    "simulation": {"seed": None, "cycles": None, "runs": None},
}
_REQUIRED = ("name", "state", "input", "dynamics", "tau", "workspace", "spec")


class _Reader:
    """Field access with errors that carry the file, the line and the field."""

    def __init__(self, text: str, file: str | None) -> None:
        self.file = file
        self.lines: dict[tuple[Any, ...], int] = {}
        #: path -> 1-based line of the first content line of a literal block scalar (``|``).
        self.blocks: dict[tuple[Any, ...], int] = {}
        try:
            node = yaml.compose(text, Loader=yaml.SafeLoader)
            self.data = yaml.safe_load(text)
        except yaml.YAMLError as err:
            mark = getattr(err, "problem_mark", None)
            line = mark.line + 1 if mark is not None else None
            problem = getattr(err, "problem", None) or str(err).splitlines()[0]
            context, cmark = getattr(err, "context", None), getattr(err, "context_mark", None)
            if context and cmark is not None and cmark.line + 1 != line:
                problem += f" ({context} started at line {cmark.line + 1})"
            raise ProblemFileError(f"YAML syntax error: {problem}", file=file, line=line) from err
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


def _kind(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "a mapping", type(None): "empty"}.get(type(value),
                                                                        type(value).__name__)


def _check_keys(r: _Reader, path: tuple[Any, ...], value: Mapping[str, Any],
                allowed: Sequence[str]) -> None:
    for key in value:
        if key not in allowed:
            close = difflib.get_close_matches(str(key), list(allowed), n=1)
            hint = (f"; did you mean '{close[0]}'?" if close
                    else f"; expected one of {', '.join(allowed)}")
            raise r.fail((*path, key), f"unknown key '{key}'{hint}")


def _mapping(r: _Reader, path: tuple[Any, ...], value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise r.fail(path, f"expected a mapping, got {_kind(value)}")
    return value


def _number(r: _Reader, path: tuple[Any, ...], value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise r.fail(path, f"expected a finite number, got {_kind(value)} {value!r}")
    return float(value)


def _integer(r: _Reader, path: tuple[Any, ...], value: Any, *, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise r.fail(path, f"expected an integer >= {minimum}, got {value!r}")
    return int(value)


def _boolean(r: _Reader, path: tuple[Any, ...], value: Any) -> bool:
    if not isinstance(value, bool):
        raise r.fail(path, f"expected true or false, got {value!r}")
    return value


def _choice(r: _Reader, path: tuple[Any, ...], value: Any, options: Sequence[str]) -> Any:
    if value not in options:
        raise r.fail(path, f"expected one of {', '.join(options)}, got {value!r}")
    return value


def _interval(r: _Reader, path: tuple[Any, ...], value: Any) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise r.fail(path, f"expected a range [lo, hi], got {value!r}")
    lo, hi = (_number(r, (*path, i), v) for i, v in enumerate(value))
    if lo > hi:
        raise r.fail(path, f"range [{lo:g}, {hi:g}] has lo > hi")
    return lo, hi


def _name(r: _Reader, path: tuple[Any, ...], value: Any) -> str:
    if not isinstance(value, str) or not value.isidentifier():
        raise r.fail(path, f"expected an identifier, got {value!r}")
    return value


# ---------------------------------------------------------------------------
# Sections
# ---------------------------------------------------------------------------

def _state(r: _Reader, raw: Any) -> tuple[StateVar, ...]:
    raw = _mapping(r, ("state",), raw)
    if not raw:
        raise r.fail(("state",), "needs at least one state variable")
    out = []
    for name, spec in raw.items():
        path = ("state", name)
        _name(r, path, name)
        spec = _mapping(r, path, spec)
        _check_keys(r, path, spec, ("range", "periodic"))
        if "range" not in spec:
            raise r.fail(path, "missing 'range: [lo, hi]'")
        lo, hi = _interval(r, (*path, "range"), spec["range"])
        if lo >= hi:
            raise r.fail((*path, "range"), f"range [{lo:g}, {hi:g}] must have lo < hi")
        periodic = _boolean(r, (*path, "periodic"), spec.get("periodic", False))
        out.append(StateVar(name, lo, hi, periodic))
    return tuple(out)


def _inputs(r: _Reader, raw: Any) -> tuple[tuple[str, tuple[float, ...]], ...]:
    raw = _mapping(r, ("input",), raw)
    out = []
    for name, values in raw.items():
        path = ("input", name)
        _name(r, path, name)
        if not isinstance(values, list) or not values:
            raise r.fail(path, "expected a non-empty list of input values")
        vals = tuple(_number(r, (*path, i), v) for i, v in enumerate(values))
        if len(set(vals)) != len(vals):
            raise r.fail(path, "input values must be distinct")
        out.append((name, vals))
    return tuple(out)


def _disturbance(r: _Reader, raw: Any) -> tuple[tuple[str, float, float], ...]:
    if raw is None:
        return ()
    raw = _mapping(r, ("disturbance",), raw)
    out = []
    for name, rng in raw.items():
        _name(r, ("disturbance", name), name)
        lo, hi = _interval(r, ("disturbance", name), rng)
        out.append((name, lo, hi))
    return tuple(out)


_MAP_CHARS = "#.123456789"


def _workspace(r: _Reader, raw: Any, state: tuple[StateVar, ...]) -> Workspace:
    path = ("workspace",)
    raw = _mapping(r, path, raw)
    _check_keys(r, path, raw, list(_SCHEMA["workspace"]))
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
    cells_t = tuple(_integer(r, (*path, "cells", i), c) for i, c in enumerate(cells))
    axes = tuple(names.index(d) for d in dims)
    lower = tuple(state[a].lo for a in axes)
    upper = tuple(state[a].hi for a in axes)
    obstacles: set[Cell] = set()
    regions: dict[str, Cell] = {}

    def in_grid(cell: Cell) -> bool:
        return all(0 <= c < n for c, n in zip(cell, cells_t, strict=True))

    if raw.get("map") is not None:
        mpath = (*path, "map")
        if len(dims) != 2:
            raise r.fail(mpath, "a character map needs exactly 2 workspace dims")
        if not isinstance(raw["map"], str):
            raise r.fail(mpath, "expected a block of text")
        text = raw["map"]
        leading = len(text) - len(text.lstrip("\n"))
        rows = [line.rstrip() for line in text.strip("\n").splitlines()]
        if len(rows) != cells_t[1]:
            raise r.fail(mpath, f"map has {len(rows)} rows, expected {cells_t[1]} (cells[1])")
        for k, line in enumerate(rows):
            at = r.block_line(mpath, leading + k)
            if len(line) != cells_t[0]:
                raise r.fail(mpath, f"map row {k + 1} has {len(line)} columns, expected "
                                    f"{cells_t[0]} (cells[0])", line=at)
            for i, ch in enumerate(line):
                if ch not in _MAP_CHARS:
                    raise r.fail(mpath, f"map row {k + 1}, column {i + 1}: unknown character "
                                        f"{ch!r} (expected one of '#', '.', '1'..'9')", line=at)
                cell = (i, cells_t[1] - 1 - k)
                if ch == "#":
                    obstacles.add(cell)
                elif ch.isdigit():
                    name = f"p{ch}"
                    if name in regions:
                        first = cells_t[1] - regions[name][1]
                        raise r.fail(mpath, f"region {name} is defined twice in the map "
                                            f"(rows {first} and {k + 1})", line=at)
                    regions[name] = cell
        regions = dict(sorted(regions.items()))
    for k, obs in enumerate(raw.get("obstacles") or []):
        opath = (*path, "obstacles", k)
        if isinstance(obs, list):
            ocell = tuple(_integer(r, (*opath, i), c, minimum=0) for i, c in enumerate(obs))
            if len(ocell) != len(dims) or not in_grid(ocell):
                raise r.fail(opath, f"obstacle cell {list(obs)} is outside the {list(cells_t)} grid")
            obstacles.add(ocell)
        elif isinstance(obs, dict):
            _check_keys(r, opath, obs, list(dims))
            ranges = [_interval(r, (*opath, d), obs[d]) if d in obs else (lo, hi)
                      for d, lo, hi in zip(dims, lower, upper, strict=True)]
            size = (np.array(upper) - np.array(lower)) / np.array(cells_t)
            spans = []
            for (a, b), lo, h, n in zip(ranges, lower, size, cells_t, strict=True):
                first = max(0, math.floor((a - lo) / h))
                last = min(n - 1, math.ceil((b - lo) / h) - 1)
                spans.append(range(first, last + 1))
            obstacles.update(itertools.product(*spans))
        else:
            raise r.fail(opath, "expected a cell [i, j] or a box {dim: [lo, hi]}")
    raw_regions = raw.get("regions") or {}
    if not isinstance(raw_regions, dict):
        raise r.fail((*path, "regions"), "expected a mapping name -> cell")
    for name, cell in raw_regions.items():
        rpath = (*path, "regions", name)
        _name(r, rpath, name)
        if not isinstance(cell, list) or len(cell) != len(dims):
            raise r.fail(rpath, f"expected a cell of {len(dims)} integers")
        c = tuple(_integer(r, (*rpath, i), v, minimum=0) for i, v in enumerate(cell))
        if name in regions:
            raise r.fail(rpath, f"region {name} is defined twice")
        if not in_grid(c):
            raise r.fail(rpath, f"region {name} at {list(c)} is outside the {list(cells_t)} grid")
        regions[name] = c
    for name, c in regions.items():
        if c in obstacles:
            raise r.fail((*path, "regions", name) if name in raw_regions else (*path, "map"),
                         f"region {name} at {list(c)} lies on an obstacle")
    seen: dict[Cell, str] = {}
    for name, c in regions.items():
        if c in seen:
            raise r.fail((*path, "regions"), f"regions {seen[c]} and {name} share cell {list(c)}")
        seen[c] = name
    if not regions:
        raise r.fail(path, "no regions of interest (digits in the map or 'regions')")
    return Workspace(tuple(dims), axes, cells_t, lower, upper, frozenset(obstacles),
                     tuple(regions.items()))


def _pair_list(r: _Reader, path: tuple[Any, ...], raw: Any,
               regions: Sequence[str]) -> tuple[tuple[str, str], ...]:
    if not isinstance(raw, list):
        raise r.fail(path, "expected a list of [a, b] region pairs")
    out = []
    for k, pair in enumerate(raw):
        if not isinstance(pair, list) or len(pair) != 2:
            raise r.fail((*path, k), f"expected a pair [a, b], got {pair!r}")
        for i, name in enumerate(pair):
            if name not in regions:
                raise r.fail((*path, k, i), f"'{name}' is not a region ({', '.join(regions)})")
        out.append((str(pair[0]), str(pair[1])))
    return tuple(out)


def _spec(r: _Reader, raw: Any, workspace: Workspace) -> Spec:
    path = ("spec",)
    raw = _mapping(r, path, raw)
    _check_keys(r, path, raw, list(_SCHEMA["spec"]))
    regions = workspace.region_names
    if "formula" not in raw:
        raise r.fail(path, "missing 'formula'")
    formula = raw["formula"]
    if not isinstance(formula, str) or not formula.strip():
        raise r.fail((*path, "formula"), "expected an LTL formula as a string")
    from .ltl import parse  # local: the LTL package is heavier than the schema

    try:
        aps = parse(formula).props()
    except FormulaSyntaxError as err:
        raise ProblemFileError(str(err), file=r.file, line=r.line((*path, "formula")),
                               field="spec.formula") from err
    unknown = sorted(set(aps) - set(regions))
    if unknown:
        raise r.fail((*path, "formula"), f"proposition {', '.join(unknown)} is not a region "
                                         f"(regions: {', '.join(regions)})")
    if "start" not in raw:
        raise r.fail(path, "missing 'start' (the region the system starts in)")
    if raw["start"] not in regions:
        raise r.fail((*path, "start"), f"start '{raw['start']}' is not a region "
                                       f"({', '.join(regions)})")
    trans = raw.get("transitions", "all")
    if isinstance(trans, str):
        trans = _choice(r, (*path, "transitions"), trans, ("all", "auto"))
    else:
        trans = _pair_list(r, (*path, "transitions"), trans, regions)
    exclude = _pair_list(r, (*path, "exclude"), raw.get("exclude") or [], regions)
    beta = _number(r, (*path, "beta"), raw.get("beta", 1.0))
    if beta < 0:
        raise r.fail((*path, "beta"), "expected beta >= 0")
    return Spec(
        formula=formula,
        start=raw["start"],
        transitions=trans,
        exclude=exclude,
        directed=_boolean(r, (*path, "directed"), raw.get("directed", False)),
        beta=beta,
        backend=_choice(r, (*path, "backend"), raw.get("backend", "auto"),
                        ("auto", "spot", "builtin")),
    )


def _values(r: _Reader, path: tuple[Any, ...], raw: Any, names: Sequence[str]) -> tuple:
    raw = _mapping(r, path, raw)
    _check_keys(r, path, raw, list(names))
    return tuple((k, _number(r, (*path, k), v)) for k, v in raw.items())


def _synthesis(r: _Reader, raw: Any, problem_names: Mapping[str, Sequence[str]],
               workspace: Workspace) -> SynthesisConfig:
    path = ("synthesis",)
    raw = _mapping(r, path, raw or {})
    _check_keys(r, path, raw, list(_SCHEMA["synthesis"]))
    split_raw = _mapping(r, (*path, "initial_split"), raw.get("initial_split") or {})
    _check_keys(r, (*path, "initial_split"), split_raw, list(problem_names["state"]))
    initial = []
    for k, v in split_raw.items():
        if k in workspace.dims:
            raise r.fail((*path, "initial_split", k),
                         f"'{k}' is a workspace dimension; its cells are set by workspace.cells")
        initial.append((k, _integer(r, (*path, "initial_split", k), v)))
    reorient = _mapping(r, (*path, "reorient"), raw.get("reorient") or {})
    _check_keys(r, (*path, "reorient"), reorient, ("input", "disturbance"))
    substeps = raw.get("substeps")
    return SynthesisConfig(
        initial_split=tuple(initial),
        split=_choice(r, (*path, "split"), raw.get("split", "all"), ("all", "longest")),
        valid_set=_choice(r, (*path, "valid_set"), raw.get("valid_set", "projection"),
                          ("projection", "full")),
        reorient_input=_values(r, (*path, "reorient", "input"), reorient.get("input") or {},
                               problem_names["input"]),
        reorient_disturbance=_values(r, (*path, "reorient", "disturbance"),
                                     reorient.get("disturbance") or {},
                                     problem_names["disturbance"]),
        max_iterations=_integer(r, (*path, "max_iterations"), raw.get("max_iterations", 500)),
        control=_choice(r, (*path, "control"), raw.get("control", "first"), ("first", "robust")),
        substeps=None if substeps is None else _integer(r, (*path, "substeps"), substeps),
        global_bounds=_boolean(r, (*path, "global_bounds"), raw.get("global_bounds", False)),
        route_alternatives=_integer(r, (*path, "route_alternatives"),
                                    raw.get("route_alternatives", 3)),
        intersample=_boolean(r, (*path, "intersample"), raw.get("intersample", False)),
        max_depth=_integer(r, (*path, "max_depth"), raw.get("max_depth", 10)),
        max_symbols=_integer(r, (*path, "max_symbols"), raw.get("max_symbols", 2_000_000)),
    )


def parse_problem(text: str, *, file: str | None = None) -> Problem:
    """Validate problem-file text and build a :class:`Problem`.

    Parameters
    ----------
    text : str
        YAML text of the problem file.
    file : str, optional
        File name used in error messages.

    Raises
    ------
    ProblemFileError
        On any schema violation, naming the field and the line.
    """
    r = _Reader(text, file)
    raw = r.data
    if not isinstance(raw, dict):
        raise ProblemFileError("expected a mapping of sections at the top level", file=file,
                               line=1)
    _check_keys(r, (), raw, list(_SCHEMA))
    for key in _REQUIRED:
        if key not in raw:
            raise r.fail((), f"missing required section '{key}'")
    name = raw["name"]
    if not isinstance(name, str) or not name or "/" in name:
        raise r.fail(("name",), "expected a non-empty name without '/'")
    state = _state(r, raw["state"])
    inputs = _inputs(r, raw["input"])
    if not inputs:
        raise r.fail(("input",), "needs at least one input variable")
    disturbance = _disturbance(r, raw.get("disturbance"))
    names = {
        "state": [s.name for s in state],
        "input": [n for n, _ in inputs],
        "disturbance": [n for n, _, _ in disturbance],
    }
    every = names["state"] + names["input"] + names["disturbance"]
    dupes = {n for n in every if every.count(n) > 1}
    if dupes:
        raise r.fail((), f"name {sorted(dupes)[0]!r} is used for more than one variable")
    dyn = _mapping(r, ("dynamics",), raw["dynamics"])
    _check_keys(r, ("dynamics",), dyn, names["state"])
    for s in names["state"]:
        if s not in dyn:
            raise r.fail(("dynamics",), f"missing dynamics for state variable '{s}'")
        if isinstance(dyn[s], bool) or not isinstance(dyn[s], str | int | float):
            raise r.fail(("dynamics", s), f"expected an expression, got {_kind(dyn[s])}")
    dynamics = tuple((s, str(dyn[s])) for s in names["state"])
    tau = _number(r, ("tau",), raw["tau"])
    if tau <= 0:
        raise r.fail(("tau",), f"the sampling period must be > 0, got {tau:g}")
    workspace = _workspace(r, raw["workspace"], state)
    spec = _spec(r, raw["spec"], workspace)
    routing_raw = _mapping(r, ("routing",), raw.get("routing") or {})
    _check_keys(r, ("routing",), routing_raw, list(_SCHEMA["routing"]))
    penalty = _number(r, ("routing", "obstacle_penalty"), routing_raw.get("obstacle_penalty", 0))
    if penalty < 0:
        raise r.fail(("routing", "obstacle_penalty"), "expected a penalty >= 0")
    synthesis = _synthesis(r, raw.get("synthesis"), names, workspace)
    sim_raw = _mapping(r, ("simulation",), raw.get("simulation") or {})
    _check_keys(r, ("simulation",), sim_raw, list(_SCHEMA["simulation"]))
    simulation = SimulationConfig(
        seed=_integer(r, ("simulation", "seed"), sim_raw.get("seed", 0), minimum=0),
        cycles=_integer(r, ("simulation", "cycles"), sim_raw.get("cycles", 2)),
        runs=_integer(r, ("simulation", "runs"), sim_raw.get("runs", 100)),
    )
    # Dynamics: parse now, so that an unknown symbol or a non-C^1 function is bad input.
    from .dynamics import Dynamics

    try:
        Dynamics.from_expressions(names["state"], names["input"], names["disturbance"],
                                  dict(dynamics))
    except ProblemFileError as err:
        fld = err.field or "dynamics"
        fpath = tuple(fld.split("."))
        raise ProblemFileError(err.reason, file=file, line=r.line(fpath), field=fld) from err
    except InputError as err:
        raise r.fail(("dynamics",), str(err)) from err

    return Problem(
        name=name,
        path=file or "<string>",
        state=state,
        inputs=inputs,
        disturbance=disturbance,
        dynamics=dynamics,
        tau=tau,
        workspace=workspace,
        spec=spec,
        routing=RoutingConfig(penalty),
        synthesis=synthesis,
        simulation=simulation,
    )


def load_problem(path: str | Path) -> Problem:
    """Read and validate a problem file.

    Parameters
    ----------
    path : str or Path
        The YAML problem file.

    Returns
    -------
    Problem

    Raises
    ------
    ProblemFileError
        If the file is missing or invalid (the message names file, line and field).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise ProblemFileError("no such file", file=str(path)) from err
    except (OSError, UnicodeDecodeError) as err:
        raise ProblemFileError(f"cannot read: {err}", file=str(path)) from err
    return parse_problem(text, file=str(path))
