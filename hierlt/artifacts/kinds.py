"""Encoders and decoders of the artifact group types, registered per ``encoding-type``.

The layouts are declared in :mod:`hierlt.artifacts.layouts`; this module adds
the conversions between those groups and the objects of the stages, so that
the file format has one owner. The object classes are imported inside the
functions: the stages import this package, not the other way round.

Registered so far: ``hierlt.synth.step`` (a
:class:`~hierlt.synth.StepController`) and ``hierlt.synth.route`` (a
:class:`~hierlt.synth.RouteResult` with its
:class:`~hierlt.synth.Certificate`), which ``synth.h5`` and the checkpoints
share.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .codec import define

__all__ = ["route_tree", "route_from_tree", "step_tree", "step_from_tree"]


def step_tree(s: Any) -> dict[str, Any]:
    """The ``hierlt.synth.step`` group of a step controller (see docs/artifacts.md)."""
    return {"encoding-type": "hierlt.synth.step", "cell": [int(c) for c in s.cell],
            "lower": s.lower, "upper": s.upper, "level": s.level.astype(np.int8),
            "index": s.index.astype(np.int64), "depth": s.depth.astype(np.int16),
            "valid": s.valid.astype(np.bool_), "control": s.control.astype(np.int32),
            "margin": float(s.margin)}


def step_from_tree(s: Mapping[str, Any]) -> Any:
    """Inverse of :func:`step_tree` (a decoded step is returned as it is)."""
    from ..synth.partition import StepController

    if isinstance(s, StepController):
        return s
    return StepController(
        tuple(int(c) for c in s["cell"]), np.asarray(s["lower"], float),
        np.asarray(s["upper"], float), np.asarray(s["level"], np.int64),
        np.asarray(s["index"], np.int64), np.asarray(s["depth"], np.int64),
        np.asarray(s["valid"], bool), np.asarray(s["control"], np.int64),
        float(s.get("margin", float("nan"))))


def route_tree(r: Any, cert: Any = None) -> dict[str, Any]:
    """The ``hierlt.synth.route`` group of one route's result and certificate."""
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
        "steps": {"encoding-type": "hierlt.synth.steps",
                  **{f"{k:04d}": step_tree(s) for k, s in enumerate(r.steps)}},
    }


def route_from_tree(g: Mapping[str, Any]) -> tuple[Any, Any]:
    """Inverse of :func:`route_tree`: ``(RouteResult, Certificate or None)``."""
    from ..synth.certificate import Certificate
    from ..synth.refine import RouteResult

    steps = [step_from_tree(v) for _, v in sorted(g["steps"].items())
             if isinstance(v, Mapping) or hasattr(v, "cell")]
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


_step = define("hierlt.synth.step", "1.0")
_step.encode, _step.decode = step_tree, step_from_tree
_route = define("hierlt.synth.route", "1.0")
_route.encode = lambda value: route_tree(*value)
_route.decode = route_from_tree
