"""Compiled point kernels against the numpy reference, threads and the disk cache."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from hierlt.dynamics import Dynamics
from hierlt.dynamics.codegen import PARALLEL_MIN_ROWS, cache_dir, load_module, point_kernels, point_source
from hierlt.dynamics.reference import rk4_flow as reference_flow
from hierlt.dynamics.reference import rk4_step as reference_rk4
from hierlt.errors import InputError
from hierlt.problem import load_problem

ROOT = Path(__file__).resolve().parents[2]
RTOL = 1e-12


def _problem_model(path: Path) -> tuple:
    p = load_problem(path)
    dyn = Dynamics.from_expressions(p.state_names, p.input_names, p.disturbance_names, dict(p.dynamics))
    u_lo = [min(v) for _, v in p.inputs]
    u_hi = [max(v) for _, v in p.inputs]
    d_lo = [lo for _, lo, _ in p.disturbance]
    d_hi = [hi for _, _, hi in p.disturbance]
    return dyn, (p.state_lower, p.state_upper), (u_lo, u_hi), (d_lo, d_hi), p.tau


def _model(states, inputs, dists, exprs, z, u, d, tau):
    return Dynamics.from_expressions(states, inputs, dists, exprs), z, u, d, tau


# The systems of tests/property/test_reach_soundness.py and tests/unit/test_reach.py, with ranges.
A_LIN = np.array([[-0.3, 1.0, 0.2], [-1.0, -0.3, 0.5], [0.4, -0.6, -0.5]])
B_LIN = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, -0.5]])
LINEAR = {
    f"x{i + 1}": " + ".join(
        [f"({A_LIN[i, j]})*x{j + 1}" for j in range(3)]
        + [f"({B_LIN[i, 0]})*p", f"({B_LIN[i, 1]})*q", f"({0.3 * (i + 1)})*u"]
    )
    for i in range(3)
}
TEST_SYSTEMS = {
    "pendulum": (["th", "om"], ["u"], ["d"], {"th": "om", "om": "-sin(th) - 0.2*om + u + 0.5*d + 0.3*d**2"},
                 (-4, 4), (-1, 1), (-1, 1), 1.0),
    "linear": (["x1", "x2", "x3"], ["u"], ["p", "q"], LINEAR, (-5, 5), (-1, 1), (-0.2, 0.1), 1.5),
    "gain": (["x", "y"], ["u1", "u2"], ["d1", "d2"],
             {"x": "(1 + 0.5*sin(y))*u1 + d1", "y": "u2 + 0.3*cos(x) - 0.1*y + d2"},
             (-10, 10), (-1, 1), (-0.1, 0.1), 2.0),
    "cooperative": (["a", "b"], ["u"], ["p", "q"],
                    {"a": "-a + 0.5*tanh(b) + u + p", "b": "0.4*a + 0.2*a**3 - 0.8*b + q + 0.2*q**3"},
                    (-2, 2), (-1, 1), (-0.2, 0.3), 1.5),
    "cubic": (["x"], [], ["d"], {"x": "x - x**3 + d"}, (-1.5, 1.5), (0, 0), (-0.1, 0.1), 1.0),
    "stiff": (["x"], [], ["d"], {"x": "-20*x + d"}, (-1, 1), (0, 0), (-0.1, 0.1), 0.2),
    "log_sqrt": (["x", "y"], [], ["d"], {"x": "log(x) + sqrt(y) - x", "y": "-y + 2 + d"},
                 (1, 3), (0, 0), (-0.1, 0.1), 0.5),
    "autonomous": (["x", "y"], [], [], {"x": "-x", "y": "-2*y + x"}, (-2, 2), (0, 0), (0, 0), 1.0),
    "functions": (["a", "b", "c"], ["u"], ["d"],
                  {"a": "exp(-a**2) + atan(b) - tanh(c) + u*sinh(0.1*a)",
                   "b": "asin(0.5*tanh(a)) + acos(0.3*tanh(b)) - cosh(0.2*c) + asinh(b) / (1 + b**2)",
                   "c": "acosh(2 + c**2) - atanh(0.5*tanh(c)) + tan(0.3*tanh(a)) + pi*d - E*c + c**(-2)"
                        " + (a**2 + 1)**1.5 + (b**2 + 1)**(-1/3)"},
                  (0.5, 1.5), (-1, 1), (-0.1, 0.1), 0.5),
    "constants": (["x", "y"], ["u"], ["d"], {"x": "1.5", "y": "2*E + u - 0*d"},
                  (-1, 1), (-1, 1), (-1, 1), 1.0),
}


def _models() -> dict[str, tuple]:
    out = {}
    for path in sorted((ROOT / "problems").glob("*.yaml")):
        dyn, zb, ub, db, tau = _problem_model(path)
        out[f"problem:{path.stem}"] = (dyn, zb, ub, db, tau)
    for name, (states, inputs, dists, exprs, zb, ub, db, tau) in TEST_SYSTEMS.items():
        dyn = Dynamics.from_expressions(states, inputs, dists, exprs)
        out[name] = (dyn, zb, ub, db, tau)
    return out


MODELS = _models()


def _points(model, N: int, seed: int = 0):
    dyn, (z_lo, z_hi), (u_lo, u_hi), (d_lo, d_hi), _ = model
    rng = np.random.default_rng(seed)
    z = rng.uniform(np.broadcast_to(z_lo, dyn.n), np.broadcast_to(z_hi, dyn.n), size=(N, dyn.n))
    u = rng.uniform(np.broadcast_to(u_lo, dyn.p), np.broadcast_to(u_hi, dyn.p), size=(N, dyn.p))
    d = rng.uniform(np.broadcast_to(d_lo, dyn.q), np.broadcast_to(d_hi, dyn.q), size=(N, dyn.q))
    return z, u, d


@pytest.mark.parametrize("name", sorted(MODELS))
def test_flow_matches_the_numpy_reference(name):
    model = MODELS[name]
    dyn, tau = model[0], model[4]
    z, u, d = _points(model, 200)
    for steps in (1, 8):
        got = dyn.flow(z, u, d, tau, steps=steps)
        want = reference_flow(dyn, z, u, d, tau, steps)
        assert got.shape == want.shape == (200, dyn.n)
        assert np.isfinite(want).all()
        np.testing.assert_allclose(got, want, rtol=RTOL, atol=RTOL * np.abs(want).max())
    h = np.random.default_rng(1).uniform(0.0, tau / 4, 200)
    for hh in (tau / 8, h, h[:, None]):
        want = reference_rk4(dyn, z, u, d, np.reshape(hh, (-1, 1)))  # the simulator passes (N, 1)
        np.testing.assert_allclose(dyn.rk4_step(z, u, d, hh), want, rtol=RTOL, atol=RTOL * np.abs(z).max())


def test_flow_is_bit_identical_for_any_thread_count():
    import numba

    model = MODELS["problem:office"]
    dyn, tau = model[0], model[4]
    z, u, d = _points(model, PARALLEL_MIN_ROWS + 1001)
    h = np.random.default_rng(2).uniform(0.0, 1.0, len(z))
    before = numba.get_num_threads()
    try:
        runs = []
        for threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(threads)
            runs.append((dyn.flow(z, u, d, tau), dyn.rk4_step(z, u, d, h)))
    finally:
        numba.set_num_threads(before)
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)
    # the single-threaded variant (small batches) gives the same bits row by row
    np.testing.assert_array_equal(dyn.flow(z[:100], u[:100], d[:100], tau), runs[0][0][:100])
    np.testing.assert_allclose(runs[0][0], reference_flow(dyn, z, u, d, tau), rtol=RTOL, atol=RTOL * 33)


def test_edge_batches_and_bad_shapes():
    dyn = MODELS["problem:office"][0]
    assert dyn.flow(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 3)), 4.0).shape == (0, 3)
    z = np.asfortranarray(np.ones((5, 3)))  # any layout is accepted
    u, d = np.ones((5, 2)), np.broadcast_to(np.zeros(3), (5, 3))
    np.testing.assert_array_equal(dyn.flow(z, u, d, 4.0), dyn.flow(np.ones((5, 3)), np.ones((5, 2)),
                                                                np.zeros((5, 3)), 4.0))
    np.testing.assert_allclose(dyn.flow(z, u, d, 4.0), reference_flow(dyn, z, u, d, 4.0), rtol=RTOL)
    for bad in ((np.ones((5, 2)), u, d), (z, np.ones((4, 2)), d), (z, u, np.ones(3))):
        with pytest.raises(InputError, match="shape|batch"):
            dyn.flow(*bad, 4.0)
        with pytest.raises(InputError, match="shape|batch"):
            dyn.f(*bad)
    for steps in (0, -1, 2.5, True):
        with pytest.raises(InputError, match="steps"):
            dyn.flow(z, u, d, 4.0, steps=steps)
    with pytest.raises(InputError, match="one value per row"):
        dyn.rk4_step(z, u, d, np.ones(4))
    assert issubclass(InputError, ValueError)  # callers that caught ValueError still do


def test_flow_does_not_wrap_periodic_states():
    dyn = MODELS["problem:office"][0]
    z, u, d = np.array([[1.0, 1.0, 3.0]]), np.array([[0.0, 0.3]]), np.zeros((1, 3))
    assert dyn.flow(z, u, d, 4.0)[0, 2] == pytest.approx(4.2, rel=1e-12)  # beyond pi


def test_domain_errors_give_nan_like_numpy():
    dyn = Dynamics.from_expressions(["x"], [], [], {"x": "log(x) + 1/x"})
    z = np.array([[-1.0], [0.0], [2.0]])
    with np.errstate(all="ignore"):
        want = reference_flow(dyn, z, np.zeros((3, 0)), np.zeros((3, 0)), 0.1, 1)
    got = dyn.flow(z, np.zeros((3, 0)), np.zeros((3, 0)), 0.1, steps=1)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got[2], want[2], rtol=RTOL)


def test_source_is_keyed_by_the_expressions_and_renames_variables():
    office, campus, toy = (MODELS[f"problem:{k}"][0] for k in ("office", "campus", "toy2d"))
    assert point_source(office) == point_source(campus)  # same model: same file
    assert point_source(office) != point_source(toy)
    assert point_kernels(office).module is point_kernels(campus).module
    # variable names that collide with the names of the generated code
    dyn = Dynamics.from_expressions(["math", "np"], ["h"], ["out"], {"math": "-np + h", "np": "math + out"})
    src = point_source(dyn)
    assert "math.sin" not in src and "w0" in src
    z, u, d = _points((dyn, (-1, 1), (-1, 1), (-1, 1), 1.0), 50)
    np.testing.assert_allclose(dyn.flow(z, u, d, 1.0), reference_flow(dyn, z, u, d, 1.0), rtol=RTOL)


def test_generator_handles_functions_the_parser_rejects_today():
    """Abs, Min/Max and Piecewise print as numba-compatible Python; unknown functions are refused."""
    x, u = sp.Symbol("x", real=True), sp.Symbol("u", real=True)
    exprs = (sp.Abs(x) - sp.Max(x, 0.5 * u) + sp.Min(x, 1) + sp.Piecewise((x**2, x > 0), (-x, True)),)
    dyn = Dynamics(("x",), ("u",), (), exprs, (sp.lambdify([x, u], exprs[0], modules="numpy"),))
    z, uu, d = np.linspace(-2, 2, 41)[:, None], np.full((41, 1), 0.7), np.zeros((41, 0))
    np.testing.assert_allclose(dyn.flow(z, uu, d, 0.3), reference_flow(dyn, z, uu, d, 0.3), rtol=RTOL)
    bad = Dynamics(("x",), (), (), (sp.besselj(0, x),), (sp.lambdify([x], sp.besselj(0, x)),))
    with pytest.raises(InputError, match="cannot compile"):
        point_source(bad)


def test_large_batches_run_on_numbas_thread_count(monkeypatch):
    """A batch of PARALLEL_MIN_ROWS rows or more (of PARALLEL_STEPS RK4 steps; of one step,
    eight times as many) is split over numba.get_num_threads() threads, the caller's and
    the others of a pool (one in a pool worker: none started), a smaller one runs on the
    caller's."""
    import numba

    import hierlt.dynamics.codegen as codegen

    model = MODELS["problem:office"]
    dyn, tau = model[0], model[4]
    z, u, d = _points(model, PARALLEL_MIN_ROWS)
    asked: list[int] = []
    real = codegen._threads
    monkeypatch.setattr(codegen, "_threads", lambda count: asked.append(count) or real(count))
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = dyn.flow(z, u, d, tau)
        assert asked == []
        if numba.config.NUMBA_NUM_THREADS >= 2:
            numba.set_num_threads(2)
            np.testing.assert_array_equal(dyn.flow(z, u, d, tau), one)
            dyn.flow(z[:-1], u[:-1], d[:-1], tau)                  # below the threshold
            assert asked == [1]  # one pool thread: the caller runs the first block
            # one RK4 step a row: eight times the rows for the same work
            dyn.flow(z, u, d, tau, 1)
            dyn.rk4_step(z, u, d, tau / 8)
            assert asked == [1]
            big = [np.tile(a, (8, 1)) for a in (z, u, d)]
            np.testing.assert_array_equal(dyn.rk4_step(*big, tau / 8), np.tile(
                dyn.rk4_step(z, u, d, tau / 8), (8, 1)))
            assert asked == [1, 1]
    finally:
        numba.set_num_threads(before)


