"""Symbolic model, Jacobians and interval arithmetic of ``dz/dt = f(z, u, d)``.

Modules:

- :mod:`~hierlt.dynamics.model`: the sympy model (:class:`Dynamics`), the single source;
- :mod:`~hierlt.dynamics.intervals`: interval extensions of its expressions, outward rounded;
- :mod:`~hierlt.dynamics.domain`: where ``f`` or its Jacobian is unbounded on the state space;
- :mod:`~hierlt.dynamics.codegen`: numba kernels generated from the model (point flow, one
  RK4 step);
- :mod:`~hierlt.dynamics.trig`: the kernels' own sine and cosine, and their numpy twin;
- :mod:`~hierlt.dynamics.reference`: the numpy reference of the point kernels.
"""

from hierlt.dynamics.intervals import IntervalFunction, compile_interval, compile_interval_many
from hierlt.dynamics.model import Dynamics

__all__ = ["Dynamics", "IntervalFunction", "compile_interval", "compile_interval_many"]
