"""Hostile formulas for layer 1 (issue 11): every case ends cleanly, within a memory cap
and a time limit, with a ``HierltError`` (or a result), never a crash.

Each case runs in a subprocess with ``RLIMIT_AS`` set, so a regression that
allocates without bound fails the test instead of the machine.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time

import helpers
import pytest

from hierlt.ltl import available_backends

MEMORY_CAP = 1 << 30          # 1 GiB of address space for the child

_CHILD = """
import json, os, resource, sys, time
resource.setrlimit(resource.RLIMIT_AS, ({cap}, {cap}))
from hierlt.errors import HierltError
from hierlt.ltl import TranslationBudget, translate
t0 = time.monotonic()
try:
    aut = translate(os.environ['HIERLTL_TEST_FORMULA'], backend={backend!r}, spot_timeout={spot_timeout!r},
                    budget=TranslationBudget(time_limit={time_limit!r}))
    out = {{"ok": True, "backend": aut.backend, "states": aut.n_states}}
except HierltError as exc:
    out = {{"ok": False, "error": type(exc).__name__, "budget": getattr(exc, "budget", None),
           "exit_code": exc.exit_code, "message": str(exc)[:300]}}
out["seconds"] = time.monotonic() - t0
out["peak_mb"] = {peak} / 1024
print(json.dumps(out))
"""


def run_translate(formula: str, backend: str, *, spot_timeout: float = 30.0,
                  time_limit: float = 20.0, timeout: float = 90.0) -> dict:
    code = textwrap.dedent(_CHILD).format(cap=MEMORY_CAP, backend=backend, peak=helpers.PEAK_KIB,
                                          spot_timeout=spot_timeout, time_limit=time_limit)
    env = {**os.environ, "HIERLTL_TEST_FORMULA": formula}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=timeout, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


BACKENDS = available_backends()


@pytest.mark.timeout(120)
@pytest.mark.parametrize("backend", BACKENDS)
def test_3000_conjuncts_do_not_recurse(backend):
    """Plain propositions: a tiny automaton, whatever the depth of the syntax tree."""
    res = run_translate(" & ".join(f"p{i}" for i in range(3000)), backend)
    assert res["ok"], res
    assert res["states"] <= 2


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_3000_eventualities_hit_the_budget_not_the_stack():
    res = run_translate(" & ".join(f"F p{i}" for i in range(3000)), "builtin", time_limit=5)
    assert not res["ok"] and res["error"] == "BudgetExceeded" and res["exit_code"] == 1, res
    assert res["seconds"] < 30 and res["peak_mb"] < 900


@pytest.mark.timeout(120)
def test_deep_until_chain_translates():
    """3000 nested U: no RecursionError; the translation ends within its time limit (it
    reaches it: 1.5 s is enough to get past the parser and into the translation)."""
    res = run_translate(" U ".join(f"p{i}" for i in range(3000)), "builtin", time_limit=1.5)
    assert res["ok"] or res["error"] == "BudgetExceeded", res
    assert res["seconds"] < 10, res


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_32_propositions_are_refused_before_allocating():
    """G F p_i over 32 propositions needs 2^32 terms: refused at the edge budget (it took
    7.6 GB before)."""
    res = run_translate(" & ".join(f"G F p{i}" for i in range(32)), "builtin")
    assert not res["ok"] and res["budget"] == "ltl_max_edges", res
    assert res["seconds"] < 30 and res["peak_mb"] < 900


@pytest.mark.timeout(120)
@pytest.mark.skipif("spot" not in BACKENDS, reason="needs Spot")
def test_spot_hang_falls_back_to_builtin_and_says_so():
    formula = " | ".join(f"(p{i} U X p{i + 1})" for i in range(18))
    t0 = time.monotonic()
    res = run_translate(formula, "spot", spot_timeout=2.0)
    assert time.monotonic() - t0 < 60
    assert res["ok"], res
    assert res["backend"] == "builtin (spot timed out after 2 s)"


@pytest.mark.timeout(60)
@pytest.mark.skipif("spot" not in BACKENDS, reason="needs Spot")
def test_spot_timeout_from_the_environment(monkeypatch):
    from hierlt.errors import InputError
    from hierlt.ltl.spot_backend import DEFAULT_SPOT_TIMEOUT, spot_timeout

    monkeypatch.delenv("HIERLTL_SPOT_TIMEOUT", raising=False)
    assert spot_timeout() == DEFAULT_SPOT_TIMEOUT and spot_timeout(5) == 5
    monkeypatch.setenv("HIERLTL_SPOT_TIMEOUT", "1.5")
    assert spot_timeout() == 1.5
    for bad in ("nan", "-1", "inf", "soon"):
        monkeypatch.setenv("HIERLTL_SPOT_TIMEOUT", bad)
        with pytest.raises(InputError, match="HIERLTL_SPOT_TIMEOUT"):
            spot_timeout()


@pytest.mark.timeout(60)
def test_a_huge_formula_is_an_input_error():
    from hierlt.ltl import FormulaTooLarge, parse
    from hierlt.ltl.syntax import MAX_TOKENS

    with pytest.raises(FormulaTooLarge) as info:
        parse("a" + " & a" * MAX_TOKENS)
    assert info.value.exit_code == 2


def test_backend_names_are_checked_in_one_place():
    from hierlt.errors import InputError
    from hierlt.ltl import BACKENDS as NAMES
    from hierlt.ltl import check_backend, translate

    assert [check_backend(b) for b in NAMES] == list(NAMES)
    for bad in ("Spot", "", None, 3):
        with pytest.raises(InputError, match="must be auto, spot or builtin"):
            check_backend(bad)
    with pytest.raises(InputError, match="--backend"):
        check_backend("ltl3ba", "--backend")
    with pytest.raises(InputError):
        translate("a", backend="ltl3ba")
