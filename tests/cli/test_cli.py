"""The ``hierltl`` command line: output, exit codes and error lines.

Exit codes: 0 success, 1 no solution, 2 bad input. An error is one line on
stderr (``error: FILE:LINE: FIELD: message``), never a traceback; ``--debug``
shows the traceback. Commands run in-process through typer's CliRunner
(which keeps stdout and stderr apart); two tests run the real entry point.
"""

from __future__ import annotations

import itertools
import json
import shutil
import subprocess
from collections import deque
from pathlib import Path

import h5py
import numpy as np
import pytest

from hierlt.artifacts import file_content_hash
from hierlt.errors import ProblemFileError

from clitools import failed, hierltl_cmd, invoke, ok, run_capped

OFFICE_JACOBIAN = {"x": "..xx..", "y": "..x.x.", "theta": ".....x"}
OFFICE_REGIONS = {"p1": [4, 1], "p2": [14, 1], "p3": [4, 10], "p4": [14, 10]}


@pytest.fixture(scope="module")
def office_out(tmp_path_factory, office_path: Path) -> Path:
    """An out-dir with plan.h5 and route.h5 of the office problem."""
    out = tmp_path_factory.mktemp("office-out")
    ok(invoke("route", office_path, "--out", out, "--quiet"))
    return out


# ---------------------------------------------------------------------------
# check
# ---------------------------------------------------------------------------

def test_check_summary(office_path: Path) -> None:
    out = ok(invoke("check", office_path)).stdout
    assert f"office: {office_path} is valid" in out
    assert "20 x 12 over x, y: 44 obstacles, 196 free cells" in out
    assert "p1 [4, 1], p2 [14, 1], p3 [4, 10], p4 [14, 10]" in out
    assert "25 = v(5) x omega(5)" in out
    assert "theta in [-3.14159, 3.14159] (periodic)" in out
    assert "Jacobian sparsity" in out
    rows = {line.split()[0]: "".join(line.split()[1:]) for line in out.splitlines()
            if line.strip().startswith("d") and "/" in line}
    assert rows == {f"d{k}/": v for k, v in OFFICE_JACOBIAN.items()}


def test_check_json(office_path: Path) -> None:
    data = json.loads(ok(invoke("check", office_path, "--json")).stdout)
    assert data["name"] == "office"
    assert data["grid"] == [20, 12] and data["dims"] == ["x", "y"]
    assert data["obstacles"] == 44 and data["free_cells"] == 196
    assert data["regions"] == OFFICE_REGIONS
    assert data["region_cells"] == {n: [c] for n, c in OFFICE_REGIONS.items()}
    assert data["inputs"] == 25 and data["input_names"] == ["v", "omega"]
    assert data["periodic"] == ["theta"] and data["tau"] == 4.0
    assert data["disturbance"] == {"d1": [-0.05, 0.05], "d2": [-0.05, 0.05], "d3": [-0.03, 0.03]}
    assert data["jacobian_sparsity"] == {"columns": ["x", "y", "theta", "d1", "d2", "d3"],
                                         "rows": OFFICE_JACOBIAN}


def test_check_bad_problem(tmp_path: Path, bad_problem, line_of) -> None:
    """Every invalid file of tests/conftest.py: exit 2, `error: FILE:LINE: FIELD: ...`."""
    path = bad_problem.write(tmp_path)
    line = line_of(path, bad_problem.at)
    first = failed(invoke("check", path), 2, *bad_problem.says,
                   lines=3 if bad_problem.multiline else 1)
    head = f"error: {path}:{line}: " + (f"{bad_problem.field}: " if bad_problem.field else "")
    assert first.startswith(head), first


def test_check_formula_error_shows_a_caret(tmp_path: Path, write_problem) -> None:
    path = write_problem(tmp_path, formula='"G F p2 & & F p4"')
    res = invoke("check", path)
    first = failed(res, 2, lines=3)
    assert first.endswith("formula syntax error at column 10: expected a formula, got '&'")
    _, shown, caret = res.stderr.splitlines()
    assert shown == "  G F p2 & & F p4"
    assert caret.index("^") == shown.index("& F p4")


