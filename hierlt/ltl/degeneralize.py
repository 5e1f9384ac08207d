"""Step 3 of the built-in translator (:mod:`hierlt.ltl.builtin`): degeneralization.

The tableau gives a transition-based generalized Büchi automaton
(:class:`Generalized`). SCC by SCC, states that cannot reach an accepting
cycle are removed, acceptance sets trivially met inside an SCC are ignored
there, and the counter (level) construction yields state-based Büchi
acceptance; levels are only tracked inside accepting SCCs.
"""

from __future__ import annotations

from collections import deque

from hierlt.ltl.automaton import strongly_connected_components
from hierlt.ltl.budget import Meter

__all__ = ["GEdge", "Generalized"]

#: An edge of the generalized automaton: (src, pos, neg, dst, marks bitmask).
GEdge = tuple[int, frozenset[str], frozenset[str], int, int]


class Generalized:
    """The tableau's generalized Büchi automaton with its SCC analysis."""

    def __init__(self, n: int, edges: list[GEdge], all_marks: int, meter: Meter) -> None:
        self.meter = meter
        self.out: list[list[GEdge]] = [[] for _ in range(n)]
        for e in edges:
            self.out[e[0]].append(e)
        comps = strongly_connected_components([0], lambda q: [e[3] for e in self.out[q]])
        self.scc = {q: i for i, comp in enumerate(comps) for q in comp}
        # For each accepting SCC, the marks that matter inside it (the marks
        # that are not on every internal edge), in level order.
        self.relevant: dict[int, list[int]] = {}
        for i, comp in enumerate(comps):
            inner = [e[4] for q in comp for e in self.out[q] if self.scc.get(e[3]) == i]
            if not inner:
                continue
            union, common = 0, all_marks
            for m in inner:
                union |= m
                common &= m
            if union == all_marks:
                rest = all_marks & ~common
                self.relevant[i] = [1 << b for b in range(rest.bit_length()) if rest >> b & 1]
        # The states that can reach an accepting SCC (SCCs come sinks first).
        self.useful: set[int] = set()
        for i, comp in enumerate(comps):
            if i in self.relevant or any(e[3] in self.useful for q in comp for e in self.out[q]):
                self.useful.update(comp)

    def has_levels(self) -> bool:
        """Return whether some accepting SCC needs a level counter."""
        return any(self.relevant.values())

    def degeneralize(self, enter_top: bool) -> tuple[int, list[tuple[int, int, int, int]], set[int]]:
        """Return a state-based Büchi automaton ``(n, edges, accepting)``; 0 is initial.

        States are ``(state, level)``; inside an accepting SCC with ``k``
        relevant marks the level counts the marks seen in order and level
        ``k`` is accepting. An SCC is entered at level ``k`` if ``enter_top``,
        else at level 0 (either is correct: entering edges lie on no cycle).
        Edges are ``(src, edge index in the tableau state, dst, tableau src)``.
        """
        scc, relevant = self.scc, self.relevant

        def entry(q: int) -> int:
            order = relevant.get(scc[q])
            return len(order) if order is not None and enter_top else 0

        start = (0, entry(0))
        ids: dict[tuple[int, int], int] = {start: 0}
        queue = deque([start])
        edges: list[tuple[int, int, int, int]] = []
        accepting: set[int] = set()
        while queue:
            q, level = queue.popleft()
            src = ids[(q, level)]
            self.meter.states(len(ids), "degeneralized automaton")
            order = relevant.get(scc[q])
            if order is not None and level == len(order):
                accepting.add(src)
            for k, (_, _, _, d, marks) in enumerate(self.out[q]):
                if d not in self.useful:
                    continue
                if scc[d] != scc[q]:
                    new_level = entry(d)
                elif order is None:
                    new_level = 0
                else:
                    new_level = 0 if level == len(order) else level
                    while new_level < len(order) and marks & order[new_level]:
                        new_level += 1
                key = (d, new_level)
                if key not in ids:
                    ids[key] = len(ids)
                    queue.append(key)
                edges.append((src, k, ids[key], q))
        return len(ids), edges, accepting
