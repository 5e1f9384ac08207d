"""The certificate on hand-made partitions: each guard has a case that only it catches.

On the line x' = u + d (the problem of tests/unit/test_refinement.py) the
reach box of a symbol [a, b] under u is [a + u - 0.05, b + u + 0.05], so the
controller of a step k is known by hand: the quarters of [k, k+1] with the
inputs 1.5, 1.0, 1.0, 0.5 (indices 2, 1, 1, 0). Each test below breaks that
controller in one way that every other check of :func:`certify` accepts,
so replacing the guard it targets by ``True`` fails the test.
"""

from __future__ import annotations

import dataclasses

import helpers
import numpy as np
import pytest

from hierlt.problem import load_problem, parse_problem
from hierlt.synth import StepController, certificate, certify
from hierlt.synth.certificate import _all_well_formed, _malformed, _overlap
from hierlt.synth.steps import route_steps

LINE = helpers.line_text()

#: The same line with a second, periodic, non-workspace dimension y in [0, 1], which stays put during a
#: step (w = 0) and is turned by w = +-1, which does not move x (no drift under the d = 0 opt-in).
PLANE = LINE.replace("input: {u: [0.5, 1.0, 1.5]}", "input: {u: [0.5, 1.0, 1.5], w: [-1, 0, 1]}") \
    .replace("state: {x: {range: [0, 4]}}",
                       "state: {x: {range: [0, 4]}, y: {range: [0, 1], periodic: true}}") \
    .replace("dynamics: {x: u + d}", "dynamics: {x: u*(1 - w**2) + d, y: w}") \
    .replace("synthesis: {valid_set: full}",
             "synthesis: {valid_set: projection, initial_split: {y: 2},\n"
             "            reorient: {disturbance: {d: 0}}}")

ROUTE = np.array([[0], [1], [2]])


@pytest.fixture(scope="module")
def line():
    return parse_problem(LINE, file="line.yaml")


@pytest.fixture(scope="module")
def plane():
    return parse_problem(PLANE, file="plane.yaml")


def quarters(k: int, control=(2, 1, 1, 0), index=(0, 1, 2, 3)) -> StepController:
    """Step k: the quarters ``index`` of [k, k+1] (level 2) with their inputs (-1: invalid)."""
    index = np.array(index, dtype=np.int64)
    control = np.array(control, dtype=np.int64)
    lower = k + index[:, None] * 0.25
    return StepController((k,), lower, lower + 0.25, np.full((len(index), 1), 2),
                          index[:, None], np.full(len(index), 2), control >= 0, control)


def change(step: StepController, **fields) -> StepController:
    return dataclasses.replace(step, **fields)


def test_the_hand_made_controller_is_certified(line) -> None:
    cert = certify(line, ROUTE, [quarters(0), quarters(1)])
    assert cert.ok and cert.checked == 8, cert.message


def test_next_step_coverage(line) -> None:
    """[1.25, 1.5] of step 1 is invalid; step 0's [0, .25] under 1.5 reaches [1.45, 1.8],
    inside cell 1 but over that hole of the valid set. Only the coverage test sees it."""
    cert = certify(line, ROUTE, [quarters(0), quarters(1, control=(1, -1, 1, 0))])
    assert not cert.ok and cert.failure == (0, 0), cert.message
    assert "leaves the valid set of the next cell" in cert.message


def test_reach_box_inside_the_next_cell(line) -> None:
    """[1, 1.25] under 0.5 lands at [1.45, 1.8]: outside cell 2."""
    cert = certify(line, ROUTE, [quarters(0), quarters(1, control=(0, 1, 1, 0))])
    assert not cert.ok and cert.failure == (1, 0), cert.message


def test_the_first_cell_is_covered(line) -> None:
    """An invalid symbol in step 0: nothing moves into it, only the start check sees it."""
    cert = certify(line, ROUTE, [quarters(0, control=(-1, 1, 1, 0)), quarters(1)])
    assert not cert.ok and "does not cover the first cell" in cert.message


def test_the_first_cell_is_covered_in_projection_mode(plane) -> None:
    """x in [0, .25] has no valid symbol over it, for either half of y."""
    def step(k: int, valid: tuple[bool, ...]) -> StepController:
        index = np.array([(i, j) for i in range(4) for j in range(2)], dtype=np.int64)
        lower = np.column_stack([k + index[:, 0] * 0.25, index[:, 1] * 0.5])
        control = np.where(valid, 3 * np.repeat([2, 1, 1, 0], 2) + 1, -1)  # (u, w = 0)
        return StepController((k,), lower, lower + [0.25, 0.5], np.tile([2, 0], (8, 1)), index,
                              np.full(8, 2), np.array(valid), control)

    full = (True,) * 8
    assert certify(plane, ROUTE, [step(0, full), step(1, full)]).ok
    cert = certify(plane, ROUTE, [step(0, (False, False) + full[2:]), step(1, full)])
    assert not cert.ok and "does not cover the first cell" in cert.message
    # one half of y over every position is enough: a re-orientation reaches it
    assert certify(plane, ROUTE, [step(0, (True, False) * 4), step(1, full)]).ok


