"""The sine and cosine of the compiled kernels, and their numpy twin.

fdlibm's kernels (``__kernel_sin``, ``__kernel_cos``, ``|r| <= pi/4``) after a
Cody-Waite reduction by ``pi/2`` in three parts (33 + 33 + 53 bits). The
quadrant is picked by arithmetic, not branches, so that LLVM puts several
arguments in the SIMD lanes of one loop: about 3 times the throughput of
calls into libm. For ``|x| <= TRIG_MAX`` the reduction is exact and the
results differ from libm's by at most ``2**-53`` (one rounding of a value near
1; relatively more only near the zeros, by under 1e-25 there), tested in
``tests/unit/test_trig.py``. Beyond it, and at NaN, callers use libm's.

:func:`sincos` is written in IEEE double operations that numpy (on arrays)
and numba (on scalars, without fast-math or fused multiply-add) both do one
at a time in this order, so the two give the same bits. The point kernels
(:mod:`hierlt.dynamics.codegen`) and the point tape of the reach kernel
(:mod:`hierlt.reach._tapes`) compile it; :func:`sin` and :func:`cos` run it in
numpy, for the numpy reference of the reach engine.
"""

from __future__ import annotations

import inspect

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["NUMPY", "TRIG_MAX", "cos", "sin", "sincos", "source"]

#: Largest argument of :func:`sincos`: ``q * _PIO2_1`` is exact for ``|q| < 2**20``.
TRIG_MAX = 2.0**19
_INV_PIO2 = 6.36619772367581382433e-01
_PIO2_1, _PIO2_2, _PIO2_3 = 1.57079632673412561417e+00, 6.07710050630396597660e-11, 2.02226624871116645580e-21
_ROUND = 6755399441055744.0  # 1.5 * 2**52: x + _ROUND - _ROUND rounds x to an integer
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11
_CONSTANTS = ("TRIG_MAX", "_INV_PIO2", "_PIO2_1", "_PIO2_2", "_PIO2_3", "_ROUND", "_S1", "_S2", "_S3",
              "_S4", "_S5", "_S6", "_C1", "_C2", "_C3", "_C4", "_C5", "_C6")


def sincos(x):
    """``(sin x, cos x)`` for ``|x| <= TRIG_MAX``: a float (numba) or an array (numpy)."""
    q = (x * _INV_PIO2 + _ROUND) - _ROUND
    r = ((x - q * _PIO2_1) - q * _PIO2_2) - q * _PIO2_3
    z = r * r
    s = r + z * r * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    hz = 0.5 * z
    w = 1.0 - hz
    c = w + (((1.0 - w) - hz) + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6))))))
    quadrant = q - 4.0 * np.floor(0.25 * q)  # 0, 1, 2 or 3
    half = np.floor(0.5 * quadrant)          # 1 in quadrants 2 and 3
    odd = quadrant - 2.0 * half              # 1 in quadrants 1 and 3
    sign = 1.0 - 2.0 * half
    return sign * (s * (1.0 - odd) + c * odd), sign * (c * (1.0 - odd) - s * odd)


def _numpy(x: ArrayLike, k: int) -> NDArray[np.float64]:
    x = np.asarray(x, dtype=np.float64)
    far = ~(np.abs(x) <= TRIG_MAX)
    if not far.any():
        return sincos(x)[k]
    with np.errstate(invalid="ignore", over="ignore"):  # inf and NaN
        return np.where(far, (np.sin, np.cos)[k](x), sincos(x)[k])


def sin(x: ArrayLike) -> NDArray[np.float64]:
    """The kernels' sine in numpy, elementwise; libm's where ``|x| > TRIG_MAX`` or NaN."""
    return _numpy(x, 0)


def cos(x: ArrayLike) -> NDArray[np.float64]:
    """The kernels' cosine in numpy (see :func:`sin`)."""
    return _numpy(x, 1)


#: The functions of this module by sympy name: what the numpy reference's point code uses
#: in place of numpy's (``Dynamics.point_functions``, read back by the reach kernel's tape).
NUMPY = {"sin": sin, "cos": cos}


def source() -> str:
    """Python source of the constants of :func:`sincos` and of its text, for generated kernels
    (their file name is keyed by the text, so a change here gives a new file)."""
    lines = [f"{name} = {globals()[name]!r}" for name in _CONSTANTS]
    return "\n".join(lines) + "\n\n\n" + inspect.getsource(sincos)
