"""Layer 1: S_Pi construction, the product with ∅ chains, the optimal lasso, the office plan."""

from __future__ import annotations

import pytest

from hierlt.errors import InputError, NoRoute, Unsatisfiable
from hierlt.ltl import Buchi, Guard, available_backends, holds, parse, translate
from hierlt.planning import (
    EMPTY,
    RoiEdge,
    RoiSystem,
    build_roi_system,
    observed_cells,
    observed_word,
    plan,
)
from hierlt.routing import Grid, all_region_routes

OFFICE_FORMULA = "G F p2 & G F p4 & F p3 & (!p3 U p4)"
OFFICE_EXCLUDE = [["p1", "p3"], ["p1", "p4"]]


def cube(*pos: str, neg: tuple[str, ...] = ()) -> Guard:
    return Guard(((frozenset(pos), frozenset(neg)),))


def office_automaton() -> Buchi:
    """Hand-made NBA for the office formula: 0 wait p4 (no p3 before), 1 wait p3,
    2 wait p2, 3 wait p4, 4 accepting (p2 then p4 seen)."""
    edges = [
        (0, cube("p4"), 1), (0, cube(neg=("p3", "p4")), 0),
        (1, cube("p3"), 2), (1, cube(neg=("p3",)), 1),
        (2, cube("p2"), 3), (2, cube(neg=("p2",)), 2),
        (3, cube("p4"), 4), (3, cube(neg=("p4",)), 3),
        (4, cube("p2"), 3), (4, cube(neg=("p2",)), 2),
    ]
    return Buchi(("p2", "p3", "p4"), 5, 0, frozenset({4}), tuple(edges))


@pytest.fixture(scope="module")
def office(office_grid):
    grid, regions = office_grid
    routes = all_region_routes(grid, regions)
    roi = build_roi_system(regions, routes, "all", OFFICE_EXCLUDE, grid=grid)
    return grid, regions, routes, roi


def fake_routes(roi: RoiSystem) -> dict[tuple[str, str], tuple]:
    """Routes of the right length for an abstract S_Pi (cells are placeholders)."""
    return {(e.src, e.dst): (e.src,) + tuple((e.src, e.dst, k) for k in range(e.gap)) + (e.dst,)
            for e in roi.edges}


def automata() -> list:
    return [pytest.param(office_automaton(), id="hand-made")] + [
        pytest.param(translate(OFFICE_FORMULA, backend=backend), id=backend)
        for backend in available_backends()
    ]


# --------------------------------------------------------------------------- office


@pytest.mark.parametrize("buchi", automata())
def test_office_plan_paper(office, buchi):
    """beta = 10 (P-MAS-TG's default) gives the paper's plan p1 p2 p4 p3 (p2 p4)^ω."""
    _, _, routes, roi = office
    p = plan(buchi, roi, "p1", beta=10.0)
    assert p.prefix == ("p1", "p2", "p4", "p3")
    assert p.suffix == ("p2", "p4")
    assert (p.prefix_cost, p.suffix_cost, p.cost) == (12 + 17 + 22 + 19, 17 + 17, 70 + 340)
    assert p.pairs == (("p1", "p2"), ("p2", "p4"), ("p4", "p3"), ("p3", "p2"), ("p4", "p2"))
    pre, loop = observed_word(p, routes)
    assert (len(pre), len(loop)) == (p.prefix_cost, p.suffix_cost)  # one letter per step
    assert holds(parse(OFFICE_FORMULA), pre, loop)
    assert buchi.accepts(pre, loop)


@pytest.mark.parametrize("buchi", automata())
def test_office_plan_beta_one(office, buchi):
    """beta = 1: looping through p3 (12 + 58 = 70) beats the paper's plan (70 + 34 = 104)."""
    _, _, routes, roi = office
    p = plan(buchi, roi, "p1")
    assert (p.prefix, p.suffix) == (("p1",), ("p2", "p4", "p3"))
    assert (p.prefix_cost, p.suffix_cost, p.cost) == (12, 17 + 22 + 19, 70)
    assert p.pairs == (("p1", "p2"), ("p2", "p4"), ("p4", "p3"), ("p3", "p2"))
    assert holds(parse(OFFICE_FORMULA), *observed_word(p, routes))
    # never worse than the P-MAS-TG product optimum (104 with the builtin automaton,
    # 107 with Spot's), which depends on the automaton
    assert p.cost <= 104


