"""Vectorized interval arithmetic compiled from sympy expressions.

:func:`compile_interval` turns a sympy expression into a function on numpy
arrays of interval bounds: every symbol is given as a pair of arrays
``(lo, hi)`` of one shape ``(N,)`` (or anything that broadcasts), and the
function returns arrays ``(lo, hi)`` that provably enclose the range of the
expression over the box.

Soundness with floating point
-----------------------------
Every operation rounds outward:

* ``+ - * /`` and ``sqrt`` are correctly rounded in IEEE arithmetic, so one
  ``np.nextafter`` step toward -inf/+inf per operation encloses the exact result;
* transcendental functions (``exp``, ``log``, ``sin``, ...) of numpy are only
  accurate to a few ulp (SIMD implementations promise <= 4 ulp), so their
  results are widened by ``16 eps`` relative plus the smallest normal number;
* constants that are not exactly representable (``pi``, ``E``, ``0.3``,
  ``1/3``) become 1-ulp intervals around the nearest double;
* ``sin``/``cos`` ranges are exact: the extrema ``k pi/2`` inside the interval
  are located, an interval at least ``2 pi`` wide gives ``[-1, 1]``.

Domain
------
Division by an interval containing 0, ``log``/``sqrt``/real powers of
negative numbers, ``tan`` across a pole, ``asin``/``acos`` outside
``[-1, 1]`` ... raise :class:`~hierlt.errors.DomainError` naming the
subexpression (``strict=True``, the default); with ``strict=False`` the
offending elements get NaN bounds instead, so that a batch caller can treat
them one by one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from fractions import Fraction
from typing import Any

import numpy as np
import sympy as sp
from numpy.typing import NDArray

from hierlt.errors import DomainError, InputError, ProblemFileError

__all__ = [
    "FUNCTION_NAMES",
    "IntervalFunction",
    "SUPPORTED_FUNCTIONS",
    "compile_interval",
    "compile_interval_many",
    "constant_interval",
]

Array = NDArray[np.float64]
Bound = Array | float
Interval = tuple[Bound, Bound]

_INF = np.inf
_REL = 16 * np.finfo(float).eps  # widening of libm results (>= 8 ulp)
_TINY = np.finfo(float).tiny  # smallest normal: covers underflow to 0
_TWO_PI_INV = 1.0 / (2.0 * math.pi)
_PI_INV = 1.0 / math.pi
_DELTA = 1e-9  # tolerance (in periods) when locating extrema: errs on the wide side
_TRIG_MAX_ARG = 1e6  # beyond this |x| sin/cos give [-1, 1]
_PI_LO, _PI_HI = np.nextafter(math.pi, -_INF), np.nextafter(math.pi, _INF)


def _down(x: Bound) -> Bound:
    return np.nextafter(x, -_INF)


def _up(x: Bound) -> Bound:
    return np.nextafter(x, _INF)


def _wdown(x: Bound) -> Bound:
    """Widen a libm result downward by ~8-16 ulp."""
    return x - (np.abs(x) * _REL + _TINY)


def _wup(x: Bound) -> Bound:
    return x + (np.abs(x) * _REL + _TINY)


class _Domain:
    """Reports or masks the elements that leave a function's domain."""

    def __init__(self, strict: bool) -> None:
        self.strict = strict

    def __call__(self, bad, lo: Bound, hi: Bound, what: str) -> Interval:
        if not np.any(bad):
            return lo, hi
        if self.strict:
            raise DomainError(what)
        lo = np.where(bad, np.nan, lo)
        hi = np.where(bad, np.nan, hi)
        return lo, hi


# ---------------------------------------------------------------- operations
def _add(a: Interval, b: Interval) -> Interval:
    return _down(a[0] + b[0]), _up(a[1] + b[1])


def _scale(c: float, a: Interval) -> Interval:
    """Product with an exactly representable scalar ``c``."""
    if c == -1.0:
        return -a[1], -a[0]
    if c >= 0.0:
        return _down(c * a[0]), _up(c * a[1])
    return _down(c * a[1]), _up(c * a[0])


