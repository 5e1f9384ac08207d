"""Benchmark of the closed-loop simulation on the office: prints a table.

The office controllers are synthesized first (jobs = number of cores), then
the closed loop of the true unicycle under random time-varying disturbances
is run along the plan's lasso: ``--runs`` runs (default 100) of the prefix and
``--cycles`` suffix cycles (default 2), checked at every sample and between
samples (dense check). Reported: wall time (median of ``--repeats``), runs per
second, steps, re-orientations, intersample contacts and violations, which
must be 0. With ``--intersample`` (the default) the same is done for the
controllers synthesized with ``synthesis.intersample: true``, for which a
contact would be a violation.

Run: ``.venv/bin/python bench/bench_sim.py [--runs 100] [--cycles 2] [--repeats 3]``.
Results also go to ``bench/results/sim.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import hierlt
from hierlt.pipeline import plan, route, simulate
from hierlt.problem import Problem
from hierlt.synth import synthesize_routes

ROOT = Path(__file__).resolve().parents[1]
OFFICE = ROOT / "problems" / "office.yaml"
RESULTS = ROOT / "bench" / "results" / "sim.json"


def bench(problem: Problem, runs: int, cycles: int, repeats: int) -> dict[str, Any]:
    lasso = plan(problem)
    rs = route(problem, lasso)
    t0 = time.perf_counter()
    synth = synthesize_routes(problem, rs.routes)
    t_synth = time.perf_counter() - t0
    if not synth.success:
        raise SystemExit(f"synthesis failed: {[(n, r.message) for n, r in synth.routes.items()]}")
    walls, cpus, sim = [], [], None
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        sim = simulate(problem, lasso, rs, synth, runs=runs, cycles=cycles)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    assert sim is not None
    c = sim.counts
    wall = statistics.median(walls)
    return {"intersample": problem.synthesis.intersample, "runs": runs, "cycles": cycles,
            "synthesis_seconds": t_synth, "wall": walls, "cpu": cpus, "wall_median": wall,
            "cpu_median": statistics.median(cpus), "runs_per_second": runs / wall,
            "steps_per_second": c.steps / wall, "success": sim.success, "message": sim.message,
            "dense_dt": sim.dense_dt, "counts": c.as_dict(), "violations": c.violations,
            "mission_legs": len(sim.mission), "steps_per_run": sum(sim.leg_steps)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--cycles", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--intersample", action=argparse.BooleanOptionalAction, default=True,
                    help="also simulate the controllers of synthesis.intersample: true")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    office = hierlt.load_problem(OFFICE)
    print(f"# closed-loop benchmark: office, {args.runs} runs x {args.cycles} suffix cycles, "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}\n")
    results = [bench(office, args.runs, args.cycles, args.repeats)]
    if args.intersample:
        results.append(bench(office.with_changes("synthesis", intersample=True), args.runs, args.cycles,
                             args.repeats))
    head = ["synthesis.intersample", f"wall s (median of {args.repeats})", "runs/s", "steps/s",
            "steps", "re-orientations", "intersample contacts", "violations", "runs ok"]
    rows = [[str(r["intersample"]).lower(), f"{r['wall_median']:.2f}", f"{r['runs_per_second']:.1f}",
             f"{r['steps_per_second']:,.0f}", f"{r['counts']['steps']:,}",
             f"{r['counts']['reorientations']:,}", r["counts"]["intersample_contacts"],
             r["violations"], f"{r['counts']['runs_ok']}/{r['runs']}"] for r in results]
    widths = [max(len(h), *(len(str(row[i])) for row in rows)) for i, h in enumerate(head)]
    print("| " + " | ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)) + " |")
    print("|" + "|".join(":" + "-" * (w + 1) if i == 0 else "-" * (w + 1) + ":"
                         for i, w in enumerate(widths)) + "|")
    for row in rows:
        print("| " + " | ".join(str(c).ljust(w) if i == 0 else str(c).rjust(w)
                                for i, (c, w) in enumerate(zip(row, widths, strict=True))) + " |")
    r0 = results[0]
    print(f"\n{r0['mission_legs']} legs, {r0['steps_per_run']} steps per run, dense step "
          f"{r0['dense_dt']:g} s; the contacts of the first row are no violations (nothing was "
          f"promised between samples without synthesis.intersample)")
    for r in results:
        print(f"- intersample {str(r['intersample']).lower()}: {r['message']}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": {"python": platform.python_version(),
                                                "numpy": np.__version__, "cpus": os.cpu_count(),
                                                "date": time.strftime("%Y-%m-%dT%H:%M:%S%z")},
                                    "results": results}, indent=1) + "\n")
    print(f"results: {args.out}")
    return 0 if all(r["violations"] == 0 and r["success"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
