"""Interval arithmetic: soundness against 50-digit mpmath values, exact trig
ranges, domain errors."""

from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hierlt.dynamics.intervals import SUPPORTED_FUNCTIONS, compile_interval, compile_interval_many
from hierlt.errors import DomainError, ProblemFileError

mpmath.mp.dps = 50
x, y = sp.symbols("x y", real=True)

# (expression, domain of x, domain of y): every supported function and compositions
CASES = {
    "add": (x + y, (-10, 10), (-10, 10)),
    "sub": (x - 3 * y, (-10, 10), (-10, 10)),
    "mul": (x * y, (-10, 10), (-10, 10)),
    "div": (x / y, (-10, 10), (0.1, 10)),
    "div_neg": (x / y, (-10, 10), (-10, -0.1)),
    "square": (x**2, (-10, 10), None),
    "cube": (x**3, (-10, 10), None),
    "pow4": (x**4, (-5, 5), None),
    "pow_m1": (x**-1, (0.01, 10), None),
    "pow_m2": (x**-2, (-10, -0.01), None),
    "pow_m3": (x**-3, (-10, -0.01), None),
    "rpow": (x ** sp.Rational(3, 2), (0, 10), None),
    "cbrt": (x ** sp.Rational(1, 3), (0, 10), None),
    "rpow_neg": (x ** sp.Float(-0.7), (0.01, 10), None),
    "sympow": (x**y, (0.1, 5), (-2, 2)),
    "sqrt": (sp.sqrt(x), (0, 100), None),
    "exp": (sp.exp(x), (-50, 50), None),
    "log": (sp.log(x), (1e-6, 1e6), None),
    "sin": (sp.sin(x), (-20, 20), None),
    "cos": (sp.cos(x), (-20, 20), None),
    "tan": (sp.tan(x), (-1.5, 1.5), None),
    "tanh": (sp.tanh(x), (-20, 20), None),
    "atan": (sp.atan(x), (-100, 100), None),
    "asin": (sp.asin(x), (-1, 1), None),
    "acos": (sp.acos(x), (-1, 1), None),
    "sinh": (sp.sinh(x), (-20, 20), None),
    "cosh": (sp.cosh(x), (-20, 20), None),
    "asinh": (sp.asinh(x), (-100, 100), None),
    "acosh": (sp.acosh(x), (1, 100), None),
    "atanh": (sp.atanh(x), (-0.99, 0.99), None),
    "pi_e": (sp.pi * x + sp.E, (-10, 10), None),
    "decimal": (sp.Float("0.3") * x - sp.Rational(1, 3), (-10, 10), None),
    "unicycle": (y * sp.cos(x) + 0.05, (-7, 7), (-0.5, 0.5)),
    "pendulum": (-sp.sin(x) - 0.2 * y + 0.5 * y**2, (-7, 7), (-2, 2)),
    "gain": ((1 + 0.5 * sp.sin(y)) * x, (-2, 2), (-7, 7)),
    "nested": (sp.exp(-(x**2)) * sp.cos(3 * x + y) / (2 + sp.sin(x * y)), (-3, 3), (-3, 3)),
    "shared": (sp.sin(x) ** 2 + sp.sin(x) * sp.cos(y), (-5, 5), (-5, 5)),
}


def test_cases_cover_every_supported_function():
    used = {type(f).__name__ for e, _, _ in CASES.values() for f in sp.preorder_traversal(e)}
    assert set(SUPPORTED_FUNCTIONS) - {"sqrt"} <= used


_EXACT = {
    name: sp.lambdify([x] if c[2] is None else [x, y], c[0], modules="mpmath") for name, c in CASES.items()
}


def _exact(name: str, point) -> mpmath.mpf:
    """The value at 50 digits (the float inputs are converted exactly)."""
    return _EXACT[name](*(mpmath.mpf(v) for v in point))


def _interval(draw, dom):
    lo_d, hi_d = dom
    a = draw(st.floats(lo_d, hi_d))
    b = draw(st.floats(lo_d, hi_d))
    if draw(st.booleans()):  # narrow intervals are the common case
        b = a + (b - a) * 1e-3
    return min(a, b), max(a, b)


