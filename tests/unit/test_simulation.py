"""Closed-loop simulation: toy2d closed loop, wrong controllers, intersample and formula checks."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import helpers
import numpy as np
import pytest

from hierlt import artifacts
from hierlt.errors import BudgetExceeded, InputError
from hierlt.ltl import holds
from hierlt.pipeline import RouteSet, Run
from hierlt.planning import Plan
from hierlt.problem import load_problem, parse_problem
from hierlt.sim import (
    SimulationResult,
    disturbance_signal,
    segment_hits_obstacle,
    simulate,
    word_violation,
)
from hierlt.synth import RouteResult, StepController, SynthesisResult, certify

TOY = Path(__file__).resolve().parents[2] / "problems" / "toy2d.yaml"


def toy_run(tmp_path_factory: pytest.TempPathFactory):
    """toy2d planned, routed and synthesized once per session (later modules load synth.h5)."""
    problem = load_problem(TOY)
    run = Run(problem, helpers.toy2d_shared(tmp_path_factory))
    plan = run.plan().plan
    routes = run.route()
    synth = run.synthesize(jobs=1)
    assert synth.success, {n: r.message for n, r in synth.routes.items()}
    return problem, plan, routes, synth


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return toy_run(tmp_path_factory)


@pytest.fixture(scope="module")
def toy_sim(toy):
    problem, plan, routes, synth = toy
    return simulate(problem, plan, routes, synth, runs=20, seed=0)


# ---------------------------------------------------------------------------
# toy2d closed loop
# ---------------------------------------------------------------------------

def test_toy_closed_loop_has_no_violation(toy, toy_sim):
    problem, plan, routes, synth = toy
    res = toy_sim
    assert res.success and res.status == "ok", res.message
    c = res.counts
    assert c.violations == 0 and c.runs == c.runs_ok == c.runs_completed == 20
    assert c.formula_checked == 20 and c.word_differs == 0
    K = sum(res.leg_steps)
    assert c.steps == 20 * K and c.samples_checked == 20 * (K + 1)
    # the mission: prefix legs then the suffix legs, cycles times
    assert res.mission[:res.prefix_legs] == ("p1->p2",)
    assert res.mission[res.prefix_legs:] == ("p2->p3", "p3->p2") * problem.simulation.cycles
    ws = problem.workspace
    for tr in res.runs:
        assert tr.samples.shape == (K + 1, 2) and tr.controls.shape == (K,)
        assert (tr.controls >= 0).all()
        assert np.array_equal(tr.inputs, problem.input_values[tr.controls])
        for j in range(K + 1):  # each sample in its cell
            cell = routes.routes[res.mission[tr.leg[j]]][tr.step[j]]
            lo, hi = ws.cell_box(cell)
            assert (tr.samples[j] >= lo - 1e-9).all() and (tr.samples[j] <= hi + 1e-9).all()
        assert tr.labels[0] == "p1" and tr.labels[-1] == "p2"
        assert np.all(np.diff(tr.times) > 0) and tr.times[-1] == pytest.approx(K * problem.tau)
        assert np.allclose(tr.sample_times, np.arange(K + 1) * problem.tau)


def test_toy_is_deterministic_and_independent_of_batching(toy, toy_sim):
    problem, plan, routes, synth = toy
    again = simulate(problem, plan, routes, synth, runs=20, seed=0, batch=7)
    few = simulate(problem, plan, routes, synth, runs=3, seed=0)
    other = simulate(problem, plan, routes, synth, runs=3, seed=1)
    for a, b in zip(toy_sim.runs, again.runs):
        assert np.array_equal(a.states, b.states) and np.array_equal(a.controls, b.controls)
    for a, b in zip(toy_sim.runs, few.runs):
        assert np.array_equal(a.states, b.states)
    assert not np.array_equal(few.runs[0].states, other.runs[0].states)
    assert toy_sim.counts == again.counts


def test_payload_roundtrip_through_hdf5(toy_sim, tmp_path):
    tree = toy_sim.to_payload()
    path = artifacts.write(tmp_path / "sim.h5", tree, artifacts.Meta("sim", "0" * 64))
    back = SimulationResult.from_payload(artifacts.read(path, "sim").payload)
    assert back.success == toy_sim.success and back.counts == toy_sim.counts
    assert back.mission == toy_sim.mission and back.leg_steps == toy_sim.leg_steps
    assert back.prefix == toy_sim.prefix and back.suffix == toy_sim.suffix
    for a, b in zip(toy_sim.runs, back.runs):
        assert np.array_equal(a.states, b.states) and np.array_equal(a.times, b.times)
        assert np.array_equal(a.samples, b.samples) and a.labels == b.labels
        assert np.array_equal(a.controls, b.controls) and a.reorient_after.shape == (0, 2)


def test_noise_settings_are_recorded_in_sim_h5(toy, toy_sim, tmp_path):
    """sim.h5 says under what noise it ran; a file from before these attrs reads as none."""
    import h5py

    assert toy_sim.measurement_noise == (0.0, 0.0) and not toy_sim.adversarial
    res = simulate(*toy, runs=2, measurement_noise={"y": 0.05}, adversarial=True)
    assert res.measurement_noise == (0.0, 0.05) and res.adversarial
    path = artifacts.write(tmp_path / "sim.h5", res.to_payload(), artifacts.Meta("sim", "0" * 64))
    back = SimulationResult.from_payload(artifacts.read(path, "sim").payload)
    assert back.measurement_noise == (0.0, 0.05) and back.adversarial
    with h5py.File(path, "a") as f:
        for key in ("measurement_noise", "measurement_noise.json", "adversarial"):
            f["simulation"].attrs.pop(key, None)
    old = SimulationResult.from_payload(artifacts.read(path, "sim", verify=False).payload)
    assert old.measurement_noise == () and not old.adversarial


def test_progress_and_bad_options(toy):
    problem, plan, routes, synth = toy
    seen = []
    simulate(problem, plan, routes, synth, runs=3, batch=2, progress=lambda d, t: seen.append((d, t)))
    assert seen == [(2, 3), (3, 3)]
    for kw in ({"runs": 0}, {"cycles": 0}, {"seed": -1}, {"dense_dt": 0.0},
               {"dense_dt": 10 * problem.tau}, {"initial": np.zeros(3)}, {"max_reorient": -1},
               {"batch": 0}):
        with pytest.raises(InputError):
            simulate(problem, plan, routes, synth, **{"runs": 2, **kw})
    with pytest.raises(InputError, match="not in the route set"):
        simulate(problem, plan, RouteSet({}), synth, runs=1)


def test_the_traces_must_fit_the_memory_budget(toy, toy_sim, tmp_path_factory, tmp_path):
    """The traces are checked against ``max_memory`` before the first run: the estimate is
    at most what the traces of a real simulation hold, so a budget they fit is kept, and
    one byte less is refused."""
    from hierlt.sim.mission import _trace_bytes

    problem, plan, routes, synth = toy
    substeps = round(problem.tau / toy_sim.dense_dt)
    one = _trace_bytes(problem, sum(toy_sim.leg_steps), substeps)
    held = [sum(getattr(tr, f.name).nbytes for f in dataclasses.fields(tr)
                if isinstance(getattr(tr, f.name), np.ndarray)) for tr in toy_sim.runs]
    assert 0.5 * min(held) < one <= min(held)
    simulate(problem, plan, routes, synth, runs=2, max_memory=2 * one)
    with pytest.raises(BudgetExceeded, match=r"^keeping the traces of 2 runs \("):
        simulate(problem, plan, routes, synth, runs=2, max_memory=2 * one - 1)
    with pytest.raises(BudgetExceeded, match=r"^keeping the traces of 2 runs \("):
        # (forced: another test may have left a fresh sim.h5 of 2 runs in the shared folder)
        folder = shutil.copytree(helpers.toy2d_shared(tmp_path_factory), tmp_path / "run")
        Run(problem, folder).simulate(runs=2, max_memory=one, force=True)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("option", ["runs: 100000000000", "runs: 2", "dense_dt"])
def test_hostile_simulation_sizes_end_at_once_under_a_memory_cap(
        toy, option, tmp_path, tmp_path_factory):
    """``simulation.runs`` of 1e11 (which ran for ever), or a step of tau * 1e-10 (an
    array of 10^10 rows): a BudgetExceeded within seconds, under a 3 GiB cap, in a
    process that loads the toy's controllers; the ordinary run beside them succeeds."""
    import resource
    import shutil
    import subprocess
    import sys
    import time

    folder = shutil.copytree(helpers.toy2d_shared(tmp_path_factory), tmp_path / "run")
    text = TOY.read_text()
    if option.startswith("runs"):
        text = text.replace("runs: 20", option)
        assert option in text
    path = tmp_path / "toy.yaml"
    path.write_text(text)
    code = ("import sys, hierlt\n"
            "from hierlt.pipeline import Run\n"
            "from hierlt.errors import BudgetExceeded\n"
            f"run = Run(hierlt.load_problem({str(path)!r}), {str(folder)!r})\n"
            "kw = {'dense_dt': run.problem.tau * 1e-10} if sys.argv[1] == 'dense_dt' else {}\n"
            "p, r, s = run.plan().plan, run.route(), run.synthesize(jobs=1)\n"
            "try:\n"
            "    res = hierlt.simulate(run.problem, p, r, s, **kw)\n"
            "except BudgetExceeded as e:\n"
            "    print(e, file=sys.stderr); sys.exit(1)\n"
            "print(res.status)\n")
    cap = 3 * 2**30
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", code, option], capture_output=True, text=True,
                          timeout=110, preexec_fn=lambda: resource.setrlimit(
                              resource.RLIMIT_AS, (cap, cap)))
    if option == "runs: 2":
        assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr
        return
    assert proc.returncode == 1, (proc.stdout, proc.stderr)
    assert proc.stderr.startswith("keeping the traces of "), proc.stderr
    assert "over the memory budget" in proc.stderr and "Traceback" not in proc.stderr
    assert time.monotonic() - t0 < 100


