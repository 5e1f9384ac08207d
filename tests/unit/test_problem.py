"""The problem file: the office problem loads as the paper states it, and every
kind of invalid file fails with one :class:`ProblemFileError` naming the file,
the line and the field (the table of invalid files is ``BAD_PROBLEMS`` in
tests/conftest.py, shared with the CLI tests)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from hierlt.errors import FormulaSyntaxError, InputError, ProblemFileError
from hierlt.problem import STAGE_SECTIONS, Problem, load_problem, parse_problem

# ---------------------------------------------------------------------------
# The office problem
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def office(office_path: Path) -> Problem:
    return load_problem(office_path)


def test_office_loads(office: Problem, office_path: Path) -> None:
    assert office.name == "office"
    assert office.path == str(office_path)
    assert office.state_names == ("x", "y", "theta")
    assert office.periodic.tolist() == [False, False, True]
    np.testing.assert_allclose(office.state_lower, [0, 0, -np.pi])
    np.testing.assert_allclose(office.state_upper, [33, 20, np.pi])
    assert office.input_names == ("v", "omega")
    assert office.disturbance_names == ("d1", "d2", "d3")
    np.testing.assert_allclose(office.d_lower, [-0.05, -0.05, -0.03])
    assert office.tau == 4.0
    assert dict(office.dynamics) == {"x": "v*cos(theta) + d1", "y": "v*sin(theta) + d2",
                                     "theta": "omega + d3"}
    spec = office.spec
    assert spec.formula == "G F p2 & G F p4 & F p3 & (!p3 U p4)"
    assert (spec.start, spec.transitions, spec.beta, spec.backend) == ("p1", "all", 10.0, "auto")
    assert spec.exclude == (("p1", "p3"), ("p1", "p4"))
    syn = office.synthesis
    assert syn.initial_split == (("theta", 4),)
    assert syn.reorient_input == (("v", 0.0),)
    assert syn.reorient_disturbance == (("d1", 0.0), ("d2", 0.0))
    assert (syn.split, syn.valid_set, syn.max_iterations) == ("all", "projection", 500)
    assert dataclasses.astuple(office.simulation)[:3] == (0, 2, 100)


def test_office_workspace(office: Problem) -> None:
    ws = office.workspace
    assert ws.dims == ("x", "y") and ws.axes == (0, 1) and ws.cells == (20, 12)
    # the map's first line is the top row: region k is the digit k
    assert ws.regions == (("p1", (4, 1)), ("p2", (14, 1)), ("p3", (4, 10)), ("p4", (14, 10)))
    assert ws.region_names == ("p1", "p2", "p3", "p4")
    assert len(ws.obstacles) == 44
    assert (9, 0) in ws.obstacles and (0, 7) in ws.obstacles and (12, 4) not in ws.obstacles
    mask = ws.free_mask()
    assert mask.shape == (20, 12) and mask.sum() == 20 * 12 - 44
    np.testing.assert_allclose(ws.cell_size, [33 / 20, 20 / 12])
    lo, hi = ws.cell_box((4, 1))
    np.testing.assert_allclose(lo, [4 * 1.65, 20 / 12])
    np.testing.assert_allclose(hi, [5 * 1.65, 40 / 12])
    # a point on a shared facet goes to the upper cell; outside points leave [0, cells)
    np.testing.assert_array_equal(ws.cell_of(np.array([[1.65, 0.1], [-0.1, 19.99], [33.0, 0]])),
                                  [[1, 0], [-1, 11], [20, 0]])


def test_office_input_set_in_product_order(office: Problem) -> None:
    u = office.input_values
    assert u.shape == (25, 2)
    np.testing.assert_allclose(u[:2], [[-0.5, -0.3], [-0.5, -0.15]])   # last name fastest
    np.testing.assert_allclose(u[-1], [0.5, 0.3])


def test_problem_is_frozen(office: Problem) -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        office.tau = 1.0  # type: ignore[misc]


def test_regions_and_obstacles_outside_the_map(tmp_path: Path, write_problem) -> None:
    """Regions listed under workspace.regions follow the map's; a box obstacle covers cells."""
    path = write_problem(tmp_path, ("spec:\n  formula", "  regions: {p5: [0, 0], kitchen: [19, 11]}\n"
                                    "  obstacles: [[1, 1], {x: [0, 3.3], y: [15, 20]}]\nspec:\n"
                                    "  formula"))
    ws = load_problem(path).workspace
    assert ws.region_names == ("p1", "p2", "p3", "p4", "p5", "kitchen")
    assert ws.region_cells["kitchen"] == (19, 11)
    assert (1, 1) in ws.obstacles
    # x in [0, 3.3] is columns 0-1, y in [15, 20] is rows 9-11
    assert {(i, j) for i in (0, 1) for j in (9, 10, 11)} <= ws.obstacles
    assert (2, 9) not in ws.obstacles and (0, 8) not in ws.obstacles


