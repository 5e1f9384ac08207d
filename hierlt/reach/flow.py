"""Nominal point flow under constant inputs (not an enclosure)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hierlt.dynamics.model import Dynamics

__all__ = ["flow"]

Array = NDArray[np.float64]


def flow(dynamics: Dynamics, z: Array, u: Array, d: Array, t: float, steps: int = 8) -> Array:
    """Nominal successors ``Phi(t, z, u, d)`` of points under constant inputs (RK4).

    Not an enclosure: a fast approximation, used only to rule inputs out
    (a reach box always contains the true successor of every point of its box).

    Parameters
    ----------
    dynamics : Dynamics
    z : ndarray, shape (N, n)
    u : ndarray, shape (N, p)
    d : ndarray, shape (N, q)
    t : float
    steps : int
        RK4 steps over ``[0, t]``.

    Returns
    -------
    ndarray, shape (N, n)
    """
    h = t / steps
    z = np.array(z, dtype=float)
    for _ in range(steps):
        k1 = dynamics.f(z, u, d)
        k2 = dynamics.f(z + 0.5 * h * k1, u, d)
        k3 = dynamics.f(z + 0.5 * h * k2, u, d)
        k4 = dynamics.f(z + h * k3, u, d)
        z += (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return z
