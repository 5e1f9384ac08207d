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
(no fast-math, no fused multiply-add), so they match it up to the last bits
of the libm functions. A large batch is split into contiguous row blocks, run
on Python threads (the kernel releases the GIL), as many as numba's thread
count (``numba.set_num_threads``); each point is computed by one thread, so
results are bit-identical for any number of threads. This costs one compiled
function per model, not a second ``parallel=True`` variant, whose compile
took as long again.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np
import sympy as sp
from numpy.typing import NDArray
from sympy.printing.pycode import PythonCodePrinter

from hierlt.errors import InputError

if TYPE_CHECKING:
    from hierlt.dynamics.model import Dynamics

__all__ = ["PointKernels", "cache_dir", "load_module", "point_kernels", "point_source"]

Array = NDArray[np.float64]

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
#: Below this many rows a batch runs on the calling thread.
PARALLEL_MIN_ROWS = 4096
_THREADS: dict[int, ThreadPoolExecutor] = {}
_THREADS_LOCK = threading.Lock()


def _threads(count: int) -> ThreadPoolExecutor:
    """The process's pool of ``count`` kernel threads (created on first use)."""
    with _THREADS_LOCK:
        if count not in _THREADS:
            _THREADS[count] = ThreadPoolExecutor(count, thread_name_prefix="hierlt-kernel")
        return _THREADS[count]


class _Printer(PythonCodePrinter):
    """Python code for numba: ``math`` functions, symbols renamed to kernel locals."""

    def __init__(self, names: dict[sp.Symbol, str]) -> None:
        super().__init__({"fully_qualified_modules": True, "standard": "python3", "strict": True})
        self._names = names

    def _print_Symbol(self, expr: sp.Symbol) -> str:
        try:
            return self._names[expr]
        except KeyError:
            raise InputError(f"symbol {expr} is not a declared variable of the model") from None


def _expression_code(dynamics: Dynamics) -> list[str]:
    """One line of code per ``f_i``, in the locals ``w0.., u0.., d0..``."""
    names = {s: f"w{i}" for i, s in enumerate(dynamics.state_symbols)}
    names |= {s: f"u{i}" for i, s in enumerate(dynamics.input_symbols)}
    names |= {s: f"d{i}" for i, s in enumerate(dynamics.disturbance_symbols)}
    printer = _Printer(names)
    lines = []
    for expr in dynamics.exprs:
        try:
            code = printer.doprint(expr)
        except sp.printing.codeprinter.PrintMethodNotImplementedError as err:
            raise InputError(f"cannot compile {expr}: {err}") from err
        lines.append(f"float({code})" if expr.is_number else code)
    return lines


def _rk4_lines(exprs: Sequence[str], indent: str) -> list[str]:
    """One RK4 step of the locals ``z0..`` with ``hh = 0.5 h`` and ``h6 = h / 6``.

    The operations are those of the numpy reference, in its order:
    ``k2 = f(z + (0.5 h) k1)``, ..., ``z + (h/6)(((k1 + 2 k2) + 2 k3) + k4)``.
    """
    n = len(exprs)
    lines = []
    for stage, (scale, prev) in enumerate(((None, None), ("hh", 1), ("hh", 2), ("h", 3)), start=1):
        for i in range(n):
            lines.append(f"w{i} = z{i}" if scale is None else f"w{i} = z{i} + {scale} * k{prev}_{i}")
        lines += [f"k{stage}_{i} = {code}" for i, code in enumerate(exprs)]
    lines += [f"z{i} = z{i} + h6 * (k1_{i} + 2.0 * k2_{i} + 2.0 * k3_{i} + k4_{i})" for i in range(n)]
    return [indent + line for line in lines] or [indent + "pass"]


def point_source(dynamics: Dynamics) -> str:
    """Python source of the point kernels of ``dynamics`` (numba).

    Parameters
    ----------
    dynamics : Dynamics

    Returns
    -------
    str
        A module with ``rk4(z, u, d, hs, hstride, steps, out, start, stop)``:
        ``steps`` RK4 steps of size ``hs[i * hstride]`` from each row ``i`` in
        ``[start, stop)``, written to ``out[i]``, without the GIL. The text
        depends only on the expressions and the variable counts.

    Raises
    ------
    InputError
        If an expression uses a function that has no Python ``math`` code.
    """
    n, p, q = dynamics.n, dynamics.p, dynamics.q
    exprs = _expression_code(dynamics)
    load = [f"        z{i} = z[i, {i}]" for i in range(n)]
    load += [f"        u{i} = u[i, {i}]" for i in range(p)]
    load += [f"        d{i} = d[i, {i}]" for i in range(q)]
    store = [f"        out[i, {i}] = z{i}" for i in range(n)]
    body = [
        "    for i in range(start, stop):",
        "        h = hs[i * hstride]",
        "        hh = 0.5 * h",
        "        h6 = h / 6.0",
        *load,
        "        for _ in range(steps):",
        *_rk4_lines(exprs, " " * 12),
        *store,
    ]
    header = [
        '"""Point kernels generated by hierlt.dynamics.codegen. Do not edit.',
        "",
        f"n={n} p={p} q={q}",
        *[f"f{i} = {code}" for i, code in enumerate(exprs)],
        '"""',
        "",
        "import math  # noqa: F401",
        "",
        "from numba import njit",
        "",
        "",
        "@njit(cache=True, nogil=True, error_model='numpy')",
        "def rk4(z, u, d, hs, hstride, steps, out, start, stop):",
    ]
    return "\n".join(header + body) + "\n"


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
        import numba

        z, u, d = (np.ascontiguousarray(a, dtype=np.float64) for a in (z, u, d))
        N, kernel = len(z), self.module.rk4
        out = np.empty_like(z)
        count = 1 if N < PARALLEL_MIN_ROWS else min(numba.get_num_threads(), N)
        if count <= 1:
            kernel(z, u, d, hs, hstride, int(steps), out, 0, N)
            return out
        cuts = [N * k // count for k in range(count + 1)]
        blocks = _threads(count).map(
            lambda a, b: kernel(z, u, d, hs, hstride, int(steps), out, a, b), cuts[:-1], cuts[1:])
        list(blocks)  # waits, and raises a block's error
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
