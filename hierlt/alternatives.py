"""Plan revision: the alternative routes of a pair of cells (layer 2, see :mod:`hierlt.routing`).

:func:`alternative_routes` lists the cheapest simple routes (Yen's algorithm);
:func:`iter_alternatives` yields them lazily, each in O(its length). Both are
re-exported by :mod:`hierlt.routing`.
"""

from __future__ import annotations

from collections.abc import Iterator

import networkx as nx

from .errors import InputError
from .routing import Cell, Grid, Route, _inside, _int_cost, _search, _Topology, route

__all__ = ["alternative_routes", "iter_alternatives"]


def alternative_routes(grid: Grid, src: Cell, dst: Cell, k: int, *,
                       avoid: frozenset[Cell] = frozenset()) -> list[Route]:
    """Up to ``k`` cheapest simple routes from ``src`` to ``dst`` (for plan revision).

    Parameters
    ----------
    grid : Grid
    src, dst : Cell
    k : int
        Number of routes wanted, ``k >= 1``.
    avoid : frozenset of Cell, optional
        As in :func:`route`.

    Returns
    -------
    list of Route
        ``route(grid, src, dst, avoid=avoid)`` first, then the next distinct
        simple paths of networkx's ``shortest_simple_paths`` (Yen's algorithm
        on the lexicographically ordered S_P); the list is sorted by (cost,
        cell sequence). Deterministic for equal inputs. ``[(src, src)]`` when
        ``src == dst``.

    Raises
    ------
    InputError, NoRoute
        As in :func:`route`; ``k < 1``.
    """
    if int(k) < 1:
        raise InputError(f"k must be >= 1, got {k}")
    first = route(grid, src, dst, avoid=avoid)
    if first[0] == first[-1]:
        return [first]
    src, dst = first[0], first[-1]
    blocked = {tuple(c) for c in avoid} - {src, dst}
    g = grid.graph()
    view = nx.subgraph_view(g, filter_node=lambda c: c not in blocked,
                            filter_edge=lambda u, v: u != v)
    weight = None if grid._topo.uniform else "weight"
    found = [first]
    seen = {first}
    for path in nx.shortest_simple_paths(view, src, dst, weight=weight):
        if len(found) >= k:
            break
        p = tuple(path)
        if p not in seen:
            seen.add(p)
            found.append(p)
    return sorted(found, key=lambda p: (_int_cost(grid, p), p))


def iter_alternatives(grid: Grid, src: Cell, dst: Cell, *, avoid: frozenset[Cell] = frozenset(),
                      longer: bool = False, max_extra: int = 8) -> Iterator[Route]:
    """Lazily yield the alternatives to ``route(grid, src, dst, avoid=avoid)`` (plan revision).

    1. The other **cheapest** routes, in lexicographic order of their cells:
       a depth-first search in the DAG of tight edges (``u -> v`` with
       ``d(u) = enter(v) + d(v)``, ``d`` the cost to ``dst``), in ascending
       cell order. Every branch of that DAG reaches ``dst``, so each route
       costs O(its length): the first alternative of a 581-cell route comes
       in milliseconds, where Yen's algorithm took minutes.
    2. With ``longer``, the longer simple routes, cheapest first. On a grid
       without penalty (costs are lengths, and lengths have the parity of
       the shortest one) the routes of length ``L + 2``, ``L + 4``, ... up to
       ``L + max_extra`` are enumerated by a depth-first search pruned by
       the remaining distance, each length in lexicographic order. With an
       obstacle penalty, networkx's ``shortest_simple_paths`` (Yen) gives
       them in order of cost.

    Both orders are those of :func:`alternative_routes` (which sorts by cost,
    then cells) wherever its finite candidate set does not cut a cost level.

    Parameters
    ----------
    grid : Grid
    src, dst : Cell
        The ends, as in :func:`route`.
    avoid : frozenset of Cell, optional
        Cells no route passes through (the other regions).
    longer : bool, default False
        Also yield routes costlier than the cheapest (admissible for
        stutter-invariant formulas when the route has an intermediate cell).
    max_extra : int, default 8
        Longest detour, in steps, of the penalty-free step 2.

    Yields
    ------
    Route
        Distinct simple routes ``(src, ..., dst)``, never the primary route.
        Nothing when ``src == dst``.

    Raises
    ------
    InputError, NoRoute
        As in :func:`route` (raised at the first ``next``).
    """
    first = route(grid, src, dst, avoid=avoid)
    if first[0] == first[-1]:
        return
    src, dst = first[0], first[-1]
    t = grid._topo
    s, d = grid.index(src), grid.index(dst)
    blocked = [grid.index(c) for c in {tuple(c) for c in avoid} - {src, dst} if _inside(grid.cells, c)]
    dist = _search(t, d, blocked, {len(t.coords)})   # the sentinel is never settled: all costs
    for path in _tight_paths(t, dist, s, d):
        if path != first:
            yield path
    if not longer:
        return
    if not t.uniform:
        yield from _yen_longer(grid, first, blocked)
        return
    length = len(first) - 1
    for extra in range(2, max_extra + 1, 2):
        yield from _paths_of_length(t, dist, s, d, length + extra)


def _tight_paths(t: _Topology, dist: list[int], s: int, d: int) -> Iterator[Route]:
    """All cheapest paths s -> d (DAG of tight edges), lexicographically."""
    stack = [iter(t.nbrs[s])]
    path = [s]
    while stack:
        cur = path[-1]
        if cur == d:
            yield tuple(t.coords[i] for i in path)
            stack.pop()
            path.pop()
            continue
        for j in stack[-1]:
            if dist[j] >= 0 and dist[j] + t.enter[j] == dist[cur]:
                path.append(j)
                stack.append(iter(t.nbrs[j]))
                break
        else:
            stack.pop()
            path.pop()


def _paths_of_length(t: _Topology, dist: list[int], s: int, d: int, steps: int
                     ) -> Iterator[Route]:
    """Simple paths s -> d of exactly ``steps`` unit steps, lexicographically (uniform costs)."""
    unit = t.den
    stack = [iter(t.nbrs[s])]
    path, on = [s], {s}
    while stack:
        cur = path[-1]
        if cur == d:
            yield tuple(t.coords[i] for i in path)
        else:
            left = steps - len(path)         # steps still to take after the next one
            for j in stack[-1]:
                if j in on or dist[j] < 0 or dist[j] > left * unit or (j == d) != (left == 0):
                    continue
                path.append(j)
                on.add(j)
                stack.append(iter(t.nbrs[j]))
                break
            if path[-1] != cur:
                continue
        stack.pop()
        on.discard(path.pop())


def _yen_longer(grid: Grid, first: Route, blocked: list[int]) -> Iterator[Route]:
    """Costlier simple routes with obstacle penalties, by networkx's Yen algorithm."""
    t = grid._topo
    cut = {t.coords[i] for i in blocked}
    view = nx.subgraph_view(grid.graph(), filter_node=lambda c: c not in cut,
                            filter_edge=lambda u, v: u != v)
    low = _int_cost(grid, first)
    for path in nx.shortest_simple_paths(view, first[0], first[-1], weight="weight"):
        p = tuple(path)
        if _int_cost(grid, p) > low:
            yield p
