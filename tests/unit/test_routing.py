"""Layer 2: S_P, shortest routes, tie-breaking and errors (office map and small grids)."""

from __future__ import annotations

import itertools
import random

import networkx as nx
import pytest

from hierlt.errors import InputError, NoRoute
from hierlt.routing import (
    Grid,
    all_region_routes,
    alternative_routes,
    iter_alternatives,
    route,
    route_cost,
)


@pytest.fixture(scope="module")
def office(office_grid):
    return office_grid


def is_path(grid: Grid, r) -> bool:
    return len(r) >= 2 and all(grid.is_free(c) for c in r) and all(
        sum(abs(a - b) for a, b in zip(u, v, strict=True)) <= 1 for u, v in zip(r, r[1:])
    )


def test_office_regions_parsed(office, office_map):
    grid, regions = office
    assert regions == {"p1": (4, 1), "p2": (14, 1), "p3": (4, 10), "p4": (14, 10)}
    assert len(grid.obstacles) == office_map.count("#") == 19 + 18 + 7
    assert {(9, 2), (12, 4), (6, 7), (16, 7)}.isdisjoint(grid.obstacles)  # the doors


@pytest.mark.parametrize("pair, steps", [
    (("p1", "p2"), 12), (("p2", "p4"), 17), (("p4", "p3"), 22), (("p3", "p2"), 19),
    (("p4", "p2"), 17), (("p1", "p3"), 25), (("p1", "p4"), 23), (("p3", "p4"), 22),
], ids=lambda v: "-".join(v) if isinstance(v, tuple) else str(v))
def test_office_routes_avoid_walls_and_regions(office, pair, steps):
    grid, regions = office
    routes = all_region_routes(grid, regions)
    r = routes[pair]
    assert r[0] == regions[pair[0]] and r[-1] == regions[pair[1]]
    assert is_path(grid, r)
    assert len(r) - 1 == steps == route_cost(grid, r)
    assert set(r[1:-1]).isdisjoint(regions.values())
    # equals the single-pair call with the other regions avoided
    assert r == route(grid, r[0], r[-1], avoid=frozenset(regions.values()))


def test_office_door_p1_p2(office):
    grid, regions = office
    r = route(grid, regions["p1"], regions["p2"])
    assert (9, 2) in r  # the only door between rooms 1 and 2


def test_all_region_routes_keys_and_stays(office):
    grid, regions = office
    routes = all_region_routes(grid, regions)
    assert list(routes) == [(a, b) for a in regions for b in regions]
    for a, c in regions.items():
        assert routes[(a, a)] == (c, c)


def test_stay_route_and_cost():
    grid = Grid((3, 3), frozenset({(1, 1)}), obstacle_penalty=0.5)
    assert route(grid, (0, 0), (0, 0)) == ((0, 0), (0, 0))
    assert route_cost(grid, ((0, 0), (0, 0))) == 1.0
    assert route_cost(grid, ((0, 1), (0, 1))) == 1.5   # (0, 1) touches the obstacle


def test_lexicographic_tie_break_matches_brute_force():
    grid = Grid((4, 4), frozenset({(1, 1), (2, 2)}))
    g = grid.graph()
    for src, dst in itertools.permutations([(0, 0), (3, 3), (0, 3), (3, 0), (2, 1)], 2):
        best = min(tuple(p) for p in nx.all_shortest_paths(g, src, dst))
        assert route(grid, src, dst) == best


def test_determinism_under_reordered_inputs(office):
    grid, regions = office
    obstacles = sorted(grid.obstacles)
    random.Random(1).shuffle(obstacles)
    grid2 = Grid(grid.cells, frozenset(obstacles))
    reordered = dict(reversed(list(regions.items())))
    a = all_region_routes(grid, regions)
    b = all_region_routes(grid2, reordered)
    assert a == b
    assert [route(grid, (0, 0), (19, 11)) for _ in range(3)] == [route(grid2, (0, 0), (19, 11))] * 3


def test_no_route_names_the_pair():
    grid = Grid((5, 1), frozenset({(2, 0)}))
    with pytest.raises(NoRoute, match=r"\(0, 0\) to \(4, 0\)"):
        route(grid, (0, 0), (4, 0))
    routes = all_region_routes(grid, {"a": (0, 0), "b": (4, 0)})
    assert routes[("a", "b")] is None and routes[("b", "a")] is None


