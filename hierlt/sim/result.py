"""Results of the closed-loop simulation (their ``sim.h5`` codec is in
:mod:`hierlt.artifacts.kinds`).

:class:`SimulationResult` holds one :class:`RunTrace` per run, the failed
checks as :class:`Violation` records and the :class:`SimulationCounts` over
all runs (the checks are those of :mod:`hierlt.sim`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .. import artifacts

__all__ = ["VIOLATION_KINDS", "Violation", "SimulationCounts", "RunTrace", "SimulationResult"]

#: Kinds of :class:`Violation`.
VIOLATION_KINDS = ("left_cell", "left_state_space", "obstacle", "no_valid_symbol",
                   "reorient_failed", "intersample", "formula", "cycle_mismatch")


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
    measurement_noise : tuple of float
        The bound of the measurement noise per state variable (zeros: none);
        empty in files written before it was recorded.
    adversarial : bool
        Noise and disturbance chosen against the controller (``simulation.adversarial``).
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
    measurement_noise: tuple[float, ...] = ()
    adversarial: bool = False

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
        """The ``sim.h5`` tree (its codec is in :mod:`hierlt.artifacts.kinds`)."""
        return artifacts.encode("hierlt.sim", (self, None))

    @classmethod
    def from_payload(cls, tree: Mapping[str, Any]) -> SimulationResult:
        """Rebuild a result from a ``sim.h5`` payload tree."""
        result: SimulationResult = artifacts.decode_tree(tree, "hierlt.sim")
        return result


def _sample_index(leg_steps: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    legs = [np.full(r, i, dtype=np.int64) for i, r in enumerate(leg_steps)]
    steps = [np.arange(r, dtype=np.int64) for r in leg_steps]
    last = len(leg_steps) - 1
    return (np.concatenate(legs + [np.array([last])]),
            np.concatenate(steps + [np.array([leg_steps[-1] if leg_steps else 0])]))