def test_errors_in_the_plans_word_propagate(toy, monkeypatch):
    """The plan's word (for ``word_differs``) is no longer computed under ``except Exception``."""
    import hierlt.planning

    problem, plan, routes, synth = toy

    def broken(*args, **kwargs):
        raise RuntimeError("bug in observed_word")

    monkeypatch.setattr(hierlt.planning, "observed_word", broken)
    with pytest.raises(RuntimeError, match="bug in observed_word"):
        simulate(problem, plan, routes, synth, runs=1)


def test_route_without_controller_is_a_result(toy):
    problem, plan, routes, synth = toy
    name = "p2->p3"
    broken = dataclasses.replace(synth.routes[name], success=False, status="max_iterations",
                                 message="ran out")
    res = simulate(problem, plan, routes,
                   dataclasses.replace(synth, routes={**synth.routes, name: broken}), runs=2)
    assert not res.success and res.status == "no_controller" and name in res.message
    assert res.runs == ()


# ---------------------------------------------------------------------------
# A wrong controller is caught
# ---------------------------------------------------------------------------

def test_flipped_control_is_caught_by_simulation_and_certificate(toy):
    problem, plan, routes, synth = toy
    name = "p1->p2"
    res = synth.routes[name]
    assert np.array_equal(res.route[:2], [[0, 0], [0, 1]])  # step 0 must go up
    z0 = np.array([0.5, 0.5])
    step = res.steps[0]
    s = int(np.flatnonzero(((step.lower <= z0) & (z0 <= step.upper)).all(axis=1))[0])
    U = problem.input_values
    right = int(np.flatnonzero((U[:, 0] == 1) & (U[:, 1] == 0))[0])  # leaves through the side
    assert step.control[s] != right
    control = step.control.copy()
    control[s] = right
    steps = [dataclasses.replace(step, control=control)] + list(res.steps[1:])
    wrong = dataclasses.replace(synth, routes={**synth.routes,
                                               name: dataclasses.replace(res, steps=steps)})
    cert = certify(problem, res.route, steps)
    assert not cert.ok and cert.failure == (0, s)
    sim = simulate(problem, plan, routes, wrong, runs=3, initial=z0)
    assert not sim.success and sim.status == "violations"
    assert sim.counts.left_cell == 3 and sim.counts.runs_ok == 0
    v = sim.violations[0]
    assert (v.run, v.kind, v.route, v.leg, v.step) == (0, "left_cell", name, 0, 1)
    assert "run 0" in sim.message and name in sim.message and "step 1" in sim.message
    assert "x=" in sim.message and "cell [0, 1]" in sim.message
    # x moved right by about u1 * tau, y stayed in the bottom row
    assert v.state[0] > 1.0 and v.state[1] < 1.0
    tr = sim.runs[0]
    assert not tr.completed and np.isnan(tr.samples[2:]).all() and tr.labels[2] == "?"


