"""Does a stored ``synth.h5`` belong to this problem and its routes?

:meth:`hierlt.pipeline.Run.verify` re-checks a stored controller with
:func:`hierlt.synth.certify` only once :func:`mismatch` found the file made for
the problem (its inputs U_a, tau, state space and synthesis options) and for
the routes of ``route.h5`` (or, after plan revision, an admissible alternative
between the same cells).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from .problem import Problem

if TYPE_CHECKING:
    from .pipeline import RouteSet

__all__ = ["mismatch"]


def mismatch(problem: Problem, tree: Mapping[str, Any], routes: RouteSet) -> str | None:
    """``key: why`` for the first entry of a synth.h5 tree that does not fit the problem
    and its routes, or None."""
    cfg = problem.synthesis
    same: dict[str, tuple[Any, Any]] = {
        "/inputs@names": (tree["inputs"]["names"], list(problem.input_names)),
        "/inputs/values": (tree["inputs"]["values"], problem.input_values),
        "/state@names": (tree["state"]["names"], list(problem.state_names)),
        "/state/lower": (tree["state"]["lower"], problem.state_lower),
        "/state/upper": (tree["state"]["upper"], problem.state_upper),
        "/state/periodic": (tree["state"]["periodic"], problem.periodic),
        "/config@tau": (tree["config"]["tau"], problem.tau),
        "/config@valid_set": (tree["config"]["valid_set"], cfg.valid_set),
        "/config@split": (tree["config"]["split"], cfg.split),
        "/config@intersample": (bool(tree["config"]["intersample"]), cfg.intersample),
        "/config@lookahead": (int(tree["config"].get("lookahead", 1)), cfg.lookahead),
        "/config@workspace_dims": (tree["config"]["workspace_dims"], list(problem.workspace.dims)),
    }
    for key, (stored, want) in same.items():
        if not np.array_equal(np.asarray(stored), np.asarray(want)) or \
                np.shape(stored) != np.shape(want):
            return f"{key}: does not match the problem ({_difference(stored, want)})"
    stored_routes = {k: v for k, v in tree["routes"].items() if isinstance(v, Mapping)}
    for name, cells in routes.routes.items():
        g = stored_routes.get(name)
        if g is None:
            return f"/routes/{name}: missing (route.h5 has this route)"
        if not _same_pair(problem, np.asarray(g["route"]), cells, int(g.get("alternative", 0))):
            return f"/routes/{name}/route: not the route of route.h5 (nor an admissible " \
                   f"alternative)"
    extra = sorted(set(stored_routes) - set(routes.routes))
    return f"/routes/{extra[0]}: not a route of route.h5" if extra else None


def _difference(stored: Any, want: Any) -> str:
    """Where a stored value differs from the problem's, in a few words."""
    a, b = np.asarray(stored), np.asarray(want)
    if a.shape != b.shape or a.ndim == 0:
        return f"stored {_short(a)}, the problem has {_short(b)}"
    row = int(np.flatnonzero((a != b).reshape(len(a), -1).any(axis=1))[0])
    return f"row {row}: stored {_short(a[row])}, the problem has {_short(b[row])}"


def _same_pair(problem: Problem, stored: np.ndarray, cells: np.ndarray, alternative: int) -> bool:
    """The stored route is route.h5's, or (plan revision) one between the same cells whose
    inner cells are free and outside every region."""
    if alternative == 0 or not len(stored):
        return stored.shape == cells.shape and bool(np.array_equal(stored, cells))
    if stored[0].tolist() != cells[0].tolist() or stored[-1].tolist() != cells[-1].tolist():
        return False
    ws = problem.workspace
    if ((stored < 0) | (stored >= np.array(ws.cells))).any():
        return False
    free = ws.free_mask()
    regions = {c for area in ws.region_areas.values() for c in area}
    return all(bool(free[tuple(c)]) and tuple(c) not in regions for c in stored[1:-1].tolist())


def _short(value: Any) -> str:
    text = " ".join(np.array2string(np.asarray(value), threshold=4).split())
    return text if len(text) <= 50 else text[:47] + "..."
