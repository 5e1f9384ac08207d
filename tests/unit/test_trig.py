"""The kernels' sine and cosine (hierlt.dynamics.trig): numpy and numba give the same bits,
within 2**-53 of libm's, and libm's own beyond TRIG_MAX."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hierlt.dynamics import Dynamics, trig
from hierlt.dynamics.codegen import point_kernels
from hierlt.reach import kernel as K

FAR = np.array([trig.TRIG_MAX * (1 + 2**-40), -3e7, 1e300, np.inf, -np.inf, np.nan])


def _arguments() -> np.ndarray:
    rng = np.random.default_rng(5)
    parts = []
    for top in (1.0, 4.0, 1e3, trig.TRIG_MAX):
        x = rng.uniform(-top, top, 4000)
        near = np.round(x / (np.pi / 2)) * (np.pi / 2)  # the zeros, where cancellation is worst
        parts += [x, near, np.nextafter(near, np.inf)]
    return np.concatenate([*parts, [0.0, -0.0, 5e-324, trig.TRIG_MAX, -trig.TRIG_MAX]])


def _point_tape_values(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``sin x`` and ``cos x`` computed by the reach kernel's point tape."""
    dyn = Dynamics.from_expressions(["x", "y"], [], [], {"x": "sin(x)", "y": "cos(x)"})
    code, par, start, stop, out = K.point_tape(dyn.point_functions, 2)
    v = np.zeros((2 + len(code), x.size))
    v[0] = x
    mod = K._module()
    for i in range(2):
        mod._point(code, par, start[i], stop[i], 2, v, x.size)
    return v[out[0]].copy(), v[out[1]].copy()


def test_numpy_is_within_2_pow_minus_53_of_libm():
    x = _arguments()
    for ours, libm in ((trig.sin, math.sin), (trig.cos, math.cos)):
        np.testing.assert_array_less(np.abs(ours(x) - [libm(v) for v in x]), 2.0**-53 * (1 + 1e-9))


def test_the_reach_kernels_point_tape_gives_numpys_bits():
    x = np.concatenate([_arguments(), FAR])
    s, c = _point_tape_values(x)
    np.testing.assert_array_equal(s, trig.sin(x))
    np.testing.assert_array_equal(c, trig.cos(x))


def test_beyond_trig_max_and_at_nan_both_are_libms():
    with np.errstate(invalid="ignore"):
        want_s, want_c = np.sin(FAR), np.cos(FAR)
    np.testing.assert_array_equal(trig.sin(FAR), want_s)
    np.testing.assert_array_equal(trig.cos(FAR), want_c)
    s, c = _point_tape_values(FAR)
    np.testing.assert_array_equal(s, want_s)
    np.testing.assert_array_equal(c, want_c)
    with np.errstate(all="ignore"):  # the polynomials alone are wrong there
        assert not np.array_equal(trig.sincos(FAR[:3])[0], want_s[:3])


def test_the_point_kernels_sine_and_cosine_give_numpys_bits():
    from numba import njit

    module = point_kernels(Dynamics.from_expressions(["x"], [], [], {"x": "sin(x)"})).module

    @njit
    def both(x, s, c):  # inlined as in the kernels
        for i in range(x.size):
            s[i], c[i] = module._sin(x[i]), module._cos(x[i])

    x = _arguments()
    s, c = np.empty_like(x), np.empty_like(x)
    both(x, s, c)
    np.testing.assert_array_equal(s, trig.sincos(x)[0])
    np.testing.assert_array_equal(c, trig.sincos(x)[1])


@pytest.mark.parametrize("x", [0.5, np.float64(-2.0), [1.0, 2.0], np.zeros((2, 3))])
def test_shapes_and_scalars(x):
    assert np.shape(trig.sin(x)) == np.shape(x)
    np.testing.assert_array_equal(trig.cos(x), trig.sincos(np.asarray(x, dtype=float))[1])