# ---------------------------------------------------------------------------
# Intersample contacts
# ---------------------------------------------------------------------------

def test_segment_clipping_an_obstacle_corner_is_found():
    blocked = np.zeros((6, 4), dtype=bool)
    blocked[2, 1] = True  # box [2, 3] x [1, 2]
    lower, size = np.zeros(2), np.ones(2)
    a, b = np.array([[1.8, 1.3]]), np.array([[2.3, 0.8]])  # passes (2.05, 1.05)
    assert segment_hits_obstacle(a, b, lower, size, blocked).tolist() == [True]
    assert segment_hits_obstacle(b, a, lower, size, blocked).tolist() == [True]
    below = segment_hits_obstacle(np.array([[1.8, 1.15]]), np.array([[2.15, 0.85]]), lower, size,
                                  blocked)
    along = segment_hits_obstacle(np.array([[1.5, 1.0]]), np.array([[3.5, 1.0]]), lower, size,
                                  blocked)  # slides along the facet: touching is no contact
    through_corner = segment_hits_obstacle(np.array([[1.5, 1.5]]), np.array([[2.5, 0.5]]),
                                           lower, size, blocked)
    assert below.tolist() == along.tolist() == through_corner.tolist() == [False]


CORNER = helpers.map_text("corner", size=(2, 2), inputs=("[0, 1]", "[-1, 0]"), grid="1# .2",
                          formula="F G p2",
                          synthesis=("valid_set: full", "intersample: INTERSAMPLE"))


