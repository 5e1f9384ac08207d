"""Figures of the workspace, the refined partitions and the closed loop (paper, Figure 2).

:func:`plot_route` draws one route as in the paper's figure: the map
(obstacles black, regions blue and labelled), the 2D footprints of all
symbols of every step of the route (thin black grid), the footprints of the
valid symbols in red (the paper's ``V_2D``; left off the first cell, whose
symbols are all valid, and the last, which has no controller) and, given a
simulation, one closed-loop trajectory in green with its re-orientations
marked. :func:`plot_mission` draws all routes' cells lightly shaded and one
trajectory through the prefix and the suffix cycles.

Everything is drawn on :class:`matplotlib.figure.Figure` objects with the
Agg canvas, never through ``pyplot``, so no global state is touched; the
rectangles go through one :class:`~matplotlib.collections.PatchCollection`
per layer (tens of thousands of symbols draw quickly). Each collection has a
``gid`` (``obstacles``, ``regions``, ``partition``, ``valid``, ``cells``,
``trajectory``, ``reorient``, ``samples``) so tests and callers can find it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from .errors import InputError
from .problem import Problem

__all__ = ["plot_route", "plot_mission", "save", "route_footprints", "SUFFIXES"]

#: File types :func:`save` writes.
SUFFIXES = (".png", ".svg")

_OBSTACLE = "black"
_REGION = "#3a6fd8"
_VALID = "#e0301e"
_TRAJ = "#1b9e3a"
_REORIENT = "#ff9f1c"
_ROUTE_SHADES = ("#ffd54f", "#4fc3f7", "#aed581", "#ce93d8", "#ffab91", "#bdbdbd")


def _new_figure(problem: Problem) -> tuple[Figure, Axes]:
    ws = problem.workspace
    w, h = np.array(ws.upper) - np.array(ws.lower)
    width = 8.0
    fig = Figure(figsize=(width, max(2.5, width * h / w * 0.92 + 0.6)))
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def _check_2d(problem: Problem) -> None:
    if len(problem.workspace.dims) != 2:
        raise InputError(f"plots need a 2D workspace; {problem.name} has workspace dims "
                         f"{list(problem.workspace.dims)}")


def _rects(lo: np.ndarray, hi: np.ndarray) -> list[Rectangle]:
    return [Rectangle((a[0], a[1]), b[0] - a[0], b[1] - a[1]) for a, b in zip(lo, hi)]


def _cell_boxes(problem: Problem, cells: Any) -> tuple[np.ndarray, np.ndarray]:
    ws = problem.workspace
    c = np.asarray(list(cells), dtype=float).reshape(-1, 2)
    lo = np.array(ws.lower) + c * ws.cell_size
    return lo, lo + ws.cell_size


def _draw_map(ax: Axes, problem: Problem) -> None:
    """Cell grid, obstacles (black) and regions (blue, labelled)."""
    ws = problem.workspace
    (x0, y0), (x1, y1) = ws.lower, ws.upper
    nx, ny = ws.cells
    xs, ys = np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1)
    grid = [[(x, y0), (x, y1)] for x in xs] + [[(x0, y), (x1, y)] for y in ys]
    ax.add_collection(LineCollection(grid, colors="0.75", linewidths=0.6, zorder=0.5, gid="grid"))
    obstacles = sorted(ws.obstacles)
    if obstacles:
        lo, hi = _cell_boxes(problem, obstacles)
        ax.add_collection(PatchCollection(_rects(lo, hi), facecolor=_OBSTACLE, edgecolor=_OBSTACLE,
                                          linewidths=0.3, zorder=3, gid="obstacles"))
    cells = [c for _, area in ws.areas for c in sorted(area)]  # every cell of every region
    lo, hi = _cell_boxes(problem, cells)
    ax.add_collection(PatchCollection(_rects(lo, hi), facecolor=_REGION, edgecolor="none",
                                      alpha=0.85, zorder=1, gid="regions"))
    for name, area in ws.areas:  # the name at the centre of the region's bounding box
        a, b = _cell_boxes(problem, sorted(area))
        ax.text((a[:, 0].min() + b[:, 0].max()) / 2, (a[:, 1].min() + b[:, 1].max()) / 2, name,
                ha="center", va="center", color="white", fontsize=11, fontweight="bold",
                zorder=6)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel(ws.dims[0])
    ax.set_ylabel(ws.dims[1])


def route_footprints(problem: Problem, step: Any, *, valid_only: bool = False
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Distinct 2D footprints of a step's symbols (all, or the valid ones).

    Parameters
    ----------
    problem : Problem
    step : StepController
    valid_only : bool

    Returns
    -------
    lower, upper : ndarray, shape (F, 2)
        Over the workspace dims; symbols with the same footprint (they differ
        only in the other dimensions) are drawn once.
    """
    axes = list(problem.workspace.axes)
    sel = np.asarray(step.valid, bool) if valid_only else np.ones(len(step.valid), dtype=bool)
    boxes = np.hstack([step.lower[sel][:, axes], step.upper[sel][:, axes]])
    if len(boxes) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    boxes = np.unique(boxes, axis=0)
    return boxes[:, :2], boxes[:, 2:]


