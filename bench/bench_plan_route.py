"""Benchmark of layers 1 (LTL planning) and 2 (routing): prints a table.

Run: ``.venv/bin/python bench/bench_plan_route.py``

* office (Section VI): layer 1 = translate + S_Pi + product + lasso, per LTL
  backend (target < 20 ms); layer 2 = one route per plan pair (target < 5 ms).
* scaling: a 200 x 200 grid with 15 % random obstacles (seeded, free space made
  connected), 20 regions, a 10-conjunct surveillance formula; all routes +
  planning (target < 5 s in all).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from pathlib import Path

import networkx as nx
import numpy as np

from hierlt.ltl import available_backends, translate
from hierlt.planning import build_roi_system, plan
from hierlt.routing import Grid, all_region_routes, route

OFFICE_FORMULA = "G F p2 & G F p4 & F p3 & (!p3 U p4)"
SURVEILLANCE = " & ".join(f"G F r{i}" for i in range(1, 11)) + " & F r11 & (!r12 U r13)"


def median_ms(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """Median wall and CPU time of ``fn()`` in milliseconds."""
    wall, cpu = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
    return statistics.median(wall), statistics.median(cpu)


def once(fn: Callable[[], object]) -> tuple[object, float, float]:
    """Result, wall and CPU time in seconds of one call."""
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t, time.process_time() - c


OFFICE = Path(__file__).resolve().parents[1] / "problems" / "office.yaml"


def office() -> tuple[Grid, dict[str, tuple[int, int]]]:
    from hierlt.problem import load_problem

    ws = load_problem(OFFICE).workspace
    return Grid(ws.cells, ws.obstacles), ws.region_cells


def scaling_case(seed: int = 0) -> tuple[Grid, dict[str, tuple[int, int]]]:
    rng = np.random.default_rng(seed)
    blocked = rng.random((200, 200)) < 0.15
    g = nx.grid_2d_graph(200, 200)
    g.remove_nodes_from(map(tuple, np.argwhere(blocked).tolist()))
    free = sorted(max(nx.connected_components(g), key=len))
    keep = set(free)
    obstacles = frozenset((x, y) for x in range(200) for y in range(200) if (x, y) not in keep)
    picks = rng.choice(len(free), 20, replace=False)
    return Grid((200, 200), obstacles), {f"r{i + 1}": free[j] for i, j in enumerate(picks)}


def main() -> None:
    rows: list[tuple[str, ...]] = []

    def add(case: str, what: str, wall_cpu: tuple[float, float], unit: str, target: str = ""):
        scale = 1e3 if unit == "ms" else 1.0
        rows.append((case, what, f"{wall_cpu[0] * scale:.2f} {unit}",
                     f"{wall_cpu[1] * scale:.2f} {unit}", target))

    grid, regions = office()
    routes = all_region_routes(grid, regions)
    roi = build_roi_system(regions, routes, "all", [["p1", "p3"], ["p1", "p4"]], grid=grid)
    for backend in available_backends():
        def layer1(backend: str = backend) -> object:
            return plan(translate(OFFICE_FORMULA, backend=backend), roi, "p1", beta=10.0)

        _, *first = once(layer1)
        add("office", f"layer 1, {backend}: translate + plan, first call", first, "ms")
        wall, cpu = median_ms(layer1, 30)
        add("office", f"layer 1, {backend}: translate + plan", (wall / 1e3, cpu / 1e3), "ms",
            "< 20 ms")
    buchi = translate(OFFICE_FORMULA)
    wall, cpu = median_ms(lambda: plan(buchi, roi, "p1", beta=10.0), 30)
    add("office", "layer 1, plan only", (wall / 1e3, cpu / 1e3), "ms")
    p = plan(buchi, roi, "p1", beta=10.0)
    avoid = frozenset(regions.values())

    def plan_pairs() -> None:
        for a, b in p.pairs:
            route(Grid(grid.cells, grid.obstacles), regions[a], regions[b], avoid=avoid)

    wall, cpu = median_ms(plan_pairs, 30)
    add("office", f"layer 2, route per pair ({len(p.pairs)} pairs, new grid)",
        (wall / 1e3 / len(p.pairs), cpu / 1e3 / len(p.pairs)), "ms", "< 5 ms")
    wall, cpu = median_ms(lambda: all_region_routes(Grid(grid.cells, grid.obstacles), regions), 30)
    add("office", "layer 2, all 16 region routes (new grid)", (wall / 1e3, cpu / 1e3), "ms")
    rows.append(("office", f"plan, beta=10: {' '.join(p.prefix)} ({' '.join(p.suffix)})^w",
                 f"cost {p.cost:g}", "", "paper: p1 p2 p4 p3 (p2 p4)^w"))
    p1 = plan(buchi, roi, "p1")
    rows.append(("office", f"plan, beta=1: {' '.join(p1.prefix)} ({' '.join(p1.suffix)})^w",
                 f"cost {p1.cost:g}", "", ""))

    (grid, regions), *t_setup = once(scaling_case)
    routes, *t_routes = once(lambda: all_region_routes(grid, regions))
    backend = "spot" if "spot" in available_backends() else "builtin"
    buchi, *t_trans = once(lambda: translate(SURVEILLANCE, backend=backend))
    roi, *t_roi = once(lambda: build_roi_system(regions, routes, "all", grid=grid))
    p, *t_plan = once(lambda: plan(buchi, roi, "r1"))
    total = tuple(a + b + c + d for a, b, c, d in zip(t_routes, t_trans, t_roi, t_plan))
    add("200x200", f"grid + connectivity ({len(grid.obstacles)} obstacles)", t_setup, "s")
    add("200x200", f"all routes, 20 regions ({len(routes)} pairs)", t_routes, "s")
    add("200x200", f"translate ({backend}, {buchi.n_states} states)", t_trans, "s")
    add("200x200", "S_Pi (380 edges)", t_roi, "s")
    add("200x200", f"plan ({p.product_states} product states, {p.product_edges} edges)",
        t_plan, "s")
    add("200x200", "routes + layer 1 in all", total, "s", "< 5 s")
    rows.append(("200x200", f"plan: |prefix| {len(p.prefix)}, |suffix| {len(p.suffix)}, "
                            f"{len(p.pairs)} pairs", f"cost {p.cost:g}", "", ""))

    head = ("case", "what", "wall", "cpu", "target")
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    print("  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)))
    print("  ".join("-" * w for w in widths))
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))


if __name__ == "__main__":
    main()