def test_a_hole_with_the_volume_kept(line) -> None:
    """Step 0 with [0, .25] twice and no [.25, .5]: the volume is right, the cell is not
    covered, and no reach box can notice (step 0 is the start)."""
    cert = certify(line, ROUTE, [quarters(0, control=(2, 2, 1, 0), index=(0, 0, 2, 3)),
                                 quarters(1)])
    assert not cert.ok and "overlap" in cert.message and cert.failure == (0, 1), cert.message


def test_overlap_across_levels() -> None:
    """[0, .5] (level 1) and [.25, .5] (level 2) overlap; [.5, .75] would not."""
    level = np.array([[1], [2], [2]])
    assert _overlap(level, np.array([[0], [1], [3]])) == 1
    assert _overlap(level, np.array([[0], [2], [3]])) is None
    # 2D, "longest" splits: (1, 0) then (1, 1) levels, a chain
    level = np.array([[1, 0], [1, 1], [1, 1]])
    assert _overlap(level, np.array([[1, 0], [0, 0], [0, 1]])) is None
    assert _overlap(level, np.array([[0, 0], [0, 0], [0, 1]])) == 1
    # levels that are not a chain are not a partition made by splits
    assert _overlap(np.array([[1, 0], [0, 1]]), np.array([[0, 0], [0, 0]])) == -1


def test_a_box_that_is_not_its_grid_box(line) -> None:
    """Symbol 0 keeps index 0 but stores the box [.25, .5]: the volume is kept, its input
    1.0 is fine for that box, and [0, .25] is left without a controller."""
    s = quarters(0, control=(1, 1, 1, 0))
    lower, upper = s.lower.copy(), s.upper.copy()
    lower[0], upper[0] = 0.25, 0.5
    cert = certify(line, ROUTE, [change(s, lower=lower, upper=upper), quarters(1)])
    assert not cert.ok and "not the grid box" in cert.message and cert.failure == (0, 0)


def test_a_grid_index_outside_the_cell(line) -> None:
    """Index 4 of 4 at level 2 is [1, 1.25], in cell 1, with a controller that works there."""
    s = quarters(0, control=(0, 1, 1, 0), index=(4, 1, 2, 3))
    cert = certify(line, ROUTE, [s, quarters(1)])
    assert not cert.ok and "outside its cell" in cert.message, cert.message


def test_a_negative_level(line) -> None:
    s = quarters(0)
    level = s.level.copy()
    level[0] = -1
    cert = certify(line, ROUTE, [change(s, level=level), quarters(1)])
    assert not cert.ok and "level out of range" in cert.message, cert.message


def test_the_cell_of_a_step(line) -> None:
    cert = certify(line, ROUTE, [quarters(0), change(quarters(1), cell=(3,))])
    assert not cert.ok and "stored for cell [3]" in cert.message


def test_the_number_of_steps(line) -> None:
    """Two good steps of a three-step route: the last transition is missing."""
    cert = certify(line, np.array([[0], [1], [2], [3]]), [quarters(0), quarters(1)])
    assert not cert.ok and "2 steps stored for a route of 3" in cert.message


@pytest.mark.parametrize("control", [9999, 3, -1, -2])
def test_a_control_outside_u_a(line, control: int) -> None:
    """-1 on a valid symbol would silently mean the last input (1.5, the right one here)."""
    s = quarters(0)
    c = s.control.copy()
    c[0] = control
    cert = certify(line, ROUTE, [change(s, control=c), quarters(1)])
    assert not cert.ok and "control index outside U_a" in cert.message
    assert cert.failure == (0, 0)


@pytest.mark.parametrize("field", ["lower", "level", "valid", "control", "depth"])
def test_arrays_of_the_wrong_shape(line, field: str) -> None:
    s = quarters(1)
    value = getattr(s, field)
    cert = certify(line, ROUTE, [quarters(0), change(s, **{field: value[:-1]})])
    assert not cert.ok and " has shape " in cert.message, cert.message


def test_a_step_without_symbols(line) -> None:
    empty = quarters(1, control=(), index=())
    cert = certify(line, ROUTE, [quarters(0), change(empty, level=np.zeros((0, 1), np.int64),
                                                     index=np.zeros((0, 1), np.int64),
                                                     lower=np.zeros((0, 1)),
                                                     upper=np.zeros((0, 1)))])
    assert not cert.ok and "has no symbol" in cert.message


