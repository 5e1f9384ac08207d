"""Properties of the closed-loop checks, each against an independent judge.

* the chord test (:func:`segment_hits_obstacle`, slab clipping) against the
  separating-axis theorem on dyadic segments, which include every degenerate
  case (segments along facets, through corners, of length zero);
* the disturbance generator: always in D, piecewise constant on its pieces;
* the word check against :func:`hierlt.ltl.holds` on random lassos;
* the closed loop of toy2d and of the corridor unicycle (re-orientation) from
  random initial states and seeds: no violation.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hierlt.ltl import holds
from hierlt.sim import disturbance_signal, segment_hits_obstacle, simulate, word_violation


def _sibling(name: str):
    path = Path(__file__).resolve().parents[1] / "unit" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"_hierlt_tests_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_sim_tests = _sibling("test_simulation")

TOL = 1e-9


def _sat_hit(p: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Separating axis theorem: does segment [p, q] meet the open box (lo, hi) in 2D?"""
    c, e = (lo + hi) / 2, (hi - lo) / 2
    m, h = (p + q) / 2, (q - p) / 2
    d = m - c
    if (np.abs(d) >= e + np.abs(h)).any():
        return False
    n = np.array([-h[1], h[0]])
    if not n.any():  # a point: the two box axes decide
        return True
    return not abs(n @ d) >= e @ np.abs(n)


xs = st.integers(0, 16 * 5).map(lambda k: k / 16)
ys = st.integers(0, 16 * 4).map(lambda k: k / 16)


@settings(max_examples=300, deadline=None)
@given(blocked=st.lists(st.booleans(), min_size=20, max_size=20),
       segs=st.lists(st.tuples(xs, ys, xs, ys), min_size=1, max_size=20))
def test_chord_test_agrees_with_separating_axes(blocked, segs):
    grid = np.array(blocked).reshape(5, 4)
    lower, size = np.zeros(2), np.ones(2)
    s = np.array(segs, dtype=float)
    p, q = s[:, :2], s[:, 2:]
    got = segment_hits_obstacle(p, q, lower, size, grid)
    for i in range(len(s)):
        want = any(_sat_hit(p[i], q[i], np.array(c) + TOL, np.array(c) + 1 - TOL)
                   for c in zip(*np.nonzero(grid)))
        assert got[i] == want, (p[i], q[i])


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), substeps=st.integers(1, 60),
       max_pieces=st.integers(1, 6),
       bounds=st.lists(st.tuples(st.floats(-5, 5), st.floats(0, 3)), min_size=0, max_size=4))
def test_disturbance_signal_in_D(seed, substeps, max_pieces, bounds):
    lo = np.array([a for a, _ in bounds], dtype=float)
    hi = np.array([a + w for a, w in bounds], dtype=float)
    sig = disturbance_signal(np.random.default_rng(seed), lo, hi, substeps, max_pieces=max_pieces)
    assert sig.values.shape == (substeps, len(lo))
    assert ((sig.values >= lo) & (sig.values <= hi)).all()
    assert len(sig.switches) + 1 <= min(max_pieces, substeps)
    assert np.all(np.diff(sig.switches) > 0)
    edges = np.concatenate([[0], sig.switches, [substeps]])
    for a, b in zip(edges, edges[1:]):
        assert (sig.values[a:b] == sig.values[a]).all()
    if sig.bang:
        assert ((sig.values == lo) | (sig.values == hi)).all()


FORMULAS = ["!p3 U p4", "G F p2 & G F p4 & F p3 & (!p3 U p4)", "F G p2", "G (p3 -> X !p3)",
            "G F p2 & G F p3 & (!p3 U p2)", "p4 R !p3"]
letter = st.frozensets(st.sampled_from(["p2", "p3", "p4"]), max_size=2)


@settings(max_examples=300, deadline=None)
@given(formula=st.sampled_from(FORMULAS), prefix=st.lists(letter, max_size=5),
       loop=st.lists(letter, min_size=1, max_size=4), cycles=st.integers(1, 3))
