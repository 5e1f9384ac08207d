"""``synthesis.intersample``: the trajectory between two samples must stay in free space.

Without the option a transition only constrains the state at the sampling
instants: the reach box at ``tau`` must lie in the next cell. With it, the
enclosure of the whole trajectory over ``[0, tau]`` (``ReachSystem.tube``)
must also stay in Z and meet no obstacle cell.

The case: a single integrator ``x' = u1 + d1, y' = u2 + d2`` on a 5 x 5 grid
of unit cells, obstacle O = (3, 1), regions p1 = (1, 1) and p2 = (3, 3) (both
at least a cell away from O and from the border of Z, so that their whole
cell can be covered). The routes cut O's corner with one *diagonal* step
(2, 1) -> (3, 2), whose two shared neighbours are O and the free cell (2, 2).

A single integrator cannot clip an obstacle on a step between two cells that
share a facet: under a constant input each coordinate moves monotonically up
to the disturbance (``y(t) >= y0 + (u2 - d_max) t``, linear in t), so a
trajectory that starts and ends in the convex union of the two cells stays in
it. A diagonal step is where it can: from the lower right part of (2, 1) every
straight line into (3, 2) crosses ``x = 3`` below ``y = 2``, that is, through O.

* intersample off: the diagonal routes are solved and certified, and the
  closed loop clips O between samples (the simulation's dense check counts
  the contacts; they are no violations, since nothing was promised there);
* intersample on: the diagonal step has no admissible transition (the tube of
  every symbol meets O), so Algorithm 1 fails on the diagonal routes; plan
  revision then solves the pair on an alternative route of facet-adjacent
  cells, and that controller's closed loop has no intersample contact.
"""

from __future__ import annotations

import numpy as np
import pytest

import hierlt
from hierlt.pipeline import RouteSet, plan, simulate
from hierlt.problem import parse_problem
from hierlt.reach import ReachSystem
from hierlt.sim import segment_hits_obstacle
from hierlt.synth import Layer3, certify, make_reach, refine_route, tube_admissible

CORNER = """
name: corner
state: {x: {range: [0, 5]}, y: {range: [0, 5]}}
input: {u1: [-1, -0.5, 0, 0.5, 1], u2: [-1, -0.5, 0, 0.5, 1]}
disturbance: {d1: [-0.05, 0.05], d2: [-0.05, 0.05]}
dynamics: {x: u1 + d1, y: u2 + d2}
tau: 1.2
workspace:
  dims: [x, y]
  cells: [5, 5]
  map: |
    .....
    ...2.
    .....
    .1.#.
    .....
spec: {formula: "G F p2 & G F p1", start: p1}
synthesis: {valid_set: full, max_iterations: 40, max_depth: 6, intersample: INTERSAMPLE}
simulation: {seed: 0, cycles: 2, runs: 100}
"""

OBSTACLE = (3, 1)
#: Both routes cut the corner of O with the diagonal step between (2, 1) and (3, 2).
DIAGONAL = {"p1->p2": [[1, 1], [2, 1], [3, 2], [3, 3]],
            "p2->p1": [[3, 3], [3, 2], [2, 1], [1, 1]]}


def _problem(intersample: bool):
    return parse_problem(CORNER.replace("INTERSAMPLE", str(intersample).lower()),
                         file=f"corner-{intersample}.yaml")


@pytest.fixture(scope="module")
def off():
    return _problem(False)


@pytest.fixture(scope="module")
def on():
    return _problem(True)


@pytest.fixture(scope="module")
def diagonal():
    return RouteSet({k: np.array(v, dtype=np.int64) for k, v in DIAGONAL.items()})


@pytest.fixture(scope="module")
def lasso(off):
    p = plan(off).plan
    assert p.prefix == ("p1",) and p.suffix == ("p2", "p1")
    return p


@pytest.fixture(scope="module")
def synth_off(off, diagonal):
    return hierlt.synthesize(off, diagonal, jobs=1)


@pytest.fixture(scope="module")
def synth_on(on, diagonal):
    return hierlt.synthesize(on, diagonal, jobs=1)


def test_the_geometry(off):
    ws = off.workspace
    assert ws.obstacles == frozenset({OBSTACLE})
    assert ws.region_cells == {"p1": (1, 1), "p2": (3, 3)}
    for cells in DIAGONAL.values():
        steps = np.abs(np.diff(np.array(cells), axis=0))
        assert steps.sum(axis=1).tolist() == [1, 2, 1]  # one diagonal step in the middle


