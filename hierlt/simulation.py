"""Closed-loop simulation of the true system under the synthesized controller.

:func:`simulate` runs the controller of Lemma 5 / Corollary 6 of the paper on
the *true* ODE (not the abstraction) along the plan's lasso and checks what
the synthesis promised, on every run, independently of the automaton.

Mission
-------
The region path is ``prefix + suffix * cycles + suffix[:1]``; each
consecutive pair is one *leg*, driven by the route of that pair. Sample
``j = 0 .. K`` is the state measured at the ``j``-th sampling instant
(``K`` = total steps of all legs); the last sample of a leg is the first of
the next one (the routes chain: ``sigma_r`` of a leg is ``sigma_0`` of the
next).

One step (paper, Section VI-B)
------------------------------
At step ``k`` of a leg the controller measures ``z`` and looks up a symbol of
the step's partition that contains it (closed boxes; periodic dimensions are
wrapped into ``[lo, hi)``; when ``z`` lies on a facet shared by several
symbols the first *valid* one is used, since the synthesis guarantee holds
for closed symbols).

* ``valid_set: full``: that symbol must be valid, otherwise the run stops
  with a ``no_valid_symbol`` violation.
* ``valid_set: projection`` (the paper's ``V_2D``): if no valid symbol
  contains ``z`` but one lies over its workspace position, the robot is
  *re-oriented*: the inputs of ``synthesis.reorient.input`` are fixed (e.g.
  ``v = 0``), the disturbances of ``synthesis.reorient.disturbance`` are set
  (e.g. ``d1 = d2 = 0``) and the others stay random in ``D``; among the
  inputs of ``U_a`` that agree with the fixed values, the one whose nominal
  velocity in the non-workspace dimensions points most toward the centre of
  the nearest valid symbol over the position (the shorter way round on a
  periodic dimension) is applied -- for the unicycle, ``omega = ±max`` --
  and the true ODE is integrated until the state enters that symbol (a
  thin symbol that is stepped over is hit by bisection on the last
  integration step). The rotation is bounded in time (``max_reorient``);
  each one is recorded (start time, duration, state before and after).

Then the symbol's input is held for ``tau`` under a time-varying
disturbance (:func:`disturbance_signal`).

Integration
-----------
Classical RK4 on a fixed grid of ``ceil(tau / dense_dt)`` substeps per
sampling period; the disturbance is piecewise constant on that grid, so
RK4 never steps across a switch. All runs of a batch step through the same
leg and step together as ``(runs, n)`` arrays. Every run has its own random
stream (``SeedSequence(seed, spawn_key=(run,))``), so a run's trajectory does
not depend on how many runs are simulated or how they are batched.

Checks
------
1. **Cells.** At every sample the state lies in ``sigma_k`` (closed, with a
   relative tolerance of 1e-9 of the cell size), including the arrival in
   ``sigma_r`` of the last leg.
2. **Safety at the samples.** The state is in ``Z`` (non-periodic
   dimensions) and in no obstacle.
3. **Between samples.** Every dense point is checked the same way, and every
   segment between consecutive dense points is tested exactly (slab test)
   against the obstacle cells its bounding box meets, so a chord that clips
   an obstacle's corner is found. Such *intersample contacts* are counted per
   (run, step); they are violations only when ``synthesis.intersample`` is
   on (otherwise the synthesis promised nothing between samples).
4. **Formula.** The observed word has one letter per sample ``0 .. K-1``:
   the set of regions whose *closed* cell contains the state's workspace
   position (the same closed-box convention as check 1; a state exactly on
   a facet shared with a region's cell is in that region, so a letter may
   name two regions). It is cut into the prefix part (the prefix legs) and
   ``cycles`` suffix cycles; every cycle must give the same letters (and
   the final sample the letter that starts a cycle), and
   ``hierlt.ltl.holds(formula, prefix_part, one_cycle)`` -- direct LTL
   semantics, no automaton -- must be true.

An obstacle is *entered* when a point lies in the obstacle cell's open box
(shrunk by the same tolerance); touching its boundary is not a contact.
This matches both synthesis guarantees: a closed free cell meets no open
obstacle box, and the intersample tube check keeps the trajectory in free
cells.

A run stops at the first violation that leaves the controller undefined
(checks 1 and 2, no valid symbol, a failed re-orientation); the result's
message names the run, the route, the step and the state of the first
violation. Nothing here prints; progress goes to the ``progress`` callback
and to :mod:`logging`.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .errors import InputError
from .problem import Problem

__all__ = [
    "VIOLATION_KINDS",
    "DisturbanceSignal",
    "disturbance_signal",
    "Violation",
    "SimulationCounts",
    "RunTrace",
    "SimulationResult",
    "simulate",
    "segment_hits_obstacle",
    "word_violation",
]

log = logging.getLogger(__name__)

#: Kinds of :class:`Violation`.
VIOLATION_KINDS = ("left_cell", "left_state_space", "obstacle", "no_valid_symbol",
                   "reorient_failed", "intersample", "formula", "cycle_mismatch")
_STOPPING = frozenset({"left_cell", "left_state_space", "obstacle", "no_valid_symbol",
                       "reorient_failed"})
_TOL = 1e-9           # relative tolerance of the closed-box tests
_MAX_PIECES = 4       # pieces of a disturbance signal per sampling period
_BISECT = 50          # bisection iterations when a rotation steps over its target


# ---------------------------------------------------------------------------
# Disturbances
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class DisturbanceSignal:
    """One piecewise-constant disturbance over ``substeps`` grid intervals.

    Attributes
    ----------
    values : ndarray, shape (substeps, q)
        Value on each integration substep.
    switches : ndarray of int, shape (pieces - 1,)
        Substeps at which a new piece starts (sorted, in ``1 .. substeps-1``).
    bang : bool
        True if every component of every piece is at ``lo`` or ``hi``.
    """

    values: np.ndarray
    switches: np.ndarray
    bang: bool


def disturbance_signal(rng: np.random.Generator, lower: np.ndarray, upper: np.ndarray,
                       substeps: int, *, max_pieces: int = _MAX_PIECES) -> DisturbanceSignal:
    """Draw a random disturbance signal with values in ``D = [lower, upper]``.

    The number of pieces is uniform in ``1 .. max_pieces`` (at most
    ``substeps``), the switching instants are distinct random points of the
    integration grid, and with probability 1/2 the signal is bang-bang
    (each component of each piece at ``lo`` or ``hi``, independently);
    otherwise each piece is uniform in ``D``.

    Parameters
    ----------
    rng : numpy.random.Generator
    lower, upper : ndarray, shape (q,)
    substeps : int
        Number of integration substeps the signal covers.
    max_pieces : int

    Returns
    -------
    DisturbanceSignal
    """
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    pieces = int(rng.integers(1, min(max_pieces, substeps) + 1))
    switches = np.sort(rng.choice(np.arange(1, substeps), pieces - 1, replace=False)) \
        if pieces > 1 else np.zeros(0, dtype=np.int64)
    bang = bool(rng.random() < 0.5)
    q = len(lower)
    if bang:
        vals = np.where(rng.integers(0, 2, (pieces, q)).astype(bool), upper, lower)
    else:
        vals = lower + (upper - lower) * rng.random((pieces, q))
    piece = np.searchsorted(switches, np.arange(substeps), side="right")
    return DisturbanceSignal(vals[piece], switches.astype(np.int64), bang)


# ---------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Violation:
    """One failed check.

    Attributes
    ----------
    run : int
    kind : str
        One of :data:`VIOLATION_KINDS`.
    leg : int
        Index of the mission leg (-1 for whole-run checks: formula, cycles).
    route : str
        Route name of the leg ('' for whole-run checks).
    step : int
        Step ``k`` within the route (-1 for whole-run checks).
    time : float
    state : ndarray, shape (n,)
    message : str
    """

    run: int
    kind: str
    leg: int
    route: str
    step: int
    time: float
    state: np.ndarray
    message: str


@dataclass(frozen=True)
class SimulationCounts:
    """Counts over all runs (see the module docstring for each check).

    ``intersample_contacts`` counts (run, step) pairs whose trajectory between
    two samples entered an obstacle or left Z; ``intersample_violations`` is
    the same number when ``synthesis.intersample`` is on, else 0.
    ``word_differs`` counts completed runs whose observed word is not the
    plan's word (information only: the formula check is what matters).
    """

    runs: int = 0
    runs_ok: int = 0
    runs_completed: int = 0
    steps: int = 0
    samples_checked: int = 0
    left_cell: int = 0
    left_state_space: int = 0
    obstacle: int = 0
    no_valid_symbol: int = 0
    reorientations: int = 0
    reorient_failed: int = 0
    intersample_contacts: int = 0
    intersample_violations: int = 0
    formula_checked: int = 0
    formula_violations: int = 0
    cycle_mismatch: int = 0
    word_differs: int = 0

    @property
    def violations(self) -> int:
        """Total number of violations."""
        return (self.left_cell + self.left_state_space + self.obstacle + self.no_valid_symbol
                + self.reorient_failed + self.intersample_violations + self.formula_violations
                + self.cycle_mismatch)

    def as_dict(self) -> dict[str, int]:
        return {f.name: int(getattr(self, f.name)) for f in fields(self)}


@dataclass(frozen=True)
class RunTrace:
    """Everything about one run.

    Attributes
    ----------
    run : int
    ok : bool
        No violation on this run.
    completed : bool
        The run reached the end of the mission (it was not stopped).
    times : ndarray, shape (T,)
    states : ndarray, shape (T, n)
        The dense trajectory: every integration point (rotations included).
    sample_times : ndarray, shape (K+1,)
    samples : ndarray, shape (K+1, n)
        The measured states; NaN after the run stopped.
    controls : ndarray of int, shape (K,)
        Index into ``problem.input_values`` applied at each step, -1 if none.
    inputs : ndarray, shape (K, p)
        Their values (NaN if none).
    leg, step : ndarray of int, shape (K+1,)
        Mission leg and step within its route of each sample (the last
        sample is ``(last leg, r)``).
    labels : tuple of str, length K+1
        Letter of each sample: region names joined by ``,`` ('' for none,
        ``?`` after the run stopped).
    reorient_sample : ndarray of int, shape (R,)
        Sample at which each re-orientation happened.
    reorient_time, reorient_duration : ndarray, shape (R,)
    reorient_before, reorient_after : ndarray, shape (R, n)
    reorient_input : ndarray of int, shape (R,)
        Index into ``problem.input_values`` of the rotation input.
    """

    run: int
    ok: bool
    completed: bool
    times: np.ndarray
    states: np.ndarray
    sample_times: np.ndarray
    samples: np.ndarray
    controls: np.ndarray
    inputs: np.ndarray
    leg: np.ndarray
    step: np.ndarray
    labels: tuple[str, ...]
    reorient_sample: np.ndarray
    reorient_time: np.ndarray
    reorient_duration: np.ndarray
    reorient_before: np.ndarray
    reorient_after: np.ndarray
    reorient_input: np.ndarray

    @property
    def reorientations(self) -> int:
        return len(self.reorient_sample)


@dataclass(frozen=True)
class SimulationResult:
    """Outcome of :func:`simulate` (a result, also when checks failed).

    Attributes
    ----------
    success : bool
        No violation on any run.
    status : str
        ``ok``, ``violations`` or ``no_controller`` (a route of the mission
        has no controller; nothing was simulated).
    message : str
        Summary; names the run, route, step and state of the first violation.
    counts : SimulationCounts
    runs : tuple of RunTrace
    violations : tuple of Violation
    mission : tuple of str
        Route name of each leg.
    leg_steps : tuple of int
        Steps of each leg.
    prefix_legs : int
        Legs of the prefix part (``len(plan.prefix)``); each later cycle has
        ``len(plan.suffix)`` legs.
    prefix, suffix : tuple of str
        The plan's lasso.
    formula : str
    seed, cycles : int
    tau, dense_dt : float
        ``dense_dt`` is the integration step actually used (``tau / substeps``).
    valid_set : str
    intersample : bool
    state_names, input_names : tuple of str
    seconds : float
    """

    success: bool
    status: str
    message: str
    counts: SimulationCounts
    runs: tuple[RunTrace, ...]
    violations: tuple[Violation, ...]
    mission: tuple[str, ...]
    leg_steps: tuple[int, ...]
    prefix_legs: int
    prefix: tuple[str, ...]
    suffix: tuple[str, ...]
    formula: str
    seed: int
    cycles: int
    tau: float
    dense_dt: float
    valid_set: str
    intersample: bool
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    seconds: float = 0.0

    @property
    def prefix_steps(self) -> int:
        """Samples (letters) of the prefix part of the word."""
        return int(sum(self.leg_steps[: self.prefix_legs]))

    @property
    def loop_steps(self) -> int:
        """Samples (letters) of one suffix cycle."""
        return int(sum(self.leg_steps[self.prefix_legs: self.prefix_legs + len(self.suffix)]))

    @property
    def sample_leg(self) -> np.ndarray:
        """Mission leg of each sample, shape (K+1,)."""
        return _sample_index(self.leg_steps)[0]

    @property
    def sample_step(self) -> np.ndarray:
        """Step within its route of each sample, shape (K+1,)."""
        return _sample_index(self.leg_steps)[1]

    def to_payload(self) -> dict[str, Any]:
        """The ``sim.h5`` tree (see the layout in docs/artifacts.md)."""
        n = len(self.state_names)
        v = self.violations
        tree: dict[str, Any] = {
            "simulation": {
                "encoding-type": "hierlt.sim.summary", "success": bool(self.success),
                "status": self.status, "message": self.message, "formula": self.formula,
                "seed": int(self.seed), "cycles": int(self.cycles), "runs": len(self.runs),
                "tau": float(self.tau), "dense_dt": float(self.dense_dt),
                "valid_set": self.valid_set, "intersample": bool(self.intersample),
                "state_names": list(self.state_names), "input_names": list(self.input_names),
                "seconds": float(self.seconds),
            },
            "mission": {
                "encoding-type": "hierlt.sim.mission",
                "routes": _strs(self.mission),
                "leg_steps": np.array(self.leg_steps, dtype=np.int64),
                "prefix_legs": int(self.prefix_legs),
                "prefix": list(self.prefix), "suffix": list(self.suffix),
                "sample_leg": self.sample_leg, "sample_step": self.sample_step,
            },
            "counts": {"encoding-type": "hierlt.sim.counts", **self.counts.as_dict()},
            "violations": {
                "encoding-type": "hierlt.sim.violations",
                "run": np.array([x.run for x in v], dtype=np.int64),
                "kind": _strs(x.kind for x in v),
                "leg": np.array([x.leg for x in v], dtype=np.int64),
                "route": _strs(x.route for x in v),
                "step": np.array([x.step for x in v], dtype=np.int64),
                "time": np.array([x.time for x in v], dtype=float),
                "state": np.array([x.state for x in v], dtype=float).reshape(len(v), n),
                "message": _strs(x.message for x in v),
            },
            "runs": {"encoding-type": "hierlt.sim.runs"},
        }
        for r in self.runs:
            tree["runs"][f"{r.run:04d}"] = {
                "encoding-type": "hierlt.sim.run", "run": int(r.run), "ok": bool(r.ok),
                "completed": bool(r.completed),
                "times": r.times, "states": r.states,
                "sample_times": r.sample_times, "samples": r.samples,
                "controls": r.controls.astype(np.int64), "inputs": r.inputs,
                "leg": r.leg.astype(np.int64), "step": r.step.astype(np.int64),
                "labels": _strs(r.labels),
                "reorient": {
                    "encoding-type": "hierlt.sim.reorient",
                    "sample": r.reorient_sample.astype(np.int64), "time": r.reorient_time,
                    "duration": r.reorient_duration, "before": r.reorient_before,
                    "after": r.reorient_after, "input": r.reorient_input.astype(np.int64),
                },
            }
        return tree

    @classmethod
    def from_payload(cls, tree: Mapping[str, Any]) -> SimulationResult:
        """Rebuild a result from a ``sim.h5`` payload tree."""
        s, m = tree["simulation"], tree["mission"]
        n = len(s["state_names"])
        names = {f.name for f in fields(SimulationCounts)}
        counts = SimulationCounts(**{k: int(v) for k, v in tree["counts"].items() if k in names})
        vt = tree["violations"]
        states = np.asarray(vt["state"], float).reshape(-1, n)
        violations = tuple(
            Violation(int(vt["run"][i]), str(vt["kind"][i]), int(vt["leg"][i]),
                      str(vt["route"][i]), int(vt["step"][i]), float(vt["time"][i]),
                      states[i], str(vt["message"][i]))
            for i in range(len(vt["run"])))
        runs = []
        for key in sorted(k for k, g in tree["runs"].items() if isinstance(g, Mapping)):
            g = tree["runs"][key]
            ro = g["reorient"]
            runs.append(RunTrace(
                int(g["run"]), bool(g["ok"]), bool(g["completed"]),
                np.asarray(g["times"], float), np.asarray(g["states"], float).reshape(-1, n),
                np.asarray(g["sample_times"], float),
                np.asarray(g["samples"], float).reshape(-1, n),
                np.asarray(g["controls"], np.int64),
                np.asarray(g["inputs"], float).reshape(len(g["controls"]), -1),
                np.asarray(g["leg"], np.int64), np.asarray(g["step"], np.int64),
                tuple(str(x) for x in g["labels"]),
                np.asarray(ro["sample"], np.int64), np.asarray(ro["time"], float),
                np.asarray(ro["duration"], float),
                np.asarray(ro["before"], float).reshape(-1, n),
                np.asarray(ro["after"], float).reshape(-1, n),
                np.asarray(ro["input"], np.int64)))
        return cls(bool(s["success"]), str(s["status"]), str(s["message"]), counts, tuple(runs),
                   violations, tuple(str(x) for x in m["routes"]),
                   tuple(int(x) for x in m["leg_steps"]), int(m["prefix_legs"]),
                   tuple(m["prefix"]), tuple(m["suffix"]), str(s["formula"]), int(s["seed"]),
                   int(s["cycles"]), float(s["tau"]), float(s["dense_dt"]), str(s["valid_set"]),
                   bool(s["intersample"]), tuple(s["state_names"]), tuple(s["input_names"]),
                   float(s.get("seconds", 0.0)))


def _strs(values: Any) -> np.ndarray:
    return np.array([str(v) for v in values], dtype=object)


def _sample_index(leg_steps: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    legs = [np.full(r, i, dtype=np.int64) for i, r in enumerate(leg_steps)]
    steps = [np.arange(r, dtype=np.int64) for r in leg_steps]
    last = len(leg_steps) - 1
    return (np.concatenate(legs + [np.array([last])]),
            np.concatenate(steps + [np.array([leg_steps[-1] if leg_steps else 0])]))


# ---------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------

class _Geometry:
    """Workspace tests: Z, obstacles (open boxes), cells and regions (closed)."""

    def __init__(self, problem: Problem) -> None:
        ws = problem.workspace
        self.axes = np.array(ws.axes, dtype=np.int64)
        self.lower = np.array(ws.lower, float)
        self.size = ws.cell_size
        self.cells = np.array(ws.cells, dtype=np.int64)
        self.blocked = ~ws.free_mask()
        self.ws_periodic = problem.periodic[self.axes]
        self.z_lo, self.z_hi = problem.state_lower, problem.state_upper
        self.bounded = ~problem.periodic
        self.z_tol = _TOL * (self.z_hi - self.z_lo)
        self.regions = ws.regions

    def in_z(self, z: np.ndarray) -> np.ndarray:
        """(..., n) -> (...,) True inside Z (closed, non-periodic dimensions)."""
        b = self.bounded
        return ((z[..., b] >= self.z_lo[b] - self.z_tol[b])
                & (z[..., b] <= self.z_hi[b] + self.z_tol[b])).all(axis=-1)

    def in_cell(self, z: np.ndarray, cell: Sequence[int]) -> np.ndarray:
        """(..., n) -> (...,) True inside the closed cell."""
        lo = self.lower + np.asarray(cell) * self.size
        w = z[..., self.axes]
        tol = _TOL * self.size
        return ((w >= lo - tol) & (w <= lo + self.size + tol)).all(axis=-1)

    def in_obstacle(self, z: np.ndarray) -> np.ndarray:
        """(..., n) -> (...,) True inside an obstacle's open box (shrunk by the tolerance)."""
        rel = (z[..., self.axes] - self.lower) / self.size
        idx = np.floor(rel).astype(np.int64)
        frac = rel - idx
        idx = self._wrap_idx(idx)
        inside = ((idx >= 0) & (idx < self.cells)).all(axis=-1)
        hit = np.zeros(inside.shape, dtype=bool)
        if inside.any() and self.blocked.any():
            sel = idx[inside]
            hit[inside] = self.blocked[tuple(sel.T)]
        return hit & ((frac > _TOL) & (frac < 1 - _TOL)).all(axis=-1)

    def _wrap_idx(self, idx: np.ndarray) -> np.ndarray:
        if self.ws_periodic.any():
            idx = np.where(self.ws_periodic, np.mod(idx, self.cells), idx)
        return idx

    def segments_hit(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(S, n) segment ends -> (S,) True where the segment meets an obstacle's open box."""
        p, q = a[:, self.axes], b[:, self.axes]
        if self.ws_periodic.any():  # unwrap the far end on periodic workspace dims
            per = (self.cells * self.size)
            d = q - p
            q = np.where(self.ws_periodic, p + d - per * np.round(d / per), q)
        return segment_hits_obstacle(p, q, self.lower, self.size, self.blocked,
                                     periodic=self.ws_periodic)

    def labels(self, z: np.ndarray) -> list[frozenset[str]]:
        """(K, n) -> one letter per point: regions whose closed cell contains it."""
        member = {name: self.in_cell(z, cell) for name, cell in self.regions}
        return [frozenset(name for name in member if member[name][i]) for i in range(len(z))]


def segment_hits_obstacle(p: np.ndarray, q: np.ndarray, lower: np.ndarray, size: np.ndarray,
                          blocked: np.ndarray, *, periodic: np.ndarray | None = None,
                          tol: float = _TOL) -> np.ndarray:
    """Exact test: does the segment ``[p, q]`` meet the open box of a blocked cell?

    Parameters
    ----------
    p, q : ndarray, shape (S, w)
        Segment ends in workspace coordinates.
    lower, size : ndarray, shape (w,)
        Workspace lower corner and cell size.
    blocked : ndarray of bool, shape ``cells``
        True on obstacle cells.
    periodic : ndarray of bool, shape (w,), optional
        Periodic workspace dimensions (cell indices wrap).
    tol : float
        The open boxes are shrunk by ``tol`` cell sizes (touching is no contact).

    Returns
    -------
    ndarray of bool, shape (S,)
    """
    p, q = np.atleast_2d(np.asarray(p, float)), np.atleast_2d(np.asarray(q, float))
    S, w = p.shape
    hit = np.zeros(S, dtype=bool)
    if S == 0 or not blocked.any():
        return hit
    cells = np.array(blocked.shape, dtype=np.int64)
    periodic = np.zeros(w, dtype=bool) if periodic is None else np.asarray(periodic, bool)
    lo_i = np.floor((np.minimum(p, q) - lower) / size).astype(np.int64)
    hi_i = np.floor((np.maximum(p, q) - lower) / size).astype(np.int64)
    span = (hi_i - lo_i).max(axis=0)
    d = q - p
    for off in itertools.product(*[range(int(s) + 1) for s in span]):
        c = lo_i + np.array(off, dtype=np.int64)
        use = (c <= hi_i).all(axis=1)
        cw = np.where(periodic, np.mod(c, cells), c)
        use &= ((cw >= 0) & (cw < cells)).all(axis=1)
        if not use.any():
            continue
        rows = np.flatnonzero(use)
        rows = rows[blocked[tuple(cw[rows].T)]]
        if len(rows) == 0:
            continue
        blo = lower + (c[rows] + tol) * size
        bhi = lower + (c[rows] + 1 - tol) * size
        pr, dr = p[rows], d[rows]
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (blo - pr) / dr
            t2 = (bhi - pr) / dr
        flat = dr == 0
        inside_flat = (pr > blo) & (pr < bhi)
        tmin = np.where(flat, np.where(inside_flat, -np.inf, np.inf), np.minimum(t1, t2))
        tmax = np.where(flat, np.where(inside_flat, np.inf, -np.inf), np.maximum(t1, t2))
        enter, leave = tmin.max(axis=1), tmax.min(axis=1)
        hit[rows] |= (enter < leave) & (leave > 0) & (enter < 1)
    return hit


def word_violation(formula: str, letters: Sequence[frozenset[str]], prefix_steps: int,
                   loop_steps: int, cycles: int) -> str | None:
    """Check an observed word against the formula on its lasso.

    Parameters
    ----------
    formula : str
    letters : sequence of frozenset of str
        One letter per sample ``0 .. K`` (``K = prefix_steps + cycles * loop_steps``).
    prefix_steps, loop_steps, cycles : int

    Returns
    -------
    str or None
        None if every cycle gives the same letters and the lasso
        ``prefix · cycle^ω`` satisfies the formula; otherwise ``"cycle: ..."``
        or ``"formula: ..."`` saying why.
    """
    from .ltl import holds

    letters = list(letters)
    K = prefix_steps + cycles * loop_steps
    if len(letters) != K + 1:
        raise InputError(f"expected {K + 1} letters, got {len(letters)}")
    pre = letters[:prefix_steps]
    loop = letters[prefix_steps:prefix_steps + loop_steps]
    for c in range(1, cycles):
        other = letters[prefix_steps + c * loop_steps: prefix_steps + (c + 1) * loop_steps]
        if other != loop:
            i = next(i for i, (a, b) in enumerate(zip(loop, other)) if a != b)
            return (f"cycle: cycle {c + 1} differs from cycle 1 at letter {i} "
                    f"({_fmt_letter(other[i])} vs {_fmt_letter(loop[i])})")
    if loop and letters[K] != loop[0]:
        return (f"cycle: the last sample reads {_fmt_letter(letters[K])}, a cycle starts with "
                f"{_fmt_letter(loop[0])}")
    if not holds(formula, pre, loop):
        return (f"formula: the observed lasso {_fmt_word(pre)} ({_fmt_word(loop)})^w violates "
                f"{formula}")
    return None


def _fmt_letter(letter: frozenset[str]) -> str:
    return "{" + ",".join(sorted(letter)) + "}"


def _fmt_word(word: Sequence[frozenset[str]]) -> str:
    return " ".join(_fmt_letter(x) for x in word)


def _fmt_state(z: np.ndarray, names: Sequence[str]) -> str:
    return "(" + ", ".join(f"{n}={v:.6g}" for n, v in zip(names, z)) + ")"


# ---------------------------------------------------------------------------
# The closed loop
# ---------------------------------------------------------------------------

@dataclass
class _Leg:
    name: str
    route: np.ndarray
    steps: list[Any]


@dataclass
class _Acc:
    """Per-run accumulators of a batch."""

    times: list[list[np.ndarray]]
    states: list[list[np.ndarray]]
    reorient: list[list[tuple[int, float, float, np.ndarray, np.ndarray, int]]]
    contact: np.ndarray  # (B,) contact between the samples of the current step
    violations: list[Violation] = field(default_factory=list)
    contacts: int = 0
    intersample_violations: int = 0
    steps: int = 0
    samples_checked: int = 0


class _Loop:
    """The closed loop of one problem and mission; :meth:`batch` simulates some runs."""

    def __init__(self, problem: Problem, legs: list[_Leg], substeps: int,
                 max_reorient: float) -> None:
        from .dynamics import Dynamics

        self.problem = problem
        self.legs = legs
        self.dyn = Dynamics.from_expressions(problem.state_names, problem.input_names,
                                             problem.disturbance_names, dict(problem.dynamics))
        self.geo = _Geometry(problem)
        self.n = len(problem.state)
        self.inputs = problem.input_values
        self.dlo, self.dhi = problem.d_lower, problem.d_upper
        self.N = substeps
        self.h = problem.tau / substeps
        self.periodic = problem.periodic
        self.z_lo, self.z_hi = problem.state_lower, problem.state_upper
        self.period = np.where(self.periodic, self.z_hi - self.z_lo, np.inf)
        cfg = problem.synthesis
        self.projection = cfg.valid_set == "projection"
        self.intersample = cfg.intersample
        self.max_reorient = max_reorient
        self.other = np.array([i for i in range(self.n) if i not in problem.workspace.axes],
                              dtype=np.int64)
        # re-orientation: candidate inputs and fixed disturbance components
        names = list(problem.input_names)
        cand = np.ones(len(self.inputs), dtype=bool)
        for name, value in cfg.reorient_input:
            cand &= np.isclose(self.inputs[:, names.index(name)], value)
        self.rot_inputs = np.flatnonzero(cand)
        dnames = list(problem.disturbance_names)
        self.d_fix = np.zeros(len(dnames), dtype=bool)
        self.d_val = np.zeros(len(dnames))
        for name, value in cfg.reorient_disturbance:
            self.d_fix[dnames.index(name)] = True
            self.d_val[dnames.index(name)] = value
        self._cols: dict[int, tuple[Any, np.ndarray, np.ndarray, np.ndarray]] = {}
        # the lasso (set by simulate)
        self.prefix_steps, self.loop_steps, self.cycles = 0, 0, 1
        self.planned: tuple[tuple[frozenset[str], ...], tuple[frozenset[str], ...]] | None = None
        if self.projection and len(self.other) and len(self.rot_inputs) == 0:
            raise InputError("synthesis.reorient.input matches no input of U_a; the "
                             "re-orientation needs one")

    # -- numerics ---------------------------------------------------------------
    def wrap(self, z: np.ndarray) -> np.ndarray:
        if self.periodic.any():
            p = self.periodic
            z = z.copy()
            z[..., p] = self.z_lo[p] + np.mod(z[..., p] - self.z_lo[p], self.period[p])
        return z

    def rk4(self, z: np.ndarray, u: np.ndarray, d: np.ndarray, h: Any) -> np.ndarray:
        f = self.dyn.f
        k1 = f(z, u, d)
        k2 = f(z + 0.5 * h * k1, u, d)
        k3 = f(z + 0.5 * h * k2, u, d)
        k4 = f(z + h * k3, u, d)
        return z + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)

    def wrapdiff(self, a: np.ndarray) -> np.ndarray:
        """Differences with periodic components folded into [-P/2, P/2)."""
        p = self.periodic
        if not p.any():
            return a
        a = a.copy()
        P = self.period[p]
        a[..., p] = np.mod(a[..., p] + P / 2, P) - P / 2
        return a

    # -- symbols ----------------------------------------------------------------
    def _columns(self, step: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A step's symbol bounds as contiguous columns (n, N) and its closed-box tolerance (n,)."""
        key = id(step)
        if key not in self._cols:
            tol = _TOL * (step.upper - step.lower).max(axis=0)
            self._cols[key] = (step, np.ascontiguousarray(step.lower.T),
                               np.ascontiguousarray(step.upper.T), tol)
        return self._cols[key][1:]

    def _tol(self, step: Any) -> np.ndarray:
        return self._columns(step)[2]

    def _inside(self, step: Any, z: np.ndarray, dims: Any = None) -> np.ndarray:
        """Indices of the symbols of ``step`` whose closed box contains ``z`` (along ``dims``)."""
        lo, hi, tol = self._columns(step)
        dims = range(self.n) if dims is None else dims
        idx = None
        for d in dims:
            a, b, x = lo[d] - tol[d], hi[d] + tol[d], z[d]
            if idx is None:
                idx = np.flatnonzero((a <= x) & (x <= b))
            else:
                idx = idx[(a[idx] <= x) & (x <= b[idx])]
        return idx if idx is not None else np.arange(len(step.valid))

    # -- one batch --------------------------------------------------------------
    def batch(self, run_ids: Sequence[int], initial: np.ndarray | None,
              seed: int) -> tuple[list[RunTrace], list[Violation], dict[str, int]]:
        B, n = len(run_ids), self.n
        gens = [np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(r),)))
                for r in run_ids]
        first = self.legs[0].route[0]
        z = np.empty((B, n))
        clo, chi = self.problem.workspace.cell_box(first)
        box_lo, box_hi = self.z_lo.copy(), self.z_hi.copy()
        box_lo[self.geo.axes], box_hi[self.geo.axes] = clo, chi
        for b, g in enumerate(gens):
            z[b] = initial[b] if initial is not None else box_lo + (box_hi - box_lo) * g.random(n)
        z = self.wrap(z)
        t = np.zeros(B)
        alive = np.ones(B, dtype=bool)
        ok = np.ones(B, dtype=bool)
        K = sum(len(leg.steps) for leg in self.legs)
        samples = np.full((B, K + 1, n), np.nan)
        sample_t = np.full((B, K + 1), np.nan)
        controls = np.full((B, K), -1, dtype=np.int64)
        acc = _Acc([[np.zeros(1)] for _ in range(B)], [[z[b:b + 1].copy()] for b in range(B)],
                   [[] for _ in range(B)], np.zeros(B, dtype=bool))
        names = self.problem.state_names

        def violate(b: int, kind: str, li: int, k: int, why: str) -> None:
            leg = self.legs[li]
            msg = (f"run {run_ids[b]}, route {leg.name} (leg {li}), step {k}, t={t[b]:.4g}: "
                   f"state {_fmt_state(z[b], names)} {why}")
            acc.violations.append(Violation(int(run_ids[b]), kind, li, leg.name, k, float(t[b]),
                                            z[b].copy(), msg))
            ok[b] = False
            if kind in _STOPPING:
                alive[b] = False

        def measure(j: int, li: int, k: int) -> None:
            cell = self.legs[li].route[k]
            for b in np.flatnonzero(alive).tolist():
                samples[b, j], sample_t[b, j] = z[b], t[b]
                acc.samples_checked += 1
                if not self.geo.in_z(z[b]):
                    violate(b, "left_state_space", li, k, "is outside the state space Z")
                elif self.geo.in_obstacle(z[b]):
                    violate(b, "obstacle", li, k, "is inside an obstacle")
                elif not self.geo.in_cell(z[b], cell):
                    violate(b, "left_cell", li, k, f"is not in cell {list(map(int, cell))} "
                                                   f"(sigma_{k} of the route)")

        j = 0
        for li, leg in enumerate(self.legs):
            for k, step in enumerate(leg.steps):
                measure(j, li, k)
                ctrl = np.full(B, -1, dtype=np.int64)
                rot: list[tuple[int, np.ndarray]] = []
                for b in np.flatnonzero(alive).tolist():
                    inside = self._inside(step, z[b])
                    good = inside[step.valid[inside]]
                    if len(good):
                        ctrl[b] = step.control[good[0]]
                        continue
                    if not self.projection or len(self.other) == 0:
                        violate(b, "no_valid_symbol", li, k,
                                "is in no valid symbol" if len(inside) else "is in no symbol")
                        continue
                    over = self._inside(step, z[b], self.geo.axes)
                    over = over[step.valid[over]]
                    if len(over) == 0:
                        violate(b, "no_valid_symbol", li, k,
                                "has no valid symbol over its workspace position")
                        continue
                    rot.append((b, over))
                acc.contact[:] = False
                if rot:
                    self._reorient(rot, step, z, t, ctrl, gens, acc, j, li, k, violate)
                act = np.flatnonzero(alive & (ctrl >= 0))
                controls[act, j] = ctrl[act]
                if len(act):
                    self._control(act, ctrl[act], z, t, gens, acc)
                acc.steps += len(act)
                j += 1
                for b in np.flatnonzero(acc.contact).tolist():
                    acc.contacts += 1
                    if self.intersample:
                        acc.intersample_violations += 1
                        violate(b, "intersample", li, k, "ends a step whose trajectory entered "
                                                         "an obstacle or left Z between samples")
        measure(K, len(self.legs) - 1, len(self.legs[-1].steps))
        return self._finish(run_ids, ok, alive, samples, sample_t, controls, acc)

    def _dense_check(self, pts: np.ndarray, *, ends: bool = True) -> np.ndarray:
        """(T, m, n) dense points of m runs -> (m,) True where a point or a chord makes contact.

        With ``ends=False`` the first and last points (sampling instants, checked
        there) are left out of the point test; every chord is tested.
        """
        T, m, _ = pts.shape
        inner = pts if ends else pts[1:-1]
        bad = (~self.geo.in_z(inner) | self.geo.in_obstacle(inner)).any(axis=0)
        if T > 1:
            a = pts[:-1].reshape(-1, self.n)
            b = pts[1:].reshape(-1, self.n)
            bad |= self.geo.segments_hit(a, b).reshape(T - 1, m).any(axis=0)
        return bad

    def _control(self, act: np.ndarray, ctrl: np.ndarray, z: np.ndarray, t: np.ndarray,
                 gens: list[np.random.Generator], acc: _Acc) -> None:
        N, m = self.N, len(act)
        D = np.empty((N, m, len(self.dlo)))
        for i, b in enumerate(act):
            D[:, i] = disturbance_signal(gens[b], self.dlo, self.dhi, N).values
        u = self.inputs[ctrl]
        pts = np.empty((N + 1, m, self.n))
        pts[0] = zz = z[act]
        for s in range(N):
            zz = self.wrap(self.rk4(zz, u, D[s], self.h))
            pts[s + 1] = zz
        z[act] = zz
        times = t[act][None, :] + self.h * np.arange(1, N + 1)[:, None]
        t[act] += self.problem.tau
        for i, b in enumerate(act):
            acc.times[b].append(times[:, i])
            acc.states[b].append(pts[1:, i])
        acc.contact[act] |= self._dense_check(pts, ends=False)

    # -- re-orientation -----------------------------------------------------------
    def _aim(self, z: np.ndarray, step: Any, over: np.ndarray
             ) -> tuple[int, np.ndarray, int] | None:
        """Nearest valid symbol over z, the direction to its centre, and the best input."""
        o = self.other
        lo, hi = step.lower[over][:, o], step.upper[over][:, o]
        centre = (lo + hi) / 2
        zo = z[o]
        per = self.periodic[o]
        # distance from zo to each box along o (periodic: shorter way to the box)
        half = (hi - lo) / 2
        delta = centre - zo
        P = self.period[o]
        delta = np.where(per, np.mod(delta + P / 2, P) - P / 2, delta)
        dist = np.maximum(np.abs(delta) - half, 0.0)
        best = int(np.argmin(np.linalg.norm(dist, axis=1)))
        direction = delta[best]
        norm = np.linalg.norm(direction)
        if norm == 0:
            return None
        dnom = np.where(self.d_fix, self.d_val, (self.dlo + self.dhi) / 2)
        cand = self.rot_inputs
        vel = self.dyn.f(np.broadcast_to(z, (len(cand), self.n)), self.inputs[cand],
                         np.broadcast_to(dnom, (len(cand), len(dnom))))[:, o]
        score = vel @ direction / norm
        i = int(np.argmax(score))
        if score[i] <= 0:
            return None
        return int(over[best]), direction, int(cand[i])

    def _reorient(self, rot: list[tuple[int, np.ndarray]], step: Any, z: np.ndarray,
                  t: np.ndarray, ctrl: np.ndarray, gens: list[np.random.Generator], acc: _Acc,
                  j: int, li: int, k: int, violate: Callable[..., None]) -> None:
        o = self.other
        runs, target, aim, uidx, over = [], [], [], [], {}
        for b, cand in rot:
            a = self._aim(z[b], step, cand)
            if a is None:
                violate(b, "reorient_failed", li, k, "cannot be re-oriented toward a valid "
                                                     "symbol with the re-orientation inputs")
                continue
            runs.append(b)
            target.append(a[0])
            aim.append(a[1])
            uidx.append(a[2])
            over[b] = cand
        if not runs:
            return
        runs_a = np.array(runs)
        tgt = np.array(target)
        aim_a = np.array(aim)
        u_a = np.array(uidx)
        start_z, start_t = z[runs_a].copy(), t[runs_a].copy()
        signals: dict[int, tuple[np.ndarray, int]] = {}
        active = np.ones(len(runs_a), dtype=bool)
        done_at = np.full(len(runs_a), np.nan)
        pts: list[list[np.ndarray]] = [[] for _ in runs_a]
        tms: list[list[float]] = [[] for _ in runs_a]
        elapsed = 0.0
        while active.any() and elapsed < self.max_reorient:
            ia = np.flatnonzero(active)
            bs = runs_a[ia]
            d = np.empty((len(ia), len(self.dlo)))
            for r, (i, b) in enumerate(zip(ia.tolist(), bs.tolist())):
                entry = signals.get(int(i))
                if entry is None or entry[1] >= self.N:
                    sig = disturbance_signal(gens[b], self.dlo, self.dhi, self.N).values
                    sig, pos = np.where(self.d_fix, self.d_val, sig), 0
                else:
                    sig, pos = entry
                d[r] = sig[pos]
                signals[int(i)] = (sig, pos + 1)
            z0 = z[bs]
            u = self.inputs[u_a[ia]]
            z1 = self.wrap(self.rk4(z0, u, d, self.h))
            lo, hi = step.lower[tgt[ia]], step.upper[tgt[ia]]
            centre = (lo + hi) / 2
            tol = self._tol(step)
            entered = ((z1 >= lo - tol) & (z1 <= hi + tol)).all(axis=1)
            ahead = (self.wrapdiff(centre - z1)[:, o] * aim_a[ia]).sum(axis=1)
            crossed = ~entered & (ahead <= 0)
            step_t = np.full(len(ia), self.h)
            if crossed.any():  # stepped over the target: bisect for the centre crossing
                c = np.flatnonzero(crossed)
                s_lo, s_hi = np.zeros(len(c)), np.full(len(c), self.h)
                for _ in range(_BISECT):
                    mid = (s_lo + s_hi) / 2
                    zm = self.rk4(z0[c], u[c], d[c], mid[:, None])
                    past = (self.wrapdiff(centre[c] - zm)[:, o] * aim_a[ia[c]]).sum(axis=1) <= 0
                    s_hi = np.where(past, mid, s_hi)
                    s_lo = np.where(past, s_lo, mid)
                zc = self.wrap(self.rk4(z0[c], u[c], d[c], s_hi[:, None]))
                z1[c] = zc
                step_t[c] = s_hi
                entered[c] = ((zc >= lo[c] - tol) & (zc <= hi[c] + tol)).all(axis=1)
            tnew = t[bs] + step_t
            seg = np.stack([z0, z1])
            acc.contact[bs] |= self._dense_check(seg)
            z[bs], t[bs] = z1, tnew
            for r, i in enumerate(ia.tolist()):
                pts[i].append(z1[r])
                tms[i].append(float(tnew[r]))
            elapsed += self.h
            for r in np.flatnonzero(entered).tolist():
                active[ia[r]] = False
                done_at[ia[r]] = tnew[r] - start_t[ia[r]]
            for r in np.flatnonzero(crossed & ~entered).tolist():  # drifted off: aim again
                i = int(ia[r])
                b = int(runs_a[i])
                a = self._aim(z[b], step, over[b])
                if a is None:
                    active[i] = False
                else:
                    tgt[i], aim_a[i], u_a[i] = a
        for i, b in enumerate(runs_a.tolist()):
            if pts[i]:
                acc.times[b].append(np.array(tms[i]))
                acc.states[b].append(np.array(pts[i]))
            if np.isnan(done_at[i]):
                violate(b, "reorient_failed", li, k,
                        f"did not reach a valid symbol within {self.max_reorient:g} s of rotation "
                        f"(started at {_fmt_state(start_z[i], self.problem.state_names)})")
                continue
            good = self._inside(step, z[b])
            good = good[step.valid[good]]
            if len(good) == 0:  # cannot happen: the target is valid and contains z
                violate(b, "reorient_failed", li, k, "ended the rotation in no valid symbol")
                continue
            ctrl[b] = step.control[good[0]]
            acc.reorient[b].append((j, float(start_t[i]), float(done_at[i]), start_z[i],
                                    z[b].copy(), int(u_a[i])))

    # -- results ------------------------------------------------------------------
    def _finish(self, run_ids: Sequence[int], ok: np.ndarray, alive: np.ndarray,
                samples: np.ndarray, sample_t: np.ndarray, controls: np.ndarray, acc: _Acc
                ) -> tuple[list[RunTrace], list[Violation], dict[str, int]]:
        n, p = self.n, self.inputs.shape[1]
        leg_steps = [len(leg.steps) for leg in self.legs]
        sleg, sstep = _sample_index(leg_steps)
        traces = []
        stats = {"word_differs": 0, "formula_checked": 0}
        for b, run in enumerate(run_ids):
            letters: list[frozenset[str]] | None = None
            if alive[b]:
                letters = self.geo.labels(samples[b])
                stats["formula_checked"] += 1
                why = word_violation(self.problem.spec.formula, letters, self.prefix_steps,
                                     self.loop_steps, self.cycles)
                if why is not None:
                    kind = "cycle_mismatch" if why.startswith("cycle") else "formula"
                    acc.violations.append(Violation(int(run), kind, -1, "", -1,
                                                    float(sample_t[b, -1]), samples[b, -1].copy(),
                                                    f"run {run}: {why.split(': ', 1)[1]}"))
                    ok[b] = False
                if self.planned is not None and (
                        tuple(letters[:self.prefix_steps]) != self.planned[0]
                        or tuple(letters[self.prefix_steps:self.prefix_steps + self.loop_steps])
                        != self.planned[1]):
                    stats["word_differs"] += 1
            if letters is None:  # stopped: label the samples it reached, '?' after
                reached = ~np.isnan(samples[b]).any(axis=1)
                letters = self.geo.labels(np.where(reached[:, None], samples[b], 0.0))
                labels = tuple(",".join(sorted(x)) if r else "?" for x, r in zip(letters, reached))
            else:
                labels = tuple(",".join(sorted(x)) for x in letters)
            c = controls[b]
            inputs = np.where((c >= 0)[:, None], self.inputs[np.maximum(c, 0)], np.nan)
            ro = acc.reorient[b]
            traces.append(RunTrace(
                int(run), bool(ok[b]), bool(alive[b]),
                np.concatenate(acc.times[b]), np.concatenate(acc.states[b]).reshape(-1, n),
                sample_t[b], samples[b], c, inputs.reshape(-1, p), sleg.copy(), sstep.copy(),
                labels,
                np.array([x[0] for x in ro], dtype=np.int64),
                np.array([x[1] for x in ro], dtype=float),
                np.array([x[2] for x in ro], dtype=float),
                np.array([x[3] for x in ro], dtype=float).reshape(-1, n),
                np.array([x[4] for x in ro], dtype=float).reshape(-1, n),
                np.array([x[5] for x in ro], dtype=np.int64)))
        stats.update(steps=acc.steps, samples_checked=acc.samples_checked,
                     intersample_contacts=acc.contacts,
                     intersample_violations=acc.intersample_violations)
        return traces, acc.violations, stats


