"""Algorithm 1 on cases whose answer is known by hand, and the coverage test."""

from __future__ import annotations

import itertools
from pathlib import Path

import helpers
import numpy as np
import pytest

from hierlt.problem import parse_problem
from hierlt.synth import Coverage, Layer3, StepPartition, certify, refine_route
from hierlt.synth.coverage import SummedArea

LINE = helpers.line_text("{valid_set: full, max_iterations: 20}")


@pytest.fixture(scope="module")
def line():
    return parse_problem(LINE, file="line.yaml")


def test_line_controller_known_by_hand(line):
    """x' = u + d moves [a, b] to [a + u - 0.05, b + u + 0.05] exactly.

    A quarter of a cell is the coarsest symbol that fits in the next cell:
    [0, .25] needs u = 1.5, [.25, .75] u = 1.0, and [.75, 1] takes u = 0.5,
    the first valid input in U_a order (1.0 would also do for none of them
    but the middle ones). Two splits per step, from the last step backwards.
    """
    res = refine_route(Layer3(line), np.array([[0], [1], [2], [3]]))
    assert res.success, res.message
    for k, step in enumerate(res.steps):
        order = np.argsort(step.lower[:, 0])
        np.testing.assert_allclose(step.lower[order, 0], k + np.array([0, .25, .5, .75]))
        assert step.valid.all()
        assert step.control[order].tolist() == [2, 1, 1, 0]
    assert res.iterations == 6
    assert certify(line, res.route, res.steps).ok


def test_line_budget_runs_out(line):
    res = refine_route(Layer3(line), np.array([[0], [1], [2], [3]]), max_iterations=1)
    assert not res.success and res.status == "max_iterations"
    assert res.steps[0].size >= 1 and 0 in res.empty_steps


def test_line_stay(line):
    """A stay (σ, σ): remain in the cell for one step.

    Every input moves right by at least 0.45, so only symbols within [1, 1.45]
    can stay (with u = 0.5); full mode needs them all, and the route fails.
    """
    res = refine_route(Layer3(line), np.array([[1], [1]]), max_iterations=10)
    assert not res.success
    step = res.steps[0]
    assert step.valid.any()
    assert (step.upper[step.valid, 0] <= 1.45 + 1e-9).all()


def test_tampered_controller_fails_certificate(line):
    res = refine_route(Layer3(line), np.array([[0], [1], [2], [3]]))
    bad = list(res.steps)
    order = np.argsort(bad[1].lower[:, 0])
    control = bad[1].control.copy()
    control[order[0]] = 0  # [1, 1.25] with u = 0.5 lands at [1.45, 1.8]: outside cell 2
    bad[1] = type(bad[1])(**{**bad[1].__dict__, "control": control})
    cert = certify(line, res.route, bad)
    assert not cert.ok and cert.failure == (1, int(order[0]))


def _step(levels: list[tuple[int, ...]], valid: list[bool], init=(1, 4)) -> StepPartition:
    """A hand-made partition of [0, 1] x [-pi, pi] (theta periodic)."""
    lo, hi = np.array([0.0, -np.pi]), np.array([1.0, np.pi])
    s = StepPartition.initial((0,), lo, hi, np.array(init), 1)
    s.level = np.array([lv[:2] for lv in levels], dtype=np.int64)
    s.index = np.array([lv[2:] for lv in levels], dtype=np.int64)
    s.valid = np.array(valid)
    return s


def test_coverage_wraps_around_pi():
    # theta in 4 pieces; only the piece [pi/2, pi] is valid.
    s = _step([(0, 0, 0, k) for k in range(4)], [False, False, False, True])
    cov = Coverage(s, np.arange(2), np.array([False, True]), s.box_lower, s.box_upper)
    box = lambda t0, t1: (np.array([[0.2, t0]]), np.array([[0.4, t1]]))  # noqa: E731
    assert cov.avoids_invalid(*box(2.0, 3.0))[0]
    assert not cov.avoids_invalid(*box(2.0, 3.3))[0]            # crosses +pi into the piece at -pi
    assert cov.avoids_invalid(*box(2.0 - 2 * np.pi, 3.0 - 2 * np.pi))[0]  # same box, one period down
    assert not cov.avoids_invalid(*box(-3.3, -3.0))[0]  # wraps below -pi: meets [pi/2, pi] and [-pi, -pi/2]


