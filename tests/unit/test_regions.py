"""Regions of more than one cell (issue 14): the file forms, routing, layer 3 and the labels.

A toy 2-D problem (8 x 5 unit cells, the toy2d dynamics without the sine) has a
2 x 2 source region and a 2 x 2 target region, written as boxes, as lists of
cells and as map digits. ``F goal`` plans ``start (goal)^ω``: one route from
region to region, then a stay in the target region, an invariance problem.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

import hierlt
from hierlt.errors import ProblemFileError
from hierlt.pipeline import plan, route
from hierlt.problem import parse_problem
from hierlt.routing import Grid, all_region_routes
from hierlt.routing import route as shortest
from hierlt.sim.checks import _Geometry
from hierlt.synth import certify, synthesize_routes
from hierlt.synth.steps import Goal, route_steps

BOXES = """\
  regions:
    start: {x: [0, 2], y: [0, 2]}
    goal: {x: [6, 8], y: [3, 5]}
"""
LISTS = """\
  regions:
    start: [[0, 0], [1, 0], [0, 1], [1, 1]]
    goal: [[6, 3], [7, 3], [6, 4], [7, 4]]
"""
MAP = """\
  map: |
    ......22
    ......22
    ........
    11..#...
    11..#...
"""


def toy(regions: str = BOXES, start: str = "start", goal: str = "goal", extra: str = "") -> str:
    return f"""\
name: regions
state:
  x: {{range: [0, 8]}}
  y: {{range: [0, 5]}}
input:
  u1: [-1, -0.5, 0, 0.5, 1]
  u2: [-1, -0.5, 0, 0.5, 1]
disturbance:
  d1: [-0.05, 0.05]
  d2: [-0.05, 0.05]
dynamics:
  x: u1 + d1
  y: u2 + d2
tau: 1.2
workspace:
  dims: [x, y]
  cells: [8, 5]
{regions}{extra}spec:
  formula: "F {goal}"
  start: {start}
synthesis:
  split: all
  valid_set: full
