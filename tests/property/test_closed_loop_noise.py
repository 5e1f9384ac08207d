"""Measurement error in the closed loop (issue 13): a controller synthesized with
``synthesis.measurement_error`` survives measurement noise within that bound, random or
chosen by the adversary (``simulation.adversarial``); the plain controller, driven by the
same measurements, leaves its cells."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hierlt import pipeline as pl
from hierlt.problem import load_problem

TOY = Path(__file__).resolve().parents[2] / "problems" / "toy2d.yaml"
NOISE = {"x": 0.1, "y": 0.1}
RUNS = 40


def _controller(error: tuple[tuple[str, float], ...]):
    problem = load_problem(TOY).with_changes("synthesis", measurement_error=error)
    planned = pl.plan(problem)
    routes = pl.route(problem, planned)
    synth = pl.synthesize(problem, routes, jobs=1)
    assert synth.success
    return problem, planned, routes, synth


@pytest.fixture(scope="module")
def plain():
    return _controller(())


@pytest.fixture(scope="module")
def bounded():
    return _controller(tuple(NOISE.items()))


def _simulate(controller, noise: float, adversarial: bool, **kw):
    return pl.simulate(*controller, runs=kw.pop("runs", RUNS), adversarial=adversarial,
                       measurement_noise={"x": noise, "y": noise}, **kw)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("adversarial", [False, True])
def test_measurement_error_makes_the_controller_survive_noise(bounded, adversarial: bool) -> None:
    res = _simulate(bounded, 0.1, adversarial)
    assert res.success, res.message
    assert res.counts.runs_ok == RUNS


@pytest.mark.timeout(300)
def test_plain_controller_escapes_under_the_same_noise(plain) -> None:
    res = _simulate(plain, 0.1, False)
    assert not res.success
    assert res.counts.left_cell + res.counts.no_valid_symbol > 0, res.message


@pytest.mark.timeout(300)
def test_the_adversary_finds_escapes_that_random_noise_misses(plain) -> None:
    """At half the noise, random measurements pass every run; chosen ones do not."""
    assert _simulate(plain, 0.05, False).counts.runs_ok == RUNS
    res = _simulate(plain, 0.05, True)
    assert res.counts.runs_ok < RUNS * 0.9, res.message
    assert res.counts.left_cell + res.counts.no_valid_symbol > 0


@pytest.mark.timeout(300)
def test_the_adversarial_disturbance_cannot_break_a_sound_controller(plain) -> None:
    """Without noise the plain controller is proven for every disturbance in D."""
    res = _simulate(plain, 0.0, True)
    assert res.success, res.message


def _depths(problem, res) -> np.ndarray:
    """Distance of every sample to the nearest grid line of the workspace (its cell's facets)."""
    ws = problem.workspace
    axes = list(ws.axes)
    pts = np.concatenate([t.samples[~np.isnan(t.samples).any(axis=1)][:, axes] for t in res.runs])
    frac = np.mod((pts - np.asarray(ws.lower)) / ws.cell_size, 1.0)
    return (np.minimum(frac, 1.0 - frac) * ws.cell_size).min(axis=1)


@pytest.mark.timeout(300)
def test_the_adversarial_disturbance_is_a_worst_corner(plain) -> None:
    """It is chosen, not drawn (two seeds from one initial state give one trajectory), and
    it drives the samples nearer to their cells' facets than random disturbances do."""
    z0 = np.array([2.5, 2.5])
    a = _simulate(plain, 0.0, True, runs=2, seed=1, initial=z0)
    b = _simulate(plain, 0.0, True, runs=2, seed=2, initial=z0)
    assert np.array_equal(a.runs[0].states, b.runs[0].states)
    rnd = _simulate(plain, 0.0, False, runs=10)
    adv = _simulate(plain, 0.0, True, runs=10)
    assert rnd.success and adv.success
    assert np.median(_depths(plain[0], adv)) < 0.95 * np.median(_depths(plain[0], rnd))  # 0.91 measured


@pytest.mark.timeout(300)
def test_the_adversary_gives_the_same_runs_in_small_chunks(plain, monkeypatch) -> None:
    """Memory is bounded by flowing the candidates in chunks; the choice does not change."""
    from hierlt.sim import sensor

    whole = _simulate(plain, 0.05, True, runs=4)
    monkeypatch.setattr(sensor, "MAX_POINTS", 1)  # one input per chunk
    chunked = _simulate(plain, 0.05, True, runs=4)
    for a, b in zip(whole.runs, chunked.runs, strict=True):
        assert np.array_equal(a.states, b.states) and np.array_equal(a.controls, b.controls)
