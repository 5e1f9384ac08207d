"""Reduction of state-based Büchi automata with truth-table guards (the builtin
translator's steps 4 and 5; see :mod:`hierlt.ltl.builtin`).

Guards are truth tables over all propositions (bit ``m`` of a table is the
letter numbered ``m``); an automaton is a :data:`_Table`, ``state -> {dst:
table}``, with state 0 initial. The reductions are quotients by direct and
reverse simulation, little-brother edge removal, and the weak deterministic
minimization of obligation properties; each is checked against a
:class:`~hierlt.ltl.budget.Meter` for time.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable, Iterable

from hierlt.ltl.automaton import _var_masks, strongly_connected_components
from hierlt.ltl.budget import Meter

__all__ = ["MAX_SIMULATION_STATES"]

log = logging.getLogger(__name__)

MAX_SIMULATION_STATES = 150
"""Larger automata are only reduced by bisimulation (simulation is quadratic)."""

# An automaton with truth-table guards: state -> {dst: truth table of the guard}.
_Table = list[dict[int, int]]


def _prune(init: int, out: _Table, acc: set[int]) -> list[int]:
    """Return the states reachable from ``init`` that can reach an accepting cycle."""
    useful: set[int] = set()
    for comp in strongly_connected_components([init], lambda q: [d for d, g in out[q].items() if g]):
        cyclic = len(comp) > 1 or out[comp[0]].get(comp[0], 0) != 0
        if (cyclic and any(q in acc for q in comp)) or any(
            d in useful for q in comp for d, g in out[q].items() if g
        ):
            useful.update(comp)
    return sorted(useful)


def _simulation(out: _Table, labels: list[int], meter: Meter) -> list[set[int]]:
    """Direct simulation: ``r in sim[q]`` iff ``r`` simulates ``q``.

    ``labels`` are bitmasks (acceptance, initiality) that ``r`` must include;
    on the reversed graph this computes reverse (backward) simulation. Pairs
    are refined with a worklist: when ``(q, r)`` is refuted, only pairs of
    their predecessors are checked again.
    """
    n = len(out)
    pred: list[set[int]] = [set() for _ in range(n)]
    enabled = [0] * n
    for q in range(n):
        for d, g in out[q].items():
            pred[d].add(q)
            enabled[q] |= g
    sim = [
        {r for r in range(n) if not labels[q] & ~labels[r] and not enabled[q] & ~enabled[r]}
        for q in range(n)
    ]
    work = deque((q, r) for q in range(n) for r in sorted(sim[q]) if r != q)
    pending = set(work)
    while work:
        meter.tick(4096)
        pair = work.popleft()
        pending.discard(pair)
        q, r = pair
        if r not in sim[q]:
            continue
        out_r = out[r]
        for p, g in out[q].items():
            sim_p = sim[p]
            cover = 0
            for p2, g2 in out_r.items():
                if p2 in sim_p:
                    cover |= g2
            if g & ~cover:
                sim[q].discard(r)
                for q2 in pred[q]:
                    for r2 in pred[r]:
                        if r2 != q2 and r2 in sim[q2] and (q2, r2) not in pending:
                            pending.add((q2, r2))
                            work.append((q2, r2))
                break
    return sim


def _bisimulation(out: _Table, labels: list[int]) -> list[int]:
    """Map each state to the smallest state bisimilar to it (partition refinement)."""
    cls = labels[:]
    count = len(set(cls))
    while True:
        sigs: dict[tuple, int] = {}
        new = []
        for q in range(len(out)):
            merged: dict[int, int] = {}
            for d, g in out[q].items():
                merged[cls[d]] = merged.get(cls[d], 0) | g
            new.append(sigs.setdefault((cls[q], tuple(sorted(merged.items()))), len(sigs)))
        cls = new
        if len(sigs) == count:
            break
        count = len(sigs)
    first: dict[int, int] = {}
    return [first.setdefault(c, q) for q, c in enumerate(cls)]


def _quotient(out: _Table, rep: list[int], union: bool) -> _Table:
    """Merge each state into ``rep[state]``: with all members' edges, or the representative's."""
    merged: _Table = [{} for _ in out]
    for q in range(len(out)) if union else set(rep):
        for d, g in out[q].items():
            merged[rep[q]][rep[d]] = merged[rep[q]].get(rep[d], 0) | g
    return merged


def _classes(sim: list[set[int]]) -> list[int]:
    """Map each state to the smallest state that it is simulation-equivalent to."""
    return [min(r for r in sim[q] if q in sim[r]) for q in range(len(sim))]


def _restrict(
    init: int, out: _Table, acc: set[int], keep: list[int]
) -> tuple[int, _Table, set[int]]:
    """Renumber the kept states in BFS order from ``init`` and drop edges to others."""
    kept = set(keep)
    order = {init: 0}
    queue = deque([init])
    while queue:
        q = queue.popleft()
        for d in sorted(out[q]):
            if d in kept and out[q][d] and d not in order:
                order[d] = len(order)
                queue.append(d)
    new_out: _Table = [{} for _ in order]
    for q, i in order.items():
        for d, g in out[q].items():
            if d in order and g:
                new_out[i][order[d]] = g
    return 0, new_out, {order[q] for q in acc if q in order}


def _reduce_sba(out: _Table, acc: set[int], meter: Meter) -> tuple[_Table, set[int]]:
    """Quotient by direct and reverse simulation, drop little-brother edges; repeat.

    State 0 is initial, before and after.
    """

    def merge(rep: list[int], union: bool) -> tuple[_Table, set[int]]:
        quotient = _quotient(out, rep, union)
        _, new_out, new_acc = _restrict(rep[0], quotient, acc, _prune(rep[0], quotient, acc))
        return new_out, new_acc

    if len(out) > MAX_SIMULATION_STATES:
        return merge(_bisimulation(out, [int(q in acc) for q in range(len(out))]), union=False)
    for _ in range(8):
        size = (len(out), sum(map(len, out)))
        # 1. direct simulation equivalence (the representative's edges suffice)
        out, acc = merge(_classes(_simulation(out, [int(q in acc) for q in range(len(out))], meter)), False)
        # 2. reverse simulation equivalence (all the members' edges are needed)
        inn: _Table = [{} for _ in out]
        for q, edges in enumerate(out):
            for d, g in edges.items():
                inn[d][q] = g
        labels = [int(q in acc) | (2 if q == 0 else 0) for q in range(len(out))]
        out, acc = merge(_classes(_simulation(inn, labels, meter)), True)
        # 3. little brothers: an edge to p is useless on the letters that also
        # lead to a state strictly simulating p
        sim = _simulation(out, [int(q in acc) for q in range(len(out))], meter)
        pruned: _Table = []
        for q in range(len(out)):
            edges = dict(out[q])
            for p1 in out[q]:
                for p2, g2 in out[q].items():
                    if p2 != p1 and p2 in sim[p1] and p1 not in sim[p2]:
                        edges[p1] &= ~g2
            pruned.append({d: g for d, g in edges.items() if g})
        _, out, acc = _restrict(0, pruned, acc, _prune(0, pruned, acc))
        if (len(out), sum(map(len, out))) == size or len(out) > MAX_SIMULATION_STATES:
            break
    return out, acc


# ----------------------------------------------------------------------------
# Weak deterministic automata (obligation properties)
# ----------------------------------------------------------------------------

def _powerset(out: _Table, limit: int, meter: Meter
              ) -> tuple[_Table, list[frozenset[int]]] | None:
    """Subset construction from state 0; ``None`` if it exceeds ``limit`` states."""
    start = frozenset((0,))
    ids = {start: 0}
    subsets = [start]
    dout: _Table = []
    while len(dout) < len(subsets):
        meter.tick(16)
        by_dst: dict[int, int] = {}
        for q in subsets[len(dout)]:
            for d, g in out[q].items():
                by_dst[d] = by_dst.get(d, 0) | g
        # split the enabled letters into blocks with the same successor set
        enabled = 0
        for g in by_dst.values():
            enabled |= g
        blocks: list[tuple[int, frozenset[int]]] = [(enabled, frozenset())]
        for d, g in by_dst.items():
            split = []
            for letters, succ in blocks:
                if letters & g:
                    split.append((letters & g, succ | {d}))
                if letters & ~g:
                    split.append((letters & ~g, succ))
            blocks = split
        edges: dict[int, int] = {}
        for letters, succ in blocks:
            if succ not in ids:
                if len(ids) >= limit:
                    return None
                ids[succ] = len(ids)
                subsets.append(succ)
            edges[ids[succ]] = letters
        dout.append(edges)
    return dout, subsets


def _accepts_cycle(out: _Table, acc: set[int], starts: Iterable[int], cycle: list[int]) -> bool:
    """Return whether the automaton accepts ``cycle^ω`` (letters as minterm numbers) from some start."""
    k = len(cycle)

    def succ(node: tuple[int, int]) -> list[tuple[int, int]]:
        q, i = node
        return [(d, (i + 1) % k) for d, g in out[q].items() if g >> cycle[i] & 1]

    for comp in strongly_connected_components([(q, 0) for q in starts], succ):
        if any(q in acc for q, _ in comp) and (len(comp) > 1 or comp[0] in succ(comp[0])):
            return True
    return False


def _intersects(out1: _Table, acc1: set[int], out2: _Table, acc2: set[int]) -> bool:
    """Return whether two Büchi automata (initial state 0) accept a common word."""

    def succ(node: tuple[int, int]) -> list[tuple[int, int]]:
        p, q = node
        return [(d1, d2) for d1, g1 in out1[p].items() for d2, g2 in out2[q].items() if g1 & g2]

    for comp in strongly_connected_components([(0, 0)], succ):
        if (len(comp) > 1 or comp[0] in succ(comp[0])) and any(p in acc1 for p, _ in comp) and any(
            q in acc2 for _, q in comp
        ):
            return True
    return False


def _wdba(
    out: _Table, acc: set[int], n_aps: int, negation: Callable[[], tuple[_Table, set[int]] | None],
    meter: Meter,
) -> tuple[_Table, set[int]] | None:
    """Try to replace the automaton by a minimized weak deterministic one.

    The powerset automaton's SCCs are made accepting when one of their cycles
    is accepted by the original automaton (exact for obligation properties,
    Dax–Eisinger–Klaedtke 2007), then minimized like a DFA after a monotone
    coloring of the SCCs (Löding 2001). The result is **verified** against the
    automaton and against the automaton of the negation (``negation()``,
    ``None`` if it is empty); ``None`` is returned if it is not equivalent or
    the subset construction is too big.
    """
    power = _powerset(out, 4 * len(out) + 16, meter)
    if power is None:
        return None
    dout, subsets = power
    n = len(dout)
    comps = strongly_connected_components([0], lambda q: list(dout[q]))  # sinks first
    color = [0] * n
    for comp in comps:
        members = set(comp)
        base = max((color[d] for q in comp for d in dout[q] if d not in members), default=0)
        if len(comp) == 1 and comp[0] not in dout[comp[0]]:
            color[comp[0]] = base  # transient: any color that keeps the order
            continue
        # one cycle through comp[0] inside the SCC (BFS back to it)
        root, parent = comp[0], {}
        queue, found = deque([root]), None
        while queue and found is None:
            q = queue.popleft()
            for d, g in dout[q].items():
                if d == root:
                    found = (q, g)
                    break
                if d in members and d not in parent:
                    parent[d] = (q, g)
                    queue.append(d)
        assert found is not None
        letters = [(found[1] & -found[1]).bit_length() - 1]
        q = found[0]
        while q != root:
            q, g = parent[q]
            letters.append((g & -g).bit_length() - 1)
        accepting = _accepts_cycle(out, acc, subsets[root], letters[::-1])
        c = base + ((base % 2) != (0 if accepting else 1))
        for q in comp:
            color[q] = c
    rep = _bisimulation(dout, color)  # respects colors, so acceptance is kept
    quotient = _quotient(dout, rep, union=False)
    even = {q for q in set(rep) if color[q] % 2 == 0}
    _, wout, wacc = _restrict(rep[0], quotient, even, sorted(set(rep)))
    # verification: L(W) <= L(A) via the negation, L(A) <= L(W) via W's complement
    neg = negation()
    if neg is not None and _intersects(wout, wacc, *neg):
        log.debug("WDBA candidate rejected: accepts a word of the negation")
        return None
    _, full = _var_masks(n_aps)
    sink = len(wout)
    cout: _Table = [dict(e) for e in wout] + [{sink: full}]
    for q in range(len(wout)):
        missing = full
        for g in wout[q].values():
            missing &= ~g
        if missing:
            cout[q][sink] = missing
    cacc = {q for q in range(len(wout)) if q not in wacc} | {sink}
    if _intersects(out, acc, cout, cacc):
        log.debug("WDBA candidate rejected: misses a word of the automaton")
        return None
    _, wout, wacc = _restrict(0, wout, wacc, _prune(0, wout, wacc))
    return wout, wacc
