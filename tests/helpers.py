"""Small problems and cached stages shared by several test files.

Import it as ``import helpers`` (pytest puts ``tests/`` on ``sys.path`` for
``tests/conftest.py``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["PEAK_KIB", "corridor_text", "line_text", "map_text", "office_boxes",
           "plan_and_routes", "cached_problem", "cached_routes"]

#: The inputs of the corridors: |u| in [0.7, 1.3], so that under d in [-0.2, 0.2] a step
#: needs two refinements (quarters of a cell).
_CORRIDOR_INPUTS = "[-1.3, -1.2, -1.1, -1.0, -0.9, -0.8, -0.7, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3]"


def corridor_text(cells: int, *, name: str = "corridor", state: str = "", dynamics: str = "",
                  synthesis: tuple[str, ...] = ("valid_set: full",)) -> str:
    """A 1D corridor x' = u + d of ``cells`` cells, regions p1 (first) and p2 (last),
    ``G F p1 & G F p2``; ``state`` and ``dynamics`` add YAML lines (two-space indented)
    after x's, ``synthesis`` lists the lines of that section."""
    options = "".join(f"  {line}\n" for line in synthesis)
    return f"""\
name: {name}
state:
  x: {{range: [0, {cells}]}}
{state}input:
  u: {_CORRIDOR_INPUTS}
disturbance:
  d: [-0.2, 0.2]
dynamics:
  x: u + d
{dynamics}tau: 1.0
workspace:
  dims: [x]
  cells: [{cells}]
  regions: {{p1: [0], p2: [{cells - 1}]}}
spec:
  formula: "G F p1 & G F p2"
  start: p1
synthesis:
{options}"""


def line_text(synthesis: str = "{valid_set: full}") -> str:
    """The line x' = u + d on [0, 4], u in {0.5, 1, 1.5}, d in [-0.05, 0.05], from a to b:
    the reach box of a symbol [a, b] under u is [a + u - 0.05, b + u + 0.05], so its
    controllers are known by hand."""
    return f"""
name: line
state: {{x: {{range: [0, 4]}}}}
input: {{u: [0.5, 1.0, 1.5]}}
disturbance: {{d: [-0.05, 0.05]}}
dynamics: {{x: u + d}}
tau: 1
workspace: {{dims: [x], cells: [4], regions: {{a: [0], b: [3]}}}}
spec: {{formula: "F b", start: a}}
synthesis: {synthesis}
"""


def map_text(name: str, *, size: tuple[int, int], inputs: tuple[str, str], grid: str,
             formula: str, synthesis: tuple[str, ...] = ("valid_set: full",)) -> str:
    """A 2D problem x' = u1, y' = u2 (no disturbance) on ``[0, size]``, one cell per unit,
    with a workspace ``map`` (rows of ``grid``, top row first) and start p1."""
    rows = "".join(f"    {row}\n" for row in grid.split())
    options = "".join(f"  {line}\n" for line in synthesis)
    return f"""
name: {name}
state:
  x: {{range: [0, {size[0]}]}}
  y: {{range: [0, {size[1]}]}}
input:
  u1: {inputs[0]}
  u2: {inputs[1]}
dynamics:
  x: u1
  y: u2
tau: 1
workspace:
  dims: [x, y]
  cells: [{size[0]}, {size[1]}]
  map: |
{rows}spec:
  formula: "{formula}"
  start: p1
synthesis:
{options}"""


#: Python source of an expression: this process's peak RSS in KiB (VmHWM), for child programs.
#: Their ru_maxrss would not do: on Linux a forked child starts from its parent's high-water
#: mark (the pytest process, over 1 GiB late in make test-slow).
PEAK_KIB = ("int(next(line for line in open('/proc/self/status') "
            "if line.startswith('VmHWM:')).split()[1])")


def office_boxes(n_per: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Office unicycle boxes (N = 25 n_per, 3) of the refinement sizes cell/2^k x (pi/2)/2^k,
    k = 0..6, inside [0, 33] x [0, 20] x [-pi, pi], each with all 25 office inputs (N, 2)."""
    rng = np.random.default_rng(seed)
    N = 25 * n_per
    k = rng.integers(0, 7, N)
    w = np.stack([1.65 / 2.0**k, (20 / 12) / 2.0**k, (np.pi / 2) / 2.0**k], axis=1)
    lo = rng.uniform(np.array([0.0, 0.0, -np.pi]), np.array([33.0, 20.0, np.pi]) - w)
    speeds, turns = [-0.5, -0.25, 0.0, 0.25, 0.5], [-0.3, -0.15, 0.0, 0.15, 0.3]
    u = np.array([(v, om) for v in speeds for om in turns] * n_per)
    return lo, lo + w, u


def plan_and_routes(path: Path) -> tuple[Any, Any]:
    """The problem of a file and the routes of its plan."""
    from hierlt.pipeline import plan, route
    from hierlt.problem import load_problem

    problem = load_problem(path)
    return problem, route(problem, plan(problem))


_CACHE: dict[str, Any] = {}


def cached_problem(path: Path) -> Any:
    """The problem of a file, loaded once per test session."""
    key = str(path)
    if key not in _CACHE:
        from hierlt.problem import load_problem

        _CACHE[key] = load_problem(path)
    return _CACHE[key]


def cached_routes(path: Path) -> tuple[Any, Any]:
    """``(plan, routes)`` of a problem file, computed once per test session."""
    key = f"{path}:routes"
    if key not in _CACHE:
        from hierlt.pipeline import plan, route

        problem = cached_problem(path)
        lasso = plan(problem)
        _CACHE[key] = (lasso, route(problem, lasso))
    return _CACHE[key]


def toy2d_shared(tmp_path_factory: Any) -> Path:
    """The one toy2d run folder of this session (per xdist worker); a :class:`Run` on it
    computes each stage once and loads it afterwards."""
    out = tmp_path_factory.getbasetemp() / "toy2d-shared"
    out.mkdir(exist_ok=True)
    return out