@pytest.mark.parametrize("seed", range(5))
def test_coverage_matches_brute_force(seed):
    """Random dyadic partitions of [0,1]^2 and random boxes, against point sampling of a fine grid."""
    rng = np.random.default_rng(seed)
    cells = [(0, 0, 0, 0)]
    for _ in range(6):  # split random leaves
        i = rng.integers(len(cells))
        lx, ly, ix, iy = cells.pop(i)
        cells += [(lx + 1, ly + 1, 2 * ix + a, 2 * iy + b) for a, b in itertools.product((0, 1), (0, 1))]
    valid = rng.random(len(cells)) < 0.6
    s = _step(cells, list(valid), init=(1, 1))
    s.box_lower, s.box_upper = np.zeros(2), np.ones(2)
    cov = Coverage(s, np.arange(2), np.array([False, False]), s.box_lower, s.box_upper)
    lo = rng.random((200, 2)) * 0.9
    hi = lo + rng.random((200, 2)) * 0.3
    hi = np.minimum(hi, 1.0)
    got = cov.avoids_invalid(lo, hi)
    # brute force: a box is clear iff no invalid closed symbol meets it
    lvl = np.array([c[:2] for c in cells])
    idx = np.array([c[2:] for c in cells])
    w = 1.0 / 2 ** lvl
    slo, shi = idx * w, (idx + 1) * w
    meets = ((lo[:, None, :] <= shi[None]) & (hi[:, None, :] >= slo[None])).all(axis=2)
    want = ~(meets & ~valid[None]).any(axis=1)
    assert (got == want).all()


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("periodic", [False, True])
def test_compiled_coverage_gives_the_numpy_references_answers(seed, periodic):
    """Random partitions of [0, 1] x [-pi, pi] and boxes that wrap, span a period or more,
    sit on fine-cell facets or lie periods away: the kernel answers as the numpy code."""
    rng = np.random.default_rng(seed)
    cells = [(0, 0, 0, k) for k in range(4)]
    for _ in range(8):
        i = rng.integers(len(cells))
        lx, ly, ix, iy = cells.pop(i)
        cells += [(lx + 1, ly + 1, 2 * ix + a, 2 * iy + b) for a, b in itertools.product((0, 1), (0, 1))]
    s = _step(cells, list(rng.random(len(cells)) < 0.6))
    cov = Coverage(s, np.arange(2), np.array([False, periodic]), s.box_lower, s.box_upper)
    K = 3000
    lo = np.stack([rng.random(K) * 0.9, rng.uniform(-4, 4, K)], axis=1)
    fine = 2 * np.pi / (4 * 2 ** s.level[:, 1].max())
    lo[:200, 1] = np.round(lo[:200, 1] / fine) * fine - np.pi  # on facets
    lo[200:400, 1] += 2 * np.pi * rng.integers(-3, 4, 200)   # periods away
    hi = lo + np.stack([rng.random(K) * 0.3, rng.exponential(0.5, K)], axis=1)
    hi[:, 0] = np.minimum(hi[:, 0], 1.0)
    hi[:100, 1] = lo[:100, 1]                                 # and thin
    if not periodic:
        lo[:, 1] = np.clip(lo[:, 1], -np.pi, np.pi)
        hi[:, 1] = np.clip(hi[:, 1], lo[:, 1], np.pi)
    got = cov.avoids_invalid(lo, hi)
    want = cov._avoids_invalid_numpy(lo, hi)
    assert 0.05 < got.mean() < 0.95
    np.testing.assert_array_equal(got, want)
    bad = cov.avoids_invalid(np.array([[0.5, 1.0], [np.nan, 0.0]]), np.array([[0.6, 0.5], [0.6, 0.1]]))
    assert not bad.any()  # an inverted or NaN box meets everything (and reads nothing)


@pytest.mark.parametrize("per_box", [False, True])
def test_padded_ok_is_the_cell_test_then_the_coverage_test(per_box):
    """The fused kernel of target_ok against its two numpy parts, with pads for every box
    or per box (the bisection of the margins)."""
    rng = np.random.default_rng(11)
    s = _step([(1, 1, a, b) for a in range(2) for b in range(8)], list(rng.random(16) < 0.6))
    cov = Coverage(s, np.arange(2), np.array([False, True]), s.box_lower, s.box_upper)
    K = 4000
    lo = np.stack([rng.uniform(-0.1, 1.0, K), rng.uniform(-4, 4, K)], axis=1)
    hi = lo + np.stack([rng.random(K) * 0.3, rng.exponential(0.5, K)], axis=1)
    shape = (K, 2) if per_box else (2,)
    cell, cover = rng.uniform(0, 0.05, shape), rng.uniform(0, 0.05, shape)
    got = cov.padded_ok(lo, hi, cell, cover, np.array([0]), s.box_lower, s.box_upper)
    c = cell[..., 0]
    want = (lo[:, 0] - c >= s.box_lower[0]) & (hi[:, 0] + c <= s.box_upper[0])
    cv = cover[want] if per_box else cover
    want[want] = cov._avoids_invalid_numpy(lo[want] - cv, hi[want] + cv)
    assert 0.05 < want.mean() < 0.95
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_summed_area_counts_match_direct_sums(d):
    """Counts over random inclusive index boxes, against summing the grid directly."""
    rng = np.random.default_rng(d)
    shape = tuple(rng.integers(1, 7, d))
    grid = rng.integers(0, 3, shape)
    a = np.stack([rng.integers(0, k, 300) for k in shape], axis=1)
    b = np.stack([rng.integers(a[:, i], k) for i, k in enumerate(shape)], axis=1)
    want = [grid[tuple(slice(lo, hi + 1) for lo, hi in zip(x, y, strict=True))].sum()
            for x, y in zip(a, b, strict=True)]
    assert SummedArea(grid).count(a, b).tolist() == want