def test_a_missing_symbol(line) -> None:
    """Step 0 without [.25, .5]: no overlap, every stored symbol fine, a hole in the start."""
    cert = certify(line, ROUTE, [quarters(0, control=(2, 1, 0), index=(0, 2, 3)), quarters(1)])
    assert not cert.ok and "(volume)" in cert.message, cert.message


@pytest.mark.parametrize("high", [3, 1000, 2**40])
def test_unique_rows_equal_numpys(high):
    """The packed-key row deduplication of the certificate and the coverage, against
    ``np.unique(axis=0)`` (the last case does not fit one key and falls back to it)."""
    from hierlt.synth.coverage import unique_rows

    rng = np.random.default_rng(high % 97)
    a = rng.integers(0, high, (500, 3), dtype=np.int64)
    a = np.concatenate([a, a[::7]])  # repeated rows
    rows, inverse = unique_rows(a)
    want_rows, want_inverse = np.unique(a, axis=0, return_inverse=True)
    np.testing.assert_array_equal(rows, want_rows)
    np.testing.assert_array_equal(inverse, want_inverse.reshape(-1))
    empty, _ = unique_rows(np.zeros((0, 3), dtype=np.int64))
    assert empty.shape == (0, 3)


def _per_step_ok(problem, route, steps) -> bool:
    plan = route_steps(problem.workspace, route, problem.synthesis.lookahead)
    return all(_malformed(problem, k, s, plan.cells[k], len(problem.input_values)) is None
               for k, s in enumerate(steps))


def _stacked_ok(problem, route, steps) -> bool:
    plan = route_steps(problem.workspace, route, problem.synthesis.lookahead)
    return _all_well_formed(problem, plan.cells, steps, len(problem.input_values))


def _tamper(rng: np.random.Generator, step: StepController) -> StepController:
    """One random change to one symbol of a step: its level, index, box, control, cell,
    a symbol dropped or doubled (many of these leave the step well formed)."""
    i = int(rng.integers(step.size))
    what = rng.integers(7)
    arrays = {f: getattr(step, f).copy() for f in ("lower", "upper", "level", "index",
                                                   "depth", "valid", "control")}
    if what == 0:
        arrays["level"][i] += rng.integers(-1, 2, arrays["level"].shape[1])
    elif what == 1:
        arrays["index"][i] += rng.integers(-1, 2, arrays["index"].shape[1])
    elif what == 2:
        d = rng.integers(arrays["lower"].shape[1])
        arrays["lower" if rng.random() < 0.5 else "upper"][i, d] += rng.choice([0.0, 0.25, -1e-16])
    elif what == 3:
        arrays["control"][i] = rng.choice([-1, 0, 2, 3])
    elif what == 4:
        return change(step, cell=(step.cell[0] + int(rng.integers(-1, 2)),))
    else:
        keep = np.delete(np.arange(step.size), i) if what == 5 else \
            np.append(np.arange(step.size), i)
        arrays = {f: a[keep] for f, a in arrays.items()}
    return change(step, **arrays)


def _split(step: StepController, i: int) -> StepController:
    """Step with symbol i split in two halves (a finer level, as a refinement makes)."""
    lo, hi = step.lower[i], step.upper[i]
    mid = (lo + hi) / 2
    level, index = step.level[i] + 1, step.index[i] * 2
    keep = np.delete(np.arange(step.size), i)
    cat = lambda f, *rows: np.concatenate([getattr(step, f)[keep], np.array(rows)])  # noqa: E731
    return change(step, lower=cat("lower", lo, mid), upper=cat("upper", mid, hi),
                  level=cat("level", level, level), index=cat("index", index, index + 1),
                  depth=cat("depth", step.depth[i] + 1, step.depth[i] + 1),
                  valid=cat("valid", step.valid[i], step.valid[i]),
                  control=cat("control", step.control[i], step.control[i]))


