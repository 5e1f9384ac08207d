"""Benchmark of the reach-avoid maze (problems/maze_0.2.yaml, maze_0.1.yaml): prints tables.

The maze of the SCOTS v0.2 vehicle example, 15 thin walls in 10 x 10 m, one
route from the start to the target (303 cells at 0.2 m, 577 at 0.1 m), then a
stay. Besides the two files, two variants of the 0.2 m maze measure steps of
several cells (``synthesis.lookahead``): ``lookahead: 2`` at the same tau, and
``lookahead: 3`` with tau doubled (the robot covers up to 2.4 cells per step).
Each maze runs as a user would run it, through the CLI, in a fresh
output folder:

1. ``hierltl synthesize FILE --jobs J --json`` (plan, route and layer 3);
2. ``hierltl simulate FILE --runs R --json`` on the controllers just written.

Per command: wall time, CPU time (the command and its workers), peak RSS of
the largest process of the command (``wait4``: the CLI or one of its worker
processes), and from the JSON the iterations, symbols and reach pairs per route.
Every figure also goes to ``bench/results/maze.json``. Exit 1 when a maze does
not synthesize with every certificate holding. Closed-loop violations are
printed and recorded but do not fail the benchmark.

Run: ``.venv/bin/python bench/bench_maze.py [--jobs 2] [--runs 3] [--only maze_0.2]``.
The machine may be shared: compare the CPU times and the ratios across machines.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
#: Benchmark name -> (problem file, changes to its synthesis section, tau or None).
MAZES: dict[str, tuple[str, dict[str, Any], float | None]] = {
    "maze_0.2": ("maze_0.2", {}, None),
    "maze_0.2-lookahead2": ("maze_0.2", {"lookahead": 2}, None),
    "maze_0.2-lookahead3-tau0.48": ("maze_0.2", {"lookahead": 3}, 0.48),
    "maze_0.1": ("maze_0.1", {}, None),
}
RESULTS = ROOT / "bench" / "results" / "maze.json"
HIERLTL = Path(sys.executable).with_name("hierltl")


def table(head: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """Print a markdown table, the first column left-aligned and the others right-aligned."""
    cells = [[str(c) for c in r] for r in rows]
    w = [max(len(str(h)), *(len(r[i]) for r in cells)) for i, h in enumerate(head)]

    def line(vals: Sequence[str]) -> str:
        return "| " + " | ".join(v.ljust(w[i]) if i == 0 else v.rjust(w[i])
                                 for i, v in enumerate(vals)) + " |"

    print(line(list(map(str, head))))
    print("|" + "|".join(":" + "-" * (w[0] + 1) if i == 0 else "-" * (w[i] + 1) + ":"
                         for i in range(len(head))) + "|")
    for r in cells:
        print(line(r))
    print()


def run_cli(args: Sequence[str], timeout: float) -> dict[str, Any]:
    """Run ``hierltl ARGS``; its exit code, wall and CPU seconds, peak RSS (MiB) and JSON."""
    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        proc = subprocess.Popen([str(HIERLTL), *args], stdout=out, stderr=err, cwd=ROOT)
        deadline = time.monotonic() + timeout
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.monotonic() > deadline:
                proc.kill()
                pid, status, usage = os.wait4(proc.pid, 0)
                break
            time.sleep(0.2)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        out.seek(0)
        err.seek(0)
        text, errors = out.read().decode(), err.read().decode()
    try:
        payload = json.loads(text) if text.strip() else None
    except json.JSONDecodeError:
        payload = None
    kib = 1 if sys.platform == "darwin" else 1024  # ru_maxrss: bytes on macOS, KiB on Linux
    return {"command": ["hierltl", *args], "exit_code": proc.returncode, "wall": wall,
            "cpu": usage.ru_utime + usage.ru_stime,
            "maxrss_mib": usage.ru_maxrss * kib / 2**20, "json": payload,
            "stderr_tail": errors.strip().splitlines()[-3:]}


def _variant(name: str, folder: str) -> str:
    """The problem file of benchmark ``name``: a file of problems/, or a changed copy."""
    import yaml

    file, changes, tau = MAZES[name]
    path = ROOT / "problems" / f"{file}.yaml"
    if not changes and tau is None:
        return str(path)
    data = yaml.safe_load(path.read_text())
    data["name"] = name
    data["synthesis"].update(changes)
    if tau is not None:
        data["tau"] = tau
    out = Path(folder) / f"{name}.yaml"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return str(out)


def bench_maze(name: str, jobs: int, runs: int, timeout: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix=f"bench-{name}-") as folder:
        problem = _variant(name, folder)
        syn = run_cli(["synthesize", problem, "-o", folder, "--jobs", str(jobs), "--json"],
                      timeout)
        sim = (run_cli(["simulate", problem, "-o", folder, "--runs", str(runs), "--json"],
                       timeout) if syn["exit_code"] == 0 else None)
    routes = (syn["json"] or {}).get("routes", {})
    rows = [{"route": r, "status": v["status"], "cells": len(v["cells"]),
             "iterations": v["iterations"], "symbols": v["symbols"],
             "valid_symbols": v["valid_symbols"], "reach_pairs": v["reach_pairs"],
             "seconds": v["seconds"], "certificate": v["certificate"]}
            for r, v in routes.items()]
    solved = syn["exit_code"] == 0 and bool(rows) and all(r["certificate"] for r in rows)
    return {"maze": name, "jobs": jobs, "solved": solved, "routes": rows,
            "synthesize": {k: syn[k] for k in ("command", "exit_code", "wall", "cpu",
                                               "maxrss_mib", "stderr_tail")},
            "synthesize_seconds_reported": (syn["json"] or {}).get("seconds"),
            "simulate": None if sim is None else {
                **{k: sim[k] for k in ("command", "exit_code", "wall", "cpu", "maxrss_mib")},
                "runs": runs, "summary": sim["json"]}}


def report(res: list[dict[str, Any]]) -> None:
    table(["maze", "route", "cells", "iterations", "symbols", "valid", "reach pairs", "s",
           "certificate"],
          [[m["maze"], r["route"], r["cells"], r["iterations"], f"{r['symbols']:,}",
            f"{r['valid_symbols']:,}", f"{r['reach_pairs']:,}", f"{r['seconds']:.1f}",
            "ok" if r["certificate"] else "FAILED"] for m in res for r in m["routes"]])
    rows = []
    for m in res:
        for what in ("synthesize", "simulate"):
            c = m[what]
            if c is None:
                rows.append([m["maze"], what, "not run", "", "", ""])
                continue
            extra = ""
            if what == "simulate" and c["summary"]:
                s = c["summary"]
                extra = (f"{s['runs_ok']}/{s['runs']} runs ok ({s['status']}), "
                         f"{s['steps'] / max(s['runs'], 1):.0f} steps per run")
            elif what == "synthesize":
                extra = "solved, certified" if m["solved"] else "NOT SOLVED"
            rows.append([m["maze"], f"{what} (jobs {m['jobs']})" if what == "synthesize" else what,
                         f"{c['wall']:.1f}", f"{c['cpu']:.1f}", f"{c['maxrss_mib']:.0f}", extra])
    table(["maze", "command", "wall s", "CPU s", "peak RSS MiB", "result"], rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--jobs", type=int, default=2, help="synthesize --jobs")
    ap.add_argument("--runs", type=int, default=3, help="simulate --runs")
    ap.add_argument("--only", choices=list(MAZES), action="append",
                    help="a maze (repeatable)")
    ap.add_argument("--timeout", type=float, default=1800, help="seconds per command")
    ap.add_argument("--out", type=Path, default=RESULTS, help="JSON results file")
    args = ap.parse_args(argv)
    print(f"# maze benchmark: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}, "
          f"Python {platform.python_version()}\n")
    t0 = time.perf_counter()
    res = [bench_maze(name, args.jobs, args.runs, args.timeout) for name in args.only or MAZES]
    report(res)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                            capture_output=True, check=False).stdout.strip()
    out = {"machine": {"python": platform.python_version(), "platform": platform.platform(),
                       "cpus": os.cpu_count(), "load_average": list(os.getloadavg()),
                       "commit": commit, "date": time.strftime("%Y-%m-%dT%H:%M:%S%z")},
           "mazes": res, "bench_seconds": time.perf_counter() - t0}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(f"benchmark took {out['bench_seconds']:.0f} s; results: "
          f"{args.out.relative_to(ROOT) if args.out.is_relative_to(ROOT) else args.out}")
    return 0 if all(m["solved"] for m in res) else 1


if __name__ == "__main__":
    sys.exit(main())
