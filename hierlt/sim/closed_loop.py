"""The closed loop: the controller of Lemma 5 / Corollary 6 on the true ODE (Section VI-B).

:class:`_Loop` simulates a batch of runs of one mission (built by
:func:`hierlt.sim.simulate`): one problem's numerics (RK4 on a fixed grid),
the symbol look-up, the re-orientation of ``valid_set: projection`` (the
paper's V_2D) and the per-sample checks. The step and the checks are
described in :mod:`hierlt.sim`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError
from ..problem import Problem
from ..synth.partition import step_box
from ..synth.steps import route_steps, source_pads
from .checks import _TOL, _fmt_state, _Geometry
from .disturbance import disturbance_signal
from .kernel import ENTERED, NOISE, PASSED, SIGNAL, Rotation, problem_kernels
from .result import RunTrace, Violation
from .sensor import Adversary, NoiseStream, worst_measurement
from .words import _Acc, _Results

__all__: list[str] = []  # internal: the closed loop behind hierlt.sim.simulate

_STOPPING = frozenset({"left_cell", "left_state_space", "obstacle", "no_valid_symbol",
                       "reorient_failed"})
_BISECT = 50          # bisection iterations when a rotation steps over its target


@dataclass
class _Leg:
    name: str
    route: np.ndarray
    steps: list[Any]


_Word = tuple[tuple[frozenset[str], ...], tuple[frozenset[str], ...]]


class _Loop(_Results):
    """The closed loop of one problem and mission; :meth:`batch` simulates some runs.

    Parameters
    ----------
    problem : Problem
    legs : list of _Leg
        The mission, one leg per route driven.
    substeps : int
        RK4 substeps per sampling period.
    max_reorient : float or None
        Longest re-orientation before it counts as failed (None: the bound of
        :func:`hierlt.synth.rotation.rotation_bound` plus one integration step).
    prefix_steps, loop_steps, cycles : int
        The lasso of the observed word: samples of the prefix part and of one
        suffix cycle, and the number of cycles.
    prefix_legs : int
        Legs of the prefix part (with regions of several cells the samples per
        leg vary per run: the word is cut at the legs).
    planned : (tuple of frozenset, tuple of frozenset)
        The plan's word (prefix letters, one cycle of loop letters).
    """

    def __init__(self, problem: Problem, legs: list[_Leg], substeps: int,
                 max_reorient: float | None,
                 *, prefix_steps: int, loop_steps: int, cycles: int, planned: _Word,
                 prefix_legs: int = 0) -> None:
        self.problem = problem
        self.legs = legs
        self.dyn = problem.vector_field
        self.geo = _Geometry(problem)
        self.n = len(problem.state)
        self.inputs = problem.input_values
        self.dlo, self.dhi = problem.d_lower, problem.d_upper
        self.N = substeps
        self.h = problem.tau / substeps
        self.periodic = problem.periodic
        self.z_lo, self.z_hi = problem.state_lower, problem.state_upper
        self.period = np.where(self.periodic, self.z_hi - self.z_lo, np.inf)
        self.kernels = problem_kernels(problem)
        cfg = problem.synthesis
        self.projection = cfg.valid_set == "projection"
        self.intersample = cfg.intersample
        self.other = np.array([i for i in range(self.n) if i not in problem.workspace.axes],
                              dtype=np.int64)
        # re-orientation: candidate inputs and fixed disturbance components
        names = list(problem.input_names)
        cand = np.ones(len(self.inputs), dtype=bool)
        for name, value in cfg.reorient_input:
            cand &= np.isclose(self.inputs[:, names.index(name)], value)
        self.rot_inputs = np.flatnonzero(cand)
        from ..synth.refine import pads
        from ..synth.rotation import rotation_bound

        self.rotation = rotation_bound(problem) if self.projection and len(self.other) and \
            len(self.rot_inputs) else None
        if self.rotation is not None:  # the fastest input each way: the duration bound holds
            self.rot_inputs = self.rotation.inputs
        self.noise = pads(problem, problem.simulation.measurement_noise)
        self.adversarial = problem.simulation.adversarial
        self.adversary = Adversary(problem, self.wrap)
        self._ahead: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        dnames = list(problem.disturbance_names)
        self.d_fix = np.zeros(len(dnames), dtype=bool)
        self.d_val = np.zeros(len(dnames))
        for name, value in cfg.reorient_disturbance:
            self.d_fix[dnames.index(name)] = True
            self.d_val[dnames.index(name)] = value
        self._cols: dict[int, tuple[Any, ...]] = {}
        self._valid_rows: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._all_dims = np.arange(self.n, dtype=np.int64)
        self.prefix_steps, self.loop_steps, self.cycles = prefix_steps, loop_steps, cycles
        self.plans = [route_steps(problem.workspace, leg.route, cfg.lookahead) for leg in legs]
        #: One-cell regions: every run takes the same steps (the paper's layout of samples).
        self.fixed = cfg.lookahead == 1 and all(len(pl.source) == 1 and len(pl.goal) == 1
                                                for pl in self.plans)
        self.prefix_legs = prefix_legs
        self.goals = [self.geo.region_mask(plan.goal) for plan in self.plans]
        self.planned = planned
        # by default the proven duration, plus one integration step
        self.max_reorient: float = max_reorient if max_reorient is not None else (
            self.rotation.duration + self.h if self.rotation is not None else 10 * problem.tau)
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


    def measured(self, z: np.ndarray, rows: np.ndarray, streams: list[NoiseStream],
                 step_lo: np.ndarray, step_hi: np.ndarray) -> np.ndarray:
        """What the controller sees of runs ``rows``: ``z`` plus uniform noise within
        ``simulation.measurement_noise``, clipped to the step's box along the bounded
        dimensions (the true state is known to lie there), shape (len(rows), n)."""
        zm = z[rows].copy()
        if not self.noise.any():
            return zm
        for i, b in enumerate(np.asarray(rows).tolist()):
            zm[i] += self.noise * (2 * streams[b].draw() - 1)
        b = ~self.periodic
        zm[:, b] = np.clip(zm[:, b], step_lo[b], step_hi[b])
        return self.wrap(zm)

    def _cells_ahead(self, li: int, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Bounds (C, w) of the cells step ``k`` of leg ``li`` may land on (cached), the
        adversary's target."""
        if (li, k) not in self._ahead:
            ws = self.problem.workspace
            boxes = [ws.cell_box(c) for c in sorted(self.plans[li].ahead_cells(k))]
            self._ahead[li, k] = (np.array([b[0] for b in boxes]), np.array([b[1] for b in boxes]))
        return self._ahead[li, k]

    def _worst(self, step: Any, z: np.ndarray, rows: np.ndarray, step_lo: np.ndarray,
               step_hi: np.ndarray, target: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """The adversary's measurements (:mod:`hierlt.sim.sensor`) of runs ``rows``, shape
        (len(rows), n)."""
        lo, hi, _ = self._columns(step)
        valid = np.flatnonzero(step.valid)
        out = np.empty((len(rows), self.n))
        for i, b in enumerate(np.asarray(rows).tolist()):
            def depth(ctrls: np.ndarray, zb: np.ndarray = z[b]) -> np.ndarray:
                return self.adversary.depths(zb, ctrls, target).min(axis=1)  # worst corner

            out[i] = worst_measurement(z[b], self.noise, step_lo, step_hi, lo, hi, step.control,
                                       valid, self.periodic, self.period, depth)
        return self.wrap(out)

    # -- symbols ----------------------------------------------------------------
    def _columns(self, step: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A step's symbol bounds as contiguous columns (n, N) and its closed-box tolerance (n,)."""
        return self._cached(step)[1:4]

    def _cached(self, step: Any) -> tuple[Any, ...]:
        """``(step, lower, upper, tol, lower - tol, upper + tol)``, the bounds as columns."""
        key = id(step)
        if key not in self._cols:
            tol = _TOL * (step.upper - step.lower).max(axis=0)
            lo, hi = np.ascontiguousarray(step.lower.T), np.ascontiguousarray(step.upper.T)
            self._cols[key] = (step, lo, hi, tol, lo - tol[:, None], hi + tol[:, None])
        return self._cols[key]

    def _valid_boxes(self, step: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The valid symbols of ``step`` and their closed boxes, (V,), (V, n), (V, n)."""
        key = id(step)
        if key not in self._valid_rows:
            ids = np.flatnonzero(step.valid)
            tol = self._tol(step)
            self._valid_rows[key] = (ids, np.ascontiguousarray(step.lower[ids] - tol),
                                     np.ascontiguousarray(step.upper[ids] + tol))
        return self._valid_rows[key]

    def _first_valid(self, step: Any, z: np.ndarray, dims: Any = None) -> int:
        """The first valid symbol of ``step`` whose closed box contains ``z`` (n,) (along
        ``dims``), -1 if none."""
        ids, lo, hi = self._valid_boxes(step)
        j = self.kernels.first_inside(lo, hi, np.ascontiguousarray(z, dtype=np.float64),
                                      self._all_dims if dims is None else dims)
        return int(ids[j]) if j >= 0 else -1

    def _valid_at(self, step: Any, z: np.ndarray, dims: Any = None) -> bool:
        """True if some valid symbol of ``step`` contains ``z`` (n,) (along ``dims``)."""
        return self._first_valid(step, z, dims) >= 0

    def _tol(self, step: Any) -> np.ndarray:
        return self._columns(step)[2]

    def _inside(self, step: Any, z: np.ndarray, dims: Any = None) -> np.ndarray:
        """Indices of the symbols of ``step`` whose closed box contains ``z`` (along ``dims``)."""
        lo, hi = self._cached(step)[4:]
        dims = range(self.n) if dims is None else dims
        idx = None
        for d in dims:
            a, b, x = lo[d], hi[d], z[d]
            if idx is None:
                idx = np.flatnonzero((a <= x) & (x <= b))
            else:
                idx = idx[(a[idx] <= x) & (x <= b[idx])]
        return idx if idx is not None else np.arange(len(step.valid))

    # -- one batch --------------------------------------------------------------
    def _initial(self, gens: list[np.random.Generator], initial: np.ndarray | None
                 ) -> np.ndarray:
        """Start states, shape (B, n): uniform in the first cell (a region of several cells:
        in a random cell of it), inside by the pads of the first rotation with drift."""
        plan = self.plans[0]
        pad = np.zeros(self.n)
        if self.rotation is not None and self.rotation.drift.any():
            # start where every leg starts: far enough inside for the first rotation's drift
            from ..synth.refine import pads

            cfg = self.problem.synthesis
            pad = pads(self.problem, cfg.margin) + 2 * self.rotation.drift + pads(
                self.problem, cfg.measurement_error)
        z = np.empty((len(gens), self.n))
        full = np.flatnonzero(plan.full)
        for b, g in enumerate(gens):
            if initial is not None:
                z[b] = initial[b]
                continue
            k = int(full[0]) if len(full) == 1 else int(full[g.integers(len(full))])
            lo, hi = step_box(self.problem, plan.cells[k])
            plo, phi = source_pads(plan, k, pad, self.geo.axes) if len(full) > 1 else (pad, pad)
            lo, hi = lo + plo, hi - phi
            z[b] = lo + (hi - lo) * g.random(self.n)
        return self.wrap(z)

    def _entry(self, plan: Any, z: np.ndarray) -> int:
        """The step of a route whose (closed) cell of the source region holds ``z``; -1: none."""
        for k in np.flatnonzero(plan.full).tolist():
            if self.geo.in_cell(z, plan.cells[k]):
                return int(k)
        return -1

    def batch(self, run_ids: Sequence[int], initial: np.ndarray | None,
              seed: int) -> tuple[list[RunTrace], list[Violation], dict[str, int]]:
        B, n = len(run_ids), self.n
        gens = [np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(r),)))
                for r in run_ids]
        self.streams = [NoiseStream(np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(
            int(r), 1))), n) for r in run_ids]
        z = self._initial(gens, initial)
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
        jb = np.zeros(B, dtype=np.int64)  # each run's sample index
        self.where = np.zeros((B, len(self.legs) + 1), dtype=np.int64)  # sample of a leg start
        self.sample_step = np.zeros((B, K + 1), dtype=np.int64)
        self.sample_leg = np.full((B, K + 1), len(self.legs) - 1, dtype=np.int64)

        def violate(b: int, kind: str, li: int, k: int, why: str) -> None:
            leg = self.legs[li]
            msg = (f"run {run_ids[b]}, route {leg.name} (leg {li}), step {k}, t={t[b]:.4g}: "
                   f"state {_fmt_state(z[b], names)} {why}")
            acc.violations.append(Violation(int(run_ids[b]), kind, li, leg.name, k, float(t[b]),
                                            z[b].copy(), msg))
            ok[b] = False
            if kind in _STOPPING:
                alive[b] = False

        def measure(runs: np.ndarray, li: int, k: int) -> None:
            plan = self.plans[li]
            for b in runs[alive[runs]].tolist():
                samples[b, jb[b]], sample_t[b, jb[b]] = z[b], t[b]
                self.sample_leg[b, jb[b]], self.sample_step[b, jb[b]] = li, k
                acc.samples_checked += 1
                if not self.geo.in_z(z[b]):
                    violate(b, "left_state_space", li, k, "is outside the state space Z")
                elif self.geo.in_obstacle(z[b]):
                    violate(b, "obstacle", li, k, "is inside an obstacle")
                elif k < len(plan) and not self.geo.in_cell(z[b], plan.cells[k]):
                    violate(b, "left_cell", li, k, f"is not in cell {plan.cells[k].tolist()} "
                                                   f"(the cell of step {k} of the route)")
                elif k == len(plan) and not self.geo.in_area(z[b][None], self.goals[li])[0]:
                    violate(b, "left_cell", li, k, "is not in the target region of the route")

        for li, plan in enumerate(self.plans):
            cur = np.array([self._entry(plan, z[b]) if alive[b] else -1 for b in range(B)])
            for b in np.flatnonzero(alive & (cur < 0)).tolist():
                violate(b, "left_cell", li, 0, "is not in the source region of the route")
            self.where[:, li] = jb
            while True:
                todo = np.flatnonzero(alive & (cur >= 0))
                if not len(todo):
                    break
                k = int(cur[todo].min())  # steps lead to larger indices: each run once per step
                runs = todo[cur[todo] == k]
                self._one_step(runs, li, k, z, t, jb, gens, acc, controls, alive, measure,
                               violate)
                cur[runs] = self._next(li, k, z, runs)
        self.where[:, -1] = jb
        last = len(self.legs) - 1
        measure(np.arange(B), last, len(self.plans[last]))
        return self._finish(run_ids, ok, alive, samples, sample_t, controls, acc)

    def _next(self, li: int, k: int, z: np.ndarray, runs: np.ndarray) -> np.ndarray:
        """The step each of ``runs`` takes next after step ``k`` of leg ``li``: the furthest
        step ahead (``synthesis.lookahead``) whose valid places hold its state, else the
        goal (-1) if it is in the goal's cells, else the next step (whose check then
        reports the violation); shape (len(runs),)."""
        plan = self.plans[li]
        ahead = plan.ahead(k)
        if len(ahead) == 1:
            return np.full(len(runs), ahead[0])
        dims = self.geo.axes if self.projection else None
        out = np.full(len(runs), ahead[0])
        for i, b in enumerate(runs.tolist()):
            for j in reversed([j for j in ahead if j >= 0]):
                if self._valid_at(self.legs[li].steps[j], z[b], dims):
                    out[i] = j
                    break
            else:
                if ahead[-1] < 0 and self.geo.in_area(z[b][None], self.goals[li])[0]:
                    out[i] = -1
        return out

    def _one_step(self, runs: np.ndarray, li: int, k: int, z: np.ndarray, t: np.ndarray,
                  jb: np.ndarray, gens: list[np.random.Generator], acc: _Acc,
                  controls: np.ndarray, alive: np.ndarray, measure: Callable[..., None],
                  violate: Callable[..., None]) -> None:
        """One sampling period of the runs ``runs``, all at step ``k`` of leg ``li``."""
        step = self.legs[li].steps[k]
        measure(runs, li, k)
        slo, shi = step_box(self.problem, self.plans[li].cells[k])
        here = np.zeros(len(z), dtype=bool)
        here[runs] = alive[runs]
        zm = z.copy()
        live = np.flatnonzero(here)
        self._box = (slo, shi)
        target = self._cells_ahead(li, k) if self.adversarial else None
        if target is not None and self.noise.any():
            zm[live] = self._worst(step, z, live, slo, shi, target)
        else:
            zm[live] = self.measured(z, live, self.streams, slo, shi)
        ctrl, rot = self._lookup(step, zm, here, violate, li, k)
        acc.contact[:] = False
        if rot:
            self._reorient(rot, step, z, zm, t, ctrl, gens, acc, jb, li, k, violate)
        act = np.flatnonzero(here & alive & (ctrl >= 0))
        controls[act, jb[act]] = ctrl[act]
        if len(act):
            self._control(act, ctrl[act], z, t, gens, acc, target)
        acc.steps += len(act)
        jb[runs] += 1
        for b in np.flatnonzero(acc.contact).tolist():
            acc.contacts += 1
            if self.intersample:
                acc.intersample_violations += 1
                violate(b, "intersample", li, k, "ends a step whose trajectory entered "
                                                 "an obstacle or left Z between samples")

    def _lookup(self, step: Any, z: np.ndarray, alive: np.ndarray,
                violate: Callable[..., None], li: int, k: int
                ) -> tuple[np.ndarray, list[tuple[int, np.ndarray]]]:
        """The input of each live run at this sample: the first valid symbol containing it.

        Returns the control indices (-1 where none, shape (B,)) and the runs to
        re-orient, each with the valid symbols over its workspace position.
        """
        ctrl = np.full(len(z), -1, dtype=np.int64)
        rot: list[tuple[int, np.ndarray]] = []
        for b in np.flatnonzero(alive).tolist():
            good = self._first_valid(step, z[b])
            if good >= 0:
                ctrl[b] = step.control[good]
                continue
            inside = self._inside(step, z[b])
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
        return ctrl, rot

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
                 gens: list[np.random.Generator], acc: _Acc,
                 target: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Hold the inputs ``ctrl`` of runs ``act`` for one period: under a random
        disturbance signal, or with ``target`` (the adversary) the worst corner of D."""
        N, m = self.N, len(act)
        D = np.empty((N, m, len(self.dlo)))
        for i, b in enumerate(act):
            if target is not None:  # the adversary: the corner of D worst for this input
                D[:, i] = self.adversary.worst_corner(z[b], int(ctrl[i]), target)
            else:
                D[:, i] = disturbance_signal(gens[b], self.dlo, self.dhi, N).values
        pts = self.kernels.hold(z[act], self.inputs[ctrl], D, self.h)
        z[act] = pts[N]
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

    def _signal(self, gen: np.random.Generator) -> np.ndarray:
        """A re-orientation's disturbance over ``N`` substeps, with its fixed components,
        shape (N, q); a rotation draws the next one when it runs out."""
        sig = disturbance_signal(gen, self.dlo, self.dhi, self.N).values
        return np.where(self.d_fix, self.d_val, sig)

    def _aim_all(self, rot: list[tuple[int, np.ndarray]], step: Any, z: np.ndarray,
                 fail: Callable[[int], None]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                            dict[int, np.ndarray]] | None:
        """Aim the runs to re-orient: (runs, target symbols, directions, inputs, the valid
        symbols over each run), or None if none can be aimed (``fail(run)`` for those)."""
        runs, target, aim, uidx, over = [], [], [], [], {}
        for b, cand in rot:
            a = self._aim(z[b], step, cand)
            if a is None:
                fail(b)
                continue
            runs.append(b)
            target.append(a[0])
            aim.append(a[1])
            uidx.append(a[2])
            over[b] = cand
        if not runs:
            return None
        return np.array(runs), np.array(target), np.array(aim), np.array(uidx), over

    def _reorient(self, rot: list[tuple[int, np.ndarray]], step: Any, z: np.ndarray,
                  zm: np.ndarray, t: np.ndarray, ctrl: np.ndarray, gens: list[np.random.Generator], acc: _Acc,
                  jb: np.ndarray, li: int, k: int, violate: Callable[..., None]) -> None:
        o = self.other
        aimed = self._aim_all(rot, step, zm, lambda b: violate(
            b, "reorient_failed", li, k, "cannot be re-oriented toward a valid symbol with the "
                                         "re-orientation inputs"))
        if aimed is None:
            return
        runs_a, tgt, aim_a, u_a, over = aimed
        start_z, start_t = z[runs_a].copy(), t[runs_a].copy()
        rows = Rotation(start_z, start_t, self.inputs[u_a], step.lower[tgt], step.upper[tgt],
                        self._tol(step), aim_a, o, self.N, len(self.dlo))
        streams = [self.streams[b] for b in runs_a.tolist()]
        if self.noise.any():  # the controller sees only the measured state
            for s in streams:
                s.ready()
            _, vlo, vhi = self._valid_boxes(step)
            rows.sense(self.noise, *self._box, vlo, vhi, np.array([s.buf for s in streams]),
                       np.array([s.pos for s in streams]))
        active = np.ones(len(runs_a), dtype=bool)
        done_at = np.full(len(runs_a), np.nan)
        pts: list[list[np.ndarray]] = [[] for _ in runs_a]
        tms: list[list[np.ndarray]] = [[] for _ in runs_a]
        while active.any():
            # each row runs until it needs Python: a new signal, noise block or aim, or the end
            new_pts, new_t, count, why = self.kernels.rotate(rows, active, self.h,
                                                             self.max_reorient, _BISECT)
            for i in np.flatnonzero(active).tolist():
                if count[i]:
                    pts[i].append(new_pts[i, :count[i]])
                    tms[i].append(new_t[i, :count[i]])
                if why[i] == SIGNAL:
                    rows.sig[i], rows.pos[i] = self._signal(gens[runs_a[i]]), 0
                elif why[i] == NOISE:
                    streams[i].refill()
                    rows.nbuf[i], rows.npos[i] = streams[i].buf, 0
                elif why[i] == PASSED:  # drifted off: aim again
                    a = self._aim(rows.zm[i], step, over[int(runs_a[i])])
                    if a is None:
                        active[i] = False
                    else:
                        tgt[i], rows.aim[i], u_a[i] = a
                        rows.lo[i], rows.hi[i] = step.lower[a[0]], step.upper[a[0]]
                        rows.u[i] = self.inputs[a[2]]
                else:
                    active[i] = False
                    if why[i] == ENTERED:
                        done_at[i] = rows.t[i] - start_t[i]
        if rows.noisy:
            for s, pos in zip(streams, rows.npos.tolist(), strict=True):
                s.pos = pos
        z[runs_a], t[runs_a], zm[runs_a] = rows.z, rows.t, rows.zm
        for i, b in enumerate(runs_a.tolist()):
            if pts[i]:
                acc.times[b].append(np.concatenate(tms[i]))
                acc.states[b].append(np.concatenate(pts[i]))
                # the rotation's points and chords, once: each step went from the last point
                path = np.concatenate([start_z[i][None], acc.states[b][-1]])
                acc.contact[b] |= bool(self._dense_check(path[:, None])[0])
            if np.isnan(done_at[i]):
                violate(b, "reorient_failed", li, k,
                        f"did not reach a valid symbol within {self.max_reorient:g} s of rotation "
                        f"(started at {_fmt_state(start_z[i], self.problem.state_names)})")
                continue
            good = self._first_valid(step, zm[b])
            if good < 0:  # cannot happen: the target is valid and contains z
                violate(b, "reorient_failed", li, k, "ended the rotation in no valid symbol")
                continue
            ctrl[b] = step.control[good]
            acc.reorient[b].append((int(jb[b]), float(start_t[i]), float(done_at[i]), start_z[i],
                                    z[b].copy(), int(u_a[i])))
