"""The LTL parser and syntax tree: operators, precedence (checked against Spot),
printing, negation normal form and error columns."""

from __future__ import annotations

from dataclasses import FrozenInstanceError

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hierlt.errors import FormulaSyntaxError, InputError
from hierlt.ltl import FALSE, TRUE, Formula, parse, prop
from hierlt.ltl.syntax import NNF_OPS

a, b, c = prop("a"), prop("b"), prop("c")


def un(op: str, x: Formula) -> Formula:
    return Formula(op, (x,))


def bi(op: str, x: Formula, y: Formula) -> Formula:
    return Formula(op, (x, y))


# ---------------------------------------------------------------------------
# operators and spellings
# ---------------------------------------------------------------------------

OPERATORS = [
    ("true", TRUE), ("1", TRUE), ("false", FALSE), ("0", FALSE),
    ("a", a), ("_x9", prop("_x9")), ('"door open"', prop("door open")),
    ('"a"', a), ('"say \\"hi\\""', prop('say "hi"')), ('"true"', prop("true")),
    ("!a", un("!", a)), ("~a", un("!", a)),
    ("X a", un("X", a)), ("F a", un("F", a)), ("<> a", un("F", a)),
    ("G a", un("G", a)), ("[] a", un("G", a)), ("GFa", un("G", un("F", a))),
    ("a U b", bi("U", a, b)), ("a R b", bi("R", a, b)), ("a V b", bi("R", a, b)),
    ("a W b", bi("W", a, b)), ("a M b", bi("M", a, b)),
    ("a & b", bi("&", a, b)), ("a && b", bi("&", a, b)),
    ("a | b", bi("|", a, b)), ("a || b", bi("|", a, b)),
    ("a xor b", bi("xor", a, b)), ("a ^ b", bi("xor", a, b)),
    ("a -> b", bi("->", a, b)), ("a <-> b", bi("<->", a, b)),
    ("(a)", a), ("((a))", a), ("  a\t&\nb ", bi("&", a, b)),
]


@pytest.mark.parametrize(("text", "expected"), OPERATORS, ids=[t for t, _ in OPERATORS])
def test_operator(text: str, expected: Formula) -> None:
    assert parse(text) == expected


# (text, the same formula fully parenthesized)
PRECEDENCE = [
    ("G a & b", "(G a) & b"),
    ("!a U b", "(!a) U b"),
    ("F a U b", "(F a) U b"),
    ("X a U b", "(X a) U b"),
    ("G F p2 & G F p4 & F p3 & (!p3 U p4)", "(((G (F p2)) & (G (F p4))) & (F p3)) & ((!p3) U p4)"),
    ("a U b U c", "a U (b U c)"),
    ("a U b R c", "a U (b R c)"),
    ("a W b M c", "a W (b M c)"),
    ("a & b U c", "a & (b U c)"),
    ("a U b & c", "(a U b) & c"),
    ("a & b & c", "(a & b) & c"),
    ("a & b xor c", "(a & b) xor c"),
    ("a xor b & c", "a xor (b & c)"),
    ("a xor b xor c", "(a xor b) xor c"),
    ("a | b xor c", "a | (b xor c)"),
    ("a | b & c", "a | (b & c)"),
    ("a | b | c", "(a | b) | c"),
    ("a -> b | c", "a -> (b | c)"),
    ("a -> b -> c", "a -> (b -> c)"),
    ("a <-> b <-> c", "a <-> (b <-> c)"),
    ("a -> b <-> c", "a -> (b <-> c)"),     # one level, right associative, as in Spot
    ("a <-> b -> c", "a <-> (b -> c)"),
    ("[]<>a && ~b || c", "((G (F a)) & (!b)) | c"),
    ("! X G a", "!(X (G a))"),
    ("G a -> F b", "(G a) -> (F b)"),
]


@pytest.mark.parametrize(("text", "explicit"), PRECEDENCE, ids=[t for t, _ in PRECEDENCE])
def test_precedence(text: str, explicit: str) -> None:
    assert parse(text) == parse(explicit)


def test_office_formula_is_a_conjunction_of_four() -> None:
    f = parse("G F p2 & G F p4 & F p3 & (!p3 U p4)")
    parts = []
    while f.op == "&":
        f, right = f.args
        parts.append(right)
    parts.append(f)
    assert [str(p) for p in reversed(parts)] == ["GFp2", "GFp4", "Fp3", "!p3 U p4"]


@pytest.mark.parametrize(
    "text",
    [t for t, _ in OPERATORS] + [t for t, _ in PRECEDENCE] + [e for _, e in PRECEDENCE],
)
def test_agrees_with_spot(text: str) -> None:
    spot = pytest.importorskip("spot")
    assert spot.formula(str(parse(text))) == spot.formula(text)


# ---------------------------------------------------------------------------
# printing, queries, normal form
# ---------------------------------------------------------------------------

@pytest.mark.parametrize(("text", "printed"), [
    ("G F p2 & (!p3 U p4)", "GFp2 & (!p3 U p4)"),
    ("a & (b & c)", "a & (b & c)"),
    ("(a & b) & c", "a & b & c"),
    ("G(a -> X !b)", "G(a -> X!b)"),
    ('"x y" | true', '"x y" | true'),
    ("X 1", "Xtrue"),
])
def test_str(text: str, printed: str) -> None:
    assert str(parse(text)) == printed
    assert parse(printed) == parse(text)


