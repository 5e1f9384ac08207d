"""The numpy reference of the compiled point kernels (for tests and benchmarks).

:meth:`hierlt.dynamics.Dynamics.flow` and ``Dynamics.rk4_step`` run generated,
compiled code; these are the plain numpy RK4 they must agree with (the
former bodies of ``hierlt.reach.flow`` and of the simulator's ``rk4``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hierlt.dynamics.model import Dynamics

__all__ = ["rk4_step", "rk4_flow"]


def rk4_step(dynamics: Dynamics, z: np.ndarray, u: np.ndarray, d: np.ndarray, h: Any
             ) -> np.ndarray:
    """One classical RK4 step of length ``h`` (a float, or one per row, shape (N, 1)) from the
    points ``z`` (N, n) under the inputs ``u`` (N, p) and disturbances ``d`` (N, q)."""
    f = dynamics.f
    k1 = f(z, u, d)
    k2 = f(z + 0.5 * h * k1, u, d)
    k3 = f(z + 0.5 * h * k2, u, d)
    k4 = f(z + h * k3, u, d)
    return z + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


def rk4_flow(dynamics: Dynamics, z: np.ndarray, u: np.ndarray, d: np.ndarray, t: float,
             steps: int = 8) -> np.ndarray:
    """``steps`` RK4 steps over ``[0, t]`` from ``z`` (shapes as :func:`rk4_step`)."""
    z = np.array(z, dtype=float)
    for _ in range(steps):
        z = rk4_step(dynamics, z, u, d, t / steps)
    return z
