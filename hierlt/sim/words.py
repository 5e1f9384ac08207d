"""The results of a batch of the closed loop: traces, and the observed word checked.

:class:`_Results` is the part of :class:`hierlt.sim.closed_loop._Loop` that turns
the samples of a batch into :class:`~hierlt.sim.result.RunTrace` objects and
checks each completed run's word against the formula (check 4 of :mod:`hierlt.sim`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .checks import word_violation
from .result import RunTrace, Violation, _sample_index

__all__: list[str] = []  # internal: part of the closed loop behind hierlt.sim.simulate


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


def _squash(letters: Sequence[frozenset[str]]) -> list[frozenset[str]]:
    """The letters without repeats of the same letter in a row (the stutter-free word)."""
    out: list[frozenset[str]] = []
    for x in letters:
        if not out or out[-1] != x:
            out.append(x)
    return out


class _Results:
    """The word check and the traces of :class:`hierlt.sim.closed_loop._Loop` (a mixin: it
    reads the loop's problem, legs, geometry and per-run sample layout)."""

    problem: Any
    legs: list[Any]
    geo: Any
    n: int
    inputs: np.ndarray
    fixed: bool
    prefix_steps: int
    loop_steps: int
    prefix_legs: int
    cycles: int
    planned: Any
    where: np.ndarray
    sample_leg: np.ndarray
    sample_step: np.ndarray

    # -- results ------------------------------------------------------------------
    def _word_check(self, letters: list[frozenset[str]], where: np.ndarray
                    ) -> tuple[str | None, bool]:
        """Why the word of one completed run violates the formula (None: it holds), and whether
        it is the plan's word. With regions of several cells the robot repeats a region's
        letter a varying number of times: the word is checked without its stutter (the
        reader refuses formulas with X then), with ``where`` (the first sample of each leg)."""
        if self.fixed:
            p, q = self.prefix_steps, self.loop_steps
            planned = (tuple(letters[:p]) == self.planned[0]
                       and tuple(letters[p:p + q]) == self.planned[1])
            return word_violation(self.problem.spec.formula, letters, p, q, self.cycles), planned
        first, per = self.prefix_legs, (len(self.legs) - self.prefix_legs) // self.cycles
        pre = _squash(letters[:where[first]])
        laps = [_squash(letters[where[first + c * per]:where[first + (c + 1) * per]])
                for c in range(self.cycles)]
        planned = (pre == _squash(self.planned[0])
                   and laps[0] == _squash(self.planned[1]))
        if any(lap != laps[0] for lap in laps):
            c = next(c for c, lap in enumerate(laps) if lap != laps[0])
            return f"cycle: cycle {c + 1} differs from cycle 1 (without repeated letters)", False
        word = pre + [x for lap in laps for x in lap] + letters[-1:]
        return word_violation(self.problem.spec.formula, word, len(pre), len(laps[0]),
                              self.cycles), planned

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
            if not self.fixed:  # steps vary per run: its own sample layout
                sleg, sstep = self.sample_leg[b], self.sample_step[b]
            if alive[b]:
                letters = self.geo.labels(samples[b, :self.where[b, -1] + 1])
                stats["formula_checked"] += 1
                why, planned = self._word_check(letters, self.where[b])
                if why is not None:
                    kind = "cycle_mismatch" if why.startswith("cycle") else "formula"
                    acc.violations.append(Violation(int(run), kind, -1, "", -1,
                                                    float(sample_t[b, -1]), samples[b, -1].copy(),
                                                    f"run {run}: {why.split(': ', 1)[1]}"))
                    ok[b] = False
                if not planned:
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
