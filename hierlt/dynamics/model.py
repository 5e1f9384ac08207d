"""Symbolic model of the dynamics ``dz/dt = f(z, u, d)``.

Expressions are parsed with sympy from a restricted text: the declared state,
input and disturbance names, numbers, ``+ - * / ** ^`` and the functions the
interval compiler supports. The text is tokenized and checked *before* it is
handed to sympy, with an empty ``__builtins__``, so no other Python code can
run. Functions that are not continuously differentiable (``abs``, ``sign``,
``floor``, ``Min``, ``Piecewise``, ...) are rejected: Theorem 1 of the paper
assumes a C^1 vector field.
"""

from __future__ import annotations

import ast
import io
import keyword
import math
import tokenize
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
import sympy as sp
from numpy.typing import NDArray
from sympy.parsing.sympy_parser import convert_xor, parse_expr, standard_transformations

from hierlt.dynamics.intervals import SUPPORTED_FUNCTIONS
from hierlt.errors import InputError, ProblemFileError

if TYPE_CHECKING:
    from hierlt.dynamics.codegen import PointKernels

__all__ = ["Dynamics", "ALLOWED_FUNCTIONS", "NON_C1_FUNCTIONS"]

Array = NDArray[np.float64]

#: Function names accepted in expressions.
ALLOWED_FUNCTIONS: tuple[str, ...] = tuple(sorted(SUPPORTED_FUNCTIONS))

_CONSTANTS = {"pi": sp.pi, "E": sp.E}

#: Names rejected with a reason (Theorem 1 needs a C^1 vector field).
NON_C1_FUNCTIONS: dict[str, str] = {
    name: f"{name} is not continuously differentiable (Theorem 1 needs C^1 dynamics)"
    for name in (
        "abs", "Abs", "sign", "floor", "ceiling", "ceil", "Min", "Max", "min", "max",
        "Piecewise", "Heaviside", "Mod", "round", "frac", "DiracDelta",
    )
}
_NON_C1_CLASSES = (
    sp.Abs, sp.sign, sp.floor, sp.ceiling, sp.Min, sp.Max, sp.Piecewise, sp.Heaviside, sp.Mod,
    sp.frac, sp.DiracDelta,
)
_OPERATORS = {"+", "-", "*", "/", "**", "^", "(", ")", ","}
_TRANSFORMATIONS = standard_transformations + (convert_xor,)
_SAFE_GLOBALS = {
    "__builtins__": {},
    "Integer": sp.Integer,
    "Float": sp.Float,
    "Rational": sp.Rational,
    "Symbol": sp.Symbol,
}


#: Longest expression text accepted.
MAX_EXPRESSION_LENGTH = 10_000
#: Largest magnitude of a number or a constant subexpression (sympy would evaluate it exactly).
MAX_CONSTANT = 1e300


def _constant(node: ast.AST, text: str, where: str) -> float | None:
    """The value of a constant subexpression (None if it has a variable), refusing before
    evaluating any that would exceed :data:`MAX_CONSTANT` (``9**9**9``, ``1e400``)."""
    if isinstance(node, ast.Constant):
        value = float(node.value) if isinstance(node.value, int | float) else None
    elif isinstance(node, ast.UnaryOp):
        inner = _constant(node.operand, text, where)
        value = None if inner is None else (-inner if isinstance(node.op, ast.USub) else inner)
    elif isinstance(node, ast.BinOp):
        a, b = _constant(node.left, text, where), _constant(node.right, text, where)
        value = None if a is None or b is None else _binop(node.op, a, b)
    else:
        for child in ast.iter_child_nodes(node):
            _constant(child, text, where)
        return None
    if value is not None and not abs(value) <= MAX_CONSTANT:
        raise ProblemFileError(f"constant too large in {text[:80]!r} (more than "
                               f"{MAX_CONSTANT:g} in magnitude)", field=where)
    return value


def _binop(op: ast.operator, a: float, b: float) -> float | None:
    """``a op b`` for floats; ``inf`` for a power too large, None where undefined."""
    if isinstance(op, ast.Pow):
        if a == 0 or abs(a) == 1:
            return None
        if b * math.log10(abs(a)) > math.log10(MAX_CONSTANT):
            return math.inf
        return abs(a) ** b
    if isinstance(op, ast.Div):
        return a / b if b != 0 else None
    return {ast.Add: a + b, ast.Sub: a - b, ast.Mult: a * b}.get(type(op))