def _mul(a: Interval, b: Interval) -> Interval:
    alo, ahi = a
    blo, bhi = b
    if alo is ahi and blo is bhi:  # two points
        p = alo * blo
        return _down(p), _up(p)
    if alo is ahi:  # point times interval
        alo, ahi, blo, bhi = blo, bhi, alo, ahi
    if blo is bhi:
        p1, p2 = alo * blo, ahi * blo
        return _down(np.minimum(p1, p2)), _up(np.maximum(p1, p2))
    p1, p2, p3, p4 = alo * blo, alo * bhi, ahi * blo, ahi * bhi
    lo = np.minimum(np.minimum(p1, p2), np.minimum(p3, p4))
    hi = np.maximum(np.maximum(p1, p2), np.maximum(p3, p4))
    return _down(lo), _up(hi)


def _recip(a: Interval, dom: _Domain, what: str) -> Interval:
    lo, hi = a
    bad = (lo <= 0.0) & (hi >= 0.0)
    lo, hi = dom(bad, lo, hi, f"division by an interval containing 0 in {what}")
    with np.errstate(divide="ignore", invalid="ignore"):
        return _down(1.0 / hi), _up(1.0 / lo)


def _sqr(a: Interval) -> Interval:
    lo, hi = a
    with np.errstate(over="ignore"):  # inf bounds are sound; _down(inf) is the largest double
        l2, h2 = lo * lo, hi * hi
    mx = np.maximum(l2, h2)
    mn = np.where((lo <= 0.0) & (hi >= 0.0), 0.0, np.minimum(l2, h2))
    return np.maximum(_down(mn), 0.0), _up(mx)


def _ipow(a: Interval, k: int, dom: _Domain, what: str) -> Interval:
    """Integer power ``x**k``, ``k != 0``."""
    if k < 0:
        return _recip(_ipow(a, -k, dom, what), dom, what)
    if k == 1:
        return a
    if k == 2:
        return _sqr(a)
    lo, hi = a
    with np.errstate(over="ignore"):
        plo, phi = np.power(lo, k), np.power(hi, k)
    if k % 2:  # odd: increasing
        return _wdown(plo), _wup(phi)
    mx = np.maximum(plo, phi)
    mn = np.where((lo <= 0.0) & (hi >= 0.0), 0.0, np.minimum(plo, phi))
    return np.maximum(_wdown(mn), 0.0), _wup(mx)


def _rpow(a: Interval, r1: float, r2: float, dom: _Domain, what: str) -> Interval:
    """Real power ``x**r``, ``r`` in ``[r1, r2]`` of one sign, on ``x >= 0`` (``x > 0`` if ``r < 0``).

    For fixed ``x`` the power is monotone in ``r``, so the extremes are among
    the endpoint powers; ``r1 < r2`` covers an exponent that is not exactly
    representable (such as 1/3).
    """
    lo, hi = a
    bad = lo < 0.0 if r1 > 0 else lo <= 0.0
    reach = "below 0" if r1 > 0 else "0"
    lo, hi = dom(bad, lo, hi, f"real power of an interval reaching {reach} in {what}")
    if r1 < 0:
        lo, hi = hi, lo  # decreasing in x
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        plo, phi = np.power(lo, r1), np.power(hi, r1)
        if r2 != r1:
            plo, phi = np.minimum(plo, np.power(lo, r2)), np.maximum(phi, np.power(hi, r2))
    return np.maximum(_wdown(plo), 0.0), _wup(phi)


def _sqrt(a: Interval, dom: _Domain, what: str) -> Interval:
    lo, hi = a
    lo, hi = dom(lo < 0.0, lo, hi, f"sqrt of an interval reaching below 0 in {what}")
    return np.maximum(_down(np.sqrt(lo)), 0.0), _up(np.sqrt(hi))


def _monotone(fn: Callable, increasing: bool = True) -> Callable:
    def op(a: Interval, dom: _Domain, what: str) -> Interval:
        with np.errstate(over="ignore"):
            flo, fhi = fn(a[0]), fn(a[1])
        if not increasing:
            flo, fhi = fhi, flo
        return _wdown(flo), _wup(fhi)

    return op


