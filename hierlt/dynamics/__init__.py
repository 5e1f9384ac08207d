"""Symbolic model, Jacobians and interval arithmetic of ``dz/dt = f(z, u, d)``."""

from hierlt.dynamics.intervals import IntervalFunction, compile_interval, compile_interval_many
from hierlt.dynamics.model import Dynamics

__all__ = ["Dynamics", "IntervalFunction", "compile_interval", "compile_interval_many"]
