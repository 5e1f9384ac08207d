"""Every problem file in problems/ loads, plans and routes; the small ones synthesize.

The office has its own figures in test_office.py. Here: the load, plan and
route stages of every file, the shape of the larger problems (campus: the
office scaled up; drone3d: a 3D workspace), and synthesis with a holding
certificate for drone3d (fast) and for campus (slow).
"""

from __future__ import annotations

from pathlib import Path

import helpers
import numpy as np
import pytest

import hierlt
from hierlt.ltl import holds, parse
from hierlt.planning import observed_word
from hierlt.synth import synthesize_routes

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"
FILES = sorted(PROBLEMS.glob("*.yaml"))
TEMPORAL = {"X", "F", "G", "U", "R", "W", "M"}

_load, _routes = helpers.cached_problem, helpers.cached_routes


def test_the_problem_files_are_there():
    names = {f.stem for f in FILES}
    assert {"office", "toy2d", "campus", "drone3d"} <= names


@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_loads(path):
    p = _load(path)
    assert p.name == path.stem
    assert len(p.workspace.regions) >= 2
    assert p.spec.start in p.workspace.region_cells


@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_plan_and_route(path):
    p = _load(path)
    lasso, rs = _routes(path)
    assert lasso.plan.prefix[0] == p.spec.start and lasso.plan.suffix
    assert set(rs.routes) == {f"{a}->{b}" for a, b in lasso.plan.pairs}
    ws = p.workspace
    areas = ws.region_areas  # a region's cells (the mazes' target is a box of cells)
    regions = {c: n for n, area in areas.items() for c in area}
    for name, cells in rs.routes.items():
        a, b = name.split("->")
        assert regions[tuple(cells[0])] == a and regions[tuple(cells[-1])] == b
        moves = np.abs(np.diff(cells, axis=0)).sum(axis=1)
        stay = a == b and len(cells) == 2 and not moves.any()
        assert stay or (moves == 1).all()  # a stay (c, c), or facet neighbours
        assert not {tuple(c) for c in cells} & ws.obstacles
        assert not {tuple(c) for c in cells[1:-1]} & set(regions)
    prefix, loop = observed_word(lasso.plan, rs.pair_routes())
    assert holds(parse(p.spec.formula), prefix, loop)


def test_campus_is_the_office_scaled_up():
    office, campus = _load(PROBLEMS / "office.yaml"), _load(PROBLEMS / "campus.yaml")
    assert np.prod(campus.workspace.cells) >= 4 * np.prod(office.workspace.cells)
    np.testing.assert_allclose(campus.workspace.cell_size, office.workspace.cell_size)
    for same in ("inputs", "disturbance", "dynamics", "tau"):
        assert getattr(campus, same) == getattr(office, same), same
    assert campus.synthesis == office.synthesis
    assert len(campus.workspace.regions) >= 6
    temporal = [f for f in parse(campus.spec.formula).subformulas() if f.op in TEMPORAL]
    assert len(temporal) >= 4
    assert {f.op for f in temporal} >= {"G", "F", "U"}


def test_campus_plan_visits_every_region_of_the_formula():
    lasso, rs = _routes(PROBLEMS / "campus.yaml")
    assert lasso.plan.prefix == ("p1",)
    assert set(lasso.plan.suffix) == {"p1", "p2", "p3", "p5", "p6"}
    assert len(rs.routes) == 6
    assert max(len(c) - 1 for c in rs.routes.values()) <= 30  # routes stay short


def test_drone3d_is_3d():
    p = _load(PROBLEMS / "drone3d.yaml")
    assert len(p.workspace.dims) == 3 and p.workspace.dims == p.state_names
    assert p.synthesis.valid_set == "full"
    assert p.workspace.obstacles


def _synthesize_and_check(path: Path, **kwargs):
    p = _load(path)
    _, rs = _routes(path)
    res = synthesize_routes(p, rs.routes, **kwargs)
    assert res.success, {n: r.message for n, r in res.routes.items()}
    assert set(res.certificates) == set(rs.routes)
    for name, r in res.routes.items():
        cert = res.certificates[name]
        assert r.status == "solved" and cert.ok, cert.message
        assert cert.checked == r.valid_symbols
    return p, res


@pytest.fixture(scope="module")
def drone_synth():
    return _synthesize_and_check(PROBLEMS / "drone3d.yaml", jobs=1)[1]


def test_drone3d_synthesizes_with_a_certificate(drone_synth):
    p, res = _load(PROBLEMS / "drone3d.yaml"), drone_synth
    for r in res.routes.values():  # full valid set: the first cell is covered by valid symbols
        assert r.steps[0].valid.all()
        assert r.iterations <= p.synthesis.max_iterations


def test_drone3d_closed_loop(drone_synth):
    path = PROBLEMS / "drone3d.yaml"
    lasso, rs = _routes(path)
    sim = hierlt.simulate(_load(path), lasso, rs, drone_synth, runs=10)
    assert sim.success, sim.message
    assert sim.counts.violations == 0 and sim.counts.runs_completed == 10


@pytest.mark.slow
def test_campus_synthesizes_with_a_certificate():
    _, res = _synthesize_and_check(PROBLEMS / "campus.yaml", jobs=2)
    assert all(r.alternative == 0 for r in res.routes.values())  # no plan revision needed