def _formulas() -> st.SearchStrategy[Formula]:
    leaves = st.sampled_from([TRUE, FALSE, a, b, prop("c d"), prop("xor")])
    ops1 = st.sampled_from(sorted({"!", "X", "F", "G"}))
    ops2 = st.sampled_from(["&", "|", "xor", "->", "<->", "U", "R", "W", "M"])
    return st.recursive(
        leaves,
        lambda kids: st.one_of(
            st.builds(un, ops1, kids), st.builds(bi, ops2, kids, kids)
        ),
        max_leaves=12,
    )


@settings(max_examples=200, deadline=None)
@given(_formulas())
def test_str_round_trips(f: Formula) -> None:
    assert parse(str(f)) == f


@settings(max_examples=100, deadline=None)
@given(_formulas())
def test_str_is_read_by_spot_as_the_same_formula(f: Formula) -> None:
    spot = pytest.importorskip("spot")
    assert spot.formula(str(f)) == spot.formula(str(parse(str(f))))
    # Spot prints its own reading back in a syntax we parse
    assert spot.formula(str(parse(str(spot.formula(str(f)))))) == spot.formula(str(f))


@settings(max_examples=200, deadline=None)
@given(_formulas())
def test_nnf_uses_only_nnf_operators(f: Formula) -> None:
    for g in f.nnf().subformulas():
        assert g.op in NNF_OPS
        if g.op == "!":
            assert g.args[0].op == "ap"


@pytest.mark.parametrize(("text", "nnf"), [
    ("!(a U b)", "!a R !b"),
    ("!(a R b)", "!a U !b"),
    ("!(a W b)", "!a M !b"),
    ("!(a M b)", "!a W !b"),
    ("!G F a", "F G !a"),
    ("!X a", "X !a"),
    ("!(a -> b)", "a & !b"),
    ("a <-> b", "(a & b) | (!a & !b)"),
    ("!(a <-> b)", "(a & !b) | (!a & b)"),
    ("a xor b", "(a & !b) | (!a & b)"),
    ("!true", "false"),
    ("!!a", "a"),
])
def test_nnf(text: str, nnf: str) -> None:
    assert parse(text).nnf() == parse(nnf)


def test_props_and_aps_sorted() -> None:
    f = parse('G (z -> F "b c") & a U z')
    assert f.props() == frozenset({"z", "b c", "a"})
    assert f.aps == ("a", "b c", "z")
    assert parse("true").aps == ()


def test_hashable_and_structural_equality() -> None:
    f, g = parse("G F a & b"), parse("(G (F a)) & b")
    assert f == g and hash(f) == hash(g) and f is not g
    assert len({f, g, parse("b & G F a")}) == 2
    assert f != "G F a & b"
    assert (a & b) == parse("a & b") and (a | ~b) == parse("a | !b")
    with pytest.raises(FrozenInstanceError):
        f.op = "|"  # type: ignore[misc]


def test_malformed_node_is_rejected() -> None:
    with pytest.raises(ValueError):
        Formula("U", (a,))
    with pytest.raises(ValueError):
        Formula("until", (a, b))


# ---------------------------------------------------------------------------
# errors
# ---------------------------------------------------------------------------

ERRORS = [
    ("", 0, "empty formula"),
    ("   ", 3, "empty formula"),
    ("(a & b", 6, "expected ')'"),
    ("G F (a", 6, "expected ')'"),
    ("((a) | b", 8, "expected ')'"),
    ("a & b)", 5, "unbalanced ')'"),
    ("a &", 3, "after '&'"),
    ("a U", 3, "after 'U'"),
    ("a -> ", 5, "after '->'"),
    ("G", 1, "after 'G'"),
    ("& a", 0, "got '&'"),
    ("a & | b", 4, "got '|'"),
    ("()", 1, "got ')'"),
    ("a # b", 2, "unexpected character '#'"),
    ("a b", 2, "expected a binary operator"),
    ("G a b", 4, "expected a binary operator"),
    ("A", 0, "lowercase"),
    ("a & Bc", 4, "lowercase"),
    ("aUb", 1, "uppercase letter in a proposition"),
    ('a & "abc', 4, "unterminated"),
    ("2", 0, "unexpected number"),
    ("a U 10", 4, "unexpected number"),
]


@pytest.mark.parametrize(("text", "column", "message"), ERRORS, ids=[repr(t) for t, _, _ in ERRORS])
def test_syntax_error_column(text: str, column: int, message: str) -> None:
    with pytest.raises(FormulaSyntaxError) as info:
        parse(text)
    err = info.value
    assert err.column == column and err.formula == text
    assert message in err.reason
    assert isinstance(err, InputError) and err.exit_code == 2
    lines = str(err).splitlines()
    assert lines[0].startswith(f"formula syntax error at column {column + 1}:")
    assert lines[2].index("^") == column + 2  # caret under the column of "  " + formula


def test_parse_rejects_non_text() -> None:
    with pytest.raises(FormulaSyntaxError):
        parse(None)  # type: ignore[arg-type]


def test_deep_nesting_parses_without_recursion() -> None:
    assert parse("(" * 200 + "a" + ")" * 200) == a
    assert parse("(" * 5000 + "a" + ")" * 5000) == a
    deep = parse(" U ".join(f"p{i}" for i in range(5000)))        # right associative chain
    assert deep.size() == 9999 and parse(str(deep)) == deep
    assert len(parse("!" * 5000 + "a").nnf().subformulas()) == 1


def test_too_many_tokens_is_refused_before_parsing() -> None:
    from hierlt.ltl.syntax import MAX_TOKENS, FormulaTooLarge

    with pytest.raises(FormulaTooLarge, match="tokens") as info:
        parse(" & ".join(["a"] * (MAX_TOKENS // 2 + 1)))
    assert isinstance(info.value, InputError) and info.value.exit_code == 2
