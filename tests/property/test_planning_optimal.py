"""Property tests of layers 1 and 2 against brute force.

Layer 1: on small random S_Pi (weights, ∅-chain lengths, stays) and small random
Büchi automata (hand-built or translated from random formulas), every lasso
``u · w^ω`` with ``|u|, |w| <= BOUND`` is enumerated and checked letter by
letter, independently of the planner's product. The plan must be accepted,
must never be worse than the P-MAS-TG product optimum, and must equal the
brute-force optimum (cost and tie-break) when it fits the bound.

Layer 2: routes are valid S_P paths, cost the sum of their edge weights, are
cheapest, and are the lexicographically least cheapest path.
"""

from __future__ import annotations

import math
from fractions import Fraction

import networkx as nx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hierlt.errors import NoRoute, Unsatisfiable
from hierlt.ltl import Buchi, Guard, available_backends, holds, parse, translate
from hierlt.planning import EMPTY, RoiEdge, RoiSystem, observed_word, plan
from hierlt.routing import Grid, all_region_routes, route, route_cost

BOUND = 4
SETTINGS = settings(max_examples=100, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])
#: For the translated formulas (each example translates and plans: about 0.1 s).
SETTINGS_FEW = settings(SETTINGS, max_examples=50)

# --------------------------------------------------------------------------- strategies


@st.composite
def roi_systems(draw) -> RoiSystem:
    names = tuple(f"r{i}" for i in range(draw(st.integers(2, 4))))
    edges = []
    for a in names:
        for b in names:
            if draw(st.floats(0, 1)) < (0.25 if a == b else 0.6):
                weight = draw(st.sampled_from([1.0, 2.0, 3.0, 4.0, 1.5]))
                edges.append(RoiEdge(a, b, weight, draw(st.integers(0, 2))))
    return RoiSystem(names, tuple(edges))


def guards(names: tuple[str, ...]):
    lits = st.sampled_from(names)
    return st.one_of(
        st.just(Guard.true()),
        st.just(Guard.true()),
        lits.map(Guard.literal),
        lits.map(lambda a: Guard.literal(a, positive=False)),
        st.just(Guard(((frozenset(), frozenset(names)),))),        # the empty letter only
    )


@st.composite
def automata(draw, names: tuple[str, ...]) -> Buchi:
    n = draw(st.integers(1, 4))
    edges = [(q, draw(guards(names)), r) for q in range(n) for r in range(n)
             if draw(st.integers(0, 2)) > 0]
    acc = frozenset(q for q in range(n) if draw(st.booleans())) or frozenset({n - 1})
    return Buchi(names, n, 0, acc, tuple(edges))


@st.composite
def formulas(draw, names: tuple[str, ...], depth: int = 3) -> str:
    if depth == 0 or draw(st.integers(0, 3)) == 0:
        return draw(st.sampled_from([*names, "true"]))
    op = draw(st.sampled_from(["!", "X", "F", "G", "GF", "FG", "&", "|", "U", "R"]))
    sub = draw(formulas(names, depth - 1))
    if op in ("!", "X", "F", "G"):
        return f"{op}({sub})"
    if op in ("GF", "FG"):
        return f"{op[0]} {op[1]}({sub})"
    return f"({sub}) {op} ({draw(formulas(names, depth - 1))})"


# --------------------------------------------------------------------------- brute force


def _read(buchi: Buchi, states: dict[int, bool], letter: frozenset[str]) -> dict[int, bool]:
    out: dict[int, bool] = {}
    for q, f in states.items():
        for r in buchi.successors(q, letter):
            out[r] = out.get(r, False) or f or r in buchi.accepting
    return out


def _hop(buchi, roi, states, a, b):
    for _ in range(roi.edge(a, b).gap):
        states = _read(buchi, states, EMPTY)
    return _read(buchi, states, frozenset({b}))


def _closure(succ: dict[int, set[int]]) -> dict[int, set[int]]:
    """Nodes reachable in one or more steps."""
    reach = {q: set(s) for q, s in succ.items()}
    changed = True
    while changed:
        changed = False
        for q in reach:
            new = reach[q].union(*(reach[r] for r in reach[q]))
            if new != reach[q]:
                reach[q], changed = new, True
    return reach


