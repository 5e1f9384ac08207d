"""Layer 1: the RoI transition system S_Pi, its product with a Büchi automaton,
and the optimal accepting lasso (paper, Section III-B(1) and Section VI-B).

Observed word
-------------
Moving along S_Pi edges ``pi_0 -> pi_1 -> ...``, where the route of ``pi_i ->
pi_{i+1}`` has ``r_i`` steps, the robot produces one letter per cell it
occupies::

    {pi_0} ∅^(r_0 - 1) {pi_1} ∅^(r_1 - 1) {pi_2} ...

A region cell reads ``frozenset({name})``; each intermediate cell of a route
reads ``frozenset()`` (routes avoid the other regions). A stay ``pi -> pi``
(route ``(sigma, sigma)``) has no intermediate cell: the region letter repeats.
The number of ∅ letters of an edge is its ``gap`` (``len(route) - 2``).

Product and acceptance
----------------------
A product state is ``(pi, q)``: the robot is at region ``pi`` and the automaton
is in ``q`` after reading the region's letter. The initial product states are
``(start, q)`` for ``q in succ(initial, {start})``. For an S_Pi edge ``pi ->
pi'`` with gap ``m`` there is a product edge ``(pi, q) -> (pi', q')`` iff
``q'`` is reachable from ``q`` reading ``∅^m {pi'}``. Accepting states visited
*inside* the ∅ chain matter, so each product edge carries a flag: whether some
automaton run along it visits an accepting state after leaving ``q`` (the
chain's states and ``q'``). Every automaton state of an infinite run except
the initial one lies on exactly one product edge, so a product cycle is
accepting iff one of its edges is flagged. Choosing, per edge, a run that
visits acceptance when one exists is sound because runs along different
edges are independent once their end states are fixed.

Lasso and cost
--------------
A plan is the infinite region path ``prefix · suffix^ω``: ``prefix`` starts
with ``start`` and is non-empty, ``prefix[-1] -> suffix[0]`` is an S_Pi edge,
and so is ``suffix[-1] -> suffix[0]``. Its costs are sums of edge weights
(route costs)::

    prefix_cost = w(prefix[0] -> ... -> prefix[-1] -> suffix[0])
    suffix_cost = w(suffix[0] -> ... -> suffix[-1] -> suffix[0])
    cost        = prefix_cost + beta * suffix_cost

A plan is always given in its shortest form: ``suffix`` is not a repetition
of a shorter loop, and ``prefix[-1] != suffix[-1]`` unless ``prefix`` is just
``(start,)`` (otherwise the same word has a shorter prefix). So its cost is a
property of the word, not of the automaton that accepted it.

Search
------
1. *P-MAS-TG step.* On the product, one Dijkstra from the initial states gives
   the cheapest stem to every state, and one forward and one backward Dijkstra
   per end of a flagged edge give the cheapest accepting cycle through every
   state ``v``; ``stem(v) + beta * cycle(v)``, minimized over ``v``, is
   P-MAS-TG's objective with the loop entry left free (P-MAS-TG pins it to an
   accepting state). Its optimum is computed exactly and is one candidate.
2. *Loops.* The region walks of those cycles, reduced to their primitive
   root, plus the cheapest closed walk of S_Pi through every ordered pair of
   regions, are the candidate loops ``w``.
3. *Entries.* For each loop ``w`` (cheapest first, stopping once no stem can
   make it win), the pattern graph -- product states that follow ``w`` --
   tells exactly from which product states ``x`` the word
   ``rotation(w)^ω`` has an accepting run; each gives the plan
   ``stem(x) · rotation(w)^ω``.

The result is never worse than the P-MAS-TG optimum and, unlike it, does not
depend on where the automaton happens to put acceptance or on how many laps
it needs to close a loop. It is optimal over all lassos whose loop is one of
the candidates; the property tests compare it with brute-force enumeration
of all lassos (cost and tie-break both) and found no difference, but an
optimal loop that is neither a cheapest accepting product cycle nor a
cheapest closed walk through two regions can in principle be missed.

Tie-breaking
------------
Among candidates the plan minimizes, in this order: ``cost``,
``suffix_cost``, ``len(prefix)``, ``len(suffix)``, then the region names
``prefix + suffix`` lexicographically (Python string order). Stems are the
lexicographically least among the cheapest (on region names, then automaton
states); product states are numbered in (region, state) order, so nothing
depends on the order in which regions or edges were listed. Costs are
compared exactly: each weight and ``beta`` is read as the decimal it prints
as (``0.1`` is 1/10).

Example
-------
>>> from hierlt.ltl import translate
>>> roi = RoiSystem(("a", "b"), (RoiEdge("a", "b", 3.0, 2), RoiEdge("b", "a", 2.0, 1)))
>>> p = plan(translate("G F b"), roi, "a")
>>> p.prefix, p.suffix, p.cost
(('a',), ('b', 'a'), 8.0)
>>> routes = {("a", "b"): ((0,), (1,), (2,), (3,)), ("b", "a"): ((3,), (2,), (1,))}
>>> [len(letters) for letters in observed_word(p, routes)]   # one letter per step
[3, 5]
"""

