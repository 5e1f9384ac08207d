"""Scalar interval primitives for the compiled reach kernel (numba).

The same operations as the vectorized :mod:`hierlt.dynamics.intervals`, with
its outward rounding: each correctly rounded operation moves 1 or 2 ulp
outward (:func:`down`, :func:`up`, instead of one ``np.nextafter`` step, which
costs a library call), a widening of ``16 eps`` relative plus the smallest normal
for libm results, exact ranges of ``sin``/``cos``. Each function takes and
returns interval bounds as floats ``(lo, hi)``. An interval that leaves a
function's domain gives NaN bounds (the numpy version with ``strict=False``);
:func:`mn` and :func:`mx` propagate NaN like ``np.minimum``/``np.maximum``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "acos", "acosh", "add", "asin", "asinh", "atan", "atanh", "cos", "cosh", "down", "exp", "ipow",
    "log", "mn", "mul", "mul_point", "mx", "recip", "rpow", "scale", "sin", "sinh", "sqr", "sqrt",
    "tan", "tanh", "up",
]

_OPTS = {"cache": True, "error_model": "numpy"}
INF = np.inf
NAN = np.nan
EPS = float(np.finfo(float).eps)
SUBNORMAL = 5e-324  # the smallest positive float, 2^-1074
REL = 16 * EPS
TINY = float(np.finfo(float).tiny)
TWO_PI = 2.0 * math.pi
TWO_PI_INV = 1.0 / (2.0 * math.pi)
PI_INV = 1.0 / math.pi
DELTA = 1e-9
TRIG_MAX_ARG = 1e6
HALF_PI_HI = float(np.nextafter(math.pi, INF)) / 2


@njit(**_OPTS)
def mn(a, b):
    """``np.minimum`` of two floats (NaN if either is NaN)."""
    return a if (a <= b or a != a) else b


@njit(**_OPTS)
def mx(a, b):
    """``np.maximum`` of two floats (NaN if either is NaN)."""
    return a if (a >= b or a != a) else b


@njit(**_OPTS)
def down(x):
    """A float below ``x`` by 1 or 2 ulp (``x`` itself if infinite or NaN).

    ``|x| eps + 2^-1074`` is at least one ulp of ``x`` (normal or subnormal),
    so the rounded difference is at most ``nextafter(x, -inf)``; cheaper than
    a call of ``np.nextafter``.
    """
    y = x - (abs(x) * EPS + SUBNORMAL)
    return y if y == y else x


@njit(**_OPTS)
def up(x):
    """A float above ``x`` by 1 or 2 ulp (``x`` itself if infinite or NaN)."""
    y = x + (abs(x) * EPS + SUBNORMAL)
    return y if y == y else x


@njit(**_OPTS)
def wdown(x):
    return x - (abs(x) * REL + TINY)


@njit(**_OPTS)
def wup(x):
    return x + (abs(x) * REL + TINY)


@njit(**_OPTS)
def add(al, ah, bl, bh):
    return down(al + bl), up(ah + bh)


@njit(**_OPTS)
def scale(c, al, ah):
    """Product with an exactly representable scalar ``c``."""
    if c == -1.0:
        return -ah, -al
    if c >= 0.0:
        return down(c * al), up(c * ah)
    return down(c * ah), up(c * al)


@njit(**_OPTS)
def mul(al, ah, bl, bh):
    p1, p2, p3, p4 = al * bl, al * bh, ah * bl, ah * bh
    return down(mn(mn(p1, p2), mn(p3, p4))), up(mx(mx(p1, p2), mx(p3, p4)))


@njit(**_OPTS)
def mul_point(a, bl, bh):
    """Product of a point ``a`` and an interval."""
    p1, p2 = a * bl, a * bh
    return down(mn(p1, p2)), up(mx(p1, p2))


@njit(**_OPTS)
def recip(lo, hi):
    if lo <= 0.0 and hi >= 0.0:
        return NAN, NAN
    return down(1.0 / hi), up(1.0 / lo)


@njit(**_OPTS)
def sqr(lo, hi):
    l2, h2 = lo * lo, hi * hi
    top = mx(l2, h2)
    bot = 0.0 if (lo <= 0.0 and hi >= 0.0) else mn(l2, h2)
    return mx(down(bot), 0.0), up(top)


@njit(**_OPTS)
def _ipow_pos(lo, hi, k):
    if k == 1:
        return lo, hi
    if k == 2:
        return sqr(lo, hi)
    plo, phi = np.power(lo, k), np.power(hi, k)
    if k % 2:
        return wdown(plo), wup(phi)
    top = mx(plo, phi)
    bot = 0.0 if (lo <= 0.0 and hi >= 0.0) else mn(plo, phi)
    return mx(wdown(bot), 0.0), wup(top)


@njit(**_OPTS)
def ipow(lo, hi, k):
    """Integer power ``x**k``, ``k != 0``."""
    if k < 0:
        a, b = _ipow_pos(lo, hi, -k)
        return recip(a, b)
    return _ipow_pos(lo, hi, k)


@njit(**_OPTS)
def rpow(lo, hi, r1, r2):
    """Real power, exponent in ``[r1, r2]`` of one sign, on ``x >= 0`` (``x > 0`` if ``r < 0``)."""
    if (lo < 0.0) if r1 > 0 else (lo <= 0.0):
        lo, hi = NAN, NAN
    if r1 < 0:
        lo, hi = hi, lo
    plo, phi = np.power(lo, r1), np.power(hi, r1)
    if r2 != r1:
        plo, phi = mn(plo, np.power(lo, r2)), mx(phi, np.power(hi, r2))
    return mx(wdown(plo), 0.0), wup(phi)


@njit(**_OPTS)
def sqrt(lo, hi):
    if lo < 0.0:
        return NAN, NAN
    return mx(down(np.sqrt(lo)), 0.0), up(np.sqrt(hi))


@njit(**_OPTS)
def exp(lo, hi):
    return mx(wdown(np.exp(lo)), 0.0), mn(wup(np.exp(hi)), INF)


@njit(**_OPTS)
def log(lo, hi):
    if lo <= 0.0:
        return NAN, NAN
    return wdown(np.log(lo)), wup(np.log(hi))


@njit(**_OPTS)
def _has_point(tlo, thi, offset):
    return np.floor(thi - offset + DELTA) >= np.ceil(tlo - offset - DELTA)


@njit(**_OPTS)
def _trig(lo, hi, vlo, vhi, max_at, min_at):
    rlo, rhi = mn(vlo, vhi), mx(vlo, vhi)
    tlo, thi = lo * TWO_PI_INV, hi * TWO_PI_INV
    full = (hi - lo >= TWO_PI) or (abs(lo) > TRIG_MAX_ARG) or (abs(hi) > TRIG_MAX_ARG)
    if full or _has_point(tlo, thi, max_at):
        rhi = 1.0
    if full or _has_point(tlo, thi, min_at):
        rlo = -1.0
    return mx(rlo - REL, -1.0), mn(rhi + REL, 1.0)


@njit(**_OPTS)
def sin(lo, hi):
    return _trig(lo, hi, np.sin(lo), np.sin(hi), 0.25, -0.25)


@njit(**_OPTS)
def cos(lo, hi):
    return _trig(lo, hi, np.cos(lo), np.cos(hi), 0.0, 0.5)


@njit(**_OPTS)
def tan(lo, hi):
    if (hi - lo >= math.pi) or _has_point(lo * PI_INV, hi * PI_INV, 0.5):
        return NAN, NAN
    return wdown(np.tan(lo)), wup(np.tan(hi))


@njit(**_OPTS)
def tanh(lo, hi):
    return mx(wdown(np.tanh(lo)), -1.0), mn(wup(np.tanh(hi)), 1.0)


@njit(**_OPTS)
def atan(lo, hi):
    return mx(wdown(np.arctan(lo)), -HALF_PI_HI), mn(wup(np.arctan(hi)), HALF_PI_HI)


@njit(**_OPTS)
def asin(lo, hi):
    if lo < -1.0 or hi > 1.0:
        return NAN, NAN
    return wdown(np.arcsin(lo)), wup(np.arcsin(hi))


@njit(**_OPTS)
def acos(lo, hi):
    if lo < -1.0 or hi > 1.0:
        return NAN, NAN
    return wdown(np.arccos(hi)), wup(np.arccos(lo))


@njit(**_OPTS)
def sinh(lo, hi):
    return wdown(np.sinh(lo)), wup(np.sinh(hi))


@njit(**_OPTS)
def cosh(lo, hi):
    clo, chi = np.cosh(lo), np.cosh(hi)
    bot = 1.0 if (lo <= 0.0 and hi >= 0.0) else mn(clo, chi)
    return mx(wdown(bot), 1.0), wup(mx(clo, chi))


@njit(**_OPTS)
def asinh(lo, hi):
    return wdown(np.arcsinh(lo)), wup(np.arcsinh(hi))


@njit(**_OPTS)
def acosh(lo, hi):
    if lo < 1.0:
        return NAN, NAN
    return wdown(np.arccosh(lo)), wup(np.arccosh(hi))


@njit(**_OPTS)
def atanh(lo, hi):
    if lo <= -1.0 or hi >= 1.0:
        return NAN, NAN
    return wdown(np.arctanh(lo)), wup(np.arctanh(hi))