def _trajectory(ax: Axes, problem: Problem, sim: Any, run: int, legs: Sequence[int] | None,
                label: str) -> None:
    """The dense trajectory of one run (over some legs), its samples and re-orientations."""
    if not 0 <= run < len(sim.runs):
        raise InputError(f"run {run} is not in the simulation ({len(sim.runs)} runs)")
    tr = sim.runs[run]
    ix, iy = problem.workspace.axes
    t = tr.times
    keep = np.ones(len(t), dtype=bool)
    skeep = np.ones(len(tr.sample_times), dtype=bool)
    if legs is not None:
        keep[:] = False
        skeep[:] = False
        sl = np.asarray(tr.leg)
        for leg in legs:
            idx = np.flatnonzero(sl == leg)
            s0, s1 = int(idx.min()), min(int(idx.max()) + 1, len(sl) - 1)  # arrival closes it
            t0, t1 = tr.sample_times[s0], tr.sample_times[s1]
            if np.isnan(t0):
                continue
            if np.isnan(t1):  # the run stopped on this leg
                t1 = t[-1]
            keep |= (t >= t0 - 1e-12) & (t <= t1 + 1e-12)
            skeep[s0:s1 + 1] = True
    pts = tr.states[keep][:, [ix, iy]]
    if len(pts) > 1:
        ax.add_collection(LineCollection([pts], colors=_TRAJ, linewidths=1.6, zorder=5,
                                         gid="trajectory", label=label))
    sp = tr.samples[skeep][:, [ix, iy]]
    sp = sp[~np.isnan(sp).any(axis=1)]
    if len(sp):
        ax.scatter(sp[:, 0], sp[:, 1], s=9, color=_TRAJ, zorder=5.5, gid="samples")
        ax.scatter(sp[:1, 0], sp[:1, 1], s=40, marker="o", facecolor="white", edgecolor=_TRAJ,
                   linewidths=1.5, zorder=6, gid="start")
    rs = np.asarray(tr.reorient_sample)
    rsel = skeep[rs] if len(rs) else np.zeros(0, dtype=bool)
    if rsel.any():
        rp = tr.reorient_before[rsel][:, [ix, iy]]
        ax.scatter(rp[:, 0], rp[:, 1], s=22, marker="D", color=_REORIENT, edgecolor="black",
                   linewidths=0.4, zorder=6, gid="reorient",
                   label=f"re-orientation ({int(rsel.sum())})")
    if not tr.ok:
        bad = [v for v in sim.violations if v.run == tr.run]
        if bad:
            z = bad[0].state
            ax.scatter([z[ix]], [z[iy]], s=80, marker="x", color="magenta", zorder=7,
                       gid="violation", label=f"violation: {bad[0].kind}")


def _runs(run: int | Sequence[int]) -> list[int]:
    return [run] if isinstance(run, int | np.integer) else [int(i) for i in run]


def _draw_runs(ax: Axes, problem: Problem, sim: Any, chosen: Sequence[int],
               legs: Sequence[int] | None, label: str) -> str:
    """Draw the trajectories of some runs; return the title's summary of them."""
    for i in chosen:
        _trajectory(ax, problem, sim, i, legs, label.format(i))
    bad = sum(not sim.runs[i].ok for i in chosen)
    return f"; {len(chosen)} run{'s' * (len(chosen) > 1)}, " + \
        (f"{bad} FAILED" if bad else "all ok")


