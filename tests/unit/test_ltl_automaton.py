"""Guards, the Buchi dataclass (acceptance, HOA and dot output) and the
``translate`` front end with its backends."""

from __future__ import annotations

from itertools import chain, combinations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hierlt.ltl.spot_backend as spot_backend
from hierlt.errors import BackendUnavailable, FormulaSyntaxError, InputError
from hierlt.ltl import (
    Buchi,
    Guard,
    available_backends,
    holds,
    parse,
    translate,
    translate_builtin,
    translate_spot,
)

OFFICE = "G F p2 & G F p4 & F p3 & (!p3 U p4)"


def cube(pos: tuple[str, ...] = (), neg: tuple[str, ...] = ()) -> tuple[frozenset[str], frozenset[str]]:
    return frozenset(pos), frozenset(neg)


def letters(aps: tuple[str, ...]) -> list[frozenset[str]]:
    return [frozenset(s) for s in chain.from_iterable(combinations(aps, k) for k in range(len(aps) + 1))]


# ---------------------------------------------------------------------------
# Guard
# ---------------------------------------------------------------------------

def test_guard_holds() -> None:
    g = Guard((cube(("a",), ("b",)), cube(("c",))))
    assert g.holds({"a"}) and g.holds({"c", "b"}) and g.holds(["a", "d"])
    assert not g.holds(set()) and not g.holds({"a", "b"})
    assert Guard.true().holds(set()) and Guard.true().is_true()
    assert not Guard.false().holds({"a"}) and Guard.false().is_false()
    assert Guard((cube(("a",), ("a",)),)).is_false()
    assert Guard.literal("a").holds({"a"}) and not Guard.literal("a", positive=False).holds({"a"})
    assert g.props() == {"a", "b", "c"}


def test_guard_and_or() -> None:
    a, nb = Guard.literal("a"), Guard.literal("b", positive=False)
    both, either = a & nb, a | nb
    for letter in letters(("a", "b")):
        assert both.holds(letter) == (a.holds(letter) and nb.holds(letter))
        assert either.holds(letter) == (a.holds(letter) or nb.holds(letter))
    assert (a & Guard.literal("a", positive=False)).cubes == ()


@pytest.mark.parametrize(("guard", "hoa", "text"), [
    (Guard.true(), "t", "true"),
    (Guard.false(), "f", "false"),
    (Guard((cube(("a",), ("b",)),)), "0&!1", "a & !b"),
    (Guard((cube(("b",)), cube((), ("a", "c")))), "1 | !0&!2", "b | (!a & !c)"),
    (Guard((cube(("a",), ("a",)), cube(("c",)))), "2", "c"),
], ids=["true", "false", "cube", "two-cubes", "contradiction-dropped"])
def test_guard_text(guard: Guard, hoa: str, text: str) -> None:
    assert guard.to_hoa(("a", "b", "c")) == hoa
    assert guard.to_hoa({"a": 0, "b": 1, "c": 2}) == hoa
    assert str(guard) == text


def test_guard_to_hoa_unknown_ap() -> None:
    with pytest.raises(InputError):
        Guard.literal("z").to_hoa(("a",))


cubes_st = st.lists(
    st.tuples(st.sets(st.sampled_from("abcd")), st.sets(st.sampled_from("abcd"))), max_size=6
).map(lambda cs: Guard(tuple((frozenset(p), frozenset(n)) for p, n in cs)))


@settings(max_examples=200, deadline=None)
@given(cubes_st)
def test_truth_table_round_trip(g: Guard) -> None:
    aps = ("a", "b", "c", "d")
    table = g.to_truth_table(aps)
    h = Guard.from_truth_table(table, aps)
    assert h.to_truth_table(aps) == table
    for letter in letters(aps):
        assert h.holds(letter) == g.holds(letter)