@pytest.mark.parametrize("expr", ["v*cos(theta) + d1", "exp(-x) * sin(y) + d1", "sqrt(1 + x**2) + d1",
                                  "tanh(v) - atan(y) + d1", "x**3 / 5 + pi + d1"],
                         ids=["cos", "exp-sin", "sqrt", "tanh-atan", "power-pi"])
def test_smooth_dynamics_accepted(tmp_path: Path, write_problem, expr: str) -> None:
    path = write_problem(tmp_path, ("x: v*cos(theta) + d1", f"x: {expr}"))
    assert dict(load_problem(path).dynamics)["x"] == expr


# ---------------------------------------------------------------------------
# Stage hashes (staleness)
# ---------------------------------------------------------------------------

STAGES = tuple(STAGE_SECTIONS)


@pytest.mark.parametrize(("edits", "fields", "changed"), [
    ((("# The office case study", "# A comment that changed"),), {}, set()),
    ((), {"formula": '"G F p2 & G F p4"'}, {"plan", "route", "sim"}),
    ((), {"beta": "1"}, {"plan", "route", "sim"}),
    ((), {"tau": "3.5"}, {"synth", "sim"}),
    ((("max_iterations: 500", "max_iterations: 50"),), {}, {"synth", "sim"}),
    ((("simulation: {seed: 0,", "simulation: {seed: 1,"),), {}, {"sim"}),
    ((("theta: omega + d3", "theta: 2*omega + d3"),), {}, {"synth", "sim"}),
    ((("spec:\n  formula", "routing: {obstacle_penalty: 2}\nspec:\n  formula"),), {},
     {"plan", "route"}),
    ((("  beta: 10", "  beta: 10.0"),), {}, set()),     # same value, other spelling
], ids=["comment", "formula", "beta", "tau", "max-iterations", "seed", "dynamics", "penalty",
        "same-value"])
def test_stage_hash_tracks_its_sections(tmp_path: Path, office: Problem, write_problem, edits,
                                        fields, changed) -> None:
    other = load_problem(write_problem(tmp_path, *edits, **fields))
    differs = {s for s in STAGES if other.stage_hash(s) != office.stage_hash(s)}
    assert differs == changed
    assert all(len(office.stage_hash(s)) == 64 for s in STAGES)


# ---------------------------------------------------------------------------
# Invalid problem files
# ---------------------------------------------------------------------------

def _check(err: ProblemFileError, bad_problem, path: Path, line: int) -> None:
    assert err.field == bad_problem.field
    assert err.line == line
    assert err.file == str(path)
    message = str(err)
    head = f"{path}:{line}: " + (f"{bad_problem.field}: " if bad_problem.field else "")
    assert message.startswith(head), message
    for fragment in bad_problem.says:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    if not bad_problem.multiline:
        assert "\n" not in message
    assert err.exit_code == 2


