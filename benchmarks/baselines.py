"""The paper's comparison on the simulated trunk: Table I and closed-loop tracking for GNN, MLP, Koopman and SSM MPC.

Run ``python -m benchmarks.baselines`` (or ``gnnmpc-lite bench baselines``). For every shipped model
(``data/trunk_*.npz``, :data:`gnnmpc_lite.comparison.SHIPPED_MODELS`):

1. the open-loop end-effector RMSE over 1 s on the 100 held-out windows (Table I);
2. MPC tuning on the circle with the same budget for every model: the 5 points :data:`GRID` of end-effector
   weight ``q_pos`` and input-rate penalty ``rate`` (N = 20, input weight 1e-3, 100 Hz; 6 s of the 10 s lap
   after a 2 s settle), keeping the lowest mean error;
3. the winner on the circle (radius 40 mm) and the figure-eight (80 x 40 mm), one 10 s period each;

then one table (open-loop RMSE, circle and figure-eight mean/max error, step time median/p95 and the step's
thread CPU time, QP failures), the Koopman step with generic per-step condensing for comparison, the
tracking improvement of GNN-MPC over the best baseline per shape, and the run's dgemm rate.
``--quick`` runs 4 s per case with the default weights only (no grid; for CI and the notebook), ``--no-grid``
keeps the full duration with default weights, ``--period``/``--radius-mm`` change the final runs' path (the
README's faster stress case: ``--no-grid --period 4 --radius-mm 50``),
``--json PATH`` writes every figure, ``--plot PATH`` draws the paper-style comparison (one panel per model,
reference dashed, trajectory, MPC plans in grey).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from gnnmpc_lite.timing import dgemm_gflops

from gnnmpc_lite.control.options import EXACT
from gnnmpc_lite.control.tracking import PLAIN_TUNING
from gnnmpc_lite.registry import controller_for
from gnnmpc_lite.comparison import SHIPPED_MODELS, format_table, table_one
from gnnmpc_lite.cli.app import HelpFormatter
from gnnmpc_lite.registry import load_any
from gnnmpc_lite.io import write_atomic
from gnnmpc_lite.control.tracking import make_reference, run_tracking
from gnnmpc_lite.timing import blas_threads

ROOT = Path(__file__).resolve().parents[1]

#: Cost weights tried on the circle for every model: ``q_pos`` at the default rate, then ``rate`` at the default
#: ``q_pos`` (a coordinate search through PLAIN_TUNING's q_pos 1e4, rate 0.3; 5 closed-loop runs each).
GRID = [{"q_pos": 3e3, "rate": 0.3}, {"q_pos": 1e4, "rate": 0.3}, {"q_pos": 3e4, "rate": 0.3},
        {"q_pos": 1e4, "rate": 0.1}, {"q_pos": 1e4, "rate": 1.0}]


#: The controller every model is compared under: Algorithm 1 as written (``EXACT``, no offset-free estimate) with
#: PLAIN_TUNING's input weight, horizon and terminal weight, so the table compares models, not controllers (the
#: GNN's default controller is measured in docs/results/tracking.md).
COMPARED = {k: PLAIN_TUNING[k] for k in ("horizon", "r", "q_terminal")}


def run_case(model, shape, seconds, tuning, plan_every=20, radius_mm=40.0, period=10.0):
    """One closed-loop run of ``model``'s MPC on a fresh ``TrunkSim``; returns ``(summary, TrackingResult)``."""
    from gnnmpc_lite.sim.trunk import TrunkSim

    plant = TrunkSim()
    ref = make_reference(shape, radius_mm, period, seconds, plant.rest_state(), plant.dt)
    ctrl = controller_for(model, plant, ref, options=EXACT, **{**COMPARED, **tuning})
    res = run_tracking(plant, ctrl, ref, seconds, plan_every=plan_every)
    s = res.summary()
    s["cpu_median_ms"] = float(np.median(1e3 * res.timings["cpu"]))
    parts = res.error_parts()
    s.update(mean_xy_error_mm=parts["mean_xy_error_mm"], mean_z_error_mm=parts["mean_z_error_mm"])
    if not np.all(np.isfinite(res.x)):
        s["mean_error_mm"] = s["max_error_mm"] = float("inf")
    return s, res