simulation: {{seed: 0, cycles: 1, runs: 10}}
"""


FORMS = {"box": (toy(), "start", "goal"), "list": (toy(LISTS), "start", "goal"),
         "map": (toy(MAP, "p1", "p2"), "p1", "p2")}
SOURCE = frozenset({(0, 0), (1, 0), (0, 1), (1, 1)})
TARGET = frozenset({(6, 3), (7, 3), (6, 4), (7, 4)})


@pytest.mark.parametrize("form", FORMS)
def test_the_three_forms_give_the_same_cells(form):
    text, a, b = FORMS[form]
    ws = parse_problem(text).workspace
    assert ws.region_areas == {a: SOURCE, b: TARGET}
    assert ws.region_cells == {a: (0, 0), b: (6, 3)}  # the anchor: the smallest cell
    assert ws.region_of((1, 1)) == a and ws.region_of((7, 4)) == b and ws.region_of((3, 3)) is None


def test_a_box_marks_the_cells_it_overlaps_beyond_the_tolerance():
    text = toy(BOXES.replace("{x: [0, 2], y: [0, 2]}", "{x: [0.3, 1.9999999], y: [1e-9, 1.7]}"))
    assert parse_problem(text).workspace.region_areas["start"] == SOURCE
    one = toy(BOXES.replace("{x: [0, 2], y: [0, 2]}", "{y: [0, 1]}"))  # a missing dim: all of it
    assert parse_problem(one).workspace.region_areas["start"] == {(i, 0) for i in range(8)}


def test_office_regions_are_single_cells():
    ws = hierlt.load_problem("problems/office.yaml").workspace
    assert all(ws.region_areas[n] == {c} for n, c in ws.regions)


@pytest.mark.parametrize(("regions", "says"), [
    (BOXES.replace("{x: [0, 2], y: [0, 2]}", "[[0, 0], [2, 2]]"), "not connected"),
    (BOXES.replace("{x: [6, 8], y: [3, 5]}", "{x: [1, 3], y: [1, 2]}"), "share cell [1, 1]"),
    (BOXES.replace("{x: [6, 8], y: [3, 5]}", "{x: [9, 12], y: [1, 2]}"), "covers no cell"),
    (BOXES.replace("{x: [6, 8], y: [3, 5]}", "[[6, 3], [9, 3]]"), "outside"),
    (MAP.replace("    ......22\n    ......22", "    1.....22\n    ......22"), "defined twice"),
], ids=["apart", "shared", "no-cell", "outside", "map-apart"])
def test_bad_regions_are_named(regions, says):
    with pytest.raises(ProblemFileError, match=re.escape(says)):
        parse_problem(toy(regions, "p1" if "map" in regions else "start",
                                 "p2" if "map" in regions else "goal"))


def test_a_region_on_an_obstacle_is_refused():
    text = toy(BOXES, extra="  obstacles: [{x: [1, 2], y: [1, 2]}]\n")
    with pytest.raises(ProblemFileError, match=r"region start at \[1, 1\] lies on an obstacle"):
        parse_problem(text)


def test_routes_join_the_nearest_cells_of_two_regions():
    grid = Grid((8, 5), frozenset({(4, 0), (4, 1)}))
    r = shortest(grid, SOURCE, TARGET)
    assert r[0] in SOURCE and r[-1] in TARGET and len(r) == 1 + (6 - 1) + (3 - 1)
    assert not set(r[1:-1]) & (SOURCE | TARGET)
    assert r[0] == (1, 1)  # the source cell nearest to the target
    routes = all_region_routes(grid, {"a": SOURCE, "b": TARGET})
    assert routes[("a", "b")] == r and routes[("a", "a")] == ((0, 0), (0, 0))
    assert shortest(grid, (0, 0), (5, 0)) == all_region_routes(grid, {"a": (0, 0), "b": (5, 0)})[
        ("a", "b")]


def test_route_steps_of_one_cell_regions_are_the_papers():
    ws = hierlt.load_problem("problems/toy2d.yaml").workspace
    cells = np.array([[0, 0], [1, 0], [2, 0], [3, 0]])
    rs = route_steps(ws, cells)
    assert rs.cells.tolist() == cells[:-1].tolist() and rs.target.tolist() == [1, 2, -1]
    assert rs.full.tolist() == [True, False, False] and rs.goal == {(3, 0)}
    stay = route_steps(ws, np.array([[0, 0], [0, 0]]))
    assert stay.cells.tolist() == [[0, 0]] and stay.target.tolist() == [-1] and stay.full.all()


def test_route_steps_cover_the_source_region_as_a_tree():
    ws = parse_problem(toy()).workspace
    path = np.array([[1, 1], [2, 1], [2, 2]])
    rs = route_steps(ws, path)
    assert [tuple(c) for c in rs.cells] == [(0, 0), (0, 1), (1, 0), (1, 1), (2, 1)]
    assert rs.target.tolist() == [1, 3, 3, 4, -1]  # (0,0) -> (0,1) -> (1,1); (1,0) -> (1,1)
    assert rs.full.tolist() == [True, True, True, True, False]
    stay = route_steps(ws, np.array([[6, 3], [6, 3]]))
    assert {tuple(c) for c in stay.cells} == TARGET and (stay.target == -1).all()
    assert stay.full.all() and stay.goal == TARGET


def test_goal_holds_boxes_across_its_cells_only():
    p = parse_problem(toy())
    g = Goal(p, TARGET)
    lo = np.array([[6.5, 3.5], [6.5, 2.5], [5.9, 3.1], [6.0, 3.0]])
    hi = np.array([[7.5, 4.5], [7.5, 3.5], [6.5, 3.5], [8.0, 5.0]])
    assert g.contains(lo, hi).tolist() == [True, False, False, True]
    lshape = Goal(p, frozenset({(6, 3), (7, 3), (6, 4)}))  # (7, 4) is a hole of the bounding box
    assert lshape.contains(lo[:1], hi[:1]).tolist() == [False]
    assert lshape.contains(np.array([[6.2, 3.2]]), np.array([[7.8, 3.9]])).tolist() == [True]


def simulate_2d(problem, routes, results, runs: int, seed: int = 0) -> int:
    """Closed loop of the toy's true system (exact flow: the vector field is constant over a
    step) from random states in the source region, along each route to its goal, then a few
    steps of the stay; returns the number of steps checked. Asserts every check."""
    rng = np.random.default_rng(seed)
    ws, u = problem.workspace, problem.input_values
    checked = 0
    src = routes["start->goal"] if "start->goal" in routes else routes["p1->p2"]
    pairs = [n for n in routes if n.split("->")[0] != n.split("->")[1]] + \
        [n for n in routes if n.split("->")[0] == n.split("->")[1]]
    a_cells = np.array(sorted(route_steps(ws, src).source))
    for _ in range(runs):
        cell = a_cells[rng.integers(len(a_cells))]
        z = ws.cell_box(cell)[0] + rng.random(2) * ws.cell_size
        for name in pairs:
            rs = route_steps(ws, routes[name])
            steps = results.routes[name].steps
            where = {tuple(c): k for k, c in enumerate(rs.cells)}
            stay = name.split("->")[0] == name.split("->")[1]
            for i in range(5 if stay else len(rs) + 1):
                assert i < len(rs) or stay, f"{name}: the goal is not reached in {len(rs)} steps"
                k = where[tuple(ws.cell_of(z[None])[0])]
                s = steps[k]
                inside = np.flatnonzero(s.valid & (s.lower <= z).all(1) & (z <= s.upper).all(1))
                assert len(inside), f"{name}: state {z} in no valid symbol of step {k}"
                d = rng.uniform(problem.d_lower, problem.d_upper)
                z = z + problem.tau * (u[s.control[inside[0]]] + d)
                checked += 1
                nxt = ws.cell_of(z[None])[0]
                if rs.target[k] < 0:
                    assert tuple(nxt) in rs.goal, f"{name}: left the goal at {z}"
                    if not stay:
                        break
                else:
                    assert tuple(nxt) in where, f"{name}: left the route at {z}"
    return checked


@pytest.fixture(scope="module", params=list(FORMS))
def solved(request):
    text, a, b = FORMS[request.param]
    p = parse_problem(text)
    lasso = plan(p)
    assert lasso.plan.prefix == (a,) and lasso.plan.suffix == (b,)
    rs = route(p, lasso)
    res = synthesize_routes(p, rs.routes, jobs=1)
    return p, rs, res


@pytest.mark.timeout(300)
def test_region_to_region_is_solved_certified_and_driven(solved):
    p, rs, res = solved
    assert set(rs.routes) == {f"{a}->{b}" for a, b in plan(p).plan.pairs}
    for name, r in res.routes.items():
        assert r.success, r.message
        assert res.certificates[name].ok, res.certificates[name].message
    stay = next(n for n in rs.routes if n.split("->")[0] == n.split("->")[1])
    assert len(res.routes[stay].steps) == 4  # invariance: one step per cell of the region
    assert simulate_2d(p, rs.routes, res, runs=40) > 40 * 8


def test_the_certificate_needs_every_cell_of_the_source_region(solved):
    p, rs, res = solved
    name = next(n for n in rs.routes if n.split("->")[0] != n.split("->")[1])
    r = res.routes[name]
    plan_ = route_steps(p.workspace, r.route)
    k = int(np.flatnonzero(plan_.full)[0])  # the farthest cell of the source region
    assert tuple(plan_.cells[k]) != tuple(r.route[0])
    step = r.steps[k]
    valid = step.valid.copy()
    valid[np.flatnonzero(valid)[0]] = False  # a hole in that cell
    steps = list(r.steps)
    steps[k] = dataclasses.replace(step, valid=valid)
    cert = certify(p, r.route, steps)
    assert not cert.ok and "source region" in cert.message


def test_labels_are_the_regions_that_contain_the_state():
    p = parse_problem(toy())
    big = frozenset((i, j) for i in range(3) for j in range(3))  # overlaps start
    ws = dataclasses.replace(p.workspace, areas=(*p.workspace.areas, ("big", big)))
    geo = _Geometry(dataclasses.replace(p, workspace=ws))
    z = np.array([[0.5, 0.5], [2.5, 0.5], [2.0, 1.0], [6.5, 4.5], [4.0, 4.0], [3.0, 3.0]])
    assert geo.labels(z) == [frozenset({"start", "big"}), frozenset({"big"}),
                             frozenset({"start", "big"}), frozenset({"goal"}), frozenset(),
                             frozenset({"big"})]


def test_next_is_refused_with_a_region_of_several_cells():
    with pytest.raises(ProblemFileError, match=r"X \(next\) is not allowed .* \(start\)"):
        parse_problem(toy().replace('"F goal"', '"F goal & X start"'))
    parse_problem(toy(LISTS.replace("[[0, 0], [1, 0], [0, 1], [1, 1]]", "[0, 0]").replace(
        "[[6, 3], [7, 3], [6, 4], [7, 4]]", "[6, 3]")).replace('"F goal"', '"F goal & X start"'))


def test_the_closed_loop_starts_anywhere_in_the_source_region(solved):
    from hierlt.sim import simulate

    p, rs, res = solved
    sim = simulate(p, plan(p).plan, rs, res, runs=12, cycles=2)
    assert sim.success, sim.message
    assert sim.counts.formula_checked == 12 and sim.counts.runs_ok == 12
    starts = {tuple(p.workspace.cell_of(tr.samples[:1])[0]) for tr in sim.runs}
    assert len(starts) >= 3 and starts <= SOURCE  # runs start in several cells of the region
    lengths = {int((~np.isnan(tr.samples[:, 0])).sum()) for tr in sim.runs}
    assert len(lengths) >= 2  # from a farther cell the route takes more steps