def _laps(buchi: Buchi, roi: RoiSystem, loop: tuple[str, ...]) -> dict[int, dict[int, bool]]:
    """State at loop[0] -> states after one lap -> whether acceptance was visited."""
    closed = loop + loop[:1]
    lap = {}
    for q in range(buchi.n_states):
        states = {q: False}
        for a, b in zip(closed, closed[1:]):
            states = _hop(buchi, roi, states, a, b)
        lap[q] = states
    return lap


def _good_starts(lap: dict[int, dict[int, bool]]) -> set[int]:
    """States from which the lap graph reaches a cycle through a flagged lap."""
    reach = _closure({q: set(lap[q]) for q in lap})
    hot = {q for q in lap for r, f in lap[q].items() if f and q in reach[r]}
    return {q for q in lap if hot & (reach[q] | {q})}


def _walks(roi: RoiSystem, first: str, bound: int):
    stack = [(first,)]
    while stack:
        w = stack.pop()
        yield w
        if len(w) < bound:
            stack += [w + (e.dst,) for e in roi.successors(w[-1])]


def brute_force(buchi: Buchi, roi: RoiSystem, start: str, beta: float):
    """Best (cost, suffix cost, |prefix|, |suffix|, names) over all bounded lassos,
    and the best P-MAS-TG cost (loop closed by the automaton in one lap)."""
    weight = {(e.src, e.dst): Fraction(repr(e.weight)) for e in roi.edges}
    b = Fraction(repr(beta))

    def cost(seq):
        return sum((weight[ab] for ab in zip(seq, seq[1:])), Fraction(0))

    loops: dict[str, list] = {r: [] for r in roi.regions}
    for r in roi.regions:
        for w in _walks(roi, r, BOUND):
            if roi.edge(w[-1], w[0]) is not None:
                lap = _laps(buchi, roi, w)
                loops[r].append((w, cost(w + w[:1]), _good_starts(lap),
                                 {q for q in lap if lap[q].get(q)}))
    best = best_product = None
    for u in _walks(roi, start, BOUND):
        states = {q: False for q in buchi.successors(buchi.initial, frozenset({start}))}
        for x, y in zip(u, u[1:]):
            states = _hop(buchi, roi, states, x, y)
        cu = cost(u)
        for e in roi.successors(u[-1]):
            here = set(_hop(buchi, roi, states, u[-1], e.dst))
            pc = cu + weight[(u[-1], e.dst)]
            for w, sc, good, one_lap in loops[e.dst]:
                total = pc + b * sc
                if here & good:
                    key = (total, sc, len(u), len(w), u + w)
                    best = key if best is None or key < best else best
                if here & one_lap and (best_product is None or total < best_product):
                    best_product = total
    return best, best_product


def fake_routes(roi: RoiSystem):
    return {(e.src, e.dst): (e.src,) + (e.dst,) * e.gap + (e.dst,) for e in roi.edges}


# --------------------------------------------------------------------------- layer 1


def check_against_brute_force(buchi: Buchi, roi: RoiSystem, beta: float) -> None:
    best, best_product = brute_force(buchi, roi, "r0", beta)
    try:
        p = plan(buchi, roi, "r0", beta)
    except Unsatisfiable:
        assert best is None, f"planner found no lasso, brute force found {best}"
        return
    pre, loop = observed_word(p, fake_routes(roi))
    assert buchi.accepts(pre, loop)
    assert p.suffix[0] in {e.dst for e in roi.successors(p.prefix[-1])}
    assert math.isclose(p.cost, p.prefix_cost + beta * p.suffix_cost)
    if best_product is not None:        # never worse than the P-MAS-TG product optimum
        assert p.cost <= best_product + 1e-9
    # Region-level optimality is claimed only where the plan itself fits the bound; the
    # planner guarantees the product-level (P-MAS-TG) optimum above. A region lasso whose
    # automaton run needs several laps of the suffix can be cheaper (see the README).
    if len(p.prefix) <= BOUND and len(p.suffix) <= BOUND:
        assert best is not None
        assert (float(best[0]), best[4]) == (p.cost, p.prefix + p.suffix)