def test_office_roi_system(office):
    _, _, _, roi = office
    pairs = {(e.src, e.dst) for e in roi.edges}
    assert len(pairs) == 12 - 4
    assert not pairs & {("p1", "p3"), ("p3", "p1"), ("p1", "p4"), ("p4", "p1")}
    assert roi.edge("p2", "p4") == RoiEdge("p2", "p4", 17.0, 16)
    assert roi.dropped == () and roi.unreachable == ()


def test_office_observed_cells_follow_routes(office):
    _, regions, routes, roi = office
    p = plan(office_automaton(), roi, "p1", beta=10.0)
    pre_c, loop_c = observed_cells(p, routes)
    pre_w, loop_w = observed_word(p, routes)
    assert (len(pre_c), len(loop_c)) == (len(pre_w), len(loop_w))
    cell_of = {c: frozenset({r}) for r, c in regions.items()}
    assert [cell_of.get(c, EMPTY) for c in pre_c + loop_c] == list(pre_w + loop_w)
    assert pre_c[0] == regions["p1"] and loop_c[0] == regions["p2"]
    hop = routes[("p3", "p2")]
    assert pre_c[-len(hop) + 1:] == hop[:-1]
    assert loop_c == routes[("p2", "p4")][:-1] + routes[("p4", "p2")][:-1]


# --------------------------------------------------------------------------- S_Pi

def line_routes(names, blocked=()):
    """Regions on a line, cell k for names[k]; routes of |i-j| steps, None if blocked."""
    out = {}
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            if (a, b) in blocked:
                out[(a, b)] = None
            else:
                step = 1 if j >= i else -1
                cells = tuple((k,) for k in range(i, j + step, step)) if i != j else ((i,), (i,))
                out[(a, b)] = cells
    return out


def test_all_drops_and_reports_unroutable_pairs():
    routes = line_routes("abc", blocked={("a", "c"), ("c", "a")})
    roi = build_roi_system("abc", routes, "all")
    assert roi.dropped == (("a", "c"), ("c", "a")) == roi.unreachable
    assert {(e.src, e.dst) for e in roi.edges} == {("a", "b"), ("b", "a"), ("b", "c"), ("c", "b")}
    assert roi.edge("a", "b") == RoiEdge("a", "b", 1.0, 0)


def test_auto_keeps_routable_pairs_without_reporting():
    routes = line_routes("abc", blocked={("a", "c")})
    roi = build_roi_system("abc", routes, "auto")
    assert roi.dropped == () and roi.unreachable == (("a", "c"),)
    assert len(roi.edges) == 5 and roi.edge("c", "a") == RoiEdge("c", "a", 2.0, 1)


def test_exclude_directed_and_undirected():
    routes = line_routes("abc")
    both = build_roi_system("abc", routes, "all", [["a", "c"]])
    one = build_roi_system("abc", routes, "all", [["a", "c"]], directed=True)
    assert both.edge("a", "c") is None and both.edge("c", "a") is None
    assert one.edge("a", "c") is None and one.edge("c", "a") is not None


def test_explicit_transitions_and_stays():
    routes = line_routes("abc")
    und = build_roi_system("abc", routes, [["a", "b"], ["b", "b"]])
    assert {(e.src, e.dst) for e in und.edges} == {("a", "b"), ("b", "a"), ("b", "b")}
    assert und.edge("b", "b") == RoiEdge("b", "b", 1.0, 0)
    d = build_roi_system("abc", routes, [["a", "b"]], directed=True)
    assert [(e.src, e.dst) for e in d.edges] == [("a", "b")]
    assert build_roi_system("abc", routes, "all").edge("b", "b") is None  # no stays in "all"


def test_explicit_unroutable_pairs_raise_naming_them():
    routes = line_routes("abc", blocked={("a", "c"), ("c", "a"), ("b", "c")})
    with pytest.raises(NoRoute, match=r"a -> c, .*c -> a"):
        build_roi_system("abc", routes, [["a", "c"], ["a", "b"]])
    with pytest.raises(NoRoute, match=r"b -> c"):
        build_roi_system("abc", routes, [["b", "c"]], directed=True)


@pytest.mark.parametrize("transitions, exclude, match", [
    ("some", (), "transitions must be"),
    ([["a", "z"]], (), "'z' is not a region"),
    ([["a"]], (), "expected a pair"),
    ("all", [["q", "a"]], "exclude: 'q'"),
], ids=["bad-keyword", "unknown-region", "not-a-pair", "unknown-exclude"])
def test_bad_transitions_spec(transitions, exclude, match):
    with pytest.raises(InputError, match=match):
        build_roi_system("abc", line_routes("abc"), transitions, exclude)


