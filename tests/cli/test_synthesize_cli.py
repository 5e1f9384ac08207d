"""synthesize, simulate and plot through the CLI: budgets, parallel jobs, the whole pipeline."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from hierltl_cli.main import app

TOY = Path(__file__).resolve().parents[2] / "problems" / "toy2d.yaml"


@pytest.fixture()
def runner() -> CliRunner:
    try:
        return CliRunner(mix_stderr=False)  # type: ignore[call-arg]
    except TypeError:  # click >= 8.2 keeps stderr apart already
        return CliRunner()


def test_budget_runs_out_exit_1_and_partial_file(runner, tmp_path):
    text = TOY.read_text().replace("max_iterations: 200", "max_iterations: 1")
    problem = tmp_path / "toy.yaml"
    problem.write_text(text)
    res = runner.invoke(app, ["synthesize", str(problem), "--out", str(tmp_path / "o"),
                              "--jobs", "1"])
    assert res.exit_code == 1, res.output
    line = res.stderr.strip().splitlines()[-1]
    assert "no controller for route p1->p2" in line and "ran out of 1 iterations" in line
    assert "cells where V stayed empty: [" in line and "Try a larger" in line
    with h5py.File(tmp_path / "o" / "synth.h5") as f:  # the partial result is kept
        g = f["routes/p1->p2"]
        assert not g.attrs["success"] and g.attrs["status"] == "max_iterations"
        assert len(g["steps/cell"]) == len(g["route"]) - 1


@pytest.fixture
def synthesized(toy2d_cli) -> Path:
    """plan.h5, route.h5 and synth.h5 of the toy problem, from the session's
    ``synthesize --jobs 1`` (the tests copy it)."""
    return toy2d_cli[0]


def test_results_do_not_depend_on_jobs(runner, tmp_path, synthesized):
    out = {1: synthesized / "synth.h5"}
    d = tmp_path / "j2"
    res = runner.invoke(app, ["synthesize", str(TOY), "--out", str(d), "--jobs", "2", "--json"])
    assert res.exit_code == 0, res.output
    out[2] = d / "synth.h5"
    with h5py.File(out[1]) as a, h5py.File(out[2]) as b:
        assert list(a["routes"]) == list(b["routes"])
        for name in a["routes"]:
            for key in ("start", "lower", "upper", "control", "valid"):
                np.testing.assert_array_equal(a[f"routes/{name}/steps/{key}"][()],
                                              b[f"routes/{name}/steps/{key}"][()])
        assert a.attrs["content-sha256"] == b.attrs["content-sha256"]


def test_pipeline_simulate_and_plot(runner, tmp_path, synthesized, monkeypatch):
    d = shutil.copytree(synthesized, tmp_path / "o")
    res = runner.invoke(app, ["simulate", str(TOY), "--out", str(d), "--runs", "5", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["success"] and data["runs"] == 5 and data["counts"]["left_cell"] == 0
    assert data["counts"]["formula_violations"] == 0
    for stage in ("plan", "route", "synth", "sim"):
        assert (d / f"{stage}.h5").exists()
    res = runner.invoke(app, ["plot", str(TOY), "-o", str(d), "--route", "p1->p2",
                              "--runs", "2", "--image", str(tmp_path / "r.svg")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "r.svg").read_text().lstrip().startswith("<?xml")
    assert res.stdout == f"wrote {tmp_path / 'r.svg'}\n"
    assert f"using {d / 'synth.h5'}" in res.stderr           # it says what it loads
    res = runner.invoke(app, ["plot", str(TOY), "--out", str(d), "--route", "p9->p1"])
    assert res.exit_code == 2 and "no route 'p9->p1'" in res.stderr
    # a second simulate with the same options loads sim.h5; other options rerun it
    res = runner.invoke(app, ["simulate", str(TOY), "--out", str(d), "--runs", "5"])
    assert res.exit_code == 0 and f"using {d / 'sim.h5'}" in res.stderr
    assert f"runs ok   using {d / 'sim.h5'}" in res.stdout              # loaded, not written
    res = runner.invoke(app, ["simulate", str(TOY), "--out", str(d), "--runs", "4"])
    assert res.exit_code == 0 and f"runs ok   wrote {d / 'sim.h5'}" in res.stdout
    res = runner.invoke(app, ["simulate", str(TOY), "--out", str(d), "--runs", "3", "--json"])
    assert res.exit_code == 0 and json.loads(res.stdout)["runs"] == 3
    # the default image is <out>/<route>.png; a stale synth.h5 is rerun, and plot says so
    with h5py.File(d / "synth.h5", "a") as f:
        f.attrs["inputs-sha256"] = "0" * 64
    monkeypatch.setattr(os, "cpu_count", lambda: 1)  # in-process: the pool is tested above
    res = runner.invoke(app, ["plot", str(TOY), "-o", str(d), "--route", "p1->p2", "--runs", "0"])
    assert res.exit_code == 0, res.output
    assert "synth.h5 is stale" in res.stderr and "rerunning synth" in res.stderr
    assert res.stdout == f"wrote {d / 'p1-p2.png'}\n" and (d / "p1-p2.png").stat().st_size > 0


def test_initial_state_option(runner, tmp_path, synthesized):
    d = shutil.copytree(synthesized, tmp_path / "o")
    res = runner.invoke(app, ["simulate", str(TOY), "--out", str(d), "--runs", "1",
                              "--initial", "x=0.5,y=0.5", "--json"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["simulate", str(TOY), "--out", str(d), "--initial", "x=0.5"])
    assert res.exit_code == 2 and "missing y" in res.stderr


def test_adversarial_option(runner, tmp_path, synthesized):
    """--adversarial chooses the noise against the controller: random noise of 0.05 passes
    every run of the plain toy, the adversary's fails some (exit 1), and sim.h5 is rerun."""
    d = shutil.copytree(synthesized, tmp_path / "o")
    args = ["simulate", str(TOY), "--out", str(d), "--runs", "10", "--json",
            "--measurement-noise", "x=0.05,y=0.05"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0 and json.loads(res.stdout)["runs_ok"] == 10, res.output
    res = runner.invoke(app, [*args, "--adversarial"])
    assert res.exit_code == 1, res.output
    data = json.loads(res.stdout)
    assert not data["success"] and data["runs_ok"] < 10 and data["counts"]["left_cell"] > 0


def test_the_reach_kernel_is_compiled_first_and_said_so_where_it_is_not_cached(
        runner, tmp_path, monkeypatch):
    from hierlt.reach import kernel

    calls: list[int] = []
    monkeypatch.setattr(kernel, "warm", lambda: calls.append(1) or 61.0)
    monkeypatch.setattr(kernel, "is_cached", lambda: False)
    res = runner.invoke(app, ["synthesize", str(TOY), "--out", str(tmp_path / "a"), "--jobs", "1"])
    assert res.exit_code == 0, res.output
    assert "compiling the reach kernel: once per machine" in res.output
    assert "compiled in 61 s" in res.output and calls == [1]
    res = runner.invoke(app, ["synthesize", str(TOY), "--out", str(tmp_path / "b"), "--json",
                              "--jobs", "1"])  # (a pool that forks loads it again)
    assert res.exit_code == 0 and "compiling" not in res.stdout and calls == [1, 1]
    json.loads(res.stdout)
    monkeypatch.setattr(kernel, "is_cached", lambda: True)
    res = runner.invoke(app, ["synthesize", str(TOY), "--out", str(tmp_path / "c"), "--jobs", "1"])
    assert res.exit_code == 0 and "compiling" not in res.output and calls == [1, 1]
