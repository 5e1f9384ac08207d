"""LTL to Büchi translation with Spot (optional dependency).

This is the only module of hierlt that imports :mod:`spot`, and it does so
lazily: importing it never fails, :func:`available` tells whether Spot can be
used, and :func:`translate_spot` raises
:class:`~hierlt.errors.BackendUnavailable` when it cannot.
"""

from __future__ import annotations

import contextlib
import logging
import os
import pickle
import select
import signal
import time
import warnings
from functools import lru_cache
from types import ModuleType
from typing import Any

from hierlt.errors import BackendUnavailable, InputError
from hierlt.ltl.automaton import Buchi, Guard
from hierlt.ltl.syntax import Formula, parse

__all__ = ["available", "translate_spot", "translate_spot_with_timeout", "SpotTimeout",
           "spot_timeout", "DEFAULT_SPOT_TIMEOUT", "TRANSLATE_OPTIONS"]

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


DEFAULT_SPOT_TIMEOUT = 30.0
"""Seconds Spot may take on one formula before the builtin translator is used."""


class SpotTimeout(Exception):
    """Spot did not finish within its time limit (or its child process died)."""


def spot_timeout(value: float | None = None) -> float:
    """The Spot time limit: ``value``, else ``$HIERLTL_SPOT_TIMEOUT``, else the default.

    Raises
    ------
    InputError
        A limit that is not a positive finite number.
    """
    raw: object = value if value is not None else os.environ.get("HIERLTL_SPOT_TIMEOUT")
    if raw is None:
        return DEFAULT_SPOT_TIMEOUT
    try:
        seconds = float(raw)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        seconds = float("nan")
    if not (0 < seconds < float("inf")):
        raise InputError(f"the Spot time limit (HIERLTL_SPOT_TIMEOUT) must be a positive "
                         f"number of seconds, got {raw!r}")
    return seconds


def translate_spot_with_timeout(formula: Formula, timeout: float) -> Buchi:
    """:func:`translate_spot` in a forked child process, killed after ``timeout`` seconds.

    Spot holds the GIL while it works, so a thread cannot stop it; the child
    sends back the pickled :class:`Buchi` (our own dataclass) through a pipe.
    Where ``fork`` does not exist, Spot runs in this process without a limit.

    Raises
    ------
    SpotTimeout
        The child did not answer in time, or died (e.g. a crash inside Spot).
    BackendUnavailable
        If Spot cannot be imported.
    """
    _require()
    if not hasattr(os, "fork"):  # pragma: no cover - Windows
        return translate_spot(formula)
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        os.close(read_fd)
        with contextlib.suppress(Exception):  # Linux: die with the parent (PR_SET_PDEATHSIG)
            import ctypes

            ctypes.CDLL(None).prctl(1, signal.SIGKILL)
        code = 0
        try:
            payload = pickle.dumps(("ok", translate_spot(formula)))
        except BaseException as exc:  # reported to the parent, which decides
            payload, code = pickle.dumps(("error", f"{type(exc).__name__}: {exc}")), 1
        with os.fdopen(write_fd, "wb") as pipe:
            pipe.write(payload)
        os._exit(code)
    os.close(write_fd)
    chunks: list[bytes] = []
    deadline = time.monotonic() + timeout
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([read_fd], [], [], left)[0]:
                raise SpotTimeout(f"spot timed out after {timeout:g} s")
            chunk = os.read(read_fd, 1 << 20)
            if not chunk:
                break
            chunks.append(chunk)
    finally:
        os.close(read_fd)
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    try:
        status, value = pickle.loads(b"".join(chunks))
    except Exception as exc:
        raise SpotTimeout(f"spot's process died ({exc})") from None
    if status != "ok":
        raise SpotTimeout(f"spot failed: {value}")
    return value

