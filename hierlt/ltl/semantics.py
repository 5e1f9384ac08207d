"""Direct LTL semantics on lasso words.

A lasso word is ``prefix · loop^ω``: a finite ``prefix`` followed by the
non-empty ``loop`` repeated forever; each letter is the set of atomic
propositions that are true. The word has finitely many distinct suffixes, one
per lasso position ``0 .. len(prefix) + len(loop) - 1``; the successor of the
last position is ``len(prefix)``.

Every subformula is evaluated at every position, bottom-up. The temporal
operators are the usual fixpoints over the lasso positions: ``U``, ``M`` and
``F`` are least fixpoints, ``R``, ``W`` and ``G`` greatest fixpoints. No
automaton is involved, so this module is the reference the translators are
tested against.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from hierlt.errors import InputError
from hierlt.ltl.syntax import Formula, parse

__all__ = ["holds", "holds_at", "evaluate", "Lasso"]

Lasso = tuple[tuple[frozenset[str], ...], tuple[frozenset[str], ...]]
"""A normalized lasso word ``(prefix, loop)``."""


def _normalize(
    prefix: Sequence[Iterable[str]], loop: Sequence[Iterable[str]]
) -> Lasso:
    if isinstance(prefix, str) or isinstance(loop, str):
        raise InputError("prefix and loop must be sequences of letters (sets of propositions)")
    pre = tuple(frozenset(letter) for letter in prefix)
    cyc = tuple(frozenset(letter) for letter in loop)
    if not cyc:
        raise InputError("the loop of a lasso word must not be empty")
    for letter in pre + cyc:
        if not all(isinstance(p, str) for p in letter):
            raise InputError("letters must be sets of proposition names (str)")
    return pre, cyc


def _fixpoint(
    now: list[bool], keep: list[bool], succ: list[int], least: bool
) -> list[bool]:
    """Solve ``v[i] = now[i] or (keep[i] and v[succ[i]])``.

    ``least`` selects the least (``U``-like) or greatest (``W``-like)
    solution.
    """
    n = len(now)
    v = [not least] * n
    while True:
        changed = False
        for i in range(n - 1, -1, -1):
            new = now[i] or (keep[i] and v[succ[i]])
            if new != v[i]:
                v[i] = new
                changed = True
        if not changed:
            return v


def evaluate(
    formula: Formula | str,
    prefix: Sequence[Iterable[str]],
    loop: Sequence[Iterable[str]],
) -> dict[Formula, list[bool]]:
    """Evaluate every subformula at every lasso position.

    Parameters
    ----------
    formula : Formula or str
        The formula (text is parsed with :func:`~hierlt.ltl.syntax.parse`).
    prefix, loop : sequence of iterable of str
        The lasso word; ``loop`` must not be empty.

    Returns
    -------
    dict
        Maps each subformula to its truth values at positions
        ``0 .. len(prefix) + len(loop) - 1``.

    Raises
    ------
    InputError
        If the loop is empty or a letter is not a set of names.
    """
    f = parse(formula) if isinstance(formula, str) else formula
    pre, cyc = _normalize(prefix, loop)
    word = pre + cyc
    n = len(word)
    succ = list(range(1, n)) + [len(pre)]
    val: dict[Formula, list[bool]] = {}
    for g in f.subformulas():
        op = g.op
        a = val[g.args[0]] if g.args else []
        b = val[g.args[1]] if len(g.args) == 2 else []
        if op == "true":
            v = [True] * n
        elif op == "false":
            v = [False] * n
        elif op == "ap":
            v = [g.name in letter for letter in word]
        elif op == "!":
            v = [not x for x in a]
        elif op == "X":
            v = [a[succ[i]] for i in range(n)]
        elif op == "F":
            v = _fixpoint(a, [True] * n, succ, least=True)
        elif op == "G":
            v = _fixpoint([False] * n, a, succ, least=False)
        elif op == "&":
            v = [x and y for x, y in zip(a, b)]
        elif op == "|":
            v = [x or y for x, y in zip(a, b)]
        elif op == "->":
            v = [(not x) or y for x, y in zip(a, b)]
        elif op == "<->":
            v = [x == y for x, y in zip(a, b)]
        elif op == "xor":
            v = [x != y for x, y in zip(a, b)]
        elif op == "U":  # b | (a & X(a U b)), least
            v = _fixpoint(b, a, succ, least=True)
        elif op == "W":  # b | (a & X(a W b)), greatest
            v = _fixpoint(b, a, succ, least=False)
        elif op == "M":  # b & (a | X(a M b)), least
            v = _fixpoint([x and y for x, y in zip(a, b)], b, succ, least=True)
        elif op == "R":  # b & (a | X(a R b)), greatest
            v = _fixpoint([x and y for x, y in zip(a, b)], b, succ, least=False)
        else:  # pragma: no cover - Formula validates its operator
            raise InputError(f"unknown operator {op!r}")
        val[g] = v
    return val


def holds_at(
    formula: Formula | str,
    prefix: Sequence[Iterable[str]],
    loop: Sequence[Iterable[str]],
    position: int,
) -> bool:
    """Return whether ``formula`` holds on the suffix of the lasso word at ``position``.

    Parameters
    ----------
    formula : Formula or str
        The formula.
    prefix, loop : sequence of iterable of str
        The lasso word ``prefix · loop^ω``.
    position : int
        Any non-negative position of the infinite word; positions past the
        prefix are folded into the loop.

    Returns
    -------
    bool
    """
    if position < 0:
        raise InputError(f"position must be non-negative, got {position}")
    f = parse(formula) if isinstance(formula, str) else formula
    values = evaluate(f, prefix, loop)[f]
    k, m = len(prefix), len(values) - len(prefix)
    if position >= k:
        position = k + (position - k) % m
    return values[position]


def holds(
    formula: Formula | str,
    prefix: Sequence[Iterable[str]],
    loop: Sequence[Iterable[str]],
) -> bool:
    """Return whether the lasso word ``prefix · loop^ω`` satisfies ``formula``.

    Parameters
    ----------
    formula : Formula or str
        The formula.
    prefix : sequence of iterable of str
        The finite prefix, one set of true propositions per step (may be
        empty).
    loop : sequence of iterable of str
        The part repeated forever; must not be empty.

    Returns
    -------
    bool

    Examples
    --------
    >>> holds("!p3 U p4", [{"p3"}], [{"p4"}])
    False
    >>> holds("G F a", [], [{"a"}, set()])
    True
    """
    return holds_at(formula, prefix, loop, 0)
