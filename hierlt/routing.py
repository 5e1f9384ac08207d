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
from collections.abc import Iterable, Mapping, Set
from dataclasses import dataclass
from fractions import Fraction
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from .errors import InputError, NoRoute

if TYPE_CHECKING:
    import networkx as nx

    from .alternatives import alternative_routes, iter_alternatives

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
        import networkx as nx  # here: the searches do not need it (0.1 s to import)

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


def _search(t: _Topology, dst: int | Iterable[int], blocked: Iterable[int],
            sinks: set[int]) -> list[int]:
    """Cheapest cost from every cell to ``dst`` (one index or several), searching backwards.

    ``blocked`` cells are never entered; ``sinks`` get their cost but are not
    expanded (no route passes through them). The search stops once every sink
    is settled; costs not needed by then stay ``_UNSEEN``.
    """
    dist = t.base.copy()
    for b in blocked:
        dist[b] = _BLOCKED
    nbrs, enter = t.nbrs, t.enter
    dsts = [dst] if isinstance(dst, int) else sorted(set(dst))
    ends = set(dsts)
    for i in dsts:
        dist[i] = 0
    left = len(sinks - ends)
    if t.uniform:
        step = t.den
        frontier = dsts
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
    best = dict.fromkeys(dsts, 0)
    heap = [(0, i) for i in dsts]
    done = set()
    while heap and left:
        d, i = heapq.heappop(heap)
        if i in done:
            continue
        done.add(i)
        dist[i] = d
        if i in sinks and i not in ends:
            left -= 1
            continue
        nd = d + enter[i]   # every u -> i step costs the cost of entering i
        for j in nbrs[i]:
            if dist[j] == _UNSEEN and nd < best.get(j, nd + 1):
                best[j] = nd
                heapq.heappush(heap, (nd, j))
    return dist


def _walk(t: _Topology, dist: list[int], src: int, dst: int | set[int],
          sinks: set[int]) -> list[int]:
    """Lexicographically smallest cheapest path src -> dst (one index or a set: the path
    ends at its first cell of the set) along ``dist`` (indices)."""
    ends = {dst} if isinstance(dst, int) else dst
    path = [src]
    cur = src
    while cur not in ends:
        need = dist[cur]
        for j in t.nbrs[cur]:   # ascending = lexicographic order
            dj = dist[j]
            if dj >= 0 and (j in ends or j not in sinks) and dj + t.enter[j] == need:
                cur = j
                break
        else:  # pragma: no cover - dist is consistent by construction
            raise AssertionError("inconsistent route distances")
        path.append(cur)
    return path


def _cells(grid: Grid, end: Cell | Set[Cell], what: str) -> list[Cell]:
    """The cells of a route end (one cell, or a set of cells), checked, in ascending order."""
    if isinstance(end, Set):
        if not end:
            raise InputError(f"{what} is an empty set of cells")
        return sorted(_check_cell(grid, c, what) for c in end)
    return [_check_cell(grid, end, what)]


def _name(cells: list[Cell]) -> str:
    return str(cells[0]) if len(cells) == 1 else f"{len(cells)} cells from {cells[0]}"


def route(grid: Grid, src: Cell | Set[Cell], dst: Cell | Set[Cell], *,
          avoid: frozenset[Cell] = frozenset()) -> Route:
    """Cheapest route in S_P from ``src`` to ``dst``, never through ``avoid``.

    Parameters
    ----------
    grid : Grid
        The workspace.
    src, dst : Cell or set of Cell
        The two ends: free cells, or the sets of cells of two regions (they may
        belong to ``avoid``). From a set the route starts at the cell of ``src``
        nearest to ``dst`` and ends at its first cell of ``dst``.
    avoid : frozenset of Cell, optional
        Cells the route may not pass through (typically the other regions).

    Returns
    -------
    Route
        ``(src, ..., dst)`` of length r + 1 for r steps; ``(c, c)`` (a stay of
        one step) when the ends meet, ``c`` their smallest common cell. Among
        the cheapest routes, the lexicographically smallest cell sequence.

    Raises
    ------
    InputError
        An end that is not a free cell of the grid.
    NoRoute
        No route avoids the obstacles and ``avoid``; the message names the pair.
    """
    srcs, dsts = _cells(grid, src, "route start"), _cells(grid, dst, "route end")
    common = sorted(set(srcs) & set(dsts))
    if common:
        return (common[0], common[0])
    t = grid._topo
    s, d = {grid.index(c) for c in srcs}, {grid.index(c) for c in dsts}
    avoided = {tuple(c) for c in avoid} - set(srcs) - set(dsts)
    blocked = [grid.index(c) for c in avoided if _inside(grid.cells, c)]
    dist = _search(t, d, blocked, s)
    near = [i for i in sorted(s) if dist[i] >= 0]
    if not near:
        raise NoRoute(f"no route from {_name(srcs)} to {_name(dsts)} that avoids the obstacles"
                      + (f" and {len(blocked)} avoided cell(s)" if blocked else ""))
    first = min(near, key=lambda i: dist[i])  # ties: the smallest index, lexicographic order
    return tuple(t.coords[i] for i in _walk(t, dist, first, d, s))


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
    grid: Grid, regions: Mapping[str, Cell | Set[Cell]]
) -> dict[tuple[str, str], Route | None]:
    """Routes between every ordered pair of regions, each avoiding the other regions.

    One search per destination region over S_P without the other regions'
    cells gives the routes from every source to it.

    Parameters
    ----------
    grid : Grid
    regions : mapping of str to Cell or set of Cell
        Region name -> its cell, or its cells (free cells, no cell in two regions).

    Returns
    -------
    dict of (str, str) to Route or None
        Keys are all ordered pairs ``(a, b)`` in region order, including
        ``(a, a)`` whose route is the stay ``(c, c)`` at its smallest cell. The
        route of ``(a, b)`` is ``route(grid, A, B, avoid=other region cells)``;
        ``None`` where no such route exists.

    Raises
    ------
    InputError
        A region cell that is outside the grid, an obstacle, or shared.
    """
    cells = {name: _cells(grid, c, f"region {name}") for name, c in regions.items()}
    seen: dict[Cell, str] = {}
    for name, cs in cells.items():
        for c in cs:
            if c in seen:
                raise InputError(f"regions {seen[c]} and {name} share the cell {c}")
            seen[c] = name
    t = grid._topo
    idx = {name: {grid.index(c) for c in cs} for name, cs in cells.items()}
    sinks = set().union(*idx.values())
    out: dict[tuple[str, str], Route | None] = {}
    by_dst: dict[str, dict[str, Route | None]] = {}
    for b, d in idx.items():
        dist = _search(t, d, (), sinks)
        by_dst[b] = {}
        for a, s in idx.items():
            near = [i for i in sorted(s) if dist[i] >= 0]
            if a != b:
                first = min(near, key=lambda i: dist[i]) if near else None
                by_dst[b][a] = None if first is None else \
                    tuple(t.coords[i] for i in _walk(t, dist, first, d, sinks))
    for a in cells:
        for b in cells:
            out[(a, b)] = (cells[a][0], cells[a][0]) if a == b else by_dst[b][a]
    return out


def __getattr__(name: str) -> object:
    """The plan-revision searches live in :mod:`hierlt.alternatives` (imported on first use)."""
    if name in ("alternative_routes", "iter_alternatives"):
        from . import alternatives

        return getattr(alternatives, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
