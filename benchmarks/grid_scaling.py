"""Theorem 1 on the sheet's grid: condensing flops, peak memory and time from 100 to 1024 nodes (degree 4).

For each square grid (``--sides``, default 10 14 20 26 32: M = 100 ... 1024) in the sheet's node order, random
time-varying stage matrices (the generic condenser) and time-invariant ones (the Toeplitz path), N = 20, nu = 4,
every node weighted, the last node boxed; the condenser's own flop count, its ``tracemalloc`` peak and the median
wall time of ``condense``. The log-log slopes over the sizes are printed (the target: <= 1.1).

Usage::

    python -m benchmarks.grid_scaling --json docs/results/grid_scaling.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tracemalloc

import numpy as np


def problem(n: int, stationary: bool, horizon: int = 20, nu: int = 4, seed: int = 0):
    """Linear dynamics on the ``n`` x ``n`` sheet's grid, a tracking OCP on every node and ``x0 (M, 6)``."""
    from gnnmpc_lite.gnn.graph import grid
    from gnnmpc_lite.gnn.linear import LinearGraphDynamics
    from gnnmpc_lite.ocp import NodeConstraint, tracking_ocp
    from gnnmpc_lite.sim.sheet_family import node_order

    g = grid(n, n, node_order(n, n))
    M, E, rng = g.n_node, g.n_edge, np.random.default_rng(seed)
    if stationary:
        lin = LinearGraphDynamics.stationary(np.eye(6) + 0.01 * rng.standard_normal((M, 6, 6)),
                                             0.01 * rng.standard_normal((E, 6, 6)), 0.1 * rng.standard_normal((M, 6, nu)),
                                             0.01 * rng.standard_normal((horizon, M, 6)), g)
    else:
        lin = LinearGraphDynamics(np.eye(6) + 0.01 * rng.standard_normal((horizon, M, 6, 6)),
                                  0.01 * rng.standard_normal((horizon, E, 6, 6)),
                                  0.1 * rng.standard_normal((horizon, M, 6, nu)),
                                  0.01 * rng.standard_normal((horizon, M, 6)), g)
    ocp = tracking_ocp(horizon, M, nu, weights=np.ones(M), q_vel=1.0, q_terminal=3.0)
    ocp = ocp.replace(state_constraints=(NodeConstraint(M - 1, np.eye(6)[:2], np.ones(2)),))
    ocp.weight_factors(), ocp.constraint_rows(), g.neighbour_table()
    return lin, ocp, rng.standard_normal((M, 6))


def measure(n: int, stationary: bool, repeats: int) -> dict:
    from gnnmpc_lite.condensing import condense

    lin, ocp, x0 = problem(n, stationary)
    tracemalloc.start()
    try:
        _, stats = condense(lin, ocp, x0, return_stats=True)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        condense(lin, ocp, x0)
        times.append(time.perf_counter() - t0)
    return dict(path="toeplitz" if stationary else "generic", side=n, M=n * n, flops=int(stats.flops),
                peak_bytes=int(peak), median_ms=1e3 * float(np.median(times)))


def slope(rows, key) -> float:
    return float(np.polyfit(np.log([r["M"] for r in rows]), np.log([r[key] for r in rows]), 1)[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sides", type=int, nargs="+", default=[10, 14, 20, 26, 32],
                    help="sides n of the n x n grids (default 10 14 20 26 32)")
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats per size (default 5)")
    ap.add_argument("--json", default=None, help="write the rows and slopes here (default: printed only)")
    args = ap.parse_args(argv)
    from gnnmpc_lite.timing import blas_threads, dgemm_gflops

    with blas_threads(1):
        gflops = dgemm_gflops()
        out = dict(dgemm_gflops=gflops, horizon=20, nu=4, paths={})
        print(f"dgemm {gflops:.1f} GFLOP/s (single thread); N = 20, nu = 4, grids in the sheet's node order")
        print("| path | M | flops | peak memory | median |\n| --- | ---: | ---: | ---: | ---: |")
        for stationary in (False, True):
            rows = [measure(n, stationary, args.repeats) for n in args.sides]
            for r in rows:
                print(f"| {r['path']} | {r['M']} | {r['flops']:.3g} | {r['peak_bytes'] / 2**20:.1f} MiB | "
                      f"{r['median_ms']:.1f} ms |")
            s = dict(flops=slope(rows, "flops"), memory=slope(rows, "peak_bytes"), time=slope(rows, "median_ms"))
            out["paths"][rows[0]["path"]] = dict(rows=rows, slopes=s)
        for name, p in out["paths"].items():
            s = p["slopes"]
            print(f"{name}: log-log slope from M = {p['rows'][0]['M']} to {p['rows'][-1]['M']}: flops {s['flops']:.3f}, "
                  f"memory {s['memory']:.3f}, time {s['time']:.3f} (target <= 1.1 for flops and memory)")
    if args.json:
        from gnnmpc_lite.io import write_atomic

        write_atomic(args.json, json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
