"""Direct LTL semantics on lasso words: hand examples, and agreement with the
builtin automata (and with Spot, when installed) on random formulas and words."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hierlt.errors import InputError
from hierlt.ltl import FALSE, TRUE, Formula, evaluate, holds, holds_at, parse, prop, translate_builtin

APS = ("a", "b", "c")

# (formula, prefix, loop, expected)
EXAMPLES = [
    ("!p3 U p4", [{"p3"}], [{"p4"}], False),           # visits p3 before p4
    ("!p3 U p4", [set(), {"p4"}], [{"p3"}], True),
    ("!p3 U p4", [], [set()], False),                  # p4 never comes
    ("G F a", [], [{"a"}, set()], True),
    ("G F a", [{"a"}], [set()], False),
    ("F G a", [set(), set()], [{"a"}], True),
    ("F G a", [], [{"a"}, set()], False),
    ("X a", [set(), {"a"}], [set()], True),
    ("X X a", [set()], [{"a"}, set()], False),         # position 2 wraps to the loop start
    ("X X X a", [set()], [{"a"}, set()], True),
    ("a U b", [{"a"}, {"a"}], [{"b"}], True),
    ("a U b", [{"a"}, set()], [{"b"}], False),
    ("a W b", [], [{"a"}], True),                      # weak until: G a suffices
    ("a U b", [], [{"a"}], False),
    ("a R b", [], [{"b"}], True),                      # release: G b suffices
    ("a R b", [{"b"}, {"a", "b"}], [set()], True),
    ("a R b", [{"b"}, {"a"}], [{"b"}], False),         # released without b
    ("a M b", [], [{"b"}], False),                     # strong release needs a
    ("a M b", [{"b"}], [{"a", "b"}], True),
    ("a xor b", [{"a", "b"}], [set()], False),
    ("a <-> X b", [{"a"}, {"b"}], [set()], True),
    ("a -> F b", [], [set()], True),
    ("true", [], [set()], True),
    ("false", [], [{"a"}], False),
    ("G F p2 & G F p4 & F p3 & (!p3 U p4)", [{"p4"}, {"p3"}], [{"p2"}, {"p4"}], True),
]


def _word(letters: list) -> str:
    """A test id that does not depend on set order (xdist workers must collect the same ids)."""
    return "[" + ", ".join("{" + ",".join(sorted(a)) + "}" for a in letters) + "]"


@pytest.mark.parametrize(("formula", "prefix", "loop", "expected"), EXAMPLES,
                         ids=[f"{f} on {_word(p)}{_word(l)}" for f, p, l, _ in EXAMPLES])
def test_examples(formula: str, prefix: list, loop: list, expected: bool) -> None:
    assert holds(formula, prefix, loop) is expected
    assert holds(parse(formula), tuple(prefix), tuple(loop)) is expected
    assert translate_builtin(formula).accepts(prefix, loop) is expected


def test_holds_at_folds_into_the_loop() -> None:
    pre, loop = [set()], [{"a"}, set(), set()]
    got = [holds_at("a", pre, loop, i) for i in range(10)]
    assert got == [False, True, False, False, True, False, False, True, False, False]


def test_evaluate_covers_every_subformula() -> None:
    f = parse("G (a -> F b)")
    values = evaluate(f, [], [{"a"}, {"b"}])
    assert set(values) == set(f.subformulas())
    assert all(len(v) == 2 for v in values.values())
    assert values[parse("F b")] == [True, True]


@pytest.mark.parametrize(("prefix", "loop", "position"), [
    ([], [], 0), ("ab", ["a"], 0), ([{"a"}], [{1}], 0), ([], [{"a"}], -1),
], ids=["empty-loop", "string-prefix", "non-string-letter", "negative-position"])
def test_bad_words(prefix: list, loop: list, position: int) -> None:
    with pytest.raises(InputError):
        holds_at("a", prefix, loop, position)


# ---------------------------------------------------------------------------
# random formulas and words
# ---------------------------------------------------------------------------

UNARY = ("!", "X", "F", "G")
BINARY = ("&", "|", "xor", "->", "<->", "U", "R", "W", "M")


def formulas(max_leaves: int = 8) -> st.SearchStrategy[Formula]:
    leaves = st.sampled_from([TRUE, FALSE, *map(prop, APS)])
    return st.recursive(
        leaves,
        lambda kids: st.one_of(
            st.builds(lambda op, x: Formula(op, (x,)), st.sampled_from(UNARY), kids),
            st.builds(lambda op, x, y: Formula(op, (x, y)), st.sampled_from(BINARY), kids, kids),
        ),
        max_leaves=max_leaves,
    )


letters = st.frozensets(st.sampled_from(APS))
lassos = st.tuples(st.lists(letters, max_size=4), st.lists(letters, min_size=1, max_size=4))


@settings(max_examples=300, deadline=None)
@given(formulas(), lassos)
def test_builtin_automaton_agrees_with_semantics(f: Formula, word: tuple) -> None:
    assert translate_builtin(f).accepts(*word) == holds(f, *word)


@settings(max_examples=300, deadline=None)
@given(formulas(), lassos)
def test_negation_and_nnf(f: Formula, word: tuple) -> None:
    value = holds(f, *word)
    assert holds(Formula("!", (f,)), *word) == (not value)
    assert holds(f.nnf(), *word) == value


@settings(max_examples=100, deadline=None)
@given(formulas(), lassos, st.integers(0, 6))
def test_rotating_the_loop(f: Formula, word: tuple, k: int) -> None:
    """prefix · loop^ω and (prefix + loop[:k]) · (loop[k:] + loop[:k])^ω are the same word."""
    pre, loop = word
    k %= len(loop)
    assert holds(f, pre + loop[:k], loop[k:] + loop[:k]) == holds(f, pre, loop)
    assert holds(f, pre, loop + loop) == holds(f, pre, loop)


@settings(max_examples=150, deadline=None)
@given(formulas(), lassos)
def test_semantics_agrees_with_spot(f: Formula, word: tuple) -> None:
    spot = pytest.importorskip("spot")
    aut = spot.translate(str(f))

    def letter(s: frozenset[str]) -> str:
        return " & ".join(p if p in s else f"!{p}" for p in APS)

    pre, loop = word
    text = "; ".join([*map(letter, pre), "cycle{" + "; ".join(map(letter, loop)) + "}"])
    spot_word = spot.parse_word(text, aut.get_dict())
    assert aut.intersects(spot_word.as_automaton()) == holds(f, pre, loop)
