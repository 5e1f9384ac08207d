"""The declared layout of every group type of hierlt's artifacts (docs/artifacts.md).

Each :func:`~hierlt.artifacts.codec.define` call below is one row group of
the tables in docs/artifacts.md. File-wide shape symbols:

- ``M``, ``p``: inputs U_a and their dimension (``/inputs/values``, synth.h5);
- ``n``: state dimension; ``w``: workspace dimensions;
- ``K``: sampling steps of the mission, ``L`` its legs, ``V`` violations (sim.h5);
- ``E``, ``P``, ``S``, ``pairs``: plan.h5 tables.

Group-local symbols: ``R`` (cells of a route), ``N`` (symbols of a step),
``T`` (dense points of a run), ``Q`` (re-orientations of a run).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..problem.model import MAX_LOOKAHEAD
from .codec import ENCODING_VERSIONS, Attr, Data, Layout, define

__all__ = ["MAX_STEPS"]

_STR, _INT, _FLOAT, _BOOL, _LIST = Attr("str"), Attr("int"), Attr("float"), Attr("bool"), Attr("list")
_COUNT = Attr("int", min=0)
_SECONDS = Attr("float", optional=True)


def _root(kind: str, **layout: Any) -> None:
    define(f"hierlt.{kind}", ENCODING_VERSIONS[kind], Layout(**layout))


def _lower_le_upper(tree: Mapping[str, Any]) -> str | None:
    bad = np.flatnonzero(np.any(tree["lower"] > tree["upper"], axis=-1))
    return f"lower > upper at row {bad[0]}{_step_of(tree, bad[0])}" if bad.size else None


# -- plan.h5 ---------------------------------------------------------------

_root("plan", groups={"plan": "hierlt.plan.lasso", "automaton": "hierlt.plan.automaton",
                      "product": "hierlt.plan.product", "roi": "hierlt.plan.roi"},
      optional_groups=frozenset({"roi"}))
define("hierlt.plan.lasso", "1.0", Layout(
    attrs={"formula": _STR, "start": _STR, "beta": Attr("float", min=0), "cost": _FLOAT,
           "prefix_cost": _FLOAT, "suffix_cost": _FLOAT, "seconds": _SECONDS},
    datasets={"prefix": Data("str", ("P",)), "suffix": Data("str", ("S",)),
              "pairs": Data("str", ("pairs", 2))}))
define("hierlt.plan.automaton", "1.0", Layout(
    attrs={"backend": Attr("str", choices=("spot", "builtin")), "states": _COUNT, "hoa": _STR}))
define("hierlt.plan.product", "1.0", Layout(attrs={"states": _COUNT, "edges": _COUNT}))
define("hierlt.plan.roi", "1.0", Layout(
    attrs={"dropped": _LIST, "unreachable": _LIST},
    datasets={"src": Data("str", ("E",)), "dst": Data("str", ("E",)),
              "weight": Data("f", ("E",)), "gap": Data("i", ("E",), min=0)}))

# -- route.h5 --------------------------------------------------------------

_root("route", attrs={"seconds": _SECONDS}, groups={"routes": "hierlt.route.set"})
define("hierlt.route.set", "1.0", Layout(attrs={"dims": Attr("list", length="w")},
                                         children="hierlt.route.route"))
define("hierlt.route.route", "1.0", Layout(
    attrs={"src": _STR, "dst": _STR, "cost": _FLOAT},
    datasets={"cells": Data("i", ("R", "w"), min=0)}, local=("R",)))

# -- synth.h5 and the checkpoints ------------------------------------------


def _steps_fit_route(tree: Mapping[str, Any]) -> str | None:
    # A route out of a region of several cells has a step for each of its cells too
    # (hierlt.synth.steps): at least one per route step; the certificate checks the count.
    steps = len(tree["steps"]["cell"])
    r = len(tree["route"]) - 1
    if tree["success"] and steps < r:
        return f"{steps} steps for a route of {r} steps"
    return None


def _step_of(tree: Mapping[str, Any], row: int) -> str:
    """`` (step k)`` of a symbol row of a packed steps group, or nothing in another group."""
    if "start" not in tree:
        return ""
    return f" (step {int(np.searchsorted(tree['start'], row, side='right')) - 1})"


def _starts(tree: Mapping[str, Any]) -> str | None:
    start, rows = tree["start"], len(tree["valid"])
    if start[0] != 0 or start[-1] != rows:
        return f"start runs from {start[0]} to {start[-1]}, not from 0 to N = {rows}"
    bad = np.flatnonzero(np.diff(start) < 0)
    return f"start decreases after step {bad[0]}" if bad.size else None


def _controls_valid(tree: Mapping[str, Any]) -> str | None:
    bad = np.flatnonzero(tree["valid"] & (tree["control"] < 0))
    return f"valid symbol {bad[0]}{_step_of(tree, bad[0])} has no control" if bad.size else None


_root("synth", attrs={"seconds": _SECONDS},
      groups={"inputs": "hierlt.synth.inputs", "state": "hierlt.synth.state",
              "config": "hierlt.synth.config", "routes": "hierlt.synth.routes"})
define("hierlt.synth.inputs", "1.0", Layout(
    attrs={"names": Attr("list", length="p")},
    datasets={"values": Data("f", ("M", "p"), finite=True)}))
define("hierlt.synth.state", "1.0", Layout(
    attrs={"names": Attr("list", length="n")},
    datasets={"lower": Data("f", ("n",), finite=True), "upper": Data("f", ("n",), finite=True),
              "periodic": Data("b", ("n",))},
    checks=(_lower_le_upper,)))
define("hierlt.synth.config", "1.0", Layout(
    attrs={"valid_set": Attr("str", choices=("projection", "full")),
           "split": Attr("str", choices=("all", "longest")),
           "workspace_dims": Attr("list", length="w"), "tau": Attr("float", min=1e-300),
           "intersample": _BOOL,
           "lookahead": Attr("int", optional=True, choices=tuple(range(1, MAX_LOOKAHEAD + 1)))}))
define("hierlt.synth.routes", "1.0", Layout(children="hierlt.synth.route"))
define("hierlt.synth.route", "1.0", Layout(
    attrs={"success": _BOOL, "status": _STR, "message": _STR, "iterations": _COUNT,
           "reach_pairs": _COUNT, "seconds": _FLOAT, "empty_steps": _LIST,
           "alternative": Attr("int", optional=True, min=0), "certificate_ok": _BOOL,
           "certificate_checked": _COUNT, "certificate_message": _STR},
    datasets={"route": Data("i", ("R", "w"), min=0)},
    groups={"steps": "hierlt.synth.steps"}, local=("R",), checks=(_steps_fit_route,)))
_SYMBOLS = {"level": Data("i", ("N", "n"), min=0, max=62), "index": Data("i", ("N", "n"), min=0),
            "depth": Data("i", ("N",), min=0), "valid": Data("b", ("N",)),
            "control": Data("i", ("N",), min=-1, max="M-1")}
#: The most steps a route's group may have: each is decoded into a Python object (about
#: 1 KB), and a small file of compressed arrays could declare hundreds of millions. A route
#: of a million steps would take weeks to refine.
MAX_STEPS = 1_000_000
# 2.0: the steps of a route packed in one dataset per field (1.0 had a group per step).
define("hierlt.synth.steps", "2.0", Layout(
    datasets={"cell": Data("i", ("S", "w"), min=0), "margin": Data("f", ("S",)),
              "start": Data("i", ("S+1",), min=0),
              "lower": Data("f", ("N", "n"), finite=True),
              "upper": Data("f", ("N", "n"), finite=True), **_SYMBOLS},
    local=("S", "N"), most={"S": MAX_STEPS}, checks=(_starts, _lower_le_upper, _controls_valid)))

_root("checkpoint", groups={"route": "hierlt.synth.route", "state": "hierlt.checkpoint.state"},
      optional_groups=frozenset({"route", "state"}))
define("hierlt.checkpoint.state", "1.0", Layout(
    attrs={"k": _COUNT, "iterations": _COUNT, "clock": _COUNT, "reach_pairs": _COUNT,
           "seconds": _FLOAT},
    datasets={"route": Data("i", ("R", "w"), min=0)},
    groups={"steps": "hierlt.checkpoint.state.steps"}, local=("R",)))
# 2.0: the steps packed as in hierlt.synth.steps (1.0 had a group per step).
define("hierlt.checkpoint.state.steps", "2.0", Layout(
    datasets={"start": Data("i", ("S+1",), min=0), "refinements": Data("i", ("S",), min=0),
              "touched": Data("i", ("S",), min=0), "version": Data("i", ("S",), min=0),
              **_SYMBOLS},
    local=("S", "N"), most={"S": MAX_STEPS}, checks=(_starts, _controls_valid)))

# -- sim.h5 ----------------------------------------------------------------


def _mission_steps(tree: Mapping[str, Any]) -> str | None:
    k = int(np.sum(tree["leg_steps"]))
    if len(tree["sample_leg"]) != k + 1:
        return f"{len(tree['sample_leg'])} samples for {k} steps in leg_steps"
    return None


_root("sim", groups={"simulation": "hierlt.sim.summary", "mission": "hierlt.sim.mission",
                     "counts": "hierlt.sim.counts", "violations": "hierlt.sim.violations",
                     "runs": "hierlt.sim.runs"})
define("hierlt.sim.summary", "1.0", Layout(
    attrs={"success": _BOOL, "status": _STR, "message": _STR, "formula": _STR, "seed": _INT,
           "cycles": _COUNT, "runs": _COUNT, "tau": _FLOAT, "dense_dt": _FLOAT,
           "valid_set": _STR, "intersample": _BOOL, "state_names": Attr("list", length="n"),
           "input_names": Attr("list", length="p"), "seconds": _SECONDS,
           "measurement_noise": Attr("list", optional=True, length="n"),
           "adversarial": Attr("bool", optional=True)}))
define("hierlt.sim.mission", "1.0", Layout(
    attrs={"prefix_legs": _COUNT, "prefix": _LIST, "suffix": _LIST},
    datasets={"routes": Data("str", ("L",)), "leg_steps": Data("i", ("L",), min=0),
              "sample_leg": Data("i", ("K+1",), min=0, max="L-1"),
              "sample_step": Data("i", ("K+1",), min=0)},
    checks=(_mission_steps,)))
define("hierlt.sim.counts", "1.0", Layout(attrs={name: _COUNT for name in (
    "runs", "runs_ok", "runs_completed", "steps", "samples_checked", "left_cell",
    "left_state_space", "obstacle", "no_valid_symbol", "reorientations", "reorient_failed",
    "intersample_contacts", "intersample_violations", "formula_checked", "formula_violations",
    "cycle_mismatch", "word_differs")}))
define("hierlt.sim.violations", "1.0", Layout(datasets={
    "run": Data("i", ("V",), min=0), "kind": Data("str", ("V",)), "leg": Data("i", ("V",), min=-1),
    "route": Data("str", ("V",)), "step": Data("i", ("V",)), "time": Data("f", ("V",)),
    "state": Data("f", ("V", "n")), "message": Data("str", ("V",))}))
define("hierlt.sim.runs", "1.0", Layout(children="hierlt.sim.run"))
define("hierlt.sim.run", "1.0", Layout(
    attrs={"run": _COUNT, "ok": _BOOL, "completed": _BOOL},
    datasets={"times": Data("f", ("T",)), "states": Data("f", ("T", "n")),
              "sample_times": Data("f", ("K+1",)), "samples": Data("f", ("K+1", "n")),
              "controls": Data("i", ("K",), min=-1), "inputs": Data("f", ("K", "p")),
              "leg": Data("i", ("K+1",)), "step": Data("i", ("K+1",)),
              "labels": Data("str", ("K+1",))},
    groups={"reorient": "hierlt.sim.reorient"}, local=("T",)))
define("hierlt.sim.reorient", "1.0", Layout(
    datasets={"sample": Data("i", ("Q",), min=0), "time": Data("f", ("Q",)),
              "duration": Data("f", ("Q",)), "before": Data("f", ("Q", "n")),
              "after": Data("f", ("Q", "n")), "input": Data("i", ("Q",), min=0)},
    local=("Q",)))