from __future__ import annotations

import heapq
import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Protocol

from .errors import InputError, NoRoute, Unsatisfiable
from .ltl.automaton import strongly_connected_components
from .routing import Grid, Route, route_cost

__all__ = [
    "Letter",
    "EMPTY",
    "RoiEdge",
    "RoiSystem",
    "Plan",
    "build_roi_system",
    "plan",
    "observed_word",
    "observed_cells",
]

Letter = frozenset[str]
"""A letter of the observed word: the set of true atomic propositions."""
EMPTY: Letter = frozenset()
"""The letter of a cell that is not a region."""

Pair = tuple[str, str]


class _Automaton(Protocol):  # what plan() needs of hierlt.ltl.Buchi
    @property
    def n_states(self) -> int: ...
    @property
    def initial(self) -> int: ...
    @property
    def accepting(self) -> frozenset[int]: ...

    def successors(self, q: int, letter: frozenset[str]) -> tuple[int, ...]: ...


@dataclass(frozen=True)
class RoiEdge:
    """One transition of S_Pi.

    Attributes
    ----------
    src, dst : str
        Region names (equal for a stay).
    weight : float
        Cost of the route, >= 0.
    gap : int
        Number of intermediate cells of the route (∅ letters), ``len(route) - 2``.
    """

    src: str
    dst: str
    weight: float
    gap: int