def _mission(plan: Any, cycles: int) -> tuple[list[str], int]:
    from .synthesis import route_name

    path = tuple(plan.prefix) + tuple(plan.suffix) * cycles + tuple(plan.suffix[:1])
    return [route_name(ab) for ab in zip(path, path[1:])], len(plan.prefix)


def simulate(problem: Problem, plan: Any, routes: Any, synth: Any, *, runs: int | None = None,
             seed: int | None = None, cycles: int | None = None,
             initial: np.ndarray | None = None, dense_dt: float | None = None,
             max_reorient: float | None = None, batch: int = 64,
             progress: Callable[[int, int], None] | None = None) -> SimulationResult:
    """Simulate the closed loop of the true system along the plan's lasso.

    Parameters
    ----------
    problem : Problem
    plan : Plan
        The lasso ``prefix · suffix^ω`` (a ``PlanResult`` is accepted too).
    routes : RouteSet
        One route per pair of the plan.
    synth : SynthesisResult
        The controllers of those routes.
    runs : int, optional
        Number of runs (default ``simulation.runs``).
    seed : int, optional
        Seed of the random streams (default ``simulation.seed``).
    cycles : int, optional
        Laps of the suffix (default ``simulation.cycles``).
    initial : ndarray, shape (n,) or (runs, n), optional
        Initial state(s); by default uniform in the start cell times the full
        range of the other dimensions.
    dense_dt : float, optional
        Integration step and resolution of the intersample check (default
        ``tau / 100``; rounded down so that ``tau`` is a whole number of steps).
    max_reorient : float, optional
        Longest re-orientation before it counts as failed (default ``10 * tau``).
    batch : int
        Runs integrated together (results do not depend on it).
    progress : callable, optional
        ``progress(done_runs, total_runs)`` after every batch.

    Returns
    -------
    SimulationResult
        ``success`` is False on any violation (see :mod:`hierlt.simulation`).

    Raises
    ------
    InputError
        Bad options, a route of the mission missing from ``routes`` or
        ``synth``, or routes that do not chain.
    """
    t0 = time.perf_counter()
    plan = getattr(plan, "plan", plan)
    sim = problem.simulation
    runs = sim.runs if runs is None else runs
    seed = sim.seed if seed is None else seed
    cycles = sim.cycles if cycles is None else cycles
    for name, v in (("runs", runs), ("cycles", cycles), ("batch", batch)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
            raise InputError(f"{name} must be an integer >= 1, got {v!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InputError(f"seed must be an integer >= 0, got {seed!r}")
    tau = problem.tau
    dense_dt = tau / 100 if dense_dt is None else dense_dt
    if not (isinstance(dense_dt, int | float) and math.isfinite(dense_dt) and 0 < dense_dt <= tau):
        raise InputError(f"dense_dt must be in (0, tau = {tau:g}], got {dense_dt!r}")
    substeps = max(1, math.ceil(tau / dense_dt - 1e-9))
    max_reorient = 10 * tau if max_reorient is None else float(max_reorient)
    if not (math.isfinite(max_reorient) and max_reorient > 0):
        raise InputError(f"max_reorient must be > 0, got {max_reorient!r}")
    n = len(problem.state)
    if initial is not None:
        initial = np.asarray(initial, dtype=float)
        if initial.shape == (n,):
            initial = np.broadcast_to(initial, (runs, n))
        if initial.shape != (runs, n) or not np.isfinite(initial).all():
            raise InputError(f"initial must be a finite array of shape ({n},) or ({runs}, {n}), "
                             f"got shape {initial.shape}")

    names, prefix_legs = _mission(plan, cycles)
    legs: list[_Leg] = []
    for name in dict.fromkeys(names):
        if name not in routes.routes:
            raise InputError(f"the plan's route {name} is not in the route set")
        if name not in synth.routes:
            raise InputError(f"the plan's route {name} has no synthesis result")
    common: dict[str, Any] = dict(mission=tuple(names), prefix_legs=prefix_legs, prefix=tuple(plan.prefix),
                  suffix=tuple(plan.suffix), formula=problem.spec.formula, seed=int(seed),
                  cycles=int(cycles), tau=tau, dense_dt=tau / substeps,
                  valid_set=problem.synthesis.valid_set, intersample=problem.synthesis.intersample,
                  state_names=problem.state_names, input_names=problem.input_names)
    failed = [name for name in dict.fromkeys(names) if not synth.routes[name].success]
    if failed:
        msg = (f"no controller for route {', '.join(failed)} "
               f"({synth.routes[failed[0]].status}: {synth.routes[failed[0]].message})")
        return SimulationResult(False, "no_controller", msg, SimulationCounts(runs=0), (), (),
                                leg_steps=tuple(len(synth.routes[x].steps) for x in names),
                                seconds=time.perf_counter() - t0, **common)
    for name in names:
        res = synth.routes[name]
        legs.append(_Leg(name, np.asarray(res.route, dtype=np.int64), list(res.steps)))
        if len(res.steps) != len(res.route) - 1:
            raise InputError(f"route {name}: {len(res.steps)} step controllers for "
                             f"{len(res.route) - 1} steps")
    for a, b in zip(legs, legs[1:]):
        if not np.array_equal(a.route[-1], b.route[0]):
            raise InputError(f"routes {a.name} and {b.name} do not chain: {a.route[-1].tolist()} "
                             f"!= {b.route[0].tolist()}")

    loop = _Loop(problem, legs, substeps, max_reorient)
    leg_steps = tuple(len(leg.steps) for leg in legs)
    loop.prefix_steps = int(sum(leg_steps[:prefix_legs]))
    loop.loop_steps = int(sum(leg_steps[prefix_legs:prefix_legs + len(plan.suffix)]))
    loop.cycles = int(cycles)
    try:
        from .planning import observed_word

        # the synthesized routes: plan revision may have replaced a shortest route
        loop.planned = observed_word(plan, {tuple(n.split("->")): tuple(map(tuple, r.route.tolist()))
                                            for n, r in synth.routes.items()})
    except Exception:  # noqa: BLE001 - information only
        loop.planned = None
    log.info("simulating %d runs of %d legs (%d steps, %d substeps per step)", runs, len(legs),
             sum(leg_steps), substeps)
    traces: list[RunTrace] = []
    violations: list[Violation] = []
    stats: dict[str, int] = {}
    for start in range(0, runs, batch):
        ids = list(range(start, min(start + batch, runs)))
        tr, vi, st = loop.batch(ids, None if initial is None else initial[ids], int(seed))
        traces += tr
        violations += vi
        for key, val in st.items():
            stats[key] = stats.get(key, 0) + val
        if progress is not None:
            progress(len(traces), runs)
        log.debug("simulated %d/%d runs", len(traces), runs)
    kinds = {k: sum(1 for v in violations if v.kind == k) for k in VIOLATION_KINDS}
    counts = SimulationCounts(
        runs=runs, runs_ok=sum(tr.ok for tr in traces),
        runs_completed=sum(tr.completed for tr in traces), steps=stats.get("steps", 0),
        samples_checked=stats.get("samples_checked", 0), left_cell=kinds["left_cell"],
        left_state_space=kinds["left_state_space"], obstacle=kinds["obstacle"],
        no_valid_symbol=kinds["no_valid_symbol"],
        reorientations=sum(tr.reorientations for tr in traces),
        reorient_failed=kinds["reorient_failed"],
        intersample_contacts=stats.get("intersample_contacts", 0),
        intersample_violations=stats.get("intersample_violations", 0),
        formula_checked=stats.get("formula_checked", 0), formula_violations=kinds["formula"],
        cycle_mismatch=kinds["cycle_mismatch"], word_differs=stats.get("word_differs", 0))
    violations.sort(key=lambda v: (v.run, v.time))
    if violations:
        first = violations[0]
        msg = (f"{counts.violations} violation(s) on {runs - counts.runs_ok} of {runs} runs; "
               f"first: {first.message}")
        status = "violations"
    else:
        msg = (f"{runs} runs, {counts.steps} steps, {counts.reorientations} re-orientations: "
               f"every run followed its routes and satisfied {problem.spec.formula}")
        if counts.intersample_contacts:
            msg += (f" ({counts.intersample_contacts} intersample contact(s); "
                    f"synthesis.intersample is off)")
        status = "ok"
    log.info(msg)
    return SimulationResult(not violations, status, msg, counts, tuple(traces), tuple(violations),
                            leg_steps=leg_steps, seconds=time.perf_counter() - t0, **common)
