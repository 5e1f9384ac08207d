"""The problem file: schema, validation and the typed :class:`Problem`.

A problem is one YAML file (see ``docs/problem-format.md``). :func:`load_problem`
reads it, checks every field, and returns a frozen :class:`Problem` that every
stage reads; there is no second copy of any option. Every error is a
:class:`~hierlt.errors.ProblemFileError` naming the file, the line and the
field.

* :mod:`~hierlt.problem.model` -- the frozen dataclasses, the only place defaults live;
* :mod:`~hierlt.problem.loader` -- safe YAML (1.2 numbers, depth and alias limits);
* :mod:`~hierlt.problem.fields` -- line numbers and checked scalars;
* :mod:`~hierlt.problem.cells` -- the workspace: map, obstacle boxes, regions, memory;
* :mod:`~hierlt.problem.reader` -- the sections, and :func:`load_problem`.

Example
-------
>>> from hierlt.problem import load_problem
>>> problem = load_problem("problems/office.yaml")      # doctest: +SKIP
>>> problem.workspace.cells                              # doctest: +SKIP
(20, 12)
"""

from .model import *  # noqa: F403  (the data model: its names are those of problem.model)
from .model import __all__ as _model_names
from .reader import load_problem, parse_problem

__all__ = [*_model_names, "load_problem", "parse_problem"]
