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

import dataclasses
import logging

from hierlt.errors import InputError
from hierlt.ltl.automaton import Buchi, Cube, Guard
from hierlt.ltl.budget import TranslationBudget
from hierlt.ltl.builtin import translate_builtin
from hierlt.ltl.semantics import evaluate, holds, holds_at
from hierlt.ltl.spot_backend import SpotTimeout, spot_timeout, translate_spot, translate_spot_with_timeout
from hierlt.ltl.spot_backend import available as spot_available
from hierlt.ltl.syntax import FALSE, TRUE, Formula, FormulaTooLarge, parse, prop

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
    "check_backend",
    "TranslationBudget",
    "FormulaTooLarge",
]

log = logging.getLogger(__name__)

BACKENDS: tuple[str, ...] = ("auto", "spot", "builtin")
"""Accepted values of ``translate(..., backend=...)``."""


def available_backends() -> tuple[str, ...]:
    """Return the translators that can run here (``"builtin"`` always, ``"spot"`` if installed)."""
    return ("builtin", "spot") if spot_available() else ("builtin",)


def check_backend(name: object, what: str = "LTL backend") -> str:
    """Return ``name`` if it is one of :data:`BACKENDS`; the one check of backend names.

    Raises
    ------
    InputError
        For anything else; the message names ``what`` and the choices.
    """
    if not isinstance(name, str) or name not in BACKENDS:
        raise InputError(f"{what} must be {', '.join(BACKENDS[:-1])} or {BACKENDS[-1]}, "
                         f"got {name!r}")
    return name


def translate(formula: str | Formula, backend: str = "auto", *,
              budget: TranslationBudget | None = None, spot_timeout: float | None = None) -> Buchi:
    """Translate an LTL formula to a state-based Büchi automaton.

    Parameters
    ----------
    formula : str or Formula
        The formula, in Spot's syntax when given as text.
    backend : {"auto", "builtin", "spot"}
        ``"auto"`` uses Spot when it can be imported, else the builtin
        translator.
    budget : TranslationBudget, optional
        Size and time limits of the builtin translator.
    spot_timeout : float, optional
        Seconds Spot may take (default ``$HIERLTL_SPOT_TIMEOUT``, else 30).
        Spot runs in a forked child process; when it times out (or dies),
        a warning is logged and the builtin translator is used instead,
        and the automaton's ``backend`` says so:
        ``"builtin (spot timed out after 30 s)"``.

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
    BudgetExceeded
        When the builtin translation exceeds ``budget``.
    """
    check_backend(backend)
    f = parse(formula) if isinstance(formula, str) else formula
    if not isinstance(f, Formula):
        raise InputError(f"expected a formula or its text, got {type(formula).__name__}")
    if backend == "spot" or (backend == "auto" and spot_available()):
        limit = spot_timeout_of(spot_timeout)
        try:
            return translate_spot_with_timeout(f, limit)
        except SpotTimeout as exc:
            log.warning("%s on %s; using the builtin translator", exc, f)
            aut = translate_builtin(f, budget=budget)
            return dataclasses.replace(aut, backend=f"builtin ({exc})")
    return translate_builtin(f, budget=budget)


spot_timeout_of = spot_timeout  # the keyword of translate() shadows the function's name
