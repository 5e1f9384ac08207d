"""Reachable sets of the dynamics: the Theorem 1 engine.

:class:`ReachSystem` (:mod:`hierlt.reach.engine`) over-approximates the
reachable set of a batch of boxes over one sampling period. The nominal point
flow (not an enclosure) is :meth:`hierlt.dynamics.Dynamics.flow`.
"""

from hierlt.reach.config import ReachConfig
from hierlt.reach.engine import ReachSystem

__all__ = ["ReachConfig", "ReachSystem"]
