"""State-based Büchi automata with DNF guards, and their HOA/dot output.

A :class:`Guard` is a Boolean function over atomic propositions written as a
disjunction of cubes; a :class:`Buchi` automaton reads letters (sets of true
propositions) and accepts the infinite words that have a run visiting
``accepting`` states infinitely often.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import TypeVar

from hierlt.errors import InputError
from hierlt.ltl.semantics import _normalize
from hierlt.ltl.syntax import prop

__all__ = ["Cube", "Guard", "Buchi", "strongly_connected_components"]

Cube = tuple[frozenset[str], frozenset[str]]
"""A conjunction of literals: ``(positive propositions, negated propositions)``."""

_N = TypeVar("_N", bound=Hashable)


@lru_cache(maxsize=32)
def _var_masks(n: int) -> tuple[tuple[int, ...], int]:
    """Return the truth tables of the ``n`` variables and of ``true``."""
    size = 1 << n
    masks = []
    for j in range(n):
        width = 1 << (j + 1)
        m = ((1 << (1 << j)) - 1) << (1 << j)
        while width < size:
            m |= m << width
            width <<= 1
        masks.append(m)
    return tuple(masks), (1 << size) - 1


def _isop(
    lower: int, upper: int, top: int, masks: Sequence[int], full: int
) -> tuple[list[dict[int, bool]], int]:
    """Minato–Morreale irredundant sum of products of a function between two bounds.

    Returns cubes (``{variable: polarity}``) whose disjunction ``f`` satisfies
    ``lower <= f <= upper``, together with ``f``; only variables below
    ``top`` are used.
    """
    if lower == 0:
        return [], 0
    if upper == full:
        return [{}], full
    j = top
    while True:
        j -= 1
        m, s = masks[j], 1 << j
        nm = full ^ m
        if ((lower >> s) ^ lower) & nm or ((upper >> s) ^ upper) & nm:
            break

    def lift(g: int) -> int:
        g &= nm
        return g | (g << s)

    l0, l1, u0, u1 = lift(lower), lift(lower >> s), lift(upper), lift(upper >> s)
    c0, f0 = _isop(l0 & ~u1 & full, u0, j, masks, full)
    c1, f1 = _isop(l1 & ~u0 & full, u1, j, masks, full)
    rest = ((l0 & ~f0) | (l1 & ~f1)) & full
    cs, fs = _isop(rest, u0 & u1, j, masks, full)
    cubes = [{**c, j: False} for c in c0] + [{**c, j: True} for c in c1] + cs
    return cubes, (f0 & nm) | (f1 & m) | fs


@lru_cache(maxsize=4096)
def _cover(table: int, n: int) -> tuple[tuple[tuple[int, ...], tuple[int, ...]], ...]:
    """Return an irredundant cover of a truth table as ``(positive, negative)`` indices."""
    masks, full = _var_masks(n)
    cubes, _ = _isop(table & full, table & full, n, masks, full)
    return tuple(
        (tuple(j for j, v in sorted(c.items()) if v), tuple(j for j, v in sorted(c.items()) if not v))
        for c in sorted(cubes, key=lambda c: sorted(c.items(), reverse=True))
    )


@dataclass(frozen=True)
class Guard:
    """A Boolean condition on a letter, in disjunctive normal form.

    Parameters
    ----------
    cubes : tuple of Cube
        The disjuncts. A letter ``L`` satisfies the guard iff some cube
        ``(pos, neg)`` has ``pos ⊆ L`` and ``neg ∩ L = ∅``. The empty tuple
        is ``false``; a cube with empty ``pos`` and ``neg`` is ``true``.
    """

    cubes: tuple[Cube, ...] = ()

    def __post_init__(self) -> None:
        cubes = tuple((frozenset(p), frozenset(n)) for p, n in self.cubes)
        object.__setattr__(self, "cubes", cubes)

    @classmethod
    def true(cls) -> Guard:
        """Return the guard that holds on every letter."""
        return cls(((frozenset(), frozenset()),))

    @classmethod
    def false(cls) -> Guard:
        """Return the guard that holds on no letter."""
        return cls(())

    @classmethod
    def literal(cls, name: str, positive: bool = True) -> Guard:
        """Return the guard ``name`` (or ``!name`` when ``positive`` is false)."""
        lit = frozenset({name})
        return cls(((lit, frozenset()) if positive else (frozenset(), lit),))

    def holds(self, letter: Iterable[str]) -> bool:
        """Return whether the letter (set of true propositions) satisfies the guard."""
        if not isinstance(letter, (set, frozenset)):
            letter = frozenset(letter)
        return any(p <= letter and n.isdisjoint(letter) for p, n in self.cubes)

    def props(self) -> frozenset[str]:
        """Return the propositions the guard mentions."""
        return frozenset().union(*(p | n for p, n in self.cubes))

    def is_false(self) -> bool:
        """Return whether no letter satisfies the guard."""
        return all(not p.isdisjoint(n) for p, n in self.cubes)

    def is_true(self) -> bool:
        """Return whether the guard syntactically contains the ``true`` cube."""
        return any(not p and not n for p, n in self.cubes)

    def __and__(self, other: Guard) -> Guard:
        return Guard(
            tuple(
                (p1 | p2, n1 | n2)
                for p1, n1 in self.cubes
                for p2, n2 in other.cubes
                if (p1 | p2).isdisjoint(n1 | n2)
            )
        )

    def __or__(self, other: Guard) -> Guard:
        return Guard(self.cubes + other.cubes)

    def to_truth_table(self, aps: Sequence[str]) -> int:
        """Return the guard's truth table over ``aps``.

        Bit ``m`` of the result is set iff the guard holds on the letter
        ``{aps[j] for j where bit j of m is set}``.
        """
        index = {a: j for j, a in enumerate(aps)}
        missing = self.props() - index.keys()
        if missing:
            raise InputError(f"guard mentions propositions not in aps: {sorted(missing)}")
        masks, full = _var_masks(len(aps))
        table = 0
        for pos, neg in self.cubes:
            t = full
            for p in pos:
                t &= masks[index[p]]
            for q in neg:
                t &= full ^ masks[index[q]]
            table |= t
        return table

    @classmethod
    def from_truth_table(cls, table: int, aps: Sequence[str]) -> Guard:
        """Return a small DNF guard for a truth table (see :meth:`to_truth_table`).

        The cover is an irredundant sum of products (Minato–Morreale).
        """
        return cls(
            tuple(
                (frozenset(aps[j] for j in pos), frozenset(aps[j] for j in neg))
                for pos, neg in _cover(table, len(aps))
            )
        )

    def _cube_items(self, order: Mapping[str, int]) -> list[list[tuple[int, bool]]]:
        return [
            sorted([(order[p], True) for p in pos] + [(order[q], False) for q in neg])
            for pos, neg in self.cubes
            if pos.isdisjoint(neg)
        ]

    def to_hoa(self, ap_index: Mapping[str, int] | Sequence[str]) -> str:
        """Return the guard as a HOA label expression (without brackets).

        Parameters
        ----------
        ap_index : mapping or sequence
            Proposition name to HOA AP number, or the AP list itself.
        """
        index = ap_index if isinstance(ap_index, Mapping) else {a: j for j, a in enumerate(ap_index)}
        missing = self.props() - index.keys()
        if missing:
            raise InputError(f"guard mentions propositions not in the AP list: {sorted(missing)}")
        cubes = self._cube_items(index)
        if not cubes:
            return "f"
        if any(not c for c in cubes):
            return "t"
        return " | ".join("&".join(("" if v else "!") + str(j) for j, v in c) for c in cubes)

    def __str__(self) -> str:
        names = sorted(self.props())
        cubes = self._cube_items({a: j for j, a in enumerate(names)})
        if not cubes:
            return "false"
        if any(not c for c in cubes):
            return "true"
        texts = [
            " & ".join(("" if v else "!") + str(prop(names[j])) for j, v in c) for c in cubes
        ]
        if len(texts) == 1:
            return texts[0]
        return " | ".join(f"({t})" if len(c) > 1 else t for t, c in zip(texts, cubes))


def strongly_connected_components(
    roots: Iterable[_N], succ: Callable[[_N], Iterable[_N]]
) -> list[list[_N]]:
    """Tarjan's strongly connected components of the graph reachable from ``roots``.

    Iterative (no recursion, any depth); the one SCC routine of hierlt, used by
    the translator, the emptiness checks and the planner.

    Parameters
    ----------
    roots : iterable of hashable
        Start nodes, explored in order.
    succ : callable
        ``succ(v)`` gives the successors of ``v``.

    Returns
    -------
    list of list
        The components, in reverse topological order (sinks first).
    """
    index: dict[_N, int] = {}
    low: dict[_N, int] = {}
    on_stack: set[_N] = set()
    stack: list[_N] = []
    comps: list[list[_N]] = []
    for root in roots:
        if root in index:
            continue
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        work = [(root, iter(succ(root)))]
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(succ(w))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    u = work[-1][0]
                    low[u] = min(low[u], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    comps.append(comp)
    return comps


def _has_accepting_cycle(
    root: _N, succ: Callable[[_N], Iterable[_N]], accepting: Callable[[_N], bool]
) -> bool:
    """Return whether an accepting node on a cycle is reachable from ``root``."""
    for comp in strongly_connected_components([root], succ):
        if not any(accepting(v) for v in comp):
            continue
        if len(comp) > 1 or comp[0] in set(succ(comp[0])):
            return True
    return False


@dataclass(frozen=True)
class Buchi:
    """A state-based Büchi automaton over letters that are sets of propositions.

    Parameters
    ----------
    aps : tuple of str
        The atomic propositions (the HOA ``AP:`` list, in order). Guards may
        only mention these; a proposition may be listed without being used.
    n_states : int
        States are ``0 .. n_states - 1``.
    initial : int
        The initial state.
    accepting : frozenset of int
        The accepting states (Büchi condition ``Inf(0)`` on states).
    edges : tuple of (int, Guard, int)
        Transitions ``(src, guard, dst)``.
    backend : str
        Which translator produced the automaton (``"builtin"``, ``"spot"``).

    Notes
    -----
    An unsatisfiable formula translates to a single non-accepting state with
    no edges (the empty language); both backends follow this convention.
    """

    aps: tuple[str, ...]
    n_states: int
    initial: int
    accepting: frozenset[int]
    edges: tuple[tuple[int, Guard, int], ...]
    backend: str = "builtin"

    def __post_init__(self) -> None:
        object.__setattr__(self, "aps", tuple(self.aps))
        object.__setattr__(self, "accepting", frozenset(self.accepting))
        object.__setattr__(self, "edges", tuple(self.edges))
        if len(set(self.aps)) != len(self.aps):
            raise InputError(f"duplicate atomic propositions in {self.aps}")
        if self.n_states < 1 or not 0 <= self.initial < self.n_states:
            raise InputError(f"bad state count {self.n_states} or initial state {self.initial}")
        if any(not 0 <= q < self.n_states for q in self.accepting):
            raise InputError("accepting state out of range")
        known = set(self.aps)
        for src, guard, dst in self.edges:
            if not (0 <= src < self.n_states and 0 <= dst < self.n_states):
                raise InputError(f"edge {src} -> {dst} out of range")
            if not isinstance(guard, Guard) or not guard.props() <= known:
                raise InputError(f"edge {src} -> {dst}: guard must be a Guard over {self.aps}")

    @cached_property
    def _out(self) -> tuple[tuple[tuple[Guard, int], ...], ...]:
        out: list[list[tuple[Guard, int]]] = [[] for _ in range(self.n_states)]
        for src, guard, dst in self.edges:
            out[src].append((guard, dst))
        return tuple(tuple(x) for x in out)

    def out(self, q: int) -> tuple[tuple[Guard, int], ...]:
        """Return the outgoing ``(guard, dst)`` pairs of state ``q``."""
        return self._out[q]

    def successors(self, q: int, letter: Iterable[str]) -> tuple[int, ...]:
        """Return the states reached from ``q`` by reading ``letter`` (no duplicates)."""
        letter = frozenset(letter)
        return tuple(dict.fromkeys(dst for g, dst in self._out[q] if g.holds(letter)))

    def accepts(self, prefix: Sequence[Iterable[str]], loop: Sequence[Iterable[str]]) -> bool:
        """Return whether the automaton accepts the lasso word ``prefix · loop^ω``.

        The product of the automaton with the lasso is searched for a
        reachable cycle through an accepting state.
        """
        pre, cyc = _normalize(prefix, loop)
        word = pre + cyc
        nxt = list(range(1, len(word))) + [len(pre)]

        def succ(node: tuple[int, int]) -> list[tuple[int, int]]:
            q, i = node
            return [(d, nxt[i]) for d in self.successors(q, word[i])]

        return _has_accepting_cycle((self.initial, 0), succ, lambda n: n[0] in self.accepting)

    def is_empty(self) -> bool:
        """Return whether the automaton accepts no word at all."""

        def succ(q: int) -> list[int]:
            return [d for g, d in self._out[q] if not g.is_false()]

        return not _has_accepting_cycle(self.initial, succ, lambda q: q in self.accepting)

    def to_hoa(self, name: str | None = None) -> str:
        """Return the automaton in HOA v1 format (state-based Büchi acceptance).

        Parameters
        ----------
        name : str, optional
            Written as the ``name:`` header.
        """
        index = {a: j for j, a in enumerate(self.aps)}
        lines = ["HOA: v1"]
        if name is not None:
            lines.append(f"name: {_quote(name)}")
        lines += [
            f"States: {self.n_states}",
            f"Start: {self.initial}",
            "AP: " + " ".join([str(len(self.aps))] + [_quote(a) for a in self.aps]),
            "acc-name: Buchi",
            "Acceptance: 1 Inf(0)",
            "properties: trans-labels explicit-labels state-acc",
            "--BODY--",
        ]
        for q in range(self.n_states):
            lines.append(f"State: {q}" + (" {0}" if q in self.accepting else ""))
            for guard, dst in self._out[q]:
                if not guard.is_false():
                    lines.append(f"[{guard.to_hoa(index)}] {dst}")
        lines.append("--END--")
        return "\n".join(lines) + "\n"

    def to_dot(self, name: str | None = None) -> str:
        """Return a Graphviz ``digraph`` of the automaton (accepting states doubled)."""
        lines = [
            f"digraph {_quote(name or 'buchi')} {{",
            "  rankdir=LR;",
            '  node [shape=circle, fontname="Helvetica"];',
            '  __init [shape=none, label="", width=0];',
            f"  __init -> {self.initial};",
        ]
        for q in range(self.n_states):
            shape = "doublecircle" if q in self.accepting else "circle"
            lines.append(f"  {q} [shape={shape}];")
        for src, guard, dst in self.edges:
            lines.append(f"  {src} -> {dst} [label={_quote(str(guard))}];")
        lines.append("}")
        return "\n".join(lines) + "\n"


def _quote(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'