def _corner(intersample: bool):
    """A diagonal hop p1 (0,1) -> p2 (1,0) whose chord cuts the obstacle cell (1,1)."""
    problem = parse_problem(CORNER.replace("INTERSAMPLE", str(intersample).lower()))
    U = problem.input_values
    diag = int(np.flatnonzero((U[:, 0] == 1) & (U[:, 1] == -1))[0])
    still = int(np.flatnonzero((U[:, 0] == 0) & (U[:, 1] == 0))[0])

    def ctrl(cell, m):
        lo, hi = problem.workspace.cell_box(cell)
        z = np.zeros((1, 2), np.int64)
        return StepController(cell, lo[None], hi[None], z, z, np.zeros(1, np.int64),
                              np.ones(1, bool), np.array([m]))

    hop, stay = np.array([[0, 1], [1, 0]]), np.array([[1, 0], [1, 0]])
    synth = SynthesisResult({
        "p1->p2": RouteResult(hop, [ctrl((0, 1), diag)], True, "solved", "", 0, 0, 0.0),
        "p2->p2": RouteResult(stay, [ctrl((1, 0), still)], True, "solved", "", 0, 0, 0.0)})
    plan = Plan(("p1",), ("p2",), 0.0, 0.0, 0.0, (("p1", "p2"), ("p2", "p2")), 0, 0)
    return problem, plan, RouteSet({"p1->p2": hop, "p2->p2": stay}), synth