def test_split_all_and_longest_tile_the_cell():
    lo, hi = np.array([0.0, -np.pi]), np.array([1.0, np.pi])
    for rule, kids in (("all", 4), ("longest", 2)):
        s = StepPartition.initial((0,), lo, hi, np.array([1, 4]), 3)
        n0 = s.size
        s.split(10, rule)
        assert s.size == n0 * kids
        vol = np.prod(s.upper - s.lower, axis=1).sum()
        assert vol == pytest.approx(np.prod(hi - lo))
        assert len(s.cache) == s.size and s.cache.slot.shape == (3, s.size)
    # longest splits the dimension with the fewest pieces: x (1 piece) before theta (4)
    s = StepPartition.initial((0,), lo, hi, np.array([1, 4]), 1)
    s.split(10, "longest")
    assert (s.level[:, 0] == 1).all() and (s.level[:, 1] == 0).all()


def _same(a, b):
    assert a.success == b.success and a.iterations == b.iterations
    for sa, sb in zip(a.steps, b.steps, strict=True):
        for key in ("lower", "upper", "valid", "control", "depth"):
            np.testing.assert_array_equal(getattr(sa, key), getattr(sb, key))


@pytest.mark.parametrize("at", [0, 2, -1], ids=["first", "middle", "last"])
def test_resume_from_any_snapshot_gives_the_same_controller(line, at):
    route = np.array([[0], [1], [2], [3]])
    snaps = []
    whole = refine_route(Layer3(line), route, checkpoint=snaps.append, checkpoint_every=0.0)
    assert len(snaps) == whole.iterations
    state = snaps[at]
    from hierlt.synth import RefinerState

    state = RefinerState.from_payload(state.to_payload())  # through the artifact tree form
    resumed = refine_route(Layer3(line), route, resume=state)
    _same(whole, resumed)


def test_restore_on_a_refiner_that_has_worked(line):
    """A snapshot restored on a refiner that has refined already gives the counts and the
    coverages of one restored on a fresh refiner (its caches are made anew)."""
    from hierlt.synth.refine import _Refiner

    route = np.array([[0], [1], [2], [3]])
    snaps = []
    refine_route(Layer3(line), route, checkpoint=snaps.append, checkpoint_every=0.0)
    fresh, used = _Refiner(Layer3(line), route), _Refiner(Layer3(line), route)
    for k in (2, 1, 0):
        used.start(k)
        used.refine(k, k)
    before = [used.targets.coverage(k).invalid.total for k in range(3)]
    assert fresh.restore(snaps[0]) == used.restore(snaps[0])
    assert fresh.totals() == used.totals()
    for R in (fresh, used):  # pick()'s counters come back too, from the last snapshot
        R.restore(snaps[-1])
        for key in ("refinements", "touched"):
            saved = [s[key] for s in snaps[-1].steps]
            assert getattr(R, key).tolist() == saved and any(saved)
    after = [used.targets.coverage(k).invalid.total for k in range(3)]
    assert after == [fresh.targets.coverage(k).invalid.total for k in range(3)] != before