def test_from_truth_table_is_small() -> None:
    aps = ("a", "b", "c")
    g = Guard((cube(("a", "b")), cube(("a",), ("b",)), cube(("c",), ("a",))))  # a | (!a & c)
    assert Guard.from_truth_table(g.to_truth_table(aps), aps) == Guard((cube(("a",)), cube(("c",))))


# ---------------------------------------------------------------------------
# Buchi
# ---------------------------------------------------------------------------

def gf_a() -> Buchi:
    """G F a by hand: state 1 is entered on a."""
    a, na = Guard.literal("a"), Guard.literal("a", positive=False)
    return Buchi(("a",), 2, 0, frozenset({1}), ((0, na, 0), (0, a, 1), (1, na, 0), (1, a, 1)))


def test_successors_and_accepts() -> None:
    aut = gf_a()
    assert aut.successors(0, {"a"}) == (1,) and aut.successors(1, frozenset()) == (0,)
    assert aut.accepts([], [{"a"}, set()])
    assert aut.accepts([set(), set()], [{"a", "b"}])
    assert not aut.accepts([{"a"}], [set()])
    assert not aut.is_empty()
    assert aut.backend == "builtin"


def test_accepts_needs_a_cycle_through_acceptance() -> None:
    # F a reached but the accepting state has no cycle: empty language
    a = Guard.literal("a")
    aut = Buchi(("a",), 2, 0, frozenset({1}), ((0, Guard.true(), 0), (0, a, 1)))
    assert aut.is_empty() and not aut.accepts([], [{"a"}])
    assert Buchi((), 1, 0, frozenset(), ()).is_empty()


@pytest.mark.parametrize("kwargs", [
    dict(n_states=0, initial=0),
    dict(n_states=2, initial=2),
    dict(accepting=frozenset({5})),
    dict(edges=((0, Guard.true(), 3),)),
    dict(edges=((0, Guard.literal("zz"), 0),)),
    dict(edges=((0, "a", 0),)),
    dict(aps=("a", "a")),
], ids=["no-states", "initial", "accepting", "edge-range", "unknown-ap", "not-a-guard", "dup-ap"])
def test_buchi_validation(kwargs: dict) -> None:
    base = dict(aps=("a",), n_states=2, initial=0, accepting=frozenset({1}), edges=())
    with pytest.raises(InputError):
        Buchi(**{**base, **kwargs})


def test_accepts_rejects_bad_words() -> None:
    with pytest.raises(InputError):
        gf_a().accepts([{"a"}], [])
    with pytest.raises(InputError):
        gf_a().accepts("a", ["a"])


def test_to_hoa_text() -> None:
    assert gf_a().to_hoa(name="G F a") == (
        'HOA: v1\nname: "G F a"\nStates: 2\nStart: 0\nAP: 1 "a"\nacc-name: Buchi\n'
        "Acceptance: 1 Inf(0)\nproperties: trans-labels explicit-labels state-acc\n--BODY--\n"
        "State: 0\n[!0] 0\n[0] 1\nState: 1 {0}\n[!0] 0\n[0] 1\n--END--\n"
    )


def test_to_hoa_quotes_names_and_skips_false_edges() -> None:
    aut = Buchi(('say "x"',), 1, 0, frozenset({0}), ((0, Guard.false(), 0), (0, Guard.true(), 0)))
    text = aut.to_hoa()
    assert 'AP: 1 "say \\"x\\""' in text and "[f]" not in text and "[t] 0" in text


def test_to_dot() -> None:
    dot = gf_a().to_dot()
    assert dot.startswith('digraph "buchi" {') and dot.rstrip().endswith("}")
    assert "1 [shape=doublecircle]" in dot and "0 [shape=circle]" in dot
    assert '0 -> 1 [label="a"]' in dot and "__init -> 0" in dot


