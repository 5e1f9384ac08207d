"""Linear temporal logic: parsing, semantics on lasso words, and Büchi automata.

>>> from hierlt.ltl import parse, holds, translate
>>> f = parse("G F a & (!b U a)")
>>> holds(f, prefix=[{"b"}], loop=[{"a"}])
False
>>> aut = translate(f, backend="builtin")
>>> aut.accepts([], [{"a"}, set()])
True

Backends: ``"builtin"`` (pure Python, always available), ``"spot"`` (needs
Spot's Python bindings) and ``"auto"`` (Spot when it imports, else builtin).
The automaton's :attr:`Buchi.backend` names the one that ran.
"""

from __future__ import annotations

from hierlt.errors import InputError
from hierlt.ltl.automaton import Buchi, Cube, Guard
from hierlt.ltl.builtin import translate_builtin
from hierlt.ltl.semantics import evaluate, holds, holds_at
from hierlt.ltl.spot_backend import available as spot_available
from hierlt.ltl.spot_backend import translate_spot
from hierlt.ltl.syntax import FALSE, TRUE, Formula, parse, prop

__all__ = [
    "Formula",
    "parse",
    "prop",
    "TRUE",
    "FALSE",
    "holds",
    "holds_at",
    "evaluate",
    "Buchi",
    "Guard",
    "Cube",
    "translate",
    "translate_builtin",
    "translate_spot",
    "available_backends",
    "spot_available",
    "BACKENDS",
]

BACKENDS: tuple[str, ...] = ("auto", "builtin", "spot")
"""Accepted values of ``translate(..., backend=...)``."""


def available_backends() -> tuple[str, ...]:
    """Return the translators that can run here (``"builtin"`` always, ``"spot"`` if installed)."""
    return ("builtin", "spot") if spot_available() else ("builtin",)


def translate(formula: str | Formula, backend: str = "auto") -> Buchi:
    """Translate an LTL formula to a state-based Büchi automaton.

    Parameters
    ----------
    formula : str or Formula
        The formula, in Spot's syntax when given as text.
    backend : {"auto", "builtin", "spot"}
        ``"auto"`` uses Spot when it can be imported, else the builtin
        translator.

    Returns
    -------
    Buchi
        The automaton; ``.backend`` tells which translator produced it and
        ``.aps`` are the formula's propositions, sorted.

    Raises
    ------
    FormulaSyntaxError
        If the text does not parse.
    BackendUnavailable
        If ``backend="spot"`` and Spot cannot be imported.
    InputError
        For an unknown backend name.
    """
    if backend not in BACKENDS:
        raise InputError(f"unknown LTL backend {backend!r}; expected one of {', '.join(BACKENDS)}")
    f = parse(formula) if isinstance(formula, str) else formula
    if not isinstance(f, Formula):
        raise InputError(f"expected a formula or its text, got {type(formula).__name__}")
    if backend == "spot" or (backend == "auto" and spot_available()):
        return translate_spot(f)
    return translate_builtin(f)
