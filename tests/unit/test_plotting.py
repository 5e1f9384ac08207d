"""Figures: toy2d route and mission figures, rectangle counts, files, errors."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.figure import Figure

from hierlt import plotting
from hierlt.errors import InputError
from hierlt.sim import simulate


def _sibling(name: str):
    """Import a test module next to this one by path (works in every pytest import mode)."""
    spec = importlib.util.spec_from_file_location(f"_hierlt_tests_{name}",
                                                  Path(__file__).with_name(f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_sim_tests = _sibling("test_simulation")
corridor, toy_run = _sim_tests.corridor, _sim_tests.toy_run


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    problem, plan, routes, synth = toy_run(tmp_path_factory)
    sim = simulate(problem, plan, routes, synth, runs=2, seed=0)
    return problem, plan, routes, synth, sim


def _by_gid(fig: Figure, gid: str):
    return [c for ax in fig.axes for c in ax.collections if c.get_gid() == gid]


def test_route_figure_draws_every_symbol_and_valid_symbol(toy):
    problem, plan, routes, synth, sim = toy
    name = "p1->p2"
    fig = plotting.plot_route(problem, routes, synth, name, sim=sim, run=0)
    res = synth.routes[name]
    (partition,) = _by_gid(fig, "partition")
    (valid,) = _by_gid(fig, "valid")
    assert isinstance(partition, PatchCollection)
    # toy2d: the workspace is the whole state, so each symbol has its own footprint
    assert len(partition.get_paths()) == res.symbols
    assert len(valid.get_paths()) == sum(int(s.valid.sum()) for s in res.steps[1:])
    (obstacles,) = _by_gid(fig, "obstacles")
    assert len(obstacles.get_paths()) == len(problem.workspace.obstacles)
    (regions,) = _by_gid(fig, "regions")
    assert len(regions.get_paths()) == len(problem.workspace.regions)
    labels = {t.get_text() for t in fig.axes[0].texts}
    assert {"p1", "p2", "p3"} <= labels
    (traj,) = _by_gid(fig, "trajectory")
    assert isinstance(traj, LineCollection)
    pts = traj.get_segments()[0]
    tr = sim.runs[0]
    leg_end = sim.leg_steps[0]
    assert np.allclose(pts[0], tr.samples[0]) and np.allclose(pts[-1], tr.samples[leg_end])
    assert np.asarray(fig.axes[0].get_xlim()).tolist() == [0.0, 6.0]


def test_mission_figure_and_files(toy, tmp_path):
    problem, plan, routes, synth, sim = toy
    fig = plotting.plot_mission(problem, plan, routes, synth, sim=sim, run=1)
    cells = _by_gid(fig, "cells")
    assert len(cells) == len(plan.pairs)
    assert sum(len(c.get_paths()) for c in cells) == sum(len(r) for r in routes.routes.values())
    (traj,) = _by_gid(fig, "trajectory")
    assert np.allclose(traj.get_segments()[0][-1], sim.runs[1].samples[-1])
    png = plotting.save(fig, tmp_path / "out" / "mission.png")
    svg = plotting.save(plotting.plot_route(problem, routes, synth, "p2->p3"), tmp_path / "r.svg")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "<svg" in svg.read_text()[:1000]
    for bad in ("m.pdf", "m", "m.jpg"):
        with pytest.raises(InputError, match="png or .svg"):
            plotting.save(fig, tmp_path / bad)


def test_errors_and_given_axes(toy):
    problem, plan, routes, synth, sim = toy
    with pytest.raises(InputError, match="no route"):
        plotting.plot_route(problem, routes, synth, "p9->p1")
    with pytest.raises(InputError, match="run 5"):
        plotting.plot_route(problem, routes, synth, "p1->p2", sim=sim, run=5)
    fig = Figure()
    ax = fig.add_subplot(1, 2, 2)
    assert plotting.plot_route(problem, routes, synth, "p3->p2", ax=ax) is fig
    assert _by_gid(fig, "partition")


def test_reorientations_are_marked():
    problem, plan, routes, synth = corridor()
    init = np.array([0.5, 1.0, 2.5])
    sim = simulate(problem, plan, routes, synth, runs=1, initial=init)
    assert sim.success and sim.runs[0].reorientations >= 1
    fig = plotting.plot_route(problem, routes, synth, "p1->p2", sim=sim)
    (marks,) = _by_gid(fig, "reorient")
    assert len(marks.get_offsets()) == int((sim.runs[0].leg[sim.runs[0].reorient_sample] == 0).sum())
    # 3D symbols: one rectangle per distinct footprint (32 headings share one cell footprint)
    (partition,) = _by_gid(fig, "partition")
    assert len(partition.get_paths()) == 3


def test_no_pyplot_state():
    code = ("import sys, hierlt.plotting; "
            "print('matplotlib.pyplot' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