def tune(model, seconds, log):
    """Grid :data:`GRID` on the circle; returns ``(best tuning, rows)``."""
    rows = []
    for point in GRID:
        q, rate = point["q_pos"], point["rate"]
        s, _ = run_case(model, "circle", seconds, point, plan_every=0)
        rows.append({"q_pos": q, "rate": rate, **s})
        log(f"    q_pos {q:8.0f}  rate {rate:4.1f}: circle mean {s['mean_error_mm']:7.2f} mm, "
            f"max {s['max_error_mm']:7.2f} mm, fails {s['qp_failures']}")
    best = min(rows, key=lambda r: (r["mean_error_mm"], r["qp_failures"]))
    return {"q_pos": best["q_pos"], "rate": best["rate"]}, rows


def plot(results, path):
    """Paper-style comparison: one column per model, circle (top) and figure-eight (bottom)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from gnnmpc_lite.io import atomic_open

    n = len(results)
    fig, axes = plt.subplots(2, n, figsize=(3.0 * n, 6.0), squeeze=False)
    for j, (label, rec) in enumerate(results.items()):
        for i, shape in enumerate(("circle", "figure8")):
            ax, res = axes[i, j], rec["runs"][shape]
            node = res.node
            for k, plan in sorted(res.plans.items()):
                ax.plot(1e3 * plan[:, 0], 1e3 * plan[:, 1], color="0.6", lw=2.5, alpha=0.4, zorder=1)
            ax.plot(1e3 * res.x[:, node, 0], 1e3 * res.x[:, node, 1], color="C0", lw=1.2, zorder=3)
            ax.plot(1e3 * res.x_ref[:, node, 0], 1e3 * res.x_ref[:, node, 1], "k--", lw=0.9, zorder=4)
            s = rec[shape]
            ax.set_title(f"{label}\n{s['mean_error_mm']:.2f} mm mean" if i == 0 else f"{s['mean_error_mm']:.2f} mm mean",
                         fontsize=9)
            ax.set_aspect("equal", adjustable="box")
            lim = 70
            ax.set_xlim(-lim, lim), ax.set_ylim(-lim, lim)
            ax.tick_params(labelsize=7)
    axes[0, 0].set_ylabel("circle: y [mm]")
    axes[1, 0].set_ylabel("figure-eight: y [mm]")
    fig.tight_layout()
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, dpi=90, format="png")
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    parser.add_argument("--data", type=Path, default=ROOT / "data", help="folder with the shipped model files")
    parser.add_argument("--eval", type=Path, default=ROOT / "data" / "trunk_eval.npz", help="held-out windows")
    parser.add_argument("--quick", action="store_true",
                        help="4 s per case, default weights, no grid (default: full runs with the weight grid)")
    parser.add_argument("--only", default=None,
                        help="only the models whose label contains this text (default: every model)")
    parser.add_argument("--no-grid", action="store_true", help="default weights for every model (no tuning runs)")
    parser.add_argument("--radius-mm", type=float, default=40.0, help="circle radius / half-width of the eight")
    parser.add_argument("--period", type=float, default=10.0, help="seconds per lap of the final runs")
    parser.add_argument("--json", type=Path, default=None, help="write every figure here (default: printed only)")
    parser.add_argument("--plot", type=Path, default=None,
                        help="write the comparison plot (PNG) here (default: no plot)")
    args = parser.parse_args(argv)
    log = lambda s: print(s, flush=True)  # noqa: E731
    models = [(label, args.data / f) for label, f in SHIPPED_MODELS if (args.data / f).is_file()]
    if args.only:
        models = [(lab, p) for lab, p in models if args.only.lower() in lab.lower()]
    if not models:
        raise SystemExit(f"no shipped model files in {args.data}")
    with blas_threads(1):
        gflops = dgemm_gflops()
    log(f"dgemm {gflops:.1f} GFLOP/s (one thread)")
    table = table_one([p for _, p in models], args.eval)
    log("Table I (open loop, 1 s, end effector)\n" + format_table(table))
    seconds, tune_s = (4.0, None) if args.quick else (10.0, 6.0)
    results = {}
    for (label, path), row in zip(models, table):
        model = load_any(path)
        log(f"{label}:")
        t0 = time.perf_counter()
        if tune_s is None or args.no_grid:
            best, grid = {}, []
        else:
            best, grid = tune(model, tune_s, log)
        rec = {"open_loop_mm": row["mean_mm"], "open_loop_std_mm": row["std_mm"], "tuning": best, "grid": grid,
               "runs": {}}
        for shape in ("circle", "figure8"):
            s, res = run_case(model, shape, seconds, best, radius_mm=args.radius_mm, period=args.period)
            rec[shape], rec["runs"][shape] = s, res
            log(f"    {shape:<8} mean {s['mean_error_mm']:7.2f}  xy {s['mean_xy_error_mm']:5.2f}  |z| "
                f"{s['mean_z_error_mm']:5.2f}  max {s['max_error_mm']:7.2f} mm  step median "
                f"{s['step_time_median_ms']:6.2f}  p95 {s['step_time_p95_ms']:6.2f} ms  fails {s['qp_failures']}")
        log(f"    ({time.perf_counter() - t0:.0f} s)")
        results[label] = rec
    if "Koopman" in results:  # the same QP condensed every step by the generic condenser (the paper's slow path)
        model = load_any(dict(models)["Koopman"])
        from gnnmpc_lite.sim.trunk import TrunkSim

        plant = TrunkSim()
        ref = make_reference("circle", 40.0, 10.0, 1.0, plant.rest_state(), plant.dt)
        res = run_tracking(plant, controller_for(model, plant, ref, options=EXACT, lifted_fast=False,
                                                 **{**COMPARED, **results["Koopman"]["tuning"]}),
                           ref, 1.0, settle_seconds=0.5, plan_every=0)
        st, cpu = 1e3 * res.timings["total"], 1e3 * res.timings["cpu"]
        results["Koopman"]["generic_step_ms"] = {"median": float(np.median(st)), "p95": float(np.percentile(st, 95)),
                                                 "cpu_median": float(np.median(cpu))}
        log(f"Koopman, generic per-step condensing in the lifted state (n_z = {model.nx}): step median "
            f"{np.median(st):.1f} ms, p95 {np.percentile(st, 95):.1f} ms, CPU median {np.median(cpu):.1f} ms")
    head = (f"{'model':<30}{'open loop mm':>14}{'circle mean':>12}{'max':>8}{'eight mean':>12}{'max':>8}"
            f"{'step med ms':>13}{'p95 ms':>9}{'cpu ms':>8}{'QP fails':>10}  tuning (q_pos, rate)")
    lines = [head, "-" * len(head)]
    for label, r in results.items():
        med = np.median([r[s]["step_time_median_ms"] for s in ("circle", "figure8")])
        p95 = max(r[s]["step_time_p95_ms"] for s in ("circle", "figure8"))
        fails = sum(r[s]["qp_failures"] for s in ("circle", "figure8"))
        cpu = np.median([r[s]["cpu_median_ms"] for s in ("circle", "figure8")])
        lines.append(f"{label:<30}{r['open_loop_mm']:>8.2f} +- {r['open_loop_std_mm']:<4.2f}"
                     f"{r['circle']['mean_error_mm']:>10.2f}{r['circle']['max_error_mm']:>8.2f}"
                     f"{r['figure8']['mean_error_mm']:>12.2f}{r['figure8']['max_error_mm']:>8.2f}{med:>13.2f}"
                     f"{p95:>9.2f}{cpu:>8.2f}{fails:>10}  {r['tuning'] or 'default'}")
    log("\n".join(lines))
    summary = {"dgemm_gflops": gflops, "seconds": seconds, "grid": GRID, "models": {}}
    if "GNN" in results and len(results) > 1:
        for shape in ("circle", "figure8"):
            base = {k: r[shape]["mean_error_mm"] for k, r in results.items() if k != "GNN"}
            best = min(base, key=base.get)
            gnn = results["GNN"][shape]["mean_error_mm"]
            imp = 100.0 * (base[best] - gnn) / base[best]
            summary[f"improvement_{shape}_pct"] = imp
            log(f"GNN-MPC vs best baseline on the {shape}: {gnn:.2f} mm vs {base[best]:.2f} mm ({best}): "
                f"{imp:+.1f} % (paper, hardware: at least 63.6 %)")
    for label, r in results.items():
        summary["models"][label] = {k: v for k, v in r.items() if k != "runs"}
    if args.json is not None:
        write_atomic(args.json, json.dumps(summary, indent=2, default=float) + "\n")
    if args.plot is not None:
        plot(results, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