def test_word_check_is_holds_on_the_lasso(formula, prefix, loop, cycles):
    word = prefix + loop * cycles + loop[:1]
    why = word_violation(formula, word, len(prefix), len(loop), cycles)
    assert (why is None) == holds(formula, prefix, loop)
    if why is not None:
        assert why.startswith("formula")
    if cycles >= 2:
        other = list(word)
        k = len(prefix) + len(loop) + len(loop) // 2
        other[k] = other[k] ^ frozenset({"p9"})
        assert word_violation(formula, other, len(prefix), len(loop), cycles).startswith("cycle")


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return _sim_tests.toy_run(tmp_path_factory)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10**6), x=st.floats(0, 1), y=st.floats(0, 1))
def test_toy_closed_loop_from_anywhere_in_p1(toy, seed, x, y):
    problem, plan, routes, synth = toy
    init = np.array([[x, y]] + [[0.5, 0.5]] * 3)  # the closed start cell, corners included
    res = simulate(problem, plan, routes, synth, runs=4, seed=seed, initial=init)
    assert res.success, res.message
    assert res.counts.runs_completed == 4 and res.counts.formula_checked == 4


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10**6), heading=st.floats(-np.pi, np.pi, exclude_max=True))
def test_reorientation_always_lands_in_a_valid_heading(seed, heading):
    problem, plan, routes, synth = _sim_tests.corridor()
    res = simulate(problem, plan, routes, synth, runs=2, seed=seed,
                   initial=np.array([0.5, 1.0, heading]))
    assert res.success, res.message
    for tr in res.runs:
        assert (np.abs(tr.reorient_after[:, 2]) <= np.pi / 16 + 1e-9).all()
        assert (tr.reorient_duration > 0).all()
        assert (tr.reorient_duration <= np.pi / 0.27).all()


UNICYCLE = """
name: unicycle-small
state:
  x: {range: [0, 5]}
  y: {range: [0, 3]}
  theta: {range: [-3.141592653589793, 3.141592653589793], periodic: true}
input:
  v: [-0.5, -0.25, 0, 0.25, 0.5]
  omega: [-0.3, -0.15, 0, 0.15, 0.3]
disturbance:
  d1: [-0.05, 0.05]
  d2: [-0.05, 0.05]
  d3: [-0.03, 0.03]
dynamics:
  x: v*cos(theta) + d1
  y: v*sin(theta) + d2
  theta: omega + d3
tau: 2.4
workspace:
  dims: [x, y]
  cells: [5, 3]
  map: |
    1....
    .##..
    ....2
spec:
  formula: "G F p1 & G F p2"
  start: p1
synthesis:
  initial_split: {theta: 4}
  valid_set: projection
  reorient: {input: {v: 0}, disturbance: {d1: 0, d2: 0}}
  max_iterations: 300
simulation: {seed: 0, cycles: 2, runs: 30}
"""


@pytest.mark.slow  # about 11 s: a unicycle synthesis and 30 closed-loop runs
def test_synthesized_unicycle_closed_loop_with_reorientations(tmp_path):
    """The paper's setting in small: a synthesized V_2D controller on the true unicycle."""
    from hierlt.pipeline import Run
    from hierlt.problem import parse_problem

    problem = parse_problem(UNICYCLE)
    run = Run(problem, tmp_path)
    plan, routes = run.plan().plan, run.route()
    synth = run.synthesize(jobs=1)
    assert synth.success
    res = simulate(problem, plan, routes, synth)
    assert res.success, res.message
    assert res.counts.runs_completed == 30 and res.counts.reorientations > 30
    for tr in res.runs:
        # a rotation never moves the robot (v = 0, d1 = d2 = 0)
        assert np.allclose(tr.reorient_before[:, :2], tr.reorient_after[:, :2])
