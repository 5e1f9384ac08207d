"""hierlt: provably correct controllers for nonlinear systems under LTL specifications.

The library mirrors the command line, one function per stage:

>>> import hierlt
>>> problem = hierlt.load_problem("problems/office.yaml")
>>> plan = hierlt.plan(problem)                               # layer 1
>>> routes = hierlt.route(problem, plan)                      # layer 2
>>> synth = hierlt.synthesize(problem, routes)                # doctest: +SKIP
>>> sim = hierlt.simulate(problem, plan, routes, synth)       # doctest: +SKIP

Each function computes and returns a result; :class:`hierlt.pipeline.Run`
adds the HDF5 artifacts, staleness checks and reruns that the CLI uses.
"""

from __future__ import annotations

from importlib import import_module
from importlib import metadata as _metadata
from typing import Any

try:
    __version__ = _metadata.version("hierltl")
except _metadata.PackageNotFoundError:  # a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["__version__", "load_problem", "plan", "route", "synthesize", "simulate", "Run"]

_LAZY = {
    "load_problem": "hierlt.problem",
    "plan": "hierlt.pipeline",
    "route": "hierlt.pipeline",
    "synthesize": "hierlt.pipeline",
    "simulate": "hierlt.pipeline",
    "Run": "hierlt.pipeline",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'hierlt' has no attribute {name!r}")