def test_bad_problem_parse(tmp_path: Path, bad_problem, line_of) -> None:
    path = bad_problem.write(tmp_path)
    with pytest.raises(ProblemFileError) as info:
        parse_problem(path.read_text(), file=str(path))
    _check(info.value, bad_problem, path, line_of(path, bad_problem.at))


def test_bad_problem_load(tmp_path: Path, bad_problem, line_of) -> None:
    path = bad_problem.write(tmp_path)
    with pytest.raises(ProblemFileError) as info:
        load_problem(path)
    _check(info.value, bad_problem, path, line_of(path, bad_problem.at))
    assert isinstance(info.value, InputError) and isinstance(info.value, ValueError)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.yaml"
    with pytest.raises(ProblemFileError) as info:
        load_problem(path)
    err = info.value
    assert (err.file, err.line, err.field) == (str(path), None, None)
    assert str(err) == f"{path}: no such file"


@pytest.mark.parametrize("kind", ["directory", "not-utf8"])
def test_unreadable_file(tmp_path: Path, kind: str) -> None:
    path = tmp_path / "p.yaml"
    if kind == "directory":
        path.mkdir()
    else:
        path.write_bytes(b"name: caf\xe9\n")
    with pytest.raises(ProblemFileError, match="cannot read") as info:
        load_problem(path)
    assert info.value.file == str(path)


@pytest.mark.parametrize("text", ["", "# only a comment\n", "- a\n- b\n", "just text\n"],
                         ids=["empty", "comment", "list", "scalar"])
def test_top_level_not_a_mapping(text: str) -> None:
    with pytest.raises(ProblemFileError, match="expected a mapping of sections") as info:
        parse_problem(text, file="f.yaml")
    assert info.value.line == 1


def test_message_without_a_file(office_text: str) -> None:
    with pytest.raises(ProblemFileError) as info:
        parse_problem(office_text.replace("tau: 4 ", "tau: 0 "))
    assert str(info.value) == "line 20: tau: the sampling period must be > 0, got 0"
    assert info.value.file is None


def test_formula_syntax_error_shows_the_column(tmp_path: Path, write_problem) -> None:
    formula = "G F p2 & & F p4"
    path = write_problem(tmp_path, formula=f'"{formula}"')
    with pytest.raises(ProblemFileError) as info:
        load_problem(path)
    first, shown, caret = str(info.value).splitlines()
    assert first.startswith(f"{path}:38: spec.formula: formula syntax error at column 10: ")
    assert shown == f"  {formula}"
    assert caret.strip() == "^" and caret.index("^") == shown.index(formula) + 9
    cause = info.value.__cause__
    assert isinstance(cause, FormulaSyntaxError)
    assert (cause.formula, cause.column) == (formula, 9)


def test_unknown_symbol_names_the_declared_ones(tmp_path: Path, write_problem) -> None:
    path = write_problem(tmp_path, ("y: v*sin(theta) + d2", "y: v*sin(theta) + wind"))
    with pytest.raises(ProblemFileError) as info:
        load_problem(path)
    msg = str(info.value)
    assert info.value.field == "dynamics.y" and info.value.line == 18
    assert "unknown symbol 'wind'" in msg
    for name in ("d1", "omega", "theta", "v"):
        assert f"'{name}'" in msg


def test_error_classes() -> None:
    err = ProblemFileError("bad", file="a.yaml", line=3, field="spec.start")
    assert str(err) == "a.yaml:3: spec.start: bad"
    assert (err.reason, err.exit_code) == ("bad", 2)
    assert str(ProblemFileError("bad", file="a.yaml")) == "a.yaml: bad"
    assert str(ProblemFileError("bad", line=2)) == "line 2: bad"
    fse = FormulaSyntaxError("expected ')'", "F (a", 4)
    assert str(fse).splitlines() == ["formula syntax error at column 5: expected ')'", "  F (a",
                                     "      ^"]


# ---------------------------------------------------------------------------
# One source of truth: the dataclasses, the reader and the docs table
# ---------------------------------------------------------------------------

