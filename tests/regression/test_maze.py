"""The reach-avoid maze of the SCOTS v0.2 vehicle example (problems/maze_*.yaml).

Fast checks: both files load, their walls mark exactly the cells that overlap
the peer's 15 boxes with positive area (counted here with exact rationals from
the peer's box list, not from the file), the start cell has the peer's start
point, the target region is the cells of the target box, and the plan and the
route exist, with a route of at least 500 cells at 0.1 m. Synthesis is slow (minutes): marked slow.
"""

from __future__ import annotations

import math
from fractions import Fraction
from pathlib import Path

import helpers
import pytest

import hierlt

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"
CELLS = {"maze_0.2": 50, "maze_0.1": 100}

#: The walls of SCOTS v0.2 examples/vehicle/vehicle.cc, [x0, x1, y0, y1] in m.
PEER_WALLS = [[1, 1.2, 0, 9], [2.2, 2.4, 0, 5], [2.2, 2.4, 6, 10], [3.4, 3.6, 0, 9],
              [4.6, 4.8, 1, 10], [5.8, 6, 0, 6], [5.8, 6, 7, 10], [7, 7.2, 1, 10],
              [8.2, 8.4, 0, 8.5], [8.4, 9.3, 8.3, 8.5], [9.3, 10, 7.1, 7.3],
              [8.4, 9.3, 5.9, 6.1], [9.3, 10, 4.7, 4.9], [8.4, 9.3, 3.5, 3.7],
              [9.3, 10, 2.3, 2.5]]
PEER_START = (0.6, 0.6)
PEER_TARGET = ((9, 9.51), (0, 0.51))

def _load(name: str):
    return helpers.cached_problem(PROBLEMS / f"{name}.yaml")


def _routes(name: str):
    return helpers.cached_routes(PROBLEMS / f"{name}.yaml")


def wall_cells(n: int) -> set[tuple[int, int]]:
    """Cells of an n x n grid on [0, 10]^2 that overlap a peer wall with positive area."""
    h = Fraction(10, n)
    cells: set[tuple[int, int]] = set()
    for box in PEER_WALLS:
        x0, x1, y0, y1 = (Fraction(str(v)) for v in box)
        xs = range(math.floor(x0 / h), math.ceil(x1 / h))
        ys = range(math.floor(y0 / h), math.ceil(y1 / h))
        cells.update((i, j) for i in xs for j in ys)
    return cells


@pytest.mark.parametrize("name", CELLS)
def test_loads_with_the_offices_unicycle(name):
    p = _load(name)
    office = hierlt.load_problem(PROBLEMS / "office.yaml")
    assert p.name == name
    assert p.dynamics == office.dynamics and p.disturbance == office.disturbance
    ws = p.workspace
    assert ws.cells == (CELLS[name], CELLS[name])
    assert ws.lower == (0, 0) and ws.upper == (10, 10)
    v_max = max(abs(v) for v in dict(p.inputs)["v"])
    assert p.tau == pytest.approx(1.2 * ws.cell_size.max() / v_max)
    assert p.synthesis.valid_set == "projection"


@pytest.mark.parametrize(("name", "count"), [("maze_0.2", 367), ("maze_0.1", 1346)])
def test_walls_mark_the_peers_cells(name, count):
    expected = wall_cells(CELLS[name])
    assert len(expected) == count  # the figures of issue 14
    assert _load(name).workspace.obstacles == expected


def test_the_walls_are_the_peers_boxes():
    """The file's boxes are the peer's corners, as the peer writes them."""
    import yaml

    for name in CELLS:
        raw = yaml.safe_load((PROBLEMS / f"{name}.yaml").read_text())
        boxes = [[*o["x"], *o["y"]] for o in raw["workspace"]["obstacles"]]
        assert len(boxes) == len(PEER_WALLS)
        for got, peer in zip(boxes, PEER_WALLS, strict=True):
            assert got == peer


@pytest.mark.parametrize("name", CELLS)
def test_regions_on_the_peers_start_and_target(name):
    ws = _load(name).workspace
    cells = ws.region_cells
    assert set(cells) == {"start", "target"}
    h = Fraction(10, CELLS[name])
    # the start: every cell inside the box [0.4, 0.8]^2 around the peer's start point
    starts = range(math.floor(Fraction("0.4") / h), math.ceil(Fraction("0.8") / h))
    assert ws.region_areas["start"] == {(i, j) for i in starts for j in starts}
    assert any((ws.cell_box(c)[0] <= PEER_START).all() and (PEER_START <= ws.cell_box(c)[1]).all()
               for c in ws.region_areas["start"])
    # the target: the cells inside the peer's box [9, 9.51] x [0, 0.51], as SCOTS counts it
    (x0, x1), (y0, y1) = PEER_TARGET
    xs = range(math.ceil(Fraction(x0) / h), math.floor(Fraction(str(x1)) / h))
    ys = range(math.ceil(Fraction(y0) / h), math.floor(Fraction(str(y1)) / h))
    assert ws.region_areas["target"] == {(i, j) for i in xs for j in ys}
    assert len(ws.region_areas["target"]) == {"maze_0.2": 4, "maze_0.1": 25}[name]
    eps = 1e-9  # cell_box rounds: 3 * 0.2 = 0.6000000000000001
    for c in ws.region_areas["target"]:  # every cell lies inside the peer's target box
        lo, hi = ws.cell_box(c)
        assert lo[0] >= x0 - eps and hi[0] <= x1 and lo[1] >= y0 - eps and hi[1] <= y1


@pytest.mark.parametrize(("name", "length"), [("maze_0.2", 303), ("maze_0.1", 577)])
def test_plan_and_route(name, length):
    p = _load(name)
    lasso, rs = _routes(name)
    assert lasso.plan.prefix == ("start",) and lasso.plan.suffix == ("target",)
    assert set(rs.routes) == {"start->target", "target->target"}
    long = rs.routes["start->target"]
    assert len(long) == length  # to the nearest cell of the target box
    assert tuple(long[-1]) in p.workspace.region_areas["target"]
    assert name != "maze_0.1" or len(long) >= 500  # the target of issue 12
    # the default budget scales with the route: about 3 iterations per step are needed
    assert p.synthesis.max_iterations is None and p.synthesis.max_iterations_per_step >= 4


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_maze_0_2_synthesizes():
    from hierlt.synth import synthesize_routes

    p = _load("maze_0.2")
    _, rs = _routes("maze_0.2")
    res = synthesize_routes(p, rs.routes, jobs=1)
    assert res.success
    assert all(c.ok for c in res.certificates.values())