@pytest.mark.parametrize("rows", [None, 1, 6])
@pytest.mark.parametrize("seed", range(4))
def test_the_stacked_checks_agree_with_the_per_step_ones(line, seed: int, rows, monkeypatch
                                                          ) -> None:
    """certify checks many steps at once (_all_well_formed) and only words a failure step
    by step (_malformed): on 3-step routes of quarters refined at random, each tampered
    once at random, the two agree (on the line the levels always form a chain, so the
    stacked form always applies), whether all steps are stacked at once (None), one by
    one (1) or about two at a time (6 rows)."""
    if rows is not None:
        monkeypatch.setattr(certificate, "_STACK_ROWS", rows)
    rng = np.random.default_rng(seed)
    route = np.array([[0], [1], [2], [3]])
    agree = {True: 0, False: 0}
    for _ in range(60):
        steps = [quarters(k) for k in range(3)]
        for _ in range(int(rng.integers(4))):
            k = int(rng.integers(3))
            steps[k] = _split(steps[k], int(rng.integers(steps[k].size)))
        if rng.random() < 0.8:
            k = int(rng.integers(3))
            steps[k] = _tamper(rng, steps[k])
        want = _per_step_ok(line, route, steps)
        assert _stacked_ok(line, route, steps) == want
        agree[want] += 1
    assert min(agree.values()) >= 5, agree     # both answers were tested


def test_the_stacked_checks_pass_a_real_controller(toy2d_made, toy2d_path) -> None:
    """On the toy problem's synthesized controllers, the fast path is the one taken."""
    from hierlt import artifacts

    problem = load_problem(toy2d_path)
    res = artifacts.load(toy2d_made / "synth.h5", "synth")
    for r in res.routes.values():
        assert _stacked_ok(problem, r.route, r.steps)
        assert _per_step_ok(problem, r.route, r.steps)


def test_levels_that_are_a_chain_only_per_step(plane) -> None:
    """Step 0 split along x only and step 1 along y only: each alone is a chain of level
    vectors, the two together are not. The stacked form does not apply; certify falls
    back to the per-step checks, which pass."""
    def step(k: int, level: tuple[int, int]) -> StepController:
        pieces = (1 << level[0], 2 << level[1])            # y starts split in 2
        index = np.array([(i, j) for i in range(pieces[0]) for j in range(pieces[1])])
        lower = np.column_stack([k + index[:, 0] / pieces[0], index[:, 1] / pieces[1]])
        upper = np.column_stack([k + (index[:, 0] + 1) / pieces[0], (index[:, 1] + 1) / pieces[1]])
        upper[index[:, 0] == pieces[0] - 1, 0] = k + 1.0
        upper[index[:, 1] == pieces[1] - 1, 1] = 1.0
        n = len(index)
        return StepController((k,), lower, upper, np.tile(level, (n, 1)), index,
                              np.full(n, sum(level)), np.ones(n, bool), np.full(n, 1))

    steps = [step(0, (1, 0)), step(1, (0, 1))]
    assert _per_step_ok(plane, ROUTE, steps)
    assert not _stacked_ok(plane, ROUTE, steps)
    cert = certify(plane, ROUTE, steps)
    assert "tile" not in cert.message and "partition" not in cert.message, cert.message


def test_a_hole_that_int64_volumes_would_hide(plane) -> None:
    """A staircase of 72 symbols down to levels (35, 35) of the plane's step 0, without
    its largest piece at level sum 1: half the step is a hole. In int64, every piece of
    level sum 6 or less counts 0 (1 << 64 and more), and the others add up to 2**64 = 0,
    the count the tiling should have (2 << 70 = 0): the stacked check must not count the
    volume in int64 there, and the per-step one finds the hole with Python's integers."""
    box = (np.array([0.0, 0.0]), np.array([1.0, 1.0]))
    init = np.array([1, 2])
    symbols = [((0, 0), (0, 1))]                       # the upper half of y
    level, index = np.array([0, 0]), np.array([0, 0])
    for t in range(70):                                 # split x, then y, ...; keep the upper
        d = t % 2
        level, index = level.copy(), index * np.eye(2, dtype=int)[d] + index  # index[d] * 2
        level[d] += 1
        upper = index.copy()
        upper[d] += 1
        symbols.append((tuple(level), tuple(upper)))
    symbols.append((tuple(level), tuple(index)))
    del symbols[1]                                      # the hole: level sum 1
    lv = np.array([s[0] for s in symbols], dtype=np.int64)
    ix = np.array([s[1] for s in symbols], dtype=np.int64)
    pieces = init << lv
    w = (box[1] - box[0]) / pieces
    lower = box[0] + ix * w
    upper = np.where(ix + 1 == pieces, box[1], box[0] + (ix + 1) * w)
    n = len(symbols)
    hole = StepController((0,), lower, upper, lv, ix, lv.sum(axis=1), np.ones(n, bool),
                          np.full(n, 4))
    assert _overlap(lv, ix) is None                     # no overlap, a chain of levels
    steps = [hole, change(hole, cell=(1,), lower=lower + [1, 0], upper=upper + [1, 0])]
    assert not _stacked_ok(plane, ROUTE, steps)
    cert = certify(plane, ROUTE, steps)
    assert not cert.ok and "(volume)" in cert.message and cert.failure == (0, 0), cert.message