def _checked(fn: Callable, bad: Callable, why: str, increasing: bool = True) -> Callable:
    inner = _monotone(fn, increasing)

    def op(a: Interval, dom: _Domain, what: str) -> Interval:
        a = dom(bad(*a), a[0], a[1], f"{why} in {what}")
        with np.errstate(divide="ignore", invalid="ignore"):
            return inner(a, dom, what)

    return op


def _has_point(tlo: Bound, thi: Bound, offset: float) -> Any:
    """Whether an integer ``k`` lies in ``[tlo - offset, thi - offset]`` (widened)."""
    return np.floor(thi - offset + _DELTA) >= np.ceil(tlo - offset - _DELTA)


def _trig(fn: Callable, max_at: float, min_at: float) -> Callable:
    """Exact range of ``sin``/``cos``: extrema at ``2 pi (k + max_at/min_at)``."""

    def op(a: Interval, dom: _Domain, what: str) -> Interval:
        lo, hi = a
        vlo, vhi = fn(lo), fn(hi)
        rlo, rhi = np.minimum(vlo, vhi), np.maximum(vlo, vhi)
        tlo, thi = lo * _TWO_PI_INV, hi * _TWO_PI_INV
        full = (hi - lo >= 2 * math.pi) | (np.abs(lo) > _TRIG_MAX_ARG) | (np.abs(hi) > _TRIG_MAX_ARG)
        rhi = np.where(full | _has_point(tlo, thi, max_at), 1.0, rhi)
        rlo = np.where(full | _has_point(tlo, thi, min_at), -1.0, rlo)
        # libm error of sin/cos is absolute in [-1, 1]: widen by 16 eps, clip
        return np.maximum(rlo - _REL, -1.0), np.minimum(rhi + _REL, 1.0)

    return op


def _tan(a: Interval, dom: _Domain, what: str) -> Interval:
    lo, hi = a
    bad = (hi - lo >= math.pi) | _has_point(lo * _PI_INV, hi * _PI_INV, 0.5)
    lo, hi = dom(bad, lo, hi, f"tan of an interval containing a pole pi/2 + k pi in {what}")
    return _wdown(np.tan(lo)), _wup(np.tan(hi))


def _cosh(a: Interval, dom: _Domain, what: str) -> Interval:
    lo, hi = a
    with np.errstate(over="ignore"):
        clo, chi = np.cosh(lo), np.cosh(hi)
    mn = np.where((lo <= 0.0) & (hi >= 0.0), 1.0, np.minimum(clo, chi))
    return np.maximum(_wdown(mn), 1.0), _wup(np.maximum(clo, chi))


def _clip(op: Callable, lower: float, upper: float) -> Callable:
    """Intersect with a known range of the function (keeps NaN)."""

    def clipped(a: Interval, dom: _Domain, what: str) -> Interval:
        lo, hi = op(a, dom, what)
        return np.maximum(lo, lower), np.minimum(hi, upper)

    return clipped


_FUNCS: dict[type, Callable] = {
    sp.exp: _clip(_monotone(np.exp), 0.0, _INF),
    sp.log: _checked(np.log, lambda lo, hi: lo <= 0.0, "log of an interval reaching 0 or below"),
    sp.sin: _trig(np.sin, 0.25, -0.25),
    sp.cos: _trig(np.cos, 0.0, 0.5),
    sp.tan: _tan,
    sp.tanh: _clip(_monotone(np.tanh), -1.0, 1.0),
    sp.atan: _clip(_monotone(np.arctan), -_PI_HI / 2, _PI_HI / 2),
    sp.asin: _checked(np.arcsin, lambda lo, hi: (lo < -1.0) | (hi > 1.0), "asin outside [-1, 1]"),
    sp.acos: _checked(
        np.arccos, lambda lo, hi: (lo < -1.0) | (hi > 1.0), "acos outside [-1, 1]", increasing=False
    ),
    sp.sinh: _monotone(np.sinh),
    sp.cosh: _cosh,
    sp.asinh: _monotone(np.arcsinh),
    sp.acosh: _checked(np.arccosh, lambda lo, hi: lo < 1.0, "acosh of an interval reaching below 1"),
    sp.atanh: _checked(
        np.arctanh, lambda lo, hi: (lo <= -1.0) | (hi >= 1.0), "atanh outside (-1, 1)"
    ),
}

