"""The office case study of the paper: known figures, and crash safety of layer 3."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import hierlt
from hierlt.ltl import holds, parse
from hierlt.pipeline import plan, route
from hierlt.planning import observed_word
from hierlt.synth import synthesize_routes

OFFICE = Path(__file__).resolve().parents[2] / "problems" / "office.yaml"


@pytest.fixture(scope="module")
def office():
    return hierlt.load_problem(OFFICE)


@pytest.fixture(scope="module")
def office_plan(office):
    return plan(office)


@pytest.fixture(scope="module")
def office_routes(office, office_plan):
    return route(office, office_plan)


def test_plan_is_the_papers(office_plan):
    p = office_plan.plan
    assert p.prefix == ("p1", "p2", "p4", "p3") and p.suffix == ("p2", "p4")
    assert p.pairs == (("p1", "p2"), ("p2", "p4"), ("p4", "p3"), ("p3", "p2"), ("p4", "p2"))
    assert p.cost == 70 + 10 * 34  # beta = 10; route lengths 12 + 17 + 22 + 19 and 17 + 17


def test_routes_avoid_walls_and_other_regions(office, office_routes):
    ws = office.workspace
    regions = ws.region_cells
    for name, cells in office_routes.routes.items():
        a, b = name.split("->")
        assert tuple(cells[0]) == regions[a] and tuple(cells[-1]) == regions[b]
        assert (np.abs(np.diff(cells, axis=0)).sum(axis=1) == 1).all()
        inner = {tuple(c) for c in cells[1:-1]}
        assert not inner & ws.obstacles
        assert not inner & set(regions.values())


def test_word_of_cells_satisfies_the_formula(office, office_plan, office_routes):
    prefix, loop = observed_word(office_plan.plan, office_routes.pair_routes())
    assert holds(parse(office.spec.formula), prefix, loop)
    assert sum(1 for letter in prefix + loop if letter) == 6  # p1 p2 p4 p3 | p2 p4


def test_one_route_is_synthesized_and_certified(office, office_routes):
    name = "p1->p2"
    res = synthesize_routes(office, {name: office_routes.routes[name]}, jobs=1)
    r = res.routes[name]
    assert r.success, r.message
    assert res.certificates[name].ok
    assert 30 <= r.iterations <= 100  # the paper: 40 to 76 per route


_CHILD = textwrap.dedent("""
    import sys
    import time
    import numpy as np
    import hierlt
    from hierlt.pipeline import plan, route
    from hierlt.synth import synthesize_routes
    p = hierlt.load_problem(sys.argv[1])
    rs = route(p, plan(p))
    names = sys.argv[3].split(",")

    def slow(name, progress):  # the second route lasts long enough to be caught running
        if name == names[1]:
            time.sleep(0.05)

    synthesize_routes(p, {n: rs.routes[n] for n in names}, jobs=1, checkpoint_dir=sys.argv[2],
                      checkpoint_every=0.05, progress=slow)
    print("finished", flush=True)
""")


@pytest.mark.parametrize("path, names", [
    pytest.param(OFFICE.with_name("toy2d.yaml"), ["p2->p3", "p1->p2"], id="toy2d"),
    pytest.param(OFFICE, ["p4->p2", "p1->p2"], marks=pytest.mark.slow, id="office"),
])
def test_resume_after_kill_9_loses_nothing(path, names, tmp_path):
    """A real kill -9 of a child in the middle of its second route: the finished route
    and the periodic snapshot of the running one survive, and --resume ends with the
    controllers an uninterrupted run computes (on toy2d; on the office in make test-slow)."""
    office = hierlt.load_problem(path)
    office_routes = route(office, plan(office))
    ckpt = tmp_path / "ckpt"
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(path), str(ckpt),
                              ",".join(names)], stdout=subprocess.PIPE, text=True)
    done = ckpt / f"{names[0].replace('->', '__to__')}.done.h5"
    partial = ckpt / f"{names[1].replace('->', '__to__')}.partial.h5"
    deadline = time.monotonic() + 120
    try:
        while not (done.exists() and partial.exists()):
            assert child.poll() is None, "the child finished before it could be killed"
            assert time.monotonic() < deadline
            time.sleep(0.01)
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == -signal.SIGKILL
    notes: list[str] = []
    routes = {n: office_routes.routes[n] for n in names}
    resumed = synthesize_routes(office, routes, jobs=1, checkpoint_dir=ckpt, resume=True,
                                notify=notes.append)
    assert any("finished checkpoint" in m for m in notes) and any(
        "resumed from its checkpoint" in m for m in notes), notes
    clean = synthesize_routes(office, routes, jobs=1)
    for n in names:
        a, b = resumed.routes[n], clean.routes[n]
        assert a.success and b.success and a.iterations == b.iterations
        for sa, sb in zip(a.steps, b.steps, strict=True):
            np.testing.assert_array_equal(sa.lower, sb.lower)
            np.testing.assert_array_equal(sa.control, sb.control)
        assert resumed.certificates[n].ok


@pytest.mark.slow
def test_all_routes_any_jobs_same_controllers(office, office_routes):
    one = synthesize_routes(office, office_routes.routes, jobs=1)
    two = synthesize_routes(office, office_routes.routes, jobs=2)
    assert one.success and two.success
    for n in office_routes.routes:
        for sa, sb in zip(one.routes[n].steps, two.routes[n].steps, strict=True):
            np.testing.assert_array_equal(sa.lower, sb.lower)
            np.testing.assert_array_equal(sa.control, sb.control)


@pytest.mark.parametrize("path, name", [
    pytest.param(OFFICE.with_name("toy2d.yaml"), "p1->p2", id="toy2d"),
    pytest.param(OFFICE, "p4->p2", marks=pytest.mark.slow, id="office"),
])
def test_batching_the_next_candidates_changes_no_decision(path, name, monkeypatch):
    """A round that computes few reach boxes adds the next candidates of its symbols: more
    boxes, fewer batches, the same controller (on toy2d in make test, the office in
    make test-slow)."""
    from hierlt.synth import Layer3, refine, refine_route

    problem = hierlt.load_problem(path)
    cells = route(problem, plan(problem)).routes[name][:6]
    a = refine_route(Layer3(problem), cells)
    monkeypatch.setattr(refine, "_BATCH", 0)  # every round computes only its own boxes
    b = refine_route(Layer3(problem), cells)
    assert a.reach_pairs > b.reach_pairs
    for sa, sb in zip(a.steps, b.steps, strict=True):
        for key in ("lower", "upper", "valid", "control"):
            np.testing.assert_array_equal(getattr(sa, key), getattr(sb, key))


@pytest.mark.parametrize("path, name", [
    pytest.param(OFFICE.with_name("toy2d.yaml"), "p1->p2", id="toy2d"),
    pytest.param(OFFICE, "p4->p2", marks=pytest.mark.slow, id="office"),
])
def test_point_prefilter_changes_no_decision(path, name):
    """On toy2d in make test; on the office (3 states) in make test-slow."""
    from hierlt.synth import Layer3, refine_route

    office = hierlt.load_problem(path)
    plain = Layer3(office)
    plain.dynamics = None
    cells = route(office, plan(office)).routes[name][:6]  # the first five steps of a route
    a, b = refine_route(Layer3(office), cells), refine_route(plain, cells)
    assert a.reach_pairs * 3 < b.reach_pairs
    for sa, sb in zip(a.steps, b.steps, strict=True):
        np.testing.assert_array_equal(sa.lower, sb.lower)
        np.testing.assert_array_equal(sa.control, sb.control)