def test_avoided_cell_blocks_but_ends_allowed():
    grid = Grid((3, 1))
    assert route(grid, (0, 0), (2, 0), avoid=frozenset({(0, 0), (2, 0)})) == ((0, 0), (1, 0), (2, 0))
    with pytest.raises(NoRoute):
        route(grid, (0, 0), (2, 0), avoid=frozenset({(1, 0)}))
    routes = all_region_routes(grid, {"a": (0, 0), "m": (1, 0), "b": (2, 0)})
    assert routes[("a", "b")] is None and routes[("a", "m")] == ((0, 0), (1, 0))


@pytest.mark.parametrize("kwargs, match", [
    (dict(cells=(0, 3)), "positive"),
    (dict(cells=(3, 3), obstacles=frozenset({(3, 0)})), "outside"),
    (dict(cells=(3, 3), obstacle_penalty=-1.0), "penalty"),
    (dict(cells=(3, 3), obstacle_penalty=float("nan")), "penalty"),
], ids=["size", "obstacle", "negative-penalty", "nan-penalty"])
def test_bad_grid(kwargs, match):
    with pytest.raises(InputError, match=match):
        Grid(**kwargs)


def test_bad_cells():
    grid = Grid((3, 3), frozenset({(1, 1)}))
    with pytest.raises(InputError, match="obstacle"):
        route(grid, (1, 1), (0, 0))
    with pytest.raises(InputError, match="outside"):
        route(grid, (0, 0), (5, 0))
    with pytest.raises(InputError, match="share"):
        all_region_routes(grid, {"a": (0, 0), "b": (0, 0)})
    with pytest.raises(InputError, match="not a move"):
        route_cost(grid, ((0, 0), (0, 2)))
    with pytest.raises(InputError, match="at least 2"):
        route_cost(grid, ((0, 0),))


def test_graph_weights_and_self_loops():
    grid = Grid((3, 2), frozenset({(1, 0)}), obstacle_penalty=0.25)
    g = grid.graph()
    assert g is grid.graph()  # cached
    assert set(g.nodes) == {(0, 0), (0, 1), (1, 1), (2, 0), (2, 1)}
    assert g.has_edge((0, 0), (0, 0)) and not g.has_edge((0, 0), (1, 0))
    assert g[(0, 1)][(0, 0)]["weight"] == 1.25   # (0, 0) touches the obstacle
    assert g[(0, 0)][(0, 1)]["weight"] == 1.0    # (0, 1) does not (diagonal is no facet)
    assert g[(0, 1)][(1, 1)]["weight"] == 1.25


def test_penalty_prefers_cells_away_from_walls():
    # a 5x3 room with an obstacle in the middle of the bottom row
    grid0 = Grid((5, 3), frozenset({(2, 0)}))
    grid1 = Grid((5, 3), frozenset({(2, 0)}), obstacle_penalty=10.0)
    r0 = route(grid0, (1, 1), (3, 1))
    r1 = route(grid1, (1, 1), (3, 1))
    assert r0 == ((1, 1), (2, 1), (3, 1))           # cheapest in steps: next to the obstacle
    assert r1 == ((1, 1), (1, 2), (2, 2), (3, 2), (3, 1))
    assert route_cost(grid1, r1) < route_cost(grid1, r0)
    assert route_cost(grid1, r1) == pytest.approx(
        sum(grid1.graph()[u][v]["weight"] for u, v in zip(r1, r1[1:])))


def test_alternative_routes(office):
    grid, regions = office
    avoid = frozenset(regions.values())
    alts = alternative_routes(grid, regions["p1"], regions["p2"], 4, avoid=avoid)
    assert len(alts) == 4 and len(set(alts)) == 4
    assert alts[0] == route(grid, regions["p1"], regions["p2"], avoid=avoid)
    costs = [route_cost(grid, r) for r in alts]
    assert costs == sorted(costs)
    assert all(is_path(grid, r) and set(r[1:-1]).isdisjoint(avoid) for r in alts)
    assert alts == alternative_routes(Grid(grid.cells, grid.obstacles), regions["p1"],
                                      regions["p2"], 4, avoid=avoid)
    assert alternative_routes(grid, (0, 0), (0, 0), 3) == [((0, 0), (0, 0))]
    with pytest.raises(InputError):
        alternative_routes(grid, (0, 0), (1, 0), 0)