def test_weights_use_grid_penalty():
    grid = Grid((3, 2), frozenset({(1, 1)}), obstacle_penalty=0.5)
    regions = {"a": (0, 0), "b": (2, 0)}
    routes = all_region_routes(grid, regions)
    roi = build_roi_system(regions, routes, "all", grid=grid)
    # enters (1, 0), which touches the obstacle (1.5), then (2, 0), which does not (1)
    assert roi.edge("a", "b") == RoiEdge("a", "b", 2.5, 1)


def test_roi_system_validation():
    with pytest.raises(InputError, match="unknown region"):
        RoiSystem(("a",), (RoiEdge("a", "b", 1, 0),))
    with pytest.raises(InputError, match="twice"):
        RoiSystem(("a", "b"), (RoiEdge("a", "b", 1, 0), RoiEdge("a", "b", 2, 0)))
    with pytest.raises(InputError, match="weight"):
        RoiSystem(("a", "b"), (RoiEdge("a", "b", -1, 0),))


# --------------------------------------------------------------------------- plan


def two_regions(gap_ab: int, gap_ba: int, w: float = 1.0) -> RoiSystem:
    return RoiSystem(("a", "b"), (RoiEdge("a", "b", w, gap_ab), RoiEdge("b", "a", w, gap_ba)))


def test_next_operator_sees_the_empty_cells():
    """a & X b: holds only when the a -> b route has no intermediate cell."""
    buchi = translate("a & X b & G F a")
    assert plan(buchi, two_regions(0, 0), "a").prefix == ("a",)
    with pytest.raises(Unsatisfiable, match="no accepting lasso from a"):
        plan(buchi, two_regions(1, 0), "a")


def test_acceptance_inside_an_empty_chain():
    """G F (!a & !b) is accepted only through intermediate cells."""
    buchi = translate("G F (!a & !b)")
    with pytest.raises(Unsatisfiable):
        plan(buchi, two_regions(0, 0), "a")
    p = plan(buchi, two_regions(0, 2), "a")
    assert (p.prefix, p.suffix) == (("a",), ("b", "a"))
    # hand-made: the only accepting state is entered on ∅ and left on the next letter
    hand = Buchi(("a", "b"), 2, 0, frozenset({1}),
                 ((0, cube(neg=("a", "b")), 1), (0, Guard.true(), 0), (1, Guard.true(), 0)))
    p = plan(hand, two_regions(0, 1), "a")
    assert (p.prefix, p.suffix, p.cost) == (("a",), ("b", "a"), 3.0)


def test_purely_periodic_plan_keeps_start_in_prefix():
    p = plan(translate("G F a & G F b"), two_regions(0, 0, w=2.0), "a")
    assert (p.prefix, p.suffix) == (("a",), ("b", "a"))
    assert (p.prefix_cost, p.suffix_cost, p.cost) == (2.0, 4.0, 6.0)
    assert p.pairs == (("a", "b"), ("b", "a")) and p.path == ("a", "b", "a", "b")


def test_stay_self_loop():
    roi = RoiSystem(("a", "b"), (RoiEdge("a", "b", 5.0, 4), RoiEdge("b", "b", 1.0, 0)))
    p = plan(translate("F G b"), roi, "a")
    assert (p.prefix, p.suffix, p.cost) == (("a",), ("b",), 6.0)
    assert p.pairs == (("a", "b"), ("b", "b"))
    pre, loop = observed_word(p, fake_routes(roi))
    assert pre == (frozenset({"a"}),) + (EMPTY,) * 4 and loop == (frozenset({"b"}),)


def test_tie_break_is_lexicographic_and_order_independent():
    """Visiting b or c forever costs the same: the name order decides, not the listing order."""
    edges = [RoiEdge(x, y, 1.0, 0) for x in "abc" for y in "abc" if x != y]
    buchi = translate("G F (b | c)")
    p1 = plan(buchi, RoiSystem(("a", "b", "c"), tuple(edges)), "a")
    p2 = plan(buchi, RoiSystem(("c", "b", "a"), tuple(reversed(edges))), "a")
    assert p1 == p2
    # loops b-a-b and b-c-b cost the same; (a, b, a) < (a, b, c)
    assert (p1.prefix, p1.suffix) == (("a",), ("b", "a"))