@dataclass(frozen=True)
class RoiSystem:
    """The RoI transition system S_Pi = (Pi, delta_Pi) with route weights.

    Attributes
    ----------
    regions : tuple of str
        The states Pi, in region order.
    edges : tuple of RoiEdge
        delta_Pi, at most one edge per ordered pair.
    dropped : tuple of (str, str)
        Pairs the spec asked for (``transitions: all``, after ``exclude``)
        that have no route and were left out.
    unreachable : tuple of (str, str)
        All ordered pairs of distinct regions with no route avoiding the
        other regions (whatever the spec asked for).
    terminal : tuple of RoiEdge
        Terminal stays ``r -> r``: a plan may *end* in ``(r)^ω`` (stay at
        ``r`` forever) along one of them, but they are not S_Pi edges (no
        prefix and no longer loop uses them). See "Terminal stays" in the
        module docstring.
    """

    regions: tuple[str, ...]
    edges: tuple[RoiEdge, ...]
    dropped: tuple[Pair, ...] = ()
    unreachable: tuple[Pair, ...] = ()
    terminal: tuple[RoiEdge, ...] = ()
    _out: dict[str, tuple[RoiEdge, ...]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        regions = tuple(self.regions)
        if len(set(regions)) != len(regions):
            raise InputError(f"duplicate region names in {regions}")
        out: dict[str, list[RoiEdge]] = {r: [] for r in regions}
        seen: set[Pair] = set()
        for e in self.edges:
            if e.src not in out or e.dst not in out:
                raise InputError(f"transition {e.src} -> {e.dst} names an unknown region")
            if (e.src, e.dst) in seen:
                raise InputError(f"transition {e.src} -> {e.dst} is given twice")
            if not (math.isfinite(e.weight) and e.weight >= 0) or int(e.gap) != e.gap or e.gap < 0:
                raise InputError(f"transition {e.src} -> {e.dst}: weight must be finite >= 0 "
                                 f"and gap an integer >= 0, got {e.weight}, {e.gap}")
            seen.add((e.src, e.dst))
            out[e.src].append(e)
        for e in self.terminal:
            if e.src != e.dst or e.src not in out or e.gap != 0 or (e.src, e.src) in seen:
                raise InputError(f"terminal stay {e.src} -> {e.dst} must be a stay at a region "
                                 f"without a stay edge, with gap 0")
            if not (math.isfinite(e.weight) and e.weight >= 0):
                raise InputError(f"terminal stay at {e.src}: weight must be finite >= 0")
            seen.add((e.src, e.src))
        object.__setattr__(self, "terminal", tuple(self.terminal))
        object.__setattr__(self, "regions", regions)
        object.__setattr__(self, "edges", tuple(self.edges))
        object.__setattr__(self, "_out", {r: tuple(es) for r, es in out.items()})

    def successors(self, region: str) -> tuple[RoiEdge, ...]:
        """The edges leaving ``region``."""
        return self._out[region]

    def edge(self, src: str, dst: str) -> RoiEdge | None:
        """The edge ``src -> dst``, or None."""
        return next((e for e in self._out.get(src, ()) if e.dst == dst), None)


@dataclass(frozen=True)
class Plan:
    """An optimal accepting lasso ``prefix · suffix^ω`` of S_Pi, in shortest form.

    Attributes
    ----------
    prefix : tuple of str
        Regions visited once, starting with the start region (non-empty).
    suffix : tuple of str
        The cycle repeated forever; ``prefix[-1] -> suffix[0]`` and
        ``suffix[-1] -> suffix[0]`` are S_Pi edges.
    cost : float
        ``prefix_cost + beta * suffix_cost``.
    prefix_cost : float
        Weight of ``prefix[0] -> ... -> prefix[-1] -> suffix[0]``.
    suffix_cost : float
        Weight of ``suffix[0] -> ... -> suffix[-1] -> suffix[0]``.
    pairs : tuple of (str, str)
        Distinct consecutive pairs along ``prefix + suffix + suffix[:1]``, in
        order of first appearance: the routes layers 2 and 3 must realize.
    product_states, product_edges : int
        Size of the reachable product S_Pi x A.
    """

    prefix: tuple[str, ...]
    suffix: tuple[str, ...]
    cost: float
    prefix_cost: float
    suffix_cost: float
    pairs: tuple[Pair, ...]
    product_states: int
    product_edges: int

    @property
    def path(self) -> tuple[str, ...]:
        """``prefix + suffix + suffix[:1]``: one lap of the lasso, closing the cycle."""
        return self.prefix + self.suffix + self.suffix[:1]


# --------------------------------------------------------------------------- S_Pi

def _pair_list(pairs: Iterable[Sequence[str]], names: tuple[str, ...], what: str) -> list[Pair]:
    out = []
    for p in pairs:
        if isinstance(p, str) or len(p) != 2:
            raise InputError(f"{what}: expected a pair [a, b], got {p!r}")
        a, b = str(p[0]), str(p[1])
        for r in (a, b):
            if r not in names:
                raise InputError(f"{what}: {r!r} is not a region ({', '.join(names)})")
        out.append((a, b))
    return out


def build_roi_system(
    regions: Mapping[str, Any] | Sequence[str],
    routes: Mapping[Pair, Route | None],
    transitions: str | Iterable[Sequence[str]] = "all",
    exclude: Iterable[Sequence[str]] = (),
    directed: bool = False,
    *,
    grid: Grid | None = None,
) -> RoiSystem:
    """Build S_Pi from a transitions spec and the routes between regions.

    Parameters
    ----------
    regions : mapping of str to Cell, or sequence of str
        Region names, in order.
    routes : mapping of (str, str) to Route or None
        As returned by :func:`hierlt.routing.all_region_routes`; a missing key
        counts as no route.
    transitions : "all", "auto" or iterable of [a, b]
        ``"all"``: every ordered pair of distinct regions; pairs without a
        route are dropped and listed in ``dropped``. ``"auto"``: the pairs
        that have a route (nothing is reported dropped). Both also give every
        region a *terminal stay* (``RoiSystem.terminal``): the plan may end
        by staying there. A list: exactly these pairs; ``[a, a]`` is a stay
        that any part of the plan may use. Unless ``directed``, a listed
        pair gives both directions.
    exclude : iterable of [a, b]
        Pairs removed (both directions unless ``directed``).
    directed : bool
        Read the pairs of ``transitions`` and ``exclude`` as one-way.
    grid : Grid, optional
        Weights are ``route_cost(grid, route)``; without it ``len(route) - 1``.

    Returns
    -------
    RoiSystem
        Edges in region order, with weight = route cost and gap = number of
        intermediate cells.

    Raises
    ------
    InputError
        Unknown region names or a malformed spec.
    NoRoute
        An explicitly listed pair has no route; the message names every such pair.
    """
    names = tuple(regions)
    rank = {r: k for k, r in enumerate(names)}
    unreachable = tuple((a, b) for a in names for b in names
                        if a != b and routes.get((a, b)) is None)
    if isinstance(transitions, str):
        if transitions not in ("all", "auto"):
            raise InputError(f"transitions must be 'all', 'auto' or a list of pairs, "
                             f"got {transitions!r}")
        wanted = [(a, b) for a in names for b in names if a != b]
    else:
        wanted = _pair_list(transitions, names, "transitions")
        if not directed:
            wanted += [(b, a) for a, b in wanted]
    cut = set(_pair_list(exclude, names, "exclude"))
    if not directed:
        cut |= {(b, a) for a, b in cut}
    pairs = sorted(set(wanted) - cut, key=lambda p: (rank[p[0]], rank[p[1]]))
    missing = [p for p in pairs if routes.get(p) is None]
    if missing and not isinstance(transitions, str):
        raise NoRoute("no route for transition " + ", ".join(f"{a} -> {b}" for a, b in missing)
                      + " (obstacles or other regions block every path)")
    edges = []
    for a, b in pairs:
        r = routes.get((a, b))
        if r is None:
            continue
        if len(r) < 2:
            raise InputError(f"route {a} -> {b} has {len(r)} cell(s), expected at least 2")
        w = route_cost(grid, r) if grid is not None else float(len(r) - 1)
        edges.append(RoiEdge(a, b, w, len(r) - 2))
    dropped = tuple(missing) if transitions == "all" else ()
    terminal = []
    for a in names if isinstance(transitions, str) else ():
        r = routes.get((a, a))
        if r is not None:
            w = route_cost(grid, r) if grid is not None else float(len(r) - 1)
            terminal.append(RoiEdge(a, a, w, 0))
    return RoiSystem(names, tuple(edges), dropped, unreachable, tuple(terminal))


# --------------------------------------------------------------------------- product

@dataclass
class _Product:
    names: list[str]                          # node -> region
    qs: list[int]                             # node -> automaton state
    adj: list[list[tuple[int, int, bool]]]    # node -> (node', encoded weight, flag)
    init: list[int]
    base: int                                 # encoded weight = weight * base + 1 (one hop)
    by_region: dict[str, list[int]] = field(default_factory=dict)
    out_by_region: list[dict[str, list[tuple[int, bool]]]] = field(default_factory=list)

    def __post_init__(self) -> None:
        for i, r in enumerate(self.names):
            self.by_region.setdefault(r, []).append(i)
        for row in self.adj:
            out: dict[str, list[tuple[int, bool]]] = {}
            for j, _, f in row:
                out.setdefault(self.names[j], []).append((j, f))
            self.out_by_region.append(out)


_MAX_COST = Fraction(sys.float_info.max)


def _exact(x: float) -> Fraction:
    return Fraction(repr(float(x)))


def _product(buchi: _Automaton, roi: RoiSystem, start: str, wint: dict[Pair, int]) -> _Product:
    """Reachable part of S_Pi x A, nodes numbered in (region, state) order."""
    acc = buchi.accepting
    letter = {r: frozenset({r}) for r in roi.regions}
    succ_cache: dict[tuple[int, str | None], tuple[int, ...]] = {}

    def succ(q: int, r: str | None) -> tuple[int, ...]:
        if (q, r) not in succ_cache:
            succ_cache[(q, r)] = tuple(buchi.successors(q, EMPTY if r is None else letter[r]))
        return succ_cache[(q, r)]

    gaps = sorted({e.gap for e in roi.edges})
    chains: dict[int, dict[int, dict[int, bool]]] = {}

    def chain(q: int, m: int) -> dict[int, bool]:
        """States after reading ∅^m from q -> whether an accepting state was visited."""
        if q not in chains:
            at: dict[int, dict[int, bool]] = {}
            cur, step = {q: False}, 0
            for g in gaps:
                while step < g:
                    nxt: dict[int, bool] = {}
                    for q1, f in cur.items():
                        for q2 in succ(q1, None):
                            nxt[q2] = nxt.get(q2, False) or f or q2 in acc
                    step = gaps[-1] if nxt == cur else step + 1   # a fixed point stays
                    cur = nxt
                at[g] = cur
            chains[q] = at
        return chains[q][m]

    ids: dict[tuple[str, int], int] = {}
    keys: list[tuple[str, int]] = []
    edges: list[list[tuple[int, int, bool]]] = []

    def node(key: tuple[str, int]) -> int:
        if key not in ids:
            ids[key] = len(keys)
            keys.append(key)
            edges.append([])
        return ids[key]

    init = [node((start, q)) for q in set(succ(buchi.initial, start))]
    k = 0
    while k < len(keys):
        r, q = keys[k]
        for e in roi.successors(r):
            ends: dict[int, bool] = {}
            for q1, f in chain(q, e.gap).items():
                for q2 in succ(q1, e.dst):
                    ends[q2] = ends.get(q2, False) or f or q2 in acc
            edges[k] += [(node((e.dst, q2)), wint[(r, e.dst)], f) for q2, f in ends.items()]
        k += 1
    order = sorted(range(len(keys)), key=keys.__getitem__)
    new = {old: i for i, old in enumerate(order)}
    base = 2 * len(keys) + 4                  # > hop count of any path compared
    return _Product(
        names=[keys[i][0] for i in order],
        qs=[keys[i][1] for i in order],
        adj=[sorted((new[j], w * base + 1, f) for j, w, f in edges[i]) for i in order],
        init=sorted(new[i] for i in init),
        base=base,
    )


def _dijkstra(adj: list[list[tuple[int, int, bool]]], source: int
              ) -> tuple[list[int | None], list[int]]:
    """Encoded distances from ``source`` (None: unreachable) and parent pointers.

    Ties go to the parent settled first (smaller distance, then smaller node).
    """
    dist: list[int | None] = [None] * len(adj)
    parent = [-1] * len(adj)
    tent = {source: 0}
    heap = [(0, source)]
    while heap:
        d, i = heapq.heappop(heap)
        if dist[i] is not None:
            continue
        dist[i] = d
        for j, w, _ in adj[i]:
            if dist[j] is None and d + w < tent.get(j, d + w + 1):
                tent[j] = d + w
                parent[j] = i
                heapq.heappush(heap, (d + w, j))
    return dist, parent


def _lex_stems(p: _Product) -> dict[int, tuple[int, tuple[str, ...], tuple[int, ...]]]:
    """Best stem (at least one edge) from the initial states to every node.

    Dijkstra on keys (encoded cost, region names, automaton states) of whole
    paths: keys grow strictly along edges and optimal paths have optimal
    sub-paths, so the first settled key of a node is its minimum.
    """
    heap: list[tuple[int, tuple[str, ...], tuple[int, ...], int]] = [
        (w, (p.names[i], p.names[j]), (p.qs[i], p.qs[j]), j)
        for i in p.init for j, w, _ in p.adj[i]
    ]
    heapq.heapify(heap)
    done: dict[int, tuple[int, tuple[str, ...], tuple[int, ...]]] = {}
    while heap:
        d, names, qs, i = heapq.heappop(heap)
        if i in done:
            continue
        done[i] = (d, names, qs)
        for j, w, _ in p.adj[i]:
            if j not in done:
                heapq.heappush(heap, (d + w, names + (p.names[j],), qs + (p.qs[j],), j))
    return done


@dataclass(frozen=True)
class _Candidate:
    key: tuple[Any, ...]             # (total, suffix cost, |prefix|, |suffix|, names) exact
    prefix: tuple[str, ...]
    suffix: tuple[str, ...]


def _canonical(prefix: tuple[str, ...], suffix: tuple[str, ...]
               ) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Shortest representation of the word ``prefix · suffix^ω`` with a non-empty prefix."""
    m = len(suffix)
    period = next(d for d in range(1, m + 1) if m % d == 0 and suffix == suffix[:d] * (m // d))
    suffix = suffix[:period]
    while len(prefix) > 1 and prefix[-1] == suffix[-1]:
        prefix, suffix = prefix[:-1], prefix[-1:] + suffix[:-1]
    return prefix, suffix


def _solve(buchi: _Automaton, roi: RoiSystem, start: str, beta: float
           ) -> tuple[_Candidate, int, int]:
    """Best plan candidate and the product size (states, edges)."""
    if start not in roi.regions:
        raise InputError(f"start {start!r} is not a region ({', '.join(roi.regions)})")
    if not (math.isfinite(beta) and beta >= 0):
        raise InputError(f"beta must be finite and >= 0, got {beta}")
    weights = _weights(roi)
    b = _exact(beta)
    scale = math.lcm(b.denominator, *(w.denominator for w in weights.values()))
    wint = {ab: int(w * scale) for ab, w in weights.items()}
    p = _product(buchi, roi, start, wint)
    n, base = len(p.names), p.base

    stems = _lex_stems(p)
    # cheapest cycle through v and a flagged edge x -> y: d(v, x) + w + d(y, v)
    flagged = [(i, j, w) for i in range(n) for j, w, f in p.adj[i] if f]
    radj: list[list[tuple[int, int, bool]]] = [[] for _ in range(n)]
    for i in range(n):
        for j, w, f in p.adj[i]:
            radj[j].append((i, w, f))
    to_x = {x: _dijkstra(radj, x) for x in sorted({x for x, _, _ in flagged})}
    from_y = {y: _dijkstra(p.adj, y) for y in sorted({y for _, y, _ in flagged})}
    cyc: list[tuple[int, int, int] | None] = [None] * n      # (encoded cost, x, y)
    for x, y, w in flagged:
        dx, dy = to_x[x][0], from_y[y][0]
        for v in range(n):
            a, c = dx[v], dy[v]
            if a is not None and c is not None and v in stems:
                if (old := cyc[v]) is None or a + w + c < old[0]:
                    cyc[v] = (a + w + c, x, y)

    def cost(seq: tuple[str, ...]) -> int:
        return sum(wint[ab] for ab in zip(seq, seq[1:], strict=False))

    # The cheapest accepting cycle through each loop entry v is a region walk
    # w^k with w primitive; these walks (up to rotation) are the candidate loops.
    loops: dict[tuple[str, ...], int] = {}
    for v in range(n):
        if (cv := cyc[v]) is None:
            continue
        enc, x, y = cv
        nodes = [v]
        while nodes[-1] != x:
            nodes.append(to_x[x][1][nodes[-1]])
        back = [v]
        while back[-1] != y:
            back.append(from_y[y][1][back[-1]])
        walk = tuple(p.names[i] for i in nodes + back[::-1])    # closed: walk[-1] == walk[0]
        _, root = _canonical(walk[:1], walk[:-1])
        root = min(root[i:] + root[:i] for i in range(len(root)))
        loops[root] = cost(root + root[:1])
    for walk in _region_cycles(roi, wint):     # loops the automaton may close in several laps
        _, root = _canonical(walk[:1], walk[:-1])
        root = min(root[i:] + root[:i] for i in range(len(root)))
        loops.setdefault(root, cost(root + root[:1]))
    def candidate(prefix: tuple[str, ...], suffix: tuple[str, ...]) -> _Candidate:
        prefix, suffix = _canonical(prefix, suffix)
        pc, sc = cost(prefix + suffix[:1]), cost(suffix + suffix[:1])
        return _Candidate((pc * b.denominator + b.numerator * sc, sc, len(prefix), len(suffix),
                           prefix + suffix), prefix, suffix)

    found = [candidate(pre, (e.src,)) for e in roi.terminal
             for pre in _terminal_prefixes(buchi, p, stems, e.src, start)]
    best: _Candidate | None = min(found, key=lambda c: c.key, default=None)
    d_min = min((d for d, _, _ in stems.values()), default=0) // base
    for loop, cw in sorted(loops.items(), key=lambda item: (item[1], item[0])):
        if best is not None and d_min * b.denominator + b.numerator * cw > best.key[0]:
            break
        # rolling a plan back to its shortest form only moves to another entry of
        # the same loop, so the cheapest entries hold the loop's best plans
        entries = [(stems[x][0] // base, x, pos) for x, pos in _lasso_entries(p, loop) if x in stems]
        if not entries:
            continue
        low = min(entries)[0]
        for d, x, pos in entries:
            if d == low:
                c = candidate(stems[x][1][:-1], loop[pos:] + loop[:pos])
                best = c if best is None or c.key < best.key else best
    if best is None:
        raise Unsatisfiable(f"no accepting lasso from {start}")
    return best, n, sum(map(len, p.adj))


def _weights(roi: RoiSystem) -> dict[Pair, Fraction]:
    """Exact weights of the S_Pi edges and of the terminal stays."""
    return {(e.src, e.dst): _exact(e.weight) for e in roi.edges + roi.terminal}


def _terminal_prefixes(buchi: _Automaton, p: _Product, stems: dict, region: str, start: str
                       ) -> list[tuple[str, ...]]:
    """Prefixes after which staying at ``region`` forever is accepted.

    The stay reads ``{region}`` at every step, so from a product node
    ``(region, q)`` it is accepted iff, in the graph of the automaton's
    ``{region}``-transitions, ``q`` reaches a cycle through an accepting
    state. A prefix is the stem to such a node without its last region, or
    ``(start,)`` when the start node itself qualifies (the first stay step
    then belongs to the prefix).
    """
    letter = frozenset({region})

    def succ(q: int) -> tuple[int, ...]:
        return tuple(buchi.successors(q, letter))

    good: set[int] = set()
    for comp in strongly_connected_components(range(buchi.n_states), succ):
        cyclic = len(comp) > 1 or comp[0] in succ(comp[0])
        if (cyclic and any(q in buchi.accepting for q in comp)) or any(
                d in good for q in comp for d in succ(q)):
            good.update(comp)
    out = [stems[x][1][:-1] for x in p.by_region.get(region, ()) if p.qs[x] in good and x in stems]
    if region == start and any(p.qs[x] in good for x in p.init):
        out.append((start,))
    return out


def _region_cycles(roi: RoiSystem, wint: dict[Pair, int]) -> list[tuple[str, ...]]:
    """Cheapest closed walk of S_Pi through each ordered pair of regions (closed tuples)."""
    names = sorted(roi.regions)
    paths: dict[str, dict[str, tuple[str, ...]]] = {}
    for a in names:                      # Dijkstra on (cost, path): deterministic ties
        done: dict[str, tuple[str, ...]] = {}
        heap: list[tuple[int, tuple[str, ...]]] = [(0, (a,))]
        while heap:
            d, path = heapq.heappop(heap)
            if path[-1] in done:
                continue
            done[path[-1]] = path
            for e in roi.successors(path[-1]):
                if e.dst not in done:
                    heapq.heappush(heap, (d + wint[(e.src, e.dst)], path + (e.dst,)))
        paths[a] = done
    out = []
    for a in names:
        for e in roi.successors(a):           # cycles through a alone
            if a in paths[e.dst]:
                out.append((a,) + paths[e.dst][a])
        for b in names:
            if b != a and b in paths[a] and a in paths[b]:
                out.append(paths[a][b] + paths[b][a][1:])
    return out


def _lasso_entries(p: _Product, w: tuple[str, ...]) -> list[tuple[int, int]]:
    """Product nodes ``x`` and positions ``pos`` such that the word from ``x`` on
    the region loop ``rotation(w, pos)^ω`` has an accepting run.

    The pattern graph has nodes ``(x, pos)`` with ``region(x) == w[pos]`` and
    the product edges that follow ``w``; an entry is good iff it reaches a
    cycle of the pattern graph through a flagged edge.
    """
    m = len(w)
    ids: dict[tuple[int, int], int] = {}
    for pos, r in enumerate(w):
        for x in p.by_region.get(r, ()):
            ids[(x, pos)] = len(ids)
    succ: list[list[int]] = [[] for _ in ids]
    hot: list[tuple[int, int]] = []
    for (x, pos), i in ids.items():
        nxt = (pos + 1) % m
        for y, f in p.out_by_region[x].get(w[nxt], ()):
            j = ids[(y, nxt)]
            succ[i].append(j)
            if f:
                hot.append((i, j))
    if not hot:
        return []
    comp = [0] * len(succ)
    for label, members in enumerate(strongly_connected_components(range(len(succ)), succ.__getitem__)):
        for i in members:
            comp[i] = label
    good = {i for i, j in hot if comp[i] == comp[j]}
    pred: list[list[int]] = [[] for _ in ids]
    for i, js in enumerate(succ):
        for j in js:
            pred[j].append(i)
    todo = list(good)
    while todo:
        for i in pred[todo.pop()]:
            if i not in good:
                good.add(i)
                todo.append(i)
    return sorted(key for key, i in ids.items() if i in good)


def plan(buchi: _Automaton, roi: RoiSystem, start: str, beta: float = 1.0) -> Plan:
    """Optimal accepting lasso of S_Pi x A from ``start``.

    Parameters
    ----------
    buchi : hierlt.ltl.Buchi
        State-based Büchi automaton over the region names (any object with
        ``initial``, ``accepting`` and ``successors(q, letter)``).
    roi : RoiSystem
        S_Pi with route weights and gaps.
    start : str
        The region the robot starts in.
    beta : float, default 1.0
        Weight of the suffix cost, >= 0.

    Returns
    -------
    Plan
        See the module docstring for the cost, the candidates and the
        tie-breaking rule.

    Raises
    ------
    InputError
        Unknown start region or bad ``beta``.
    Unsatisfiable
        No accepting lasso exists.

    Notes
    -----
    See "Search" in the module docstring. The work is a few Dijkstra runs on
    the product (one per end of a flagged edge) plus one small pattern-graph
    search per candidate loop that could still win.
    """
    best, n_states, n_edges = _solve(buchi, roi, start, beta)
    prefix, suffix = best.prefix, best.suffix
    weights = _weights(roi)

    def cost(seq: tuple[str, ...]) -> Fraction:
        return sum((weights[ab] for ab in zip(seq, seq[1:], strict=False)), Fraction(0))

    pc, sc = cost(prefix + suffix[:1]), cost(suffix + suffix[:1])
    path = prefix + suffix + suffix[:1]
    pairs = tuple(dict.fromkeys(zip(path, path[1:], strict=False)))
    total = pc + _exact(beta) * sc
    if total > _MAX_COST:
        raise InputError(f"the plan's cost {float(pc):g} + beta * {float(sc):g} does not fit a "
                         f"float (beta = {beta:g}); use a smaller beta or smaller weights")
    return Plan(prefix, suffix, float(total), float(pc), float(sc), pairs, n_states, n_edges)


# --------------------------------------------------------------------------- words

def _laps(plan: Plan, routes: Mapping[Pair, Route | None]):
    def hop(a: str, b: str) -> Route:
        r = routes.get((a, b))
        if r is None or len(r) < 2:
            raise InputError(f"no route given for the plan's pair {a} -> {b}")
        return tuple(r)

    pre = plan.prefix + plan.suffix[:1]
    loop = plan.suffix + plan.suffix[:1]
    return ([hop(a, b) for a, b in zip(pre, pre[1:], strict=False)],
            [hop(a, b) for a, b in zip(loop, loop[1:], strict=False)])


def observed_cells(plan: Plan, routes: Mapping[Pair, Route | None]
                   ) -> tuple[tuple[Route, ...], tuple[Route, ...]]:
    """The cells occupied along the lasso: ``prefix_cells · loop_cells^ω``.

    Parameters
    ----------
    plan : Plan
    routes : mapping of (str, str) to Route
        At least the plan's ``pairs``.

    Returns
    -------
    prefix_cells, loop_cells : tuple of Cell
        One cell per time step; ``loop_cells`` starts at the cell of
        ``suffix[0]`` and stops just before returning to it.
    """
    pre, loop = _laps(plan, routes)
    pre_cells = (pre[0][0],) + tuple(c for r in pre for c in r[1:])
    loop_cells = tuple(c for r in loop for c in r[1:])
    return pre_cells[:-1], loop_cells[-1:] + loop_cells[:-1]


def observed_word(plan: Plan, routes: Mapping[Pair, Route | None]
                  ) -> tuple[tuple[Letter, ...], tuple[Letter, ...]]:
    """The observed word ``prefix_letters · loop_letters^ω`` of a plan.

    One letter per cell of :func:`observed_cells`: ``frozenset({name})`` on a
    region's cell (the ends of each route), ``frozenset()`` on intermediate
    cells. Check it with ``hierlt.ltl.holds(formula, prefix, loop)``.

    Returns
    -------
    prefix_letters, loop_letters : tuple of frozenset of str
        ``len`` equal to the prefix and loop cell counts; ``loop_letters[0]``
        is ``{suffix[0]}``.
    """
    pre, loop = _laps(plan, routes)

    def letters(hops: list[Route], names: tuple[str, ...]) -> list[Letter]:
        out: list[Letter] = []
        for r, b in zip(hops, names, strict=True):
            out += [EMPTY] * (len(r) - 2) + [frozenset({b})]
        return out

    pre_l = [frozenset({plan.prefix[0]})] + letters(pre, plan.prefix[1:] + plan.suffix[:1])
    loop_l = letters(loop, plan.suffix[1:] + plan.suffix[:1])
    return tuple(pre_l[:-1]), tuple(loop_l[-1:] + loop_l[:-1])
