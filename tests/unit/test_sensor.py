"""The adversary of the closed loop (hierlt.sim.sensor), on hand-made symbols."""

from __future__ import annotations

import numpy as np
import pytest

from hierlt.sim.sensor import MAX_CORNERS, corners, depth_in_cells, worst_measurement

INF = np.array([np.inf, np.inf])
FLAT = np.array([False, False])


def test_corners_are_every_vertex_of_d() -> None:
    c = corners(np.array([-1.0, -2.0, 0.0]), np.array([1.0, 2.0, 0.5]))
    assert c.shape == (8, 3)
    assert {tuple(row) for row in c.tolist()} == {
        (a, b, d) for a in (-1.0, 1.0) for b in (-2.0, 2.0) for d in (0.0, 0.5)}


def test_no_disturbance_has_one_empty_corner() -> None:
    assert corners(np.zeros(0), np.zeros(0)).shape == (1, 0)


def test_many_disturbances_get_a_fixed_sample_of_corners() -> None:
    lo, hi = -np.ones(9), np.ones(9)
    c = corners(lo, hi)
    assert c.shape == (MAX_CORNERS, 9)
    assert set(np.unique(c)) == {-1.0, 1.0}
    assert np.array_equal(c, corners(lo, hi))


def test_depth_is_signed_and_takes_the_deepest_cell() -> None:
    lo, hi = np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[1.0, 1.0], [2.0, 1.0]])
    pts = np.array([[0.5, 0.5], [0.9, 0.5], [1.3, 0.5], [1.0, 0.2], [2.5, 0.5], [0.5, -0.25]])
    # per cell, not of the union: 0.9 is 0.1 from the facet it shares with the second cell
    assert np.allclose(depth_in_cells(pts, lo, hi), [0.5, 0.1, 0.3, 0.0, -0.5, -0.25])


def _symbols():
    """Three symbols side by side along x in [0, 3] x [0, 1], with controls 0, 1, 2, as
    columns (n, K)."""
    lower = np.array([[0.0, 1.0, 2.0], [0.0, 0.0, 0.0]])
    return lower, lower + 1.0, np.array([0, 1, 2])


ALL = np.arange(3)
BOX = (np.zeros(2), np.array([3.0, 1.0]))


def _worst(z, noise, bad, box=BOX, candidates=ALL, calls=None):
    """The adversary on the three symbols, with control ``bad`` the only one that fails."""
    lower, upper, control = _symbols()

    def depth(ctrls):
        if calls is not None:
            calls.append(ctrls.tolist())
        return np.where(ctrls == bad, -1.0, 1.0)

    return worst_measurement(np.asarray(z, float), np.asarray(noise, float), *box, lower, upper,
                             control, candidates, FLAT, INF, depth)


def test_the_measurement_selects_the_worst_input_within_the_noise() -> None:
    z, noise, calls = np.array([0.95, 0.5]), np.array([0.1, 0.1]), []
    zm = _worst(z, noise, bad=1, calls=calls)
    assert calls == [[0, 1]]  # symbol 2 is out of reach of the noise
    assert np.all(np.abs(zm - z) <= noise)
    assert 1.0 < zm[0] < 2.0  # inside symbol 1, away from its facets
    assert 0.0 < _worst(z, noise, bad=0)[0] < 1.0  # the other input bad: inside symbol 0
    # from inside symbol 1, the symbol below is reached too
    assert 0.0 < _worst([1.05, 0.5], noise, bad=0)[0] < 1.0
    assert 1.0 < _worst([1.05, 0.5], noise, bad=1)[0] < 2.0
    assert 2.0 < _worst([1.95, 0.5], noise, bad=2)[0] < 3.0  # symbols 1 and 2 in reach


def test_only_candidates_are_measured() -> None:
    calls: list = []
    zm = _worst([0.95, 0.5], [0.1, 0.1], bad=1, candidates=np.array([0, 2]), calls=calls)
    assert calls == [[0]] and 0.0 < zm[0] < 1.0  # symbol 1 is not valid


def test_the_step_box_clips_the_measurement() -> None:
    # the true state is known to be in [0, 1] x [0, 1]: symbol 1 cannot be measured
    assert 0.0 < _worst([0.95, 0.5], [0.1, 0.1], bad=1, box=(np.zeros(2), np.ones(2)))[0] < 1.0
    # and from the other side, in [1, 2] x [0, 1]: symbol 0 cannot be measured
    box = (np.array([1.0, 0.0]), np.array([2.0, 1.0]))
    assert 1.0 < _worst([1.05, 0.5], [0.1, 0.1], bad=0, box=box)[0] < 2.0


def test_no_valid_symbol_near_gives_the_true_state() -> None:
    z = np.array([5.0, 0.5])
    assert np.array_equal(_worst(z, [0.1, 0.1], bad=0, box=(np.zeros(2), np.array([9.0, 1.0]))), z)


def test_a_noiseless_dimension_keeps_the_true_value() -> None:
    zm = _worst([0.95, 0.5], [0.1, 0.0], bad=1)
    assert zm[1] == 0.5 and 1.0 < zm[0] <= 1.05


@pytest.mark.parametrize("z0", [np.pi - 0.02, -np.pi + 0.02])
def test_periodic_dimensions_reach_across_the_seam(z0: float) -> None:
    """theta in [-pi, pi): a symbol just across the seam is within the noise."""
    lower = np.array([[-np.pi, np.pi - 0.5]])
    upper = np.array([[-np.pi + 0.5, np.pi]])
    other = 0 if z0 > 0 else 1  # the symbol on the far side of the seam
    zm = worst_measurement(np.array([z0]), np.array([0.05]), np.array([-np.pi]),
                           np.array([np.pi]), lower, upper, np.array([0, 1]), np.arange(2),
                           np.array([True]), np.array([2 * np.pi]),
                           lambda c: np.where(c == other, -1.0, 1.0))
    assert abs(zm[0] - z0) <= 0.05
    wrapped = np.mod(zm[0] + np.pi, 2 * np.pi) - np.pi
    assert lower[0, other] <= wrapped <= upper[0, other]