DOCS = Path(__file__).resolve().parents[2] / "docs" / "problem-format.md"


def _docs_table() -> dict[str, str]:
    """``docs/problem-format.md``'s table: field -> its default column."""
    rows = {}
    for line in DOCS.read_text(encoding="utf-8").splitlines():
        cols = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cols) == 4 and cols[0].startswith("`") and cols[0] != "`field`":
            rows[cols[0].strip("`")] = cols[2]
    return rows


def _rendered(default: object) -> set[str]:
    """How the docs may write a default."""
    if default is dataclasses.MISSING:
        return {"required"}
    if isinstance(default, bool):
        return {str(default).lower()}
    if isinstance(default, str):
        return {f"`{default}`"}
    if isinstance(default, int | float):
        return {str(int(default)) if float(default).is_integer() else str(default)}
    if default == ():
        return {"`[]`", "`{}`", "1 each"}
    if default is None:
        return {"engine default"}
    raise AssertionError(default)


def test_docs_table_matches_the_dataclasses() -> None:
    from hierlt.problem.model import OPTION_SECTIONS, file_key

    table = _docs_table()
    documented = set()
    for section, cls in OPTION_SECTIONS.items():
        for f in dataclasses.fields(cls):
            key = f"{section}.{file_key(f).split('.')[0]}"
            assert key in table, f"{key} is not in the docs table"
            assert table[key] in _rendered(f.default), (key, table[key], f.default)
            documented.add(key)
    in_docs = {k for k in table if k.split(".")[0] in OPTION_SECTIONS}
    assert in_docs == documented, in_docs ^ documented


MINIMAL = ("name: mini\nstate:\n  x: {range: [0, 10]}\n  y: {range: [0, 10]}\n"
           "input: {u: [0, 1]}\ndynamics: {x: u, y: u}\ntau: 1\n"
           "workspace: {dims: [x, y], cells: [4, 4], regions: {a: [0, 0], b: [3, 0]}}\n")


@pytest.mark.parametrize("section, key, value", [
    ("synthesis", "max_depth", 9), ("synthesis", "routes_per_pair", 1),
    ("synthesis", "split", "longest"), ("synthesis", "max_iterations", 7),
    ("synthesis", "max_symbols", 1000), ("synthesis", "intersample", True),
    ("simulation", "runs", 5), ("simulation", "seed", 3), ("spec", "beta", 2.5),
    ("spec", "backend", "builtin"), ("routing", "obstacle_penalty", 1.5),
    ("synthesis", "substeps", 4), ("synthesis", "lookahead", 3),
    ("simulation", "adversarial", True),
])
def test_option_read_from_its_field(section: str, key: str, value: object) -> None:
    """A value is read; a missing key takes the dataclass default (no second copy)."""
    from hierlt.problem.model import OPTION_SECTIONS

    spec = "spec: {formula: 'F b', start: a}\n"
    shown = str(value).lower() if isinstance(value, bool) else value
    if section == "spec":
        given = parse_problem(MINIMAL + f"spec: {{formula: 'F b', start: a, {key}: {shown}}}\n")
    else:
        given = parse_problem(MINIMAL + spec + f"{section}: {{{key}: {shown}}}\n")
    assert getattr(getattr(given, section), key) == value
    default = next(f.default for f in dataclasses.fields(OPTION_SECTIONS[section])
                   if f.name == key)
    assert getattr(getattr(parse_problem(MINIMAL + spec), section), key) == default


@pytest.mark.parametrize("value", ["0", "17", "true", "'2'", "2.5", "1" + "0" * 400])
def test_lookahead_out_of_range_is_refused(value: str) -> None:
    text = MINIMAL + "spec: {formula: 'F b', start: a}\n" + f"synthesis: {{lookahead: {value}}}\n"
    with pytest.raises(ProblemFileError) as info:
        parse_problem(text, file="p.yaml")
    assert info.value.field == "synthesis.lookahead" and "\n" not in str(info.value)


