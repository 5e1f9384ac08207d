"""Layer 3: abstraction refinement and controller synthesis (Section V, Algorithm 1 of the paper).

Modules, in the order the synthesis uses them:

- :mod:`~hierlt.synth.partition`: the refined partition of one step of a route
  (integer symbols and their reach cache) and the finished step controller;
- :mod:`~hierlt.synth.coverage`: the exact test "does this box meet an invalid
  place?" (summed-area tables) and the intersample tube check;
- :mod:`~hierlt.synth.targets`: where the reach boxes of each step must land (the
  test of ``ValidSet``);
- :mod:`~hierlt.synth.refine`: Algorithm 1 on one route;
- :mod:`~hierlt.synth.margins`: the robustness margin of each step (bisections);
- :mod:`~hierlt.synth.certificate`: the independent re-check of a controller;
- :mod:`~hierlt.synth.parallel`: all routes in parallel and the artifact form of a
  route;
- :mod:`~hierlt.synth.checkpoints`: the per-route checkpoint files of a run;
- :mod:`~hierlt.synth.schedule`: the order in which the pool's workers take the routes.
"""

from .certificate import Certificate, certify
from .checkpoints import checkpoint_file
from .context import check_lookahead
from .coverage import TOUCH, Coverage, SummedArea, tube_admissible
from .parallel import (
    SynthesisResult,
    route_from_tree,
    route_name,
    route_tree,
    start_method,
    synthesize_routes,
)
from .partition import PendingCache, StepController, StepPartition, step_box
from .refine import (
    Layer3,
    Progress,
    RefinerState,
    RouteResult,
    iteration_budget,
    make_reach,
    refine_route,
    rss_bytes,
)

__all__ = [
    "Layer3",
    "StepPartition",
    "StepController",
    "PendingCache",
    "RouteResult",
    "Progress",
    "RefinerState",
    "refine_route",
    "iteration_budget",
    "rss_bytes",
    "Coverage",
    "SummedArea",
    "TOUCH",
    "tube_admissible",
    "make_reach",
    "step_box",
    "Certificate",
    "SynthesisResult",
    "start_method",
    "checkpoint_file",
    "synthesize_routes",
    "certify",
    "check_lookahead",
    "route_name",
    "route_tree",
    "route_from_tree",
]
