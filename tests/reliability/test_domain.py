"""`check_domain`: dynamics unbounded on Z (with their Jacobians) are found and located;
smooth ones, and false alarms of interval arithmetic, pass."""

from __future__ import annotations

import numpy as np
import pytest

from hierlt.dynamics import Dynamics
from hierlt.dynamics.domain import check_domain
from hierlt.errors import DomainError, InputError

pytestmark = pytest.mark.timeout(60)
U = np.array([[0.0], [1.0]])


def _check(expr: str, lo: float, hi: float) -> None:
    dyn = Dynamics.from_expressions(["x", "y"], ["u"], ["d"], {"x": expr, "y": "u - y + d"})
    check_domain(dyn, [lo, -1.0], [hi, 1.0], U, [-0.1], [0.1])


@pytest.mark.parametrize("expr, says, near", [
    ("sqrt(x) + d", "d(x)/dx = 1/(2*sqrt(x))", "x in [0, "),
    ("x**(1/3) + u", "d(x)/dx = 1/(3*x**(2/3))", "x in [0, "),
    ("1/(x - 5)", "dynamics.x = 1/(x - 5)", "x in [5, 5.0"),
    ("log(x) * u", "dynamics.x = u*log(x)", "x in [0, "),
    ("u / (x - 5)", "dynamics.x = u/(x - 5)", "x in [5, 5.0"),
])
def test_unbounded_dynamics_are_located(expr: str, says: str, near: str) -> None:
    with pytest.raises(DomainError) as info:
        _check(expr, 0.0, 10.0)
    message = str(info.value)
    assert isinstance(info.value, InputError) and "\n" not in message
    assert says in message and near in message, message


@pytest.mark.parametrize("expr, lo, hi", [
    ("1/(x**2 - 2*x + 2)", 0.0, 33.0),      # interval arithmetic alone would flag it
    ("sqrt(x + 1) + u*cos(y)", 0.0, 10.0), ("1/(x - 5)", 6.0, 10.0), ("log(x) + d", 1.0, 2.0),
])
def test_bounded_dynamics_pass(expr: str, lo: float, hi: float) -> None:
    _check(expr, lo, hi)


def test_office_passes(office_path) -> None:
    from hierlt.problem import load_problem

    p = load_problem(office_path)
    check_domain(p.vector_field, p.state_lower, p.state_upper, p.input_values, p.d_lower,
                 p.d_upper)
