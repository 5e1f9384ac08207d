"""Layer 1: the product of the RoI transition system S_Pi with a Büchi automaton,
and the optimal accepting lasso (paper, Section III-B(1) and Section VI-B).

S_Pi, plans and observed words are defined in :mod:`hierlt.roi` (see
"Observed word" and "Terminal stays" there); their names are re-exported here.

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
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Protocol

from .errors import InputError, Unsatisfiable
from .ltl.automaton import strongly_connected_components
from .roi import *  # noqa: F403  (S_Pi, re-exported: its names are those of hierlt.roi)
from .roi import EMPTY, Pair, Plan, RoiSystem
from .roi import __all__ as _roi_names

__all__ = ["plan", *_roi_names]


class _Automaton(Protocol):  # what plan() needs of hierlt.ltl.Buchi
    @property
    def n_states(self) -> int: ...
    @property
    def initial(self) -> int: ...
    @property
    def accepting(self) -> frozenset[int]: ...

    def successors(self, q: int, letter: frozenset[str]) -> tuple[int, ...]: ...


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
    loops = _candidate_loops(p, roi, stems, wint)

    def cost(seq: tuple[str, ...]) -> int:
        return _cost(wint, seq)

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
                cand = candidate(stems[x][1][:-1], loop[pos:] + loop[:pos])
                best = cand if best is None or cand.key < best.key else best
    if best is None:
        raise Unsatisfiable(f"no accepting lasso from {start}")
    return best, n, sum(map(len, p.adj))


def _cost(wint: dict[Pair, int], seq: tuple[str, ...]) -> int:
    """Encoded cost of a region walk."""
    return sum(wint[ab] for ab in zip(seq, seq[1:], strict=False))


def _primitive_loop(walk: tuple[str, ...]) -> tuple[str, ...]:
    """The primitive root ``w`` of a closed walk ``w^k`` (``walk[-1] == walk[0]``), in its
    least rotation."""
    _, root = _canonical(walk[:1], walk[:-1])
    return min(root[i:] + root[:i] for i in range(len(root)))


def _candidate_loops(p: _Product, roi: RoiSystem, stems: dict, wint: dict[Pair, int]
                     ) -> dict[tuple[str, ...], int]:
    """The candidate loops of a plan and their encoded costs.

    The cheapest accepting cycle through each loop entry v (through a flagged
    edge x -> y: d(v, x) + w + d(y, v)) is a region walk w^k with w primitive;
    these walks (up to rotation) are the candidates, with the region cycles
    the automaton may close in several laps.
    """
    n = len(p.names)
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
    loops: dict[tuple[str, ...], int] = {}
    for v in range(n):
        if (cv := cyc[v]) is None:
            continue
        _, x, y = cv
        nodes = [v]
        while nodes[-1] != x:
            nodes.append(to_x[x][1][nodes[-1]])
        back = [v]
        while back[-1] != y:
            back.append(from_y[y][1][back[-1]])
        root = _primitive_loop(tuple(p.names[i] for i in nodes + back[::-1]))
        loops[root] = _cost(wint, root + root[:1])
    for walk in _region_cycles(roi, wint):
        root = _primitive_loop(walk)
        loops.setdefault(root, _cost(wint, root + root[:1]))
    return loops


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
