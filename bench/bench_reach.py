"""Benchmark of the reachability engine on the office unicycle.

Prints three tables:

1. throughput (box-input pairs per second, median of repeats) for N = 1e3,
   1e4, 1e5 random boxes of the refinement sizes cell/2^k x (pi/2)/2^k,
   k = 0..6, with the 25 inputs of the office problem, and its ratio to the
   paper's closed-form bounds in numpy on the same boxes (CPU time);
2. peak memory at the largest N (tracemalloc: numpy buffers included);
3. tightness and cost of sub-stepping: mean width ratio against the paper's
   analytic method (Section VI-A, closed form) for k = 1, 2, 4, 8 sub-steps and
   the global Jacobian bounds, and the cost relative to k = 1;
4. the integration pad against the true integration error of the duplicated
   system (scipy's DOP853 on the same ODE), for the engine's weighted-norm pad
   and for the coordinate-wise step-doubling difference it replaced;
5. the compiled engine against the numpy reference on one thread, per box and
   per call, by batch size; whether their answers are bit-identical; and the
   kernel's first-call compile time and its load time in a new process.

Run: ``python bench/bench_reach.py [--repeats 5] [--sizes 1000 10000 100000]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc

import numpy as np
from scipy.integrate import solve_ivp

from hierlt.dynamics import Dynamics
from hierlt.reach import ReachConfig, ReachSystem
from hierlt.reach.integrator import error_bound, integrate

__all__ = ["office_boxes", "paper_reach", "main"]

TAU = 4.0
D_LO, D_HI = np.array([-0.05, -0.05, -0.03]), np.array([0.05, 0.05, 0.03])
Z_LO, Z_HI = np.array([0.0, 0.0, -np.pi]), np.array([33.0, 20.0, np.pi])
INPUTS = np.array([(v, w) for v in (-0.5, -0.25, 0, 0.25, 0.5) for w in (-0.3, -0.15, 0, 0.15, 0.3)])


def unicycle() -> Dynamics:
    return Dynamics.from_expressions(
        ["x", "y", "theta"], ["v", "omega"], ["d1", "d2", "d3"],
        {"x": "v*cos(theta) + d1", "y": "v*sin(theta) + d2", "theta": "omega + d3"},
    )


def office_boxes(N: int, seed: int = 0):
    """``N`` random boxes of sizes cell/2^k x (pi/2)/2^k (k = 0..6) with random office inputs."""
    rng = np.random.default_rng(seed)
    k = rng.integers(0, 7, N)
    w = np.stack([1.65 / 2.0**k, (20 / 12) / 2.0**k, (np.pi / 2) / 2.0**k], axis=1)
    lo = rng.uniform(Z_LO, Z_HI - w)
    return lo, lo + w, INPUTS[rng.integers(0, len(INPUTS), N)]


def paper_reach(lo, hi, u, global_bounds=False):
    """The paper's method for the unicycle in closed form: equations (simu orientation),
    (simu bounds), (max sin), (simu decomposition) and Theorem 1 with substeps = 1."""
    v, om = u[:, 0], u[:, 1]
    th_lo = lo[:, 2] + np.minimum(0.0, TAU * (om + D_LO[2]))
    th_hi = hi[:, 2] + np.maximum(0.0, TAU * (om + D_HI[2]))

    def hits(points):
        return np.any([(th_lo <= p) & (p <= th_hi) for p in points], axis=0)

    pi = np.pi
    cmin = np.where(hits([-pi, pi]), -1.0, np.minimum(np.cos(th_lo), np.cos(th_hi)))
    cmax = np.where(hits([-2 * pi, 0, 2 * pi]), 1.0, np.maximum(np.cos(th_lo), np.cos(th_hi)))
    smin = np.where(hits([-5 * pi / 2, -pi / 2, 3 * pi / 2]), -1.0, np.minimum(np.sin(th_lo), np.sin(th_hi)))
    smax = np.where(hits([-3 * pi / 2, pi / 2, 5 * pi / 2]), 1.0, np.maximum(np.sin(th_lo), np.sin(th_hi)))
    if global_bounds:
        bounds = [(-np.abs(v), np.abs(v))] * 2
    else:
        bounds = [(np.minimum(-v * smax, -v * smin), np.maximum(-v * smax, -v * smin)),
                  (np.minimum(v * cmin, v * cmax), np.maximum(v * cmin, v * cmax))]
    c_lo, c_hi = om + D_LO[2], om + D_HI[2]

    def integral(fn, th0, c):
        return TAU * fn(th0 + c * TAU / 2) * np.sinc(c * TAU / (2 * np.pi))

    spread = (hi[:, 2] - lo[:, 2]) * TAU + (D_HI[2] - D_LO[2]) * TAU**2 / 2
    out_lo, out_hi = np.empty_like(lo), np.empty_like(hi)
    for i, (fn, (a, b)) in enumerate(zip((np.cos, np.sin), bounds, strict=True)):
        own = (a >= 0) | ((b >= 0) & (np.abs(a) <= np.abs(b)))
        alpha = np.where(own, np.where(a < 0, -a, 0.0), np.where(b > 0, b, 0.0))
        ilo = np.where(own, integral(fn, lo[:, 2], c_lo), integral(fn, hi[:, 2], c_hi))
        ihi = np.where(own, integral(fn, hi[:, 2], c_hi), integral(fn, lo[:, 2], c_lo))
        out_lo[:, i] = lo[:, i] + v * ilo + D_LO[i] * TAU - alpha * spread
        out_hi[:, i] = hi[:, i] + v * ihi + D_HI[i] * TAU + alpha * spread
    out_lo[:, 2], out_hi[:, 2] = lo[:, 2] + c_lo * TAU, hi[:, 2] + c_hi * TAU
    return out_lo, out_hi


def timed(reach, lo, hi, u, repeats: int) -> tuple[float, float]:
    """Median wall-clock and CPU seconds of ``reach(lo, hi, u)`` (``ReachSystem.reach`` or
    :func:`paper_reach`; CPU time is robust to other load)."""
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        reach(lo, hi, u)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return float(np.median(wall)), float(np.median(cpu))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    ap.add_argument("--tight-n", type=int, default=20000, help="boxes for the tightness table")
    ap.add_argument("--pad-n", type=int, default=4000, help="boxes for the integration-pad table")
    args = ap.parse_args(argv)
    dyn = unicycle()
    default = ReachConfig(tau=TAU)

    def make(**kw) -> ReachSystem:
        return ReachSystem(dyn, D_LO, D_HI, Z_LO, Z_HI, ReachConfig(tau=TAU, **kw))

    print(f"# reach benchmark: office unicycle, tau = {TAU}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f}")
    print(f"default config: substeps={default.substeps}, steps={default.steps}, "
          f"rtol={default.rtol:g}, atol={default.atol:g}, chunk={default.chunk}\n")

    print("## Throughput (median of", args.repeats, "runs)\n")
    print("| N | substeps | wall s | pairs/s (wall) | pairs/s (CPU) |")
    print("|---:|---:|---:|---:|---:|")
    for k in sorted({1, 2, default.substeps}):
        rs = make(substeps=k)
        rs.reach(*office_boxes(1000, 99))  # warm up
        for N in args.sizes:
            lo, hi, u = office_boxes(N, 1)
            t, c = timed(rs.reach, lo, hi, u, args.repeats)
            print(f"| {N} | {k} | {t:.3f} | {N / t:,.0f} | {N / c:,.0f} |")

    # the target of issue 12: the general engine against the closed form, same boxes, same run
    N = max(args.sizes)
    lo, hi, u = office_boxes(N, 1)
    rs = make()
    _, engine = timed(rs.reach, lo, hi, u, args.repeats)
    _, form = timed(paper_reach, lo, hi, u, args.repeats)
    print(f"\nthe paper's closed form (numpy) at N = {N}: {N / form:,.0f} pairs/s (CPU); "
          f"the general engine reaches {form / engine:.2f} times its throughput\n")

    lo, hi, u = office_boxes(N, 2)
    tracemalloc.start()
    rs.reach(lo, hi, u)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\n## Memory at N = {N}\n\npeak traced allocations {peak / 2**20:.1f} MiB, "
          f"process max RSS {rss:.0f} MiB\n")

    print(f"## Tightness and cost of sub-stepping (N = {args.tight_n})\n")
    print("width ratio = mean over boxes of width / width of the paper's analytic method "
          "(substeps = 1, local bounds); theta is exact up to the integration pad\n")
    lo, hi, u = office_boxes(args.tight_n, 3)
    plo, phi = paper_reach(lo, hi, u)
    pw = phi - plo
    rows = [("paper, global bounds", None, True), *[(f"k = {k}", k, False) for k in (1, 2, 4, 8)],
            ("k = 1, global bounds", 1, True)]
    base = None
    print("| method | ratio x | ratio y | ratio theta | CPU cost vs k = 1 |")
    print("|---|---:|---:|---:|---:|")
    for name, k, glob in rows:
        if k is None:
            glo, ghi = paper_reach(lo, hi, u, global_bounds=True)
            r = ((ghi - glo) / pw).mean(axis=0)
            print(f"| {name} | {r[0]:.4f} | {r[1]:.4f} | {r[2]:.4f} | - |")
            continue
        rs = make(substeps=k, global_bounds=glob)
        _, t = timed(rs.reach, lo, hi, u, args.repeats)
        rlo, rhi = rs.reach(lo, hi, u)
        r = ((rhi - rlo) / pw).mean(axis=0)
        base = t if base is None else base
        print(f"| {name} | {r[0]:.4f} | {r[1]:.4f} | {r[2]:.4f} | {t / base:.2f} |")

    pad_table(make(compiled=False), args.pad_n)
    kernel_table(make, args.repeats)


def kernel_table(make, repeats: int) -> None:
    """Table 5: the compiled engine and the numpy reference, one thread, same boxes."""
    import numba

    compiled, reference = make(), make(compiled=False)
    print("\n## The compiled engine against the numpy reference (one thread, CPU time)\n")
    print("| boxes per call | reference us/box | compiled us/box | ratio | bit-identical |")
    print("|---:|---:|---:|---:|---|")
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        for N in (16, 64, 256, 1024, 8192):
            lo, hi, u = office_boxes(N, 5)
            calls = max(1, 8192 // N)
            cpu = []
            for rs in (reference, compiled):
                def many(lo, hi, u, rs=rs, calls=calls):
                    return [rs.reach_with_tube(lo, hi, u) for _ in range(calls)]
                cpu.append(timed(many, lo, hi, u, repeats)[1] / (calls * N) * 1e6)
            same = all(np.array_equal(a, b) for a, b in zip(
                reference.reach_with_tube(lo, hi, u), compiled.reach_with_tube(lo, hi, u)))
            print(f"| {N} | {cpu[0]:.2f} | {cpu[1]:.2f} | {cpu[0] / cpu[1]:.1f} | {same} |")
    finally:
        numba.set_num_threads(before)
    code = "from hierlt.reach.kernel import warm; print(warm())"
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "HIERLTL_CACHE_DIR": cache}
        first, again = (float(subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                             capture_output=True, text=True).stdout.split()[-1])
                        for _ in range(2))
    print(f"\nthe kernel (one for all models): compiled in {first:.0f} s on its first call on a "
          f"machine, then loaded from numba's cache in {again:.1f} s per process\n")


def pad_table(rs: ReachSystem, N: int) -> None:
    """Table 4: pads of every integration step of ``reach`` on N office boxes against the
    true error of the finer solution (DOP853, rtol 1e-12, on the same duplicated ODE)."""
    calls = []
    solve = rs._solve

    def recording(ctx, y0, parts):
        calls.append((ctx, y0.copy(), rs._length(parts)))
        return solve(ctx, y0, parts)

    rs._solve = recording  # type: ignore[method-assign]
    rs.reach(*office_boxes(N, 4))
    rs._solve = solve  # type: ignore[method-assign]
    ratios: dict[str, list] = {"weighted max norm + atol (the engine)": [],
                               "coordinate-wise delta + atol (before 17 December)": []}
    for ctx, y0, h in calls:
        y, delta, _, _, ok = integrate(rs._field, ctx, y0, h, rs.config, rs._jac_idx)
        shape = y0.shape

        def rhs(_t, flat, ctx=ctx, shape=shape):
            out = np.empty(shape)
            rs._field(flat.reshape(shape), ctx, out)
            return out.ravel()

        exact = solve_ivp(rhs, (0.0, h), y0.ravel(), method="DOP853", rtol=1e-12,
                          atol=1e-13).y[:, -1].reshape(shape)
        err = np.abs(y - exact)[:, ok]
        big = err > 1e-12  # below that the error is rounding, which atol covers
        for name, pad in zip(ratios, (error_bound(y, delta, rs.config), delta), strict=True):
            pad = pad[:, ok] + rs.config.atol  # as the engine pads (and a rounding term)
            ratios[name].append(pad[big] / err[big])
    print(f"\n## Integration pad over the true error ({N} boxes, coordinates with an error "
          "above 1e-12)\n")
    print("| pad | coordinates | below the error | smallest ratio | median ratio |")
    print("|---|---:|---:|---:|---:|")
    for name, parts in ratios.items():
        r = np.concatenate(parts)
        print(f"| {name} | {r.size:,} | {int((r < 1).sum())} | {r.min():.3g} | {np.median(r):.3g} |")


if __name__ == "__main__":
    main()
