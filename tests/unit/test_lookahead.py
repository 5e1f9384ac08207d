"""Steps that advance several cells (``synthesis.lookahead``, issue 14).

The line ``x' = u + d`` (d in [-0.05, 0.05], tau 1, cells of length 1) makes every
reach box known by hand: the box of a symbol ``[a, b]`` under ``u`` is
``[a + u - 0.05, b + u + 0.05]``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import hierlt
from hierlt import pipeline as pl
from hierlt.errors import InputError
from hierlt.problem import load_problem, parse_problem
from hierlt.synth import Layer3, certify, synthesize_routes
from hierlt.synth.steps import route_steps


def _line(tmp_path: Path, inputs: str, lookahead: int, cells: int = 4,
          formula: str = "F b") -> Path:
    path = tmp_path / f"line{lookahead}.yaml"
    path.write_text(f"""
name: line{lookahead}
state: {{x: {{range: [0, {cells}]}}}}
input: {{u: {inputs}}}
disturbance: {{d: [-0.05, 0.05]}}
dynamics: {{x: u + d}}
tau: 1
workspace: {{dims: [x], cells: [{cells}], regions: {{a: [0], b: [{cells - 1}]}}}}
spec: {{formula: "{formula}", start: a}}
synthesis: {{valid_set: full, lookahead: {lookahead}}}
simulation: {{runs: 20, cycles: 2}}
""")
    return path


def _solve(path: Path, name: str = "a->b"):
    problem = load_problem(path)
    routes = pl.route(problem, pl.plan(problem))
    res = synthesize_routes(problem, {name: routes.routes[name]}, jobs=1)
    return problem, routes.routes[name], res.routes[name], res.certificates.get(name)


def test_ahead_follows_the_links_to_the_goal(tmp_path: Path) -> None:
    ws = load_problem(_line(tmp_path, "[1]", 1)).workspace
    route = np.array([[0], [1], [2], [3]])
    assert [route_steps(ws, route, 1).ahead(k) for k in range(3)] == [(1,), (2,), (-1,)]
    assert [route_steps(ws, route, 3).ahead(k) for k in range(3)] == [(1, 2, -1), (2, -1), (-1,)]
    assert [route_steps(ws, route, 9).ahead(k) for k in range(3)] == [(1, 2, -1), (2, -1), (-1,)]


def test_a_step_lands_two_cells_ahead(tmp_path: Path) -> None:
    """[0, 1] under u = 1.5 reaches [1.45, 2.55]: two cells ahead, so with lookahead 2
    step 0 is valid unsplit, while the next cell alone needs quarters."""
    _, _, two, cert2 = _solve(_line(tmp_path, "[0.5, 1.0, 1.5]", 2))
    assert two.success and cert2.ok
    s0 = two.steps[0]
    assert len(s0.valid) == 1 and s0.valid.all() and s0.control[0] == 2  # u = 1.5
    _, _, one, cert1 = _solve(_line(tmp_path, "[0.5, 1.0, 1.5]", 1))
    assert one.success and cert1.ok
    assert len(one.steps[0].valid) == 4 and one.symbols > two.symbols


def test_no_box_lands_beyond_the_cells_ahead(tmp_path: Path) -> None:
    """u = 2 (tried first) takes [0, 1] to [1.95, 3.05], past the two cells ahead; the
    refiner takes u = 1.5, and the certificate refuses u = 2, and refuses the
    controller under lookahead 1."""
    problem, route, res, cert = _solve(_line(tmp_path, "[2.0, 1.5, 1.0, 0.5]", 2))
    assert res.success and cert.ok
    assert res.steps[0].control.tolist() == [1]  # u = 1.5
    forged = dataclasses.replace(res.steps[0], control=np.array([0]))
    bad = certify(problem, route, [forged, *res.steps[1:]])
    assert not bad.ok and bad.failure == (0, 0)
    one = problem.with_changes("synthesis", lookahead=1)
    assert not certify(one, route, res.steps).ok
    three = problem.with_changes("synthesis", lookahead=3)
    assert certify(three, route, [forged, *res.steps[1:]]).ok  # [1.95, 3.05] in cells 1..3


def test_each_part_of_a_box_meets_only_valid_places_of_its_cell(tmp_path: Path) -> None:
    """Without u = 0.5 the last cell keeps an invalid strip below x = 3 (and step 1 one
    below x = 2): the boxes ahead must miss both; a controller whose part in step 2's
    cell meets an invalid symbol there is refused."""
    problem, route, res, cert = _solve(_line(tmp_path, "[1.0, 1.5, 2.0]", 2))
    assert res.success and cert.ok, (res.message, cert)
    assert not res.steps[2].valid.all() and not res.steps[1].valid.all()
    tampered = list(res.steps)
    s2 = tampered[2]
    first = np.flatnonzero(s2.valid & (s2.lower[:, 0] <= 2.0))[0]  # the symbol at x = 2
    valid = s2.valid.copy()
    valid[first] = False
    tampered[2] = dataclasses.replace(s2, valid=valid)
    bad = certify(problem, route, tampered)
    assert not bad.ok and bad.failure[0] in (0, 1), bad


def test_the_closed_loop_skips_cells(tmp_path: Path) -> None:
    """An 8-cell corridor with |u| up to 2: under lookahead 2 every run follows its
    routes and the formula in fewer sampling steps than under lookahead 1."""
    steps = {}
    for la in (1, 2):
        problem = load_problem(_line(tmp_path, "[-2, -1.5, -1, -0.5, 0.5, 1, 1.5, 2]", la,
                                     cells=8, formula="G F a & G F b"))
        planned = pl.plan(problem)
        routes = pl.route(problem, planned)
        synth = pl.synthesize(problem, routes, jobs=1)
        assert synth.success
        sim = pl.simulate(problem, planned, routes, synth, runs=20)
        assert sim.success and sim.counts.runs_ok == 20, sim.message
        steps[la] = sim.counts.steps
    assert steps[2] < steps[1], steps


@pytest.mark.parametrize("extra, why", [
    ("measurement_error: {x: 0.01}", "measurement_error"),
])
def test_lookahead_refuses_a_measurement_error(tmp_path: Path, extra: str, why: str) -> None:
    text = _line(tmp_path, "[1]", 2).read_text().replace("lookahead: 2}", f"lookahead: 2, {extra}}}")
    problem = parse_problem(text)
    with pytest.raises(InputError, match=why):
        Layer3(problem)


def test_lookahead_refuses_a_drift_while_turning() -> None:
    office = load_problem(Path(__file__).resolve().parents[2] / "problems" / "office.yaml")
    drifting = office.with_changes("synthesis", lookahead=2, reorient_disturbance=())
    with pytest.raises(InputError, match="without drift"):
        hierlt.synth.check_lookahead(drifting)
    hierlt.synth.check_lookahead(office.with_changes("synthesis", lookahead=2))  # no drift


def test_a_step_is_rechecked_when_any_valid_set_ahead_grows(tmp_path: Path) -> None:
    """Not only the next one: its symbols were invalid against the old valid sets."""
    from hierlt.synth.refine import _Refiner

    problem = load_problem(_line(tmp_path, "[0.5, 1.0, 1.5]", 2))
    R = _Refiner(Layer3(problem), np.array([[0], [1], [2], [3]]))
    before = R.targets.version(0)
    R.steps[2].version += 1                     # the second step ahead of step 0 grew
    assert R.targets.version(0) > before
    calls: list[int] = []
    R.valid_set = lambda l: calls.append(l) or l == 2  # type: ignore[method-assign]
    R.refine(2, 0)                              # step 2 grows, step 1 does not
    assert calls == [2, 1, 0]


def test_check_refuses_lookahead_with_a_measurement_error_in_one_line(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from hierltl_cli.main import app

    path = _line(tmp_path, "[1]", 2)
    path.write_text(path.read_text().replace("lookahead: 2}", "lookahead: 2, "
                                                               "measurement_error: {x: 0.01}}"))
    res = CliRunner().invoke(app, ["check", str(path)])
    assert res.exit_code == 2, (res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "synthesis.lookahead > 1" in lines[0] and "Traceback" not in lines[0]
