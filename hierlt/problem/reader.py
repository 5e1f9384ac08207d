"""The problem-file reader: YAML text to a validated :class:`~hierlt.problem.Problem`.

Every error is a :class:`~hierlt.errors.ProblemFileError` naming the file, the
line and the field. The defaults, the allowed keys and the choices of every
option section come from the dataclasses in :mod:`hierlt.problem.model`.
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
import unicodedata
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..errors import FormulaSyntaxError, InputError, ProblemFileError
from ..limits import check_memory
from .cells import memory_estimate, read_workspace
from .fields import (
    MAX_INTEGER,
    MAX_MAGNITUDE,
    Reader,
    boolean,
    check_keys,
    choice,
    integer,
    interval,
    kind,
    mapping,
    name,
    number,
)
from .model import (
    OPTION_SECTIONS,
    Problem,
    RoutingConfig,
    SimulationConfig,
    Spec,
    StateVar,
    SynthesisConfig,
    build_dynamics,
    file_key,
    file_keys,
)

__all__ = ["parse_problem", "load_problem"]
_SAFE_NAME = re.compile(r"^\w[\w.\-]{0,99}$")


# ---------------------------------------------------------------------------
# Option sections, read from their dataclasses
# ---------------------------------------------------------------------------

def _lookup(raw: Any, key: str) -> Any:
    for part in key.split("."):
        if not isinstance(raw, Mapping):
            return None
        raw = raw.get(part)
    return raw


def _by_type(r: Reader, fpath: tuple[Any, ...], value: Any, f: dataclasses.Field,
             hint: Any) -> Any:
    """Validate one scalar option by its annotation and ``metadata`` bounds."""
    args = typing.get_args(hint)
    if typing.get_origin(hint) is typing.Literal:
        return choice(r, fpath, value, args)
    if type(None) in args:  # ``int | None``: None is the default, so the value is an int
        hint = next(a for a in args if a is not type(None))
    if hint is bool:
        return boolean(r, fpath, value)
    if hint is int:
        return integer(r, fpath, value, minimum=f.metadata.get("minimum", 1),
                       maximum=f.metadata.get("maximum", MAX_INTEGER))
    if hint is float:
        out = number(r, fpath, value, magnitude=f.metadata.get("maximum", MAX_MAGNITUDE))
        if out < f.metadata.get("minimum", 0):
            raise r.fail(fpath, f"expected a value >= {f.metadata.get('minimum', 0):g}")
        return out
    raise AssertionError(f"no reader for {f.name}: {hint}")


def read_options(r: Reader, section: str, raw: Any,
                 custom: Mapping[str, Callable[[tuple[Any, ...], Any], Any]]) -> Any:
    """Build an option dataclass: file keys, defaults and choices from its fields.

    ``custom`` maps a field name to a reader ``(path, value) -> value`` for fields that
    are not scalars. A missing or empty value takes the field's default, except for a
    field without one.
    """
    cls = OPTION_SECTIONS[section]
    path = (section,)
    raw = mapping(r, path, {} if raw is None else raw)
    check_keys(r, path, raw, file_keys(cls))
    hints = typing.get_type_hints(cls)
    values = {}
    for f in dataclasses.fields(cls):
        key = file_key(f)
        if "." in key:  # a nested mapping: check its keys once
            outer = key.split(".")[0]
            inner = [file_key(g).split(".", 1)[1] for g in dataclasses.fields(cls)
                     if file_key(g).startswith(outer + ".")]
            check_keys(r, (*path, outer), mapping(r, (*path, outer), raw.get(outer) or {}),
                       inner)
        value, fpath = _lookup(raw, key), (*path, *key.split("."))
        if value is None:
            if f.default is dataclasses.MISSING:
                raise r.fail(path, f"missing '{key}'")
            continue
        if f.name in custom:
            values[f.name] = custom[f.name](fpath, value)
        else:
            values[f.name] = _by_type(r, fpath, value, f, hints[f.name])
    return cls(**values)


def _pair_list(r: Reader, path: tuple[Any, ...], raw: Any,
               regions: Sequence[str]) -> tuple[tuple[str, str], ...]:
    if not isinstance(raw, list):
        raise r.fail(path, "expected a list of [a, b] region pairs")
    out = []
    for k, pair in enumerate(raw):
        if not isinstance(pair, list) or len(pair) != 2:
            raise r.fail((*path, k), f"expected a pair [a, b], got {pair!r}"[:200])
        for i, region in enumerate(pair):
            if region not in regions:
                raise r.fail((*path, k, i), f"'{region}' is not a region ({', '.join(regions)})")
        out.append((str(pair[0]), str(pair[1])))
    return tuple(out)


def _formula(r: Reader, path: tuple[Any, ...], formula: Any, regions: Sequence[str]) -> str:
    if not isinstance(formula, str) or not formula.strip():
        raise r.fail(path, "expected an LTL formula as a string")
    from ..ltl import parse  # local: the LTL package is heavier than the schema

    try:
        aps = parse(formula).props()
    except FormulaSyntaxError as err:
        raise ProblemFileError(str(err), file=r.file, line=r.line(path),
                               field="spec.formula") from err
    unknown = sorted(set(aps) - set(regions))
    if unknown:
        raise r.fail(path, f"proposition {', '.join(unknown)} is not a region "
                           f"(regions: {', '.join(regions)})")
    return formula


def _spec(r: Reader, raw: Any, regions: Sequence[str]) -> Spec:
    def start(path: tuple[Any, ...], value: Any) -> str:
        if value not in regions:
            raise r.fail(path, f"start '{value}' is not a region ({', '.join(regions)})")
        return value

    def transitions(path: tuple[Any, ...], value: Any) -> Any:
        if isinstance(value, str):
            return choice(r, path, value, ("all", "auto"))
        return _pair_list(r, path, value, regions)

    if isinstance(raw, dict) and "start" not in raw and "formula" in raw:
        raise r.fail(("spec",), "missing 'start' (the region the system starts in)")
    return read_options(r, "spec", raw, {
        "formula": lambda p, v: _formula(r, p, v, regions),
        "start": start,
        "transitions": transitions,
        "exclude": lambda p, v: _pair_list(r, p, v, regions),
    })


def _no_next_with_areas(r: Reader, formula: str, workspace: Any) -> None:
    """A region of several cells makes the robot repeat its letter a varying number of
    times: only formulas without X (stutter-invariant) are planned right then."""
    big = [n for n, area in workspace.areas if len(area) > 1]
    if big:
        from ..ltl import parse

        if any(f.op == "X" for f in parse(formula).subformulas()):
            raise r.fail(("spec", "formula"), f"X (next) is not allowed with a region of "
                                              f"several cells ({big[0]}): the robot spends a "
                                              f"varying number of steps in it")


def _values(r: Reader, path: tuple[Any, ...], raw: Any, names: Sequence[str]) -> tuple:
    raw = mapping(r, path, raw)
    check_keys(r, path, raw, list(names))
    return tuple((k, number(r, (*path, k), v)) for k, v in raw.items())


def _synthesis(r: Reader, raw: Any, names: Mapping[str, Sequence[str]],
               dims: Sequence[str]) -> SynthesisConfig:
    def initial_split(path: tuple[Any, ...], value: Any) -> tuple[tuple[str, int], ...]:
        value = mapping(r, path, value)
        check_keys(r, path, value, list(names["state"]))
        for k in value:
            if k in dims:
                raise r.fail((*path, k), f"'{k}' is a workspace dimension; its cells are set "
                                         f"by workspace.cells")
        return tuple((k, integer(r, (*path, k), v)) for k, v in value.items())

    def margin(path: tuple[Any, ...], value: Any) -> tuple[tuple[str, float], ...]:
        if not isinstance(value, dict):  # one number for every workspace dimension
            value = {d: value for d in dims}
        return _bounds(r, path, value, dims)

    return read_options(r, "synthesis", raw, {
        "initial_split": initial_split,
        "reorient_input": lambda p, v: _values(r, p, v, names["input"]),
        "reorient_disturbance": lambda p, v: _values(r, p, v, names["disturbance"]),
        "margin": margin,
        "measurement_error": lambda p, v: _bounds(r, p, v, names["state"]),
    })


def _bounds(r: Reader, path: tuple[Any, ...], raw: Any,
            names: Sequence[str]) -> tuple[tuple[str, float], ...]:
    """A mapping of some of ``names`` to numbers >= 0."""
    out = _values(r, path, raw, names)
    for k, v in out:
        if v < 0:
            raise r.fail((*path, k), f"expected a value >= 0, got {v:g}")
    return out


# ---------------------------------------------------------------------------
# Variables
# ---------------------------------------------------------------------------

def _state(r: Reader, raw: Any) -> tuple[StateVar, ...]:
    raw = mapping(r, ("state",), raw)
    if not raw:
        raise r.fail(("state",), "needs at least one state variable")
    out = []
    for key, spec in raw.items():
        path = ("state", key)
        name(r, path, key)
        spec = mapping(r, path, spec)
        check_keys(r, path, spec, ("range", "periodic"))
        if "range" not in spec:
            raise r.fail(path, "missing 'range: [lo, hi]'")
        lo, hi = interval(r, (*path, "range"), spec["range"])
        if lo >= hi:
            raise r.fail((*path, "range"), f"range [{lo:g}, {hi:g}] must have lo < hi")
        periodic = boolean(r, (*path, "periodic"), spec.get("periodic", False))
        out.append(StateVar(key, lo, hi, periodic))
    return tuple(out)


def _inputs(r: Reader, raw: Any) -> tuple[tuple[str, tuple[float, ...]], ...]:
    raw = mapping(r, ("input",), raw)
    if not raw:
        raise r.fail(("input",), "needs at least one input variable")
    out = []
    for key, values in raw.items():
        path = ("input", key)
        name(r, path, key)
        if not isinstance(values, list) or not values:
            raise r.fail(path, "expected a non-empty list of input values")
        vals = tuple(number(r, (*path, i), v) for i, v in enumerate(values))
        if len(set(vals)) != len(vals):
            raise r.fail(path, "input values must be distinct")
        out.append((key, vals))
    return tuple(out)


def _disturbance(r: Reader, raw: Any) -> tuple[tuple[str, float, float], ...]:
    if raw is None:
        return ()
    raw = mapping(r, ("disturbance",), raw)
    out = []
    for key, rng in raw.items():
        name(r, ("disturbance", key), key)
        lo, hi = interval(r, ("disturbance", key), rng)
        out.append((key, lo, hi))
    return tuple(out)


def _dynamics(r: Reader, raw: Any, names: Mapping[str, Sequence[str]]) -> tuple:
    dyn = mapping(r, ("dynamics",), raw)
    check_keys(r, ("dynamics",), dyn, names["state"])
    for s in names["state"]:
        if s not in dyn:
            raise r.fail(("dynamics",), f"missing dynamics for state variable '{s}'")
        if isinstance(dyn[s], bool) or not isinstance(dyn[s], str | int | float):
            raise r.fail(("dynamics", s), f"expected an expression, got {kind(dyn[s])}")
    dynamics = tuple((s, str(dyn[s])) for s in names["state"])
    # Parse now (and cache), so that an unknown symbol or a non-C^1 function is bad input.
    try:
        build_dynamics(tuple(names["state"]), tuple(names["input"]),
                       tuple(names["disturbance"]), dynamics)
    except ProblemFileError as err:
        fld = err.field or "dynamics"
        raise ProblemFileError(err.reason, file=r.file, line=r.line(tuple(fld.split("."))),
                               field=fld) from err
    except InputError as err:
        raise r.fail(("dynamics",), str(err)) from err
    return dynamics


# ---------------------------------------------------------------------------
# The file
# ---------------------------------------------------------------------------

def _top_keys() -> tuple[tuple[str, ...], tuple[str, ...]]:
    fields = [f for f in dataclasses.fields(Problem) if file_key(f)]
    return (tuple(file_key(f) for f in fields),
            tuple(file_key(f) for f in fields if f.metadata.get("required")))


def _problem_name(r: Reader, value: Any) -> str:
    ok = isinstance(value, str) and _SAFE_NAME.match(value) and "." not in value[:1]
    if not ok or unicodedata.normalize("NFKC", value) != value:
        raise r.fail(("name",), f"expected a name usable as a folder, without '/' (letters, "
                                f"digits, '_', '-', '.', not starting with '.'), got "
                                f"{value!r}"[:200])
    return value


def parse_problem(text: str, *, file: str | None = None,
                  max_memory: int | None = None) -> Problem:
    """Validate problem-file text and build a :class:`Problem`.

    Parameters
    ----------
    text : str
        YAML text of the problem file.
    file : str, optional
        File name used in error messages.
    max_memory : int, optional
        Memory budget in bytes for the estimate of what the problem needs
        (default :func:`hierlt.limits.default_max_memory`).

    Raises
    ------
    ProblemFileError
        On any schema violation, naming the field and the line.
    BudgetExceeded
        If the estimated memory of the problem is over ``max_memory``.
    """
    r = Reader(text, file)
    raw = r.data
    if not isinstance(raw, dict):
        raise ProblemFileError("expected a mapping of sections at the top level", file=file,
                               line=1)
    keys, required = _top_keys()
    check_keys(r, (), raw, keys)
    for key in required:
        if key not in raw:
            raise r.fail((), f"missing required section '{key}'")
    problem_name = _problem_name(r, raw["name"])
    state = _state(r, raw["state"])
    inputs = _inputs(r, raw["input"])
    disturbance = _disturbance(r, raw.get("disturbance"))
    names = {"state": [s.name for s in state], "input": [n for n, _ in inputs],
             "disturbance": [n for n, _, _ in disturbance]}
    every = names["state"] + names["input"] + names["disturbance"]
    dupes = {n for n in every if every.count(n) > 1}
    if dupes:
        raise r.fail((), f"name {sorted(dupes)[0]!r} is used for more than one variable")
    tau = number(r, ("tau",), raw["tau"])
    if tau <= 0:
        raise r.fail(("tau",), f"the sampling period must be > 0, got {tau:g}")
    workspace = read_workspace(r, raw["workspace"], state, max_memory)
    spec = _spec(r, raw["spec"], workspace.region_names)
    _no_next_with_areas(r, spec.formula, workspace)
    routing = read_options(r, "routing", raw.get("routing"), {})
    synthesis = _synthesis(r, raw.get("synthesis"), names, workspace.dims)
    simulation = read_options(r, "simulation", raw.get("simulation"), {
        "measurement_noise": lambda p, v: _bounds(r, p, v, names["state"])})
    split = dict(synthesis.initial_split)
    estimate, part = memory_estimate(
        workspace.cells, len(workspace.obstacles), [len(v) for _, v in inputs], len(state),
        len(disturbance), math.prod(split.values()))
    check_memory(estimate, f"{file or 'the problem'}: {part}", max_memory)
    dynamics = _dynamics(r, raw["dynamics"], names)
    assert isinstance(routing, RoutingConfig) and isinstance(simulation, SimulationConfig)
    return Problem(name=problem_name, path=file or "<string>", state=state, inputs=inputs,
                   disturbance=disturbance, dynamics=dynamics, tau=tau, workspace=workspace,
                   spec=spec, routing=routing, synthesis=synthesis, simulation=simulation)


def load_problem(path: str | Path, *, max_memory: int | None = None) -> Problem:
    """Read and validate a problem file.

    Parameters
    ----------
    path : str or Path
        The YAML problem file.
    max_memory : int, optional
        Memory budget in bytes (see :func:`parse_problem`).

    Returns
    -------
    Problem

    Raises
    ------
    ProblemFileError
        If the file is missing or invalid (the message names file, line and field).
    BudgetExceeded
        If the problem would not fit the memory budget.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise ProblemFileError("no such file", file=str(path)) from err
    except (OSError, UnicodeDecodeError) as err:
        raise ProblemFileError(f"cannot read: {err}", file=str(path)) from err
    return parse_problem(text, file=str(path), max_memory=max_memory)