@SETTINGS
@given(st.data())
def test_plan_is_optimal_on_random_automata(data):
    roi = data.draw(roi_systems())
    buchi = data.draw(automata(roi.regions))
    beta = data.draw(st.sampled_from([1.0, 2.0, 0.5, 10.0, 0.0]))
    check_against_brute_force(buchi, roi, beta)


@SETTINGS_FEW
@given(st.data())
def test_plan_is_optimal_on_translated_formulas(data):
    roi = data.draw(roi_systems())
    text = data.draw(formulas(roi.regions))
    backend = data.draw(st.sampled_from(available_backends()))
    buchi = translate(text, backend=backend)
    beta = data.draw(st.sampled_from([1.0, 2.0, 0.5, 10.0]))
    check_against_brute_force(buchi, roi, beta)
    try:
        p = plan(buchi, roi, "r0", beta)
    except Unsatisfiable:
        return
    assert holds(parse(text), *observed_word(p, fake_routes(roi))), text


@pytest.mark.parametrize("order", ["given", "reversed"])
def test_plan_does_not_depend_on_listing_order(order):
    edges = [RoiEdge(a, b, 1.0, (ord(a[1]) + ord(b[1])) % 2) for a in ("r0", "r1", "r2")
             for b in ("r0", "r1", "r2")]
    names = ("r0", "r1", "r2")
    if order == "reversed":
        edges, names = edges[::-1], names[::-1]
    p = plan(translate("G F r1 & G F r2"), RoiSystem(names, tuple(edges)), "r0")
    assert (p.prefix, p.suffix) == (("r0",), ("r1", "r2"))


# --------------------------------------------------------------------------- layer 2


@st.composite
def grids(draw):
    cells = (draw(st.integers(1, 6)), draw(st.integers(1, 6)))
    all_cells = [(x, y) for x in range(cells[0]) for y in range(cells[1])]
    obstacles = frozenset(c for c in all_cells if draw(st.integers(0, 3)) == 0)
    free = [c for c in all_cells if c not in obstacles]
    if not free:
        obstacles = frozenset(all_cells[1:])
        free = all_cells[:1]
    penalty = draw(st.sampled_from([0.0, 0.5, 0.25, 1.0, 0.1]))
    return Grid(cells, obstacles, penalty), free


@SETTINGS
@given(st.data())
def test_routes_are_cheapest_valid_paths(data):
    grid, free = data.draw(grids())
    src, dst = data.draw(st.sampled_from(free)), data.draw(st.sampled_from(free))
    g = grid.graph()
    try:
        r = route(grid, src, dst)
    except NoRoute:
        assert not nx.has_path(g, src, dst)
        return
    assert r[0] == src and r[-1] == dst
    assert all(g.has_edge(u, v) for u, v in zip(r, r[1:]))               # a path of S_P
    weights = sum(g[u][v]["weight"] for u, v in zip(r, r[1:]))
    assert math.isclose(route_cost(grid, r), weights)
    if src != dst:
        assert len(set(r)) == len(r)
        assert math.isclose(route_cost(grid, r), nx.shortest_path_length(g, src, dst, "weight"))
        if grid.obstacle_penalty != 0.1:    # exact float ties: compare with all shortest paths
            assert r == min(tuple(p) for p in nx.all_shortest_paths(g, src, dst, "weight"))


@SETTINGS
@given(st.data())
def test_region_routes_avoid_other_regions(data):
    grid, free = data.draw(grids())
    cells = data.draw(st.lists(st.sampled_from(free), min_size=1, max_size=4, unique=True))
    regions = {f"r{i}": c for i, c in enumerate(cells)}
    routes = all_region_routes(grid, regions)
    for (a, b), r in routes.items():
        others = frozenset(regions.values()) - {regions[a], regions[b]}
        try:
            expected = route(grid, regions[a], regions[b], avoid=others)
        except NoRoute:
            expected = None
        assert r == expected
        if r is not None:
            assert set(r[1:-1]).isdisjoint(regions.values())
