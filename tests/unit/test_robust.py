"""Guarantees for a real robot (issues 13 and 14): margins, measurement error, the bounds of a
re-orientation under the full disturbance, and the simulator's derived rotation time limit."""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import helpers
import numpy as np
import pytest

from hierlt import pipeline as pl
from hierlt.errors import ProblemFileError
from hierlt.problem import load_problem, parse_problem
from hierlt.synth import certify
from hierlt.synth.rotation import rotation_bound

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(Path(__file__).parent))
from test_simulation import CORRIDOR, corridor  # noqa: E402

OFFICE = ROOT / "problems" / "office.yaml"
TOY = ROOT / "problems" / "toy2d.yaml"


# -- the file fields ---------------------------------------------------------------

def test_margin_is_a_number_or_a_map_per_workspace_dimension() -> None:
    text = CORRIDOR.replace("  valid_set: projection", "  valid_set: projection\n  margin: 0.01")
    assert parse_problem(text).synthesis.margin == (("x", 0.01), ("y", 0.01))
    text = CORRIDOR.replace("  valid_set: projection", "  valid_set: projection\n  margin: {x: 0.02}")
    assert parse_problem(text).synthesis.margin == (("x", 0.02),)
    for bad in ("margin: {theta: 0.1}", "margin: -1", "measurement_error: {x: -0.1}",
                "measurement_error: {q: 0.1}"):
        with pytest.raises(ProblemFileError):
            parse_problem(CORRIDOR.replace("  valid_set: projection",
                                           f"  valid_set: projection\n  {bad}"))


def test_measurement_fields_are_read() -> None:
    text = CORRIDOR.replace("  valid_set: projection", "  valid_set: projection\n"
                            "  measurement_error: {x: 0.02, theta: 0.01}")
    text = text.replace("simulation: {seed: 3, cycles: 2, runs: 8}",
                        "simulation: {seed: 3, runs: 8, measurement_noise: {x: 0.02}}")
    p = parse_problem(text)
    assert p.synthesis.measurement_error == (("x", 0.02), ("theta", 0.01))
    assert p.simulation.measurement_noise == (("x", 0.02),)


# -- the rotation bound -------------------------------------------------------------

def test_rotation_bound_of_the_office() -> None:
    office = load_problem(OFFICE)
    opt_in = rotation_bound(office)  # reorient: {disturbance: {d1: 0, d2: 0}}
    assert opt_in is not None and opt_in.axis == 2
    assert math.isclose(opt_in.rate, 0.27) and math.isclose(opt_in.duration, math.pi / 0.27)
    assert (opt_in.drift == 0).all()  # the paper's assumption: exactly no drift (f_x = 0*cos + 0)
    honest = rotation_bound(office.with_changes("synthesis", reorient_disturbance=()))
    assert honest is not None
    assert np.allclose(honest.drift[:2], 0.05 * math.pi / 0.27) and honest.drift[2] == 0
    U = office.input_values[honest.inputs]
    assert (U[:, 0] == 0).all() and sorted(U[:, 1]) == [-0.3, 0.3]
    full = office.with_changes("synthesis", valid_set="full")
    assert rotation_bound(full) is None


def test_drift_erodes_the_valid_set() -> None:
    """Without the opt-in the reach boxes are padded by the drift: fewer symbols are valid."""
    from hierlt.synth import Layer3
    from hierlt.synth.refine import _Refiner

    problem = parse_problem(CORRIDOR)
    honest = problem.with_changes("synthesis", reorient_disturbance=())
    route = np.array([[0, 0], [1, 0], [2, 0], [3, 0]])
    box = np.array([[3.45, 0.95, -0.1]]), np.array([[3.55, 1.05, 0.1]])
    for p, expected in ((problem, True), (honest, True)):
        R = _Refiner(Layer3(p), route)
        assert R.targets.ok(2, *box)[0] == expected
    edge = np.array([[3.02, 0.95, -0.1]]), np.array([[3.1, 1.05, 0.1]])
    assert _Refiner(Layer3(problem), route).targets.ok(2, *edge)[0]
    assert not _Refiner(Layer3(honest), route).targets.ok(2, *edge)[0]  # within the drift


# -- issue 14: the rotation time limit ------------------------------------------------

def _slow_turn(tau: float):
    problem, plan, routes, synth = corridor()
    problem = dataclasses.replace(problem, tau=tau)
    init = np.array([[0.5, 1.0, 3.0]] * 4)  # a turn of ~2.9 rad: > 10 tau = 2.4 s at 0.3 rad/s
    return problem, plan, routes, synth, init


def test_rotation_limit_is_derived_from_the_rotation_inputs() -> None:
    problem, plan, routes, synth, init = _slow_turn(0.24)
    old = pl.simulate(problem, plan, routes, synth, runs=4, initial=init, max_reorient=2.4)
    assert old.counts.reorient_failed == 4  # the old fixed limit of 10 tau fails a correct turn
    new = pl.simulate(problem, plan, routes, synth, runs=4, initial=init, cycles=1)
    assert new.counts.reorient_failed == 0
    assert new.counts.reorientations >= 4


# -- margins -------------------------------------------------------------------------

@pytest.fixture(scope="module")
def toy_routes():
    problem = load_problem(TOY)
    planned = pl.plan(problem)
    return problem, pl.route(problem, planned)


@pytest.fixture(scope="module")
def toy_plain(toy_routes, tmp_path_factory):
    """toy2d synthesized with the defaults (no margin, ``control: first``), from the session's
    shared run folder."""
    problem, _ = toy_routes
    return pl.Run(problem, helpers.toy2d_shared(tmp_path_factory)).synthesize(jobs=1)