def test_alternative_routes_with_penalty_grow_in_cost():
    grid = Grid((4, 3), frozenset({(1, 1)}), obstacle_penalty=0.5)
    alts = alternative_routes(grid, (0, 0), (3, 2), 6)
    costs = [route_cost(grid, r) for r in alts]
    assert costs == sorted(costs) and len(alts) == 6
    assert alts[0] == route(grid, (0, 0), (3, 2))


def test_three_dimensional_grid():
    grid = Grid((3, 3, 3), frozenset({(1, 1, z) for z in range(3)} | {(1, 0, 0)}))
    r = route(grid, (0, 0, 0), (2, 2, 2))
    assert is_path(grid, r) and len(r) - 1 == 6
    assert r == min(tuple(p) for p in nx.all_shortest_paths(grid.graph(), (0, 0, 0), (2, 2, 2)))


def _serpentine(rows: int = 100, cols: int = 100, every: int = 20) -> Grid:
    """Walls across the grid every ``every`` rows, with a two-cell gap at alternating ends."""
    obstacles = set()
    for r in range(every // 2, rows, every):
        gap = (cols - 2, cols - 1) if (r // every) % 2 == 0 else (0, 1)
        obstacles |= {(r, c) for c in range(cols) if c not in gap}
    return Grid((rows, cols), frozenset(obstacles))


@pytest.mark.timeout(30)
def test_first_alternative_of_a_long_route_is_fast():
    import itertools
    import time

    grid = _serpentine()
    primary = route(grid, (0, 0), (99, 99))
    assert len(primary) > 500
    t0 = time.perf_counter()
    alts = iter_alternatives(grid, (0, 0), (99, 99), longer=True)
    first = next(alts)
    assert time.perf_counter() - t0 < 1.0
    assert first != primary and len(first) == len(primary)
    assert first[0] == (0, 0) and first[-1] == (99, 99)
    assert all(grid.is_free(c) for c in first)
    more = list(itertools.islice(alts, 5))
    assert len(set(more) | {first, primary}) == 7


def test_iter_alternatives_matches_yen_order_on_small_grids():
    import itertools

    grid = Grid((6, 6), frozenset({(1, 1), (2, 2)}))
    for src, dst in [((0, 0), (3, 3)), ((0, 0), (0, 5)), ((5, 0), (0, 5))]:
        old = alternative_routes(grid, src, dst, 8)[1:]
        new = list(itertools.islice(iter_alternatives(grid, src, dst, longer=True), 7))
        cost = len(old[-1])
        # the order is defined up to the last cost level, which Yen's finite set may cut
        assert [r for r in old if len(r) < cost] == [r for r in new if len(r) < cost]
        assert all(len(r) == len(new[0]) for r in iter_alternatives(grid, src, dst))
    assert list(iter_alternatives(grid, (0, 0), (0, 0))) == []


def test_iter_alternatives_are_simple_and_distinct():
    grid = Grid((5, 5), frozenset({(2, 1), (2, 2), (2, 3)}))
    routes = list(iter_alternatives(grid, (0, 2), (4, 2), longer=True, max_extra=4))
    assert len(routes) == len(set(routes)) > 3
    assert all(len(set(r)) == len(r) for r in routes)
    assert [len(r) for r in routes] == sorted(len(r) for r in routes)


def test_routing_imports_networkx_only_for_the_graph() -> None:
    """The shortest-route search is its own (networkx takes 0.1 s to import, which
    ``hierltl synthesize`` paid for nothing); ``Grid.graph()`` still builds one."""
    import subprocess
    import sys

    code = ("import sys, hierlt.pipeline, hierlt.routing as r\n"
            "g = r.Grid((4, 3), frozenset({(1, 1)}))\n"
            "r.route(g, (0, 0), (3, 2)); print('networkx' in sys.modules, end=' ')\n"
            "print(g.graph().number_of_nodes(), 'networkx' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.stdout.strip() == "False 11 True", out.stderr
