"""Generator of the compiled reach kernel from the symbolic model.

The sympy model stays the single source. :func:`kernel_source` turns it into
numba source: the sizes and index tables of the model, straight-line interval
code for ``f`` and the used Jacobian entries (one call of a primitive of
:mod:`hierlt.reach._interval_nb` per operation, shared subexpressions computed
once, the same decomposition into operations as
:class:`hierlt.dynamics.intervals.IntervalFunction`), and the point code of the
duplicated vector field. It is appended to the static driver
(``_driver.py``) and loaded by :func:`load_kernel` through
:func:`hierlt.dynamics.codegen.load_module`, so that numba's on-disk cache
keeps the machine code across runs.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

import sympy as sp
from sympy.printing.pycode import pycode

from hierlt.dynamics.codegen import load_module
from hierlt.dynamics.intervals import FUNCTION_NAMES, constant_interval
from hierlt.dynamics.model import Dynamics
from hierlt.errors import ProblemFileError

__all__ = ["Layout", "kernel_source", "load_kernel"]

_DRIVER = Path(__file__).with_name("_driver.py")


class Layout:
    """Which Jacobian entries the kernel uses, in the reference's order.

    Attributes
    ----------
    zent : list of (i, j)
        Off-diagonal entries ``df_i/dz_j`` that are not structurally zero.
    dent : list of (i, k)
        Entries ``df_i/dd_k`` that are not structurally zero.
    jac_rows, f_rows : list of bool, length n
        States on which the used Jacobian entries, and ``f``, depend.
    """

    def __init__(self, dynamics: Dynamics) -> None:
        n, q = dynamics.n, dynamics.q
        jz, jd = dynamics.jac_z, dynamics.jac_d
        self.zent = [(i, j) for i in range(n) for j in range(n) if j != i and jz[i, j] != 0]
        self.dent = [(i, k) for i in range(n) for k in range(q) if jd[i, k] != 0]
        self.entries = [jz[i, j] for i, j in self.zent] + [jd[i, k] for i, k in self.dent]
        used = set().union(*(e.free_symbols for e in self.entries)) if self.entries else set()
        deps = set().union(*(e.free_symbols for e in dynamics.exprs))
        self.jac_rows = [s in used for s in dynamics.state_symbols]
        self.f_rows = [s in deps for s in dynamics.state_symbols]


class _Emitter:
    """Straight-line interval code for expressions; mirrors ``intervals._Tape``."""

    def __init__(self, slots: dict[sp.Basic, tuple[str, str]], points: set[str]) -> None:
        self.slots = dict(slots)
        self.points = set(points)  # names that are exact points (lo is hi)
        self.lines: list[str] = []
        self.count = 0

    def _new(self, call: str) -> tuple[str, str]:
        k = self.count
        self.count += 1
        lo, hi = f"t{k}l", f"t{k}h"
        self.lines.append(f"    {lo}, {hi} = {call}")
        return lo, hi

    def node(self, e: sp.Basic) -> tuple[str, str]:
        if e not in self.slots:
            self.slots[e] = self._build(e)
        return self.slots[e]

    def _const(self, lo: float, hi: float) -> tuple[str, str]:
        if lo == hi:
            self.points.add(repr(lo))
        return repr(lo), repr(hi)

    def _mul(self, a: tuple[str, str], b: tuple[str, str]) -> tuple[str, str]:
        if a[0] in self.points and a[0] == a[1]:
            return self._new(f"iv.mul_point({a[0]}, {b[0]}, {b[1]})")
        if b[0] in self.points and b[0] == b[1]:
            return self._new(f"iv.mul_point({b[0]}, {a[0]}, {a[1]})")
        return self._new(f"iv.mul({a[0]}, {a[1]}, {b[0]}, {b[1]})")

    def _build(self, e: sp.Basic) -> tuple[str, str]:
        if isinstance(e, sp.Symbol):
            raise ProblemFileError(f"unknown symbol {e.name!r} in interval expression")
        if e.is_number:
            return self._const(*constant_interval(e))
        if isinstance(e, sp.Add):
            args = [self.node(a) for a in e.args]
            k = args[0]
            for a in args[1:]:
                k = self._new(f"iv.add({k[0]}, {k[1]}, {a[0]}, {a[1]})")
            return k
        if isinstance(e, sp.Mul):
            coeff, factors = e.as_coeff_mul()
            k = self.node(factors[0])
            for f in factors[1:]:
                k = self._mul(k, self.node(f))
            if coeff != 1:
                clo, chi = constant_interval(coeff)
                if clo == chi:
                    k = self._new(f"iv.scale({clo!r}, {k[0]}, {k[1]})")
                else:
                    k = self._mul(self._const(clo, chi), k)
            return k
        if isinstance(e, sp.Pow):
            return self._pow(e)
        name = FUNCTION_NAMES.get(type(e)) if isinstance(e, sp.Function) and len(e.args) == 1 else None
        if name is None:
            raise ProblemFileError(f"unsupported function or operation in {e}")
        a = self.node(e.args[0])
        return self._new(f"iv.{name}({a[0]}, {a[1]})")

    def _pow(self, e: sp.Pow) -> tuple[str, str]:
        base, ex = e.args
        if ex.is_Integer:
            b = self.node(base)
            return self._new(f"iv.ipow({b[0]}, {b[1]}, {int(ex)})")
        if ex == sp.Rational(1, 2):
            b = self.node(base)
            return self._new(f"iv.sqrt({b[0]}, {b[1]})")
        if ex.is_number and ex.is_real:
            r1, r2 = constant_interval(ex)
            b = self.node(base)
            if r1 == r2 and float(r1).is_integer():
                return self._new(f"iv.ipow({b[0]}, {b[1]}, {int(r1)})")
            if r1 * r2 > 0:
                return self._new(f"iv.rpow({b[0]}, {b[1]}, {r1!r}, {r2!r})")
        b = self.node(base)
        lg = self._new(f"iv.log({b[0]}, {b[1]})")
        x = self.node(ex)
        prod = self._mul(x, lg)
        return self._new(f"iv.exp({prod[0]}, {prod[1]})")


def _interval_function(name: str, dyn: Dynamics, exprs: Sequence[sp.Expr], outs: tuple[str, str]) -> str:
    """``def name(W, rlo, rhi, dl, dh)``: bounds of ``exprs`` into the workspace rows ``outs``."""
    head = [f"@njit(**OPTS)\ndef {name}(W, rlo, rhi, dl, dh):"]
    slots: dict[sp.Basic, tuple[str, str]] = {}
    points: set[str] = set()
    for j, s in enumerate(dyn.state_symbols):
        slots[s] = (f"x{j}l", f"x{j}h")
    for k, s in enumerate(dyn.input_symbols):
        slots[s] = (f"u{k}", f"u{k}")
        points.add(f"u{k}")
    for k, s in enumerate(dyn.disturbance_symbols):
        slots[s] = (f"d{k}l", f"d{k}h")
    em = _Emitter(slots, points)
    results = [em.node(e) for e in exprs]
    text = " ".join(em.lines).replace(",", " ").replace("(", " ").replace(")", " ")
    used = set(text.split()) | {x for r in results for x in r}
    body = []
    for lo, hi in slots.values():
        if lo not in used and hi not in used:
            continue
        src = {"x": ("W[rlo, ", "W[rhi, "), "u": ("W[U, ", ""), "d": ("dl[", "dh[")}[lo[0]]
        idx = lo[1:-1] if lo[0] != "u" else lo[1:]
        if lo == hi:
            body.append(f"    {lo} = {src[0]}{idx}]")
        else:
            body.append(f"    {lo}, {hi} = {src[0]}{idx}], {src[1]}{idx}]")
    body += em.lines
    body += [f"    W[{outs[0]}, {i}], W[{outs[1]}, {i}] = {lo}, {hi}" for i, (lo, hi) in enumerate(results)]
    return "\n".join(head + body + ["    return"]) + "\n"


def _field_function(dyn: Dynamics, lay: Layout) -> str:
    """``def field(W, ry, rout, dl, dh)``: the duplicated system, workspace row ry to row rout."""
    n = dyn.n
    zs, us, ds = dyn.state_symbols, dyn.input_symbols, dyn.disturbance_symbols
    lines = ["@njit(**OPTS)", "def field(W, ry, rout, dl, dh):"]
    lines += [f"    z{j} = W[ry, {j}]" for j in range(n)] + [f"    s{j} = W[ry, {n + j}]" for j in range(n)]
    lines += [f"    u{k} = W[U, {k}]" for k in range(len(us))]
    zidx = {ij: e for e, ij in enumerate(lay.zent)}
    didx = {ik: e for e, ik in enumerate(lay.dent)}
    for i, expr in enumerate(dyn.exprs):
        lo_map: dict[sp.Basic, sp.Symbol] = {s: sp.Symbol(f"u{k}") for k, s in enumerate(us)}
        hi_map = dict(lo_map)
        for j, s in enumerate(zs):
            if (i, j) in zidx:
                e = zidx[i, j]
                lines.append(f"    a{j} = z{j} if W[OWN, {e}] != 0.0 else s{j}")
                lines.append(f"    b{j} = s{j} if W[OWN, {e}] != 0.0 else z{j}")
                lo_map[s], hi_map[s] = sp.Symbol(f"a{j}"), sp.Symbol(f"b{j}")
            else:
                lo_map[s], hi_map[s] = sp.Symbol(f"z{j}"), sp.Symbol(f"s{j}")
        for k, s in enumerate(ds):
            if (i, k) in didx:
                lo_map[s], hi_map[s] = sp.Symbol(f"W[DSL, {didx[i, k]}]"), sp.Symbol(f"W[DSH, {didx[i, k]}]")
            else:
                lo_map[s], hi_map[s] = sp.Symbol(f"dl[{k}]"), sp.Symbol(f"dh[{k}]")
        lines.append(f"    flo = float({pycode(expr.xreplace(lo_map))})")
        lines.append(f"    fhi = float({pycode(expr.xreplace(hi_map))})")
        lines.append(f"    w = W[CC, {i}]")
        lines += [f"    w = w + W[ALPHA, {zidx[i, j]}] * (s{j} - z{j})" for (r, j) in lay.zent if r == i]
        lines.append(f"    W[rout, {i}] = flo - w")
        lines.append(f"    W[rout, {n + i}] = fhi + w")
    return "\n".join(lines) + "\n"


def _array(name: str, values: Sequence, dtype: str) -> str:
    return f"{name} = np.array({list(values)!r}, dtype=np.{dtype})"


def kernel_source(dynamics: Dynamics) -> str:
    """Numba source of the reach kernel of a model: the driver plus the generated part."""
    lay = Layout(dynamics)
    gen = [
        "# ---------------------------------------------- generated from the model",
        f"N = {dynamics.n}",
        f"P = {dynamics.p}",
        f"NZ = {len(lay.zent)}",
        f"ND = {len(lay.dent)}",
        _array("DENT_I", [i for i, _ in lay.dent], "int64"),
        _array("DENT_K", [k for _, k in lay.dent], "int64"),
        _array("JAC_ROWS", lay.jac_rows, "bool_"),
        _array("JAC_IDX", [j for j, r in enumerate(lay.jac_rows) if r], "int64"),
        _array("F_ROWS", lay.f_rows, "bool_"),
        "",
        _interval_function("f_interval", dynamics, dynamics.exprs, ("FLO", "FHI")),
        _interval_function("j_interval", dynamics, lay.entries, ("JA", "JB")),
        _field_function(dynamics, lay),
    ]
    return _DRIVER.read_text() + "\n\n" + "\n".join(gen)


def load_kernel(dynamics: Dynamics) -> ModuleType:
    """The loaded kernel module of a model (compiled by numba on first call, cached on disk)."""
    return load_module(kernel_source(dynamics), "reach")
