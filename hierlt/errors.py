"""The one error tree of hierlt.

Every error the library raises on purpose derives from :class:`HierltError`.
Each class carries the process exit code the CLI uses for it:

* ``2`` -- bad input (:class:`InputError` and its subclasses): a problem file,
  a formula, an option or an artifact that is malformed.
* ``1`` -- the problem has no solution (:class:`NoSolution` and its
  subclasses): an unsatisfiable formula, no route, no controller; or a
  budget of memory, time or size was reached (:class:`BudgetExceeded`).

The CLI reserves exit code ``3`` for an unexpected crash (a bug): anything
that is not a :class:`HierltError`.

Numerical outcomes of a run that completed (for example a route that ran out
of its refinement budget) are *results*, returned as dataclasses with
``success``/``status``/``message``; the CLI turns an unsuccessful result into
:class:`SynthesisFailed`.
"""

from __future__ import annotations

__all__ = [
    "HierltError",
    "InputError",
    "ProblemFileError",
    "FormulaSyntaxError",
    "ArtifactError",
    "DomainError",
    "BackendUnavailable",
    "NoSolution",
    "BudgetExceeded",
    "Unsatisfiable",
    "NoRoute",
    "SynthesisFailed",
    "VerificationFailed",
]


class HierltError(Exception):
    """Base class of every error hierlt raises on purpose."""

    exit_code: int = 1


class InputError(HierltError, ValueError):
    """Bad input: a file, field, formula or option that is malformed (exit 2)."""

    exit_code = 2


class ProblemFileError(InputError):
    """A problem file that cannot be read or does not follow the schema.

    Parameters
    ----------
    message : str
        What is wrong and what was expected.
    file : str, optional
        The problem file.
    line : int, optional
        1-based line in the file, where known.
    field : str, optional
        Dotted path of the offending field, e.g. ``"workspace.cells"``.
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        line: int | None = None,
        field: str | None = None,
    ) -> None:
        self.file, self.line, self.field, self.reason = file, line, field, message
        where = ""
        if file:
            where = f"{file}:{line}: " if line else f"{file}: "
        elif line:
            where = f"line {line}: "
        super().__init__(f"{where}{field + ': ' if field else ''}{message}")


class FormulaSyntaxError(InputError):
    """An LTL formula that does not parse.

    The message shows the formula with a caret under the offending column.

    Parameters
    ----------
    message : str
        What was expected.
    formula : str
        The formula text.
    column : int
        0-based column of the error in ``formula``.
    """

    def __init__(self, message: str, formula: str, column: int) -> None:
        self.formula, self.column, self.reason = formula, column, message
        super().__init__(
            f"formula syntax error at column {column + 1}: {message}\n"
            f"  {formula}\n  {' ' * column}^"
        )


class ArtifactError(InputError):
    """An HDF5 artifact that is missing, corrupt, or of an unknown version."""


class DomainError(InputError, ArithmeticError):
    """An interval evaluation that would divide by zero or leave a function's domain."""


class BackendUnavailable(InputError, ImportError):
    """An optional backend (e.g. Spot) was asked for but cannot be imported."""


class NoSolution(HierltError):
    """The problem is well formed but has no solution (exit 1)."""

    exit_code = 1


class BudgetExceeded(HierltError):
    """A budget of memory, time or size would be, or was, exceeded (exit 1).

    Raised before allocating when an estimate shows the work would not fit
    (the message gives the estimate and the option that raises the limit),
    or when a running stage reaches its budget without a result to return.

    Parameters
    ----------
    message : str
        What ran out, the estimate or the amount used, and the limit.
    budget : str, optional
        The name of the budget (``"max_memory"``, ``"time_limit"``, ...).
    """

    exit_code = 1

    def __init__(self, message: str, *, budget: str | None = None) -> None:
        self.budget = budget
        super().__init__(message)


class Unsatisfiable(NoSolution):
    """No accepting lasso exists in the product of S_Pi and the automaton."""


class NoRoute(NoSolution):
    """Two regions cannot be joined by cells that avoid the obstacles."""


class SynthesisFailed(NoSolution):
    """Abstraction refinement found no controller within its budget."""


class VerificationFailed(NoSolution):
    """A certificate or closed-loop check did not hold."""
