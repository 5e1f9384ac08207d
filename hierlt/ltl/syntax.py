"""LTL abstract syntax and a parser for Spot's formula syntax.

The grammar follows Spot's LTL syntax (the subset without SERE or PSL).

* Constants: ``true false 1 0``.
* Atomic propositions: lowercase identifiers ``[a-z_][a-z0-9_]*`` other than
  the keywords ``true false xor``, or any double-quoted name
  (``"door open"``; ``\\"`` and ``\\\\`` escape a quote and a backslash).
  Like Spot, a bare ``xor`` where an operand is expected is the proposition
  ``xor`` (this is how Spot prints it).
* Unary operators: ``! ~`` (not), ``X``, ``F <>``, ``G []``.
* Binary operators: ``U R V W M`` (``V`` is ``R``), ``& &&``, ``xor ^``,
  ``| ||``, ``->``, ``<->``.

Precedence, tightest first, exactly as in Spot's grammar: the unary
operators; ``U R W M`` (right associative); ``&``; ``xor``; ``|``; ``->`` and
``<->`` (one level, right associative: ``a -> b <-> c`` is
``a -> (b <-> c)``, as Spot reads it). ``&``, ``xor`` and ``|`` associate to
the left. So ``G a & b`` is ``(G a) & b`` and ``!a U b`` is ``(!a) U b``.

Because propositions are lowercase, an uppercase operator letter before a
name starts a new token: ``GFp0`` reads as ``G F p0``, as Spot prints and
reads it. An uppercase letter *inside* a name (``aUb``, which Spot reads as
one proposition) is a syntax error rather than a silent disagreement.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from functools import cached_property

from hierlt.errors import FormulaSyntaxError, InputError

__all__ = [
    "Formula",
    "parse",
    "TRUE",
    "FALSE",
    "prop",
    "UNARY_OPS",
    "BINARY_OPS",
    "NNF_OPS",
    "MAX_TOKENS",
    "FormulaTooLarge",
]

MAX_TOKENS = 200_000
"""Largest formula :func:`parse` accepts, in tokens (names, operators, parentheses).