@pytest.mark.parametrize("tamper", [None, "start", "control", "version"])
def test_a_partial_checkpoint_file_resumes_or_is_ignored(line, tmp_path, tamper):
    """A snapshot written to its checkpoint file (steps packed) and read back resumes to
    the same controller; one whose packed arrays were broken is not used (None), and a
    run then starts over."""
    import h5py

    from hierlt.synth.checkpoints import RouteCheckpoints, checkpoint_file

    route = np.array([[0], [1], [2], [3]])
    snaps = []
    whole = refine_route(Layer3(line), route, checkpoint=snaps.append, checkpoint_every=0.0)
    store = RouteCheckpoints(tmp_path, line)
    store.save_partial("a->b", snaps[2])
    if tamper is not None:
        with h5py.File(checkpoint_file(tmp_path, "a->b", "partial"), "a") as f:
            g = f["state/steps"]
            data = g[tamper][()]
            data[-1] = {"start": data[-1] + 1, "control": -1, "version": -3}[tamper]
            if tamper == "control":
                data[np.flatnonzero(g["valid"][()])] = -1
            del g[tamper]
            g[tamper] = data
    state = store.load_partial("a->b", route)
    if tamper is not None:
        assert state is None
        return
    assert len(state.steps) == len(snaps[2].steps)
    for a, b in zip(state.steps, snaps[2].steps, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    _same(whole, refine_route(Layer3(line), route, resume=state))


@pytest.mark.parametrize("resume", [False, True])
def test_the_progress_counts_are_those_of_the_partition(toy2d_path, resume):
    """The symbols and valid symbols of every report are running sums over the steps (not
    summed again at each iteration): the last report has the result's counts, also when
    the run resumed from a snapshot. (On toy2d the valid set of a step grows more than
    once.)"""
    problem, routes = helpers.plan_and_routes(toy2d_path)
    cells = next(iter(routes.routes.values()))
    snaps, seen = [], []
    res = refine_route(Layer3(problem), cells, checkpoint=snaps.append, checkpoint_every=0.0,
                       progress=seen.append)
    if resume:
        seen = []
        res = refine_route(Layer3(problem), cells, resume=snaps[1], progress=seen.append)
    assert len(seen) > 1 and seen[0].symbols < seen[-1].symbols
    assert (seen[-1].symbols, seen[-1].valid) == (res.symbols, res.valid_symbols)


def test_the_batched_search_finds_the_input_of_a_search_one_by_one(toy2d_path, monkeypatch):
    """The valid-set update tests cached boxes in batches and computes the missing ones
    in batches: each symbol must still get the first valid input in U_a order, as a
    search that tries each symbol's candidates one by one gives."""
    from hierlt.synth import refine

    def one_by_one(self, step, k, rows, cand):
        choice = np.full(len(rows), -1)
        for i, row in enumerate(rows.tolist()):
            for m in np.flatnonzero(cand[i]).tolist():
                if not step.cache.have[m, row]:
                    self._compute(step, np.array([row]), np.array([m]))
                box = step.cache.boxes(np.array([m]), np.array([row]))
                if self.targets.ok(k, *box)[0] and step.cache.ok[m, row]:
                    choice[i] = m
                    break
        cand[:] = False
        return choice

    problem, routes = helpers.plan_and_routes(toy2d_path)
    for cells in routes.routes.values():
        batched = refine_route(Layer3(problem), cells)
        with monkeypatch.context() as patch:
            patch.setattr(refine._Refiner, "_first_valid", one_by_one)
            single = refine_route(Layer3(problem), cells)
        assert batched.success and batched.iterations == single.iterations
        _same(batched, single)


def test_plan_revision_takes_the_alternative(line):
    """The primary route 0 1 1 2 3 stays in cell 1 for a step: only [1, 1.45] can stay
    there, and no symbol touching x = 0 reaches it, so the route fails; the shortest
    route 0 1 2 3, offered as its alternative, succeeds."""
    from hierlt.synth import synthesize_routes

    primary = np.array([[0], [1], [1], [2], [3]])
    alt = np.array([[0], [1], [2], [3]])
    res = synthesize_routes(line, {"a->b": primary}, jobs=1, alternatives={"a->b": [alt]})
    r = res.routes["a->b"]
    assert r.success and r.alternative == 1
    np.testing.assert_array_equal(r.route, alt)
    assert res.certificates["a->b"].ok
    alone = synthesize_routes(line, {"a->b": primary}, jobs=1)
    assert not alone.routes["a->b"].success and not alone.success


def test_split_renumbers_the_cache_of_symbols_at_max_depth():
    """Symbols at max_depth are not split but stay pending: their cache rows follow them
    to their new numbers."""
    s = StepPartition.initial((0,), np.zeros(2), np.ones(2), np.array([1, 4]), 2)
    s.depth[:] = [0, 3, 0, 3]  # symbols 1 and 3 are at max_depth 3
    m, rows = np.repeat([0, 1], 4), np.tile(np.arange(4), 2)
    s.cache.store(m[:6], rows[:6], np.c_[rows[:6], m[:6]] * 1.0, np.c_[rows[:6], m[:6]] + 0.5)
    assert s.split(3, "all") == 2 and s.size == 2 + 2 * 4
    kept = s.cache.ids[:2]
    np.testing.assert_array_equal(s.lower[kept], [[0.0, 0.25], [0.0, 0.75]])
    # symbol 1 had boxes for both inputs, symbol 3 for input 0 only (6 of the 8 stored)
    np.testing.assert_array_equal(s.cache.have[:, :2], [[True, True], [True, False]])
    lo, hi = s.cache.boxes(np.array([0, 0, 1]), np.array([0, 1, 0]))
    np.testing.assert_array_equal(lo, [[1.0, 0.0], [3.0, 0.0], [1.0, 1.0]])
    np.testing.assert_array_equal(hi, lo + 0.5)
    assert s.cache.count == 3                                 # the pool kept only those
    assert len(s.cache) == 2 + 8 and not s.cache.have[:, 2:].any()


def test_checkpoints_are_keyed_by_their_route(line, tmp_path):
    """A finished checkpoint is served only for the route it was saved for: its hash is in
    its own ``route-sha256`` attribute (a checkpoint has no upstream artifact)."""
    from hierlt import artifacts
    from hierlt.synth import synthesize_routes

    route, other = np.array([[0], [1], [2], [3]]), np.array([[0], [1], [1], [2], [3]])
    synthesize_routes(line, {"a->b": route}, jobs=1, checkpoint_dir=tmp_path)
    meta = artifacts.read(tmp_path / "a__to__b.done.h5", "checkpoint").meta
    assert meta.upstream_sha256 == "" and len(meta.route_sha256) == 64
    notes: list[str] = []
    synthesize_routes(line, {"a->b": route}, jobs=1, checkpoint_dir=tmp_path, resume=True,
                      notify=notes.append)
    assert notes == ["a->b: resumed from its finished checkpoint"]
    notes.clear()
    synthesize_routes(line, {"a->b": other}, jobs=1, checkpoint_dir=tmp_path, resume=True,
                      notify=notes.append)
    assert notes == []


GRID = """
name: grid
state: {x: {range: [0, 3]}, y: {range: [0, 2]}}
input: {u: [0, 1]}
dynamics: {x: u, y: u}
tau: 1
workspace: {dims: [x, y], cells: [3, 2], regions: REGIONS}
spec: {formula: FORMULA, start: a}
"""


@pytest.mark.parametrize("regions, formula, n_alts", [
    ("{a: [0, 0], b: [2, 0]}", '"F b"', 2),     # X-free, one ∅ already: longer routes only stutter it
    ("{a: [0, 0], b: [2, 0]}", '"X X b"', 0),   # X counts letters: only same-length routes
    ("{a: [0, 0], b: [1, 0]}", '"F b"', 0),     # adjacent regions: a detour would insert a ∅
], ids=["stutter", "next", "adjacent"])
def test_revision_routes_keep_the_word(regions, formula, n_alts):
    from hierlt.pipeline import plan, revision_routes, route

    pb = parse_problem(GRID.replace("REGIONS", regions).replace("FORMULA", formula), file="g")
    rs = route(pb, plan(pb))
    alts = revision_routes(pb, rs)["a->b"]
    assert len(alts) == n_alts
    for alt in alts:
        assert len(alt) > len(rs.routes["a->b"])
        assert (np.abs(np.diff(alt, axis=0)).sum(axis=1) == 1).all()  # a path in S_P


def test_robust_control_picks_the_deepest_valid_input():
    """With u in {0.6, ..., 1.4} and |d| <= 0.02, [a, b] goes exactly to
    [a + u - 0.02, b + u + 0.02]. On the half [0.5, 1] both u = 0.6 (lands at
    [1.08, 1.62], depth 0.08) and u = 0.8 ([1.28, 1.82], depth 0.18) are valid:
    the paper's rule takes the first, robust the deeper one."""
    import dataclasses

    text = LINE.replace("u: [0.5, 1.0, 1.5]", "u: [0.6, 0.8, 1.0, 1.2, 1.4]") \
        .replace("d: [-0.05, 0.05]", "d: [-0.02, 0.02]")
    first = parse_problem(text, file="line.yaml")
    robust = dataclasses.replace(first, synthesis=dataclasses.replace(first.synthesis,
                                                                      control="robust"))
    route = np.array([[0], [1], [2], [3]])
    a, b = refine_route(Layer3(first), route), refine_route(Layer3(robust), route)
    assert a.success and b.success and certify(robust, b.route, b.steps).ok
    u = first.input_values[:, 0]
    for k, step in enumerate(b.steps):
        for lo, hi, c in zip(step.lower[:, 0], step.upper[:, 0], step.control, strict=True):
            rlo, rhi = lo + u - 0.02, hi + u + 0.02  # the exact reach boxes
            ok = (rlo >= k + 1) & (rhi <= k + 2)
            depth = np.where(ok, np.minimum(rlo - (k + 1), (k + 2) - rhi), -np.inf)
            assert c == np.argmax(depth)
    halves = [np.argsort(s.lower[:, 0]) for s in a.steps]
    assert [s.control[o].tolist() for s, o in zip(a.steps, halves, strict=True)] == [[3, 0]] * 3
    assert [s.control[o].tolist() for s, o in zip(b.steps, halves, strict=True)] == [[3, 1]] * 3


def test_changed_options_change_the_hash_and_the_result(line):
    """A copy with other options is never served the cached layer-3 context of the original."""
    from hierlt.synth import synthesize_routes

    tight = line.with_changes("synthesis", max_iterations=1)
    assert tight.stage_hash("synth") != line.stage_hash("synth")
    assert tight.stage_hash("plan") == line.stage_hash("plan")
    route = {"a->b": np.array([[0], [1], [2], [3]])}
    assert synthesize_routes(line, route, jobs=1).success
    assert not synthesize_routes(tight, route, jobs=1).success


def test_intersample_lets_a_trajectory_start_on_the_boundary(line):
    """[0, 0.25] starts on the facet x = 0 of Z; the outward-rounded tube reaches 1 ulp
    past it. That is touching, not leaving: the route solves as without intersample."""
    on = line.with_changes("synthesis", intersample=True)
    route = np.array([[0], [1], [2], [3]])
    a, b = refine_route(Layer3(line), route), refine_route(Layer3(on), route)
    assert b.success and b.iterations == a.iterations == 6
    assert certify(on, b.route, b.steps).ok


def test_point_prefilter_changes_no_decision(line):
    """Ruling inputs out by the centre's nominal successor saves reach boxes and nothing else."""
    route = np.array([[0], [1], [2], [3]])
    plain = Layer3(line)
    plain.dynamics = None  # every candidate input gets its reach box
    a, b = refine_route(Layer3(line), route), refine_route(plain, route)
    assert a.reach_pairs < b.reach_pairs
    _same(a, b)


@pytest.mark.parametrize("problem_file", ["toy2d.yaml", "corridor"])
def test_cached_step_stats_match_the_partition(monkeypatch, problem_file):
    """:meth:`_Refiner.stats` (symbol and valid counts, a symbol to split) is cached per step
    state; at every iteration it must equal the counts taken from the partition itself
    (on toy2d valid sets also grow without a split, in the cascades of ``refine``)."""
    from hierlt.synth import refine

    if problem_file == "corridor":
        problem = parse_problem(helpers.corridor_text(5), file="corridor.yaml")
        route = np.array([[c] for c in range(5)])
    else:
        path = Path(__file__).parents[2] / "problems" / problem_file
        problem = helpers.cached_problem(path)
        route = next(iter(helpers.cached_routes(path)[1].routes.values()))
    seen = []
    pick = refine._Refiner.pick

    def checked(self, k):
        for j, s in enumerate(self.steps):
            live = s.cache.live & (s.depth[s.cache.ids] < self.l3.config.max_depth)
            assert self.stats(j) == (s.size, int(s.valid.sum()), bool(live.any())), j
        assert self.totals() == (sum(s.size for s in self.steps),
                                 sum(int(s.valid.sum()) for s in self.steps))
        seen.append(k)
        return pick(self, k)

    monkeypatch.setattr(refine._Refiner, "pick", checked)
    res = refine_route(Layer3(problem), route, progress=lambda p: None)
    assert res.success and len(seen) >= 4


def test_pick_on_hand_made_counters(line):
    """On the line's 3 steps, without refining: steps started later are younger; a step
    refined more is picked later; a step with nothing to split is never picked; steps
    before k are never picked."""
    from hierlt.synth.refine import _Refiner

    R = _Refiner(Layer3(line), np.array([[0], [1], [2], [3]]))
    R.start(2)
    R.start(1)
    assert R.pick(1) == 2                 # both unrefined, step 2 started first
    assert R.pick(2) == 2
    R.refine(2, 1)
    assert R.pick(1) == 1                 # step 2 is refined once now
    R.start(0)
    assert R.pick(0) == 1                 # older than step 0
    R.steps[1].cache.live[:] = False      # nothing left to split in step 1
    R._changed(1)
    assert R.pick(0) == 0
    for s in R.steps:
        s.cache.live[:] = False
        R._changed(R.steps.index(s))
    assert R.pick(0) is None


@pytest.mark.parametrize(("name", "lookahead"), [("toy2d", 1), ("toy2d", 2), ("office", 1)])
def test_smallest_margin_equals_the_plain_bisection(monkeypatch, name, lookahead):
    """:meth:`Targets.min_clearance` decides several rounds per test, on the boxes the
    earliest of them had; on every step of a route it must give the value of the plain
    bisection, one round and one test at a time."""
    from hierlt.synth.targets import Targets

    path = Path(__file__).parents[2] / "problems" / f"{name}.yaml"
    problem = helpers.cached_problem(path).with_changes("synthesis", lookahead=lookahead)
    route = next(iter(helpers.cached_routes(path)[1].routes.values()))
    fast = Targets.min_clearance
    compared = []

    def plain(self, k, rlo, rhi):
        good, bad = 0.0, float(self.l3.ws.cell_size.max())
        act = np.arange(len(rlo))
        for _ in range(32):
            mid = (good + bad) / 2
            ok = self.ok(k, rlo[act], rhi[act], np.full(len(act), mid))
            if ok.all():
                good = mid
            else:
                bad, act = mid, act[~ok]
        return good + float(self.l3.margin[self.l3.axes].min())

    def both(self, k, rlo, rhi):
        got = fast(self, k, rlo, rhi)
        assert got == plain(self, k, rlo, rhi), k
        compared.append(got)
        return got

    monkeypatch.setattr(Targets, "min_clearance", both)
    res = refine_route(Layer3(problem), route)
    assert res.success and len(compared) == len(res.steps) and min(compared) > 0


@pytest.mark.parametrize(("batch", "extra"), [
    (2, []),                                          # more than a batch of its own
    (3, []),                                          # no room: the round's own boxes only
    (5, [(10, 2), (11, 2)]),                          # the rows' first uncached candidates, by row
    (6, [(10, 2), (11, 2), (12, 3)]),
    (7, [(10, 2), (11, 2), (12, 3), (11, 3)]),        # then the second ones
    (1024, [(10, 2), (11, 2), (12, 3), (11, 3)]),
])
def test_a_round_adds_each_rows_next_uncached_candidates_in_turn(monkeypatch, batch, extra):
    """_ahead_of_round on hand-made candidates: never the round's own input again, never a
    cached box, each row's first remaining candidate before any row's second, up to
    _BATCH pairs in all; the candidates are left as they were."""
    from types import SimpleNamespace

    from hierlt.synth import refine

    monkeypatch.setattr(refine, "_BATCH", batch)
    have = np.zeros((4, 13), dtype=bool)
    have[1, 10] = True                                # row 10's input 1 is cached
    step = SimpleNamespace(cache=SimpleNamespace(have=have))
    rows = np.array([7, 10, 11, 12])
    cand = np.array([[1, 1, 1, 1], [1, 1, 1, 0], [0, 1, 1, 1], [1, 0, 0, 1]], dtype=bool)
    before = cand.copy()
    idx, m = np.array([1, 2, 3]), np.array([0, 1, 0])
    r, u = refine._Refiner._ahead_of_round(None, step, cand, idx, rows, m)
    assert list(zip(r[:3].tolist(), u[:3].tolist(), strict=True)) == [(10, 0), (11, 1), (12, 0)]
    assert sorted(zip(r[3:].tolist(), u[3:].tolist(), strict=True)) == sorted(extra)
    np.testing.assert_array_equal(cand, before)


def _direct_flow(R, step, rows: np.ndarray, steps: int) -> np.ndarray:
    """The flow of the centres of a step's pending ``rows`` under every input, in one
    call: shape (len(rows) * M, n), each centre's inputs in U_a order."""
    M, ids = len(R.l3.inputs), step.cache.ids[rows]
    z = np.repeat((step.lower[ids] + step.upper[ids]) / 2, M, axis=0)
    u = np.concatenate([R.l3.inputs] * len(rows))
    d = np.repeat(R.l3.d_mid[None], len(z), axis=0)
    return R.l3.dynamics.flow(z, u, d, R.l3.problem.tau, steps)


@pytest.mark.parametrize("steps", [1, 8])
def test_centre_successors_are_the_flow_of_every_centre_under_every_input(monkeypatch, steps):
    """In chunks of a few rows (the last one partial, the inputs and D's middle cut from one
    tiling): each row's successors are the flow of its centre under each input, in U_a
    order, in the problem's point steps, as one direct call computes them."""
    from hierlt.synth import refine
    from hierlt.synth.refine import _Refiner

    monkeypatch.setattr(Layer3, "point_steps", steps)
    path = Path(__file__).parents[2] / "problems" / "toy2d.yaml"
    problem = helpers.cached_problem(path)
    cells = helpers.cached_routes(path)[1].routes["p1->p2"][:4]
    R = _Refiner(Layer3(problem), cells)
    M = len(R.l3.inputs)
    monkeypatch.setattr(refine, "_CHUNK", 3 * M)
    step = R.steps[0]
    step.split(R.l3.config.max_depth, R.l3.config.split)
    rows = np.arange(len(step.cache.ids))[::-1][:11]          # 11 rows: chunks of 3, 3, 3, 2
    got = R._centre_successors(step, rows)
    want = _direct_flow(R, step, rows, steps).reshape(len(rows), M, -1)
    np.testing.assert_array_equal(got, want)
    assert R.point_pairs == len(rows) * M


def test_point_steps_are_the_fewest_that_agree_with_twice_as_many():
    """x' = -k x over 0.12 s: with k = 0.5 one RK4 step is within a tenth of the point
    test's error (its error is k^5 t^5 / 120 x, about 6e-10 x); k = 1 needs 2 steps, k = 2
    needs 4; with k = 60, 4 steps are far from 8, so it keeps the most. The slowest input
    does not decide: every probe must agree. NaN never agrees."""
    from hierlt.dynamics import Dynamics
    from hierlt.synth.context import POINT_STEPS, point_steps

    dyn = Dynamics.from_expressions(["x"], ["k"], [], {"x": "-k*x"})
    box = np.array([-2.0]), np.array([2.0])
    assert point_steps(dyn, *box, np.array([[0.5], [0.25]]), np.zeros(0), 0.12) == 1
    assert point_steps(dyn, *box, np.array([[0.5], [60.0]]), np.zeros(0), 0.12) == POINT_STEPS
    assert point_steps(dyn, *box, np.array([[1.0]]), np.zeros(0), 0.12) == 2
    assert point_steps(dyn, *box, np.array([[2.0]]), np.zeros(0), 0.12) == 4

    class Undefined:
        def flow(self, z, u, d, t, steps):
            return np.full(z.shape, np.nan)

    assert point_steps(Undefined(), *box, np.array([[1.0]]), np.zeros(0), 0.12) == POINT_STEPS


def test_the_prefilters_points_are_within_the_point_tests_error():
    """On the 0.1 m maze (1 RK4 step over tau = 0.12 s) the nominal successors of a step's
    symbols, in the steps point_steps chose, are within the error that the point test
    allows of the flow in 256 steps."""
    from hierlt.synth.context import POINT_TOL
    from hierlt.synth.refine import _Refiner

    path = Path(__file__).parents[2] / "problems" / "maze_0.1.yaml"
    problem = helpers.cached_problem(path)
    cells = next(iter(helpers.cached_routes(path)[1].routes.values()))[:3]
    R = _Refiner(Layer3(problem), cells)
    assert R.l3.point_steps == 1
    step = R.steps[0]
    for _ in range(2):
        step.split(R.l3.config.max_depth, R.l3.config.split)
    rows = np.arange(len(step.cache.ids))
    got = R._centre_successors(step, rows).reshape(-1, R.l3.n)
    exact = _direct_flow(R, step, rows, 256)
    assert np.all(np.abs(got - exact) <= POINT_TOL * (1 + np.abs(exact)))
    assert np.abs(got - exact).max() > 0  # one step is not the 256-step flow


def test_the_memory_estimates_are_the_bytes_of_a_steps_arrays(line):
    """symbol_bytes and pending_bytes, which the memory budget multiplies by the children of
    a split, are exactly the bytes of a step's arrays after splits (_nbytes)."""
    from hierlt.synth.budget import _nbytes, pending_bytes, symbol_bytes
    from hierlt.synth.refine import _Refiner

    R = _Refiner(Layer3(line), np.array([[0], [1], [2], [3]]))
    step = R.steps[0]
    for _ in range(3):
        step.split(R.l3.config.max_depth, R.l3.config.split)
        n, M = R.l3.n, len(R.l3.inputs)
        pool = step.cache.lo.nbytes + step.cache.hi.nbytes
        assert _nbytes(step) == (step.size * symbol_bytes(n) + len(step.cache) * pending_bytes(n, M)
                                 + pool)
        assert pool == 0                                      # a split's children: no box yet
        rows = np.arange(len(step.cache))
        R._compute(step, rows, np.zeros(len(rows), dtype=np.int64))
        assert step.cache.lo.nbytes >= len(rows) * 8 * n     # the pool grew by their boxes


def test_the_reach_cache_keeps_its_boxes_when_its_pool_grows():
    """The pool of boxes doubles as it fills: every box stored before a growth is read back
    as it was, at its (input, row)."""
    from hierlt.synth.partition import PendingCache

    M, K, n = 3, 1500, 2
    cache = PendingCache.empty(np.arange(K), M, n)
    rng = np.random.default_rng(0)
    pairs = rng.permutation(M * K)
    m, rows = pairs % M, pairs // M
    lo = rng.normal(size=(M * K, n))
    for a, b in ((0, 700), (700, 1800), (1800, M * K)):   # grows past 1,024 and 2,048
        cache.store(m[a:b], rows[a:b], lo[a:b], lo[a:b] + 1.0)
    assert cache.count == M * K and cache.have.all()
    got_lo, got_hi = cache.boxes(m, rows)
    np.testing.assert_array_equal(got_lo, lo)
    np.testing.assert_array_equal(got_hi, lo + 1.0)


def test_the_reach_cache_counts_its_growth_and_indexes_any_size(monkeypatch):
    """growth is what the next store allocates (0 while the pool has room), and the route
    checks it against the memory budget before a chunk of reach boxes; past 2**31 (input,
    symbol) pairs the slots are int64."""
    from hierlt.synth import partition, refine
    from hierlt.synth.partition import PendingCache
    from hierlt.synth.refine import _Refiner

    cache = PendingCache.empty(np.arange(10), 4, 3)
    assert cache.slot.dtype == np.int32
    assert cache.growth(1) == 2 * 1024 * 3 * 8
    cache.store(np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64), np.zeros((1, 3)),
                np.ones((1, 3)))
    assert cache.growth(1023) == 0 and cache.growth(1024) == 2 * 2048 * 3 * 8
    assert partition._slots(2**16, 2**15) is np.int64
    path = Path(__file__).parents[2] / "problems" / "toy2d.yaml"
    problem = helpers.cached_problem(path)
    cells = helpers.cached_routes(path)[1].routes["p1->p2"][:3]
    R = _Refiner(Layer3(problem), cells)
    step = R.steps[0]
    rows = np.arange(len(step.cache))
    monkeypatch.setattr(refine, "rss_bytes", lambda: 10**9)
    R.max_memory = 10**9 + step.cache.growth(len(rows)) - 1      # one byte short of the pool
    with pytest.raises(refine._Stop, match="memory budget"):
        R._compute(step, rows, np.zeros(len(rows), dtype=np.int64))
    assert step.cache.count == 0
    R.max_memory += 1
    R._compute(step, rows, np.zeros(len(rows), dtype=np.int64))
    assert step.cache.count == len(rows)