def _check_size(text: str, where: str) -> None:
    """Refuse an expression too long, too deep, or with a constant too large for sympy."""
    if len(text) > MAX_EXPRESSION_LENGTH:
        raise ProblemFileError(f"expression of {len(text)} characters (at most "
                               f"{MAX_EXPRESSION_LENGTH})", field=where)
    try:
        tree = ast.parse(text.replace("^", "**"), mode="eval")
    except (SyntaxError, ValueError, MemoryError, RecursionError) as err:
        raise ProblemFileError(f"cannot parse expression {text[:80]!r}: {err}", field=where) from err
    try:
        _constant(tree.body, text, where)
    except RecursionError as err:
        raise ProblemFileError(f"expression {text[:80]!r} is nested too deeply", field=where) from err


def _check_tokens(text: str, names: set[str], where: str) -> None:
    """Reject any token other than a known name, a real number or an operator."""
    try:
        tokens = list(tokenize.generate_tokens(io.StringIO(text).readline))
    except (tokenize.TokenError, SyntaxError) as err:
        why = "unbalanced parentheses" if "EOF" in str(err) else "not an expression"
        raise ProblemFileError(f"cannot parse expression {text!r}: {why}", field=where) from err
    for tok in tokens:
        kind, s = tok.type, tok.string
        if kind in (tokenize.NEWLINE, tokenize.NL, tokenize.ENDMARKER, tokenize.INDENT, tokenize.DEDENT):
            continue
        if kind == tokenize.NAME:
            if s in NON_C1_FUNCTIONS:
                raise ProblemFileError(f"{NON_C1_FUNCTIONS[s]}: {text!r}", field=where)
            if keyword.iskeyword(s) or s not in names:
                declared = sorted(n for n in names if n not in ALLOWED_FUNCTIONS and n not in _CONSTANTS)
                raise ProblemFileError(
                    f"unknown symbol {s!r} in {text!r}; expected one of the declared "
                    f"variables {declared}, the constants pi, E or the functions "
                    f"{', '.join(ALLOWED_FUNCTIONS)}",
                    field=where,
                )
        elif kind == tokenize.NUMBER:
            if s[-1] in "jJ":
                raise ProblemFileError(f"complex number {s!r} in {text!r}", field=where)
            if len(s) > 300 or not abs(float(ast.literal_eval(s))) <= MAX_CONSTANT:
                raise ProblemFileError(f"number {s[:40]!r} in {text[:80]!r} is larger than "
                                       f"{MAX_CONSTANT:g}", field=where)
        elif kind == tokenize.OP and s in _OPERATORS:
            continue
        elif kind == tokenize.OP and s == "%":
            raise ProblemFileError(f"{NON_C1_FUNCTIONS['Mod']}: {text!r}", field=where)
        else:
            raise ProblemFileError(f"unexpected {s!r} in expression {text!r}", field=where)


def _parse(text: str, local: dict[str, sp.Basic], where: str) -> sp.Expr:
    if not isinstance(text, str):
        if isinstance(text, (int, float)) and not isinstance(text, bool):
            text = repr(text)
        else:
            raise ProblemFileError(f"expected an expression string, got {text!r}", field=where)
    if not text.strip():
        raise ProblemFileError("empty expression", field=where)
    _check_tokens(text, set(local), where)
    _check_size(text, where)
    try:
        expr = parse_expr(
            text, local_dict=dict(local), global_dict=dict(_SAFE_GLOBALS), transformations=_TRANSFORMATIONS
        )
    except Exception as err:  # sympy raises many kinds (SyntaxError, TypeError, ...)
        raise ProblemFileError(f"cannot parse expression {text!r}: {err}", field=where) from err
    if not isinstance(expr, sp.Expr):
        raise ProblemFileError(f"{text!r} is not a real-valued expression", field=where)
    for node in sp.preorder_traversal(expr):
        if isinstance(node, _NON_C1_CLASSES):
            name = type(node).__name__
            reason = NON_C1_FUNCTIONS.get(name, f"{name} is not continuously differentiable")
            raise ProblemFileError(f"{reason}: {text!r} (sympy rewrote it as {expr})", field=where)
    if expr.has(sp.zoo, sp.oo, -sp.oo, sp.nan, sp.I):
        raise ProblemFileError(f"{text!r} is not finite and real (sympy gives {expr})", field=where)
    return expr


