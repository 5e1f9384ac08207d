"""Layer 2: the workspace transition system S_P and shortest routes in it.

The workspace is a uniform n-D grid of ``cells`` (e.g. ``(20, 12)``); a cell
is an integer index tuple ``(i_0, ..., i_{n-1})`` with ``0 <= i_k < cells[k]``.
S_P (paper, Section III-B(2)) links each free cell to the free cells that
share a facet with it (+-1 in exactly one coordinate) and to itself; obstacle
cells are never entered.

Costs
-----
Entering cell ``v`` costs ``1``, or ``1 + obstacle_penalty`` when ``v`` *touches*
an obstacle: one of its facet neighbours inside the grid is an obstacle cell
(the grid boundary does not count). Costs therefore depend on the target cell
only, and S_P is directed as soon as the penalty is non-zero. With a zero
penalty a route's cost is its number of steps, ``len(route) - 1``, and routes
are found by breadth-first search; otherwise by Dijkstra. All comparisons are
exact: the penalty is read as the decimal it prints as (``0.1`` is 1/10) and
costs are compared as integers in units of its denominator.

Tie-breaking
------------
Among the cheapest routes, :func:`route` returns the **lexicographically
smallest cell sequence** (cells compared as tuples, position by position). It
depends only on the grid, the two cells and the avoided set, never on the
order in which obstacles or regions were given.

Example
-------
>>> grid = Grid((4, 3), frozenset({(1, 0), (1, 1)}))
>>> route(grid, (0, 0), (2, 0))
((0, 0), (0, 1), (0, 2), (1, 2), (2, 2), (2, 1), (2, 0))
>>> route(grid, (0, 0), (0, 0))
((0, 0), (0, 0))
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from fractions import Fraction
from functools import cached_property

import networkx as nx
import numpy as np

from .errors import InputError, NoRoute

__all__ = [
    "Cell",
    "Route",
    "Grid",
    "route",
    "route_cost",
    "all_region_routes",
    "alternative_routes",
    "iter_alternatives",
]

Cell = tuple[int, ...]
"""A grid cell: one integer index per dimension."""
Route = tuple[Cell, ...]
"""A route ``sigma_0 ... sigma_r`` (``r >= 1`` steps), both ends included."""

_BLOCKED = -2  # dist value of a cell the search may not enter
_UNSEEN = -1


@dataclass(frozen=True)
class _Topology:
    """Flat-index view of a grid used by the searches (internal).

    Cells are numbered in C order (last coordinate fastest), which is also the
    lexicographic order of the cell tuples. Index ``n`` (one past the last
    cell) is a sentinel standing for "outside the grid or an obstacle".
    """

    coords: list[Cell]          # index -> cell, length n
    nbrs: list[list[int]]       # index -> facet neighbours, ascending, length n
    enter: list[int]            # index -> integer cost of entering it (units of 1/den)
    base: list[int]             # initial dist: _UNSEEN for free cells, _BLOCKED else; length n+1
    den: int                    # cost unit denominator
    uniform: bool               # all entering costs equal (BFS suffices)


@dataclass(frozen=True)
class Grid:
    """A uniform n-D grid workspace with obstacle cells (the graph S_P).

    Parameters
    ----------
    cells : tuple of int, shape (n,)
        Number of cells along each dimension.
    obstacles : frozenset of Cell
        Obstacle cells; each is a tuple of n indices inside the grid.
    obstacle_penalty : float, default 0.0
        Extra cost of entering a cell that shares a facet with an obstacle.

    Raises
    ------
    InputError
        Non-positive sizes, an obstacle outside the grid, or a negative or
        non-finite penalty.

    Examples
    --------
    >>> g = Grid((3, 2), frozenset({(1, 0)}))
    >>> sorted(g.graph().successors((0, 0)))
    [(0, 0), (0, 1)]
    """

    cells: tuple[int, ...]
    obstacles: frozenset[Cell] = frozenset()
    obstacle_penalty: float = 0.0

    def __post_init__(self) -> None:
        try:
            cells = tuple(int(c) for c in self.cells)
        except (TypeError, ValueError) as err:
            raise InputError(f"grid cells must be integers, got {self.cells!r}") from err
        if not cells or any(c < 1 for c in cells):
            raise InputError(f"grid cells must be positive integers, got {cells}")
        obstacles = frozenset(tuple(int(i) for i in o) for o in self.obstacles)
        for o in sorted(obstacles):
            if not _inside(cells, o):
                raise InputError(f"obstacle {o} is outside the {cells} grid")
        pen = float(self.obstacle_penalty)
        if not math.isfinite(pen) or pen < 0:
            raise InputError(f"obstacle_penalty must be finite and >= 0, got {pen}")
        object.__setattr__(self, "cells", cells)
        object.__setattr__(self, "obstacles", obstacles)
        object.__setattr__(self, "obstacle_penalty", pen)

    @property
    def ndim(self) -> int:
        """Number of dimensions n."""
        return len(self.cells)

    def is_free(self, cell: Cell) -> bool:
        """Whether ``cell`` is inside the grid and not an obstacle."""
        return _inside(self.cells, cell) and tuple(cell) not in self.obstacles

    @cached_property
    def _topo(self) -> _Topology:
        shape = self.cells
        n = math.prod(shape)
        free = np.ones(shape, dtype=bool)
        for o in self.obstacles:
            free[o] = False
        flat_free = free.ravel()
        idx = np.arange(n).reshape(shape)
        strides = [math.prod(shape[k + 1:]) for k in range(len(shape))]
        # neighbour columns in ascending index order: -s_0 < ... < -s_{n-1} < +s_{n-1} < ... < +s_0
        order = [(k, -1) for k in range(len(shape))] + [(k, 1) for k in reversed(range(len(shape)))]
        cols = np.full((n, len(order)), n, dtype=np.int64)
        touch = np.zeros(n, dtype=bool)
        for c, (k, s) in enumerate(order):
            src = [slice(None)] * len(shape)
            src[k] = slice(max(0, -s), shape[k] - max(0, s))
            nb = (idx[tuple(src)] + s * strides[k]).ravel()
            here = idx[tuple(src)].ravel()
            ok = flat_free[nb]
            cols[here[ok], c] = nb[ok]
            touch[here[~flat_free[nb]]] = True
        pen = Fraction(repr(self.obstacle_penalty))
        den, num = pen.denominator, pen.numerator
        enter = np.where(touch & (num > 0), den + num, den)
        nbrs = [[j for j in row if j != n] for row in cols.tolist()]
        base = np.where(flat_free, _UNSEEN, _BLOCKED).tolist() + [_BLOCKED]
        return _Topology(
            coords=list(itertools.product(*(range(c) for c in shape))),
            nbrs=nbrs, enter=enter.tolist(), base=base, den=den,
            uniform=bool(np.all(enter[flat_free] == den)) if flat_free.any() else True,
        )

    def index(self, cell: Cell) -> int:
        """Flat C-order index of ``cell`` (internal numbering, lexicographic order)."""
        i = 0
        for c, size in zip(cell, self.cells, strict=True):
            i = i * size + int(c)
        return i

    def graph(self) -> nx.DiGraph:
        """The transition system S_P as a networkx graph, built once and cached.

        Returns
        -------
        networkx.DiGraph
            Nodes are the free cells (in lexicographic order); an edge
            ``u -> v`` joins facet neighbours in both directions and every cell
            to itself, with attribute ``weight`` = cost of entering ``v``.
            Do not modify it: it is shared by all callers.
        """
        return self._graph

    @cached_property
    def _graph(self) -> nx.DiGraph:
        t = self._topo
        g = nx.DiGraph()
        free = [i for i in range(len(t.coords)) if t.base[i] != _BLOCKED]
        g.add_nodes_from(t.coords[i] for i in free)
        g.add_weighted_edges_from(
            (t.coords[i], t.coords[j], t.enter[j] / t.den)
            for i in free for j in sorted([*t.nbrs[i], i])
        )
        return g


def _inside(cells: tuple[int, ...], cell: Iterable[int]) -> bool:
    cell = tuple(cell)
    return len(cell) == len(cells) and all(0 <= c < s for c, s in zip(cell, cells, strict=True))


def _check_cell(grid: Grid, cell: Cell, what: str) -> Cell:
    try:
        cell = tuple(int(c) for c in cell)
    except (TypeError, ValueError) as err:
        raise InputError(f"{what} {cell!r} is not a cell (a tuple of integers)") from err
    if not _inside(grid.cells, cell):
        raise InputError(f"{what} {cell} is outside the {grid.cells} grid")
    if cell in grid.obstacles:
        raise InputError(f"{what} {cell} is an obstacle cell")
    return cell


def _search(t: _Topology, dst: int, blocked: Iterable[int], sinks: set[int]) -> list[int]:
    """Cheapest cost from every cell to ``dst`` (integer units), searching backwards.

    ``blocked`` cells are never entered; ``sinks`` get their cost but are not
    expanded (no route passes through them). The search stops once every sink
    is settled; costs not needed by then stay ``_UNSEEN``.
    """
    dist = t.base.copy()
    for b in blocked:
        dist[b] = _BLOCKED
    nbrs, enter = t.nbrs, t.enter
    dist[dst] = 0
    left = len(sinks - {dst})
    if t.uniform:
        step = t.den
        frontier = [dst]
        d = 0
        while frontier and left:
            d += step
            nxt = []
            for i in frontier:
                for j in nbrs[i]:
                    if dist[j] == _UNSEEN:
                        dist[j] = d
                        if j in sinks:
                            left -= 1
                        else:
                            nxt.append(j)
            frontier = nxt
        return dist
    best = {dst: 0}
    heap = [(0, dst)]
    done = set()
    while heap and left:
        d, i = heapq.heappop(heap)
        if i in done:
            continue
        done.add(i)
        dist[i] = d
        if i in sinks and i != dst:
            left -= 1
            continue
        nd = d + enter[i]   # every u -> i step costs the cost of entering i
        for j in nbrs[i]:
            if dist[j] == _UNSEEN and nd < best.get(j, nd + 1):
                best[j] = nd
                heapq.heappush(heap, (nd, j))
    return dist


def _walk(t: _Topology, dist: list[int], src: int, dst: int, sinks: set[int]) -> list[int]:
    """Lexicographically smallest cheapest path src -> dst along ``dist`` (indices)."""
    path = [src]
    cur = src
    while cur != dst:
        need = dist[cur]
        for j in t.nbrs[cur]:   # ascending = lexicographic order
            dj = dist[j]
            if dj >= 0 and (j == dst or j not in sinks) and dj + t.enter[j] == need:
                cur = j
                break
        else:  # pragma: no cover - dist is consistent by construction
            raise AssertionError("inconsistent route distances")
        path.append(cur)
    return path


def route(grid: Grid, src: Cell, dst: Cell, *, avoid: frozenset[Cell] = frozenset()) -> Route:
    """Cheapest route in S_P from ``src`` to ``dst``, never through ``avoid``.

    Parameters
    ----------
    grid : Grid
        The workspace.
    src, dst : Cell
        Free cells, the two ends (they may belong to ``avoid``).
    avoid : frozenset of Cell, optional
        Cells the route may not pass through (typically the other regions).

    Returns
    -------
    Route
        ``(src, ..., dst)`` of length r + 1 for r steps; ``(src, src)`` (a stay
        of one step) when ``src == dst``. Among the cheapest routes, the
        lexicographically smallest cell sequence.

    Raises
    ------
    InputError
        An end that is not a free cell of the grid.
    NoRoute
        No route avoids the obstacles and ``avoid``; the message names the pair.
    """
    src = _check_cell(grid, src, "route start")
    dst = _check_cell(grid, dst, "route end")
    if src == dst:
        return (src, src)
    t = grid._topo
    s, d = grid.index(src), grid.index(dst)
    avoided = {tuple(c) for c in avoid} - {src, dst}
    blocked = [grid.index(c) for c in avoided if _inside(grid.cells, c)]
    dist = _search(t, d, blocked, {s})
    if dist[s] < 0:
        raise NoRoute(f"no route from {src} to {dst} that avoids the obstacles"
                      + (f" and {len(blocked)} avoided cell(s)" if blocked else ""))
    return tuple(t.coords[i] for i in _walk(t, dist, s, d, {s}))


def _int_cost(grid: Grid, path: Route) -> int:
    if len(path) < 2:
        raise InputError(f"a route needs at least 2 cells, got {len(path)}")
    t = grid._topo
    idx = [grid.index(_check_cell(grid, c, "route cell")) for c in path]
    for i, j in zip(idx, idx[1:]):
        if i != j and j not in t.nbrs[i]:
            raise InputError(f"route step {t.coords[i]} -> {t.coords[j]} is not a move of S_P")
    return sum(t.enter[j] for j in idx[1:])


def route_cost(grid: Grid, path: Route) -> float:
    """Cost of a route: the sum of the costs of entering each cell after the first.

    Parameters
    ----------
    grid : Grid
    path : Route
        At least 2 cells, each a free cell, consecutive cells equal or facet
        neighbours.

    Returns
    -------
    float
        ``len(path) - 1`` with a zero penalty.

    Raises
    ------
    InputError
        ``path`` is not a path of S_P.
    """
    return _int_cost(grid, path) / grid._topo.den


def all_region_routes(
    grid: Grid, regions: Mapping[str, Cell]
) -> dict[tuple[str, str], Route | None]:
    """Routes between every ordered pair of regions, each avoiding the other regions.

    One search per destination region over S_P without the other regions'
    cells gives the routes from every source to it.

    Parameters
    ----------
    grid : Grid
    regions : mapping of str to Cell
        Region name -> its cell (free, distinct cells).

    Returns
    -------
    dict of (str, str) to Route or None
        Keys are all ordered pairs ``(a, b)`` in region order, including
        ``(a, a)`` whose route is the stay ``(cell, cell)``. The route of
        ``(a, b)`` is ``route(grid, A, B, avoid=other region cells)``; ``None``
        where no such route exists.

    Raises
    ------
    InputError
        A region cell that is outside the grid, an obstacle, or shared.
    """
    cells = {name: _check_cell(grid, c, f"region {name}") for name, c in regions.items()}
    seen: dict[Cell, str] = {}
    for name, c in cells.items():
        if c in seen:
            raise InputError(f"regions {seen[c]} and {name} share the cell {c}")
        seen[c] = name
    t = grid._topo
    idx = {name: grid.index(c) for name, c in cells.items()}
    sinks = set(idx.values())
    out: dict[tuple[str, str], Route | None] = {}
    by_dst: dict[str, dict[str, Route | None]] = {}
    for b, d in idx.items():
        dist = _search(t, d, (), sinks)
        by_dst[b] = {
            a: (tuple(t.coords[i] for i in _walk(t, dist, s, d, sinks)) if dist[s] >= 0 else None)
            for a, s in idx.items() if a != b
        }
    for a in cells:
        for b in cells:
            out[(a, b)] = (cells[a], cells[a]) if a == b else by_dst[b][a]
    return out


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
            else:
                pass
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