@pytest.mark.parametrize("intersample", [False, True])
def test_chord_through_an_obstacle_between_safe_samples(intersample):
    problem, plan, routes, synth = _corner(intersample)
    z0 = np.array([0.7, 1.6])  # -> (1.7, 0.6); the chord crosses (1.1, 1.2) in the obstacle
    # one integration step per period: only the chord test can see the contact
    res = simulate(problem, plan, routes, synth, runs=2, initial=z0, dense_dt=problem.tau)
    assert res.counts.intersample_contacts == 2
    assert res.counts.left_cell == res.counts.obstacle == 0
    assert np.allclose(res.runs[0].samples[1], [1.7, 0.6])
    assert res.runs[0].labels == ("p1", "p2", "p2", "p2")
    if intersample:
        assert not res.success and res.counts.intersample_violations == 2
        assert res.violations[0].kind == "intersample" and res.violations[0].step == 0
    else:
        assert res.success and res.counts.intersample_violations == 0, res.message
        assert "intersample contact" in res.message
    # a hop that goes around the corner's tip: no contact
    ok = simulate(problem, plan, routes, synth, runs=1, initial=np.array([0.3, 1.2]),
                  dense_dt=problem.tau)
    assert ok.success and ok.counts.intersample_contacts == 0


# ---------------------------------------------------------------------------
# Formula check
# ---------------------------------------------------------------------------

def test_formula_check_rejects_p3_before_p4():
    e, p3, p4 = frozenset(), frozenset({"p3"}), frozenset({"p4"})
    # prefix: start, then p3 is visited before p4; cycles 2 of (p4 e)
    letters = [e, p3, e] + [p4, e] * 2 + [p4]
    why = word_violation("!p3 U p4", letters, prefix_steps=3, loop_steps=2, cycles=2)
    assert why is not None and why.startswith("formula") and "!p3 U p4" in why
    assert not holds("!p3 U p4", letters[:3], letters[3:5])
    good = [e, e, e] + [p4, p3] * 2 + [p4]
    assert word_violation("!p3 U p4", good, 3, 2, 2) is None
    # every cycle must read the same letters, and the last sample must start a cycle
    bad_cycle = [e, e, e] + [p4, p3] + [p4, e] + [p4]
    assert word_violation("!p3 U p4", bad_cycle, 3, 2, 2).startswith("cycle: cycle 2")
    assert word_violation("!p3 U p4", good[:-1] + [e], 3, 2, 2).startswith("cycle: the last")
    with pytest.raises(InputError):
        word_violation("!p3 U p4", good[:-1], 3, 2, 2)


LINE = helpers.map_text("line", size=(5, 1), inputs=("[0, 1]", "[0]"), grid="1.3.4",
                        formula="(!p3 U p4) & F G p4")


def test_simulation_rejects_a_run_through_p3_before_p4():
    """A hand-made route p1 -> p4 that crosses p3's cell: followed exactly, yet the word is wrong."""
    problem = parse_problem(LINE)

    def ctrl(cell, m):
        lo, hi = problem.workspace.cell_box(cell)
        z = np.zeros((1, 2), np.int64)
        return StepController(cell, lo[None], hi[None], z, z, np.zeros(1, np.int64),
                              np.ones(1, bool), np.array([m]))

    go, stay = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [4, 0]]), np.array([[4, 0], [4, 0]])
    synth = SynthesisResult({
        "p1->p4": RouteResult(go, [ctrl(tuple(c), 1) for c in go[:-1]], True, "solved", "", 0, 0,
                              0.0),
        "p4->p4": RouteResult(stay, [ctrl((4, 0), 0)], True, "solved", "", 0, 0, 0.0)})
    plan = Plan(("p1",), ("p4",), 0.0, 0.0, 0.0, (("p1", "p4"), ("p4", "p4")), 0, 0)
    res = simulate(problem, plan, RouteSet({"p1->p4": go, "p4->p4": stay}), synth, runs=2,
                   cycles=2, initial=np.array([0.5, 0.5]))
    assert res.runs[0].labels == ("p1", "", "p3", "", "p4", "p4", "p4")
    assert not res.success and res.counts.formula_violations == 2
    assert res.counts.left_cell == 0 and res.counts.runs_completed == 2
    assert res.counts.word_differs == 2  # the plan's word reads {} on p3's cell
    v = res.violations[0]
    assert v.kind == "formula" and v.step == -1 and "{p3}" in v.message and "!p3 U p4" in v.message


