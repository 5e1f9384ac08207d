"""LTL to Büchi translation with Spot (optional dependency).

This is the only module of hierlt that imports :mod:`spot`, and it does so
lazily: importing it never fails, :func:`available` tells whether Spot can be
used, and :func:`translate_spot` raises
:class:`~hierlt.errors.BackendUnavailable` when it cannot.
"""

from __future__ import annotations

import logging
import warnings
from functools import lru_cache
from types import ModuleType
from typing import Any

from hierlt.errors import BackendUnavailable
from hierlt.ltl.automaton import Buchi, Guard
from hierlt.ltl.syntax import Formula, parse

__all__ = ["available", "translate_spot", "spot_version", "TRANSLATE_OPTIONS"]

log = logging.getLogger(__name__)

TRANSLATE_OPTIONS: tuple[str, ...] = ("BA", "sbacc", "small", "high")
"""Options passed to ``spot.translate``: state-based Büchi, small, high effort."""

_MAX_TABLE_APS = 16


@lru_cache(maxsize=1)
def _spot() -> ModuleType | None:
    try:
        with warnings.catch_warnings():  # SWIG's DeprecationWarnings on import
            warnings.simplefilter("ignore", DeprecationWarning)
            import spot
    except Exception as exc:  # ImportError, or a broken native extension
        log.debug("spot is not available: %s", exc)
        return None
    return spot


def available() -> bool:
    """Return whether Spot can be imported (checked once, then cached)."""
    return _spot() is not None


def spot_version() -> str | None:
    """Return Spot's version string, or ``None`` when Spot is not available."""
    spot = _spot()
    return None if spot is None else str(spot.version())


def _require() -> ModuleType:
    spot = _spot()
    if spot is None:
        raise BackendUnavailable(
            "the 'spot' backend needs Spot's Python bindings (pip install spot or "
            "spottl); use backend='builtin' instead"
        )
    return spot


def _bdd_cubes(cond: Any, var_ap: dict[int, str]) -> list[tuple[frozenset[str], frozenset[str]]]:
    """Return disjoint cubes covering a BDD (one per path to ``true``)."""
    import buddy

    cubes: list[tuple[frozenset[str], frozenset[str]]] = []
    stack: list[tuple[Any, frozenset[str], frozenset[str]]] = [(cond, frozenset(), frozenset())]
    while stack:
        b, pos, neg = stack.pop()
        if b == buddy.bddfalse:
            continue
        if b == buddy.bddtrue:
            cubes.append((pos, neg))
            continue
        name = var_ap[buddy.bdd_var(b)]
        stack.append((buddy.bdd_high(b), pos | {name}, neg))
        stack.append((buddy.bdd_low(b), pos, neg | {name}))
    return cubes


def translate_spot(formula: Formula | str) -> Buchi:
    """Translate an LTL formula to a state-based Büchi automaton with Spot.

    Parameters
    ----------
    formula : Formula or str
        The formula; text is first parsed with
        :func:`~hierlt.ltl.syntax.parse` (so syntax errors are reported the
        same way by every backend), and Spot is given its text.

    Returns
    -------
    Buchi
        ``aps`` are the formula's propositions, sorted (including any that
        Spot simplified away), ``backend`` is ``"spot"``. An empty automaton
        is returned as one non-accepting state with no edges.

    Raises
    ------
    BackendUnavailable
        If Spot cannot be imported.
    """
    spot = _require()
    f = parse(formula) if isinstance(formula, str) else formula
    aps = f.aps
    # spot.translate may rewrite a formula object in place: give it text.
    aut = spot.translate(str(f), *TRANSLATE_OPTIONS)
    if not aut.prop_state_acc().is_true():
        aut = spot.sbacc(aut)
    acc = aut.acc()
    n = aut.num_states()
    if n == 0 or acc.is_f():
        return Buchi(aps, 1, 0, frozenset(), (), backend="spot")
    bdict = aut.get_dict()
    var_ap = {bdict.varnum(p): p.ap_name() for p in aut.ap()}
    missing = set(var_ap.values()) - set(aps)
    if missing:  # cannot happen for formulas we printed; keep the automaton consistent
        aps = tuple(sorted(set(aps) | missing))
    accepting = frozenset(
        q for q in range(n) if acc.is_t() or aut.state_is_accepting(q)
    )
    edges = []
    for q in range(n):
        for e in aut.out(q):
            cubes = _bdd_cubes(e.cond, var_ap)
            guard = Guard(tuple(cubes))
            if len(aps) <= _MAX_TABLE_APS:
                guard = Guard.from_truth_table(guard.to_truth_table(aps), aps)
            edges.append((q, guard, int(e.dst)))
    return Buchi(
        aps, n, int(aut.get_init_state_number()), accepting, tuple(edges), backend="spot"
    )
