"""Compiled kernels generated from the symbolic model.

The sympy model stays the single source: each kernel is Python source text
generated from the expressions, written once to a cache folder under a name
keyed by the hash of that text (and of the numba version), and imported from
there. Because the file is stable, numba's ``cache=True`` reuses the machine
code across processes and runs; a changed model gives a new file.

The cache folder is ``$HIERLTL_CACHE_DIR``, else ``~/.cache/hierltl``; if it
cannot be written, a private temporary folder is used (compiled once per
process then).

:func:`point_kernels` generates the point kernels of a model: the RK4 flow of
many points under constant inputs (the prefilter of the refinement) and one
RK4 step with a step size per row (the closed loop of the simulator). They
repeat the floating-point operations of the numpy reference in the same order
(no fast-math, no fused multiply-add). Sine and cosine are the kernels' own,
branch-free (fdlibm's polynomials), so that LLVM puts several rows in the
SIMD lanes of one loop: within 2**-53 of libm's, about 3 times the
throughput of calls into libm on the office unicycle; rows with an argument
beyond :data:`~hierlt.dynamics.trig.TRIG_MAX` are computed again with libm's. Other functions
(exp, log, ...) call libm, and their loop runs one row at a time. A large batch is split into
contiguous row blocks, run on Python threads (the kernel releases the GIL),
as many as numba's thread count (``numba.set_num_threads``); each point is
computed by one thread with the same operations whatever its lane, so results
are bit-identical for any number of threads. This costs one compiled function
per model, not a second ``parallel=True`` variant, whose compile took as long
again.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, wait
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, TypeVar

import numpy as np
import sympy as sp
from numpy.typing import NDArray
from sympy.printing.pycode import PythonCodePrinter

from hierlt.dynamics import trig
from hierlt.errors import InputError

if TYPE_CHECKING:
    from hierlt.dynamics.model import Dynamics

__all__ = ["PointKernels", "cache_dir", "in_blocks", "load_module", "point_kernels", "point_source",
           "step_source"]

Array = NDArray[np.float64]
T = TypeVar("T")

_LOADED: dict[str, ModuleType] = {}


def cache_dir() -> Path:
    """The folder that holds generated kernel sources (created on demand)."""
    base = os.environ.get("HIERLTL_CACHE_DIR")
    root = Path(base) if base else Path.home() / ".cache" / "hierltl"
    folder = root / "kernels"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".probe-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError:
        folder = Path(tempfile.mkdtemp(prefix="hierltl-kernels-"))
    return folder


def _numba_version() -> str:
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency
        return "none"
    return str(numba.__version__)


def load_module(source: str, tag: str) -> ModuleType:
    """Import generated ``source`` as a module, from a file keyed by its hash.

    Parameters
    ----------
    source : str
        Python source of the kernels (typically ``@numba.njit(cache=True)``
        functions).
    tag : str
        A short readable prefix of the file name (``"reach"``, ``"flow"``).

    Returns
    -------
    module
        The imported module; the same object for the same source within a
        process.
    """
    digest = hashlib.sha256(f"{_numba_version()}\n{source}".encode()).hexdigest()[:20]
    name = f"hierltl_kernel_{tag}_{digest}"
    if name in _LOADED:
        return _LOADED[name]
    path = cache_dir() / f"{name}.py"
    if not path.exists() or path.read_text() != source:
        tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
        tmp.write_text(source)
        os.replace(tmp, path)  # atomic: concurrent writers write the same text
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    _LOADED[name] = module
    return module


# ------------------------------------------------------------ point kernels
#: Below this many rows a batch runs on the calling thread; for the point flow, rows of
#: :data:`PARALLEL_STEPS` RK4 steps: a flow of fewer steps needs as many times more rows,
#: since the work, not the rows, must outweigh handing a block to a thread (about 0.1 ms
#: on this 2-core machine: 5,288 rows of one step took 240 to 250 us on two threads
#: against 165 to 173 us on one, and of eight steps 474 to 505 us against 795 to 827 us).
PARALLEL_MIN_ROWS = 4096
PARALLEL_STEPS = 8
_THREADS: dict[int, ThreadPoolExecutor] = {}
_THREADS_LOCK = threading.Lock()


def _threads(count: int) -> ThreadPoolExecutor:
    """The process's pool of ``count`` kernel threads (created on first use)."""
    with _THREADS_LOCK:
        if count not in _THREADS:
            _THREADS[count] = ThreadPoolExecutor(count, thread_name_prefix="hierlt-kernel")
        return _THREADS[count]


