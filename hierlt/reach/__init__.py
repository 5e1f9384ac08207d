"""Reachable sets of the dynamics: the compiled Theorem 1 engine and the nominal point flow.

:class:`ReachSystem` is the engine (:mod:`hierlt.reach.engine`);
:mod:`hierlt.reach.reference` keeps the numpy implementation the tests compare
it against.
"""

from hierlt.reach.config import ReachConfig
from hierlt.reach.engine import ReachSystem
from hierlt.reach.flow import flow

__all__ = ["flow", "ReachConfig", "ReachSystem"]
