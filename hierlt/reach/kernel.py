"""The compiled reach engine: a model as tapes, and the call of :mod:`hierlt.reach._kernel`.

:class:`ReachKernel` turns a :class:`~hierlt.reach.engine.ReachSystem` into
the arrays of the generic kernel: the interval tapes of ``F`` and of the
Jacobian entries (:meth:`hierlt.dynamics.intervals.IntervalFunction.tape`),
and a point tape of each ``f_i``, read from the numpy code that sympy
generated for it (:func:`point_tape`), so that the kernel does numpy's
operations in numpy's order.

The kernel's source is loaded through :func:`hierlt.dynamics.codegen.load_module`,
under a name keyed by its text and by the values of the constants it imports
(the interval arithmetic's widening and operation codes; the engine's
iteration counts and the configuration are passed as an array): numba's
cache then holds machine code for exactly that text, compiled once per
machine (:func:`warm`), and a changed constant gives a new file rather than
stale code.

A batch of at least :data:`THREADS_FROM` boxes is split into row blocks on
Python threads (the kernel releases the GIL); each box is computed by one
thread, so the result does not depend on the number of threads.
"""

from __future__ import annotations

import ast
import inspect
import textwrap
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from hierlt.dynamics import intervals, trig
from hierlt.dynamics.codegen import PARALLEL_MIN_ROWS, in_blocks, load_module
from hierlt.reach._tapes import (
    F_SQRT,
    P_ADD,
    P_CONST,
    P_DIV,
    P_FUNC,
    P_MUL,
    P_NEG,
    P_POW,
    P_POWC,
    P_SUB,
)

if TYPE_CHECKING:
    from hierlt.reach.engine import ReachSystem

