"""Shared fixtures: the problem files, a helper that writes edited copies of the
office problem, and the table of invalid problems used by both the library
tests (tests/unit/test_problem.py) and the CLI tests (tests/cli/test_cli.py).

The table :data:`BAD_PROBLEMS` is handed to every test that takes a
``bad_problem`` argument by :func:`pytest_generate_tests` (the same as a
``pytest.mark.parametrize`` with ids, shared by two files).
"""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from dataclasses import field as dc_field
from pathlib import Path
from typing import Any

import helpers
import pytest

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"
OFFICE = PROBLEMS / "office.yaml"
TOY2D = PROBLEMS / "toy2d.yaml"

OFFICE_FORMULA = '"G F p2 & G F p4 & F p3 & (!p3 U p4)"'
#: Insert ``workspace.regions`` (or other workspace keys) right after the map block.
AFTER_MAP = "spec:\n  formula"


# ---------------------------------------------------------------------------
# Editing the office problem
# ---------------------------------------------------------------------------

def edit_text(text: str, *edits: tuple[str, str], **fields: Any) -> str:
    """Apply exact replacements and field overrides to problem-file text.

    Parameters
    ----------
    *edits : (old, new)
        ``old`` must occur exactly once; it is replaced by ``new``.
    **fields
        ``key=value`` replaces the value of the one line ``key: ...`` (e.g.
        ``tau``, ``formula``, ``start``, ``beta``, ``cells``, ``dims``). A str
        value is written as raw YAML (quote formulas: ``formula='"F p2"'``),
        anything else as JSON (which is YAML); ``None`` deletes the line.
    """
    for old, new in edits:
        count = text.count(old)
        assert count == 1, f"edit target {old!r} occurs {count} times"
        text = text.replace(old, new, 1)
    for key, value in fields.items():
        pattern = re.compile(rf"^(?P<indent>[ \t]*){re.escape(key)}:.*\n", re.MULTILINE)
        hits = pattern.findall(text)
        assert len(hits) == 1, f"field {key!r} is on {len(hits)} lines; use an explicit edit"
        if value is None:
            text = pattern.sub("", text, count=1)
        else:
            raw = value if isinstance(value, str) else json.dumps(value)
            text = pattern.sub(lambda m, raw=raw, key=key: f"{m['indent']}{key}: {raw}\n", text,
                               count=1)
    return text


def write_problem(directory: Path, *edits: tuple[str, str], filename: str = "problem.yaml",
                  **fields: Any) -> Path:
    """Write the office problem, edited (see :func:`edit_text`), to ``directory/filename``."""
    path = Path(directory) / filename
    path.write_text(edit_text(OFFICE.read_text(encoding="utf-8"), *edits, **fields),
                    encoding="utf-8")
    return path


def line_of(path_or_text: Path | str, needle: str) -> int:
    """1-based number of the one line that contains ``needle``."""
    text = path_or_text.read_text() if isinstance(path_or_text, Path) else path_or_text
    lines = [k for k, line in enumerate(text.splitlines(), 1) if needle in line]
    assert len(lines) == 1, f"{needle!r} is on lines {lines}"
    return lines[0]


@pytest.fixture(scope="session")
def office_path() -> Path:
    """problems/office.yaml (the paper's office case study)."""
    return OFFICE


@pytest.fixture(scope="session")
def office_map(office_path: Path) -> str:
    """The office's character map, read with plain yaml from problems/office.yaml."""
    import yaml

    return yaml.safe_load(office_path.read_text())["workspace"]["map"]


@pytest.fixture(scope="session")
def office_grid(office_map: str):
    """(Grid, regions) of the office, parsed from its map without the problem loader:
    first line = top row, '#' obstacle, digit k = region pk."""
    from hierlt.routing import Grid

    rows = office_map.strip("\n").splitlines()
    obstacles, regions = set(), {}
    for k, line in enumerate(rows):
        for x, ch in enumerate(line):
            if ch == "#":
                obstacles.add((x, len(rows) - 1 - k))
            elif ch.isdigit():
                regions[f"p{ch}"] = (x, len(rows) - 1 - k)
    return Grid((len(rows[0]), len(rows)), frozenset(obstacles)), dict(sorted(regions.items()))