def plot_route(problem: Problem, routes: Any, synth: Any, name: str, sim: Any = None,
               run: int | Sequence[int] = 0, ax: Axes | None = None) -> Figure:
    """One route: map, refined partition (black), valid symbols (red), trajectory (green).

    Parameters
    ----------
    problem : Problem
    routes : RouteSet
    synth : SynthesisResult
    name : str
        Route name, e.g. ``"p3->p2"``.
    sim : SimulationResult, optional
        Adds the closed-loop trajectory of ``run`` over the first leg that
        drives this route.
    run : int or sequence of int
        The run (or runs) to draw.
    ax : matplotlib Axes, optional
        Draw into these axes (their figure is returned).

    Returns
    -------
    Figure

    Raises
    ------
    InputError
        Unknown route or run, or a workspace that is not 2D.
    """
    _check_2d(problem)
    if name not in synth.routes:
        known = ", ".join(synth.routes) or "none"
        raise InputError(f"no route {name!r} in the synthesis result (routes: {known})")
    res = synth.routes[name]
    if ax is None:
        fig, ax = _new_figure(problem)
    else:
        fig = cast(Figure, ax.figure)
    _draw_map(ax, problem)
    cells = np.asarray(res.route)
    lo, hi = _cell_boxes(problem, cells)
    ax.add_collection(PatchCollection(_rects(lo, hi), facecolor="0.93", edgecolor="none",
                                      zorder=0.2, gid="cells"))
    grid_lo, grid_hi, val_lo, val_hi = [], [], [], []
    for k, step in enumerate(res.steps):
        a, b = route_footprints(problem, step)
        grid_lo.append(a)
        grid_hi.append(b)
        if k > 0:
            a, b = route_footprints(problem, step, valid_only=True)
            val_lo.append(a)
            val_hi.append(b)
    if val_lo:
        vl, vh = np.vstack(val_lo), np.vstack(val_hi)
        ax.add_collection(PatchCollection(_rects(vl, vh), facecolor=_VALID, edgecolor="none",
                                          alpha=0.6, zorder=1.5, gid="valid"))
    if grid_lo:
        gl, gh = np.vstack(grid_lo), np.vstack(grid_hi)
        ax.add_collection(PatchCollection(_rects(gl, gh), facecolor="none", edgecolor="black",
                                          linewidths=0.35, zorder=2, gid="partition"))
    title = (f"{name}: {len(cells) - 1} steps, {res.symbols} symbols, "
             f"{res.valid_symbols} valid ({res.status})")
    if sim is not None:
        legs = [i for i, m in enumerate(sim.mission) if m == name][:1]
        chosen = _runs(run)
        if legs:
            title += _draw_runs(ax, problem, sim, chosen, legs, "run {}")
    ax.set_title(title, fontsize=10)
    handles, _ = ax.get_legend_handles_labels()
    if handles:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return fig


def plot_mission(problem: Problem, plan: Any, routes: Any, synth: Any, sim: Any = None,
                 run: int | Sequence[int] = 0) -> Figure:
    """The whole mission: all routes' cells shaded and one trajectory through prefix and suffix.

    Parameters
    ----------
    problem : Problem
    plan : Plan or PlanResult
    routes : RouteSet
    synth : SynthesisResult or None
        Only used for the title (number of symbols).
    sim : SimulationResult, optional
    run : int

    Returns
    -------
    Figure
    """
    _check_2d(problem)
    plan = getattr(plan, "plan", plan)
    fig, ax = _new_figure(problem)
    _draw_map(ax, problem)
    from .synth import route_name

    names = [route_name(p) for p in plan.pairs]
    for i, name in enumerate(names):
        # the synthesized route: plan revision may have replaced the shortest one
        cells = synth.routes[name].route if synth is not None and name in synth.routes \
            else routes.routes.get(name)
        if cells is None:
            continue
        lo, hi = _cell_boxes(problem, cells)
        ax.add_collection(PatchCollection(_rects(lo, hi), facecolor=_ROUTE_SHADES[i % 6],
                                          edgecolor="none", alpha=0.55, zorder=0.2, gid="cells",
                                          label=name))
        c = (lo + hi) / 2
        ax.add_collection(LineCollection([c], colors="0.45", linewidths=0.8, linestyles="--",
                                         zorder=0.8, gid="route-lines"))
    word = " ".join(plan.prefix) + " (" + " ".join(plan.suffix) + ")^w"
    title = f"{problem.name}: {word}"
    if synth is not None:
        total = sum(r.symbols for r in synth.routes.values())
        title += f"; {total} symbols"
    if sim is not None:
        title += _draw_runs(ax, problem, sim, _runs(run), None,
                            "run {} " + f"({sim.cycles} cycles)")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return fig


def save(fig: Figure, path: str | Path, *, dpi: int = 150) -> Path:
    """Write a figure as PNG or SVG, by the file's suffix.

    Raises
    ------
    InputError
        For any other suffix.
    """
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise InputError(f"cannot save a figure as {path.name!r}: use a .png or .svg file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight", format=path.suffix.lower()[1:])
    return path