def test_adversarial_must_be_a_boolean() -> None:
    text = MINIMAL + "spec: {formula: 'F b', start: a}\n" + "simulation: {adversarial: 3}\n"
    with pytest.raises(ProblemFileError) as info:
        parse_problem(text, file="p.yaml")
    assert info.value.field == "simulation.adversarial" and "\n" not in str(info.value)


def test_old_route_alternatives_names_the_new_field(office_text: str) -> None:
    text = office_text.replace("  max_iterations: 500", "  route_alternatives: 2")
    with pytest.raises(ProblemFileError) as info:
        parse_problem(text, file="p.yaml")
    assert info.value.field == "synthesis.route_alternatives"
    assert "renamed 'routes_per_pair'" in str(info.value) and "\n" not in str(info.value)


def test_vector_field_is_built_once_and_pickles(office: Problem) -> None:
    import pickle

    from hierlt.dynamics import Dynamics

    assert isinstance(office.vector_field, Dynamics)
    assert office.vector_field is office.vector_field
    again = pickle.loads(pickle.dumps(office))
    assert again == office and again.vector_field is office.vector_field


# ---------------------------------------------------------------------------
# Numbers as users write them (YAML 1.2), and obstacle boxes
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("old, new, get, expected", [
    ("tau: 4", "tau: 4e0", lambda p: p.tau, 4.0),
    ("x: {range: [0, 33]}", "x: {range: [.0, 3.3E+1]}", lambda p: p.state[0].hi, 33.0),
    ("v: [-0.5, -0.25, 0, 0.25, 0.5]", "v: [-5e-1, -2.5e-1, 0, .25, 5E-1]",
     lambda p: p.inputs[0][1], (-0.5, -0.25, 0.0, 0.25, 0.5)),
    ("d1: [-0.05, 0.05]", "d1: [-5e-2, 5e-2]", lambda p: p.disturbance[0][1:], (-0.05, 0.05)),
    ("beta: 10", "beta: 1e1", lambda p: p.spec.beta, 10.0),
    ("reorient: {input: {v: 0}", "reorient: {input: {v: 1e-6}",
     lambda p: p.synthesis.reorient_input, (("v", 1e-6),)),
    ("spec:\n  formula", "routing: {obstacle_penalty: 2e3}\nspec:\n  formula",
     lambda p: p.routing.obstacle_penalty, 2000.0),
    ("spec:\n  formula", "  obstacles: [{x: [-2e3, 1.65E0], y: [.0, 1e-1]}]\nspec:\n  formula",
     lambda p: (0, 0) in p.workspace.obstacles and (1, 0) not in p.workspace.obstacles, True),
    ("theta: omega + d3", "theta: 1e-3", lambda p: dict(p.dynamics)["theta"], "0.001"),
], ids=["tau", "range", "input", "disturbance", "beta", "reorient", "penalty", "box", "dynamics"])
def test_yaml12_numbers(office_text: str, old: str, new: str, get, expected) -> None:
    assert get(parse_problem(office_text.replace(old, new, 1))) == expected


def test_yaml12_numbers_stay_strings_where_quoted() -> None:
    from hierlt.problem.loader import read_yaml

    data, _ = read_yaml("a: [1e-6, 1E+3, .5, -2e3, '1e-6', 1.5, 7, .inf, 1_000]\n", None)
    assert data["a"][:5] == [1e-6, 1000.0, 0.5, -2000.0, "1e-6"]
    assert data["a"][5:7] == [1.5, 7] and type(data["a"][6]) is int
    assert data["a"][7] == float("inf") and data["a"][8] == 1000