@pytest.fixture(scope="session")
def office_text() -> str:
    return OFFICE.read_text(encoding="utf-8")


@pytest.fixture(scope="session")
def toy2d_path() -> Path:
    """problems/toy2d.yaml, the small fast-synthesis problem (skips if absent)."""
    if not TOY2D.exists():
        pytest.skip("problems/toy2d.yaml does not exist yet")
    return TOY2D


@pytest.fixture(scope="session")
def toy2d_cli(tmp_path_factory: pytest.TempPathFactory, toy2d_path: Path) -> tuple[Path, dict]:
    """``hierltl synthesize toy2d.yaml --jobs 1 --json`` run once per session (per xdist
    worker): its output folder (read it, or copy it to edit) and its JSON.

    The folder is that of ``toy2d_shared``, so the toy is synthesized once per worker: by
    this command, or by a :class:`Run` with ``jobs=1`` before it, whose synth.h5 the command
    then loads (its JSON is the same either way)."""
    from typer.testing import CliRunner

    from hierltl_cli.main import app

    out = helpers.toy2d_shared(tmp_path_factory)
    # one process: on a small problem the pool costs more than it saves
    res = CliRunner().invoke(app, ["synthesize", str(toy2d_path), "--out", str(out), "--json",
                                   "--jobs", "1"])
    assert res.exit_code == 0, (res.stdout, res.stderr)
    return out, json.loads(res.stdout)


@pytest.fixture(scope="session")
def toy2d_made(tmp_path_factory: pytest.TempPathFactory, toy2d_path: Path) -> Path:
    """A toy2d output folder with every stage's artifact (sim.h5 of 2 runs), made once per
    session (per xdist worker): read it, do not change it (copy it with ``toy2d_folder``).

    It is the folder of ``toy2d_shared``: modules that need the toy's results in memory
    load them from there instead of synthesizing the toy again."""
    from hierlt.pipeline import Run
    from hierlt.problem import load_problem

    out = helpers.toy2d_shared(tmp_path_factory)
    run = Run(load_problem(toy2d_path), out)
    run.synthesize(jobs=1)          # one process: on a small problem the pool costs more
    run.simulate(runs=2)
    return out



@pytest.fixture()
def toy2d_folder(toy2d_made: Path, tmp_path: Path) -> Path:
    """A copy of ``toy2d_made`` for this test to edit."""
    out = tmp_path / "out"
    shutil.copytree(toy2d_made, out)
    return out


@pytest.fixture(name="write_problem")
def _write_problem_fixture() -> Callable[..., Path]:
    """``write_problem(tmp_path, *edits, filename=..., **fields)`` -> path of an edited office."""
    return write_problem


@pytest.fixture(name="line_of")
def _line_of_fixture() -> Callable[[Path | str, str], int]:
    return line_of


# ---------------------------------------------------------------------------
# Invalid problems: each must fail with one field and one line
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class BadProblem:
    """An invalid edit of the office problem and the error it must produce.

    Attributes
    ----------
    id : str
    edits, fields
        Passed to :func:`write_problem`.
    field : str or None
        Expected ``ProblemFileError.field``.
    at : str
        Text of the line the error must point at (unique in the edited file).
    says : tuple of str
        Fragments the message must contain.
    """

    id: str
    edits: tuple[tuple[str, str], ...] = ()
    fields: dict[str, Any] = dc_field(default_factory=dict)
    field: str | None = None
    at: str = ""
    says: tuple[str, ...] = ()

    def write(self, directory: Path) -> Path:
        return write_problem(directory, *self.edits, filename=f"{self.id}.yaml", **self.fields)

    @property
    def multiline(self) -> bool:
        """A formula syntax error shows the formula and a caret on two more lines."""
        return self.id.startswith("formula-syntax")


