"""The office for a real robot (problems/office_robot.yaml, issue 13), in make test-slow:
its controller holds against the adversary (measured state and disturbance chosen against
it, within the bounds it was synthesized for); the plain office controller does not."""

from __future__ import annotations

from pathlib import Path

import pytest

from hierlt import pipeline as pl
from hierlt.problem import load_problem

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"
ROBOT = load_problem(PROBLEMS / "office_robot.yaml")
NOISE = dict(ROBOT.simulation.measurement_noise)


def _closed_loop(problem, runs: int):
    planned = pl.plan(problem)
    routes = pl.route(problem, planned)
    synth = pl.synthesize(problem, routes, jobs=2)
    assert synth.success
    return pl.simulate(problem, planned, routes, synth, runs=runs, measurement_noise=NOISE,
                       adversarial=True)


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_the_robot_controller_holds_against_the_adversary() -> None:
    res = _closed_loop(ROBOT, 100)
    assert res.success, res.message
    assert res.counts.runs_ok == 100


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_the_plain_office_controller_fails_against_the_adversary() -> None:
    res = _closed_loop(load_problem(PROBLEMS / "office.yaml"), 40)
    assert not res.success
    assert res.counts.left_cell + res.counts.no_valid_symbol > 0, res.message
