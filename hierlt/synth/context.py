"""What layer 3 needs of a problem, built once: :class:`Layer3`, the reach system and the pads.

Re-exported by :mod:`hierlt.synth.refine`, where Algorithm 1 uses them.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property
from typing import Any

import numpy as np

from ..errors import InputError
from ..problem import Problem
from .budget import _CHUNK
from .rotation import rotation_bound

__all__ = ["Layer3", "POINT_TOL", "POINT_STEPS", "check_lookahead", "make_reach", "pads",
           "point_steps", "reach_steps"]

#: The integration error, relative and absolute, that the point prefilter allows a nominal
#: successor (:meth:`hierlt.synth.targets.Targets.point_ok`)
POINT_TOL = 1e-6
#: The most RK4 steps of the prefilter's flow over ``tau`` (:func:`point_steps`)
POINT_STEPS = 8


class Layer3:
    """Everything about a problem that layer 3 needs, built once.

    Parameters
    ----------
    problem : Problem
        The validated problem.
    reach : object, optional
        Anything with ``reach(lower, upper, inputs)`` (and ``reach_with_tube``
        when ``synthesis.intersample`` is on); by default a
        :class:`hierlt.reach.ReachSystem` built from the problem.
    """

    def __init__(self, problem: Problem, reach: Any = None) -> None:
        self.problem = problem
        cfg = problem.synthesis
        self.config = cfg
        self.n = len(problem.state)
        self.lower = problem.state_lower
        self.upper = problem.state_upper
        self.periodic = problem.periodic
        self.inputs = problem.input_values  # (M, p)
        self.ws = problem.workspace
        self.axes = np.array(self.ws.axes)
        self.is_ws = np.zeros(self.n, dtype=bool)
        self.is_ws[self.axes] = True
        split = dict(cfg.initial_split)
        self.init = np.array([1 if self.is_ws[i] else split.get(s.name, 1)
                              for i, s in enumerate(problem.state)], dtype=np.int64)
        self.grid_dims = self.axes if cfg.valid_set == "projection" else np.arange(self.n)
        self.reach = reach if reach is not None else make_reach(problem)
        self.free = self.ws.free_mask()
        #: Dynamics for the point prefilter (None: compute every reach box).
        self.dynamics = getattr(self.reach, "dynamics", None)
        self.d_mid = (problem.d_lower + problem.d_upper) / 2
        self.bounded = ~self.periodic
        #: Robustness pads, shape (n,): the margin (workspace dimensions), the drift of a
        #: re-orientation (projection mode, see :mod:`hierlt.synth.rotation`) and the
        #: measurement error. A reach box padded by ``cell_pad`` must lie in the next cell,
        #: padded by ``cover_pad`` it must meet only valid places there.
        self.margin = pads(problem, cfg.margin)
        self.error = pads(problem, cfg.measurement_error)
        self.rotation = rotation_bound(problem)
        drift = self.rotation.drift if self.rotation is not None else np.zeros(self.n)
        self.cell_pad = self.margin + drift
        self.cover_pad = self.cell_pad + self.error
        #: With drift, step 0 must cover its cell eroded by the drift only, and the last step
        #: lands so far inside sigma_r that the next leg's first rotation, its drift and
        #: measurement error stay within that eroded cell (see docs/problem-format.md).
        self.start_pad = drift
        self.final_pad = self.cell_pad + (drift + self.error if drift.any() else 0.0)
        check_lookahead(problem, drift, self.error)

    @cached_property
    def point_inputs(self) -> tuple[np.ndarray, np.ndarray]:
        """Every input, then D's middle, for each of the most centres the prefilter flows
        at once (``_CHUNK // M``): shapes (per * M, p) and (per * M, q), in the order of
        the centres repeated M times; a chunk of K centres takes their first K * M rows."""
        per = max(1, _CHUNK // len(self.inputs))
        return np.tile(self.inputs, (per, 1)), np.tile(self.d_mid, (per * len(self.inputs), 1))

    @cached_property
    def point_steps(self) -> int:
        """RK4 steps of the point prefilter's nominal successors (:func:`point_steps`)."""
        assert self.dynamics is not None
        return point_steps(self.dynamics, self.lower, self.upper, self.inputs, self.d_mid,
                           self.problem.tau)


def point_steps(dynamics: Any, lower: np.ndarray, upper: np.ndarray, inputs: np.ndarray,
                d: np.ndarray, tau: float, probes: int = 16384) -> int:
    """The RK4 steps over ``tau`` that the point prefilter needs: the fewest of 1, 2 and 4
    whose nominal successors of fixed probe points agree with those of twice as many
    steps within ``POINT_TOL / 10 * (1 + |x|)``, else :data:`POINT_STEPS`.

    RK4 being of order 4, the error of ``s`` steps is about 16/15 of that difference: a
    tenth of the error the point test allows. The probes are the centres of a regular
    grid over the state space (as many per dimension as ``probes`` allows with every
    input), at D's middle, so the answer depends on the problem only: every route, job
    and resume uses the same steps. A NaN never agrees.

    Parameters
    ----------
    dynamics : Dynamics
    lower, upper : ndarray, shape (n,)
        The state space.
    inputs : ndarray, shape (M, p)
    d : ndarray, shape (q,)
    tau : float
    probes : int
        The most probe rows (points times inputs).

    Returns
    -------
    int
    """
    n, M = len(lower), len(inputs)
    per = max(1, int((max(1, probes // M)) ** (1.0 / n) + 1e-9))
    axes = [lo + (np.arange(per) + 0.5) / per * (hi - lo) for lo, hi in zip(lower, upper, strict=True)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n)
    z = np.repeat(pts, M, axis=0)
    u = np.tile(inputs, (len(pts), 1))
    dd = np.tile(d, (len(z), 1))
    coarse = dynamics.flow(z, u, dd, tau, 1)
    for steps in (1, 2, 4):
        fine = dynamics.flow(z, u, dd, tau, 2 * steps)
        if np.all(np.abs(coarse - fine) <= POINT_TOL / 10 * (1.0 + np.abs(fine))):
            return steps
        coarse = fine
    return POINT_STEPS


def check_lookahead(problem: Problem, drift: np.ndarray | None = None,
                    error: np.ndarray | None = None) -> None:
    """Refuse ``synthesis.lookahead > 1`` with a measurement error or a re-orientation drift.

    A step that may land in several cells is followed at run time by the step whose
    valid places hold the state: with a measurement error the controller cannot
    tell which cell the robot is in, and a drift while turning could carry it into
    another cell than the one whose headings it turned to.

    Raises
    ------
    InputError
    """
    if problem.synthesis.lookahead == 1:
        return
    if error is None:
        error = pads(problem, problem.synthesis.measurement_error)
    if drift is None:
        rot = rotation_bound(problem)
        drift = rot.drift if rot is not None else np.zeros(len(problem.state))
    if error.any():
        raise InputError("synthesis.lookahead > 1 cannot be combined with "
                         "synthesis.measurement_error: the controller would not know which "
                         "of the cells ahead the robot is in")
    if drift.any():
        raise InputError("synthesis.lookahead > 1 needs a re-orientation without drift "
                         "(synthesis.reorient.disturbance fixing the position disturbances, "
                         "as in the paper): a drift while turning could carry the robot into "
                         "another of the cells ahead")


def pads(problem: Problem, values: tuple[tuple[str, float], ...]) -> np.ndarray:
    """A per-variable option (``synthesis.margin``, ``measurement_error``) as an array (n,)."""
    out = np.zeros(len(problem.state))
    names = list(problem.state_names)
    for name, v in values:
        out[names.index(name)] = v
    return out


def make_reach(problem: Problem) -> Any:
    """The :class:`hierlt.reach.ReachSystem` of a problem, from its synthesis options."""
    from ..reach import ReachConfig, ReachSystem

    dyn = problem.vector_field
    kw: dict[str, Any] = {"tau": problem.tau, "global_bounds": problem.synthesis.global_bounds,
                          "validated": problem.synthesis.validated}
    if problem.synthesis.substeps is not None:
        kw["substeps"] = problem.synthesis.substeps
    return ReachSystem(dyn, problem.d_lower, problem.d_upper, problem.state_lower,
                       problem.state_upper, ReachConfig(**kw))


def reach_steps(reach: Any, boxes: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
                tube: bool = False) -> list[tuple[np.ndarray, ...]]:
    """Reach boxes (and tubes) of several batches in one call of ``reach.reach`` (or
    ``reach.reach_with_tube``).

    A reach box does not depend on the batch it is computed in, so this gives the
    boxes of separate calls; one call per route instead of one per step saves the
    engine's cost per call (the 0.2 m maze: 305 steps of 128 symbols on average).

    Parameters
    ----------
    reach : ReachSystem
        Or anything with its ``reach`` (and ``reach_with_tube`` for ``tube``).
    boxes : sequence of (lower, upper, inputs)
        Arrays of shape (K_i, n), (K_i, n) and (K_i, p) per batch.
    tube : bool
        Also return the tubes.

    Returns
    -------
    list of (lower, upper) or of (lower, upper, tube_lower, tube_upper)
        Per batch, each of shape (K_i, n).
    """
    lo, hi, u = (np.concatenate(part) for part in zip(*boxes, strict=True))
    cuts = np.cumsum([len(b[0]) for b in boxes])[:-1]
    out = reach.reach_with_tube(lo, hi, u) if tube else reach.reach(lo, hi, u)
    return list(zip(*(np.split(a, cuts) for a in out), strict=True))