# ---------------------------------------------------------------------------
# Disturbances
# ---------------------------------------------------------------------------

def test_disturbance_signal_stays_in_D_and_is_bang_bang_half_the_time():
    rng = np.random.default_rng(12345)
    lo, hi = np.array([-0.05, -0.05, -0.03]), np.array([0.05, 0.05, 0.03])
    bang, pieces, interior = 0, [], 0
    draws = 4000
    for _ in range(draws):
        sig = disturbance_signal(rng, lo, hi, 100)
        assert sig.values.shape == (100, 3)
        assert ((sig.values >= lo) & (sig.values <= hi)).all()
        sw = sig.switches
        assert np.all(np.diff(sw) > 0) and ((sw >= 1) & (sw <= 99)).all()
        # piecewise constant: the value changes only at the switches
        changes = np.flatnonzero((np.diff(sig.values, axis=0) != 0).any(axis=1)) + 1
        assert set(changes) <= set(sw)
        pieces.append(len(sw) + 1)
        if sig.bang:
            bang += 1
            assert np.isin(sig.values, np.concatenate([lo, hi])).all()
            assert ((sig.values == lo) | (sig.values == hi)).all()
        else:
            interior += int(((sig.values > lo) & (sig.values < hi)).all())
    assert abs(bang / draws - 0.5) < 0.03
    assert interior == draws - bang
    assert set(pieces) == {1, 2, 3, 4}
    assert all(abs(pieces.count(k) / draws - 0.25) < 0.04 for k in range(1, 5))


# ---------------------------------------------------------------------------
# Re-orientation (projection mode, the paper's V_2D)
# ---------------------------------------------------------------------------

CORRIDOR = """
name: corridor
state:
  x: {range: [0, 4]}
  y: {range: [0, 2]}
  theta: {range: [-3.141592653589793, 3.141592653589793], periodic: true}
input:
  v: [0, 0.5]
  omega: [-0.3, 0, 0.3]
disturbance:
  d1: [-0.01, 0.01]
  d2: [-0.01, 0.01]
  d3: [-0.03, 0.03]
dynamics:
  x: v*cos(theta) + d1
  y: v*sin(theta) + d2
  theta: omega + d3
tau: 2
workspace:
  dims: [x, y]
  cells: [4, 1]
  map: |
    1..2
spec:
  formula: "F G p2"
  start: p1
synthesis:
  initial_split: {theta: 32}
  valid_set: projection
  reorient: {input: {v: 0}, disturbance: {d1: 0, d2: 0}}
simulation: {seed: 3, cycles: 2, runs: 8}
"""


def corridor():
    """A unicycle corridor p1 -> p2 with a hand-made controller: only |theta| < pi/16 is valid."""
    problem = parse_problem(CORRIDOR)
    U = problem.input_values
    forward = int(np.flatnonzero((U[:, 0] == 0.5) & (U[:, 1] == 0))[0])
    still = int(np.flatnonzero((U[:, 0] == 0) & (U[:, 1] == 0))[0])
    edges = np.linspace(-np.pi, np.pi, 33)

    def step(cell, valid):
        clo, chi = problem.workspace.cell_box(cell)
        lo = np.column_stack([np.full(32, clo[0]), np.full(32, clo[1]), edges[:-1]])
        hi = np.column_stack([np.full(32, chi[0]), np.full(32, chi[1]), edges[1:]])
        z = np.zeros((32, 3), np.int64)
        m = forward if not valid.all() else still
        return StepController(cell, lo, hi, z, z, np.zeros(32, np.int64), valid,
                              np.where(valid, m, -1))

    mid = (edges[:-1] + edges[1:]) / 2
    route, stay = np.array([[0, 0], [1, 0], [2, 0], [3, 0]]), np.array([[3, 0], [3, 0]])
    steps = [step(tuple(c), np.abs(mid) < np.pi / 16) for c in route[:-1]]
    synth = SynthesisResult({
        "p1->p2": RouteResult(route, steps, True, "solved", "", 0, 0, 0.0),
        "p2->p2": RouteResult(stay, [step((3, 0), np.ones(32, bool))], True, "solved", "", 0, 0,
                              0.0)})
    plan = Plan(("p1",), ("p2",), 0.0, 0.0, 0.0, (("p1", "p2"), ("p2", "p2")), 0, 0)
    return problem, plan, RouteSet({"p1->p2": route, "p2->p2": stay}), synth


