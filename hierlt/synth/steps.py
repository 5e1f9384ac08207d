"""The steps of layer 3 along one route, from a region to a region.

A route ``sigma_0 ... sigma_r`` of layer 2 joins a cell ``sigma_0`` of the
source region A to the first cell ``sigma_r`` it reaches of the target
region B. Layer 3 gets one *step* per cell it must control:

- every cell of A other than ``sigma_0``, farthest first: the robot may be
  anywhere in A, so each such cell leads to its parent in a breadth-first
  tree of A rooted at ``sigma_0`` (facet neighbours, smallest cell first);
- the route's cells ``sigma_0 .. sigma_{r-1}``, each leading to the next;
  the last one leads to the *goal*: any cell of B.

Every cell of A must be covered by valid places (``full``); a step outside A
needs some valid symbol, as in the paper. A stay ``(c, c)`` in region A is an
invariance problem: one step per cell of A, each leading to the goal A, each
covered entirely, so the robot never leaves A. For one-cell regions this is
exactly the paper's route: the cells ``sigma_0 .. sigma_{r-1}``, the goal
``{sigma_r}``, and only step 0 covered entirely.

With ``synthesis.lookahead: K`` a step may advance up to ``K`` steps along
these links: its reach boxes may land anywhere in the cells of the next ``K``
steps (:meth:`RouteSteps.ahead`, the goal's cells if the chain reaches it),
meeting only valid places of each; at run time the furthest of them whose
valid places hold the state is the next step (the goal if none does). As
every step leads to a larger index, a route still takes at most ``S`` steps.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..problem import Problem, Workspace
from .coverage import SummedArea

__all__ = ["RouteSteps", "route_steps", "Goal", "source_pads"]

Cell = tuple[int, ...]
_EPS = 1e-9  # relative widening of the goal test's cell spans (never narrows it)


@dataclass(frozen=True)
class RouteSteps:
    """The steps of one route.

    Attributes
    ----------
    cells : ndarray of int, shape (S, w)
        The cell of each step.
    target : ndarray of int, shape (S,)
        The step each step leads to (a larger index), -1 for the goal.
    full : ndarray of bool, shape (S,)
        Steps whose cell must be covered entirely (the cells of the source region).
    source : frozenset of Cell
        The cells of the source region.
    goal : frozenset of Cell
        The cells of the target region.
    lookahead : int
        How many steps along ``target`` one step may advance (``synthesis.lookahead``).
    """

    cells: np.ndarray
    target: np.ndarray
    full: np.ndarray
    source: frozenset[Cell]
    goal: frozenset[Cell]
    lookahead: int = 1

    def __len__(self) -> int:
        return len(self.cells)

    def ahead(self, k: int) -> tuple[int, ...]:
        """The steps that step ``k`` may land on, nearest first: up to ``lookahead`` links
        of ``target`` from ``k``, ending with -1 (the goal) when the chain reaches it."""
        out = [int(self.target[k])]
        while len(out) < self.lookahead and out[-1] >= 0:
            out.append(int(self.target[out[-1]]))
        return tuple(out)

    def ahead_cells(self, k: int) -> frozenset[Cell]:
        """The cells the steps of :meth:`ahead` cover: theirs, and the goal's if -1 is ahead."""
        ahead = self.ahead(k)
        cells = {tuple(int(i) for i in self.cells[j]) for j in ahead if j >= 0}
        return frozenset(cells | (self.goal if ahead[-1] < 0 else set()))


def _area(ws: Workspace, cell: Cell) -> frozenset[Cell]:
    name = ws.region_of(cell)
    return ws.region_areas[name] if name is not None else frozenset({cell})


def _tree(area: frozenset[Cell], root: Cell) -> dict[Cell, tuple[int, Cell]]:
    """Breadth-first tree of ``area`` from ``root``: cell -> (distance, parent)."""
    out = {root: (0, root)}
    frontier = [root]
    while frontier:
        nxt = []
        for c in frontier:
            for k in range(len(c)):
                for s in (-1, 1):
                    nb = (*c[:k], c[k] + s, *c[k + 1:])
                    if nb in area and nb not in out:
                        out[nb] = (out[c][0] + 1, c)
                        nxt.append(nb)
        frontier = sorted(nxt)
    return out