#: The 15 wall boxes of the SCOTS vehicle example (x0, x1, y0, y1), in metres.
PEER_MAZE = [("1", "1.2", "0", "9"), ("2.2", "2.4", "0", "5"), ("2.2", "2.4", "6", "10"),
             ("3.4", "3.6", "0", "9"), ("4.6", "4.8", "1", "10"), ("5.8", "6", "0", "6"),
             ("5.8", "6", "7", "10"), ("7", "7.2", "1", "10"), ("8.2", "8.4", "0", "8.5"),
             ("8.4", "9.3", "8.3", "8.5"), ("9.3", "10", "7.1", "7.3"),
             ("8.4", "9.3", "5.6", "5.8"), ("9.3", "10", "4.2", "4.4"),
             ("8.4", "9.3", "2.8", "3"), ("9.3", "10", "1.4", "1.6")]


def _exact_cells(h: str, n: int) -> set[tuple[int, int]]:
    """The cells each box overlaps with positive area, in exact decimal arithmetic."""
    from fractions import Fraction as F

    out = set()
    for box in PEER_MAZE:
        a, b, c, d = map(F, box)
        cols = [i for i in range(n) if min(b, (i + 1) * F(h)) > max(a, i * F(h))]
        rows = [j for j in range(n) if min(d, (j + 1) * F(h)) > max(c, j * F(h))]
        out |= {(i, j) for i in cols for j in rows}
    return out


@pytest.mark.parametrize("h, n, count", [("0.2", 50, 349), ("0.1", 100, 1346)])
def test_peer_maze_obstacles(h: str, n: int, count: int) -> None:
    boxes = ", ".join(f"{{x: [{a}, {b}], y: [{c}, {d}]}}" for a, b, c, d in PEER_MAZE)
    text = (f"name: maze\nstate:\n  x: {{range: [0, 10]}}\n  y: {{range: [0, 10]}}\n"
            f"input: {{u: [0, 1]}}\ndynamics: {{x: u, y: u}}\ntau: 1\n"
            f"workspace:\n  dims: [x, y]\n  cells: [{n}, {n}]\n  obstacles: [{boxes}]\n"
            f"  regions: {{a: [0, 0], b: [{n - 1}, 0]}}\nspec: {{formula: 'F b', start: a}}\n")
    ws = parse_problem(text).workspace
    assert ws.obstacle_count == count
    assert ws.obstacles == _exact_cells(h, n)


def test_box_tolerance_is_relative_to_the_cell() -> None:
    from hierlt.problem.cells import box_spans

    # 4.6 / 0.2 = 22.999999999999996: column 22 is not touched; a tiny real overlap is not enough
    assert box_spans([(4.6, 4.8)], [0.0], [10.0], [50]) == [range(23, 24)]
    assert box_spans([(4.6 - 1e-9, 4.8)], [0.0], [10.0], [50]) == [range(23, 24)]
    assert box_spans([(4.6 - 1e-3, 4.8)], [0.0], [10.0], [50]) == [range(22, 24)]
    assert box_spans([(3.0, 3.0)], [0.0], [10.0], [50]) == [range(15, 15)]      # no volume
    assert box_spans([(-1.7e308, 1.7e308)], [0.0], [10.0], [50]) == [range(0, 50)]
    assert box_spans([(20.0, 30.0)], [0.0], [10.0], [50]) == [range(49, 49)]    # outside


# ---------------------------------------------------------------------------
# Limits
# ---------------------------------------------------------------------------

def test_parse_size_and_default(monkeypatch) -> None:
    from hierlt.limits import default_max_memory, parse_size

    assert parse_size("8G") == 8 * 2**30 and parse_size("512M") == 2**29
    assert parse_size("1.5GiB") == 3 * 2**29 and parse_size("1000") == 1000
    for bad in ("", "8X", "-1G", "nan", "inf", "0"):
        with pytest.raises(InputError):
            parse_size(bad)
    monkeypatch.setenv("HIERLTL_MAX_MEMORY", "3G")
    assert default_max_memory() == 3 * 2**30
    monkeypatch.delenv("HIERLTL_MAX_MEMORY")
    assert 2**28 < default_max_memory()
