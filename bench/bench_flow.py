"""Benchmark of the point flow (the prefilter of the refinement) on the office unicycle.

8 RK4 steps over tau = 4 s for random office points, inputs and disturbances.
Prints:

1. throughput, points per second per core (CPU time of one thread, best of
   the repeats, pinned to core 0 like ``taskset -c 0``), of the numpy
   reference (the former body of ``hierlt.reach.flow``), of the compiled
   kernel with libm's sine and cosine (``rk4_libm``: the kernel before
   17 December, one row at a time) and of ``Dynamics.flow`` (its own sine and
   cosine, several rows per SIMD instruction), for N = 1e5 and 1e6;
2. the wall time of the compiled kernel with every numba thread at the largest N;
3. the first-call time in a fresh process, with a cold kernel cache (code
   generation and compilation) and with a warm one (load from the cache),
   besides the import of numba.

Run: ``python bench/bench_flow.py [--repeats 3] [--sizes 100000 1000000]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from hierlt.dynamics import Dynamics
from hierlt.dynamics.reference import rk4_flow as reference_flow

__all__ = ["main", "reference_flow", "unicycle"]

TAU, STEPS = 4.0, 8
Z_LO, Z_HI = np.array([0.0, 0.0, -np.pi]), np.array([33.0, 20.0, np.pi])
D_LO, D_HI = np.array([-0.05, -0.05, -0.03]), np.array([0.05, 0.05, 0.03])
INPUTS = np.array([(v, w) for v in (-0.5, -0.25, 0, 0.25, 0.5) for w in (-0.3, -0.15, 0, 0.15, 0.3)])
OFFICE = {"x": "v*cos(theta) + d1", "y": "v*sin(theta) + d2", "theta": "omega + d3"}


def unicycle() -> Dynamics:
    return Dynamics.from_expressions(["x", "y", "theta"], ["v", "omega"], ["d1", "d2", "d3"], OFFICE)


def points(N: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    u = INPUTS[rng.integers(0, len(INPUTS), N)]
    return rng.uniform(Z_LO, Z_HI, (N, 3)), u, rng.uniform(D_LO, D_HI, (N, 3))


def _best(run, repeats: int) -> tuple[float, float]:
    """Best CPU and wall time of ``run()`` over ``repeats``."""
    cpu, wall = [], []
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        run()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return min(cpu), min(wall)


_CHILD = """
import time
def now():
    return time.process_time(), time.perf_counter()
t0 = now()
import numba  # noqa: F401
t1 = now()
import json, sys
sys.path.insert(0, sys.argv[1])
from bench_flow import points, unicycle
dyn = unicycle()
z, u, d = points(10)
t2 = now()
dyn.flow(z, u, d, 4.0)
t3 = now()
z, u, d = points(10000)
dyn.flow(z, u, d, 4.0)
t4 = now()
dt = lambda a, b: (b[0] - a[0], b[1] - a[1])
print(json.dumps({"numba": dt(t0, t1), "serial": dt(t2, t3), "parallel": dt(t3, t4)}))
"""


def first_calls() -> list[tuple[str, dict]]:
    """First-call times in fresh processes: cold kernel cache, then warm."""
    out = []
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "HIERLTL_CACHE_DIR": cache}
        for label in ("cold", "warm"):
            res = subprocess.run([sys.executable, "-c", _CHILD, os.path.dirname(os.path.abspath(__file__))],
                                 env=env, capture_output=True, text=True, check=True, timeout=600)
            out.append((label, json.loads(res.stdout.strip().splitlines()[-1])))
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    args = ap.parse_args(argv)
    import numba

    threads = numba.get_num_threads()
    dyn = unicycle()
    dyn.flow(*points(10), TAU)  # compile (or load) outside the timings
    dyn.flow(*points(10_000), TAU)
    if hasattr(os, "sched_setaffinity"):
        all_cpus = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {min(all_cpus)})  # as taskset -c 0
    numba.set_num_threads(1)
    print(f"point flow, office unicycle, {STEPS} RK4 steps over tau = {TAU} s; one core, CPU time")
    print(f"{'N':>9} {'numpy':>7} {'libm kernel':>12} {'Dynamics.flow':>14} {'flow/numpy':>11}"
          f" {'flow/libm':>10} {'max |diff|':>11}   (M points/s)")
    for N in args.sizes:
        z, u, d = points(N)
        want = reference_flow(dyn, z, u, d, TAU, STEPS)
        diff = float(np.abs(dyn.flow(z, u, d, TAU, STEPS) - want).max())
        ref, _ = _best(lambda z=z, u=u, d=d: reference_flow(dyn, z, u, d, TAU, STEPS), args.repeats)
        out, ok, hs = np.empty_like(z), np.empty(N, dtype=bool), np.array([TAU / STEPS])
        libm, _ = _best(lambda z=z, u=u, d=d, out=out, ok=ok, hs=hs: dyn.kernels.module.rk4_libm(
            z, u, d, hs, 0, STEPS, out, ok, 0, len(z)), args.repeats)
        com, _ = _best(lambda z=z, u=u, d=d: dyn.flow(z, u, d, TAU, STEPS), args.repeats)
        print(f"{N:>9} {N / ref / 1e6:>7.3f} {N / libm / 1e6:>12.3f} {N / com / 1e6:>14.3f}"
              f" {ref / com:>10.1f}x {libm / com:>9.2f}x {diff:>11.1e}")
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, all_cpus)
    numba.set_num_threads(threads)
    N = max(args.sizes)
    z, u, d = points(N)
    _, wall = _best(lambda: dyn.flow(z, u, d, TAU, STEPS), args.repeats)
    print(f"all {threads} numba threads, N = {N}: {wall:.3f} s wall, {N / wall / 1e6:.2f} M points/s")
    print("first call in a fresh process, CPU s (wall s): import numba | 10 points (one thread)"
          " | 1e4 points (row blocks on threads)")
    for label, t in first_calls():
        cols = " | ".join(f"{t[k][0]:.2f} ({t[k][1]:.2f})" for k in ("numba", "serial", "parallel"))
        print(f"  {label} kernel cache: {cols}")


if __name__ == "__main__":
    main()
