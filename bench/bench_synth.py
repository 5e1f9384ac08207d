"""Benchmark of layer 3 (abstraction refinement and certificate): prints tables.

Sections (markdown tables; every figure also goes to ``bench/results/synth.json``):

a. the office (Section VI), all 5 routes with ``jobs=1`` and ``jobs=2``: per
   route iterations, symbols, valid symbols, reach pairs, seconds and the
   certificate, beside the paper's figures; the first call of the process on
   its own (it loads the kernels), then total wall times (median of
   ``--repeats`` after it), whether both give identical controllers, peak memory;
b. ``synthesis.intersample`` on the office: does it solve, at what cost;
c. the monolithic baseline the paper discusses: a uniform abstraction of the
   whole free state space at the finest symbol size the refinement reached,
   its size, its reach time extrapolated from a random sample, its memory;
d. the campus problem (problems/campus.yaml): plan, route, synthesize;
e. reach-pair throughput of the refinement, and the effect of the point
   prefilter (``Layer3.dynamics = None`` turns it off) on one office route.

Run: ``.venv/bin/python bench/bench_synth.py [--repeats 3] [--sample 200000]``.
The machine may be shared: times are medians, and ratios are the figures to
compare across machines.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

import hierlt
from hierlt.pipeline import plan, route
from hierlt.problem import Problem
from hierlt.synth import Layer3, RouteResult, SynthesisResult, make_reach, refine_route, synthesize_routes

ROOT = Path(__file__).resolve().parents[1]
OFFICE = ROOT / "problems" / "office.yaml"
CAMPUS = ROOT / "problems" / "campus.yaml"
RESULTS = ROOT / "bench" / "results" / "synth.json"

#: Section VI of the paper (a 1.7 GHz laptop, Matlab).
PAPER = {"iterations": (40, 76), "iterations_mean": 54, "minutes": (18, 58), "minutes_mean": 39,
         "total_hours": 3, "monolithic_hours": 43, "monolithic_pairs": 98e6,
         "monolithic_bytes": 4e9}


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------

def table(head: Sequence[str], rows: Sequence[Sequence[Any]], align: str | None = None) -> None:
    """Print a markdown table; ``align`` is one of l/r per column (default: first l, others r)."""
    align = align or "l" + "r" * (len(head) - 1)
    cells = [[str(c) for c in r] for r in rows]
    w = [max(len(str(h)), *(len(r[i]) for r in cells)) for i, h in enumerate(head)]

    def line(vals: Sequence[str]) -> str:
        return "| " + " | ".join(v.ljust(w[i]) if align[i] == "l" else v.rjust(w[i])
                                 for i, v in enumerate(vals)) + " |"

    print(line(list(map(str, head))))
    print("|" + "|".join(("-" * (w[i] + 1) + ":" if align[i] == "r" else ":" + "-" * (w[i] + 1))
                         for i in range(len(head))) + "|")
    for r in cells:
        print(line(r))
    print()


def maxrss_mib() -> dict[str, float]:
    """Peak resident set size so far of this process and of its reaped children (MiB)."""
    kib = 1024 if sys.platform != "darwin" else 1024 * 1024
    return {"self": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / kib / 1024,
            "children": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024 / kib / 1024}


def timed(fn: Callable[[], Any], repeats: int) -> tuple[Any, list[float], list[float]]:
    """Last result, wall times and CPU times (this process + children) of ``repeats`` calls."""
    wall, cpu, out = [], [], None
    for _ in range(repeats):
        c0 = os.times()
        t0 = time.perf_counter()
        out = fn()
        wall.append(time.perf_counter() - t0)
        c1 = os.times()
        cpu.append(sum(c1[:4]) - sum(c0[:4]))
    return out, wall, cpu


def same_controllers(a: Sequence[RouteResult] | SynthesisResult,
                     b: Sequence[RouteResult] | SynthesisResult) -> bool:
    ra = list(a.routes.values()) if isinstance(a, SynthesisResult) else list(a)
    rb = list(b.routes.values()) if isinstance(b, SynthesisResult) else list(b)
    if len(ra) != len(rb):
        return False
    for x, y in zip(ra, rb, strict=True):
        if not np.array_equal(x.route, y.route) or len(x.steps) != len(y.steps):
            return False
        for sx, sy in zip(x.steps, y.steps, strict=True):
            for key in ("lower", "upper", "valid", "control"):
                if not np.array_equal(getattr(sx, key), getattr(sy, key)):
                    return False
    return True


def route_row(name: str, r: RouteResult, cert_ok: bool) -> dict[str, Any]:
    return {"route": name, "steps": len(r.steps), "iterations": r.iterations, "symbols": r.symbols,
            "valid_symbols": r.valid_symbols, "reach_pairs": r.reach_pairs, "seconds": r.seconds,
            "status": r.status, "certificate": cert_ok, "alternative": r.alternative}


def fmt_s(x: float) -> str:
    return f"{x:.1f}" if x >= 10 else f"{x:.2f}"


def med(xs: Sequence[float]) -> float:
    return float(statistics.median(xs))


# ---------------------------------------------------------------------------
# a. the office, jobs 1 and 2
# ---------------------------------------------------------------------------

def office_section(office: Problem, routes: dict[str, np.ndarray], repeats: int,
                   out: dict[str, Any]) -> dict[str, Any]:
    print("## a. Office: all 5 routes, jobs = 1 and jobs = 2\n")
    # the first call of the process loads the kernels (compiles them where they are not cached)
    _, first, _ = timed(lambda: synthesize_routes(office, routes, jobs=1), 1)
    one, wall1, cpu1 = timed(lambda: synthesize_routes(office, routes, jobs=1), repeats)
    mem1 = maxrss_mib()
    two, wall2, cpu2 = timed(lambda: synthesize_routes(office, routes, jobs=2), repeats)
    mem2 = maxrss_mib()
    identical = same_controllers(one, two)
    rows = [route_row(n, r, one.certificates[n].ok if n in one.certificates else False)
            for n, r in one.routes.items()]
    rows_two = {n: route_row(n, r, two.certificates[n].ok if n in two.certificates else False)
                for n, r in two.routes.items()}
    table(["route", "steps", "iterations", "symbols", "valid", "reach pairs", "s (jobs 1)",
           "s (jobs 2)", "certificate"],
          [[r["route"], r["steps"], r["iterations"], f"{r['symbols']:,}", f"{r['valid_symbols']:,}",
            f"{r['reach_pairs']:,}", fmt_s(r["seconds"]), fmt_s(rows_two[r["route"]]["seconds"]),
            "ok" if r["certificate"] else "FAILED"] for r in rows]
          + [["paper", "", f"{PAPER['iterations'][0]}-{PAPER['iterations'][1]} "
              f"(mean {PAPER['iterations_mean']})", "", "", "",
              f"{PAPER['minutes'][0] * 60}-{PAPER['minutes'][1] * 60} "
              f"(mean {PAPER['minutes_mean'] * 60})", "", ""]])
    its = [r["iterations"] for r in rows]
    secs = [r["seconds"] for r in rows]
    paper_total = PAPER["total_hours"] * 3600
    table(["", "jobs = 1", "jobs = 2", "paper"],
          [["first call of the process, wall s (loads the kernels)", fmt_s(first[0]), "", ""],
           [f"total wall s (median of {repeats} after it)", fmt_s(med(wall1)), fmt_s(med(wall2)),
            f"~{paper_total:,} (3 h)"],
           ["total CPU s, incl. workers", fmt_s(med(cpu1)), fmt_s(med(cpu2)), ""],
           ["speed-up jobs 1 -> 2", "", f"{med(wall1) / med(wall2):.2f}x", ""],
           ["iterations per route: min / mean / max", f"{min(its)} / {statistics.mean(its):.0f} / "
            f"{max(its)}", "", "40 / 54 / 76"],
           ["seconds per route: min / mean / max", f"{min(secs):.1f} / {statistics.mean(secs):.1f} / "
            f"{max(secs):.1f}", "", "1080 / 2340 / 3480"],
           ["paper's total / ours (jobs 1)", f"{paper_total / med(wall1):,.0f}x", "", ""],
           ["identical controllers (lower, upper, valid, control)", "yes" if identical else "NO",
            "", ""],
           ["peak RSS MiB: this process / children", f"{mem1['self']:.0f} / -",
            f"{mem2['self']:.0f} / {mem2['children']:.0f}", "4 GB laptop"]])
    res = {"routes": rows, "routes_jobs2": list(rows_two.values()),
           "first_call_wall": first[0],
           "wall_jobs1": wall1, "wall_jobs2": wall2, "cpu_jobs1": cpu1, "cpu_jobs2": cpu2,
           "wall_jobs1_median": med(wall1), "wall_jobs2_median": med(wall2),
           "speedup_jobs2": med(wall1) / med(wall2), "identical_controllers": identical,
           "success": bool(one.success and two.success),
           "maxrss_mib_after_jobs1": mem1, "maxrss_mib_after_jobs2": mem2, "paper": PAPER}
    out["office"] = res
    return {"one": one, "two": two}


# ---------------------------------------------------------------------------
# b. intersample
# ---------------------------------------------------------------------------

def intersample_section(office: Problem, routes: dict[str, np.ndarray], base: SynthesisResult,
                        base_wall: float, repeats: int, out: dict[str, Any]) -> None:
    print("## b. Office with synthesis.intersample: true (jobs = 2)\n")
    inter = office.with_changes("synthesis", intersample=True)
    res, wall, _ = timed(lambda: synthesize_routes(inter, routes, jobs=2), repeats)
    rows = []
    for n, r in res.routes.items():
        b = base.routes[n]
        cert = res.certificates.get(n)
        rows.append({"route": n, "status": r.status, "iterations_off": b.iterations,
                     "iterations_on": r.iterations, "symbols_off": b.symbols, "symbols_on": r.symbols,
                     "reach_pairs_off": b.reach_pairs, "reach_pairs_on": r.reach_pairs,
                     "seconds_off": b.seconds, "seconds_on": r.seconds,
                     "certificate": bool(cert and cert.ok)})
    table(["route", "status", "iterations off -> on", "symbols off -> on", "ratio", "reach pairs ratio",
           "s off -> on", "certificate"],
          [[r["route"], r["status"], f"{r['iterations_off']} -> {r['iterations_on']}",
            f"{r['symbols_off']:,} -> {r['symbols_on']:,}", f"{r['symbols_on'] / r['symbols_off']:.2f}x",
            f"{r['reach_pairs_on'] / r['reach_pairs_off']:.2f}x",
            f"{r['seconds_off']:.1f} -> {r['seconds_on']:.1f}", "ok" if r["certificate"] else "FAILED"]
           for r in rows])
    sym_off = sum(r["symbols_off"] for r in rows)
    sym_on = sum(r["symbols_on"] for r in rows)
    pairs_ratio = sum(r["reach_pairs_on"] for r in rows) / sum(r["reach_pairs_off"] for r in rows)
    table(["", "intersample off", "intersample on", "ratio"],
          [["solves (all routes certified)", "yes", "yes" if res.success else "NO", ""],
           [f"total wall s, jobs 2 (median of {repeats})", fmt_s(base_wall), fmt_s(med(wall)),
            f"{med(wall) / base_wall:.2f}x"],
           ["total symbols", f"{sym_off:,}", f"{sym_on:,}", f"{sym_on / sym_off:.2f}x"],
           ["total reach pairs", "", "", f"{pairs_ratio:.2f}x"]])
    out["intersample"] = {"success": bool(res.success), "routes": rows, "wall": wall,
                          "wall_median": med(wall), "wall_off_median": base_wall,
                          "time_ratio": med(wall) / base_wall, "symbols_off": sym_off,
                          "symbols_on": sym_on, "symbols_ratio": sym_on / sym_off,
                          "reach_pairs_ratio": pairs_ratio}


# ---------------------------------------------------------------------------
# c. the monolithic baseline
# ---------------------------------------------------------------------------

def monolithic_section(office: Problem, one: SynthesisResult, hier_wall: float, sample: int,
                       out: dict[str, Any]) -> None:
    print("## c. Monolithic baseline: one uniform abstraction of the free state space\n")
    n = len(office.state)
    widths = np.full(n, np.inf)
    for r in one.routes.values():
        for s in r.steps:
            widths = np.minimum(widths, (s.upper - s.lower).min(axis=0))
    ws = office.workspace
    axes = list(ws.axes)
    other = [i for i in range(n) if i not in axes]
    extent = office.state_upper - office.state_lower
    per_cell = np.round(ws.cell_size / widths[axes]).astype(np.int64)
    pieces_other = np.round(extent[other] / widths[other]).astype(np.int64)
    free_cells = int(ws.free_mask().sum())
    symbols = free_cells * int(np.prod(per_cell)) * int(np.prod(pieces_other))
    M = len(office.input_values)
    pairs = symbols * M
    all_cells = int(np.prod(ws.cells))
    pairs_grid = all_cells * int(np.prod(per_cell)) * int(np.prod(pieces_other)) * M
    # a random sample of (symbol, input) pairs of that abstraction
    rng = np.random.default_rng(0)
    free = np.argwhere(ws.free_mask())
    cell = free[rng.integers(0, len(free), sample)]
    lo = np.empty((sample, n))
    w = np.empty(n)
    w[axes] = ws.cell_size / per_cell
    w[other] = extent[other] / pieces_other
    lo[:, axes] = (np.array(ws.lower) + cell * ws.cell_size
                   + rng.integers(0, per_cell, (sample, len(axes))) * w[axes])
    lo[:, other] = office.state_lower[other] + rng.integers(0, pieces_other, (sample, len(other))) \
        * w[other]
    hi = lo + w
    u = office.input_values[rng.integers(0, M, sample)]
    reach = make_reach(office)
    reach.reach(lo[:1000], hi[:1000], u[:1000])  # warm up
    (rlo, rhi), wall, cpu = timed(lambda: reach.reach(lo, hi, u), 1)
    per_pair = wall[0] / sample
    total_s = per_pair * pairs
    # successors: symbols of the uniform grid each reach box meets (bounded dims; theta wraps)
    span = np.floor(rhi / w) - np.floor(rlo / w) + 1
    span[:, other] = np.minimum(span[:, other], pieces_other)
    succ = np.prod(span, axis=1)
    finite = np.isfinite(succ)
    mean_succ = float(succ[finite].mean())
    box_bytes = symbols * 2 * n * 8
    trans_bytes = pairs * mean_succ * 4  # int32 successor indices
    paper_pairs = PAPER["monolithic_pairs"]
    table(["", "ours", "paper"],
          [["finest symbol widths reached (x, y, theta)",
            ", ".join(f"{x:.4g}" for x in widths), ""],
           ["uniform grid: per cell (x, y) x theta pieces",
            f"{per_cell[0]} x {per_cell[1]} x {pieces_other[0]}", ""],
           ["free cells", free_cells, ""],
           ["symbols", f"{symbols:,}", ""],
           [f"state-input pairs (x {M} inputs)", f"{pairs:,}", ""],
           [f"pairs over the whole grid ({all_cells} cells, obstacles too)", f"{pairs_grid:,}",
            f"> {paper_pairs / 1e6:.0f} million"],
           [f"reach time of a random sample of {sample:,} pairs, s", f"{wall[0]:.2f}", ""],
           ["reach pairs per second (one core)", f"{1 / per_pair:,.0f}", ""],
           ["extrapolated reach time for all pairs", f"{total_s:,.0f} s = {total_s / 3600:.2f} h",
            f"> {PAPER['monolithic_hours']} h"],
           ["hierarchical synthesis (jobs 1, all 5 routes)", f"{hier_wall:.1f} s", "3 h"],
           ["monolithic / hierarchical time", f"{total_s / hier_wall:.1f}x",
            f"> {PAPER['monolithic_hours'] / PAPER['total_hours']:.1f}x"],
           ["mean successor symbols per pair (reach box / grid)", f"{mean_succ:.1f}", ""],
           ["memory: symbol boxes (2 x 3 float64)", f"{box_bytes / 2**30:.2f} GiB", ""],
           ["memory: transitions (int32 successor lists)", f"{trans_bytes / 2**30:.1f} GiB",
            "> 4 GB (could not be stored)"]])
    out["monolithic"] = {"finest_widths": widths.tolist(), "per_cell": per_cell.tolist(),
                         "pieces_other": pieces_other.tolist(), "free_cells": free_cells,
                         "symbols": symbols, "inputs": M, "pairs": pairs, "pairs_whole_grid": pairs_grid,
                         "sample": sample,
                         "sample_wall": wall[0], "sample_cpu": cpu[0],
                         "pairs_per_second": 1 / per_pair, "extrapolated_seconds": total_s,
                         "hierarchical_seconds": hier_wall, "ratio": total_s / hier_wall,
                         "mean_successors": mean_succ, "unbounded_sample_boxes": int((~finite).sum()),
                         "bytes_boxes": box_bytes, "bytes_transitions": trans_bytes}


# ---------------------------------------------------------------------------
# d. the campus
# ---------------------------------------------------------------------------

def campus_section(repeats: int, out: dict[str, Any]) -> None:
    print("## d. Campus (problems/campus.yaml), jobs = 2\n")
    campus = hierlt.load_problem(CAMPUS)
    ws = campus.workspace
    lasso, t_plan, _ = timed(lambda: plan(campus), 1)
    rs, t_route, _ = timed(lambda: route(campus, lasso), 1)
    synth, wall, cpu = timed(lambda: synthesize_routes(campus, rs.routes, jobs=2), repeats)
    rows = [route_row(n, r, synth.certificates[n].ok if n in synth.certificates else False)
            for n, r in synth.routes.items()]
    table(["route", "steps", "iterations", "symbols", "valid", "reach pairs", "s", "certificate"],
          [[r["route"], r["steps"], r["iterations"], f"{r['symbols']:,}", f"{r['valid_symbols']:,}",
            f"{r['reach_pairs']:,}", fmt_s(r["seconds"]), "ok" if r["certificate"] else "FAILED"]
           for r in rows])
    p = lasso.plan
    total_steps = sum(r["steps"] for r in rows)
    table(["", "campus"],
          [["grid", f"{ws.cells[0]} x {ws.cells[1]} = {int(np.prod(ws.cells))} cells, "
                    f"{int(ws.free_mask().sum())} free, {len(ws.regions)} regions"],
           ["formula", campus.spec.formula],
           ["plan", f"{' '.join(p.prefix)} ({' '.join(p.suffix)})^w, cost {p.cost:g}"],
           ["layer 1 (plan) s", f"{t_plan[0]:.3f}"],
           ["layer 2 (route) s", f"{t_route[0]:.3f}"],
           ["routes / total steps", f"{len(rows)} / {total_steps}"],
           ["total symbols", f"{sum(r['symbols'] for r in rows):,}"],
           [f"layer 3 wall s (median of {repeats})", fmt_s(med(wall))],
           ["layer 3 CPU s, incl. workers", fmt_s(med(cpu))],
           ["solved and certified", "yes" if synth.success else "NO"]], align="ll")
    out["campus"] = {"cells": list(ws.cells), "free_cells": int(ws.free_mask().sum()),
                     "regions": len(ws.regions), "formula": campus.spec.formula,
                     "prefix": list(p.prefix), "suffix": list(p.suffix), "cost": p.cost,
                     "plan_seconds": t_plan[0], "route_seconds": t_route[0], "routes": rows,
                     "total_steps": total_steps, "total_symbols": sum(r["symbols"] for r in rows),
                     "wall": wall, "wall_median": med(wall), "cpu_median": med(cpu),
                     "success": bool(synth.success)}


# ---------------------------------------------------------------------------
# e. throughput and the point prefilter
# ---------------------------------------------------------------------------

def prefilter_section(office: Problem, routes: dict[str, np.ndarray], one: SynthesisResult,
                      raw_rate: float | None, name: str, repeats: int, out: dict[str, Any]) -> None:
    print("## e. Reach-pair throughput in the refinement, and the point prefilter\n")
    rows = []
    for n, r in one.routes.items():
        rows.append([n, f"{r.reach_pairs:,}", fmt_s(r.seconds), f"{r.reach_pairs / r.seconds:,.0f}",
                     f"{r.reach_pairs / r.seconds / raw_rate:.0%}" if raw_rate else ""])
    table(["route (jobs 1)", "reach pairs", "s", "pairs/s (overall)", "of raw reach rate"], rows)

    def run(prefilter: bool) -> RouteResult:
        l3 = Layer3(office)
        if not prefilter:
            l3.dynamics = None
        return refine_route(l3, routes[name])

    on, wall_on, _ = timed(lambda: run(True), repeats)
    off, wall_off, _ = timed(lambda: run(False), repeats)
    identical = same_controllers([on], [off])
    table([f"{name}", "prefilter on (default)", "prefilter off", "off / on"],
          [["reach pairs", f"{on.reach_pairs:,}", f"{off.reach_pairs:,}",
            f"{off.reach_pairs / on.reach_pairs:.2f}x"],
           [f"wall s (median of {repeats})", fmt_s(med(wall_on)), fmt_s(med(wall_off)),
            f"{med(wall_off) / med(wall_on):.2f}x"],
           ["iterations", on.iterations, off.iterations, ""],
           ["identical controllers", "yes" if identical else "NO", "", ""]])
    out["throughput"] = {"routes": {n: {"reach_pairs": r.reach_pairs, "seconds": r.seconds,
                                        "pairs_per_second": r.reach_pairs / r.seconds}
                                    for n, r in one.routes.items()},
                         "raw_reach_pairs_per_second": raw_rate}
    out["prefilter"] = {"route": name, "reach_pairs_on": on.reach_pairs,
                        "reach_pairs_off": off.reach_pairs,
                        "pairs_ratio": off.reach_pairs / on.reach_pairs, "wall_on": wall_on,
                        "wall_off": wall_off, "time_ratio": med(wall_off) / med(wall_on),
                        "identical_controllers": identical}


# ---------------------------------------------------------------------------

def machine() -> dict[str, Any]:
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                                capture_output=True, check=False).stdout.strip()
    except OSError:
        commit = ""
    return {"python": platform.python_version(), "numpy": np.__version__,
            "platform": platform.platform(), "cpus": os.cpu_count(),
            "load_average": list(os.getloadavg()), "commit": commit,
            "date": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per figure (median)")
    ap.add_argument("--sample", type=int, default=200_000, help="pairs of the monolithic sample")
    ap.add_argument("--prefilter-route", default="p1->p2", help="office route of section e")
    ap.add_argument("--skip", default="", help="sections to skip, e.g. 'bd'")
    ap.add_argument("--out", type=Path, default=RESULTS, help="JSON results file")
    args = ap.parse_args(argv)
    out: dict[str, Any] = {"machine": machine(), "repeats": args.repeats}
    print(f"# layer-3 benchmark: {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.2f}, Python {platform.python_version()}, "
          f"numpy {np.__version__}\n")
    office = hierlt.load_problem(OFFICE)
    lasso = plan(office)
    routes = route(office, lasso).routes
    t0 = time.perf_counter()
    got = office_section(office, routes, args.repeats, out)
    one, two = got["one"], got["two"]
    raw_rate = None
    if "b" not in args.skip:
        intersample_section(office, routes, two, out["office"]["wall_jobs2_median"], args.repeats,
                            out)
    if "c" not in args.skip:
        monolithic_section(office, one, out["office"]["wall_jobs1_median"], args.sample, out)
        raw_rate = out["monolithic"]["pairs_per_second"]
    if "d" not in args.skip:
        campus_section(args.repeats, out)
    if "e" not in args.skip:
        prefilter_section(office, routes, one, raw_rate, args.prefilter_route, args.repeats, out)
    out["maxrss_mib"] = maxrss_mib()
    out["bench_seconds"] = time.perf_counter() - t0
    print(f"peak RSS: this process {out['maxrss_mib']['self']:.0f} MiB, largest child "
          f"{out['maxrss_mib']['children']:.0f} MiB; benchmark took {out['bench_seconds']:.0f} s")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1, default=float) + "\n")
    print(f"results: {args.out.relative_to(ROOT) if args.out.is_relative_to(ROOT) else args.out}")
    ok = out["office"]["success"] and out["office"]["identical_controllers"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