@pytest.mark.parametrize("name", sorted(CASES))
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_value_lies_in_interval(name, data):
    expr, dx, dy = CASES[name]
    syms = [x] if dy is None else [x, y]
    doms = [dx] if dy is None else [dx, dy]
    fn = compile_interval(expr, syms)
    boxes = [_interval(data.draw, d) for d in doms]
    lows = [np.array([b[0]]) for b in boxes]
    highs = [np.array([b[1]]) for b in boxes]
    lo, hi = fn(*lows, *highs)
    lo, hi = float(np.asarray(lo).reshape(-1)[0]), float(np.asarray(hi).reshape(-1)[0])
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    points = [[b[0] for b in boxes], [b[1] for b in boxes]]
    points += [[rng.uniform(*b) for b in boxes] for _ in range(6)]
    for pt in points:
        v = _exact(name, pt)
        assert mpmath.mpf(lo) <= v <= mpmath.mpf(hi), (name, boxes, pt, lo, float(v), hi)


def test_vectorized_batch_and_point_inputs():
    fn = compile_interval(y * sp.cos(x) + 1, [x, y])
    xl = np.linspace(-4, 3, 1000)
    xh = xl + 0.5
    v = np.linspace(-1, 1, 1000)
    lo, hi = fn(xl, v, xh, v)  # the same array as both bounds: a point
    assert lo.shape == hi.shape == (1000,)
    for t in np.linspace(0, 1, 11):
        val = v * np.cos(xl + t * 0.5) + 1
        assert np.all(lo <= val) and np.all(val <= hi)


@pytest.mark.parametrize(
    ("expr", "lo", "hi", "want"),
    [
        (sp.sin(x), 0.0, 2.0, (0.0, 1.0)),
        (sp.sin(x), 0.1, 0.2, (math.sin(0.1), math.sin(0.2))),
        (sp.sin(x), 1.0, 5.0, (-1.0, 1.0)),
        (sp.sin(x), 4.0, 5.5, (-1.0, math.sin(5.5))),
        (sp.sin(x), -7.0, -6.0, (math.sin(-7.0), math.sin(-6.0))),
        (sp.sin(x), -8.0, -7.5, (-1.0, math.sin(-7.5))),
        (sp.cos(x), -1.0, 1.0, (math.cos(1.0), 1.0)),
        (sp.cos(x), 3.0, 3.5, (-1.0, math.cos(3.5))),
        (sp.cos(x), 6.0, 6.5, (math.cos(6.0), 1.0)),
        (sp.cos(x), 0.5, 1.5, (math.cos(1.5), math.cos(0.5))),
        (sp.cos(x), -10.0, 10.0, (-1.0, 1.0)),
        (sp.cos(x), 0.0, 2 * math.pi + 1e-3, (-1.0, 1.0)),
        (sp.cos(x), 100.0, 100.2, (math.cos(100.0), math.cos(100.2))),
    ],
    ids=lambda v: str(v) if isinstance(v, sp.Expr) else None,
)
def test_trig_ranges_are_exact(expr, lo, hi, want):
    fn = compile_interval(expr, [x])
    rlo, rhi = fn(np.array([lo]), np.array([hi]))
    assert rlo[0] <= want[0] and rhi[0] >= want[1]  # sound
    assert want[0] - rlo[0] < 1e-14 and rhi[0] - want[1] < 1e-14  # and tight


def test_monotone_functions_are_tight():
    fn = compile_interval(sp.exp(x) + sp.atan(x), [x])
    lo, hi = fn(np.array([0.3]), np.array([0.7]))
    assert np.isclose(lo[0], math.exp(0.3) + math.atan(0.3), rtol=1e-14, atol=0)
    assert np.isclose(hi[0], math.exp(0.7) + math.atan(0.7), rtol=1e-14, atol=0)


def test_even_power_across_zero_and_cosh():
    lo, hi = compile_interval(x**2, [x])(np.array([-1.0]), np.array([3.0]))
    assert lo[0] == 0.0 and 9.0 <= hi[0] < 9.0 + 1e-14
    lo, hi = compile_interval(sp.cosh(x), [x])(np.array([-1.0]), np.array([2.0]))
    assert lo[0] == 1.0 and hi[0] >= math.cosh(2.0)