def _bad(id: str, *edits: tuple[str, str], field: str | None, at: str, says: tuple[str, ...] = (),
         **fields: Any) -> BadProblem:
    return BadProblem(id, tuple(edits), fields, field, at, says)


NON_C1 = {
    "abs": "abs(omega)",
    "Abs": "Abs(omega)",
    "sign": "sign(theta)",
    "floor": "floor(theta)",
    "ceiling": "ceiling(theta)",
    "Min": "Min(omega, theta)",
    "Max": "Max(omega, theta)",
    "Piecewise": "Piecewise((omega, theta > 0), (0, True))",
    "Heaviside": "Heaviside(theta)",
}

BAD_PROBLEMS: list[BadProblem] = [
    # YAML syntax
    _bad("yaml-tab", ("  y: {range: [0, 20]}", "\ty: {range: [0, 20]}"), field=None, at="\ty:",
         says=("YAML syntax error", "'\\t'")),
    _bad("yaml-mapping-in-value", field=None, at="tau: 4: 5", says=("YAML syntax error",),
         tau="4: 5"),
    _bad("yaml-unclosed-flow", field=None, at="transitions: all",
         says=("YAML syntax error", "flow sequence started at line 39"), start="[p1"),
    _bad("yaml-duplicate-key", ("tau: 4 ", "tau: 4\ntau: 5 "), field="tau", at="tau: 5",
         says=("duplicate key 'tau'", "line 20")),
    # unknown keys, with the closest name
    _bad("unknown-key-top", ("tau: 4 ", "tua: 4 "), field="tua", at="tua: 4",
         says=("unknown key 'tua'", "did you mean 'tau'")),
    _bad("unknown-key-workspace", ("  cells: [20, 12]", "  cels: [20, 12]"),
         field="workspace.cels", at="cels:", says=("did you mean 'cells'",)),
    _bad("unknown-key-state", ("x: {range: [0, 33]}", "x: {rnage: [0, 33]}"),
         field="state.x.rnage", at="rnage", says=("did you mean 'range'",)),
    _bad("unknown-key-spec", ("  beta: 10", "  bta: 10"), field="spec.bta", at="bta:",
         says=("did you mean 'beta'",)),
    _bad("unknown-key-no-match", ("tau: 4 ", "tau: 4\nzzzzzz: 1 "), field="zzzzzz", at="zzzzzz",
         says=("expected one of", "workspace")),
    # wrong types
    _bad("type-tau-string", field="tau", at="tau: four", says=("expected a finite number",),
         tau="four"),
    _bad("type-tau-bool", field="tau", at="tau: true", says=("expected a finite number",),
         tau="true"),
    _bad("type-beta-list", field="spec.beta", at="beta: [1]", says=("expected a finite number",),
         beta="[1]"),
    _bad("type-state-list", ("  x: {range: [0, 33]}\n  y: {range: [0, 20]}\n"
                             "  theta: {range: [-3.141592653589793, 3.141592653589793], "
                             "periodic: true}", "  - x\n  - y\n  - theta"),
         field="state", at="state:", says=("expected a mapping", "a list")),
    _bad("type-periodic", ("periodic: true", "periodic: maybe"), field="state.theta.periodic",
         at="periodic: maybe", says=("expected true or false",)),
    _bad("type-input-value", ("v: [-0.5, -0.25, 0, 0.25, 0.5]", "v: [-0.5, fast]"),
         field="input.v[1]", at="v: [-0.5, fast]", says=("expected a finite number",)),
    _bad("type-dims", field="workspace.dims", at="dims: x", says=("list of state variables",),
         dims="x"),
    _bad("type-formula", field="spec.formula", at="formula: 3", says=("as a string",),
         formula="3"),
    _bad("type-range-infinite", ("x: {range: [0, 33]}", "x: {range: [0, .inf]}"),
         field="state.x.range[1]", at=".inf", says=("finite",)),
    # ranges
    _bad("range-lo-eq-hi", ("x: {range: [0, 33]}", "x: {range: [33, 33]}"),
         field="state.x.range", at="[33, 33]", says=("lo < hi",)),
    _bad("range-lo-gt-hi", ("x: {range: [0, 33]}", "x: {range: [34, 33]}"),
         field="state.x.range", at="[34, 33]", says=("lo > hi",)),
    _bad("range-short", ("x: {range: [0, 33]}", "x: {range: [0]}"), field="state.x.range",
         at="range: [0]}", says=("expected a range [lo, hi]",)),
    _bad("range-disturbance", ("d1: [-0.05, 0.05]", "d1: [0.05, -0.05]"), field="disturbance.d1",
         at="d1: [0.05, -0.05]", says=("lo > hi",)),
    # cells
    _bad("cells-zero", field="workspace.cells[0]", at="cells: [0, 12]",
         says=("expected an integer >= 1", "got 0"), cells="[0, 12]"),
    _bad("cells-negative", field="workspace.cells[1]", at="cells: [20, -12]",
         says=("expected an integer >= 1",), cells="[20, -12]"),
    _bad("cells-float", field="workspace.cells[0]", at="cells: [20.5, 12]",
         says=("expected an integer >= 1", "20.5"), cells="[20.5, 12]"),
    _bad("cells-bool", field="workspace.cells[0]", at="cells: [true, 12]",
         says=("expected an integer",), cells="[true, 12]"),
    _bad("cells-length", field="workspace.cells", at="cells: [20]",
         says=("list of 2 positive integers",), cells="[20]"),
    # dims
    _bad("dims-not-state", field="workspace.dims[1]", at="dims: [x, z]",
         says=("'z' is not a state variable", "x, y, theta"), dims="[x, z]"),
    _bad("dims-repeated", field="workspace.dims", at="dims: [x, x]", says=("distinct",),
         dims="[x, x]"),
    # regions
    _bad("region-outside-grid", (AFTER_MAP, "  regions: {p5: [25, 3]}\n" + AFTER_MAP),
         field="workspace.regions.p5", at="regions: {p5",
         says=("region p5", "[25, 3]", "outside", "[20, 12]")),
    _bad("region-on-obstacle", (AFTER_MAP, "  regions: {p5: [9, 0]}\n" + AFTER_MAP),
         field="workspace.regions.p5", at="regions: {p5", says=("p5", "[9, 0]", "obstacle")),
    _bad("region-twice-map-and-regions", (AFTER_MAP, "  regions: {p1: [0, 0]}\n" + AFTER_MAP),
         field="workspace.regions.p1", at="regions: {p1", says=("p1", "defined twice")),
    _bad("region-twice-in-regions", (AFTER_MAP, "  regions:\n    p5: [0, 0]\n    p5: [1, 0]\n"
                                     + AFTER_MAP),
         field="workspace.regions.p5", at="p5: [1, 0]", says=("duplicate key 'p5'",)),
    _bad("region-twice-in-map", ("    ....3....#....4.....", "    ....3....#....1....."),
         field="workspace.map", at="....1....#....2.....",
         says=("p1", "defined twice", "rows 2 and 11")),
    _bad("region-shares-cell", (AFTER_MAP, "  regions: {p5: [4, 1]}\n" + AFTER_MAP),
         field="workspace.regions", at="regions: {p5", says=("p1", "p5", "share cell [4, 1]")),
    _bad("region-not-a-cell", (AFTER_MAP, "  regions: {p5: [1, 2, 3]}\n" + AFTER_MAP),
         field="workspace.regions.p5", at="regions: {p5", says=("cell of 2 integers",)),
    _bad("obstacle-outside-grid", (AFTER_MAP, "  obstacles: [[100, 0]]\n" + AFTER_MAP),
         field="workspace.obstacles[0]", at="obstacles:", says=("[100, 0]", "outside")),
    # the map
    _bad("map-too-few-rows", ("    .........#..........\n    ....3", "    ....3"),
         field="workspace.map", at="map: |", says=("11 rows", "expected 12")),
    _bad("map-row-too-long", ("    ....3....#....4.....", "    ....3....#....4......"),
         field="workspace.map", at="....3....#....4......", says=("row 2", "21 columns")),
    _bad("map-unknown-char", ("    ....3....#....4.....", "    ....3....#....4....X"),
         field="workspace.map", at="....3....#....4....X", says=("unknown character 'X'",)),
    # dynamics
    _bad("dynamics-unknown-symbol", ("theta: omega + d3", "theta: omega + d4"),
         field="dynamics.theta", at="theta: omega + d4", says=("unknown symbol 'd4'",)),
    *[_bad(f"dynamics-non-c1-{name}", ("theta: omega + d3", f"theta: {expr} + d3"),
           field="dynamics.theta", at=f"theta: {expr}",
           says=(name, "not continuously differentiable", "C^1"))
      for name, expr in NON_C1.items()],
    _bad("dynamics-missing-state", ("  theta: omega + d3\n", ""), field="dynamics",
         at="dynamics:", says=("missing dynamics", "'theta'")),
    _bad("dynamics-extra-state", ("  theta: omega + d3\n", "  theta: omega + d3\n  z: 1\n"),
         field="dynamics.z", at="  z: 1", says=("unknown key 'z'",)),
    _bad("dynamics-syntax", ("theta: omega + d3", "theta: omega + (d3"), field="dynamics.theta",
         at="theta: omega + (d3", says=("cannot parse",)),
    # tau, inputs
    _bad("tau-zero", field="tau", at="tau: 0", says=("must be > 0", "got 0"), tau="0"),
    _bad("tau-negative", field="tau", at="tau: -1", says=("must be > 0",), tau="-1"),
    _bad("input-empty-list", ("v: [-0.5, -0.25, 0, 0.25, 0.5]", "v: []"), field="input.v",
         at="v: []", says=("non-empty list",)),
    _bad("input-none", ("  v: [-0.5, -0.25, 0, 0.25, 0.5]\n  omega: [-0.3, -0.15, 0, 0.15, 0.3]\n",
                        ""), ("input:\n", "input: {}\n"), field="input", at="input: {}",
         says=("at least one input",)),
    _bad("input-repeated-value", ("v: [-0.5, -0.25, 0, 0.25, 0.5]", "v: [0.5, 0.5]"),
         field="input.v", at="v: [0.5, 0.5]", says=("distinct",)),
    # the specification
    _bad("formula-syntax", field="spec.formula", at="formula:",
         says=("formula syntax error at column 10",), formula='"G F p2 & & F p4"'),
    _bad("formula-syntax-paren", field="spec.formula", at="formula:",
         says=("formula syntax error", "')'"), formula='"G F (p2 & F p4"'),
    _bad("formula-unknown-proposition", field="spec.formula", at="formula:",
         says=("proposition p7 is not a region", "p1, p2, p3, p4"), formula='"G F p2 & F p7"'),
    _bad("start-not-region", field="spec.start", at="start: p9",
         says=("start 'p9' is not a region",), start="p9"),
    _bad("start-missing", field="spec", at="spec:", says=("missing 'start'",), start=None),
    _bad("exclude-not-region", field="spec.exclude[0][1]", at="exclude:",
         says=("'p9' is not a region",), exclude="[[p1, p9]]"),
    _bad("beta-negative", field="spec.beta", at="beta: -1", says=(">= 0",), beta="-1"),
    _bad("backend-unknown", ("  beta: 10", "  backend: ltl3ba\n  beta: 10"), field="spec.backend",
         at="backend:", says=("auto, spot, builtin",)),
    # top level
    _bad("name-with-slash", field="name", at="name: a/b", says=("without '/'",), name="a/b"),
    _bad("section-missing", field=None, at="name: office", says=("missing required section 'tau'",),
         tau=None),
]


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "bad_problem" in metafunc.fixturenames:
        metafunc.parametrize("bad_problem", BAD_PROBLEMS, ids=[b.id for b in BAD_PROBLEMS])