#: Names of the functions the interval compiler accepts (besides ``sqrt`` and powers).
SUPPORTED_FUNCTIONS: tuple[str, ...] = tuple(f.__name__ for f in _FUNCS) + ("sqrt",)

#: The sympy function class of each name in :data:`SUPPORTED_FUNCTIONS` but ``sqrt``, to its
#: name; its position is its number in ``OP_FUNC`` codes.
FUNCTION_NAMES: dict[type, str] = {f: f.__name__ for f in _FUNCS}
_FUNC_IDS: dict[type, int] = {f: i for i, f in enumerate(_FUNCS)}
_BY_ID: tuple[Callable, ...] = tuple(_FUNCS.values())


def constant_interval(expr: sp.Expr) -> tuple[float, float]:
    """Degenerate interval ``(lo, hi)`` of a sympy number, widened by 1 ulp unless exact."""
    if expr.is_Rational:
        exact = Fraction(int(expr.p), int(expr.q))
        x = float(exact)  # correctly rounded
        if Fraction(x) == exact:
            return x, x
        return float(_down(x)), float(_up(x))
    if expr.is_Float:
        x = float(expr)
        try:
            if Fraction(str(expr)) == Fraction(x):
                return x, x
        except ValueError:
            pass
        return float(_down(x)), float(_up(x))
    value = sp.N(expr, 40)
    if not value.is_real or not value.is_finite:
        raise DomainError(f"constant {expr} is not a finite real number")
    x = float(value)
    return float(_down(x)), float(_up(x))


#: Operation codes of :attr:`_Tape.codes`, read by the compiled reach engine
#: (:mod:`hierlt.reach._kernel`): ``(op, a, b, k, p1, p2)`` with argument slots
#: ``a, b``, an integer ``k`` (the power of ``IPOW``, the function of ``FUNC``, an
#: index into :data:`FUNCTION_NAMES`) and floats ``p1, p2`` (the bounds of ``CONST``,
#: the factor of ``SCALE``, the exponents of ``RPOW``).
OP_CONST, OP_ADD, OP_MUL, OP_SCALE, OP_IPOW, OP_RPOW, OP_SQRT, OP_FUNC = range(8)


