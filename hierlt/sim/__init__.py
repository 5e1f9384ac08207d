"""Closed-loop simulation of the true system under the synthesized controller.

Modules: :mod:`~hierlt.sim.closed_loop` (the controller on the true ODE, Section VI-B),
:mod:`~hierlt.sim.disturbance` (the disturbance signals), :mod:`~hierlt.sim.sensor` (the
adversary of ``simulation.adversarial``), :mod:`~hierlt.sim.checks` (geometry and the word
check) and :mod:`~hierlt.sim.result` (results and their encoding).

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

With ``simulation.measurement_noise`` the controller looks up the measured
state, drawn uniformly within the bound around the true one; with
``simulation.adversarial`` the measured state and a constant disturbance (a
corner of ``D``) are chosen against the controller instead
(:mod:`hierlt.sim.sensor`). Re-orientations keep random noise and
disturbances in both cases.

Integration
-----------
Classical RK4 on a fixed grid of ``ceil(tau / dense_dt)`` substeps per
sampling period; the disturbance is piecewise constant on that grid, so
RK4 never steps across a switch. All runs of a batch step through the same
leg and step together as ``(runs, n)`` arrays. Every run has its own random
stream (``SeedSequence(seed, spawn_key=(run,))``), so a run's trajectory does
not depend on how many runs are simulated or how they are batched. The
substeps of a period and of a re-orientation run in numba kernels generated
from the model (:mod:`hierlt.sim.kernel`), with the numpy loops' arithmetic.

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


from .checks import segment_hits_obstacle, word_violation
from .disturbance import DisturbanceSignal, disturbance_signal
from .mission import simulate
from .result import VIOLATION_KINDS, RunTrace, SimulationCounts, SimulationResult, Violation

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
