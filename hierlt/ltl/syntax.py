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

from hierlt.errors import FormulaSyntaxError

__all__ = [
    "Formula",
    "parse",
    "TRUE",
    "FALSE",
    "prop",
    "UNARY_OPS",
    "BINARY_OPS",
    "NNF_OPS",
]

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
        if self is other:
            return True
        if not isinstance(other, Formula) or self._hash != other._hash:
            return False
        return self.op == other.op and self.name == other.name and self.args == other.args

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
        seen: dict[Formula, None] = {}

        def visit(f: Formula) -> None:
            if f not in seen:
                for a in f.args:
                    visit(a)
                seen[f] = None

        visit(self)
        return tuple(seen)

    def size(self) -> int:
        """Return the number of nodes of the syntax tree."""
        return 1 + sum(a.size() for a in self.args)

    # -- transformations -----------------------------------------------------
    def nnf(self) -> Formula:
        """Return an equivalent formula in negation normal form.

        ``->``, ``<->`` and ``xor`` are expanded, and negations are pushed
        down to the propositions, so the result only uses :data:`NNF_OPS`.
        (``<->`` and ``xor`` duplicate their operands, so nested
        equivalences grow exponentially.)
        """
        return _nnf(self, False, {})

    # -- printing ------------------------------------------------------------
    def __str__(self) -> str:
        op, args = self.op, self.args
        if op in ("true", "false"):
            return op
        if op == "ap":
            return _format_name(self.name)  # type: ignore[arg-type]
        if op in UNARY_OPS:
            a = args[0]
            return op + (f"({a})" if a.op in BINARY_OPS else str(a))
        left, right = args
        ls = str(left)
        rs = str(right)
        if left.op in BINARY_OPS and not (left.op == op and op in ("&", "|")):
            ls = f"({ls})"
        if right.op in BINARY_OPS:
            rs = f"({rs})"
        return f"{ls} {op} {rs}"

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


def _nnf(f: Formula, neg: bool, memo: dict[tuple[Formula, bool], Formula]) -> Formula:
    key = (f, neg)
    if key in memo:
        return memo[key]
    op, args = f.op, f.args
    if op == "true" or op == "false":
        out = f if not neg else (FALSE if op == "true" else TRUE)
    elif op == "ap":
        out = Formula("!", (f,)) if neg else f
    elif op == "!":
        out = _nnf(args[0], not neg, memo)
    elif op == "X":
        out = Formula("X", (_nnf(args[0], neg, memo),))
    elif op in ("F", "G"):
        out = Formula(_DUAL[op] if neg else op, (_nnf(args[0], neg, memo),))
    elif op == "->":
        # a -> b  ==  !a | b
        out = _nnf(Formula("|", (Formula("!", (args[0],)), args[1])), neg, memo)
    elif op in ("<->", "xor"):
        a, b = args
        # a <-> b == (a & b) | (!a & !b);  a xor b == (a & !b) | (!a & b)
        if (op == "xor") != neg:
            x, y = _nnf(a, False, memo), _nnf(b, True, memo)
            nx, ny = _nnf(a, True, memo), _nnf(b, False, memo)
        else:
            x, y = _nnf(a, False, memo), _nnf(b, False, memo)
            nx, ny = _nnf(a, True, memo), _nnf(b, True, memo)
        out = Formula("|", (Formula("&", (x, y)), Formula("&", (nx, ny))))
    else:  # & | U R W M
        new_op = _DUAL[op] if neg else op
        out = Formula(new_op, (_nnf(args[0], neg, memo), _nnf(args[1], neg, memo)))
    memo[key] = out
    return out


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


class _Parser:
    def __init__(self, text: str) -> None:
        self.text = text
        self.tokens = _tokenize(text)
        self.pos = 0

    def peek(self) -> _Token:
        return self.tokens[self.pos]

    def error(self, message: str, tok: _Token) -> FormulaSyntaxError:
        return FormulaSyntaxError(message, self.text, tok.col)

    def parse(self) -> Formula:
        if self.peek().kind == "end":
            raise self.error("empty formula", self.peek())
        f = self.binary(1)
        tok = self.peek()
        if tok.kind == ")":
            raise self.error("unbalanced ')'", tok)
        if tok.kind != "end":
            raise self.error(f"expected a binary operator, got {tok.text!r}", tok)
        return f

    def binary(self, min_prec: int) -> Formula:
        left = self.unary()
        while True:
            tok = self.peek()
            if tok.kind not in _BINARY_PREC:
                return left
            prec, right_assoc = _BINARY_PREC[tok.kind]
            if prec < min_prec:
                return left
            self.pos += 1
            right = self.binary(prec if right_assoc else prec + 1)
            left = Formula(tok.kind, (left, right))

    def unary(self) -> Formula:
        tok = self.peek()
        self.pos += 1
        if tok.kind in UNARY_OPS:
            return Formula(tok.kind, (self.unary(),))
        if tok.kind == "ap":
            return prop(tok.value)  # type: ignore[arg-type]
        if tok.kind == "xor" and tok.text == "xor":  # an operand named xor, as Spot reads it
            return prop("xor")
        if tok.kind == "const":
            return TRUE if tok.value == "true" else FALSE
        if tok.kind == "(":
            inner = self.binary(1)
            close = self.peek()
            if close.kind != ")":
                raise self.error(f"expected ')' to close the '(' at column {tok.col + 1}", close)
            self.pos += 1
            return inner
        self.pos -= 1
        if tok.kind == "end":
            prev = self.tokens[self.pos - 1].text if self.pos else ""
            raise self.error(f"expected a formula after {prev!r}", tok)
        raise self.error(f"expected a formula, got {tok.text!r}", tok)


def parse(text: str) -> Formula:
    """Parse an LTL formula written in Spot's syntax.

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
    """
    if not isinstance(text, str):
        raise FormulaSyntaxError(f"expected a string, got {type(text).__name__}", str(text), 0)
    try:
        return _Parser(text).parse()
    except RecursionError:
        raise FormulaSyntaxError("formula nested too deeply", text, 0) from None