def route_steps(workspace: Workspace, route: np.ndarray, lookahead: int = 1) -> RouteSteps:
    """The steps of layer 3 along ``route`` (see the module docstring).

    Parameters
    ----------
    workspace : Workspace
        Gives the regions of the route's ends (a cell outside every region is a
        region of its own).
    route : ndarray of int, shape (r+1, w)
        Cells sigma_0 .. sigma_r (a stay is two equal cells).
    lookahead : int
        ``synthesis.lookahead``: how many steps one step may advance.

    Returns
    -------
    RouteSteps
    """
    cells = [tuple(int(i) for i in c) for c in np.asarray(route)]
    source, goal = _area(workspace, cells[0]), _area(workspace, cells[-1])
    if len(cells) == 2 and cells[0] == cells[1]:  # a stay: keep the robot in its region
        order = sorted(source)
        return RouteSteps(np.array(order, dtype=np.int64).reshape(len(order), -1),
                          np.full(len(order), -1), np.ones(len(order), dtype=bool),
                          source, goal, lookahead)
    path = cells[:-1]
    tree = _tree(source, cells[0])
    on_path = set(path)
    extra = sorted((c for c in source if c not in on_path), key=lambda c: (-tree[c][0], c))
    index = {c: i for i, c in enumerate(extra)}
    for k, c in enumerate(path):
        index.setdefault(c, len(extra) + k)
    order = extra + path
    target = [index[tree[c][1]] for c in extra] + \
        [len(extra) + k + 1 for k in range(len(path) - 1)] + [-1]
    full = [c in source for c in order]
    return RouteSteps(np.array(order, dtype=np.int64), np.array(target, dtype=np.int64),
                      np.array(full, dtype=bool), source, goal, lookahead)


class Goal:
    """Exact test "the box lies in the closed cells of the goal" for boxes of the state space.

    Along the bounded dimensions a box must lie in the goal's bounding box (its
    cells along the workspace, Z along the others); along the workspace it must
    meet no cell outside the goal (cell spans widened by a relative 1e-9, so
    the test only errs on the side of "no").
    """

    def __init__(self, problem: Problem, goal: frozenset[Cell]) -> None:
        ws = problem.workspace
        cells = np.array(sorted(goal), dtype=np.int64).reshape(len(goal), -1)
        self.axes = np.array(ws.axes)
        self.bounded = ~problem.periodic
        self.first, last = cells.min(axis=0), cells.max(axis=0)
        self.lo, self.hi = problem.state_lower.copy(), problem.state_upper.copy()
        self.lo[self.axes] = ws.cell_box(self.first)[0]  # as step_box, for a one-cell goal
        self.hi[self.axes] = ws.cell_box(last)[1]
        self.origin, self.size = np.array(ws.lower), ws.cell_size
        self.shape = last - self.first + 1
        outside = np.ones(self.shape, dtype=bool)
        outside[tuple((cells - self.first).T)] = False
        self.holes = SummedArea(outside) if outside.any() else None

    def contains(self, lo: np.ndarray, hi: np.ndarray, pad: np.ndarray | float = 0.0
                 ) -> np.ndarray:
        """Boxes (K, n) grown by ``pad`` ((n,) or (K, n)) inside the goal, shape (K,)."""
        lo, hi = lo - pad, hi + pad
        b = self.bounded
        ok = (lo[:, b] >= self.lo[b]).all(axis=1) & (hi[:, b] <= self.hi[b]).all(axis=1)
        if self.holes is None or not ok.any():
            return ok
        rel_lo = (lo[ok][:, self.axes] - self.origin) / self.size
        rel_hi = (hi[ok][:, self.axes] - self.origin) / self.size
        a = np.floor(rel_lo - _EPS * (1 + np.abs(rel_lo))).astype(np.int64) - self.first
        z = np.ceil(rel_hi + _EPS * (1 + np.abs(rel_hi))).astype(np.int64) - 1 - self.first
        a, z = np.clip(a, 0, self.shape - 1), np.clip(z, 0, self.shape - 1)
        ok[ok] = self.holes.count(a, z) == 0
        return ok


def source_pads(steps: RouteSteps, k: int, pad: np.ndarray, axes: Sequence[int] | np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """How far inside its cell a full step's valid places must start, low and high sides, (n,).

    The robot may be anywhere in the source region eroded by ``pad``: along the
    workspace a cell is eroded on the facets that bound the region only.
    """
    lo, hi = np.array(pad, dtype=float).copy(), np.array(pad, dtype=float).copy()
    cell = tuple(int(i) for i in steps.cells[k])
    for i, a in enumerate(np.asarray(axes).tolist()):
        below = (*cell[:i], cell[i] - 1, *cell[i + 1:])
        above = (*cell[:i], cell[i] + 1, *cell[i + 1:])
        lo[a] = 0.0 if below in steps.source else lo[a]
        hi[a] = 0.0 if above in steps.source else hi[a]
    return lo, hi