_CHILD = textwrap.dedent("""
    import json, shutil, sys, time
    import numpy as np
    from hierlt.dynamics import Dynamics
    exprs = json.loads(sys.argv[1])
    dyn = Dynamics.from_expressions(["x", "y"], ["u"], ["d"], exprs)
    t0 = time.perf_counter()
    out = dyn.flow(np.ones((3, 2)), np.ones((3, 1)), np.zeros((3, 1)), 1.0)
    seconds = time.perf_counter() - t0
    stats = dyn.kernels.module.rk4.stats
    print(json.dumps({"hits": sum(stats.cache_hits.values()), "misses": sum(stats.cache_misses.values()),
                      "seconds": seconds, "out": out.tolist(),
                      "compilers": [shutil.which(c) for c in ("cc", "gcc", "clang")]}))
""")


def _child(cache: Path, exprs: dict, **extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env |= {"HIERLTL_CACHE_DIR": str(cache), **extra}
    res = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(exprs)], env=env, capture_output=True,
                         text=True, timeout=240, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_disk_cache_across_processes(tmp_path):
    cache = tmp_path / "cache"
    one, two = {"x": "-x + u*sin(y)", "y": "x + d"}, {"x": "-x + u*cos(y)", "y": "x + d"}
    first = _child(cache, one)
    assert first["misses"] == 1 and first["hits"] == 0  # cold: compiled
    again = _child(cache, one)
    assert again["misses"] == 0 and again["hits"] == 1  # warm: machine code from the cache
    assert again["out"] == first["out"]
    assert len(list((cache / "kernels").glob("*.py"))) == 1
    _child(cache, two)
    assert len(list((cache / "kernels").glob("*.py"))) == 2  # another model, another file


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_machine_without_a_c_compiler_compiles_the_kernels(tmp_path):
    """numba brings LLVM in its wheel: with no cc, gcc or clang on PATH (and CC naming a
    missing file), a new model compiles, caches and gives the numpy reference's flow."""
    empty = tmp_path / "bin"
    empty.mkdir()
    exprs = {"x": "-x + u*sin(y)", "y": "x*y + d"}
    got = _child(tmp_path / "cache", exprs, PATH=str(empty), CC=str(empty / "cc"),
                 CXX=str(empty / "c++"))
    assert got["compilers"] == [None, None, None]
    assert got["misses"] == 1                                  # compiled here, not loaded
    assert len(list((tmp_path / "cache" / "kernels").glob("*.py"))) == 1
    dyn = Dynamics.from_expressions(["x", "y"], ["u"], ["d"], exprs)
    want = reference_flow(dyn, np.ones((3, 2)), np.ones((3, 1)), np.zeros((3, 1)), 1.0, 8)
    np.testing.assert_allclose(np.array(got["out"]), want, rtol=RTOL)