def test_cheaper_suffix_wins_at_equal_cost():
    # a -> b -> b ... (prefix 4, loop 1) vs a -> c -> c ... (prefix 1, loop 4): both 5
    roi = RoiSystem(("a", "b", "c"), (RoiEdge("a", "b", 4.0, 0), RoiEdge("b", "b", 1.0, 0),
                                      RoiEdge("a", "c", 1.0, 0), RoiEdge("c", "c", 4.0, 0)))
    p = plan(translate("F G (b | c)"), roi, "a")
    assert p.cost == 5.0 and p.suffix == ("b",)
    p = plan(translate("F G (b | c)"), roi, "a", beta=2.0)
    assert p.cost == 6.0 and p.suffix == ("b",)
    p = plan(translate("F G (b | c)"), roi, "a", beta=0.5)
    assert p.cost == 3.0 and p.suffix == ("c",)


def test_plan_errors():
    roi = two_regions(0, 0)
    buchi = translate("G F a")
    with pytest.raises(InputError, match="start"):
        plan(buchi, roi, "z")
    with pytest.raises(InputError, match="beta"):
        plan(buchi, roi, "a", beta=-1.0)
    with pytest.raises(Unsatisfiable):
        plan(translate("G F c"), roi, "a")
    with pytest.raises(Unsatisfiable):
        plan(buchi, RoiSystem(("a", "b"), ()), "a")          # no transition at all
    with pytest.raises(Unsatisfiable):
        plan(translate("b"), roi, "a")                          # first letter is {a}


def test_observed_word_needs_the_routes():
    p = plan(translate("G F b"), two_regions(0, 0), "a")
    with pytest.raises(InputError, match="a -> b"):
        observed_word(p, {})


# ---------------------------------------------------------------------------
# Terminal stays (plain reach-avoid) and cost overflow
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("backend", available_backends())
@pytest.mark.parametrize("transitions", ["all", "auto"])
def test_reach_ends_in_a_terminal_stay(office, backend, transitions):
    grid, regions, routes, _ = office
    roi = build_roi_system(regions, routes, transitions, grid=grid)
    assert {e.src for e in roi.terminal} == set(regions)
    assert not any(e.src == e.dst for e in roi.edges)       # not S_Pi edges
    p = plan(translate("F p3", backend=backend), roi, "p1", 10)
    assert (p.prefix, p.suffix) == (("p1",), ("p3",))        # not the round trip (p3 p1)
    assert p.pairs[-1] == ("p3", "p3") and p.suffix_cost == 1
    assert holds(parse("F p3"), *observed_word(p, routes))
    p = plan(translate("G p1", backend=backend), roi, "p1")  # stay where it starts
    assert (p.prefix, p.suffix, p.cost) == (("p1",), ("p1",), 2)


@pytest.mark.parametrize("buchi", automata())
def test_office_plan_unchanged_by_terminal_stays(office, buchi):
    _, _, _, roi = office
    assert roi.terminal
    p = plan(buchi, roi, "p1", 10)
    assert (p.prefix, p.suffix) == (("p1", "p2", "p4", "p3"), ("p2", "p4"))


def test_explicit_transitions_have_no_terminal_stays(office):
    grid, regions, routes, _ = office
    roi = build_roi_system(regions, routes, [["p1", "p3"]], grid=grid)
    assert roi.terminal == ()
    p = plan(translate("F p3", backend="builtin"), roi, "p1")
    assert (p.prefix, p.suffix) == (("p1",), ("p3", "p1"))     # the listed edges only


def test_terminal_stay_is_validated():
    with pytest.raises(InputError, match="terminal stay"):
        RoiSystem(("a", "b"), (), terminal=(RoiEdge("a", "b", 1.0, 0),))
    with pytest.raises(InputError, match="terminal stay"):
        RoiSystem(("a",), (RoiEdge("a", "a", 1.0, 0),), terminal=(RoiEdge("a", "a", 1.0, 0),))


def test_huge_beta_is_an_input_error_not_a_crash(office):
    _, _, _, roi = office
    buchi = translate(OFFICE_FORMULA, backend="builtin")
    assert plan(buchi, roi, "p1", 1e300).cost > 1e300
    with pytest.raises(InputError, match="does not fit a float"):
        plan(buchi, roi, "p1", 1e308)
