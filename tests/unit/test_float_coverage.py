"""The certificate's float coverage against a brute-force reference.

``_FloatCoverage.covers`` answers "does this closed box meet only valid
symbols" for a batch of boxes at once. The reference below asks the same
question one symbol at a time, with the periodic dimension unrolled.
"""

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hierlt.synth.certificate import _FloatCoverage, _union

BOX = (np.array([0.0, -np.pi]), np.array([1.0, np.pi]))


def _partition(rng: np.random.Generator, pieces: int) -> SimpleNamespace:
    """A random guillotine partition of BOX into ``pieces`` boxes, about a third invalid."""
    lower, upper = [BOX[0].copy()], [BOX[1].copy()]
    while len(lower) < pieces:
        i = int(rng.integers(len(lower)))
        d = int(rng.integers(2))
        mid = 0.5 * (lower[i][d] + upper[i][d])
        lo2 = lower[i].copy()
        lo2[d] = mid
        up1 = upper[i].copy()
        up1[d] = mid
        lower.append(lo2)
        upper.append(upper[i].copy())
        upper[i] = up1
    lower, upper = np.array(lower), np.array(upper)
    return SimpleNamespace(lower=lower, upper=upper, valid=rng.random(len(lower)) > 0.3)


def _reference(step: SimpleNamespace, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Brute force: every symbol the closed box meets (theta unrolled, with the
    certificate's 1e-12 period slack) is valid."""
    period = BOX[1][1] - BOX[0][1]
    if hi[1] - lo[1] >= period:
        shifts = [(BOX[0][1] - 1.0, BOX[1][1] + 1.0)]
    else:
        slack = 1e-12 * period
        shifts = [(lo[1] + m * period - slack, hi[1] + m * period + slack) for m in range(-3, 4)]
    for s in range(len(step.valid)):
        meets_x = lo[0] <= step.upper[s, 0] and hi[0] >= step.lower[s, 0]
        meets_t = any(a <= step.upper[s, 1] and b >= step.lower[s, 1] for a, b in shifts)
        if meets_x and meets_t and not step.valid[s]:
            return False
    return True


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), pieces=st.integers(1, 40))
def test_covers_matches_brute_force(seed, pieces):
    rng = np.random.default_rng(seed)
    step = _partition(rng, pieces)
    cov = _FloatCoverage(step, [0, 1], np.array([False, True]), BOX)
    edges = np.unique(np.concatenate([step.lower, step.upper]), axis=0)
    # random boxes, boxes whose corners sit exactly on symbol edges (closed contact),
    # and boxes that wrap around theta = +-pi or span more than a period
    centre = rng.uniform([-0.2, -2 * np.pi], [1.2, 2 * np.pi], size=(150, 2))
    width = rng.uniform(0, [0.5, 7.0], size=(150, 2))
    on_edge = edges[rng.integers(len(edges), size=(50, 2)), [0, 1]]
    lo = np.vstack([centre - width / 2, on_edge])
    hi = np.vstack([centre + width / 2, on_edge + rng.uniform(0, 0.3, size=(50, 2))])
    got = cov.covers(lo, hi)
    want = np.array([_reference(step, a, b) for a, b in zip(lo, hi, strict=True)])
    assert np.array_equal(got, want)


@pytest.mark.parametrize("valid", [True, False])
def test_covers_single_symbol(valid):
    step = SimpleNamespace(lower=BOX[0][None], upper=BOX[1][None], valid=np.array([valid]))
    cov = _FloatCoverage(step, [0, 1], np.array([False, True]), BOX)
    assert cov.covers(np.array([0.2, 3.0]), np.array([0.3, 3.5]))[0] == valid


def test_target_grows_the_box_for_the_cell_and_again_for_the_coverage():
    """A reach box is accepted when, grown by ``pad``, it lies in the next cell and, grown by
    ``pad + cover`` (the measurement error), meets only valid symbols there."""
    from pathlib import Path

    from hierlt.problem import load_problem
    from hierlt.synth.certificate import _coverages, _Target
    from hierlt.synth.steps import Goal, route_steps

    problem = load_problem(Path(__file__).resolve().parents[2] / "problems" / "toy2d.yaml")
    route = np.array([[0, 0], [1, 0], [2, 0]])
    plan = route_steps(problem.workspace, route)
    assert plan.target[0] == 1
    halves = SimpleNamespace(lower=np.array([[1.0, 0.0], [1.5, 0.0]]),
                             upper=np.array([[1.5, 1.0], [2.0, 1.0]]), valid=np.array([True, False]))
    target = _Target(problem, plan, Goal(problem, plan.goal),
                     _coverages(problem, plan, [None, halves]), 0)
    lo, hi = np.array([[1.2, 0.2]]), np.array([[1.4, 0.4]])
    assert target.accepts(lo, hi)[0]
    assert target.accepts(lo, hi, pad=0.04, cover=0.04)[0]
    assert not target.accepts(lo, hi, pad=0.05, cover=0.05)[0]  # touches it (closed boxes)
    assert not target.accepts(lo, hi, cover=0.15)[0]  # meets the invalid half
    assert not target.accepts(lo, hi, pad=0.15)[0]
    assert not target.accepts(lo, hi, pad=np.array([[0.0, 0.3]]))[0]  # leaves the cell in y


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), d=st.integers(1, 3), k=st.integers(0, 25))
def test_union_of_boxes_matches_filling_them_one_by_one(seed, d, k):
    """The difference-array union is the mask that assigning every box's slice gives,
    for overlapping, nested, touching and empty boxes in 1 to 3 dimensions."""
    rng = np.random.default_rng(seed)
    grid = [np.unique(rng.integers(0, 9, size=6)).astype(float) for _ in range(d)]
    grid = [g if len(g) > 1 else np.array([0.0, 1.0]) for g in grid]
    a = np.stack([rng.choice(g, size=k) for g in grid], axis=1).reshape(k, d)
    b = np.stack([rng.choice(g, size=k) for g in grid], axis=1).reshape(k, d)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    want = np.zeros(tuple(len(g) - 1 for g in grid), dtype=bool)
    for box in range(k):
        want[tuple(slice(np.searchsorted(g, lo[box, i]), np.searchsorted(g, hi[box, i]))
                   for i, g in enumerate(grid))] = True
    assert np.array_equal(_union(grid, lo, hi), want)