def test_constants_are_widened_outward():
    for c in (sp.pi, sp.E, sp.Rational(1, 3), sp.Float("0.1"), sp.sqrt(2), sp.log(3)):
        lo, hi = compile_interval(c * x, [x])(np.array([1.0]), np.array([1.0]))
        v = sp.N(c, 40)
        assert sp.Float(float(lo[0]), 60) <= v <= sp.Float(float(hi[0]), 60), c
    lo, hi = compile_interval(sp.Rational(1, 4) * x, [x])(np.array([1.0]), np.array([1.0]))
    assert 0.25 - 1e-16 < lo[0] <= 0.25 <= hi[0] < 0.25 + 1e-16


def test_many_expressions_share_one_tape():
    fn = compile_interval_many([sp.sin(x), sp.sin(x) + y, sp.Integer(2)], [x, y])
    out = fn(np.array([0.0]), np.array([0.0]), np.array([1.0]), np.array([1.0]))
    assert len(out) == 3
    assert out[2] == (2.0, 2.0)  # constant expression: scalars, broadcastable
    assert out[1][1][0] >= math.sin(1.0) + 1.0


DOMAIN_ERRORS = {
    "div_zero": (1 / x, -1.0, 1.0),
    "div_touch_zero": (1 / x, 0.0, 1.0),
    "neg_power": (x**-2, -1.0, 1.0),
    "log_neg": (sp.log(x), -1.0, 2.0),
    "log_zero": (sp.log(x), 0.0, 2.0),
    "sqrt_neg": (sp.sqrt(x), -1.0, 1.0),
    "rpow_neg": (x ** sp.Rational(1, 3), -1.0, 1.0),
    "tan_pole": (sp.tan(x), 1.0, 2.0),
    "tan_wide": (sp.tan(x), -10.0, 10.0),
    "asin": (sp.asin(x), 0.0, 1.5),
    "acos": (sp.acos(x), -2.0, 0.0),
    "acosh": (sp.acosh(x), 0.0, 2.0),
    "atanh": (sp.atanh(x), 0.5, 1.0),
    "sympow_neg_base": (x**y, -1.0, 1.0),
}


@pytest.mark.parametrize("name", sorted(DOMAIN_ERRORS))
def test_domain_errors(name):
    expr, lo, hi = DOMAIN_ERRORS[name]
    syms = sorted(expr.free_symbols, key=str)
    fn = compile_interval(expr, syms)
    good = 1.5 if name == "acosh" else 0.5  # a second element inside the domain
    lows = [np.array([lo, good])] * len(syms)
    highs = [np.array([hi, good + 0.1])] * len(syms)
    with pytest.raises(DomainError):
        fn(*lows, *highs)
    # non-strict: NaN for the offending element only
    lz, hz = compile_interval(expr, syms, strict=False)(*lows, *highs)
    assert np.isnan(lz[0]) and np.isnan(hz[0])
    assert np.isfinite(lz[1]) and np.isfinite(hz[1])


def test_domain_error_names_the_subexpression():
    fn = compile_interval(sp.sin(x) / (x - 1), [x])
    with pytest.raises(DomainError, match=r"x - 1"):
        fn(np.array([0.0]), np.array([2.0]))


@pytest.mark.parametrize("expr", [sp.Abs(x), sp.floor(x), sp.Max(x, 0), sp.sec(x), sp.Function("g")(x)])
def test_unsupported_functions_raise(expr):
    with pytest.raises(ProblemFileError, match="unsupported"):
        compile_interval(expr, [x])


def test_unknown_symbol_raises():
    with pytest.raises(ProblemFileError, match="'y'"):
        compile_interval(x + y, [x])


def test_infinite_and_nan_bounds_stay_sound():
    fn = compile_interval(sp.sin(x) + x, [x])
    lo, hi = fn(np.array([-np.inf, np.nan]), np.array([np.inf, 1.0]))
    assert lo[0] == -np.inf and hi[0] == np.inf
    assert np.isnan(lo[1])

