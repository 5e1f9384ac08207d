"""The re-orientation of ``valid_set: projection``: a bound on its duration and its drift.

In projection mode (the paper's V_2D) the system turns in place before a step
when its state lies in no valid symbol: the inputs of ``synthesis.reorient.input``
are fixed (``v = 0`` for the unicycle) and the one that turns fastest toward
the target is applied. The paper assumes the position does not move while
turning (``reorient.disturbance: {d1: 0, d2: 0}``); by default hierltl does not:
the rotation runs under the full disturbance D (only the components that
``reorient.disturbance`` fixes are fixed), and :func:`rotation_bound` bounds

- its duration ``T``: one non-workspace dimension ``o`` is turned; for each
  direction the rotation input with the largest guaranteed rate
  ``|f_o| >= c > 0`` over Z x D is used, and the distance to cover is at most
  half the period (periodic ``o``, the shorter way round) or the range of
  ``o``: ``T = distance / c``;
- the drift of every workspace dimension ``i`` during it: ``f_i`` under the
  rotation inputs is enclosed in ``[a_i, b_i]`` over Z x D by interval
  arithmetic, so ``|z_i(t) - z_i(0)| <= T max(|a_i|, |b_i|)`` for ``t <= T``
  (sound for any dynamics in the file, as long as the state stays in Z).

Layer 3 then counts a position as valid only if its whole drift neighbourhood
is (V_2D eroded by the drift), and the simulator stops a rotation after ``T``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..problem import Problem

__all__ = ["RotationBound", "rotation_bound"]


@dataclass(frozen=True)
class RotationBound:
    """Bounds of one re-orientation.

    Attributes
    ----------
    axis : int
        The non-workspace state dimension that is turned.
    inputs : ndarray of int, shape (2,)
        Index into U_a of the input turning down (decreasing ``axis``) and up.
    rate : float
        Smallest guaranteed rate of ``axis`` under those inputs.
    duration : float
        Longest rotation, seconds.
    drift : ndarray, shape (n,)
        Largest displacement of each state dimension during it (0 off the workspace).
    """

    axis: int
    inputs: np.ndarray
    rate: float
    duration: float
    drift: np.ndarray


def _rotation_inputs(problem: Problem) -> np.ndarray:
    names = list(problem.input_names)
    U = problem.input_values
    cand = np.ones(len(U), dtype=bool)
    for name, value in problem.synthesis.reorient_input:
        cand &= np.isclose(U[:, names.index(name)], value)
    return np.flatnonzero(cand)


def _rates(problem: Problem, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Enclosures of f over Z x {u} x D_rot for each rotation input, (len(inputs), n) twice."""
    from ..dynamics.intervals import compile_interval_many

    dyn = problem.vector_field
    dlo, dhi = problem.d_lower.copy(), problem.d_upper.copy()
    dnames = list(problem.disturbance_names)
    for name, value in problem.synthesis.reorient_disturbance:
        dlo[dnames.index(name)] = dhi[dnames.index(name)] = value
    fn = compile_interval_many(list(dyn.exprs), dyn.symbols)
    U = problem.input_values[inputs]
    K = len(inputs)
    zlo, zhi = problem.state_lower, problem.state_upper
    lower = [np.full(K, v) for v in zlo] + [U[:, j] for j in range(U.shape[1])] + \
        [np.full(K, v) for v in dlo]
    upper = [np.full(K, v) for v in zhi] + [U[:, j] for j in range(U.shape[1])] + \
        [np.full(K, v) for v in dhi]
    out = fn.eval(lower, upper)
    lo = np.stack([np.broadcast_to(np.asarray(a, float), (K,)) for a, _ in out], axis=1)
    hi = np.stack([np.broadcast_to(np.asarray(b, float), (K,)) for _, b in out], axis=1)
    return lo, hi


def rotation_bound(problem: Problem) -> RotationBound | None:
    """The duration and drift bounds of a re-orientation, or None if there is none.

    There is none unless ``valid_set`` is ``projection`` and some state
    dimension is not a workspace dimension.

    Raises
    ------
    InputError
        If no rotation input turns each way at a guaranteed rate, or more than
        one dimension would have to be turned.
    """
    axes = set(problem.workspace.axes)
    other = [i for i in range(len(problem.state)) if i not in axes]
    if problem.synthesis.valid_set != "projection" or not other:
        return None
    if len(other) > 1:
        raise InputError("the re-orientation turns one non-workspace dimension; this problem "
                         f"has {len(other)} (use valid_set: full)")
    o = other[0]
    inputs = _rotation_inputs(problem)
    if len(inputs) == 0:
        raise InputError("synthesis.reorient.input matches no input of U_a; the "
                         "re-orientation needs one")
    lo, hi = _rates(problem, inputs)
    up, down = lo[:, o], -hi[:, o]  # guaranteed rates upward / downward
    if up.max() <= 0 or down.max() <= 0:
        raise InputError(f"no re-orientation input turns {problem.state[o].name} both ways at "
                         f"a guaranteed rate under D (rates {lo[:, o].min():.3g} .. "
                         f"{hi[:, o].max():.3g}); fix a disturbance with "
                         f"synthesis.reorient.disturbance or add inputs")
    rate = float(min(up.max(), down.max()))
    var = problem.state[o]
    distance = var.period / 2 if var.periodic else var.period
    duration = distance / rate
    pick = np.array([inputs[np.argmax(down)], inputs[np.argmax(up)]])
    sel = np.isin(inputs, pick)
    speed = np.maximum(np.abs(lo[sel]), np.abs(hi[sel])).max(axis=0)
    drift = np.zeros(len(problem.state))
    ax = list(problem.workspace.axes)
    drift[ax] = speed[ax] * duration * (1 + 1e-9)
    drift[_still(problem, pick)] = 0.0  # exactly: the rounding of the enclosure is not drift
    return RotationBound(o, pick, rate, float(duration), drift)


def _still(problem: Problem, inputs: np.ndarray) -> list[int]:
    """The workspace dimensions whose f is identically zero under each of the rotation
    ``inputs`` and the fixed disturbances (``v = 0``, ``d1 = d2 = 0`` for the unicycle):
    the expression with the values substituted as exact rationals is the literal 0
    (no simplification, which could take long on hostile input)."""
    import sympy as sp

    dyn = problem.vector_field
    fixed = {dyn.disturbance_symbols[list(problem.disturbance_names).index(n)]: sp.Rational(v)
             for n, v in problem.synthesis.reorient_disturbance}
    out = []
    for i in problem.workspace.axes:
        if all(dyn.exprs[i].subs({**fixed, **{
                s: sp.Rational(float(v)) for s, v in zip(dyn.input_symbols,
                                                         problem.input_values[m])}}) == 0
               for m in inputs):
            out.append(i)
    return out