@dataclass(frozen=True, eq=False)
class Dynamics:
    """A C^1 vector field ``f(z, u, d)`` with its Jacobians.

    Build it with :meth:`from_expressions`.

    Attributes
    ----------
    n, p, q : int
        Numbers of states, inputs and disturbances.
    state_names, input_names, disturbance_names : tuple of str
    exprs : tuple of sympy.Expr, length n
        ``f_i``, one per state, in state order.
    jac_z : sympy.Matrix, shape (n, n)
        ``df/dz``.
    jac_d : sympy.Matrix, shape (n, q)
        ``df/dd``.

    Examples
    --------
    >>> import numpy as np
    >>> dyn = Dynamics.from_expressions(["x"], ["u"], ["d"], {"x": "-x + u + d"})
    >>> dyn.f(np.array([[1.0]]), np.array([[2.0]]), np.array([[0.5]]))
    array([[1.5]])
    """

    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    disturbance_names: tuple[str, ...]
    exprs: tuple[sp.Expr, ...]
    _f: tuple[Callable, ...] = field(repr=False)

    @classmethod
    def from_expressions(
        cls,
        states: Sequence[str],
        inputs: Sequence[str],
        disturbances: Sequence[str],
        exprs: Mapping[str, str],
        *,
        field: str = "dynamics",
    ) -> Dynamics:
        """Parse one expression per state.

        Parameters
        ----------
        states, inputs, disturbances : sequence of str
            Variable names (Python identifiers, distinct, not a function or
            constant name).
        exprs : mapping str -> str
            ``f_i`` as text for every state name, e.g. ``{"x": "v*cos(theta) + d1"}``.
        field : str
            Dotted path of the expressions in the problem file, for messages
            (``"{field}.{state}"``).

        Raises
        ------
        ProblemFileError
            On a missing or extra state, an unknown symbol (named), a
            function that is not C^1 (with the reason) or a syntax error.
        """
        states, inputs, disturbances = tuple(states), tuple(inputs), tuple(disturbances)
        names = states + inputs + disturbances
        reserved = set(ALLOWED_FUNCTIONS) | set(_CONSTANTS) | set(NON_C1_FUNCTIONS) | set(_SAFE_GLOBALS)
        seen: set[str] = set()
        for name in names:
            if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
                raise ProblemFileError(f"invalid variable name {name!r}", field=field)
            if name in reserved:
                raise ProblemFileError(
                    f"variable name {name!r} clashes with a function or constant", field=field
                )
            if name in seen:
                raise ProblemFileError(f"variable {name!r} declared twice", field=field)
            seen.add(name)
        missing = [s for s in states if s not in exprs]
        extra = [k for k in exprs if k not in states]
        if missing:
            raise ProblemFileError(f"no expression for state(s) {', '.join(missing)}", field=field)
        if extra:
            raise ProblemFileError(
                f"expression(s) for undeclared state(s) {', '.join(map(str, extra))}", field=field
            )
        symbols = {name: sp.Symbol(name, real=True) for name in names}
        local = {**symbols, **_CONSTANTS, **{f: getattr(sp, f) for f in ALLOWED_FUNCTIONS}}
        parsed = tuple(_parse(exprs[s], local, f"{field}.{s}") for s in states)
        args = [symbols[name] for name in names]
        # The module object, not "numpy": the same generated code and names, without
        # lambdify's `from numpy import *`, which loads numpy.testing and numpy.f2py
        # (about 0.15 s in every process that builds a model).
        funcs = tuple(sp.lambdify(args, e, modules=[np]) for e in parsed)
        return cls(states, inputs, disturbances, parsed, funcs)

    # ------------------------------------------------------------ attributes
    @property
    def n(self) -> int:
        return len(self.state_names)

    @property
    def p(self) -> int:
        return len(self.input_names)

    @property
    def q(self) -> int:
        return len(self.disturbance_names)

    @property
    def state_symbols(self) -> tuple[sp.Symbol, ...]:
        return tuple(sp.Symbol(s, real=True) for s in self.state_names)

    @property
    def input_symbols(self) -> tuple[sp.Symbol, ...]:
        return tuple(sp.Symbol(s, real=True) for s in self.input_names)

    @property
    def disturbance_symbols(self) -> tuple[sp.Symbol, ...]:
        return tuple(sp.Symbol(s, real=True) for s in self.disturbance_names)

    @property
    def symbols(self) -> tuple[sp.Symbol, ...]:
        """States, inputs then disturbances: the argument order of :attr:`functions`."""
        return self.state_symbols + self.input_symbols + self.disturbance_symbols

    @property
    def functions(self) -> tuple[Callable, ...]:
        """Numpy callables ``f_i(z_1..z_n, u_1..u_p, d_1..d_q)``, one per state.

        Each takes arrays of one shape and returns an array (or a scalar for
        an expression that does not depend on its arguments).
        """
        return self._f

    @cached_property
    def point_functions(self) -> tuple[Callable, ...]:
        """:attr:`functions` with the sine and cosine of the compiled kernels
        (:mod:`hierlt.dynamics.trig`): the point code of the reach engine's numpy
        reference, which its compiled kernel repeats bit for bit."""
        from hierlt.dynamics import trig

        return tuple(sp.lambdify(self.symbols, e, modules=[trig.NUMPY, np]) for e in self.exprs)

    @property
    def jac_z(self) -> sp.Matrix:
        return sp.Matrix([[e.diff(s) for s in self.state_symbols] for e in self.exprs])

    @property
    def jac_d(self) -> sp.Matrix:
        return sp.Matrix(self.n, self.q, [e.diff(s) for e in self.exprs for s in self.disturbance_symbols])

    # ------------------------------------------------------------ numerics
    def _batch(self, z: Array, u: Array, d: Array) -> tuple[Array, Array, Array]:
        """``z, u, d`` as float arrays of shapes (N, n), (N, p), (N, q), or InputError."""
        z = np.asarray(z, dtype=float)
        u = np.asarray(u, dtype=float)
        d = np.asarray(d, dtype=float)
        for name, arr, m in (("z", z, self.n), ("u", u, self.p), ("d", d, self.q)):
            if arr.ndim != 2 or arr.shape[1] != m:
                raise InputError(f"{name} must have shape (N, {m}), got {arr.shape}")
        if not z.shape[0] == u.shape[0] == d.shape[0]:
            raise InputError(f"batch sizes differ: {z.shape[0]}, {u.shape[0]}, {d.shape[0]}")
        return z, u, d

    def f(self, z: Array, u: Array, d: Array) -> Array:
        """Evaluate the vector field on a batch.

        Parameters
        ----------
        z : ndarray, shape (N, n)
        u : ndarray, shape (N, p)
        d : ndarray, shape (N, q)

        Returns
        -------
        ndarray, shape (N, n)

        Raises
        ------
        InputError
            On a shape that does not match the model.
        """
        z, u, d = self._batch(z, u, d)
        cols = [*z.T, *u.T, *d.T]
        out = np.empty((z.shape[0], self.n))
        for i, fi in enumerate(self._f):
            out[:, i] = fi(*cols)  # assignment broadcasts constants
        return out

    @cached_property
    def kernels(self) -> PointKernels:
        """Compiled point kernels of this model, built on first use (numba, cached on disk)."""
        from hierlt.dynamics.codegen import point_kernels

        return point_kernels(self)

    def flow(self, z: Array, u: Array, d: Array, t: float, steps: int = 8) -> Array:
        """Nominal successors ``Phi(t, z, u, d)`` of points under constant inputs (compiled RK4).

        Not an enclosure: ``steps`` classical RK4 steps of size ``t / steps``,
        the same operations as the numpy reference, on all cores for large
        batches (bit-identical for any number of threads). No periodic
        wrapping.

        Parameters
        ----------
        z : ndarray, shape (N, n)
        u : ndarray, shape (N, p)
        d : ndarray, shape (N, q)
        t : float
        steps : int
            RK4 steps over ``[0, t]``, at least 1.

        Returns
        -------
        ndarray, shape (N, n)

        Raises
        ------
        InputError
            On a shape that does not match the model, or ``steps < 1``.
        """
        z, u, d = self._batch(z, u, d)
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
            raise InputError(f"steps must be a positive integer, got {steps!r}")
        return self.kernels.flow(z, u, d, float(t), int(steps))

    def rk4_step(self, z: Array, u: Array, d: Array, h: Array | float) -> Array:
        """One classical RK4 step per row, with its own step size (compiled).

        Parameters
        ----------
        z : ndarray, shape (N, n)
        u : ndarray, shape (N, p)
        d : ndarray, shape (N, q)
        h : float or ndarray, shape (N,) or (N, 1)
            Step size, one for all rows or one per row.

        Returns
        -------
        ndarray, shape (N, n)
            ``z + (h/6) (k1 + 2 k2 + 2 k3 + k4)``, no periodic wrapping.

        Raises
        ------
        InputError
            On a shape that does not match the model.
        """
        z, u, d = self._batch(z, u, d)
        return self.kernels.rk4_step(z, u, d, h)

    def sparsity(self) -> NDArray[np.bool_]:
        """Structural nonzeros of ``[df/dz, df/dd]``, bool array of shape (n, n + q)."""
        jac = self.jac_z.row_join(self.jac_d) if self.q else self.jac_z
        return np.array([[entry != 0 for entry in row] for row in jac.tolist()], dtype=bool).reshape(
            self.n, self.n + self.q
        )