class _Tape:
    """Post-order list of operations with shared subexpressions.

    Each operation is a row of numbers ``(op, a, b, k, p1, p2)`` (``OP_*``):
    :meth:`run` interprets them with numpy, the compiled reach engine with
    numba (:meth:`IntervalFunction.tape`). ``whats`` holds the expression
    each one computes, for the error messages.
    """

    def __init__(self, symbols: Sequence[sp.Symbol]) -> None:
        self.slots: dict[sp.Basic, int] = {}
        self.codes: list[tuple[int, int, int, int, float, float]] = []
        self.whats: list[str] = []
        self.nsym = len(symbols)
        for k, s in enumerate(symbols):
            if s in self.slots:
                raise InputError(f"symbol {s} given twice")
            self.slots[s] = k

    def _new(self, op: int, what: str, a: int = -1, b: int = -1, k: int = 0,
             p1: float = 0.0, p2: float = 0.0) -> int:
        self.codes.append((op, a, b, k, p1, p2))
        self.whats.append(what)
        return self.nsym + len(self.codes) - 1

    def const(self, lo: float, hi: float) -> int:
        return self._new(OP_CONST, "", p1=lo, p2=hi)

    def _func(self, f: type, arg: int, what: str) -> int:
        return self._new(OP_FUNC, what, arg, k=_FUNC_IDS[f])

    def node(self, expr: sp.Basic) -> int:
        if expr in self.slots:
            return self.slots[expr]
        k = self._build(expr)
        self.slots[expr] = k
        return k

    def _build(self, e: sp.Basic) -> int:
        what = str(e)
        if isinstance(e, sp.Symbol):
            raise ProblemFileError(f"unknown symbol {e.name!r} in interval expression")
        if e.is_number:
            return self.const(*constant_interval(e))
        if isinstance(e, sp.Add):
            args = [self.node(a) for a in e.args]
            k = args[0]
            for a in args[1:]:
                k = self._new(OP_ADD, what, k, a)
            return k
        if isinstance(e, sp.Mul):
            coeff, factors = e.as_coeff_mul()
            k = self.node(factors[0])
            for f in factors[1:]:
                k = self._new(OP_MUL, what, k, self.node(f))
            if coeff != 1:
                clo, chi = constant_interval(coeff)
                if clo == chi:
                    k = self._new(OP_SCALE, what, k, p1=clo)
                else:
                    c = self.const(clo, chi)
                    k = self._new(OP_MUL, what, c, k)
            return k
        if isinstance(e, sp.Pow):
            return self._pow(e, what)
        if isinstance(e, sp.Function) and type(e) in _FUNCS and len(e.args) == 1:
            return self._func(type(e), self.node(e.args[0]), what)
        name = getattr(getattr(e, "func", None), "__name__", type(e).__name__)
        raise ProblemFileError(
            f"unsupported function or operation {name!r} in {what}; supported: "
            f"+ - * / **, {', '.join(SUPPORTED_FUNCTIONS)}"
        )

    def _pow(self, e: sp.Pow, what: str) -> int:
        base, ex = e.args
        if ex.is_Integer:
            b = self.node(base)
            kk = int(ex)
            return self._new(OP_IPOW, what, b, k=kk)
        if ex == sp.Rational(1, 2):
            return self._new(OP_SQRT, what, self.node(base))
        if ex.is_number and ex.is_real:
            r1, r2 = constant_interval(ex)
            b = self.node(base)
            if r1 == r2 and float(r1).is_integer():
                kk = int(r1)
                return self._new(OP_IPOW, what, b, k=kk)
            if r1 * r2 > 0:
                return self._new(OP_RPOW, what, b, p1=r1, p2=r2)
        # symbolic exponent: b**x = exp(x * log(b))
        lg = self._func(sp.log, self.node(base), what)
        prod = self._new(OP_MUL, what, self.node(ex), lg)
        return self._func(sp.exp, prod, what)

    def run(self, bounds: Sequence[Interval], dom: _Domain) -> list[Interval]:
        vals: list[Any] = list(bounds) + [None] * len(self.codes)
        for s, ((op, a, b, k, p1, p2), what) in enumerate(zip(self.codes, self.whats),
                                                           start=self.nsym):
            x = vals[a]
            if op == OP_CONST:
                vals[s] = (p1, p2)
            elif op == OP_ADD:
                vals[s] = _add(x, vals[b])
            elif op == OP_MUL:
                vals[s] = _mul(x, vals[b])
            elif op == OP_SCALE:
                vals[s] = _scale(p1, x)
            elif op == OP_IPOW:
                vals[s] = _ipow(x, k, dom, what)
            elif op == OP_RPOW:
                vals[s] = _rpow(x, p1, p2, dom, what)
            elif op == OP_SQRT:
                vals[s] = _sqrt(x, dom, what)
            else:
                vals[s] = _BY_ID[k](x, dom, what)
        return vals