def test_without_intersample_the_diagonal_routes_are_solved(off, diagonal, synth_off):
    assert synth_off.success
    for name, cells in diagonal.routes.items():
        r = synth_off.routes[name]
        assert r.status == "solved" and r.alternative == 0
        np.testing.assert_array_equal(r.route, cells)
        assert synth_off.certificates[name].ok


def test_with_intersample_the_diagonal_step_has_no_admissible_transition(on, diagonal):
    for cells in diagonal.routes.values():
        r = refine_route(Layer3(on), cells)
        assert not r.success and r.status == "max_depth", r.message
        assert 1 in r.empty_steps  # the step out of (2, 1) or (3, 2): the diagonal one


def test_the_answers_differ(diagonal, synth_off, synth_on):
    """Plan revision finds other routes, of facet-adjacent cells, and other controllers."""
    assert synth_on.success
    for name in diagonal.routes:
        a, b = synth_off.routes[name], synth_on.routes[name]
        assert b.status == "solved" and b.alternative >= 1
        assert synth_on.certificates[name].ok
        assert (np.abs(np.diff(b.route, axis=0)).sum(axis=1) == 1).all()
        assert not np.array_equal(a.route, b.route)
        assert b.route[0].tolist() == a.route[0].tolist()
        assert b.route[-1].tolist() == a.route[-1].tolist()


def test_the_intersample_certificate_rejects_the_corner_cutting_controller(on, synth_off):
    name = "p1->p2"
    r = synth_off.routes[name]
    cert = certify(on, r.route, r.steps)
    assert not cert.ok and cert.failure is not None and cert.failure[0] == 1


def test_tubes_of_the_corner_cutting_controller_meet_the_obstacle(off, on, synth_off):
    """The diagonal step's chosen inputs: reach boxes inside (3, 2), tubes over O."""
    step = synth_off.routes["p1->p2"].steps[1]
    assert step.cell == (2, 1)
    valid = np.flatnonzero(step.valid)
    reach = make_reach(off)
    assert isinstance(reach, ReachSystem)
    u = off.input_values[step.control[valid]]
    rlo, rhi, tlo, thi = reach.reach_with_tube(step.lower[valid], step.upper[valid], u)
    assert (rlo >= [3, 2]).all() and (rhi <= [4, 3]).all()
    assert (tlo <= step.lower[valid]).all() and (thi >= step.upper[valid]).all()
    assert (tlo[:, 1] < 2).all() and (thi[:, 0] > 3).all()  # it spans the corner of O
    assert not tube_admissible(on, tlo, thi).any()


def test_a_straight_chord_through_the_corner_hits_the_obstacle():
    """The dense check's segment test on the move the diagonal step makes."""
    blocked = np.zeros((5, 5), dtype=bool)
    blocked[OBSTACLE] = True
    p, q = np.array([[2.9, 1.1]]), np.array([[3.5, 2.3]])  # u = (0.5, 1), 1.2 s
    assert segment_hits_obstacle(p, q, np.zeros(2), np.ones(2), blocked)[0]
    p, q = np.array([[2.5, 1.9]]), np.array([[3.1, 2.5]])  # crosses y = 2 before x = 3
    assert not segment_hits_obstacle(p, q, np.zeros(2), np.ones(2), blocked)[0]


def test_closed_loop_without_intersample_clips_the_corner(off, lasso, diagonal, synth_off):
    sim = simulate(off, lasso, diagonal, synth_off)
    c = sim.counts
    assert sim.success and c.runs_ok == 100  # contacts are no violations when the option is off
    assert c.obstacle == 0 and c.left_cell == 0  # the samples are all where they should be
    assert c.intersample_contacts > 0 and c.intersample_violations == 0
    assert "intersample contact" in sim.message


def test_closed_loop_with_intersample_has_no_contact(on, lasso, diagonal, synth_on):
    sim = simulate(on, lasso, diagonal, synth_on)
    c = sim.counts
    assert sim.success, sim.message
    assert sim.intersample
    assert c.runs_completed == 100 and c.violations == 0
    assert c.intersample_contacts == 0 and c.intersample_violations == 0
