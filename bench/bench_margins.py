"""Margins of the office controllers: ``control: first`` (the paper) against ``control: robust``.

For every route: the smallest margin (the figure ``synthesize`` shows and synth.h5
records), and the median and 10th percentile of the margins of all valid symbols,
recomputed from the stored boxes by :func:`hierlt.synth.certificate.symbol_margins`;
the wall time of each synthesis (both in this run, so their ratio is the figure to
compare). Results go to ``bench/results/margins.json``.

Run: ``.venv/bin/python bench/bench_margins.py [--jobs 2]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from hierlt.pipeline import plan, route, synthesize
from hierlt.problem import load_problem
from hierlt.synth.certificate import symbol_margins

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results" / "margins.json"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--problem", type=Path, default=ROOT / "problems" / "office.yaml")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    problem = load_problem(args.problem)
    routes = route(problem, plan(problem))
    out: dict = {"problem": problem.name, "jobs": args.jobs, "routes": {}}
    for control in ("first", "robust"):
        p = problem.with_changes("synthesis", control=control)
        t0 = time.perf_counter()
        res = synthesize(p, routes, jobs=args.jobs)
        out[f"{control}_seconds"] = time.perf_counter() - t0
        for name, r in res.routes.items():
            m = np.concatenate(symbol_margins(p, r.route, r.steps))
            out["routes"].setdefault(name, {})[control] = {
                "solved": r.success, "smallest": float(m.min()), "median": float(np.median(m)),
                "p10": float(np.percentile(m, 10)), "valid_symbols": int(len(m))}
    print(f"## Margins on {problem.name}: control first against robust (m)\n")
    print("| route | smallest first | smallest robust | median first | median robust "
          "| p10 first | p10 robust |")
    print("|:--|--:|--:|--:|--:|--:|--:|")
    for name, row in out["routes"].items():
        f, r = row["first"], row["robust"]
        print(f"| {name} | {f['smallest']:.5f} | {r['smallest']:.5f} | {f['median']:.4f} "
              f"| {r['median']:.4f} | {f['p10']:.4f} | {r['p10']:.4f} |")
    ratio = out["robust_seconds"] / out["first_seconds"]
    print(f"\nsynthesis wall time, jobs={args.jobs}: first {out['first_seconds']:.1f} s, "
          f"robust {out['robust_seconds']:.1f} s ({ratio:.2f}x)\n")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
