"""Hostile problem files: each ends with one line naming the file, line and field (exit 2),
or the memory estimate (exit 1), quickly, under a memory cap (see conftest.py) and a timeout.

Every file is generated here from the office problem; none is checked in.
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(60)

BIG = "9" * 401


def _expect(outcome, *, exit: int, says: tuple[str, ...], line: int | None = None,
            seconds: float = 10) -> None:
    assert outcome.exit == exit, outcome
    assert "\n" not in outcome.message, outcome.message
    for text in says:
        assert text in outcome.message, outcome.message
    if line is not None:
        assert f"problem.yaml:{line}:" in outcome.message, outcome.message
    assert outcome.seconds < seconds, outcome


# -- YAML structure -------------------------------------------------------------------------

@pytest.mark.parametrize("depth", [2000, 5000])
@pytest.mark.parametrize("style", ["flow", "block"])
def test_deep_nesting(tmp_path: Path, load_capped, depth: int, style: str) -> None:
    if style == "flow":
        deep = "[" * depth + "]" * depth
    else:
        deep = "\n".join(" " * k + "- " for k in range(0, 2 * depth, 2))
    path = tmp_path / "problem.yaml"
    path.write_text(f"name: deep\nstate:\n{deep}\n" if style == "block" else f"name: deep\nstate: {deep}\n")
    _expect(load_capped(path), exit=2, says=("nest",), seconds=2)


def test_depth_limit(tmp_path: Path, load_capped) -> None:
    path = tmp_path / "problem.yaml"
    path.write_text("name: deep\nstate:\n  x: " + "[" * 65 + "]" * 65 + "\n")
    _expect(load_capped(path), exit=2, says=("nested more than 64 levels deep",), line=3)


def _laughs(levels: int) -> str:
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for k in range(1, levels + 1):
        refs = ", ".join([f"*a{k - 1}"] * 9)
        lines.append(f"a{k}: &a{k} [{refs}]")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("levels", [7, 9])
def test_billion_laughs(tmp_path: Path, load_capped, levels: int) -> None:
    path = tmp_path / "problem.yaml"
    path.write_text(_laughs(levels) + "name: lol\n")
    assert path.stat().st_size < 2000
    _expect(load_capped(path), exit=2, says=("expands to more than", "alias bomb"), seconds=2)


def test_many_aliases(tmp_path: Path, load_capped) -> None:
    path = tmp_path / "problem.yaml"
    path.write_text("a: &a 1\nb: [" + ", ".join(["*a"] * 1001) + "]\n")
    _expect(load_capped(path), exit=2, says=("more than 1000 aliases",), line=2)


# -- numbers --------------------------------------------------------------------------------

@pytest.mark.parametrize("field, old, new", [
    ("tau", "tau: 4", f"tau: {BIG}"),
    ("tau", "tau: 4", f"tau: {'9' * 350}"),      # converts to int, but not to a float
    ("state.x.range[1]", "x: {range: [0, 33]}", f"x: {{range: [0, {BIG}]}}"),
    ("input.v[0]", "v: [-0.5,", f"v: [{BIG},"),
    ("disturbance.d1[0]", "d1: [-0.05,", f"d1: [-{BIG},"),
    ("state.x.range[0]", "x: {range: [0, 33]}", "x: {range: [-1.7e308, 1.7e308]}"),
    ("spec.beta", "beta: 10", "beta: 1e308"),
    ("synthesis.max_iterations", "max_iterations: 500", f"max_iterations: {BIG}"),
    ("synthesis.max_symbols", "max_iterations: 500", f"max_symbols: {'9' * 350}"),
    ("simulation.seed", "seed: 0", f"seed: {2**64}"),
])
def test_huge_numbers(tmp_path: Path, load_capped, field: str, old: str, new: str,
                      write_problem, line_of) -> None:
    path = write_problem(tmp_path, (old, new))
    _expect(load_capped(path), exit=2, says=(field,), line=line_of(path, new[:12]))


@pytest.mark.parametrize("digits", [401, 5000])
def test_integer_literal_too_long(tmp_path: Path, load_capped, write_problem, line_of,
                                  digits: int) -> None:
    path = write_problem(tmp_path, ("  d2: [-0.05,", f"  d2: [-{'9' * digits},"))
    _expect(load_capped(path), exit=2, line=line_of(path, "d2: [-9"),
            says=("disturbance.d2[0]", f"expected a finite number, got an integer of {digits} "
                                       f"digits"))


def test_huge_obstacle_box_is_clipped(tmp_path: Path, load_capped, write_problem) -> None:
    path = write_problem(tmp_path, ("spec:\n  formula", "  obstacles: [{x: [-1.7e308, 1.7e308], "
                                    "y: [0, 1]}]\nspec:\n  formula"))
    out = load_capped(path)
    _expect(out, exit=0, says=())
    assert out.obstacles == 44 + 19  # row y = 0 is all obstacles (1 was a wall already)


@pytest.mark.parametrize("expr, says", [
    ("1e400*x", "is larger than 1e+300"),
    (f"{BIG}*x", "is larger than 1e+300"),
    ("9**9**9", "constant too large"),
    ("x + 9^9^9", "constant too large"),
    ("v*cos(theta) * (2**10)**(10**10)", "constant too large"),
    ("(" * 300 + "x" + ")" * 300, "cannot parse"),
    ("+".join(["x"] * 6000), "characters"),
])
def test_hostile_expressions(tmp_path: Path, load_capped, expr: str, says: str, write_problem,
                             line_of) -> None:
    path = write_problem(tmp_path, ("x: v*cos(theta) + d1", f"x: {expr}"))
    _expect(load_capped(path), exit=2, says=("dynamics.x", says),
            line=line_of(path, "  x: " + expr[:20]))


# -- sizes: refused before anything is allocated --------------------------------------------

@pytest.mark.parametrize("cells", [[100000, 100000], [10**9, 1], [2**63, 1]])
def test_huge_grid(tmp_path: Path, load_capped, cells: list, write_problem) -> None:
    path = write_problem(tmp_path, ("  map: |", "  mapx: |"), cells=cells)
    text = path.read_text()
    start = text.index("  mapx: |")
    end = text.index("spec:")
    path.write_text(text[:start] + "  regions: {p1: [0, 0], p2: [1, 0]}\n" + text[end:])
    out = load_capped(path, max_memory=2**30)
    _expect(out, exit=1, says=("grid needs about", "--max-memory / HIERLTL_MAX_MEMORY"))
    assert out.budget == "max_memory"


def test_huge_obstacle_box(tmp_path: Path, load_capped, write_problem) -> None:
    path = write_problem(tmp_path, ("spec:\n  formula", "  obstacles: [{x: [0, 33]}]\n"
                                    "spec:\n  formula"), cells=[20, 12])
    _expect(load_capped(path, max_memory=40_000), exit=1, says=("240 obstacle cells",))


def test_huge_initial_split(tmp_path: Path, load_capped, write_problem) -> None:
    path = write_problem(tmp_path, initial_split="{theta: 1000000000}")
    _expect(load_capped(path), exit=1, says=("one step of 1000000000 symbols",))


def test_36m_inputs(tmp_path: Path, load_capped, write_problem) -> None:
    def values(n: int) -> str:
        return "[" + ", ".join(str(k) for k in range(n)) + "]"

    path = write_problem(tmp_path, ("input:\n", f"input:\n  a: {values(120)}\n"
                                               f"  b: {values(120)}\n  c: {values(100)}\n"))
    out = load_capped(path, max_memory=8 * 2**30)
    _expect(out, exit=1, says=("36000000 inputs", "GiB"))


def test_env_sets_the_budget(tmp_path: Path, load_capped, monkeypatch, write_problem) -> None:
    monkeypatch.setenv("HIERLTL_MAX_MEMORY", "1k")
    path = write_problem(tmp_path)
    _expect(load_capped(path), exit=1, says=("over the memory budget of 1.0 KiB",))


# -- names ----------------------------------------------------------------------------------

def test_fullwidth_name(tmp_path: Path, load_capped, write_problem, line_of) -> None:
    path = write_problem(tmp_path, ("  v: [", "  \uff58: [0, 1]\n  v: ["))
    _expect(load_capped(path), exit=2, says=("input.\uff58", "NFKC", "'x'"),
            line=line_of(path, "\uff58"))


@pytest.mark.parametrize("name", ["..", ".", ".hidden", "a/b", "a\\\\b", "\"\"", "\"a b\""])
def test_unsafe_problem_name(tmp_path: Path, load_capped, name: str, write_problem, line_of) -> None:
    path = write_problem(tmp_path, ("name: office", f"name: {name}"))
    _expect(load_capped(path), exit=2, says=("name: expected a name usable as a folder",),
            line=line_of(path, "name: "))