def test_reorientation_turns_to_a_valid_symbol_the_short_way():
    problem, plan, routes, synth = corridor()
    rng = np.random.default_rng(1)
    init = np.column_stack([np.full(8, 0.5), np.full(8, 1.0), rng.uniform(-np.pi, np.pi, 8)])
    res = simulate(problem, plan, routes, synth, initial=init)
    assert res.success, res.message
    assert res.counts.reorientations >= 6
    U = problem.input_values
    for tr in res.runs:
        before, after = tr.reorient_before, tr.reorient_after
        # v = 0 and d1 = d2 = 0 during the rotation: the position does not move
        assert np.allclose(before[:, :2], after[:, :2])
        assert (np.abs(after[:, 2]) <= np.pi / 16 + 1e-9).all()
        assert (U[tr.reorient_input, 0] == 0).all() and (np.abs(U[tr.reorient_input, 1]) == 0.3).all()
        # shorter way: omega has the sign of the shortest angle to 0, duration ~ |angle| / 0.3
        sign = -np.sign(before[:, 2])
        assert np.array_equal(np.sign(U[tr.reorient_input, 1]), sign)
        need = np.abs(before[:, 2]) - np.pi / 16
        assert (tr.reorient_duration >= need / 0.33 - 1e-9).all()
        assert (tr.reorient_duration <= need / 0.27 + 0.05).all()
        # a rotation is the first thing at a sample whose heading is invalid
        first = np.abs(tr.samples[0, 2]) > np.pi / 16
        assert first == (0 in tr.reorient_sample.tolist())
        assert np.all(np.diff(tr.times) > 0)


def test_full_mode_does_not_reorient():
    problem, plan, routes, synth = corridor()
    full = dataclasses.replace(problem, synthesis=dataclasses.replace(problem.synthesis,
                                                                      valid_set="full"))
    res = simulate(full, plan, routes, synth, runs=1, initial=np.array([0.5, 1.0, 2.0]))
    assert not res.success and res.violations[0].kind == "no_valid_symbol"
    assert res.counts.reorientations == 0 and "no valid symbol" in res.message


def test_a_contact_during_a_rotation_is_found(monkeypatch):
    """The points and chords of a re-orientation go through the contact check: here a band
    of headings that only the rotations pass through is made an obstacle."""
    from hierlt.sim import checks

    problem, plan, routes, synth = corridor()
    band = (np.pi / 8, np.pi / 4)
    plain = checks._Geometry.in_obstacle

    def in_obstacle(self, z):
        return plain(self, z) | ((z[..., 2] > band[0]) & (z[..., 2] < band[1]))

    monkeypatch.setattr(checks._Geometry, "in_obstacle", in_obstacle)
    rng = np.random.default_rng(2)
    init = np.column_stack([np.full(8, 0.5), np.full(8, 1.0), rng.uniform(np.pi / 2, 3 * np.pi / 4, 8)])
    res = simulate(problem, plan, routes, synth, initial=init)
    assert res.counts.reorientations >= 8
    assert res.counts.intersample_contacts >= 8
    for tr in res.runs:  # each run starts with a rotation through the band
        assert 0 in tr.reorient_sample.tolist()
