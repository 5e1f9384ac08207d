"""How `Run` reads its artifacts: metadata for staleness, each file at most once, its hash
checked on use; newer files kept; a resumed synthesis equal to a clean one.

A toy2d output folder is made once per session (``toy2d_made``) and copied per test
(``toy2d_folder``).
"""

from __future__ import annotations

import collections
from pathlib import Path

import h5py
import pytest
from typer.testing import CliRunner

from hierlt import artifacts
from hierlt.artifacts import codec, store
from hierlt.errors import ArtifactError
from hierlt.pipeline import Run
from hierlt.problem import load_problem
from hierltl_cli.main import app

pytestmark = pytest.mark.timeout(180)


@pytest.fixture()
def reads(monkeypatch) -> collections.Counter:
    """Full reads per file name: the checked reader at the root, and content re-hashes."""
    counts: collections.Counter = collections.Counter()
    tree, rehash = codec.Reader.tree, store.file_content_hash

    def counted_tree(self, group):
        if group.name == "/":
            counts[Path(self.path).name] += 1
        return tree(self, group)

    def counted_hash(path):
        counts[Path(path).name] += 1
        return rehash(path)

    monkeypatch.setattr(codec.Reader, "tree", counted_tree)
    monkeypatch.setattr(store, "file_content_hash", counted_hash)
    return counts


def test_simulate_reads_each_artifact_once(toy2d_folder: Path, toy2d_path: Path, reads) -> None:
    messages: list[str] = []
    Run(load_problem(toy2d_path), toy2d_folder, notify=messages.append).simulate(runs=2)
    assert dict(reads) == {"plan.h5": 1, "route.h5": 1, "synth.h5": 1, "sim.h5": 1}, messages
    assert all(m.startswith("using ") for m in messages), messages


def test_verify_reads_each_artifact_once(toy2d_folder: Path, toy2d_path: Path, reads) -> None:
    Run(load_problem(toy2d_path), toy2d_folder).verify()
    assert dict(reads) == {"plan.h5": 1, "route.h5": 1, "synth.h5": 1}


def test_staleness_reads_metadata_only(toy2d_folder: Path, toy2d_path: Path, reads) -> None:
    run = Run(load_problem(toy2d_path), toy2d_folder)
    assert [run.status(s) for s in ("plan", "route", "synth")] == ["fresh"] * 3
    assert run.status("sim").startswith("stale")      # made with runs=2
    assert not reads


def test_a_run_reuses_what_it_loaded(toy2d_folder: Path, toy2d_path: Path, reads) -> None:
    run = Run(load_problem(toy2d_path), toy2d_folder)
    run.synthesize()
    run.synthesize()
    run.route()
    assert dict(reads) == {"plan.h5": 1, "route.h5": 1, "synth.h5": 1}


def _edit_cost(path: Path) -> None:
    with h5py.File(path, "a") as f:
        f["routes/p1->p2"].attrs["cost"] = 99.0


def test_an_edited_route_file_is_not_used(toy2d_folder: Path, toy2d_path: Path) -> None:
    """route.h5 edited with h5py: its content hash no longer matches, so synthesize does not
    say "using route.h5" (nor "using synth.h5"): exit 2, or a rerun with force."""
    _edit_cost(toy2d_folder / "route.h5")
    messages: list[str] = []
    with pytest.raises(ArtifactError, match="route.h5: its content does not match") as info:
        Run(load_problem(toy2d_path), toy2d_folder, notify=messages.append).synthesize()
    assert info.value.exit_code == 2
    assert not any(m.startswith("using") and "route.h5" in m for m in messages)
    messages.clear()
    run = Run(load_problem(toy2d_path), toy2d_folder, force=True, notify=messages.append)
    run.route(force=False)
    assert "route.h5 is stale: its content does not match its content-sha256; rerunning route" \
        in messages
    artifacts.verify_content(toy2d_folder / "route.h5")


def _make_newer(path: Path) -> None:
    with h5py.File(path, "a") as f:
        f.attrs["encoding-version"] = "9.0"


