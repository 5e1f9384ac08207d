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

from hierlt.problem import parse_problem
from hierlt.synth import StepController, certify
from hierlt.synth.certificate import _overlap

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
