"""Scalar interval arithmetic and the tape interpreters of the compiled reach engine (numba).

The numba twin of :mod:`hierlt.dynamics.intervals` for one box: every
operation repeats the numpy one in the same order (outward rounding, the
widening of libm results, the exact ranges of ``sin``/``cos``), so a tape of
:meth:`hierlt.dynamics.intervals.IntervalFunction.tape` gives the numpy
bounds, to the last bit where numba's libm and numpy agree (``sin``, ``cos``;
numpy has its own ``exp``, ``log``, ``pow``..., which differ in the last ulp
and are widened all the same). :func:`_point` runs a point tape
(:func:`hierlt.reach.kernel.point_tape`) on a block of boxes with numpy's
arithmetic and the sine and cosine of :mod:`hierlt.dynamics.trig` (those of
the numpy reference's point functions, ``Dynamics.point_functions``).

This module is loaded through :func:`hierlt.reach.kernel._module`, under a
name keyed by its text and the constants it imports, so numba's cache
never holds stale machine code (see :mod:`hierlt.reach.kernel`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from llvmlite import ir
from numba import njit
from numba.core import types
from numba.extending import intrinsic

from hierlt.dynamics import trig
from hierlt.dynamics.intervals import (
    _DELTA,
    _PI_HI,
    _REL,
    _TINY,
    _TRIG_MAX_ARG,
    OP_ADD,
    OP_CONST,
    OP_IPOW,
    OP_MUL,
    OP_RPOW,
    OP_SCALE,
    OP_SQRT,
)

# point operations (hierlt.reach.kernel.point_tape)
P_CONST, P_ADD, P_SUB, P_MUL, P_DIV, P_NEG, P_POW, P_POWC, P_FUNC = range(9)
# functions: the order of hierlt.dynamics.intervals._FUNCS, then sqrt
F_EXP, F_LOG, F_SIN, F_COS, F_TAN, F_TANH, F_ATAN, F_ASIN, F_ACOS = range(9)
F_SINH, F_COSH, F_ASINH, F_ACOSH, F_ATANH, F_SQRT = range(9, 15)

_INF = np.inf
_NAN = np.nan
_TWO_PI = 2 * math.pi
_TWO_PI_INV = 1.0 / (2.0 * math.pi)
_PI_INV = 1.0 / math.pi
#: numba options; the hot functions do not allocate and run without reference counting
OPTS: dict[str, Any] = {"cache": True, "nogil": True, "error_model": "numpy"}
HOT: dict[str, Any] = {**OPTS, "_nrt": False}


TRIG_MAX = trig.TRIG_MAX
_sincos = njit(inline="always", error_model="numpy")(trig.sincos)


# ----------------------------------------------------------- scalar helpers
@intrinsic
def _bits(typingctx, x):
    """The IEEE bits of a float64 as an int64."""
    return types.int64(types.float64), lambda ctx, b, sig, args: b.bitcast(args[0], ir.IntType(64))


@intrinsic
def _float(typingctx, i):
    """The float64 of IEEE bits in an int64."""
    return types.float64(types.int64), lambda ctx, b, sig, args: b.bitcast(args[0], ir.DoubleType())


@njit(**OPTS)
def _down(x):
    """``np.nextafter(x, -inf)`` (the library call costs 17 ns, this 2)."""
    if x != x or x == -_INF:
        return x
    if x == 0.0:
        return -5e-324
    return _float(_bits(x) - 1) if x > 0.0 else _float(_bits(x) + 1)


@njit(**OPTS)
def _up(x):
    """``np.nextafter(x, inf)``."""
    if x != x or x == _INF:
        return x
    if x == 0.0:
        return 5e-324
    return _float(_bits(x) + 1) if x > 0.0 else _float(_bits(x) - 1)


@njit(**OPTS)
def _wdown(x):
    return x - (abs(x) * _REL + _TINY)


@njit(**OPTS)
def _wup(x):
    return x + (abs(x) * _REL + _TINY)


@njit(**OPTS)
def _min(a, b):  # np.minimum: NaN propagates
    return a if (a < b or a != a) else b


@njit(**OPTS)
def _max(a, b):
    return a if (a > b or a != a) else b


@njit(**OPTS)
def _fn(k, x):
    """The libm function number ``k`` (``F_*``)."""
    if k == F_EXP:
        return math.exp(x)
    if k == F_LOG:
        return math.log(x)
    if k == F_SIN:
        return math.sin(x)
    if k == F_COS:
        return math.cos(x)
    if k == F_TAN:
        return math.tan(x)
    if k == F_TANH:
        return math.tanh(x)
    if k == F_ATAN:
        return math.atan(x)
    if k == F_ASIN:
        return math.asin(x)
    if k == F_ACOS:
        return math.acos(x)
    if k == F_SINH:
        return math.sinh(x)
    if k == F_COSH:
        return math.cosh(x)
    if k == F_ASINH:
        return math.asinh(x)
    if k == F_ACOSH:
        return math.acosh(x)
    if k == F_ATANH:
        return math.atanh(x)
    return math.sqrt(x)


# ------------------------------------------------------ interval operations
@njit(**OPTS)
def _has_point(tlo, thi, offset):
    return math.floor(thi - offset + _DELTA) >= math.ceil(tlo - offset - _DELTA)


@njit(**OPTS)
def _recip(lo, hi):
    if lo <= 0.0 and hi >= 0.0:
        return _NAN, _NAN
    return _down(1.0 / hi), _up(1.0 / lo)


@njit(**OPTS)
def _sqr(lo, hi):
    l2, h2 = lo * lo, hi * hi
    mx = _max(l2, h2)
    mn = 0.0 if (lo <= 0.0 and hi >= 0.0) else _min(l2, h2)
    return _max(_down(mn), 0.0), _up(mx)


@njit(**OPTS)
def _ipow(lo, hi, k):
    m = -k if k < 0 else k
    if m == 1:
        rlo, rhi = lo, hi
    elif m == 2:
        rlo, rhi = _sqr(lo, hi)
    else:
        plo, phi = math.pow(lo, m), math.pow(hi, m)
        if m % 2:
            rlo, rhi = _wdown(plo), _wup(phi)
        else:
            mn = 0.0 if (lo <= 0.0 and hi >= 0.0) else _min(plo, phi)
            rlo, rhi = _max(_wdown(mn), 0.0), _wup(_max(plo, phi))
    if k < 0:
        return _recip(rlo, rhi)
    return rlo, rhi


@njit(**OPTS)
def _rpow(lo, hi, r1, r2):
    if (lo < 0.0) if r1 > 0 else (lo <= 0.0):
        lo, hi = _NAN, _NAN
    if r1 < 0:
        lo, hi = hi, lo
    plo, phi = math.pow(lo, r1), math.pow(hi, r1)
    if r2 != r1:
        plo, phi = _min(plo, math.pow(lo, r2)), _max(phi, math.pow(hi, r2))
    return _max(_wdown(plo), 0.0), _wup(phi)


@njit(**OPTS)
def _trig(lo, hi, k, max_at, min_at):
    vlo, vhi = _fn(k, lo), _fn(k, hi)
    rlo, rhi = _min(vlo, vhi), _max(vlo, vhi)
    tlo, thi = lo * _TWO_PI_INV, hi * _TWO_PI_INV
    full = (hi - lo >= _TWO_PI) or abs(lo) > _TRIG_MAX_ARG or abs(hi) > _TRIG_MAX_ARG
    if full or _has_point(tlo, thi, max_at):
        rhi = 1.0
    if full or _has_point(tlo, thi, min_at):
        rlo = -1.0
    return _max(rlo - _REL, -1.0), _min(rhi + _REL, 1.0)


@njit(**OPTS)
def _ifunc(k, lo, hi):
    """Interval function number ``k`` (``F_*``), as :data:`hierlt.dynamics.intervals._FUNCS`."""
    if k == F_SIN:
        return _trig(lo, hi, k, 0.25, -0.25)
    if k == F_COS:
        return _trig(lo, hi, k, 0.0, 0.5)
    if k == F_TAN:
        if (hi - lo >= math.pi) or _has_point(lo * _PI_INV, hi * _PI_INV, 0.5):
            lo, hi = _NAN, _NAN
        return _wdown(math.tan(lo)), _wup(math.tan(hi))
    if k == F_COSH:
        clo, chi = math.cosh(lo), math.cosh(hi)
        mn = 1.0 if (lo <= 0.0 and hi >= 0.0) else _min(clo, chi)
        return _max(_wdown(mn), 1.0), _wup(_max(clo, chi))
    if k == F_LOG and lo <= 0.0:
        lo, hi = _NAN, _NAN
    elif (k == F_ASIN or k == F_ACOS) and (lo < -1.0 or hi > 1.0):
        lo, hi = _NAN, _NAN
    elif k == F_ACOSH and lo < 1.0:
        lo, hi = _NAN, _NAN
    elif k == F_ATANH and (lo <= -1.0 or hi >= 1.0):
        lo, hi = _NAN, _NAN
    flo, fhi = _fn(k, lo), _fn(k, hi)
    if k == F_ACOS:
        flo, fhi = fhi, flo
    rlo, rhi = _wdown(flo), _wup(fhi)
    if k == F_EXP:
        return _max(rlo, 0.0), _min(rhi, _INF)
    if k == F_TANH:
        return _max(rlo, -1.0), _min(rhi, 1.0)
    if k == F_ATAN:
        return _max(rlo, -_PI_HI / 2), _min(rhi, _PI_HI / 2)
    return rlo, rhi


@njit(**HOT)
def _interval(code, par, nsym, vlo, vhi):
    """Run an interval tape: slots ``[0, nsym)`` of ``vlo, vhi`` are the arguments."""
    for k in range(code.shape[0]):
        op, a, b = code[k, 0], code[k, 1], code[k, 2]
        s = nsym + k
        if op == OP_CONST:
            vlo[s], vhi[s] = par[k, 0], par[k, 1]
        elif op == OP_ADD:
            vlo[s], vhi[s] = _down(vlo[a] + vlo[b]), _up(vhi[a] + vhi[b])
        elif op == OP_MUL:
            p1, p2 = vlo[a] * vlo[b], vlo[a] * vhi[b]
            p3, p4 = vhi[a] * vlo[b], vhi[a] * vhi[b]
            vlo[s] = _down(_min(_min(p1, p2), _min(p3, p4)))
            vhi[s] = _up(_max(_max(p1, p2), _max(p3, p4)))
        elif op == OP_SCALE:
            c = par[k, 0]
            if c == -1.0:
                vlo[s], vhi[s] = -vhi[a], -vlo[a]
            elif c >= 0.0:
                vlo[s], vhi[s] = _down(c * vlo[a]), _up(c * vhi[a])
            else:
                vlo[s], vhi[s] = _down(c * vhi[a]), _up(c * vlo[a])
        elif op == OP_IPOW:
            vlo[s], vhi[s] = _ipow(vlo[a], vhi[a], code[k, 3])
        elif op == OP_RPOW:
            vlo[s], vhi[s] = _rpow(vlo[a], vhi[a], par[k, 0], par[k, 1])
        elif op == OP_SQRT:
            lo, hi = vlo[a], vhi[a]
            if lo < 0.0:
                lo, hi = _NAN, _NAN
            vlo[s], vhi[s] = _max(_down(math.sqrt(lo)), 0.0), _up(math.sqrt(hi))
        else:  # OP_FUNC
            vlo[s], vhi[s] = _ifunc(code[k, 3], vlo[a], vhi[a])


@njit(**HOT)
def _fn_block(k, x, out, nb):
    """``out[:nb] = fn_k(x[:nb])``; sin and cos are :func:`hierlt.dynamics.trig.sin` and
    ``cos`` (their own polynomials, several columns per SIMD instruction)."""
    if k == F_SIN or k == F_COS:
        j = 0 if k == F_SIN else 1
        for t in range(nb):  # a SIMD loop
            out[t] = _sincos(x[t])[j]
        for t in range(nb):
            if not abs(x[t]) <= TRIG_MAX:
                out[t] = _fn(k, x[t])
    else:
        for t in range(nb):
            out[t] = _fn(k, x[t])


@njit(**HOT)
def _point(code, par, start, stop, nsym, v, nb):
    """Run operations ``[start, stop)`` of a point tape on columns ``[0, nb)`` of v (K, B)."""
    for k in range(start, stop):
        op, a, b = code[k, 0], code[k, 1], code[k, 2]
        o, x = v[nsym + k], v[a]
        if op == P_CONST:
            c = par[k, 0]
            for t in range(nb):
                o[t] = c
        elif op == P_ADD:
            y = v[b]
            for t in range(nb):
                o[t] = x[t] + y[t]
        elif op == P_SUB:
            y = v[b]
            for t in range(nb):
                o[t] = x[t] - y[t]
        elif op == P_MUL:
            y = v[b]
            for t in range(nb):
                o[t] = x[t] * y[t]
        elif op == P_DIV:
            y = v[b]
            for t in range(nb):
                o[t] = x[t] / y[t]
        elif op == P_NEG:
            for t in range(nb):
                o[t] = -x[t]
        elif op == P_POW:
            y = v[b]
            for t in range(nb):
                o[t] = math.pow(x[t], y[t])
        elif op == P_POWC:  # numpy's fast paths of array ** scalar
            c = par[k, 0]
            for t in range(nb):
                if c == 2.0:
                    o[t] = x[t] * x[t]
                elif c == 0.5:
                    o[t] = math.sqrt(x[t])
                elif c == -1.0:
                    o[t] = 1.0 / x[t]
                elif c == 1.0:
                    o[t] = x[t]
                elif c == 0.0:
                    o[t] = 1.0
                else:
                    o[t] = math.pow(x[t], c)
        else:  # P_FUNC
            _fn_block(code[k, 3], x, o, nb)