@pytest.mark.timeout(300)
def test_robust_control_gives_larger_margins_than_first(toy_routes, toy_plain) -> None:
    problem, routes = toy_routes
    first = toy_plain
    robust = pl.synthesize(problem.with_changes("synthesis", control="robust"), routes, jobs=1)
    assert first.success and robust.success
    a = [first.routes[n].margin for n in first.routes]
    b = [robust.routes[n].margin for n in first.routes]
    assert all(y >= x - 1e-12 for x, y in zip(a, b)) and sum(b) > sum(a), (a, b)


@pytest.mark.timeout(300)
def test_margin_is_kept_recorded_and_certified(toy_routes, toy_plain) -> None:
    problem, routes = toy_routes
    p = problem.with_changes("synthesis", margin=(("x", 0.05), ("y", 0.05)))
    res = pl.synthesize(p, routes, jobs=1)
    assert res.success
    for name, r in res.routes.items():
        assert all(s.margin >= 0.05 for s in r.steps), name
        assert res.certificates[name].ok and "smallest margin" in res.certificates[name].message
        # an over-claimed margin is caught by the certificate
        steps = list(r.steps)
        steps[0] = dataclasses.replace(steps[0], margin=steps[0].margin + 0.5)
        assert not certify(p, r.route, steps).ok
    # and so is a controller made without the margin, on a route where it falls short
    plain = toy_plain
    short = [n for n, r in plain.routes.items() if min(s.margin for s in r.steps) < 0.05]
    assert short
    for name in short:
        r = plain.routes[name]
        assert certify(problem, r.route, r.steps).ok
        assert not certify(p, r.route, r.steps).ok


@pytest.fixture(scope="module")
def toy_measured(toy_routes):
    """One toy2d route synthesized with a measurement error of 0.02 in x and y."""
    problem, routes = toy_routes
    p = problem.with_changes("synthesis", measurement_error=(("x", 0.02), ("y", 0.02)))
    name = next(iter(routes.routes))
    return p, pl.synthesize(p, pl.RouteSet({name: routes.routes[name]}), jobs=1).routes[name]


@pytest.mark.timeout(300)
def test_measurement_error_is_certified_from_the_grown_symbols(toy_measured) -> None:
    """With a measurement error the certificate re-reaches every valid symbol grown by it
    (clipped to the step's cell): the reach of a grown box is not the grown reach box."""
    from hierlt.synth.partition import step_box
    from hierlt.synth.refine import make_reach

    p, r = toy_measured
    error = np.array([0.02, 0.02])
    engine, calls = make_reach(p), []

    class Spy:
        def reach(self, lo, hi, u):
            calls.append((lo, hi))
            return engine.reach(lo, hi, u)

        def reach_with_tube(self, lo, hi, u):
            return engine.reach_with_tube(lo, hi, u)

    assert certify(p, r.route, r.steps, reach=Spy()).ok
    for k, step in enumerate(r.steps):
        box = step_box(p, r.route[k])
        v = step.valid
        want = (np.maximum(step.lower[v] - error, box[0]), np.minimum(step.upper[v] + error, box[1]))
        assert any(np.array_equal(lo, want[0]) and np.array_equal(hi, want[1]) for lo, hi in calls), k


@pytest.mark.timeout(300)
def test_recorded_margins_match_an_independent_recomputation(toy_routes, toy_plain) -> None:
    """The margin stored per step is the smallest symbol margin that the certificate's own
    float coverage gives (``symbol_margins``), to the bisection's resolution."""
    from hierlt.synth.certificate import symbol_margins

    problem, _ = toy_routes
    res = toy_plain
    tol = 1e-8 * float(np.max(problem.workspace.cell_size))
    for name, r in res.routes.items():
        again = symbol_margins(problem, r.route, r.steps)
        assert [len(m) for m in again] == [int(s.valid.sum()) for s in r.steps]
        for k, (step, m) in enumerate(zip(r.steps, again, strict=True)):
            assert abs(step.margin - m.min()) <= tol, (name, k, step.margin, m.min())
    # the margins see the next step's valid set, not only its cell: invalidating half of
    # step 1 lowers some margins of step 0 and raises none
    name, r = next((n, r) for n, r in res.routes.items() if len(r.steps) > 1)
    steps = list(r.steps)
    valid = steps[1].valid.copy()
    valid[np.flatnonzero(valid)[::2]] = False
    steps[1] = dataclasses.replace(steps[1], valid=valid)
    before = symbol_margins(problem, r.route, r.steps)[0]
    after = symbol_margins(problem, r.route, steps)[0]
    assert (after <= before + tol).all() and (after < before - tol).any()


@pytest.mark.slow  # two office syntheses: about 3 min with jobs=2
@pytest.mark.timeout(1800)
def test_robust_control_puts_the_office_symbols_deeper() -> None:
    """On the office, ``control: robust`` keeps the smallest margin of ``first`` (set by
    symbols with one valid input) and raises the median margin of every route."""
    from hierlt.synth.certificate import symbol_margins

    problem = load_problem(OFFICE)
    routes = pl.route(problem, pl.plan(problem))
    margins = {}
    for control in ("first", "robust"):
        p = problem.with_changes("synthesis", control=control)
        res = pl.synthesize(p, routes, jobs=2)
        assert res.success
        margins[control] = {n: np.concatenate(symbol_margins(p, r.route, r.steps))
                            for n, r in res.routes.items()}
    for name, first in margins["first"].items():
        robust = margins["robust"][name]
        assert robust.min() >= first.min() - 1e-9, name
        assert np.median(robust) > np.median(first), name