def test_unwritable_cache_dir_falls_back_to_a_temporary_folder(tmp_path, monkeypatch):
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")  # root ignores permission bits: a file blocks the folder instead
    if os.geteuid() != 0:
        blocked = tmp_path / "ro"
        blocked.mkdir()
        blocked.chmod(0o555)
    monkeypatch.setenv("HIERLTL_CACHE_DIR", str(blocked))
    folder = cache_dir()
    assert blocked not in folder.parents and os.access(folder, os.W_OK)
    module = load_module(f"VALUE = {os.getpid()}  # {tmp_path}\n", "test")
    where = Path(module.__file__)
    assert module.VALUE == os.getpid() and where.is_file() and blocked not in where.parents
    assert where.parent.name.startswith("hierltl-kernels-")


@pytest.mark.timeout(120)
def test_concurrent_calls_from_python_threads():
    from concurrent.futures import ThreadPoolExecutor

    model = MODELS["problem:office"]
    dyn, tau = model[0], model[4]
    z, u, d = _points(model, PARALLEL_MIN_ROWS + 10)
    want = dyn.flow(z, u, d, tau)
    sizes = [len(z) - k for k in range(8)]
    with ThreadPoolExecutor(4) as pool:
        outs = list(pool.map(lambda m: dyn.flow(z[:m], u[:m], d[:m], tau), sizes))
    for m, out in zip(sizes, outs):
        np.testing.assert_array_equal(out, want[:m])


