"""Size and time budgets of an LTL translation.

The builtin translator checks a :class:`TranslationBudget` while it works:
the tableau's states and edges, the terms of one state's expansion (checked
*before* a product of term lists is built, so memory stays bounded: a
conjunction of ``G F p_i`` over 32 propositions needs 2^32 terms and is
refused at 2^18), and the elapsed time. Spot runs in a child process with
its own time limit (see :mod:`hierlt.ltl.spot_backend`).

Reaching a budget raises :class:`~hierlt.errors.BudgetExceeded` (exit 1):
the formula is well formed but its automaton does not fit.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from hierlt.errors import BudgetExceeded

__all__ = ["TranslationBudget", "Meter"]


@dataclass(frozen=True)
class TranslationBudget:
    """Limits of one translation.

    Attributes
    ----------
    max_states : int
        Most states of the tableau and of the degeneralized automaton.
    max_edges : int
        Most edges of the tableau, and most terms of one expansion (a
        conjunction of term lists is refused when the product of their
        lengths exceeds it).
    time_limit : float or None
        Seconds of wall time; ``None`` for no limit.
    """

    max_states: int = 20_000
    max_edges: int = 200_000
    time_limit: float | None = 60.0

    def meter(self) -> Meter:
        """Start the clock: return the :class:`Meter` that checks this budget."""
        return Meter(self)


class Meter:
    """The running check of a :class:`TranslationBudget` (clock started at creation)."""

    def __init__(self, budget: TranslationBudget) -> None:
        self.budget = budget
        self.t0 = time.monotonic()
        self._ticks = 0

    def tick(self, every: int = 1) -> None:
        """Check the time limit (only every ``every``-th call, to keep it cheap)."""
        self._ticks += 1
        limit = self.budget.time_limit
        if limit is None or self._ticks % every:
            return
        used = time.monotonic() - self.t0
        if used > limit:
            raise BudgetExceeded(
                f"LTL translation ran out of time: {used:.1f} s used, limit {limit:g} s",
                budget="ltl_time_limit")

    def states(self, n: int, what: str = "tableau") -> None:
        """Raise if ``n`` states exceed the budget."""
        if n > self.budget.max_states:
            raise BudgetExceeded(
                f"LTL translation: the {what} needs more than {self.budget.max_states} states",
                budget="ltl_max_states")
        self.tick(64)

    def edges(self, n: int, what: str = "tableau") -> None:
        """Raise if ``n`` edges (or terms) exceed the budget."""
        if n > self.budget.max_edges:
            raise BudgetExceeded(
                f"LTL translation: the {what} needs more than {self.budget.max_edges} edges "
                "(too many propositions combined in one state)", budget="ltl_max_edges")