def stop_threads() -> None:
    """Stop the kernel threads, idle between batches (the next large batch starts them
    again), so that this process can fork (:func:`hierlt.synth.start_method`)."""
    with _THREADS_LOCK:
        pools = list(_THREADS.values())
        _THREADS.clear()
    for pool in pools:
        pool.shutdown(wait=True)


def in_blocks(rows: Callable[[int, int], T], N: int, threads_from: int = PARALLEL_MIN_ROWS) -> list[T]:
    """``rows(a, b)`` over contiguous blocks of ``[0, N)``: one block on the calling
    thread below ``threads_from`` rows, else one per numba thread, the first on the calling
    thread (``rows`` releases the GIL). Returns the results of the blocks, in order, once
    every block has ended; a block's error is raised."""
    import numba

    count = 1 if N < threads_from else min(numba.get_num_threads(), N)
    if count <= 1:
        return [rows(0, N)]
    cuts = [N * k // count for k in range(count + 1)]
    # the calling thread takes the first block: one thread fewer to wake (an idle core of a
    # virtual machine can take a tenth of a millisecond to start)
    others = [_threads(count - 1).submit(rows, a, b) for a, b in zip(cuts[1:-1], cuts[2:])]
    try:
        first = rows(cuts[0], cuts[1])
    finally:
        wait(others)  # the blocks write into shared arrays: none may outlive the call
    return [first, *(f.result() for f in others)]


class _Printer(PythonCodePrinter):
    """Python code for numba: ``math`` functions, symbols renamed to kernel locals.

    With ``fast``, ``sin`` and ``cos`` print as the branch-free ``_sin`` and
    ``_cos`` of :func:`_trig` (which the loop vectorizer can put in SIMD
    lanes, unlike calls into libm), and their arguments are kept in ``args``.
    """

    def __init__(self, names: dict[sp.Symbol, str], fast: bool = False) -> None:
        super().__init__({"fully_qualified_modules": True, "standard": "python3", "strict": True})
        self._names = names
        self._fast = fast
        self.args: list[str] = []

    def _print_Symbol(self, expr: sp.Symbol) -> str:
        try:
            return self._names[expr]
        except KeyError:
            raise InputError(f"symbol {expr} is not a declared variable of the model") from None

    def _trig(self, expr: sp.Expr, name: str) -> str:
        if not self._fast:
            return f"math.{name}({self._print(expr.args[0])})"
        arg = self._print(expr.args[0])
        self.args.append(arg)
        return f"_{name}({arg})"

    def _print_sin(self, expr: sp.Expr) -> str:
        return self._trig(expr, "sin")

    def _print_cos(self, expr: sp.Expr) -> str:
        return self._trig(expr, "cos")


def _expression_code(dynamics: Dynamics, fast: bool = False) -> tuple[list[str], list[str]]:
    """One line of code per ``f_i``, in the locals ``w0.., u0.., d0..``, and the
    arguments of its ``_sin`` and ``_cos`` (with ``fast``; see :class:`_Printer`)."""
    names = {s: f"w{i}" for i, s in enumerate(dynamics.state_symbols)}
    names |= {s: f"u{i}" for i, s in enumerate(dynamics.input_symbols)}
    names |= {s: f"d{i}" for i, s in enumerate(dynamics.disturbance_symbols)}
    printer = _Printer(names, fast)
    lines = []
    for expr in dynamics.exprs:
        try:
            code = printer.doprint(expr)
        except sp.printing.codeprinter.PrintMethodNotImplementedError as err:
            raise InputError(f"cannot compile {expr}: {err}") from err
        lines.append(f"float({code})" if expr.is_number else code)
    return lines, list(dict.fromkeys(printer.args))


def _rk4_lines(exprs: Sequence[str], indent: str, checks: Sequence[str] = ()) -> list[str]:
    """One RK4 step of the locals ``z0..`` with ``hh = 0.5 h`` and ``h6 = h / 6``.

    The operations are those of the numpy reference, in its order:
    ``k2 = f(z + (0.5 h) k1)``, ..., ``z + (h/6)(((k1 + 2 k2) + 2 k3) + k4)``.
    After each stage, ``good`` becomes False if one of the ``checks`` (the
    arguments of ``_sin`` and ``_cos``) is outside ``[-TRIG_MAX, TRIG_MAX]``
    or NaN.
    """
    n = len(exprs)
    lines = []
    for stage, (scale, prev) in enumerate(((None, None), ("hh", 1), ("hh", 2), ("h", 3)), start=1):
        for i in range(n):
            lines.append(f"w{i} = z{i}" if scale is None else f"w{i} = z{i} + {scale} * k{prev}_{i}")
        lines += [f"k{stage}_{i} = {code}" for i, code in enumerate(exprs)]
        lines += [f"good = good & (abs({arg}) <= TRIG_MAX)" for arg in checks]
    lines += [f"z{i} = z{i} + h6 * (k1_{i} + 2.0 * k2_{i} + 2.0 * k3_{i} + k4_{i})" for i in range(n)]
    return [indent + line for line in lines] or [indent + "pass"]


#: Rows per block of the vectorized point kernel (its scratch columns).
POINT_BLOCK = 128

#: How the sine and cosine below compile: inlined by numba, for the loop vectorizer of the
#: point kernels, or left to LLVM in the scalar step (a fraction of the compile time, the
#: same bits).
_VECTOR_JIT, _SCALAR_JIT = 'njit(inline="always", error_model="numpy")', 'njit(error_model="numpy")'


def _trig(jit: str) -> str:
    """The kernels' own sine and cosine (:func:`hierlt.dynamics.trig.sincos`), decorated with
    ``@jit``."""
    own = trig.source().replace("def sincos(x):", f"@{jit}\ndef _sincos(x):", 1)
    return f"""
{own}

@{jit}
def _sin(x):
    return _sincos(x)[0]


@{jit}
def _cos(x):
    return _sincos(x)[1]
"""


def _kernel_lines(name: str, exprs: Sequence[str], checks: Sequence[str], n: int, p: int, q: int
                  ) -> list[str]:
    """The RK4 kernel ``name``: rows are copied, by blocks of :data:`POINT_BLOCK`, into
    scratch columns (one per variable), so that the inner loop runs over rows with unit
    stride and no index wraparound, the shape LLVM's loop vectorizer takes."""
    cols = [f"z{i}" for i in range(n)] + [f"u{i}" for i in range(p)] + [f"d{i}" for i in range(q)]
    src = [("z", i) for i in range(n)] + [("u", i) for i in range(p)] + [("d", i) for i in range(q)]
    return [
        "",
        "",
        "@njit(cache=True, nogil=True, error_model='numpy')",
        f"def {name}(z, u, d, hs, hstride, steps, out, ok, start, stop):",
        f"    buf = np.empty(({len(cols) + 1}, {POINT_BLOCK}))",
        "    bad = 0",
        f"    oks = np.empty({POINT_BLOCK}, dtype=np.bool_)",
        f"    for b in range(start, stop, {POINT_BLOCK}):",
        f"        m = min(stop, b + {POINT_BLOCK}) - b",
        *[f"        c_{c} = buf[{k}, :m]" for k, c in enumerate(cols)],
        f"        c_h = buf[{len(cols)}, :m]",
        "        for j in range(m):",
        *[f"            c_{c}[j] = {a}[b + j, {i}]" for c, (a, i) in zip(cols, src)],
        "            c_h[j] = hs[(b + j) * hstride]",
        "            oks[j] = True",
        "        for _ in range(steps):",
        "            for j in range(m):",
        *[f"                {c} = c_{c}[j]" for c in cols],
        "                h = c_h[j]",
        "                hh = 0.5 * h",
        "                h6 = h / 6.0",
        *(["                good = oks[j]"] if checks else []),
        *_rk4_lines(exprs, " " * 16, checks),
        *[f"                c_z{i}[j] = z{i}" for i in range(n)],
        *(["                oks[j] = good"] if checks else []),
        "        for j in range(m):",
        *[f"            out[b + j, {i}] = c_z{i}[j]" for i in range(n)],
        "            ok[b + j] = oks[j]",
        "            bad += not oks[j]",
        "    return bad",
    ]


def _codes(dynamics: Dynamics) -> tuple[list[str], list[str], list[str]]:
    """The code of each ``f_i`` with the own sine and cosine, their arguments, and the
    code with libm's (see :func:`_expression_code`)."""
    fast, checks = _expression_code(dynamics, fast=True)
    return fast, checks, _expression_code(dynamics)[0]


def _header(dynamics: Dynamics, title: str, exact: Sequence[str], jit: str = _VECTOR_JIT
            ) -> list[str]:
    """The top of a generated module: docstring (with the expressions), imports, and the
    sine and cosine of :func:`_trig`, compiled with ``jit``."""
    return [
        f'"""{title} generated by hierlt.dynamics.codegen. Do not edit.',
        "",
        f"n={dynamics.n} p={dynamics.p} q={dynamics.q}",
        *[f"f{i} = {code}" for i, code in enumerate(exact)],
        '"""',
        "",
        "import math  # noqa: F401",
        "",
        "import numpy as np",
        "from numba import njit",
        "",
        _trig(jit),
    ]


def point_source(dynamics: Dynamics) -> str:
    """Python source of the point kernels of ``dynamics`` (numba).

    Parameters
    ----------
    dynamics : Dynamics

    Returns
    -------
    str
        A module with two functions of the signature ``(z, u, d, hs, hstride,
        steps, out, ok, start, stop)``, ``rk4`` and ``rk4_libm``: ``steps``
        RK4 steps of size ``hs[i * hstride]`` from each row ``i`` in ``[start,
        stop)``, written to ``out[i]``, without the GIL; they return the
        number of rows with ``ok[i]`` False. ``rk4`` uses the sine and cosine
        of :func:`_trig` and sets ``ok[i]`` False where one of their arguments
        was outside ``[-TRIG_MAX, TRIG_MAX]`` or NaN; ``rk4_libm`` uses libm's
        (and sets ``ok[i]`` True). The text depends only on the expressions and
        the variable counts.

    Raises
    ------
    InputError
        If an expression uses a function that has no Python ``math`` code.
    """
    n, p, q = dynamics.n, dynamics.p, dynamics.q
    fast, checks, exact = _codes(dynamics)
    body = _kernel_lines("rk4", fast, checks, n, p, q) + _kernel_lines("rk4_libm", exact, (), n, p, q)
    return "\n".join(_header(dynamics, "Point kernels", exact) + body) + "\n"


def step_source(dynamics: Dynamics) -> str:
    """Python source of one RK4 step of one row, for kernels that loop in numba.

    Parameters
    ----------
    dynamics : Dynamics

    Returns
    -------
    str
        A module with the numba function ``advance(z, u, d, h, out)``: one
        RK4 step of size ``h`` from the state ``z`` (n,) under ``u`` (p,) and
        ``d`` (q,), written to ``out`` (n,), which must not be ``z``. It gives the same
        bits as :meth:`PointKernels.rk4_step` on that row: the own sine and
        cosine, and libm's where an argument is beyond :data:`~hierlt.dynamics.trig.TRIG_MAX`. Loop
        code appended to the text can call it.

    Raises
    ------
    InputError
        If an expression uses a function that has no Python ``math`` code.
    """
    n, p, q = dynamics.n, dynamics.p, dynamics.q
    fast, checks, exact = _codes(dynamics)
    body = []
    for name, exprs, chk in (("_step", fast, checks), ("_step_libm", exact, ())):
        body += [
            "",
            "",
            "@njit(error_model='numpy')",
            f"def {name}(z, u, d, h, out):",
            *[f"    z{i} = z[{i}]" for i in range(n)],
            *[f"    u{i} = u[{i}]" for i in range(p)],
            *[f"    d{i} = d[{i}]" for i in range(q)],
            "    hh = 0.5 * h",
            "    h6 = h / 6.0",
            "    good = True",
            *_rk4_lines(exprs, "    ", chk),
            *[f"    out[{i}] = z{i}" for i in range(n)],
            "    return good",
        ]
    body += [
        "",
        "",
        "@njit(error_model='numpy')",
        "def advance(z, u, d, h, out):",
        "    if not _step(z, u, d, h, out):",
        "        _step_libm(z, u, d, h, out)",
    ]
    return "\n".join(_header(dynamics, "One RK4 step", exact, _SCALAR_JIT) + body) + "\n"


class PointKernels:
    """Compiled point kernels of one model (see :func:`point_kernels`).

    The inputs are checked by :class:`~hierlt.dynamics.Dynamics`; here they
    are made C-contiguous float64 so that each kernel compiles once.
    """

    def __init__(self, module: ModuleType) -> None:
        self.module = module

    def flow(self, z: Array, u: Array, d: Array, t: float, steps: int) -> Array:
        """RK4 flow of points under constant inputs: shape (N, n) from z (N, n), u (N, p), d (N, q)."""
        return self._run(z, u, d, np.array([t / steps]), 0, steps)

    def rk4_step(self, z: Array, u: Array, d: Array, h: Array | float) -> Array:
        """One RK4 step with a step size per row ``h`` (scalar, shape (N,) or (N, 1))."""
        hs = np.ascontiguousarray(h, dtype=np.float64).reshape(-1)
        if hs.size != 1 and hs.size != len(z):
            raise InputError(f"h must be a scalar or have one value per row ({len(z)}), got {np.shape(h)}")
        return self._run(z, u, d, hs, 0 if hs.size == 1 else 1, 1)

    def _run(self, z: Array, u: Array, d: Array, hs: Array, hstride: int, steps: int) -> Array:
        z, u, d = (np.ascontiguousarray(a, dtype=np.float64) for a in (z, u, d))
        N, kernel, steps = len(z), self.module.rk4, int(steps)
        out, ok = np.empty_like(z), np.empty(N, dtype=bool)
        rows_from = PARALLEL_MIN_ROWS * max(1, PARALLEL_STEPS // steps)
        if sum(in_blocks(lambda a, b: kernel(z, u, d, hs, hstride, steps, out, ok, a, b), N,
                         rows_from)):
            # rows with a sine or cosine argument beyond TRIG_MAX (or NaN): libm's
            rows = np.flatnonzero(~ok)
            h = hs if hstride == 0 else np.ascontiguousarray(hs[rows])
            part = np.empty((len(rows), z.shape[1]))
            self.module.rk4_libm(z[rows], u[rows], d[rows], h, hstride, steps, part, ok[rows], 0,
                                 len(rows))
            out[rows] = part
        return out


def point_kernels(dynamics: Dynamics) -> PointKernels:
    """Compile (or load from the cache) the point kernels of ``dynamics``.

    Parameters
    ----------
    dynamics : Dynamics

    Returns
    -------
    PointKernels
        The same module for the same expressions within a process; across
        processes numba loads the machine code from the cache folder.
    """
    return PointKernels(load_module(point_source(dynamics), "point"))
