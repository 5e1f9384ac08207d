"""A pure-Python LTL to Büchi translator.

The translation has five steps.

1. **Rewriting.** The formula is put in negation normal form on hash-consed
   nodes while local equivalences are applied: constant folding, ``F F a =
   F a``, ``G G a = G a``, ``F G F a = G F a``, ``a U F b = F b``,
   ``G(a R b) = G b``, ``c & G(c & y) = G(c & y)``, ``X true = true``, ...
2. **Tableau.** A tableau in the style of Gerth–Peled–Vardi–Wolper, built
   on transitions as in Couvreur's on-the-fly algorithm: a state is a
   formula (a conjunction of obligations); expanding it into the disjunctive
   normal form ``⋁ cube ∧ X next`` gives its edges. Each edge records the
   eventualities (``U``, ``F``, ``M``) it *postpones*; an eventuality's
   acceptance set holds the edges that do not postpone it. Terms subsumed
   by another term (weaker cube, fewer obligations and promises) are
   dropped, and so are conjuncts of a state that do not change its terms.
   The result is a transition-based generalized Büchi automaton.
3. **Degeneralization** (:mod:`hierlt.ltl.degeneralize`). SCC by SCC:
   states that cannot reach an accepting cycle are removed, acceptance sets
   trivially met inside an SCC are ignored there, and the usual counter
   (level) construction yields state-based Büchi acceptance; levels are only
   tracked inside accepting SCCs (two choices of entry level are tried, the
   smaller result is kept).
4. **Reduction.** Guards are handled as truth tables; states equivalent
   under direct or reverse simulation are merged, edges to "little
   brothers" are removed and parallel edges are merged, until nothing
   changes.
5. **Weak deterministic minimization.** For few propositions the subset
   construction is tried: when the property is an obligation it gives a
   weak deterministic automaton, which is minimized and used if it is not
   larger. It is *verified* first, against the automaton and against the
   automaton of the negation, so a wrong guess costs time, never
   correctness.

Guards are finally written as irredundant sums of products. Steps 4 and 5
need truth tables over all propositions, so they are skipped for formulas
with more than :data:`MAX_SIMULATION_APS` (resp. :data:`MAX_WDBA_APS`)
propositions; the automaton is then correct but larger.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Iterable

from hierlt.errors import InputError
from hierlt.ltl.automaton import Buchi, Guard
from hierlt.ltl.budget import Meter, TranslationBudget
from hierlt.ltl.degeneralize import GEdge, Generalized
from hierlt.ltl.reduction import MAX_SIMULATION_STATES, _prune, _reduce_sba, _restrict, _Table, _wdba
from hierlt.ltl.syntax import Formula, parse

__all__ = ["translate_builtin", "MAX_SIMULATION_APS", "MAX_SIMULATION_STATES", "MAX_WDBA_APS"]

log = logging.getLogger(__name__)

MAX_SIMULATION_APS = 16
"""Largest proposition count for which the simulation-based reduction runs."""


class _Node:
    """A hash-consed NNF formula node; equal formulas are the same object."""

    __slots__ = ("op", "args", "name", "uid")

    def __init__(self, op: str, args: tuple[_Node, ...], name: str | None, uid: int) -> None:
        self.op, self.args, self.name, self.uid = op, args, name, uid

    def __repr__(self) -> str:  # pragma: no cover - debugging aid
        if self.op in ("t", "f"):
            return self.op
        if self.op in ("ap", "nap"):
            return ("!" if self.op == "nap" else "") + str(self.name)
        if self.op in ("&", "|"):
            return "(" + f" {self.op} ".join(map(repr, self.args)) + ")"
        if len(self.args) == 1:
            return f"{self.op}{self.args[0]!r}"
        return f"({self.args[0]!r} {self.op} {self.args[1]!r})"


# A tableau term: (positive APs, negative APs, next obligations, promises).
_Term = tuple[frozenset[str], frozenset[str], frozenset[_Node], frozenset[_Node]]
_EMPTY: frozenset = frozenset()
_ONE: _Term = (_EMPTY, _EMPTY, _EMPTY, _EMPTY)


def _reduce(terms: Iterable[_Term]) -> list[_Term]:
    """Drop duplicate and subsumed terms (subsumed: every component a superset)."""
    kept: list[_Term] = []
    for t in sorted(set(terms), key=lambda t: (len(t[0]) + len(t[1]), len(t[2]), len(t[3]))):
        if not any(
            k[0] <= t[0] and k[1] <= t[1] and k[2] <= t[2] and k[3] <= t[3] for k in kept
        ):
            kept.append(t)
    return kept


def _entails(eds: list[_Term], ecs: list[_Term]) -> bool:
    """Return whether every term of ``eds`` is subsumed by some term of ``ecs``."""
    return all(
        any(c[0] <= d[0] and c[1] <= d[1] and c[2] <= d[2] and c[3] <= d[3] for c in ecs)
        for d in eds
    )


def _support(terms: list[_Term]) -> tuple[set[str], set[_Node]]:
    aps: set[str] = set()
    nodes: set[_Node] = set()
    for p, n, x, r in terms:
        aps.update(p, n)
        nodes.update(x, r)
    return aps, nodes


def _product(xs: list[_Term], ys: list[_Term]) -> list[_Term]:
    """Return the reduced conjunction of two reduced term lists."""
    out = []
    for p1, n1, x1, r1 in xs:
        for p2, n2, x2, r2 in ys:
            pos, neg = p1 | p2, n1 | n2
            if pos.isdisjoint(neg):
                out.append((pos, neg, x1 | x2, r1 | r2))
    # Over disjoint supports, a term of the product subsumes another only if
    # both of its parts do: the product of reduced lists is reduced.
    (ax, nx), (ay, ny) = _support(xs), _support(ys)
    if ax.isdisjoint(ay) and nx.isdisjoint(ny):
        return out
    return _reduce(out)


def _operands(f: Formula) -> list[Formula]:
    """The children of ``f``, with a whole chain of ``&`` (``|``) read as one n-ary node."""
    if f.op not in ("&", "|"):
        return [a for a in f.args if f.op != "!"]
    out, stack = [], [f]
    while stack:
        g = stack.pop()
        if g.op == f.op:
            stack.extend(reversed(g.args))
        else:
            out.append(g)
    return out


MAX_STATE_CONJUNCTS = 64
"""States with more conjuncts skip the (quadratic) removal of redundant conjuncts."""


#: F and G rewrite dually: per operator, its dual, the operator whose right operand it
#: keeps, and the operator it joins with ``conj`` (F) or ``disj`` (G).
_EVENTUALLY_ALWAYS = {"F": ("G", "U", "M", "conj"), "G": ("F", "R", "W", "disj")}


class _Builder:
    """Node factory (with rewriting) and tableau expansion for one translation."""

    def __init__(self, meter: Meter) -> None:
        self.meter = meter
        self._table: dict[tuple, _Node] = {}
        self._expansions: dict[_Node, list[_Term]] = {}
        self._states: dict[_Node, _Node] = {}
        self.true = self._mk("t")
        self.false = self._mk("f")

    def _mk(self, op: str, args: tuple[_Node, ...] = (), name: str | None = None) -> _Node:
        key = (op, tuple(a.uid for a in args), name)
        node = self._table.get(key)
        if node is None:
            node = self._table[key] = _Node(op, args, name, len(self._table))
        return node

    # -- constructors with rewriting ----------------------------------------
    def lit(self, name: str, positive: bool) -> _Node:
        return self._mk("ap" if positive else "nap", (), name)

    def _flatten(self, op: str, items: Iterable[_Node]) -> set[_Node] | None:
        """Flatten ``op`` children; ``None`` means the absorbing constant."""
        absorbing, neutral = (self.false, self.true) if op == "&" else (self.true, self.false)
        flat: set[_Node] = set()
        for c in items:
            if c is absorbing:
                return None
            if c is neutral:
                continue
            flat.update(c.args if c.op == op else (c,))
        pos = {c.name for c in flat if c.op == "ap"}
        if any(c.op == "nap" and c.name in pos for c in flat):
            return None
        return flat

    def _nary(self, op: str, items: Iterable[_Node]) -> _Node:
        flat = self._flatten(op, items)
        absorbing, neutral = (self.false, self.true) if op == "&" else (self.true, self.false)
        if flat is None:
            return absorbing
        # c & G(c & y) = G(c & y), c | F(c | y) = F(c | y): the G (F) node expands
        # its argument at every step, so c is redundant (the tableau is the same)
        wrapper = "G" if op == "&" else "F"
        for w in [c for c in flat if c.op == wrapper]:
            inner = w.args[0]
            flat.difference_update(inner.args if inner.op == op else (inner,))
        if not flat:
            return neutral
        if len(flat) == 1:
            return next(iter(flat))
        return self._mk(op, tuple(sorted(flat, key=lambda c: c.uid)))

    def conj(self, items: Iterable[_Node]) -> _Node:
        return self._nary("&", items)

    def disj(self, items: Iterable[_Node]) -> _Node:
        return self._nary("|", items)

    def unary(self, op: str, a: _Node) -> _Node:
        if a is self.true or a is self.false:
            return a
        if op in _EVENTUALLY_ALWAYS:
            dual, keeps_right, joins, join = _EVENTUALLY_ALWAYS[op]
            if a.op == op or (a.op == dual and a.args[0].op == op):
                return a  # F F x = F x;  F G F x = G F x;  G G x = G x;  G F G x = F G x
            if a.op == keeps_right:
                return self.unary(op, a.args[1])  # F(x U y) = F y;  G(x R y) = G y
            if a.op == joins:
                return self.unary(op, getattr(self, join)(a.args))  # F(x M y) = F(x & y)
            if a.op == "X":
                return self.unary("X", self.unary(op, a.args[0]))
        return self._mk(op, (a,))

    def binary(self, op: str, a: _Node, b: _Node) -> _Node:
        t, f = self.true, self.false
        if a is b:
            return a
        if op in ("U", "R"):  # dual: U with (f, t, F) is R with (t, f, G)
            stop, go, eventual = (f, t, "F") if op == "U" else (t, f, "G")
            if b is t or b is f or a is stop:
                return b
            if a is go:
                return self.unary(eventual, b)
            if b.op == eventual:
                return b  # a U F b = F b;  a R G b = G b
        elif op in ("W", "M"):  # dual: W with (t, f, G) is M with (f, t, F)
            top, bottom, eventual = (t, f, "G") if op == "W" else (f, t, "F")
            if b is top or a is top:
                return top
            if a is bottom:
                return b
            if b is bottom:
                return self.unary(eventual, a)
        return self._mk(op, (a, b))

    # -- conversion from the public AST --------------------------------------
    def convert(self, formula: Formula) -> _Node:
        """Return the rewritten node equivalent to ``formula`` (from its NNF, iteratively).

        A chain of ``&`` (or ``|``) becomes one n-ary node at once, so 3000
        conjuncts cost linear, not quadratic, time.
        """
        memo: dict[Formula, _Node] = {}
        root = formula.nnf()
        stack = [root]
        while stack:
            f = stack[-1]
            if f in memo:
                stack.pop()
                continue
            kids = _operands(f)
            todo = [k for k in kids if k not in memo]
            if todo:
                stack.extend(todo)
                continue
            stack.pop()
            self.meter.tick(256)
            memo[f] = self._convert_one(f, [memo[k] for k in kids])
        return memo[root]

    def _convert_one(self, f: Formula, parts: list[_Node]) -> _Node:
        op = f.op
        if op in ("true", "false"):
            return self.true if op == "true" else self.false
        if op == "ap":
            return self.lit(f.name, True)  # type: ignore[arg-type]
        if op == "!":                       # NNF: only on a proposition
            return self.lit(f.args[0].name, False)  # type: ignore[arg-type]
        if op in ("X", "F", "G"):
            return self.unary(op, parts[0])
        if op in ("&", "|"):
            return self.conj(parts) if op == "&" else self.disj(parts)
        return self.binary(op, parts[0], parts[1])  # U R W M

    # -- tableau expansion ------------------------------------------------------
    def state(self, node: _Node) -> _Node:
        """Drop the conjuncts of a state that do not change its expansion.

        A conjunct ``c`` is dropped when another conjunct ``d`` has, for each of
        its terms, a term of ``c`` that subsumes it: the state's terms are then
        exactly those without ``c``, so both states have the same edges (the
        edge is redirected to a bisimilar state).
        """
        if node.op != "&" or len(node.args) > MAX_STATE_CONJUNCTS:
            return node
        cached = self._states.get(node)
        if cached is not None:
            return cached
        keep = list(node.args)
        for c in sorted(node.args, key=lambda c: -c.uid):
            self.meter.tick()
            ec = self.expand(c)
            if any(d is not c and _entails(self.expand(d), ec) for d in keep):
                keep.remove(c)
        out = node if len(keep) == len(node.args) else self.conj(keep)
        self._states[node] = out
        return out

    def expand(self, node: _Node) -> list[_Term]:
        """Return the DNF terms ``cube ∧ X next`` (with promises) equivalent to ``node``."""
        done = self._expansions
        stack = [node]
        while stack:                 # children first, without recursion
            n = stack[-1]
            if n in done:
                stack.pop()
                continue
            todo = [a for a in n.args if a not in done] if n.op != "X" else []
            if todo:
                stack.extend(todo)
                continue
            stack.pop()
            done[n] = out = self._expand_one(n)
            self.meter.edges(len(out), "expansion of one tableau state")
        return done[node]

    def _conj(self, xs: list[_Term], ys: list[_Term]) -> list[_Term]:
        """``_product``, refused before it is built when it could exceed the edge budget."""
        self.meter.edges(len(xs) * len(ys), "expansion of one tableau state")
        self.meter.tick(16)
        return _product(xs, ys)

    def _expand_one(self, node: _Node) -> list[_Term]:
        op, args = node.op, node.args
        expand = self._expansions.__getitem__
        me = frozenset((node,))
        postpone: _Term = (_EMPTY, _EMPTY, me, _EMPTY)
        promise: _Term = (_EMPTY, _EMPTY, me, me)
        if op == "t":
            out = [_ONE]
        elif op == "f":
            out = []
        elif op == "ap":
            out = [(frozenset((str(node.name),)), _EMPTY, _EMPTY, _EMPTY)]
        elif op == "nap":
            out = [(_EMPTY, frozenset((str(node.name),)), _EMPTY, _EMPTY)]
        elif op == "&":
            out = [_ONE]
            for a in args:
                out = self._conj(out, expand(a))
        elif op == "|":
            out = _reduce(t for a in args for t in expand(a))
        elif op == "X":
            out = [(_EMPTY, _EMPTY, frozenset(args), _EMPTY)]
        elif op == "F":
            out = _reduce([*expand(args[0]), promise])
        elif op == "G":
            out = self._conj(expand(args[0]), [postpone])
        else:
            ea, eb = expand(args[0]), expand(args[1])
            if op == "U":
                out = _reduce([*eb, *self._conj(ea, [promise])])
            elif op == "W":
                out = _reduce([*eb, *self._conj(ea, [postpone])])
            elif op == "R":
                out = _reduce([*self._conj(ea, eb), *self._conj(eb, [postpone])])
            elif op == "M":
                out = _reduce([*self._conj(ea, eb), *self._conj(eb, [promise])])
            else:  # pragma: no cover
                raise InputError(f"unknown node {op!r}")
        return out


# ----------------------------------------------------------------------------
# Automaton construction
# ----------------------------------------------------------------------------

def _tableau(builder: _Builder, root: _Node) -> tuple[int, list[GEdge], int]:
    """Explore the tableau from ``root``.

    Returns the state count, the edges with acceptance marks, and the mask of
    all marks (one mark per eventuality that is ever postponed).
    """
    root = builder.state(root)
    index: dict[_Node, int] = {root: 0}
    queue = deque([root])
    raw: list[tuple[int, frozenset[str], frozenset[str], int, frozenset[_Node]]] = []
    meter = builder.meter
    while queue:
        node = queue.popleft()
        src = index[node]
        meter.states(len(index))
        meter.edges(len(raw))
        for pos, neg, nexts, proms in builder.expand(node):
            dst_node = builder.state(builder.conj(sorted(nexts, key=lambda n: n.uid)))
            if dst_node is builder.false:
                continue
            if dst_node not in index:
                index[dst_node] = len(index)
                queue.append(dst_node)
            raw.append((src, pos, neg, index[dst_node], proms))
    promised = sorted({p for *_, proms in raw for p in proms}, key=lambda n: n.uid)
    bit = {p: 1 << i for i, p in enumerate(promised)}
    all_marks = (1 << len(promised)) - 1
    edges = [
        (s, pos, neg, d, all_marks & ~sum(bit[p] for p in proms))
        for s, pos, neg, d, proms in raw
    ]
    return len(index), edges, all_marks


def _empty(aps: tuple[str, ...]) -> Buchi:
    return Buchi(aps, 1, 0, frozenset(), (), backend="builtin")


# ----------------------------------------------------------------------------
# Entry point
# ----------------------------------------------------------------------------

MAX_WDBA_APS = 10
"""Largest proposition count for which the weak deterministic minimization is tried."""


def _nba(
    builder: _Builder, f: Formula, aps: tuple[str, ...], reduce: bool = True
) -> tuple[_Table, set[int]] | Generalized | None:
    """Translate (and reduce); ``None`` if empty, the raw TGBA if there are too many APs."""
    root = builder.convert(f)
    if root is builder.false:
        return None
    tgba = Generalized(*_tableau(builder, root), builder.meter)
    if 0 not in tgba.useful:
        return None
    if len(aps) > MAX_SIMULATION_APS:
        return tgba
    tables = {
        (pos, neg): Guard(((pos, neg),)).to_truth_table(aps)
        for state_edges in tgba.out
        for _, pos, neg, _, _ in state_edges
    }
    best: tuple[_Table, set[int]] | None = None
    tries = (True, False) if reduce and tgba.has_levels() and len(tgba.out) <= 100 else (True,)
    for enter_top in tries:
        n, sba_edges, acc = tgba.degeneralize(enter_top)
        out: _Table = [{} for _ in range(n)]
        for src, k, dst, q in sba_edges:
            _, pos, neg, _, _ = tgba.out[q][k]
            out[src][dst] = out[src].get(dst, 0) | tables[(pos, neg)]
        _, out, acc = _restrict(0, out, acc, _prune(0, out, acc))
        if reduce:
            out, acc = _reduce_sba(out, acc, builder.meter)
        log.debug("degeneralized (enter_top=%s): %d -> %d states", enter_top, n, len(out))
        if best is None or (len(out), sum(map(len, out))) < (len(best[0]), sum(map(len, best[0]))):
            best = (out, acc)
    return best


def translate_builtin(formula: Formula | str, *, budget: TranslationBudget | None = None) -> Buchi:
    """Translate an LTL formula to a state-based Büchi automaton, without Spot.

    Parameters
    ----------
    formula : Formula or str
        The formula; text is parsed with :func:`~hierlt.ltl.syntax.parse`.
    budget : TranslationBudget, optional
        Limits on states, edges and time (default ``TranslationBudget()``).

    Returns
    -------
    Buchi
        An automaton accepting exactly the words that satisfy the formula;
        ``aps`` are the formula's propositions (sorted), ``backend`` is
        ``"builtin"``. An unsatisfiable formula gives one non-accepting state
        without edges.

    Raises
    ------
    BudgetExceeded
        When the automaton would exceed ``budget`` (checked before the
        memory is allocated, and against the clock as the work goes).
    """
    f = parse(formula) if isinstance(formula, str) else formula
    if not isinstance(f, Formula):
        raise InputError(f"expected a formula or its text, got {type(formula).__name__}")
    aps = f.aps
    builder = _Builder((budget or TranslationBudget()).meter())
    nba = _nba(builder, f, aps)
    if nba is None:
        return _empty(aps)
    if isinstance(nba, Generalized):
        return _from_cubes(aps, nba)
    out, acc = nba
    if len(out) > 1 and len(aps) <= MAX_WDBA_APS:

        def negation() -> tuple[_Table, set[int]] | None:
            neg = _nba(builder, Formula("!", (f,)), aps, reduce=False)
            assert not isinstance(neg, Generalized)  # few propositions
            return neg

        weak = _wdba(out, acc, len(aps), negation, builder.meter)
        if weak is not None and len(weak[0]) <= len(out):
            log.debug("weak deterministic automaton: %d -> %d states", len(out), len(weak[0]))
            out, acc = weak
    table_edges = tuple(
        (q, Guard.from_truth_table(g, aps), d) for q in range(len(out)) for d, g in sorted(out[q].items())
    )
    return Buchi(aps, len(out), 0, frozenset(acc), table_edges, backend="builtin")


def _from_cubes(aps: tuple[str, ...], tgba: Generalized) -> Buchi:
    """Assemble the automaton from cube guards, without reduction (many propositions)."""
    n, edges, acc = tgba.degeneralize(True)
    merged: dict[tuple[int, int], list[tuple[frozenset[str], frozenset[str]]]] = {}
    for src, k, dst, q in edges:
        _, pos, neg, _, _ = tgba.out[q][k]
        cubes = merged.setdefault((src, dst), [])
        if not any(p <= pos and m <= neg for p, m in cubes):
            cubes[:] = [(p, m) for p, m in cubes if not (pos <= p and neg <= m)]
            cubes.append((pos, neg))
    out_edges = tuple(
        (s, Guard(tuple(sorted(c, key=lambda x: (sorted(x[0]), sorted(x[1]))))), d)
        for (s, d), c in sorted(merged.items())
    )
    return Buchi(aps, n, 0, frozenset(acc), out_edges, backend="builtin")
