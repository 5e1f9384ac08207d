"""Validated integration against the default engine on the office unicycle.

Run on one core: ``taskset -c 0 .venv/bin/python bench/bench_validated.py [N]``. Prints the
pairs (box, input) per second of both and the median / max width ratio validated / default.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from hierlt.dynamics import Dynamics
from hierlt.reach import ReachConfig, ReachSystem


def main(N: int = 10_000) -> None:
    dyn = Dynamics.from_expressions(["x", "y", "theta"], ["v", "omega"], ["d1", "d2", "d3"],
                                    {"x": "v*cos(theta) + d1", "y": "v*sin(theta) + d2",
                                     "theta": "omega + d3"})
    d = np.array([0.05, 0.05, 0.03])
    zl, zh = np.array([0.0, 0.0, -np.pi]), np.array([33.0, 20.0, np.pi])
    rng = np.random.default_rng(0)
    w = np.array([1.65 / 16, 1.0 / 16, np.pi / 16])  # refinement-sized boxes
    lo = rng.uniform(zl, zh - w, (N, 3))
    hi = lo + w
    u = np.stack([rng.choice([-0.5, -0.25, 0.25, 0.5], N), rng.choice([-0.3, -0.15, 0, 0.15, 0.3], N)], 1)
    out = {}
    for name, validated in (("default", False), ("validated", True)):
        rs = ReachSystem(dyn, -d, d, zl, zh, ReachConfig(tau=4.0, validated=validated))
        rs.reach(lo[:10], hi[:10], u[:10])  # compile / warm up
        t = time.perf_counter()
        out[name] = rs.reach(lo, hi, u)
        dt = time.perf_counter() - t
        print(f"{name:9s}: {N / dt:12.0f} pairs/s ({dt:.2f} s for {N})")
    (a, b), (c, e) = out["default"], out["validated"]
    r = (e - c) / (b - a)
    print(f"width ratio validated/default: median {np.median(r):.6f}, max {r.max():.6f}, min {r.min():.6f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10_000)