@pytest.mark.parametrize("formula", ["G F a", OFFICE, "a U b", "false", "G(a -> X !b) & F c"])
def test_hoa_round_trips_through_spot(formula: str) -> None:
    spot = pytest.importorskip("spot")
    for aut in (translate_builtin(formula), translate(formula)):
        parsed = spot.automaton(aut.to_hoa(name=formula))
        assert parsed.num_states() == aut.n_states
        assert [str(p) for p in parsed.ap()] == list(aut.aps)
        assert parsed.prop_state_acc().is_true() and parsed.acc().is_buchi()
        assert spot.are_equivalent(parsed, spot.formula(formula))


# ---------------------------------------------------------------------------
# translate and backends
# ---------------------------------------------------------------------------

def test_builtin_backend() -> None:
    aut = translate(OFFICE, backend="builtin")
    assert aut.backend == "builtin" and aut.aps == ("p2", "p3", "p4")
    assert aut.n_states <= 5
    assert aut.accepts([{"p4"}, {"p3"}], [{"p2"}, {"p4"}])
    assert not aut.accepts([{"p3"}, {"p4"}], [{"p2"}, {"p4"}])   # !p3 U p4 fails


def test_translate_accepts_formula_objects() -> None:
    f = parse("a U b")
    assert translate(f, backend="builtin") == translate("a U b", backend="builtin")


def test_auto_backend() -> None:
    aut = translate("G F a")
    assert aut.backend == ("spot" if spot_backend.available() else "builtin")
    assert available_backends()[0] == "builtin"


def test_unknown_backend() -> None:
    with pytest.raises(InputError, match="LTL backend must be auto, spot or builtin"):
        translate("a", backend="ltl3ba")


def test_syntax_error_propagates() -> None:
    for backend in ("builtin", "auto"):
        with pytest.raises(FormulaSyntaxError):
            translate("G F (a", backend=backend)


def test_spot_missing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(spot_backend, "_spot", lambda: None)
    assert not spot_backend.available() and available_backends() == ("builtin",)
    assert translate("G F a").backend == "builtin"
    with pytest.raises(BackendUnavailable):
        translate("G F a", backend="spot")
    with pytest.raises(BackendUnavailable):
        translate_spot("G F a")


@pytest.mark.parametrize("backend", ["builtin", "spot"])
@pytest.mark.parametrize("formula", ["false", "a & !a", "G a & F !a", "F G a & G F !a"])
def test_unsatisfiable_is_one_rejecting_state(formula: str, backend: str) -> None:
    if backend == "spot" and not spot_backend.available():
        pytest.skip("spot is not installed")
    aut = translate(formula, backend=backend)
    assert (aut.n_states, aut.accepting, aut.edges) == (1, frozenset(), ())
    assert aut.is_empty() and aut.aps == parse(formula).aps


@pytest.mark.parametrize("backend", ["builtin", "spot"])
def test_aps_kept_when_simplified_away(backend: str) -> None:
    if backend == "spot" and not spot_backend.available():
        pytest.skip("spot is not installed")
    aut = translate("G(a | !a) & F b & (c -> c)", backend=backend)
    assert aut.aps == ("a", "b", "c")
    assert aut.accepts([], [{"b"}]) and not aut.accepts([], [{"a", "c"}])
    assert "AP: 3" in aut.to_hoa()


@pytest.mark.parametrize("formula", ["true", "G a", "G(a -> X b)", "X X X a"])
def test_all_accepting_safety(formula: str) -> None:
    aut = translate_builtin(formula)
    word = ([{"a", "b"}], [{"a", "b"}])
    assert aut.accepts(*word) == holds(formula, *word)


def test_many_propositions_skip_simulation() -> None:
    from hierlt.ltl.builtin import MAX_SIMULATION_APS

    n = MAX_SIMULATION_APS + 2
    f = " | ".join(f"(p{i} U X p{i + 1})" for i in range(n - 1))
    aut = translate_builtin(f)
    assert len(aut.aps) == n
    assert aut.accepts([{"p0"}], [{"p1"}]) and not aut.accepts([], [set()])
    assert aut.accepts([{"p5"}, {"p5"}, set()], [{"p6"}])