__all__ = ["ReachKernel", "Unsupported", "is_cached", "point_tape", "warm"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: boxes from which a batch is split over numba's threads (chosen, not tuned: about 4 ms of
#: work at 8 us a box, far more than handing a block to a thread costs)
THREADS_FROM = PARALLEL_MIN_ROWS // 8
_HERE = Path(__file__).parent
_TAPES_IMPORT = "from hierlt.reach._tapes import"
_MODULE: ModuleType | None = None

_BINOPS = {ast.Add: P_ADD, ast.Sub: P_SUB, ast.Mult: P_MUL, ast.Div: P_DIV, ast.Pow: P_POW}
_FOLD: dict[type, Callable[[float, float], float]] = {
    ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b, ast.Pow: lambda a, b: a**b,
}
#: numpy function -> its number in the kernel (``F_*``: the order of intervals._FUNCS, then sqrt)
#: (``sin`` and ``cos`` are the kernel's polynomials, :data:`hierlt.dynamics.trig.NUMPY`)
_NUMPY = {"exp": np.exp, "log": np.log, "tan": np.tan, "tanh": np.tanh, "atan": np.arctan,
          "asin": np.arcsin, "acos": np.arccos, "sinh": np.sinh, "cosh": np.cosh,
          "asinh": np.arcsinh, "acosh": np.arccosh, "atanh": np.arctanh, **trig.NUMPY}
_FUNCS: dict[Any, int] = {_NUMPY[name]: k for k, name in enumerate(intervals.FUNCTION_NAMES.values())}
_FUNCS[np.sqrt] = F_SQRT


class Unsupported(Exception):
    """The model's code has an operation the kernel does not know (the numpy engine runs it)."""


def _sources() -> tuple[str, str]:
    """The text of ``_tapes`` with the values of its imported constants, and of ``_kernel``."""
    names = sorted(k for k in dir(intervals) if k.startswith("OP_"))
    names += ["_DELTA", "_PI_HI", "_REL", "_TINY", "_TRIG_MAX_ARG"]
    trailer = "".join(f"\n# {k} = {getattr(intervals, k)!r}" for k in names)
    trailer += "".join(f"\n# {line}" for line in trig.source().splitlines())
    kernel = _HERE.joinpath("_kernel.py").read_text()
    if kernel.count(_TAPES_IMPORT) != 1:
        raise RuntimeError(f"_kernel.py must import its tapes as {_TAPES_IMPORT!r}, once")
    return _HERE.joinpath("_tapes.py").read_text() + trailer + "\n", kernel


def _module() -> ModuleType:
    """The kernel module (:mod:`hierlt.reach._kernel`), loaded once per process.

    Both source files are loaded through
    :func:`~hierlt.dynamics.codegen.load_module`: ``_tapes`` under a name keyed
    by its text and the values of the constants it imports from
    :mod:`hierlt.dynamics.intervals`, ``_kernel`` with its import of
    ``_tapes`` pointed at that name. numba caches machine code per file and
    does not see changes in the modules a file imports: keyed names make
    every such change a new file, compiled afresh, rather than stale code.
    """
    global _MODULE
    if _MODULE is None:
        tapes_text, kernel_text = _sources()
        tapes = load_module(tapes_text, "tapes")
        _MODULE = load_module(kernel_text.replace(_TAPES_IMPORT, f"from {tapes.__name__} import"),
                              "reach")
    return _MODULE


def is_cached() -> bool:
    """Whether numba's cache holds the kernel's machine code (a first call then loads it
    in about a second instead of compiling it in about a minute)."""
    return _has_cache(_module())


def _has_cache(mod: Any) -> bool:
    """Whether numba's index of ``mod.reach_rows`` is beside the module's file."""
    folder = Path(mod.__file__ or "").parent / "__pycache__"
    return any(folder.glob(f"{mod.__name__}.reach_rows-*.nbi"))


def warm() -> float:
    """Compile the kernel, or load it from the cache; returns the seconds it took.

    The kernel is one for all models, so a one-state system compiles it.
    """
    from hierlt.dynamics import Dynamics
    from hierlt.reach.config import ReachConfig
    from hierlt.reach.engine import ReachSystem

    t0 = time.perf_counter()
    dyn = Dynamics.from_expressions(["x"], ["u"], ["d"], {"x": "u*sin(x) + d"})
    one = np.ones((1, 1))
    system = ReachSystem(dyn, -0.1 * one[0], 0.1 * one[0], -one[0], one[0], ReachConfig(tau=1.0))
    ReachKernel(system).run(0.0 * one, 0.1 * one, one)
    return time.perf_counter() - t0


# --------------------------------------------------------------- point tapes
class _PointTape:
    def __init__(self, nsym: int) -> None:
        self.nsym = nsym
        self.rows: list[tuple[int, int, int, int, float]] = []

    def op(self, op: int, a: int = -1, b: int = -1, k: int = 0, c: float = 0.0) -> int:
        self.rows.append((op, a, b, k, c))
        return self.nsym + len(self.rows) - 1

    def slot(self, v: int | float) -> int:
        return v if isinstance(v, int) else self.op(P_CONST, c=v)


def _number(x: Any) -> float | None:
    if isinstance(x, bool) or not isinstance(x, int | float):
        return None
    return float(x) if isinstance(x, float) or abs(x) < 2**53 else None


def _expr(tape: _PointTape, e: ast.expr, args: dict[str, int], env: dict[str, Any]) -> int | float:
    """Slot of ``e`` (an int), or its value (a float) if it is a constant."""
    if isinstance(e, ast.Constant) and (v := _number(e.value)) is not None:
        return v
    if isinstance(e, ast.Name):
        if e.id in args:
            return args[e.id]
        if (v := _number(env.get(e.id))) is not None:
            return v
    if isinstance(e, ast.UnaryOp) and isinstance(e.op, ast.USub | ast.UAdd):
        x = _expr(tape, e.operand, args, env)
        if isinstance(e.op, ast.UAdd):
            return x
        return -x if isinstance(x, float) else tape.op(P_NEG, x)
    if isinstance(e, ast.BinOp) and type(e.op) in _BINOPS:
        a, b = _expr(tape, e.left, args, env), _expr(tape, e.right, args, env)
        if isinstance(a, float) and isinstance(b, float):  # Python evaluates it
            try:
                return float(_FOLD[type(e.op)](a, b))
            except (ArithmeticError, TypeError) as err:
                raise Unsupported(f"constant {ast.unparse(e)}: {err}") from None
        if isinstance(e.op, ast.Pow) and isinstance(b, float):
            return tape.op(P_POWC, tape.slot(a), c=b)
        return tape.op(_BINOPS[type(e.op)], tape.slot(a), tape.slot(b))
    if (isinstance(e, ast.Call) and isinstance(e.func, ast.Name) and len(e.args) == 1
            and not e.keywords and env.get(e.func.id) in _FUNCS):
        x = tape.slot(_expr(tape, e.args[0], args, env))
        return tape.op(P_FUNC, x, k=_FUNCS[env[e.func.id]])
    raise Unsupported(f"no point operation for {ast.unparse(e)}")


def point_tape(functions: Sequence[Callable], nsym: int
               ) -> tuple[IntArray, Array, IntArray, IntArray, IntArray]:
    """The point tape of numpy functions of ``nsym`` arguments, read from their source.

    Parameters
    ----------
    functions : sequence of callable
        :attr:`hierlt.dynamics.Dynamics.functions` (sympy's ``lambdify`` output).
    nsym : int

    Returns
    -------
    code : ndarray of int64, shape (K, 4)
        ``(op, a, b, k)`` of each operation; operation ``i`` writes slot ``nsym + i``.
    param : ndarray, shape (K, 2)
        The constant of ``P_CONST`` and ``P_POWC``.
    start, stop, out : ndarray of int64, shape (n,)
        The operations of function ``i`` and the slot of its value.

    Raises
    ------
    Unsupported
        If the source cannot be read, or uses anything but numbers, the
        arguments, ``+ - * / **`` and the numpy functions of the interval
        arithmetic.
    """
    tape = _PointTape(nsym)
    start, stop, out = [], [], []
    for fn in functions:
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
        except (OSError, TypeError, SyntaxError) as err:
            raise Unsupported(f"no source for {fn!r}: {err}") from None
        body = tree.body[0] if tree.body else None
        if not (isinstance(body, ast.FunctionDef) and len(body.body) == 1
                and isinstance(body.body[0], ast.Return) and body.body[0].value is not None):
            raise Unsupported(f"{fn!r} is not one return statement")
        names = [a.arg for a in body.args.args]
        if len(names) != nsym or body.args.vararg or body.args.kwonlyargs:
            raise Unsupported(f"{fn!r} does not take the {nsym} model variables")
        start.append(len(tape.rows))
        out.append(tape.slot(_expr(tape, body.body[0].value, {s: k for k, s in enumerate(names)},
                                   getattr(fn, "__globals__", {}))))
        stop.append(len(tape.rows))
    code = np.array([r[:4] for r in tape.rows], dtype=np.int64).reshape(-1, 4)
    param = np.zeros((len(tape.rows), 2))
    param[:, 0] = [r[4] for r in tape.rows]
    first, last, slot = (np.array(x, dtype=np.int64) for x in (start, stop, out))
    return code, param, first, last, slot


# ------------------------------------------------------------------ kernel
def _entries(pairs: Sequence[tuple[int, int]], n: int) -> tuple[IntArray, IntArray]:
    """``pairs`` (row-major) as an array (E, 2) and the start of each row's entries (n + 1,)."""
    arr = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    return arr, np.searchsorted(arr[:, 0], np.arange(n + 1)).astype(np.int64)


def _reads(tape: tuple[NDArray[Any], ...], n: int, p: int, q: int
           ) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """The states and the disturbances that the point code of each ``f_i`` reads (from
    :func:`point_tape`'s ``tape``), as indices and the start of each ``i``'s: the duplicated
    field fills only those."""
    code, _, start, stop, out = tape
    states: list[list[int]] = []
    dists: list[list[int]] = []
    for i in range(len(start)):
        slots = {int(out[i])} | {int(a) for a in code[start[i]:stop[i], 1:3].ravel()}
        states.append(sorted(j for j in slots if 0 <= j < n))
        dists.append(sorted(j - n - p for j in slots if n + p <= j < n + p + q))
    return (*_ragged(states), *_ragged(dists))


def _ragged(rows: list[list[int]]) -> tuple[IntArray, IntArray]:
    """Lists of indices as one array and the start of each list (len(rows) + 1,)."""
    flat = np.array([j for r in rows for j in r], dtype=np.int64)
    return flat, np.cumsum([0] + [len(r) for r in rows]).astype(np.int64)


class ReachKernel:
    """The compiled :meth:`ReachSystem.reach_with_tube` of one system.

    Parameters
    ----------
    system : ReachSystem
        Its tapes and configuration are read once.

    Raises
    ------
    Unsupported
        If the point code of ``f`` has an operation the kernel does not know.
    """

    def __init__(self, system: ReachSystem) -> None:
        from hierlt.reach import engine, integrator

        n, cfg, mod = system.n, system.config, _module()
        nsym = n + system.p + system.q
        zent, zptr = _entries(system._zent, n)
        dent, dptr = _entries(system._dent, n)
        ptape = point_tape(system._fun, nsym)
        self._model = (
            *system._F.tape(), *system._J.tape(), *ptape,
            zent, zptr, dent, dptr, system._jac_rows.copy(),
            np.array(system._jac_idx, dtype=np.int64), system._f_rows.copy(),
            system.d_lower.copy(), system.d_upper.copy(), system.z_lower.copy(),
            system.z_upper.copy(), *_reads(ptape, n, system.p, system.q),
        )
        values = {
            mod.C_TAU: cfg.tau, mod.C_RTOL: cfg.rtol, mod.C_ATOL: cfg.atol, mod.C_STEPS: cfg.steps,
            mod.C_MAX_STEPS: cfg.max_steps, mod.C_SUBSTEPS: cfg.substeps,
            mod.C_ROUND: engine._ROUND_REL, mod.C_PICARD_ITERS: engine._PICARD_ITERS,
            mod.C_PICARD_INFLATE: engine._PICARD_INFLATE, mod.C_ROUNDS: engine._VALIDITY_ROUNDS,
            mod.C_GLOBAL: float(cfg.global_bounds), mod.C_SPLITS: cfg.max_splits,
            mod.C_JAC_REL: engine._JAC_INFLATE_REL, mod.C_JAC_ABS: engine._JAC_INFLATE_ABS,
            mod.C_MARGIN: engine._VALIDITY_MARGIN,
        }
        self._cfg = np.array([values[k] for k in range(len(values))], dtype=np.float64)
        self._dpa = np.zeros((6, 5))
        for s, row in enumerate(integrator._DP_A):
            self._dpa[s, : len(row)] = row
        self._dpb = np.array(integrator._DP_B)

    def run(self, lower: Array, upper: Array, inputs: Array) -> tuple[Array, NDArray[np.int8]]:
        """Reach boxes and tubes of a checked batch.

        Parameters
        ----------
        lower, upper : ndarray, shape (N, n)
        inputs : ndarray, shape (N, p)

        Returns
        -------
        out : ndarray, shape (4, N, n)
            Reach box lower and upper bounds, tube lower and upper bounds.
        status : ndarray of int8, shape (N,)
            0 where ``out`` holds the box's answer, 1 where the numpy
            reference must compute it (it raises the DomainError there).
        """
        lower, upper, inputs = (np.ascontiguousarray(a, dtype=np.float64) for a in (lower, upper, inputs))
        out = np.empty((4, *lower.shape))
        status = np.zeros(len(lower), dtype=np.int8)
        kernel = _module().reach_rows
        in_blocks(lambda a, b: kernel(lower, upper, inputs, a, b, out, status, self._model,
                                      self._cfg, self._dpa, self._dpb), len(lower), THREADS_FROM)
        return out, status
