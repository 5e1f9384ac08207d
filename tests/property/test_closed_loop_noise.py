"""Measurement error in the closed loop (issue 13): a controller synthesized with
``synthesis.measurement_error`` survives measurement noise within that bound; the plain
controller, driven by the same noisy measurements, leaves its cells."""

from __future__ import annotations

from pathlib import Path

import pytest

from hierlt import pipeline as pl
from hierlt.problem import load_problem

TOY = Path(__file__).resolve().parents[2] / "problems" / "toy2d.yaml"
NOISE = {"x": 0.1, "y": 0.1}


def _closed_loop(error: tuple[tuple[str, float], ...]):
    problem = load_problem(TOY).with_changes("synthesis", measurement_error=error)
    planned = pl.plan(problem)
    routes = pl.route(problem, planned)
    synth = pl.synthesize(problem, routes, jobs=1)
    assert synth.success
    return pl.simulate(problem, planned, routes, synth, runs=40, measurement_noise=NOISE)


@pytest.mark.timeout(300)
def test_measurement_error_makes_the_controller_survive_noise() -> None:
    res = _closed_loop(tuple(NOISE.items()))
    assert res.success, res.message
    assert res.counts.runs_ok == 40


@pytest.mark.timeout(300)
def test_plain_controller_escapes_under_the_same_noise() -> None:
    res = _closed_loop(())
    assert not res.success
    assert res.counts.left_cell + res.counts.no_valid_symbol > 0, res.message