def test_check_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.yaml"
    assert failed(invoke("check", path), 2) == f"error: {path}: no such file"


def test_markup_characters_are_shown_verbatim(tmp_path: Path, write_problem) -> None:
    """Rich must not eat '[lo, hi]' nor choke on '[/bold]' in a message."""
    path = write_problem(tmp_path, ("x: {range: [0, 33]}", "x: {range: [0]}"))
    failed(invoke("check", path), 2, "expected a range [lo, hi], got [0]")
    path = write_problem(tmp_path, ("theta: omega + d3", "theta: omega + d3[/bold]"))
    failed(invoke("check", path), 2, "dynamics.theta", "[/bold]")


def test_debug_reraises(tmp_path: Path, write_problem) -> None:
    path = write_problem(tmp_path, tau="0")
    for res in (invoke("check", path, "--debug"), invoke("check", path, env={"HIERLTL_DEBUG": "1"})):
        assert isinstance(res.exception, ProblemFileError)
        assert res.exception.field == "tau"


def test_entry_point_traceback_only_with_debug(tmp_path: Path, write_problem) -> None:
    """The real process: one line and exit 2; with --debug the Python traceback (exit 1)."""
    path = write_problem(tmp_path, tau="0")
    cmd = hierltl_cmd()
    plain, debug = (subprocess.Popen([*cmd, "check", str(path), *extra], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
                    for extra in ([], ["--debug"]))           # both at once: each takes ~1 s
    plain_err, debug_err = plain.communicate(timeout=120)[1], debug.communicate(timeout=120)[1]
    assert plain.returncode == 2
    assert plain_err.splitlines() == [f"error: {path}:20: tau: the sampling period must be > 0, "
                                      f"got 0"]
    assert debug.returncode == 1
    assert "Traceback (most recent call last)" in debug_err
    assert "ProblemFileError" in debug_err and "sampling period" in debug_err


# ---------------------------------------------------------------------------
# plan, route
# ---------------------------------------------------------------------------

def test_plan_json(office_path: Path, tmp_path: Path) -> None:
    data = json.loads(ok(invoke("plan", office_path, "--out", tmp_path, "--json")).stdout)
    assert data["prefix"] == ["p1", "p2", "p4", "p3"]
    assert data["suffix"] == ["p2", "p4"]
    assert data["pairs"] == [["p1", "p2"], ["p2", "p4"], ["p4", "p3"], ["p3", "p2"], ["p4", "p2"]]
    assert data["cost"] == pytest.approx(70 + 10 * 34)     # beta = 10 in the office file
    assert data["backend"] in ("spot", "builtin")
    assert data["automaton_states"] >= 1 and data["product_states"] >= 1
    assert data["file"] == str(tmp_path / "plan.h5") and (tmp_path / "plan.h5").is_file()


def test_plan_text(office_path: Path, office_out: Path) -> None:
    res = ok(invoke("plan", office_path, "--out", office_out))
    assert "plan  p1 p2 p4 p3 (p2 p4)^ω   cost 410" in res.stdout
    assert "pairs p1->p2, p2->p4, p4->p3, p3->p2, p4->p2" in res.stdout
    assert res.stderr == f"using {office_out / 'plan.h5'}\n"


@pytest.mark.parametrize("backend", ["builtin", "auto"])
def test_plan_backend_option(office_path: Path, tmp_path: Path, backend: str) -> None:
    data = json.loads(ok(invoke("plan", office_path, "--out", tmp_path, "--json",
                                "--backend", backend)).stdout)
    assert (data["prefix"], data["suffix"]) == (["p1", "p2", "p4", "p3"], ["p2", "p4"])
    if backend == "builtin":
        assert data["backend"] == "builtin"


def _bfs_length(free, src, dst) -> int:
    seen, queue = {src: 0}, deque([src])
    while queue:
        c = queue.popleft()
        for d in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (c[0] + d[0], c[1] + d[1])
            if n in free and n not in seen:
                seen[n] = seen[c] + 1
                queue.append(n)
    return seen[dst]


def test_route_json(office_path: Path, office_out: Path, office_map: str) -> None:
    data = json.loads(ok(invoke("route", office_path, "--out", office_out, "--json")).stdout)
    routes = data["routes"]
    assert list(routes) == ["p1->p2", "p2->p4", "p4->p3", "p3->p2", "p4->p2"]  # plan order
    assert data["file"] == str(office_out / "route.h5")
    check = json.loads(ok(invoke("check", office_path, "--json")).stdout)
    walls = {(i, 11 - k) for k, row in enumerate(office_map.splitlines()) for i, ch in enumerate(row)
             if ch == "#"}
    assert len(walls) == check["obstacles"]
    regions = {n: tuple(c) for n, c in check["regions"].items()}
    grid = set(itertools.product(range(20), range(12)))
    for name, cells in routes.items():
        a, b = name.split("->")
        cells = [tuple(c) for c in cells]
        assert cells[0] == regions[a] and cells[-1] == regions[b]
        others = {c for n, c in regions.items() if n not in (a, b)}
        assert not set(cells) & (walls | others), name
        assert set(cells) <= grid
        assert all(sum(abs(p - q) for p, q in zip(u, v)) == 1 for u, v in itertools.pairwise(cells))
        free = grid - walls - others
        assert len(cells) - 1 == _bfs_length(free, regions[a], regions[b]), name   # shortest




def test_route_text(office_path: Path, office_out: Path) -> None:
    out = ok(invoke("route", office_path, "--out", office_out)).stdout.splitlines()
    assert [line.split()[0] for line in out] == ["p1->p2", "p2->p4", "p4->p3", "p3->p2", "p4->p2"]
    assert out[0].split()[1:3] == ["12", "steps"]


# ---------------------------------------------------------------------------
# No solution: exit 1
# ---------------------------------------------------------------------------

def test_unsatisfiable_formula(tmp_path: Path, write_problem) -> None:
    path = write_problem(tmp_path, formula='"G !p2 & F p2"')
    failed(invoke("plan", path, "--out", tmp_path / "out"), 1, "no accepting lasso from p1")
    failed(invoke("plan", path, "--out", tmp_path / "out", "--json"), 1)
    failed(invoke("route", path, "--out", tmp_path / "out"), 1, "no accepting lasso")
    assert not (tmp_path / "out" / "plan.h5").exists()


def test_region_walled_in_has_no_route(tmp_path: Path, write_problem) -> None:
    path = write_problem(tmp_path, ("    .........#..........\n    ....3....#....4.....\n"
                                    "    .........#..........\n",
                                    "    ...###...#..........\n    ...#3#...#....4.....\n"
                                    "    ...###...#..........\n"), formula='"F p3"')
    failed(invoke("plan", path, "--out", tmp_path / "out"), 1, "no accepting lasso",
           "no route", "p1->p3")


# ---------------------------------------------------------------------------
# ltl2ba
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("backend", ["auto", "builtin"])
def test_ltl2ba_hoa(backend: str) -> None:
    out = ok(invoke("ltl2ba", "G F a", "--backend", backend)).stdout
    lines = out.splitlines()
    assert lines[0] == "HOA: v1" and lines[-1] == "--END--"
    for key in ("AP: 1 \"a\"", "Acceptance:", "--BODY--", "Start:", "States:"):
        assert key in out


def test_ltl2ba_several_formulas_in_order() -> None:
    formulas = ["G F a", "a U b", "F G !c", "G (a -> F b)"]
    out = ok(invoke("ltl2ba", *formulas, "--backend", "builtin")).stdout
    automata = [a for a in out.split("--END--") if a.strip()]
    assert len(automata) == len(formulas) and out.count("HOA: v1") == len(formulas)
    for text, formula in zip(automata, formulas, strict=True):
        assert f'name: "{formula}"' in text
        assert "--BODY--" in text and "Acceptance:" in text
    assert 'AP: 2 "a" "b"' in automata[1]


def test_ltl2ba_dot() -> None:
    out = ok(invoke("ltl2ba", "G F a", "a U b", "--format", "dot")).stdout
    assert out.count("digraph") == 2 and out.rstrip().endswith("}")


def test_ltl2ba_bad_formula() -> None:
    failed(invoke("ltl2ba", "G F (a"), 2, "formula syntax error at column 7", lines=3)


# ---------------------------------------------------------------------------
# reach
# ---------------------------------------------------------------------------

BOX = "x=5:6.65,y=3.3:5,theta=0:1.57"
INPUT = "v=0.5,omega=0.15"


def _unicycle(z: np.ndarray, v: float, omega: float, tau: float, steps: int = 400) -> np.ndarray:
    """RK4 of the office dynamics without disturbance."""
    def f(s):
        return np.array([v * np.cos(s[2]), v * np.sin(s[2]), omega])

    h = tau / steps
    for _ in range(steps):
        k1 = f(z)
        k2 = f(z + h / 2 * k1)
        k3 = f(z + h / 2 * k2)
        k4 = f(z + h * k3)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z


def test_reach_json(office_path: Path) -> None:
    data = json.loads(ok(invoke("reach", office_path, "--box", BOX, "--input", INPUT,
                                "--json")).stdout)
    lo, hi = np.array(data["lower"]), np.array(data["upper"])
    assert lo.shape == hi.shape == (3,) and np.all(lo <= hi)
    for corner in itertools.product((5, 6.65), (3.3, 5), (0, 1.57)):
        z = _unicycle(np.array(corner, dtype=float), 0.5, 0.15, 4.0)
        assert np.all(lo <= z) and np.all(z <= hi), (corner, z)
    # theta moves by omega * tau = 0.6, give or take the disturbance d3 * tau = 0.12
    assert lo[2] <= 0.6 - 0.12 + 1e-9 and hi[2] >= 1.57 + 0.6 + 0.12 - 1e-9
    assert hi[2] - lo[2] < 1.57 + 0.24 + 0.1                     # and not much more


def test_reach_text(office_path: Path) -> None:
    out = ok(invoke("reach", office_path, "--box", BOX, "--input", INPUT)).stdout.splitlines()
    assert [line.split()[0] for line in out] == ["x", "y", "theta"]
    assert all(" in [" in line and "width" in line for line in out)


# ---------------------------------------------------------------------------
# Bad options: exit 2, one line
# ---------------------------------------------------------------------------

@pytest.mark.parametrize(("args", "says"), [
    (["reach", "{office}", "--box", "x=5:6.65,y=3.3:5", "--input", INPUT], "--box: missing theta"),
    (["reach", "{office}", "--box", "x=6.65:5,y=3.3:5,theta=0:1", "--input", INPUT], "lo > hi"),
    (["reach", "{office}", "--box", "x=a:b,y=3.3:5,theta=0:1", "--input", INPUT], "is not lo:hi"),
    (["reach", "{office}", "--box", "z=0:1,y=3.3:5,theta=0:1", "--input", INPUT], "--box: expected"),
    (["reach", "{office}", "--box", "x=5,y=3.3:5,theta=0:1", "--input", INPUT], "name=lo:hi"),
    (["reach", "{office}", "--box", BOX, "--input", "v=0.5"], "--input: missing omega"),
    (["reach", "{office}", "--box", BOX, "--input", "v=fast,omega=0"], "is not a number"),
    (["reach", "{office}", "--box", BOX, "--input", INPUT, "--substeps", "0"], "--substeps"),
    (["ltl2ba", "G F a", "--backend", "ltl3ba"], "--backend must be auto, spot or builtin"),
    (["ltl2ba", "G F a", "--format", "svg"], "--format must be hoa or dot"),
    (["plan", "{office}", "--out", "{tmp}", "--backend", "nope"], "--backend must be"),
    (["synthesize", "{office}", "--out", "{tmp}", "--jobs", "0"], "--jobs"),
    (["synthesize", "{office}", "--out", "{tmp}", "--time-limit", "0"], "must be a finite number > 0, got 0"),
], ids=["box-missing-dim", "box-lo-gt-hi", "box-not-number", "box-unknown-dim", "box-no-colon",
        "input-missing", "input-not-number", "substeps-0", "ltl2ba-backend", "ltl2ba-format",
        "plan-backend", "jobs-0", "time-limit-0"])
def test_bad_option(office_path: Path, tmp_path: Path, args: list[str], says: str) -> None:
    args = [a.format(office=office_path, tmp=tmp_path / "out") for a in args]
    failed(invoke(*args), 2, says)
    assert not (tmp_path / "out").exists()          # rejected before any work


@pytest.mark.parametrize("args", [["synthesize", "{office}", "--jobs", "many"],
                                  ["plan", "{office}", "--no-such-option"], ["show"]],
                         ids=["jobs-not-int", "unknown-option", "missing-argument"])
def test_usage_error(office_path: Path, args: list[str]) -> None:
    """Errors click finds itself also exit 2, in one line without click's usage panel."""
    res = invoke(*[a.format(office=office_path) for a in args])
    line = failed(res, 2, "--help")
    assert "Usage:" not in res.stderr and "╭" not in res.stderr, line


def test_out_dir_that_is_a_file(office_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "taken"
    out.write_text("")
    failed(invoke("plan", office_path, "--out", out), 2, str(out))


# ---------------------------------------------------------------------------
# show, staleness, --force
# ---------------------------------------------------------------------------

def test_show(office_out: Path) -> None:
    path = office_out / "plan.h5"
    out = ok(invoke("show", path)).stdout
    assert out.splitlines()[0].startswith(f"{path}  hierlt.plan v1.0  (hierlt ")
    for key in ("problem          office", "inputs-sha256", "content-sha256", "/plan",
                "hierlt.plan.lasso", "/automaton", "plan/prefix"):
        assert key in out, key


def test_show_json(office_out: Path) -> None:
    data = json.loads(ok(invoke("show", office_out / "route.h5", "--json")).stdout)
    assert data["file"] == str(office_out / "route.h5")
    a = data["attrs"]
    assert a["encoding-type"] == "hierlt.route" and a["encoding-version"] == "1.0"
    assert len(a["content-sha256"]) == len(a["upstream-sha256"]) == len(a["inputs-sha256"]) == 64
    plan = json.loads(ok(invoke("show", office_out / "plan.h5", "--json")).stdout)
    assert a["upstream-sha256"] == plan["attrs"]["content-sha256"]
    assert all("encoding-type" in g and "encoding-version" in g for g in data["groups"].values())
    assert data["datasets"]["routes/p1->p2/cells"] == {"shape": [13, 2], "dtype": "int64"}


@pytest.mark.parametrize("kind", ["missing", "yaml"])
def test_show_bad_file(office_path: Path, tmp_path: Path, kind: str) -> None:
    path = tmp_path / "nope.h5" if kind == "missing" else office_path
    failed(invoke("show", path), 2, str(path))


def test_stale_plan_reruns(tmp_path: Path, write_problem) -> None:
    path = write_problem(tmp_path)
    out = tmp_path / "out"
    plan_h5 = out / "plan.h5"
    first = ok(invoke("plan", path, "--out", out))
    assert first.stderr == f"wrote {plan_h5}\n"
    assert ok(invoke("plan", path, "--out", out)).stderr == f"using {plan_h5}\n"
    write_problem(tmp_path, formula='"G F p2 & G F p3"')
    second = ok(invoke("plan", path, "--out", out))
    assert second.stderr.splitlines() == [
        "plan.h5 is stale: the problem sections it depends on changed; rerunning plan",
        f"wrote {plan_h5}"]
    assert second.stdout != first.stdout
    # route needs the plan: fresh now, so it is used; then --force reruns regardless
    assert ok(invoke("route", path, "--out", out)).stderr.splitlines() == [
        f"using {plan_h5}", f"wrote {out / 'route.h5'}"]
    forced = ok(invoke("plan", path, "--out", out, "--force"))
    assert forced.stderr == f"wrote {plan_h5}\n"
    # route.h5 now records the hash of the previous plan.h5; today plan.h5 also records its
    # run time, so a rerun always changes its hash and route reruns too
    res = ok(invoke("route", path, "--out", out))
    assert res.stderr.splitlines()[0] == f"using {plan_h5}"
    assert res.stderr.splitlines()[1] in (f"using {out / 'route.h5'}",
                                          "route.h5 is stale: upstream plan.h5 changed; rerunning route")


def test_quiet_and_json_say_nothing_on_stderr(office_path: Path, tmp_path: Path) -> None:
    assert ok(invoke("plan", office_path, "--out", tmp_path, "--quiet")).stdout == ""
    res = ok(invoke("route", office_path, "--out", tmp_path, "--json"))
    assert res.stderr == "" and json.loads(res.stdout)["routes"]


def test_newer_plan_file(office_path: Path, office_out: Path, tmp_path: Path) -> None:
    """plan.h5 of a newer major encoding-version: show summarizes it; plan and route cannot
    read it and refuse to overwrite it (exit 2) unless --force."""
    out = tmp_path / "out"
    shutil.copytree(office_out, out)
    with h5py.File(out / "plan.h5", "a") as f:
        f.attrs["encoding-version"] = "2.0"
    assert "hierlt.plan v2.0" in ok(invoke("show", out / "plan.h5")).stdout
    failed(invoke("route", office_path, "--out", out), 2,
           f"{out / 'plan.h5'}: written by a newer hierlt; refusing to overwrite it")
    res = ok(invoke("route", office_path, "--out", out, "--force"))
    assert f"{out / 'plan.h5'}: written by a newer hierlt" in res.stderr.splitlines()[0]
    with h5py.File(out / "plan.h5", "r") as f:
        assert f.attrs["encoding-version"] == "1.0"


# ---------------------------------------------------------------------------
# synthesize, verify (the small toy2d problem)
# ---------------------------------------------------------------------------

@pytest.fixture
def toy2d_out(toy2d_cli) -> tuple[Path, dict]:
    """The session's ``synthesize --jobs 1 --json`` of toy2d (read only)."""
    return toy2d_cli


def test_synthesize_json(toy2d_out) -> None:
    out, data = toy2d_out
    assert data["success"] is True and data["file"] == str(out / "synth.h5")
    assert data["routes"] and all(r["success"] and r["certificate"] for r in data["routes"].values())
    assert {p.name for p in out.iterdir()} >= {"plan.h5", "route.h5", "synth.h5"}


@pytest.mark.timeout(120)
def test_synthesize_table_is_not_cut_when_piped(toy2d_path: Path, toy2d_out) -> None:
    """Through a real pipe with a 40-column COLUMNS: every figure of the table in full."""
    out, data = toy2d_out
    res = run_capped(["synthesize", toy2d_path, "--out", out], env={"COLUMNS": "40"})
    assert res.returncode == 0, res.stderr
    assert "…" not in res.stdout
    rows = {line.split()[0]: line.split() for line in res.stdout.splitlines()
            if line.split() and line.split()[0] in data["routes"]}
    assert set(rows) == set(data["routes"])
    for name, r in data["routes"].items():
        assert rows[name][1:5] == [r["status"], str(r["iterations"]), f"{r['symbols']:,}",
                                   f"{r['valid_symbols']:,}"]
        assert rows[name][-1] == "ok"
    assert res.stdout.splitlines()[-1].endswith(f"using {out / 'synth.h5'}")


def test_verify(toy2d_path: Path, toy2d_out) -> None:
    out, data = toy2d_out
    res = ok(invoke("verify", toy2d_path, "--out", out, "--json"))
    certs = json.loads(res.stdout)
    assert set(certs) == set(data["routes"]) and all(c["ok"] for c in certs.values())


def test_verify_tampered_controller(toy2d_path: Path, toy2d_out, tmp_path: Path) -> None:
    out, _ = toy2d_out
    copy = tmp_path / "tampered"
    shutil.copytree(out, copy)
    with h5py.File(copy / "synth.h5", "a") as f:
        values = f["inputs/values"][()]
        name = sorted(f["routes"])[0]
        step = f[f"routes/{name}/steps"]          # k: a valid symbol of step 0
        control, valid = step["control"][()], step["valid"][()]
        k = int(np.flatnonzero(valid[:step["start"][1]])[0])
        # the opposite input: the controller now drives the other way
        opposite = int(np.flatnonzero(np.all(values == -values[control[k]], axis=1))[0])
        assert opposite != control[k]
        control[k] = opposite
        step["control"][...] = control
    with h5py.File(copy / "synth.h5", "a") as f:   # as if rewritten: only the certificate sees it
        f.attrs["content-sha256"] = file_content_hash(copy / "synth.h5")
    res = invoke("verify", toy2d_path, "--out", copy)
    failed_line = res.stderr.rstrip().splitlines()[-1]
    assert res.exit_code == 1, (res.stdout, res.stderr)
    assert failed_line.startswith(f"error: {copy / 'synth.h5'}:/routes/{name}: step 0")
    assert "FAILED" in res.stdout and "Traceback" not in res.stderr


def test_verify_without_synth(office_path: Path, tmp_path: Path) -> None:
    failed(invoke("verify", office_path, "--out", tmp_path), 2, "no such artifact")


@pytest.mark.parametrize(("version", "says"), [
    ("3.0", "written by a newer hierlt"),
    ("1.0", "written by an older hierlt (synth encoding-version 1.0; this hierlt reads 2.x): "
            "rerun `hierltl synthesize`"),     # the unpacked layout: names what to rerun
], ids=["newer", "older"])
def test_verify_synth_file_of_another_version(toy2d_path: Path, toy2d_out, tmp_path: Path,
                                              version: str, says: str) -> None:
    out, _ = toy2d_out
    copy = tmp_path / "other"
    shutil.copytree(out, copy)
    with h5py.File(copy / "synth.h5", "a") as f:
        f.attrs["encoding-version"] = version
    failed(invoke("verify", toy2d_path, "--out", copy), 2, says)


def test_verify_other_problem_settings(toy2d_path: Path, toy2d_out, tmp_path: Path) -> None:
    out, _ = toy2d_out
    other = tmp_path / "toy2d.yaml"
    other.write_text(toy2d_path.read_text().replace("\ntau: 1.2", "\ntau: 1.1", 1))
    assert other.read_text() != toy2d_path.read_text()
    failed(invoke("verify", other, "--out", out), 2, "other problem settings")


def test_check_counts_the_cells_of_a_region() -> None:
    maze = Path(__file__).resolve().parents[2] / "problems" / "maze_0.2.yaml"
    text = ok(invoke("check", maze)).stdout
    assert "start [2, 2] (4 cells), target [45, 0] (4 cells)" in text
    data = json.loads(ok(invoke("check", maze, "--json")).stdout)
    assert data["region_cells"]["target"] == [[45, 0], [45, 1], [46, 0], [46, 1]]
