"""`verify` checks synth.h5 against the problem and route.h5, not only against itself.

A real toy2d output folder is made once per session (``toy2d_made``); each test copies it, edits
synth.h5 with h5py, and (unless it tests the hash) stamps the edited file with
its new content hash, as a careless tool or an attacker would, so that only the
check under test can catch the edit. Each edit must end `hierltl verify` with
exit 1 (verification failed) or 2 (malformed), one line naming the HDF5 key.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from hierlt import artifacts
from hierlt.pipeline import Run
from hierlt.problem import load_problem
from hierltl_cli.main import app

pytestmark = pytest.mark.timeout(120)

ROUTE = "p1->p2"
STEP = f"routes/{ROUTE}/steps"     # the packed steps of the route


def _edit(path: Path, change: Callable[[h5py.File], None], stamp: bool = True) -> None:
    with h5py.File(path, "a") as f:
        change(f)
    if stamp:
        digest = artifacts.file_content_hash(path)
        with h5py.File(path, "a") as f:
            f.attrs["content-sha256"] = digest


def _replace(f: h5py.File, key: str, data: np.ndarray) -> None:
    del f[key]
    f[key] = data


def _hole_in_step0(f: h5py.File) -> None:
    """Copy a symbol of step 0 over another of the same level: the same total volume, a hole
    where the other was."""
    g = f[STEP]
    level = g["level"][()][:g["start"][1]]          # the rows of step 0
    i, j = next((i, j) for i in range(len(level)) for j in range(i + 1, len(level))
                if (level[i] == level[j]).all())
    for name in ("lower", "upper", "level", "index", "depth", "valid", "control"):
        a = g[name][()]
        a[j] = a[i]
        _replace(f, f"{STEP}/{name}", a)


def _set_control(value: int) -> Callable[[h5py.File], None]:
    def change(f: h5py.File) -> None:
        a = f[f"{STEP}/control"][()]
        a[np.flatnonzero(f[f"{STEP}/valid"][()])[0]] = value
        _replace(f, f"{STEP}/control", a)

    return change


def verify_cli(toy2d_path: Path, out: Path, *args: str):
    return CliRunner().invoke(app, ["verify", str(toy2d_path), "-o", str(out), "-q", *args])


def one_line_error(result, code: int, *says: str) -> str:
    assert result.exit_code == code, (result.exit_code, result.stdout, result.stderr,
                                      result.exception)
    assert isinstance(result.exception, SystemExit), result.exception
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    for s in says:
        assert s in lines[0], lines[0]
    return lines[0]


def test_the_intact_folder_verifies(toy2d_folder: Path, toy2d_path: Path) -> None:
    result = verify_cli(toy2d_path, toy2d_folder)
    assert result.exit_code == 0, result.stderr


CASES = {
    "hole-in-step-0": (_hole_in_step0, 1, f"/routes/{ROUTE}: the symbols of step 0 overlap"),
    "route-group-deleted": (lambda f: f.__delitem__(f"routes/{ROUTE}"), 1,
                            f"/routes/{ROUTE}: missing"),
    "inputs-negated": (lambda f: _replace(f, "inputs/values", -f["inputs/values"][()]), 1,
                       "/inputs/values: does not match the problem"),
    "inputs-reordered": (lambda f: _replace(f, "inputs/values", f["inputs/values"][()][::-1]), 1,
                         "/inputs/values: does not match the problem"),
    "tau-changed": (lambda f: f["config"].attrs.__setitem__("tau", 0.5), 1,
                    "/config@tau: does not match the problem"),
    "lookahead-changed": (lambda f: f["config"].attrs.__setitem__("lookahead", 2), 1,
                          "/config@lookahead: does not match the problem"),
    "lookahead-out-of-range": (lambda f: f["config"].attrs.__setitem__("lookahead", 99), 2,
                               "/config@lookahead"),
    "state-range-changed": (lambda f: _replace(f, "state/upper", f["state/upper"][()] * 2), 1,
                            "/state/upper: does not match"),
    "valid-set-changed": (lambda f: f["config"].attrs.__setitem__("valid_set", "projection"), 1,
                          "/config@valid_set: does not match"),
    "route-cells-changed": (lambda f: _replace(f, f"routes/{ROUTE}/route",
                                               f[f"routes/{ROUTE}/route"][()][::-1]), 1,
                            f"/routes/{ROUTE}/route: not the route of route.h5"),
    "steps-group-deleted": (lambda f: f.__delitem__(f"routes/{ROUTE}/steps"), 2,
                            f"/routes/{ROUTE}/steps: missing group"),
    "dataset-deleted": (lambda f: f.__delitem__(f"{STEP}/level"), 2,
                        f"/{STEP}/level: missing dataset"),
    "wrong-dtype": (lambda f: _replace(f, f"{STEP}/index", f[f"{STEP}/index"][()] * 1.0), 2,
                    f"/{STEP}/index: expected a integer dataset"),
    "wrong-shape": (lambda f: _replace(f, f"{STEP}/depth", f[f"{STEP}/depth"][()][:-1]), 2,
                    f"/{STEP}/depth: shape"),
    "control-9999": (_set_control(9999), 2, f"/{STEP}/control: value 9999 above"),
    "control-minus-1": (_set_control(-1), 2, f"/{STEP}: valid symbol"),
}


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_tampered_synth_fails_verify(toy2d_folder: Path, toy2d_path: Path, case: str) -> None:
    change, code, *says = CASES[case]
    _edit(toy2d_folder / "synth.h5", change)
    line = one_line_error(verify_cli(toy2d_path, toy2d_folder), code, *says)
    assert "synth.h5" in line


def test_an_edit_without_a_new_hash_fails_verify(toy2d_folder: Path, toy2d_path: Path) -> None:
    _edit(toy2d_folder / "synth.h5", lambda f: f[f"routes/{ROUTE}"].attrs.__setitem__("message", "x"),
          stamp=False)
    one_line_error(verify_cli(toy2d_path, toy2d_folder), 1, "does not match its content-sha256")


def test_simulate_refuses_a_malformed_synth(toy2d_folder: Path, toy2d_path: Path) -> None:
    """A control index of 9999: simulate ends with exit 2 naming the key, not an IndexError."""
    _edit(toy2d_folder / "synth.h5", _set_control(9999))
    result = CliRunner().invoke(app, ["simulate", str(toy2d_path), "-o", str(toy2d_folder), "-q",
                                      "--runs", "1"])
    one_line_error(result, 2, f"synth.h5:/{STEP}/control: value 9999 above")


def test_verify_builds_the_dynamics_once(toy2d_folder: Path, toy2d_path: Path, monkeypatch) -> None:
    from hierlt.dynamics import Dynamics
    from hierlt.problem.model import build_dynamics

    calls = []
    real = Dynamics.from_expressions.__func__
    monkeypatch.setattr(Dynamics, "from_expressions",
                        classmethod(lambda cls, *a, **k: calls.append(1) or real(cls, *a, **k)))
    build_dynamics.cache_clear()
    certs = Run(load_problem(toy2d_path), toy2d_folder).verify()
    assert len(certs) >= 2 and all(c.ok for c in certs.values())
    assert len(calls) == 1


def test_verify_refuses_a_file_of_other_problem_settings(toy2d_folder: Path, toy2d_path: Path) -> None:
    from hierlt.errors import InputError

    problem = load_problem(toy2d_path).with_changes("synthesis", max_iterations=7)
    with pytest.raises(InputError, match="made for other problem settings") as info:
        Run(problem, toy2d_folder).verify()
    assert info.value.exit_code == 2


def _extra_route(f: h5py.File) -> None:
    """A copy of a valid route under a name route.h5 does not have: it certifies."""
    f.copy(f[f"routes/{ROUTE}"], "routes/p3->p1")


def test_verify_refuses_a_route_that_route_h5_does_not_have(toy2d_folder: Path,
                                                            toy2d_path: Path) -> None:
    _edit(toy2d_folder / "synth.h5", _extra_route)
    one_line_error(verify_cli(toy2d_path, toy2d_folder), 1,
                   "synth.h5:/routes/p3->p1: not a route of route.h5")


def test_verify_refuses_a_synth_made_from_another_route_h5(toy2d_folder: Path,
                                                          toy2d_path: Path) -> None:
    """The same routes and a valid content hash, but the upstream hash of another route.h5."""
    _edit(toy2d_folder / "synth.h5", lambda f: f.attrs.__setitem__("upstream-sha256", "0" * 64))
    line = one_line_error(verify_cli(toy2d_path, toy2d_folder), 2, "made from another")
    assert "route.h5" in line