class IntervalFunction:
    """Compiled interval extension of one or several sympy expressions.

    Call it with ``2 k`` arrays, the lower bounds of the ``k`` symbols then
    their upper bounds, each of shape ``(N,)`` (or scalars / broadcastable).
    Passing the *same* array object as lower and upper bound of a symbol
    marks it as a point (e.g. a control input), which makes products cheaper.

    Returns ``(lo, hi)`` for a single expression, a list of such pairs for
    several. Results of constant expressions may be Python floats; use
    ``np.broadcast_to`` where an array is needed.
    """

    def __init__(self, exprs: Sequence[sp.Expr], symbols: Sequence[sp.Symbol], strict: bool, single: bool):
        self.exprs = tuple(sp.sympify(e) for e in exprs)
        self.symbols = tuple(symbols)
        self.strict = strict
        self._single = single
        self._tape = _Tape(self.symbols)
        self._outputs = [self._tape.node(e) for e in self.exprs]
        self._dom = _Domain(strict)

    def eval(self, lower: Sequence[Bound], upper: Sequence[Bound]) -> list[Interval]:
        """Bounds of every expression; ``lower``/``upper`` hold one entry per symbol."""
        k = len(self.symbols)
        if len(lower) != k or len(upper) != k:
            raise InputError(f"expected bounds for {k} symbols, got {len(lower)} and {len(upper)}")
        with np.errstate(invalid="ignore"):
            vals = self._tape.run(list(zip(lower, upper)), self._dom)
        return [vals[o] for o in self._outputs]

    def tape(self) -> tuple[NDArray[np.int64], Array, NDArray[np.int64]]:
        """The operations as arrays, for the compiled reach engine.

        Returns
        -------
        code : ndarray of int64, shape (K, 4)
            ``(op, a, b, k)`` of each operation (``OP_*``); operation ``i``
            writes slot ``len(symbols) + i``, slots below are the symbols.
        param : ndarray, shape (K, 2)
            Its floats ``p1, p2``.
        outputs : ndarray of int64, shape (m,)
            The slot of each expression.
        """
        codes = self._tape.codes
        code = np.array([c[:4] for c in codes], dtype=np.int64).reshape(-1, 4)
        param = np.array([c[4:] for c in codes], dtype=np.float64).reshape(-1, 2)
        return code, param, np.array(self._outputs, dtype=np.int64)

    def __call__(self, *bounds: Bound):
        k = len(self.symbols)
        if len(bounds) != 2 * k:
            raise InputError(f"expected {2 * k} bound arrays (lows then highs), got {len(bounds)}")
        out = self.eval(bounds[:k], bounds[k:])
        return out[0] if self._single else out


def compile_interval(
    expr: sp.Expr | str, symbols: Sequence[sp.Symbol], *, strict: bool = True
) -> IntervalFunction:
    """Compile a sympy expression into a sound, vectorized interval function.

    Parameters
    ----------
    expr : sympy.Expr
        Built from the symbols, numbers, ``+ - * /``, powers and the
        functions in :data:`SUPPORTED_FUNCTIONS`.
    symbols : sequence of sympy.Symbol
        The argument order of the compiled function.
    strict : bool
        Raise :class:`~hierlt.errors.DomainError` when an interval leaves a
        function's domain (default); if False, give NaN bounds to the
        offending elements instead.

    Returns
    -------
    IntervalFunction
        ``fn(lo_1, ..., lo_k, hi_1, ..., hi_k) -> (lo, hi)``, arrays of the
        broadcast shape of the arguments (e.g. ``(N,)``).

    Raises
    ------
    ProblemFileError
        For an unsupported function or a symbol not in ``symbols``.

    Examples
    --------
    >>> import numpy as np, sympy as sp
    >>> x = sp.Symbol("x")
    >>> fn = compile_interval(sp.sin(x) * x, [x])
    >>> lo, hi = fn(np.array([0.0]), np.array([2.0]))
    >>> bool(lo[0] <= 0.0 and hi[0] >= 2.0)
    True
    """
    return IntervalFunction([expr], symbols, strict, single=True)


def compile_interval_many(
    exprs: Sequence[sp.Expr], symbols: Sequence[sp.Symbol], *, strict: bool = True
) -> IntervalFunction:
    """Like :func:`compile_interval` for several expressions sharing subexpressions.

    The compiled function returns a list of ``(lo, hi)`` pairs, one per expression.
    """
    return IntervalFunction(list(exprs), symbols, strict, single=False)
