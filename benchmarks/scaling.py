"""Scalability of one MPC step in M (the paper's scalability figure): linearize, condense, QP solve.

Chain graph, N = 20, nx = 6, nu = 6, position tracking of every node (Q^i = diag(1, 1, 1, 0, 0, 0),
R = 1e-2 I), input bounds |u| <= 1 and a box on the end node's position at every stage. Medians over repeats
of: ``GNNDynamics.linearize``, the local condenser, the OSQP solve of the condensed QP (cold start on a set-up
solver, i.e. the value-update path of the MPC loop), dense full-state condensing and the uncondensed sparse QP
(build + solve with the same solver settings); the last two only while a single run stays under the budget.

Run ``python -m benchmarks.scaling`` or ``gnnmpc-lite bench scaling`` (``--quick`` for a short run,
``--csv PATH``, ``--plot PATH``).
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import time
from pathlib import Path

import numpy as np

from benchmarks._timing import median_time
from gnnmpc_lite.timing import dgemm_gflops

from gnnmpc_lite.cli.app import HelpFormatter
from gnnmpc_lite.condensing import condense
from gnnmpc_lite.oracles import dense_condense
from gnnmpc_lite.gnn.graph import chain
from gnnmpc_lite.io import atomic_open
from gnnmpc_lite.ocp import OCP, NodeConstraint
from gnnmpc_lite.qp import QPSolver
from gnnmpc_lite.oracles import sparse_qp

FULL_SIZES = (1, 4, 10, 30, 100, 300, 1000)
QUICK_SIZES = (1, 4, 10, 30, 100)
COLUMNS = ("M", "linearize_ms", "condense_ms", "qp_ms", "condense_qp_ms", "qp_iterations", "dense_ms",
           "sparse_qp_ms", "condense_mflop", "condense_gflops")


def problem(M: int, horizon: int = 20, nu: int = 6, seed: int = 0):
    """The benchmark problem at size ``M``: ``(model, xs, us, ocp, x0)``."""
    from gnnmpc_lite.gnn import GNNDynamics

    rng = np.random.default_rng(seed)
    model = GNNDynamics.init(chain(M), nu, 0.01, seed=seed)
    xs = 0.05 * rng.standard_normal((horizon, M, 6))
    us = 0.1 * rng.standard_normal((horizon, nu))
    x_ref = np.repeat(xs[:1], horizon + 1, axis=0)
    x_ref[:, :, :3] += 0.02  # track a shifted position
    box = np.vstack([np.eye(6)[:3], -np.eye(6)[:3]])
    ocp = OCP(horizon=horizon, Q=np.broadcast_to(np.diag([1.0, 1, 1, 0, 0, 0]), (M, 6, 6)), R=1e-2 * np.eye(nu),
              x_ref=x_ref, u_min=-np.ones(nu), u_max=np.ones(nu),
              state_constraints=[NodeConstraint(M - 1, box, np.abs(xs[0, M - 1, :3]).max() + 0.05 * np.ones(6))])
    return model, xs, us, ocp, xs[0]


def _timed(fn, repeats: int, budget_s: float):
    """Median seconds of ``fn``; a single run only if the first call already takes a large share of the budget."""
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    if first > budget_s:
        return math.nan
    if first > 0.2 * budget_s:
        return first
    return median_time(fn, repeats=repeats, warmup=0, budget_s=budget_s)


def run(sizes=FULL_SIZES, horizon: int = 20, nu: int = 6, repeats: int = 7, budget_s: float = 10.0,
        references: bool = True) -> list[dict]:
    """Measure every stage for each ``M`` in ``sizes``; returns one dict per size with the keys of ``COLUMNS``."""
    rows, dense_ok, sparse_ok = [], references, references
    for M in sizes:
        model, xs, us, ocp, x0 = problem(M, horizon, nu)
        lin = model.linearize(xs, us)
        t_lin = median_time(lambda: model.linearize(xs, us), repeats=repeats)
        t_cond = median_time(lambda: condense(lin, ocp, x0), repeats=repeats)
        qp, stats = condense(lin, ocp, x0, return_stats=True)
        solver = QPSolver()
        res = solver.solve(qp)  # set-up; afterwards the timed calls take the update path
        t_qp = median_time(lambda: solver.solve(qp, warm_start=False), repeats=repeats)
        row = dict(M=M, linearize_ms=1e3 * t_lin, condense_ms=1e3 * t_cond, qp_ms=1e3 * t_qp,
                   condense_qp_ms=1e3 * (t_cond + t_qp), qp_iterations=res.iterations, dense_ms=math.nan,
                   sparse_qp_ms=math.nan, condense_mflop=stats.flops / 1e6, condense_gflops=stats.flops / t_cond / 1e9)
        if dense_ok:
            row["dense_ms"] = 1e3 * _timed(lambda: dense_condense(lin, ocp, x0), repeats, budget_s)
            dense_ok = math.isfinite(row["dense_ms"]) and row["dense_ms"] < 1e3 * budget_s
        if sparse_ok:
            sparse_solver = QPSolver()
            sparse_solver.solve(sparse_qp(lin, ocp, x0))

            def sparse_step():
                return sparse_solver.solve(sparse_qp(lin, ocp, x0), warm_start=False)

            row["sparse_qp_ms"] = 1e3 * _timed(sparse_step, repeats, budget_s)
            sparse_ok = math.isfinite(row["sparse_qp_ms"]) and row["sparse_qp_ms"] < 1e3 * budget_s
        rows.append(row)
    return rows


def print_table(rows, peak_gflops: float | None = None) -> None:
    head = f"{'M':>5}{'linearize':>11}{'condense':>10}{'QP':>9}{'cond+QP':>9}{'iters':>7}{'dense':>11}" \
           f"{'sparse QP':>11}{'GFLOP/s':>9}"
    print("median wall times in ms (dense / sparse QP: '-' = skipped beyond the time budget)")
    print(head)
    for r in rows:
        def f(v, w):
            return f"{'-':>{w}}" if not math.isfinite(v) else f"{v:>{w}.2f}"
        print(f"{r['M']:>5}{f(r['linearize_ms'], 11)}{f(r['condense_ms'], 10)}{f(r['qp_ms'], 9)}"
              f"{f(r['condense_qp_ms'], 9)}{r['qp_iterations']:>7}{f(r['dense_ms'], 11)}{f(r['sparse_qp_ms'], 11)}"
              f"{r['condense_gflops']:>9.1f}")
    if peak_gflops:
        print(f"dgemm on this machine: {peak_gflops:.1f} GFLOP/s (the ceiling for the condenser's products)")


def check_targets(rows, peak_gflops: float, budget_s: float = 10.0) -> list[str]:
    """The targets as printable lines (measured value, target, met or missed)."""
    by_m = {r["M"]: r for r in rows}
    lines = []

    def line(text, value, ok):
        lines.append(f"{'met   ' if ok else 'MISSED'} {text}: {value}")

    if 1000 in by_m:
        r = by_m[1000]
        line("condense + QP at M=1000 <= 50 ms", f"{r['condense_qp_ms']:.1f} ms", r["condense_qp_ms"] <= 50)
        ratio = r["dense_ms"] / r["condense_ms"]
        if math.isfinite(ratio):
            line("local >= 20x faster than dense at M=1000", f"{ratio:.0f}x", ratio >= 20)
        else:  # dense did not finish one run within the budget: the ratio is at least budget / local time
            bound = 1e3 * budget_s / r["condense_ms"]
            line("local >= 20x faster than dense at M=1000", f"dense > {budget_s:.0f} s budget, so > {bound:.0f}x",
                 bound >= 20)
        line("condenser GFLOP/s at M=1000 vs dgemm", f"{r['condense_gflops']:.1f} of {peak_gflops:.1f} GFLOP/s "
             f"({r['condense_gflops'] / peak_gflops:.0%})", True)
    if 100 in by_m:
        r = by_m[100]
        ratio = r["sparse_qp_ms"] / r["condense_qp_ms"]
        line("condensed path >= 10x faster than sparse QP at M=100",
             "sparse skipped" if not math.isfinite(ratio) else f"{ratio:.0f}x", math.isfinite(ratio) and ratio >= 10)
    return lines


def write_csv(rows, path) -> None:
    with atomic_open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k]) for k in COLUMNS})


def plot(rows, path=None, ax=None):
    """Log-log plot of the stage times against M (like the paper's scalability figure)."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4))
    M = np.array([r["M"] for r in rows], float)
    for key, label, style in (("linearize_ms", "linearize (GNN)", "o-"), ("condense_ms", "local condensing", "s-"),
                              ("qp_ms", "QP solve (OSQP)", "^-"), ("condense_qp_ms", "condense + QP", "k-"),
                              ("dense_ms", "dense condensing", "s--"), ("sparse_qp_ms", "sparse QP (no condensing)",
                                                                         "^--")):
        y = np.array([r[key] for r in rows], float)
        ok = np.isfinite(y)
        if ok.any():
            ax.loglog(M[ok], y[ok], style, label=label, ms=4)
    ref = np.array([r["condense_ms"] for r in rows])
    ax.loglog(M, ref[-1] * M / M[-1], ":", color="gray", label="slope 1")
    ax.set_xlabel("number of nodes M")
    ax.set_ylabel("median time per MPC step [ms]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    if path is not None:
        ax.figure.tight_layout()
        with atomic_open(path, "wb") as fh:
            ax.figure.savefig(fh, dpi=120, format=Path(path).suffix[1:] or "png")
    return ax


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    parser.add_argument("--quick", action="store_true", help=f"M in {QUICK_SIZES}, 3 repeats, 2 s budget "
                        f"(default: M in {FULL_SIZES}, 7 repeats, 10 s)")
    parser.add_argument("--csv", type=Path, default=None, help="write the table as CSV (default: printed only)")
    parser.add_argument("--plot", type=Path, default=None, help="write the log-log plot (PNG) (default: no plot)")
    parser.add_argument("--blas-threads", type=int, default=None,
                        help="limit BLAS threads (needs threadpoolctl); 1 is robust when other jobs share the cores "
                             "(default: the BLAS default)")
    args = parser.parse_args(argv)
    if args.blas_threads is not None:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=args.blas_threads, user_api="blas")
    sizes, repeats, budget = (QUICK_SIZES, 3, 2.0) if args.quick else (FULL_SIZES, 7, 10.0)
    load0 = os.getloadavg()[0]
    peak = dgemm_gflops()
    rows = run(sizes, repeats=repeats, budget_s=budget)
    peak = max(peak, dgemm_gflops())  # measured before and after: the better of the two is the ceiling
    print(f"{os.cpu_count()} CPUs, 1-min load average {load0:.2f} at start, {os.getloadavg()[0]:.2f} at end "
          f"(other processes share the cores when this exceeds ~0.5)")
    print_table(rows, peak)
    for text in check_targets(rows, peak, budget):
        print(text)
    if args.csv:
        write_csv(rows, args.csv)
        print(f"wrote {args.csv}")
    if args.plot:
        plot(rows, args.plot)
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
