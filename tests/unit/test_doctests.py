"""The examples in the docstrings of ``hierlt/`` and ``cli/``, run with the rest of the suite
(on its workers, not in a second pytest process)."""

from __future__ import annotations

import doctest
import importlib
import io
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = {"hierlt": "hierlt", "cli": "hierltl_cli"}   # folder: import name


def _modules() -> list[str]:
    """Import names of the modules whose source has a ``>>>`` example."""
    out = []
    for folder, name in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            if ">>>" in path.read_text(encoding="utf-8"):
                parts = path.relative_to(ROOT / folder).with_suffix("").parts
                parts = parts[:-1] if parts[-1] == "__init__" else parts
                out.append(".".join((name, *parts)))
    return out


def test_the_examples_are_found() -> None:
    assert "hierlt.routing" in _modules() and "hierltl_cli.options" in _modules()


@pytest.mark.parametrize("name", _modules())
def test_docstring_examples(name: str) -> None:
    module = importlib.import_module(name)
    tests = [t for t in doctest.DocTestFinder().find(module) if t.examples]
    assert tests, f"{name} has '>>>' in its source but no doctest"
    out = io.StringIO()
    runner = doctest.DocTestRunner()
    for test in tests:
        runner.run(test, out=out.write)
    assert runner.failures == 0, out.getvalue()
