"""Encoders and decoders of the artifact group types, registered per ``encoding-type``.

The layouts are declared in :mod:`hierlt.artifacts.layouts`; this module adds
the conversions between those groups and the objects of the stages, so that
the file format has one owner. The object classes are imported inside the
functions: the stages import this package, not the other way round.

The root codecs of the four stage files encode a ``(result, problem)`` pair
(the problem supplies the settings a file records; ``sim.h5`` needs none) and
decode to the result:

==========================  =====================================================
``hierlt.plan``             :class:`~hierlt.pipeline.PlanResult` (``plan.h5``)
``hierlt.route``            :class:`~hierlt.pipeline.RouteSet` (``route.h5``)
``hierlt.synth``            :class:`~hierlt.synth.SynthesisResult` (``synth.h5``)
``hierlt.sim``              :class:`~hierlt.sim.SimulationResult` (``sim.h5``)
==========================  =====================================================

Inner codecs, shared by ``synth.h5`` and the checkpoints: ``hierlt.synth.steps``
(a route's list of :class:`~hierlt.synth.StepController`), ``hierlt.synth.route`` (a
``(RouteResult, Certificate or None)`` pair), ``hierlt.synth.routes`` (a dict of
those) and ``hierlt.checkpoint.state`` (a :class:`~hierlt.synth.RefinerState`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from . import layouts as _layouts  # noqa: F401  (declares the types first)
from .codec import lookup

__all__ = ["route_tree", "route_from_tree", "steps_tree", "steps_from_tree"]


def _strs(values: Any) -> np.ndarray:
    return np.array([str(v) for v in values], dtype=object)


def _groups(tree: Mapping[str, Any]) -> dict[str, Any]:
    """The child groups of a read group (decoded or not): its members that are neither
    attributes nor datasets."""
    return {k: v for k, v in tree.items()
            if not isinstance(v, str | int | float | bool | list | np.ndarray)}


def _codec(encoding_type: str, encode: Callable[[Any], dict[str, Any]],
           decode: Callable[[Mapping[str, Any]], Any]) -> None:
    codec = lookup(encoding_type)     # declared, with its version, in .layouts
    if codec is None or codec.encoding_type != encoding_type:
        raise ValueError(f"{encoding_type} has no layout in hierlt.artifacts.layouts")
    codec.encode, codec.decode = encode, decode


# -- plan.h5 ---------------------------------------------------------------

def _plan_tree(value: tuple[Any, Any]) -> dict[str, Any]:
    res, problem = value
    p = res.plan
    tree: dict[str, Any] = {
        "plan": {"encoding-type": "hierlt.plan.lasso", "formula": problem.spec.formula,
                 "start": problem.spec.start, "beta": problem.spec.beta, "cost": p.cost,
                 "prefix_cost": p.prefix_cost, "suffix_cost": p.suffix_cost,
                 "seconds": res.seconds,
                 "prefix": _strs(p.prefix), "suffix": _strs(p.suffix),
                 "pairs": _strs([x for ab in p.pairs for x in ab]).reshape(-1, 2)},
        "automaton": {"encoding-type": "hierlt.plan.automaton", "backend": res.backend,
                      "states": res.automaton_states, "hoa": res.hoa},
        "product": {"encoding-type": "hierlt.plan.product", "states": p.product_states,
                    "edges": p.product_edges},
    }
    if res.roi is not None:
        e = res.roi.edges
        tree["roi"] = {"encoding-type": "hierlt.plan.roi",
                       "src": _strs([x.src for x in e]), "dst": _strs([x.dst for x in e]),
                       "weight": np.array([x.weight for x in e], dtype=float),
                       "gap": np.array([x.gap for x in e], dtype=np.int64),
                       "dropped": [list(x) for x in res.roi.dropped],
                       "unreachable": [list(x) for x in res.roi.unreachable]}
    return tree


def _plan_from(tree: Mapping[str, Any]) -> Any:
    from ..pipeline import PlanResult
    from ..planning import Plan

    p = tree["plan"]
    pairs = tuple((str(a), str(b)) for a, b in np.asarray(p["pairs"]).reshape(-1, 2))
    lasso = Plan(tuple(map(str, p["prefix"])), tuple(map(str, p["suffix"])), float(p["cost"]),
                 float(p["prefix_cost"]), float(p["suffix_cost"]), pairs,
                 int(tree["product"]["states"]), int(tree["product"]["edges"]))
    a = tree["automaton"]
    return PlanResult(lasso, str(a["backend"]), str(a["hoa"]), int(a["states"]), None,
                      float(p.get("seconds", 0.0)))


# -- route.h5 --------------------------------------------------------------

def _route_set_tree(value: tuple[Any, Any]) -> dict[str, Any]:
    rs, problem = value
    return {"routes": {"encoding-type": "hierlt.route.set",
                       "dims": list(problem.workspace.dims),
                       **{name: {"encoding-type": "hierlt.route.route", "cells": cells,
                                 "src": name.split("->")[0], "dst": name.split("->")[1],
                                 "cost": rs.costs.get(name, float(len(cells) - 1))}
                          for name, cells in rs.routes.items()}},
            "seconds": rs.seconds}


def _route_set_from(tree: Mapping[str, Any]) -> Any:
    from ..pipeline import RouteSet

    groups = _groups(tree["routes"])
    return RouteSet({k: np.asarray(v["cells"], dtype=np.int64) for k, v in groups.items()},
                    {k: float(v["cost"]) for k, v in groups.items()},
                    float(tree.get("seconds", 0.0)))


# -- synth.h5 and the checkpoints ------------------------------------------

#: The per-symbol arrays of a step, with the dtypes they are stored in; the first four are
#: (N, n), the others (N,). In memory they are float64, bool or int64.
_SYMBOL_DTYPES = {"lower": np.float64, "upper": np.float64, "level": np.int8,
                  "index": np.int64, "depth": np.int16, "valid": np.bool_, "control": np.int32}
_WIDE = ("lower", "upper", "level", "index")


def _in_memory(dtype: Any) -> Any:
    """The dtype a stored symbol array is decoded to: float64, bool or int64."""
    return {"f": np.float64, "b": np.bool_}.get(np.dtype(dtype).kind, np.int64)


def steps_tree(steps: Sequence[Any], n: int | None = None, w: int | None = None
               ) -> dict[str, Any]:
    """The ``hierlt.synth.steps`` group of a route's step controllers (docs/artifacts.md).

    The steps are packed: the symbols of step k are rows ``start[k]:start[k+1]`` of
    one dataset per field, so that a route is a dozen datasets, not seven per step.

    Parameters
    ----------
    steps : sequence of StepController
        S steps, with ``N_k`` symbols of dimension n each.
    n, w : int, optional
        The state and workspace dimensions; needed only when ``steps`` is empty.

    Returns
    -------
    dict
        ``cell`` (S, w), ``margin`` (S,), ``start`` (S+1,), and the symbols' ``lower``,
        ``upper``, ``level``, ``index`` (N, n), ``depth``, ``valid``, ``control`` (N,),
        with N the sum of the ``N_k``.
    """
    if steps:
        n, w = steps[0].lower.shape[1], len(steps[0].cell)
    elif n is None or w is None:
        raise ValueError("the state and workspace dimensions are needed to encode a route "
                         "without steps")
    return {"encoding-type": "hierlt.synth.steps",
            "cell": np.array([s.cell for s in steps], dtype=np.int64).reshape(len(steps), w),
            "margin": np.array([s.margin for s in steps], dtype=np.float64),
            **_pack([{key: getattr(s, key) for key in _SYMBOL_DTYPES} for s in steps],
                    _SYMBOL_DTYPES, n)}


def _pack(steps: Sequence[Mapping[str, Any]], dtypes: Mapping[str, Any], n: int
          ) -> dict[str, np.ndarray]:
    """The symbols of steps, each a mapping of field to array, packed: ``start`` (S+1,),
    the row of each step's first symbol, and one array per field of ``dtypes`` (N, n)
    or (N,), with the dtype given."""
    out = {"start": np.concatenate([[0], np.cumsum([len(st["valid"]) for st in steps],
                                                   dtype=np.int64)]).astype(np.int64)}
    for key, dtype in dtypes.items():
        parts: list[np.ndarray] = [np.asarray(st[key], dtype=dtype) for st in steps]
        out[key] = np.concatenate(parts) if parts else \
            np.zeros((0, n) if key in _WIDE else 0, dtype=dtype)
    return out


def _unpack(tree: Mapping[str, Any], dtypes: Mapping[str, Any]) -> list[dict[str, np.ndarray]]:
    """Inverse of :func:`_pack`: per step, its rows ``start[k]:start[k+1]`` of each field
    of ``dtypes``, decoded to float64, bool or int64 (views of one array per field)."""
    start = np.asarray(tree["start"], np.int64)
    fields = {key: np.asarray(tree[key], _in_memory(dtype)) for key, dtype in dtypes.items()}
    return [{key: a[start[k]:start[k + 1]] for key, a in fields.items()}
            for k in range(len(start) - 1)]


def steps_from_tree(tree: Mapping[str, Any]) -> list[Any]:
    """Inverse of :func:`steps_tree`: the list of :class:`~hierlt.synth.StepController`
    (their arrays are views of the group's datasets)."""
    from ..synth.partition import StepController

    return [StepController(tuple(int(c) for c in cell), **symbols, margin=float(margin))
            for cell, margin, symbols in zip(np.asarray(tree["cell"]), tree["margin"],
                                             _unpack(tree, _SYMBOL_DTYPES), strict=True)]


def route_tree(r: Any, cert: Any = None, n: int | None = None) -> dict[str, Any]:
    """The ``hierlt.synth.route`` group of one route's result and certificate (``n``, the
    state dimension, is needed only for a route without steps)."""
    return {
        "encoding-type": "hierlt.synth.route",
        "route": np.asarray(r.route, dtype=np.int64),
        "success": bool(r.success), "status": r.status, "message": r.message,
        "iterations": int(r.iterations), "reach_pairs": int(r.reach_pairs),
        "seconds": float(r.seconds), "empty_steps": [int(k) for k in r.empty_steps],
        "alternative": int(r.alternative),
        "certificate_ok": bool(cert.ok) if cert else False,
        "certificate_checked": int(cert.checked) if cert else 0,
        "certificate_message": cert.message if cert else "not certified",
        "steps": steps_tree(r.steps, n, np.shape(r.route)[1]),
    }


def route_from_tree(g: Mapping[str, Any]) -> tuple[Any, Any]:
    """Inverse of :func:`route_tree`: ``(RouteResult, Certificate or None)``."""
    from ..synth.certificate import Certificate
    from ..synth.refine import RouteResult

    steps = g["steps"]
    if not isinstance(steps, list):         # a tree not decoded from the leaves up
        steps = steps_from_tree(steps)
    res = RouteResult(np.asarray(g["route"], np.int64), steps, bool(g["success"]),
                      str(g["status"]), str(g["message"]), int(g["iterations"]),
                      int(g["reach_pairs"]), float(g["seconds"]),
                      tuple(int(k) for k in g.get("empty_steps", ())),
                      int(g.get("alternative", 0)))
    cert = None
    if g["success"]:
        cert = Certificate(bool(g["certificate_ok"]), int(g["certificate_checked"]),
                           0 if g["certificate_ok"] else 1, str(g["certificate_message"]))
    return res, cert


def _routes_tree(value: tuple[Any, int]) -> dict[str, Any]:
    res, n = value
    return {"encoding-type": "hierlt.synth.routes",
            **{name: route_tree(r, res.certificates.get(name), n)
               for name, r in res.routes.items()}}


def _routes_from(tree: Mapping[str, Any]) -> dict[str, tuple[Any, Any]]:
    return _groups(tree)     # the route groups, decoded already


def _synth_tree(value: tuple[Any, Any]) -> dict[str, Any]:
    res, problem = value
    cfg = problem.synthesis
    return {
        "inputs": {"encoding-type": "hierlt.synth.inputs", "names": list(problem.input_names),
                   "values": problem.input_values},
        "state": {"encoding-type": "hierlt.synth.state", "names": list(problem.state_names),
                  "lower": problem.state_lower, "upper": problem.state_upper,
                  "periodic": problem.periodic.astype(np.bool_)},
        "config": {"encoding-type": "hierlt.synth.config", "valid_set": cfg.valid_set,
                   "split": cfg.split, "workspace_dims": list(problem.workspace.dims),
                   "tau": problem.tau, "intersample": cfg.intersample,
                   "lookahead": cfg.lookahead},
        "routes": _routes_tree((res, len(problem.state_names))),
        "seconds": float(res.seconds),
    }


def _synth_from(tree: Mapping[str, Any]) -> Any:
    from ..synth.parallel import SynthesisResult

    routes = tree["routes"]
    return SynthesisResult({name: r for name, (r, _) in routes.items()},
                           {name: c for name, (_, c) in routes.items() if c is not None},
                           float(tree.get("seconds", 0.0)))


#: The per-step counters of a checkpointed :class:`~hierlt.synth.RefinerState`, and its
#: per-symbol arrays with the dtypes they are stored in.
_STATE_COUNTERS = ("refinements", "touched", "version")
_STATE_ARRAYS = {key: _SYMBOL_DTYPES[key] for key in ("level", "index", "depth", "valid", "control")}


def _state_tree(state: Any) -> dict[str, Any]:
    """The ``hierlt.checkpoint.state`` group; its steps packed as in ``hierlt.synth.steps``
    (the symbols of step k are rows ``start[k]:start[k+1]``)."""
    steps = state.steps
    packed = {"encoding-type": "hierlt.checkpoint.state.steps",
              **{key: np.array([int(st[key]) for st in steps], dtype=np.int64)
                 for key in _STATE_COUNTERS},
              **_pack(steps, _STATE_ARRAYS, np.shape(steps[0]["level"])[1] if steps else 0)}
    return {"route": state.route, "k": state.k, "iterations": state.iterations,
            "clock": state.clock, "reach_pairs": state.reach_pairs, "seconds": state.seconds,
            "steps": packed}


def _state_from(tree: Mapping[str, Any]) -> Any:
    from ..synth.result import RefinerState

    g = tree["steps"]
    steps = [{**symbols, **{key: int(g[key][k]) for key in _STATE_COUNTERS}}
             for k, symbols in enumerate(_unpack(g, _STATE_ARRAYS))]
    return RefinerState(np.asarray(tree["route"]), int(tree["k"]), int(tree["iterations"]),
                        int(tree["clock"]), int(tree["reach_pairs"]), float(tree["seconds"]),
                        steps)


# -- sim.h5 ----------------------------------------------------------------

def _sim_tree(value: tuple[Any, Any]) -> dict[str, Any]:
    res = value[0]
    n = len(res.state_names)
    v = res.violations
    tree: dict[str, Any] = {
        "simulation": {
            "encoding-type": "hierlt.sim.summary", "success": bool(res.success),
            "status": res.status, "message": res.message, "formula": res.formula,
            "seed": int(res.seed), "cycles": int(res.cycles), "runs": len(res.runs),
            "tau": float(res.tau), "dense_dt": float(res.dense_dt),
            "valid_set": res.valid_set, "intersample": bool(res.intersample),
            "state_names": list(res.state_names), "input_names": list(res.input_names),
            "seconds": float(res.seconds),
            "measurement_noise": [float(x) for x in res.measurement_noise] or [0.0] * n,
            "adversarial": bool(res.adversarial),
        },
        "mission": {
            "encoding-type": "hierlt.sim.mission",
            "routes": _strs(res.mission),
            "leg_steps": np.array(res.leg_steps, dtype=np.int64),
            "prefix_legs": int(res.prefix_legs),
            "prefix": list(res.prefix), "suffix": list(res.suffix),
            "sample_leg": res.sample_leg, "sample_step": res.sample_step,
        },
        "counts": {"encoding-type": "hierlt.sim.counts", **res.counts.as_dict()},
        "violations": {
            "encoding-type": "hierlt.sim.violations",
            "run": np.array([x.run for x in v], dtype=np.int64),
            "kind": _strs(x.kind for x in v),
            "leg": np.array([x.leg for x in v], dtype=np.int64),
            "route": _strs(x.route for x in v),
            "step": np.array([x.step for x in v], dtype=np.int64),
            "time": np.array([x.time for x in v], dtype=float),
            "state": np.array([x.state for x in v], dtype=float).reshape(len(v), n),
            "message": _strs(x.message for x in v),
        },
        "runs": {"encoding-type": "hierlt.sim.runs",
                 **{f"{r.run:04d}": _run_tree(r) for r in res.runs}},
    }
    return tree


def _run_tree(r: Any) -> dict[str, Any]:
    return {
        "encoding-type": "hierlt.sim.run", "run": int(r.run), "ok": bool(r.ok),
        "completed": bool(r.completed),
        "times": r.times, "states": r.states,
        "sample_times": r.sample_times, "samples": r.samples,
        "controls": r.controls.astype(np.int64), "inputs": r.inputs,
        "leg": r.leg.astype(np.int64), "step": r.step.astype(np.int64),
        "labels": _strs(r.labels),
        "reorient": {
            "encoding-type": "hierlt.sim.reorient",
            "sample": r.reorient_sample.astype(np.int64), "time": r.reorient_time,
            "duration": r.reorient_duration, "before": r.reorient_before,
            "after": r.reorient_after, "input": r.reorient_input.astype(np.int64),
        },
    }


def _run_from(g: Mapping[str, Any], n: int) -> Any:
    from ..sim.result import RunTrace

    ro = g["reorient"]
    return RunTrace(
        int(g["run"]), bool(g["ok"]), bool(g["completed"]),
        np.asarray(g["times"], float), np.asarray(g["states"], float).reshape(-1, n),
        np.asarray(g["sample_times"], float), np.asarray(g["samples"], float).reshape(-1, n),
        np.asarray(g["controls"], np.int64),
        np.asarray(g["inputs"], float).reshape(len(g["controls"]), -1),
        np.asarray(g["leg"], np.int64), np.asarray(g["step"], np.int64),
        tuple(str(x) for x in g["labels"]),
        np.asarray(ro["sample"], np.int64), np.asarray(ro["time"], float),
        np.asarray(ro["duration"], float), np.asarray(ro["before"], float).reshape(-1, n),
        np.asarray(ro["after"], float).reshape(-1, n), np.asarray(ro["input"], np.int64))


def _sim_from(tree: Mapping[str, Any]) -> Any:
    from ..sim.result import SimulationCounts, SimulationResult, Violation

    s, m = tree["simulation"], tree["mission"]
    n = len(s["state_names"])
    names = SimulationCounts().as_dict()
    counts = SimulationCounts(**{k: int(v) for k, v in tree["counts"].items() if k in names})
    vt = tree["violations"]
    states = np.asarray(vt["state"], float).reshape(-1, n)
    violations = tuple(
        Violation(int(vt["run"][i]), str(vt["kind"][i]), int(vt["leg"][i]), str(vt["route"][i]),
                  int(vt["step"][i]), float(vt["time"][i]), states[i], str(vt["message"][i]))
        for i in range(len(vt["run"])))
    runs = _groups(tree["runs"])
    return SimulationResult(
        bool(s["success"]), str(s["status"]), str(s["message"]), counts,
        tuple(_run_from(runs[key], n) for key in sorted(runs)), violations,
        tuple(str(x) for x in m["routes"]), tuple(int(x) for x in m["leg_steps"]),
        int(m["prefix_legs"]), tuple(m["prefix"]), tuple(m["suffix"]), str(s["formula"]),
        int(s["seed"]), int(s["cycles"]), float(s["tau"]), float(s["dense_dt"]),
        str(s["valid_set"]), bool(s["intersample"]), tuple(s["state_names"]),
        tuple(s["input_names"]), float(s.get("seconds", 0.0)),
        tuple(float(x) for x in s.get("measurement_noise", ())), bool(s.get("adversarial", False)))


_codec("hierlt.plan", _plan_tree, _plan_from)
_codec("hierlt.route", _route_set_tree, _route_set_from)
_codec("hierlt.synth", _synth_tree, _synth_from)
_codec("hierlt.sim", _sim_tree, _sim_from)
_codec("hierlt.synth.routes", _routes_tree, _routes_from)
_codec("hierlt.synth.route", lambda value: route_tree(*value), route_from_tree)
_codec("hierlt.synth.steps", steps_tree, steps_from_tree)
_codec("hierlt.checkpoint.state", _state_tree, _state_from)