def test_rows_with_huge_or_nan_trig_arguments_are_computed_with_libm():
    """Beyond TRIG_MAX the kernels' reduction is not exact: those rows (and NaN ones) get
    the libm kernel's bits; the other rows of the batch keep their own."""
    dyn = MODELS["problem:office"][0]
    module = dyn.kernels.module
    z, u, d = _points(MODELS["problem:office"], 300)
    z[::7, 2] = 1e7 * np.linspace(-1, 1, len(z[::7]))
    z[5, 2] = np.nan
    huge = np.abs(z[:, 2]) > 2.0**19
    huge[5] = True
    got = dyn.flow(z, u, d, 4.0)
    libm = np.empty_like(z)
    module.rk4_libm(z, u, d, np.array([0.5]), 0, 8, libm, np.empty(len(z), dtype=bool), 0, len(z))
    np.testing.assert_array_equal(got[huge], libm[huge])
    np.testing.assert_array_equal(got[~huge], dyn.flow(z[~huge], u[~huge], d[~huge], 4.0))
    fast = np.empty_like(z)
    ok = np.empty(len(z), dtype=bool)
    assert module.rk4(z, u, d, np.array([0.5]), 0, 8, fast, ok, 0, len(z)) == huge.sum()
    np.testing.assert_array_equal(~ok, huge)
    assert not np.array_equal(fast[huge & np.isfinite(z[:, 2])], libm[huge & np.isfinite(z[:, 2])])
    h = np.linspace(0.1, 0.4, len(z))  # per-row step sizes take the same way
    step = dyn.rk4_step(z, u, d, h)
    np.testing.assert_allclose(step[huge & np.isfinite(z[:, 2])],
                               reference_rk4(dyn, z, u, d, h[:, None])[huge & np.isfinite(z[:, 2])],
                               rtol=RTOL)


def test_in_blocks_runs_the_first_block_itself_and_no_block_outlives_the_call():
    import threading
    import time

    import numba

    from hierlt.dynamics.codegen import in_blocks

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread here")
    before = numba.get_num_threads()
    numba.set_num_threads(2)
    try:
        where: dict[int, threading.Thread] = {}

        def rows(a: int, b: int) -> tuple[int, int]:
            where[a] = threading.current_thread()
            return a, b

        assert in_blocks(rows, 10, threads_from=2) == [(0, 5), (5, 10)]
        assert where[0] is threading.current_thread() is not where[5]
        ended: list[int] = []

        def first_fails(a: int, b: int) -> None:
            if a == 0:
                raise ValueError("first")
            time.sleep(0.2)
            ended.append(b)

        with pytest.raises(ValueError, match="first"):
            in_blocks(first_fails, 10, threads_from=2)
        assert ended == [10]  # the other block had ended before the error was raised

        def second_fails(a: int, b: int) -> int:
            if a:
                raise KeyError("second")
            return 1

        with pytest.raises(KeyError, match="second"):
            in_blocks(second_fails, 10, threads_from=2)
    finally:
        numba.set_num_threads(before)
