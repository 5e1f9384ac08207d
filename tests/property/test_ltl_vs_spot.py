"""The builtin translator against Spot: language equivalence on random formulas
and on the standard pattern sets (Dwyer et al., Etessami-Holzmann,
Somenzi-Bloem). Skipped when Spot is not installed."""

from __future__ import annotations

import pytest

spot = pytest.importorskip("spot")
spot_gen = pytest.importorskip("spot.gen")

from hierlt.ltl import parse, translate_builtin, translate_spot  # noqa: E402

PATTERN_SETS = {
    "dac": spot_gen.LTL_DAC_PATTERNS,
    "eh": spot_gen.LTL_EH_PATTERNS,
    "sb": spot_gen.LTL_SB_PATTERNS,
}
#: Patterns whose equivalence check takes about 10 s: make test-slow only.
SLOW_PATTERNS = {"dac45"}
PATTERNS = [
    pytest.param(str(f), id=f"{name}{i + 1}",
                 marks=[pytest.mark.slow] if f"{name}{i + 1}" in SLOW_PATTERNS else [])
    for name, pid in PATTERN_SETS.items()
    for i, f in enumerate(spot_gen.ltl_patterns(pid))
]
# every operator, W/M/xor/<-> included; 4 propositions
PRIORITIES = "xor=1,equiv=1,implies=1,W=1,M=1,R=1,U=1"
RANDOM = [
    pytest.param(str(f), id=f"rand{i}")
    for i, f in enumerate(
        spot.randltl(["a", "b", "c", "d"], 320, seed=2024, tree_size=(5, 20), ltl_priorities=PRIORITIES)
    )
]


def check_equivalent(text: str) -> None:
    ours = translate_builtin(text)
    hoa = spot.automaton(ours.to_hoa(name=text))
    assert hoa.num_states() == ours.n_states
    assert spot.are_equivalent(hoa, spot.formula(text)), f"builtin automaton differs from {text}"


@pytest.mark.parametrize("text", PATTERNS)
def test_patterns(text: str) -> None:
    check_equivalent(text)


@pytest.mark.parametrize("text", RANDOM)
def test_random(text: str) -> None:
    check_equivalent(text)


def test_enough_cases() -> None:
    assert len(RANDOM) >= 300 and len(PATTERNS) == 55 + 12 + 27


@pytest.mark.parametrize("text", PATTERNS[::4] + RANDOM[::10])
def test_spot_backend_is_equivalent(text: str) -> None:
    aut = translate_spot(text)
    assert aut.backend == "spot" and aut.aps == parse(text).aps
    assert spot.are_equivalent(spot.automaton(aut.to_hoa()), spot.formula(text))


def test_builtin_size_close_to_spot() -> None:
    """A size regression guard: builtin within 25% of Spot's total on the patterns."""
    texts = [p.values[0] for p in PATTERNS]
    ours = sum(translate_builtin(t).n_states for t in texts)
    theirs = sum(translate_spot(t).n_states for t in texts)
    assert ours <= 1.25 * theirs, (ours, theirs)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(5))
def test_random_many(seed: int) -> None:
    """1500 formulas per seed over 2-5 propositions, bigger trees."""
    aps = ["a", "b", "c", "d", "e"][: 2 + seed % 4]
    bad = [
        str(f)
        for f in spot.randltl(aps, 1500, seed=seed * 101, tree_size=(5, 25))
        if not spot.are_equivalent(spot.automaton(translate_builtin(str(f)).to_hoa()), f)
    ]
    assert not bad