def test_simulate_keeps_a_synth_file_of_a_newer_hierlt(toy2d_folder: Path, toy2d_path: Path) -> None:
    _make_newer(toy2d_folder / "synth.h5")
    args = ["simulate", str(toy2d_path), "-o", str(toy2d_folder), "-q", "--runs", "1", "--jobs", "1"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, (result.stdout, result.stderr)
    assert "synth.h5: written by a newer hierlt; refusing to overwrite it" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert artifacts.is_newer(toy2d_folder / "synth.h5")
    result = CliRunner().invoke(app, [*args, "--force"])
    assert result.exit_code == 0, result.stderr
    assert not artifacts.is_newer(toy2d_folder / "synth.h5")


class _Stop(Exception):
    pass


def test_a_resumed_synthesis_has_the_content_hash_of_a_clean_one(toy2d_made: Path, tmp_path: Path,
                                                                   toy2d_path: Path) -> None:
    problem = load_problem(toy2d_path)
    clean = artifacts.read_head(toy2d_made / "synth.h5").content_sha256
    out = tmp_path / "resumed"
    calls = collections.Counter()

    def stop_late(name, progress) -> None:
        calls[name] += 1
        if len(calls) == 2 and calls[name] == 3:     # the second route, mid-way
            raise _Stop

    with pytest.raises(_Stop):
        Run(problem, out).synthesize(jobs=1, checkpoint_every=1e-9, progress=stop_late)
    saved = sorted(p.name for p in (out / ".synth-checkpoints").iterdir())
    assert any(s.endswith(".done.h5") for s in saved) and any(
        s.endswith(".partial.h5") for s in saved), saved
    messages: list[str] = []
    Run(problem, out, notify=messages.append).synthesize(jobs=1, resume=True)
    assert any("resumed from its checkpoint" in m for m in messages), messages
    assert any("resumed from its finished checkpoint" in m for m in messages), messages
    assert artifacts.read_head(out / "synth.h5").content_sha256 == clean
    assert artifacts.verify_content(out / "synth.h5") == clean


def test_load_decodes_the_groups_by_their_type(toy2d_made: Path) -> None:
    """The registered codecs (hierlt.artifacts.kinds) turn synth.h5 into its result, each
    route group into its result and certificate, and each step group into its controller."""
    from hierlt.synth import RouteResult, StepController, SynthesisResult

    res = artifacts.load(toy2d_made / "synth.h5", "synth")
    assert isinstance(res, SynthesisResult) and res.routes.keys() == res.certificates.keys()
    assert all(c.ok for c in res.certificates.values())
    for r in res.routes.values():
        assert isinstance(r, RouteResult)
        assert r.steps and all(isinstance(s, StepController) for s in r.steps)


@pytest.mark.parametrize("stage", ["route", "synth", "sim"])
def test_a_decoded_artifact_encodes_to_its_content_hash(toy2d_made: Path, toy2d_path: Path,
                                                       stage: str) -> None:
    """Decoding then encoding a file gives the same content (plan.h5 keeps S_Pi, which its
    decoded result does not)."""
    art = artifacts.read(toy2d_made / f"{stage}.h5", stage)
    tree = artifacts.encode(f"hierlt.{stage}", (artifacts.decode(art), load_problem(toy2d_path)))
    assert artifacts.content_hash(tree) == art.content_sha256


def test_simulate_force_reruns_the_simulation_only(toy2d_folder: Path, toy2d_path: Path) -> None:
    """``--force`` reruns the command's own stage; fresh upstream artifacts are loaded."""
    before = {f: (toy2d_folder / f).stat().st_mtime_ns for f in ("plan.h5", "route.h5", "synth.h5")}
    sim = toy2d_folder / "sim.h5"
    sim_before = sim.stat().st_mtime_ns if sim.exists() else None
    args = ["simulate", str(toy2d_path), "-o", str(toy2d_folder), "--runs", "1", "--force"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.stderr
    assert {f: (toy2d_folder / f).stat().st_mtime_ns for f in before} == before
    assert sim.stat().st_mtime_ns != sim_before
    assert f"using {toy2d_folder / 'synth.h5'}" in result.stderr
