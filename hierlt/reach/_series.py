"""Truncated power series in interval arithmetic (Taylor-mode automatic differentiation).

A series is a list ``[c_0, ..., c_{L-1}]`` of intervals ``(lo, hi)`` (arrays of
one shape, or floats); it stands for every function ``sum_k x_k t^k`` with
``x_k`` in ``c_k``. Every operation returns, coefficient by coefficient, an
interval that contains the corresponding Taylor coefficient of the result for
every choice of the ``x_k`` in their intervals. The recurrences are the
classical ones (Moore 1966; Griewank and Walther, *Evaluating Derivatives*,
ch. 13), each written as ``t' = a' w``:

* ``t = exp(a)``: ``w = t``;  ``t = log(a)``: ``w = 1/a``;
* ``(s, c) = (sin a, cos a)``: ``s' = a' c``, ``c' = -a' s`` (sinh, cosh alike);
* ``t = tan(a)``: ``w = 1 + t^2``; ``t = tanh(a)``: ``w = 1 - t^2``;
* ``t = atan(a)``: ``w = 1/(1 + a^2)``;

and then ``t_k = (1/k) sum_{j=1..k} j a_j w_{k-j}``. Real powers use
``p_k = 1/(k a_0) sum_{j=1..k} ((r + 1) j - k) a_j p_{k-j}``; reciprocals
``r_k = -r_0 sum_{i=1..k} a_i r_{k-i}``. Order 0 is the interval extension of
:mod:`hierlt.dynamics.intervals` (exact ranges of sin/cos, libm results widened
by 16 eps). Every ``+ - * /`` rounds outward by one ulp (correctly rounded IEEE
operations); multiplication and division by the integers ``j`` and ``k`` are
rounded outward too.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import sympy as sp

from hierlt.dynamics.intervals import (
    _FUNCS,
    _add,
    _Domain,
    _down,
    _ipow,
    _mul,
    _recip,
    _rpow,
    _sqr,
    _sqrt,
    _up,
    constant_interval,
)
from hierlt.errors import InputError

__all__ = ["SeriesFunction", "ZERO", "series_const"]

#: The exact zero coefficient (skipped in products).
ZERO = (0.0, 0.0)
_ONE = (1.0, 1.0)


def series_const(c, length: int) -> list:
    """The constant ``c`` (an interval) as a series of ``length`` coefficients."""
    return [c] + [ZERO] * (length - 1)


def _neg(x):
    return x if x is ZERO else (-x[1], -x[0])


def _plus(x, y):
    if x is ZERO:
        return y
    return x if y is ZERO else _add(x, y)


def _times_int(x, j: int):  # j >= 1
    return x if j == 1 or x is ZERO else (_down(j * x[0]), _up(j * x[1]))


def _div_int(x, k: int):  # k >= 1
    return x if k == 1 or x is ZERO else (_down(x[0] / k), _up(x[1] / k))


def _dot(terms):
    out = ZERO
    for x, y in terms:
        if x is not ZERO and y is not ZERO:
            out = _plus(out, _mul(x, y))
    return out


def s_add(a: list, b: list) -> list:
    return [_plus(x, y) for x, y in zip(a, b)]


def s_sub(a: list, b: list) -> list:
    return [_plus(x, _neg(y)) for x, y in zip(a, b)]


def s_mul(a: list, b: list) -> list:
    L = min(len(a), len(b))
    return [_dot((a[i], b[k - i]) for i in range(k + 1)) for k in range(L)]


def s_sqr(a: list) -> list:
    out = [_sqr(a[0])]
    for k in range(1, len(a)):
        half = _dot((a[i], a[k - i]) for i in range((k + 1) // 2))
        s = _times_int(half, 2)
        if k % 2 == 0 and a[k // 2] is not ZERO:
            s = _plus(s, _sqr(a[k // 2]))
        out.append(s)
    return out


def s_recip(a: list, dom: _Domain, what: str) -> list:
    r = [_recip(a[0], dom, what)]
    for k in range(1, len(a)):
        r.append(_neg(_mul(r[0], _dot((a[i], r[k - i]) for i in range(1, k + 1)))))
    return r


def _integ(a: list, w: list, k: int):
    """``t_k`` of ``t' = a' w``: ``(1/k) sum_{j=1..k} j a_j w_{k-j}``."""
    return _div_int(_dot((_times_int(a[j], j), w[k - j]) for j in range(1, k + 1)), k)


def s_exp(a: list, dom: _Domain, what: str) -> list:
    t = [_FUNCS[sp.exp](a[0], dom, what)]
    for k in range(1, len(a)):
        t.append(_integ(a, t, k))
    return t


def s_log(a: list, dom: _Domain, what: str) -> list:
    w = s_recip(a, dom, what)
    return [_FUNCS[sp.log](a[0], dom, what)] + [_integ(a, w, k) for k in range(1, len(a))]


def s_atan(a: list, dom: _Domain, what: str) -> list:
    w = s_recip(s_add(series_const(_ONE, len(a)), s_sqr(a)), dom, what)
    return [_FUNCS[sp.atan](a[0], dom, what)] + [_integ(a, w, k) for k in range(1, len(a))]


def s_sincos(a: list, dom: _Domain, what: str, hyperbolic: bool) -> tuple[list, list]:
    f_s, f_c = (sp.sinh, sp.cosh) if hyperbolic else (sp.sin, sp.cos)
    s, c = [_FUNCS[f_s](a[0], dom, what)], [_FUNCS[f_c](a[0], dom, what)]
    for k in range(1, len(a)):
        sk, ck = _integ(a, c, k), _integ(a, s, k)
        s.append(sk)
        c.append(ck if hyperbolic else _neg(ck))
    return s, c


def s_tan(a: list, dom: _Domain, what: str, hyperbolic: bool) -> list:
    t = [_FUNCS[sp.tanh if hyperbolic else sp.tan](a[0], dom, what)]
    w: list = []
    for k in range(1, len(a)):
        m = k - 1  # w_m = [m == 0] -+ (t^2)_m
        sq = _dot((t[i], t[m - i]) for i in range(m + 1))
        sq = _neg(sq) if hyperbolic else sq
        w.append(_plus(_ONE, sq) if m == 0 else sq)
        t.append(_integ(a, w, k))
    return t


def s_rpow(a: list, r: tuple[float, float], dom: _Domain, what: str) -> list:
    """``a ** r`` for a real ``r`` in the interval ``r`` (one sign), ``a_0 > 0`` beyond order 0."""
    if r == (0.5, 0.5):
        p = [_sqrt(a[0], dom, what)]
    else:
        p = [_rpow(a[0], r[0], r[1], dom, what)]
    if len(a) == 1:
        return p
    inv = _recip(a[0], dom, what)
    r1 = _add(r, _ONE)
    for k in range(1, len(a)):
        terms = []
        for j in range(1, k + 1):
            cj = _add(_mul(r1, (float(j), float(j))), (-float(k), -float(k)))
            terms.append((_mul(cj, a[j]), p[k - j]))
        p.append(_div_int(_mul(inv, _dot(terms)), k))
    return p


def s_ipow(a: list, k: int, dom: _Domain, what: str) -> list:
    if k < 0:
        return s_recip(s_ipow(a, -k, dom, what), dom, what)
    if k == 1:
        return a
    half = s_ipow(a, k // 2, dom, what)
    out = s_sqr(half)
    if k % 2:
        out = s_mul(out, a)
    if len(out) and k > 2:  # order 0: the tight interval power
        lo, hi = _ipow(a[0], k, dom, what)
        out[0] = (np.maximum(out[0][0], lo), np.minimum(out[0][1], hi))
    return out


_UNARY: dict[type, Callable] = {
    sp.exp: s_exp,
    sp.log: s_log,
    sp.atan: s_atan,
    sp.sin: lambda a, dom, w: s_sincos(a, dom, w, False)[0],
    sp.cos: lambda a, dom, w: s_sincos(a, dom, w, False)[1],
    sp.sinh: lambda a, dom, w: s_sincos(a, dom, w, True)[0],
    sp.cosh: lambda a, dom, w: s_sincos(a, dom, w, True)[1],
    sp.tan: lambda a, dom, w: s_tan(a, dom, w, False),
    sp.tanh: lambda a, dom, w: s_tan(a, dom, w, True),
}


class SeriesFunction:
    """Sympy expressions evaluated on interval series.

    Parameters
    ----------
    exprs : sequence of sympy expressions
    symbols : sequence of sympy symbols
        The order of the arguments of :meth:`eval`.

    Raises
    ------
    InputError
        If an expression uses a function the series arithmetic lacks (the
        supported ones: ``+ - * /``, powers, ``sqrt``, ``exp``, ``log``,
        ``sin``, ``cos``, ``tan``, ``sinh``, ``cosh``, ``tanh``, ``atan``).
    """

    def __init__(self, exprs: Sequence[sp.Expr], symbols: Sequence[sp.Symbol]) -> None:
        self.exprs = list(exprs)
        self.symbols = list(symbols)
        for e in self.exprs:
            for sub in sp.preorder_traversal(e):
                if isinstance(sub, sp.Function) and type(sub) not in _UNARY:
                    raise InputError(
                        f"synthesis.validated: the function {type(sub).__name__} in {e} has no "
                        f"Taylor series arithmetic; supported: {', '.join(f.__name__ for f in _UNARY)}, sqrt"
                    )
        self._nsym = len(self.symbols)
        self._tapes = []
        for e in self.exprs:
            slots = {sym: k for k, sym in enumerate(self.symbols)}
            tape: list = []
            out = self._compile(e, slots, tape)
            self._tapes.append((tape, out))

    def eval(self, i: int, args: Sequence[list], length: int, dom: _Domain) -> list:
        """Series of expression ``i`` with the argument series ``args`` (``length`` coefficients)."""
        vals: list = list(args)
        tape, out = self._tapes[i]
        for fn, slots in tape:
            vals.append(fn(length, dom, *(vals[k] for k in slots)))
        return vals[out]

    def _compile(self, e: sp.Basic, slots: dict, tape: list) -> int:
        """Post-order tape of ``e``: appends ``(fn(L, dom, *args), arg_slots)``; returns its slot."""
        if e in slots:
            return slots[e]
        what = str(e)
        if e.is_number:
            c = constant_interval(e)
            tape.append((lambda L, dom, c=c: series_const(c, L), ()))
        elif isinstance(e, sp.Add | sp.Mul):
            coeff, factors = e.as_coeff_mul() if isinstance(e, sp.Mul) else (1, e.args)
            op = s_mul if isinstance(e, sp.Mul) else s_add
            k = self._compile(factors[0], slots, tape)
            for f in factors[1:]:
                b = self._compile(f, slots, tape)
                tape.append((lambda L, dom, x, y, op=op: op(x, y), (k, b)))
                k = self._nsym + len(tape) - 1
            if coeff != 1:
                c = constant_interval(coeff)
                tape.append((lambda L, dom, x, c=c: s_mul(series_const(c, L), x), (k,)))
        elif isinstance(e, sp.Pow):
            base, ex = e.args
            b = self._compile(base, slots, tape)
            if ex.is_number and ex.is_real and constant_interval(ex)[0] * constant_interval(ex)[1] > 0:
                r = constant_interval(ex)
                if r[0] == r[1] and float(r[0]).is_integer():
                    tape.append((lambda L, dom, x, k=int(r[0]), w=what: s_ipow(x, k, dom, w), (b,)))
                else:
                    tape.append((lambda L, dom, x, r=r, w=what: s_rpow(x, r, dom, w), (b,)))
            else:  # b ** x = exp(x log b)
                x = self._compile(ex, slots, tape)
                tape.append((lambda L, dom, bb, xx, w=what: s_exp(s_mul(xx, s_log(bb, dom, w)), dom, w),
                             (b, x)))
        elif isinstance(e, sp.Function):
            a = self._compile(e.args[0], slots, tape)
            unary = _UNARY[type(e)]
            tape.append((lambda L, dom, x, f=unary, w=what: f(x, dom, w), (a,)))
        else:
            raise InputError(f"synthesis.validated: unsupported operation in {what}")
        slots[e] = self._nsym + len(tape) - 1
        return slots[e]