A bound on memory before anything is built: 3000 conjuncts are about 6000
tokens. Translation has its own budgets (see :mod:`hierlt.ltl.budget`).
"""


class FormulaTooLarge(InputError):
    """A formula with more than :data:`MAX_TOKENS` tokens: bad input (exit 2), refused
    before parsing because no translation of it could fit a budget."""

UNARY_OPS: frozenset[str] = frozenset({"!", "X", "F", "G"})
"""Operators with one argument."""
BINARY_OPS: frozenset[str] = frozenset({"&", "|", "xor", "->", "<->", "U", "R", "W", "M"})
"""Operators with two arguments."""
NNF_OPS: frozenset[str] = frozenset(
    {"true", "false", "ap", "!", "X", "F", "G", "&", "|", "U", "R", "W", "M"}
)
"""Operators left in negation normal form (``!`` only on propositions)."""

_KEYWORDS = frozenset({"true", "false", "xor"})
_PLAIN_NAME = re.compile(r"[a-z_][a-z0-9_]*\Z")


@dataclass(frozen=True, eq=False)
class Formula:
    """An immutable, hashable LTL formula node.

    Parameters
    ----------
    op : str
        ``"true"``, ``"false"``, ``"ap"``, a unary operator of
        :data:`UNARY_OPS` or a binary operator of :data:`BINARY_OPS`.
    args : tuple of Formula
        The operands: none for constants and propositions, one for unary and
        two for binary operators.
    name : str, optional
        The proposition's name when ``op == "ap"``.

    Notes
    -----
    Equality is structural. ``str(f)`` is text that both :func:`parse` and
    Spot read back as the same formula. Operators ``&`` ``|`` ``~`` build
    conjunctions, disjunctions and negations.
    """

    op: str
    args: tuple[Formula, ...] = ()
    name: str | None = None
    _hash: int = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        arity = 1 if self.op in UNARY_OPS else 2 if self.op in BINARY_OPS else 0
        if self.op not in UNARY_OPS | BINARY_OPS | {"true", "false", "ap"}:
            raise ValueError(f"unknown LTL operator {self.op!r}")
        if len(self.args) != arity or (self.op == "ap") != (self.name is not None):
            raise ValueError(f"malformed {self.op!r} node")
        object.__setattr__(self, "_hash", hash((self.op, self.name, self.args)))

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Formula):
            return False
        stack = [(self, other)]      # iterative: formulas may be thousands of levels deep
        while stack:
            f, g = stack.pop()
            if f is g:
                continue
            if f._hash != g._hash or f.op != g.op or f.name != g.name:
                return False
            stack.extend(zip(f.args, g.args))
        return True

    # -- convenience builders ------------------------------------------------
    def __and__(self, other: Formula) -> Formula:
        return Formula("&", (self, other))

    def __or__(self, other: Formula) -> Formula:
        return Formula("|", (self, other))

    def __invert__(self) -> Formula:
        return Formula("!", (self,))

    # -- queries -------------------------------------------------------------
    def props(self) -> frozenset[str]:
        """Return the set of atomic-proposition names in the formula."""
        return frozenset(self.aps)

    @cached_property
    def aps(self) -> tuple[str, ...]:
        """Atomic propositions of the formula, **sorted** by name."""
        found: set[str] = set()
        stack = [self]
        while stack:
            f = stack.pop()
            if f.op == "ap":
                found.add(f.name)  # type: ignore[arg-type]
            stack.extend(f.args)
        return tuple(sorted(found))

    def subformulas(self) -> tuple[Formula, ...]:
        """Return the distinct subformulas, children before parents."""
        return tuple(_postorder(self))

    def size(self) -> int:
        """Return the number of nodes of the syntax tree (shared subtrees counted each time)."""
        sizes: dict[Formula, int] = {}
        for f in _postorder(self):
            sizes[f] = 1 + sum(sizes[a] for a in f.args)
        return sizes[self]

    # -- transformations -----------------------------------------------------
    def nnf(self) -> Formula:
        """Return an equivalent formula in negation normal form.

        ``->``, ``<->`` and ``xor`` are expanded, and negations are pushed
        down to the propositions, so the result only uses :data:`NNF_OPS`.
        (``<->`` and ``xor`` duplicate their operands, so nested
        equivalences grow exponentially.)
        """
        return _nnf(self)

    # -- printing ------------------------------------------------------------
    def __str__(self) -> str:
        text: dict[Formula, str] = {}
        for f in _postorder(self):
            op, args = f.op, f.args
            if op in ("true", "false"):
                text[f] = op
            elif op == "ap":
                text[f] = _format_name(f.name)  # type: ignore[arg-type]
            elif op in UNARY_OPS:
                a = text[args[0]]
                text[f] = op + (f"({a})" if args[0].op in BINARY_OPS else a)
            else:
                left, right = args
                ls, rs = text[left], text[right]
                if left.op in BINARY_OPS and not (left.op == op and op in ("&", "|")):
                    ls = f"({ls})"
                if right.op in BINARY_OPS:
                    rs = f"({rs})"
                text[f] = f"{ls} {op} {rs}"
        return text[self]

    def __repr__(self) -> str:
        return f"parse({str(self)!r})"


TRUE = Formula("true")
"""The constant ``true``."""
FALSE = Formula("false")
"""The constant ``false``."""


def prop(name: str) -> Formula:
    """Return the atomic proposition ``name``."""
    return Formula("ap", name=name)


def _format_name(name: str) -> str:
    if _PLAIN_NAME.match(name) and name not in _KEYWORDS:
        return name
    return '"' + name.replace("\\", "\\\\").replace('"', '\\"') + '"'


_DUAL = {"U": "R", "R": "U", "W": "M", "M": "W", "F": "G", "G": "F", "&": "|", "|": "&"}


def _postorder(root: Formula) -> list[Formula]:
    """The distinct subformulas of ``root``, children before parents (iterative)."""
    seen: dict[Formula, None] = {}
    stack: list[tuple[Formula, bool]] = [(root, False)]
    while stack:
        f, done = stack.pop()
        if f in seen:
            continue
        if done:
            seen[f] = None
        else:
            stack.append((f, True))
            stack.extend((a, False) for a in reversed(f.args) if a not in seen)
    return list(seen)


def _nnf(root: Formula) -> Formula:
    """Negation normal form of ``root``: the one NNF of hierlt (the builtin
    translator starts from it). Iterative, memoized on (subformula, polarity)."""
    memo: dict[tuple[Formula, bool], Formula] = {}
    stack: list[tuple[Formula, bool]] = [(root, False)]
    while stack:
        f, neg = stack[-1]
        if (f, neg) in memo:
            stack.pop()
            continue
        needs = _nnf_needs(f, neg)
        todo = [k for k in needs if k not in memo]
        if todo:
            stack.extend(todo)
            continue
        stack.pop()
        memo[(f, neg)] = _nnf_node(f, neg, memo)
    return memo[(root, False)]


def _nnf_needs(f: Formula, neg: bool) -> list[tuple[Formula, bool]]:
    """The (subformula, polarity) pairs whose NNF the NNF of ``(f, neg)`` is built from."""
    op, args = f.op, f.args
    if op == "!":
        return [(args[0], not neg)]
    if op == "->":
        return [(args[0], not neg), (args[1], neg)]
    if op in ("<->", "xor"):
        return [(a, p) for a in args for p in (False, True)]
    return [(a, neg) for a in args]


def _nnf_node(f: Formula, neg: bool, memo: dict[tuple[Formula, bool], Formula]) -> Formula:
    op, args = f.op, f.args
    if op in ("true", "false"):
        return f if not neg else (FALSE if op == "true" else TRUE)
    if op == "ap":
        return Formula("!", (f,)) if neg else f
    if op == "!":
        return memo[(args[0], not neg)]
    if op == "X":
        return Formula("X", (memo[(args[0], neg)],))
    if op in ("F", "G"):
        return Formula(_DUAL[op] if neg else op, (memo[(args[0], neg)],))
    if op == "->":  # a -> b == !a | b
        x, y = memo[(args[0], not neg)], memo[(args[1], neg)]
        return Formula("&" if neg else "|", (x, y))
    if op in ("<->", "xor"):
        # a <-> b == (a & b) | (!a & !b);  a xor b == (a & !b) | (!a & b)
        a, b = args
        flip = (op == "xor") != neg
        x, y = memo[(a, False)], memo[(b, flip)]
        nx, ny = memo[(a, True)], memo[(b, not flip)]
        return Formula("|", (Formula("&", (x, y)), Formula("&", (nx, ny))))
    new_op = _DUAL[op] if neg else op  # & | U R W M
    return Formula(new_op, (memo[(args[0], neg)], memo[(args[1], neg)]))


# ----------------------------------------------------------------------------
# Lexer and parser
# ----------------------------------------------------------------------------

_SYMBOLS = (
    ("<->", "<->"),
    ("->", "->"),
    ("<>", "F"),
    ("[]", "G"),
    ("&&", "&"),
    ("||", "|"),
    ("&", "&"),
    ("|", "|"),
    ("!", "!"),
    ("~", "!"),
    ("^", "xor"),
    ("(", "("),
    (")", ")"),
)
_LETTER_OPS = {"X": "X", "F": "F", "G": "G", "U": "U", "R": "R", "V": "R", "W": "W", "M": "M"}
_IDENT = re.compile(r"[a-z_][a-zA-Z0-9_]*")
_NUMBER = re.compile(r"[0-9]+")

# binary operator -> (precedence, right associative); larger binds tighter
_BINARY_PREC = {
    "->": (1, True),
    "<->": (1, True),
    "|": (2, False),
    "xor": (3, False),
    "&": (4, False),
    "U": (5, True),
    "R": (5, True),
    "W": (5, True),
    "M": (5, True),
}


@dataclass(frozen=True)
class _Token:
    kind: str  # an operator, "(", ")", "ap", "const", "end"
    col: int
    text: str
    value: str | None = None


def _tokenize(text: str) -> list[_Token]:
    tokens: list[_Token] = []
    i, n = 0, len(text)
    while i < n:
        if len(tokens) >= MAX_TOKENS:
            raise FormulaTooLarge(
                f"the formula has more than {MAX_TOKENS} tokens ({n} characters); "
                "no translator handles formulas this large, so it is refused before parsing"
            )
        c = text[i]
        if c.isspace():
            i += 1
            continue
        for sym, kind in _SYMBOLS:
            if text.startswith(sym, i):
                tokens.append(_Token(kind, i, sym))
                i += len(sym)
                break
        else:
            if c in _LETTER_OPS:
                tokens.append(_Token(_LETTER_OPS[c], i, c))
                i += 1
            elif m := _IDENT.match(text, i):
                word = m.group()
                upper = next((k for k, ch in enumerate(word) if ch.isupper()), None)
                if upper is not None:  # Spot would read "aUb" as one proposition
                    raise FormulaSyntaxError(
                        "uppercase letter in a proposition name: put spaces around "
                        "operators or double-quote the name",
                        text,
                        i + upper,
                    )
                if word == "xor":
                    tokens.append(_Token("xor", i, word))
                elif word in ("true", "false"):
                    tokens.append(_Token("const", i, word, word))
                else:
                    tokens.append(_Token("ap", i, word, word))
                i = m.end()
            elif m := _NUMBER.match(text, i):
                if m.group() not in ("0", "1"):
                    raise FormulaSyntaxError(
                        f"unexpected number {m.group()!r} (only the constants 0 and 1)", text, i
                    )
                tokens.append(_Token("const", i, m.group(), "true" if m.group() == "1" else "false"))
                i = m.end()
            elif c == '"':
                j, name = i + 1, []
                while j < n and text[j] != '"':
                    if text[j] == "\\" and j + 1 < n:
                        j += 1
                    name.append(text[j])
                    j += 1
                if j >= n:
                    raise FormulaSyntaxError("unterminated quoted proposition", text, i)
                tokens.append(_Token("ap", i, text[i : j + 1], "".join(name)))
                i = j + 1
            else:
                hint = " (propositions are lowercase or double-quoted)" if c.isalpha() else ""
                raise FormulaSyntaxError(f"unexpected character {c!r}{hint}", text, i)
    tokens.append(_Token("end", n, ""))
    return tokens


def _parse_tokens(text: str, tokens: list[_Token]) -> Formula:
    """Operator-precedence parse with explicit stacks (no recursion, any depth).

    ``ops`` holds ``"("`` tokens, unary operator tokens and binary operator
    tokens; ``vals`` the operands built so far.
    """
    ops: list[_Token] = []
    vals: list[Formula] = []

    def fail(message: str, tok: _Token) -> FormulaSyntaxError:
        return FormulaSyntaxError(message, text, tok.col)

    def reduce_binary() -> None:
        right, left = vals.pop(), vals.pop()
        vals.append(Formula(ops.pop().kind, (left, right)))

    def operand_done() -> None:  # unary operators bind tightest
        while ops and ops[-1].kind in UNARY_OPS:
            vals.append(Formula(ops.pop().kind, (vals.pop(),)))

    if tokens[0].kind == "end":
        raise fail("empty formula", tokens[0])
    expect_operand = True
    for k, tok in enumerate(tokens):
        kind = tok.kind
        if expect_operand:
            if kind in UNARY_OPS or kind == "(":
                ops.append(tok)
                continue
            if kind == "ap" or (kind == "xor" and tok.text == "xor"):  # Spot reads a bare xor so
                vals.append(prop(tok.value if kind == "ap" else "xor"))  # type: ignore[arg-type]
            elif kind == "const":
                vals.append(TRUE if tok.value == "true" else FALSE)
            elif kind == "end":
                raise fail(f"expected a formula after {tokens[k - 1].text!r}", tok)
            else:
                raise fail(f"expected a formula, got {tok.text!r}", tok)
            expect_operand = False
            operand_done()
        elif kind in _BINARY_PREC:
            prec, right_assoc = _BINARY_PREC[kind]
            while ops and ops[-1].kind in _BINARY_PREC:
                top = _BINARY_PREC[ops[-1].kind][0]
                if top < prec or (top == prec and right_assoc):
                    break
                reduce_binary()
            ops.append(tok)
            expect_operand = True
        else:
            while ops and ops[-1].kind in _BINARY_PREC:
                reduce_binary()
            opened = ops[-1] if ops else None
            if kind == ")":
                if opened is None:
                    raise fail("unbalanced ')'", tok)
                ops.pop()
                operand_done()
            elif opened is not None:
                raise fail(f"expected ')' to close the '(' at column {opened.col + 1}", tok)
            elif kind != "end":
                raise fail(f"expected a binary operator, got {tok.text!r}", tok)
    return vals[0]


def parse(text: str) -> Formula:
    """Parse an LTL formula written in Spot's syntax.

    The parser has no recursion, so the nesting depth is not limited; the
    size is: a formula of more than :data:`MAX_TOKENS` tokens raises
    :class:`FormulaTooLarge` (an :class:`~hierlt.errors.InputError`, exit 2)
    before anything is built, since neither translator could handle it.

    Parameters
    ----------
    text : str
        The formula, e.g. ``"G F p2 & (!p3 U p4)"``.

    Returns
    -------
    Formula
        The syntax tree (no simplification is applied).

    Raises
    ------
    FormulaSyntaxError
        If ``text`` is not a formula; ``column`` is the 0-based offset of the
        offending token (the end of the text when input ends too early).
    FormulaTooLarge
        If ``text`` has more than :data:`MAX_TOKENS` tokens.
    """
    if not isinstance(text, str):
        raise FormulaSyntaxError(f"expected a string, got {type(text).__name__}", str(text), 0)
    return _parse_tokens(text, _tokenize(text))
