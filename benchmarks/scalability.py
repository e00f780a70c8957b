"""Scalability in closed loop, M = 1 to 1000 nodes, frozen vs full sensitivities (the paper's figure).

For every M: the local trunk family's member with M discs, every disc a node, simulated in MuJoCo at every size
(:mod:`gnnmpc_lite.sim.local_family`: free discs, O(M) per step), and the shipped family model
``data/local_trunk_gnn.npz`` (trained on members with M <= 30 only) moved onto the member with
``GNNDynamics.on_graph`` (its chain, node attributes and rest states). N = 20 at 100 Hz,
:data:`gnnmpc_lite.control.tracking.TRUNK_TUNING` with the position weight scaled to the circle (``q_pos (20 mm / radius)^2``)
plus every node's velocity lightly weighted (``q_vel_total / M`` each), and a box on the end effector's position
(``1.75 radius`` around its rest, the paper's state constraint). The end effector follows a circle of radius
:func:`member_radius` (0.4 of the member's measured reach; the family's physics is local, so the reach is the same
from M = 30 on), period 4 s, in the horizontal plane the bent tip sweeps (:func:`member_rise`: the slanted end
pieces lift the tip quadratically in the input, so the rest height itself is out of reach); ``settle`` control steps, then ``steps`` timed ones. Both modes run on the same
problem: ``sensitivities="frozen"`` (one stage of Jacobians, Toeplitz condensing) and ``"full"`` (every stage
linearized, generic condenser), each with the controller's default for the problem
(:func:`~gnnmpc_lite.control.options.options_for`: ``EXACT`` below 30 nodes, the levers of ``FAST`` from 30 on).

Recorded per (M, mode): median and p95 of each stage of the controller (rollout, linearize, condense, QP,
total: wall time of ``SQPRTIController.timings``, the controller only, not the plant), the median thread CPU
time of the whole step, the end-effector error (mean and as a fraction of the radius), QP failures, MuJoCo's
time per control step, and, on the frozen run's last problem, the Toeplitz and the generic condenser timed side
by side (thread CPU time, same ``lin`` and OCP). Full mode's rollout is part of its ``linearize`` (one forward
sweep), so its rollout is 0.

Run ``python -m benchmarks.scalability`` (``--quick``: M up to 100, fewer steps; ``--csv``, ``--plot``,
``--from-csv`` to redraw a stored run).
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from gnnmpc_lite.control.member import Q_VEL_TOTAL, RADIUS_FRACTION, member_controller
from gnnmpc_lite.control.member import member_radius as library_radius
from gnnmpc_lite.control.options import options_for
from gnnmpc_lite.sim.workspace import member_reach, member_rise
from gnnmpc_lite.timing import dgemm_gflops

FULL_SIZES = (1, 3, 10, 30, 100, 300, 1000)
QUICK_SIZES = (1, 3, 10, 30, 100)
MODES = ("frozen", "full")
STAGES = (("rollout", "shift"), ("linearize", "linearize"), ("condense", "condense"), ("QP", "solve"),
          ("total", "total"))
REAL_TIME_MS = 10.0
PERIOD_S = 4.0


def transferred_model(M: int, path=None):
    """The family GNN of ``path`` (default the shipped ``data/local_trunk_gnn.npz``) on the ``M``-disc member."""
    from gnnmpc_lite.sim.local_family import family_model

    return family_model(M, path)


def member_radius(M: int) -> float:
    """The circle's radius on the ``M``-disc member: ``RADIUS_FRACTION`` of :func:`member_reach`."""
    return library_radius(M, RADIUS_FRACTION)


def make_controller(model, plant, ref, options, radius: float, q_vel_total: float = Q_VEL_TOTAL):
    """The SQP-RTI controller of the module docstring (``TRUNK_TUNING`` scaled to the circle, light velocity
    weights, EE box) with ``options`` (an :class:`~gnnmpc_lite.control.options.RTIOptions`):
    :func:`gnnmpc_lite.control.member.member_controller`."""
    return member_controller(model, plant, ref, options, radius, q_vel_total=q_vel_total)


def condense_side_by_side(ctrl, repeats: int = 5) -> tuple[float, float]:
    """Thread CPU seconds (medians) of the Toeplitz and the generic condenser on the controller's last problem."""
    from gnnmpc_lite.condensing import Condenser

    lin, ocp, x0 = ctrl.last_lin, ctrl.last_ocp, ctrl.last_x0
    cond = Condenser(lin.graph, ocp)
    out = []
    for data in (lin, lin.time_varying()):
        cond.update(data, ocp.x_ref, x0, ocp.u_prev, ocp.node_rows, ocp.cost_terms)
        times = []
        for _ in range(repeats):
            if cond.toeplitz is not None:  # the same A, B every repeat: time the whole condensing, not the memo
                cond.toeplitz.memo = None
            t0 = time.thread_time()
            cond.update(data, ocp.x_ref, x0, ocp.u_prev, ocp.node_rows, ocp.cost_terms)
            times.append(time.thread_time() - t0)
        out.append(float(np.median(times)))
    return out[0], out[1]


def run_size(M: int, mode: str, steps: int, settle: int, model_path=None, radius=None, rise=None) -> dict:
    """One closed loop of ``settle + steps`` control steps on the MuJoCo member; the row for ``(M, mode)``."""
    from gnnmpc_lite.control.references import circle
    from gnnmpc_lite.sim.local_family import local_trunk
    from gnnmpc_lite.control.tracking import run_tracking

    model = transferred_model(M, model_path)
    plant = local_trunk(M)
    dt = plant.dt
    radius = member_radius(M) if radius is None else radius
    rise = member_rise(M, radius) if rise is None else rise
    center = plant.rest_state()[-1, :3] + np.array([0.0, 0.0, rise])  # the plane the bent tip sweeps (member_rise)
    ref = circle(radius, PERIOD_S, center, rest_pose=plant.rest_state(), seconds=steps * dt, dt=dt, arc=False)
    ctrl = make_controller(model, plant, ref, options_for(model).replace(sensitivities=mode), radius)
    step, plant_s = plant.step, []

    def timed_step(u):
        t0 = time.perf_counter()
        out = step(u)
        plant_s.append(time.perf_counter() - t0)
        return out

    plant.step = timed_step
    res = run_tracking(plant, ctrl, ref, steps * dt, settle_seconds=settle * dt, plan_every=0)
    row = dict(M=M, mode=mode, plant="mujoco", steps=steps, radius_mm=1e3 * radius, rise_um=1e6 * rise)
    tim = {k: 1e3 * np.asarray(v)[-steps:] for k, v in res.timings.items()}
    for name, key in STAGES:
        row[f"{name}_ms"] = float(np.median(tim[key]))
        row[f"{name}_p95_ms"] = float(np.percentile(tim[key], 95))
    row["cpu_ms"] = float(np.median(tim["cpu"]))
    s = res.summary()
    row["ee_mean_mm"], row["ee_max_mm"] = s["mean_error_mm"], s["max_error_mm"]
    row["qp_failures"] = s["qp_failures"]
    row["ee_mean_frac"] = row["ee_mean_mm"] / row["radius_mm"]
    row["mujoco_ms"] = 1e3 * float(np.median(plant_s))
    row["toeplitz_ms"] = row["generic_ms"] = math.nan
    if mode == "frozen":
        t_fast, t_gen = condense_side_by_side(ctrl, repeats=3 if M >= 300 else 5)
        row["toeplitz_ms"], row["generic_ms"] = 1e3 * t_fast, 1e3 * t_gen
    return row


def run(sizes=FULL_SIZES, steps: int = 100, settle: int = 50, modes=MODES, progress=None, model_path=None) -> list[dict]:
    """Every ``(M, mode)`` of ``sizes x modes``; one row each (see :func:`run_size`; ``model_path`` its model)."""
    rows, radii = [], {}
    for M in sizes:
        for mode in modes:
            t0 = time.perf_counter()
            if min(M, 30) not in radii:
                radius = member_radius(M)
                radii[min(M, 30)] = radius, member_rise(M, radius)
            rows.append(run_size(M, mode, steps, settle, model_path, *radii[min(M, 30)]))
            if progress is not None:
                r = rows[-1]
                progress(f"M={M:5d} {mode:>6} ({r['plant']}): total {r['total_ms']:.2f} ms, condense "
                         f"{r['condense_ms']:.2f} ms, EE {r['ee_mean_mm']:.3f} mm ({100 * r['ee_mean_frac']:.1f} % of "
                         f"the radius), {r['qp_failures']} QP failures, MuJoCo {r['mujoco_ms']:.1f} ms/step "
                         f"[{time.perf_counter() - t0:.0f} s]")
    return rows


def slope(rows, mode: str, key: str, m0: int = 100, m1: int = 1000) -> float:
    """Log-log slope of ``key`` between ``M = m0`` and ``m1`` in ``mode`` (NaN if a size is missing)."""
    by = {r["M"]: r[key] for r in rows if r["mode"] == mode}
    if m0 not in by or m1 not in by:
        return math.nan
    return math.log(by[m1] / by[m0]) / math.log(m1 / m0)


def frontier(rows, mode: str, key: str = "total_ms", limit: float = REAL_TIME_MS):
    """Largest M whose median ``key`` is at most ``limit`` ms (``None`` if none), and the next size's row."""
    mine = sorted((r for r in rows if r["mode"] == mode), key=lambda r: r["M"])
    best, nxt = None, None
    for r in mine:
        if r[key] <= limit and nxt is None:
            best = r["M"]
        elif nxt is None:
            nxt = r
    return best, nxt


def print_table(rows, gflops: float | None = None) -> None:
    print("median [p95] wall time of each stage in ms (controller only), thread CPU of the step, EE error")
    print(f"{'M':>5} {'mode':>6} {'plant':>6}" + "".join(f"{n:>16}" for n, _ in STAGES)
          + f"{'cpu':>8}{'EE mm':>8}{'EE/r':>7}{'fail':>5}{'MuJoCo':>8}")
    for r in rows:
        cells = "".join(f"{r[f'{n}_ms']:>8.2f} [{r[f'{n}_p95_ms']:>5.1f}]" for n, _ in STAGES)
        print(f"{r['M']:>5} {r['mode']:>6} {r['plant']:>6}{cells}{r['cpu_ms']:>8.2f}{r['ee_mean_mm']:>8.3f}"
              f"{100 * r['ee_mean_frac']:>6.1f}%{r['qp_failures']:>5}{r['mujoco_ms']:>8.1f}")
    print("condensing the frozen run's last problem (thread CPU, ms): Toeplitz vs generic")
    for r in rows:
        if r["mode"] == "frozen":
            ratio = r["generic_ms"] / r["toeplitz_ms"]
            print(f"{r['M']:>5} {r['toeplitz_ms']:>9.3f} {r['generic_ms']:>9.3f}  {ratio:>6.1f}x")
    if gflops:
        print(f"dgemm on this machine during the run: {gflops:.1f} GFLOP/s")


def check_targets(rows, gflops: float) -> list[str]:
    """The targets as printable lines (measured value, target, met or missed)."""
    lines = []

    def line(text, value, ok):
        lines.append(f"{'met   ' if ok else 'MISSED'} {text}: {value}")

    for r in rows:
        if r["mode"] == "frozen" and r["M"] in (100, 1000):
            line(f"closed loop on MuJoCo at M={r['M']} (frozen): EE mean error <= 5 % of the radius, 0 QP failures",
                 f"{100 * r['ee_mean_frac']:.1f} % of {r['radius_mm']:.2f} mm, {r['qp_failures']} failures in "
                 f"{r['steps']} steps; MuJoCo {r['mujoco_ms']:.0f} ms per 10 ms step",
                 r["ee_mean_frac"] <= 0.05 and r["qp_failures"] == 0)
    big = {r["M"]: r for r in rows if r["mode"] == "frozen"}
    top = max(big) if big else None
    if top is not None:
        r = big[top]
        ratio = r["generic_ms"] / r["toeplitz_ms"]
        line(f"Toeplitz condense >= 10x faster than generic at M={top}", f"{ratio:.1f}x "
             f"({r['toeplitz_ms']:.2f} vs {r['generic_ms']:.2f} ms CPU)", ratio >= 10)
    for mode, key in (("frozen", "toeplitz_ms"), ("full", "generic_ms")):
        s = slope(rows, "frozen", key)  # thread CPU on the same problems: robust when other jobs share the cores
        w = slope(rows, mode, "condense_ms")
        if math.isfinite(s):
            line(f"condense log-log slope <= 1.1 between M=100 and 1000 ({mode}: {key[:-3]}, thread CPU)",
                 f"{s:.2f} (closed-loop wall medians: {w:.2f})", s <= 1.1)
    for mode in MODES:
        for key, what in (("total_ms", "wall"), ("cpu_ms", "thread CPU")):
            best, nxt = frontier(rows, mode, key)
            limit = ""
            if nxt is not None:
                name = max((n for n, _ in STAGES[:-1]), key=lambda n: nxt[f"{n}_ms"])
                limit = f"; at M={nxt['M']}: {nxt[key]:.1f} ms, largest stage {name} {nxt[f'{name}_ms']:.1f} ms"
            text = f"real-time frontier ({mode}, median {what} step <= {REAL_TIME_MS:.0f} ms"
            if mode == "frozen":
                line(text + ", goal M >= 100)", f"M = {best}{limit}", best is not None and best >= 100)
            else:
                lines.append(f"info   {text}): M = {best}{limit}")
    budget = 1e3 / gflops if gflops and math.isfinite(gflops) else math.nan
    for r in rows:
        if r["M"] == 1000:
            line(f"M=1000 ({r['mode']}) median period (thread CPU) <= the budget, 1 GFLOP of dgemm ({budget:.1f} ms)",
                 f"{r['cpu_ms']:.2f} ms", r["cpu_ms"] <= budget)
    lines.append(f"       dgemm {gflops:.1f} GFLOP/s; 1-min load average {os.getloadavg()[0]:.2f} on "
                 f"{os.cpu_count()} CPUs (wall times inflate when the load exceeds the CPUs; CPU times do not)")
    return lines


def write_csv(rows, path) -> None:
    from gnnmpc_lite.io import atomic_open

    keys = list(rows[0])
    with atomic_open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k]) for k in keys})


def read_csv(path) -> list[dict]:
    """Rows written by :func:`write_csv` (numbers back as int/float)."""
    def value(v):
        for kind in (int, float):
            try:
                return kind(v)
            except ValueError:
                pass
        return v

    with open(path, newline="") as fh:
        return [{k: value(v) for k, v in r.items()} for r in csv.DictReader(fh)]


def plot(rows, path=None):
    """The paper's scalability figure: log-log stage times against M, one panel per mode."""
    import matplotlib

    if path is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, mode in zip(axes, MODES):
        mine = sorted((r for r in rows if r["mode"] == mode), key=lambda r: r["M"])
        M = np.array([r["M"] for r in mine], float)
        for (name, _), style, color in zip(STAGES, ("o-", "s-", "^-", "v-", "*-"), ("C0", "C1", "C2", "C3", "k")):
            y = np.array([r[f"{name}_ms"] for r in mine])
            ok = y > 0  # full mode's rollout is inside its linearize: no line, but a legend entry that says so
            if ok.any():
                ax.loglog(M[ok], y[ok], style, color=color, ms=4,
                          label=name + (" (incl. rollout)" if name == "linearize" and mode == "full" else ""))
            else:
                ax.plot([], [], style, color=color, ms=4, label=f"{name} (inside linearize)")
        if mode == "frozen":
            gen = np.array([r["generic_ms"] for r in mine])
            ax.loglog(M, gen, "^:", color="C2", alpha=0.6, ms=3, label="generic condense (same problem, CPU)")
        ax.axhline(REAL_TIME_MS, color="r", lw=0.8, ls="--", label="10 ms (100 Hz)")
        ax.loglog(M, 0.01 * M, ":", color="gray", label="slope 1")
        ax.set_title(f"{mode} sensitivities" + (" (Toeplitz condensing)" if mode == "frozen" else ""))
        ax.set_xlabel("number of nodes M")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("median wall time per control step [ms]")
    for ax in axes:
        ax.legend(fontsize=7)
    fig.tight_layout()
    if path is not None:
        from gnnmpc_lite.io import atomic_open

        with atomic_open(path, "wb") as fh:
            fig.savefig(fh, dpi=120, format=Path(path).suffix[1:] or "png")
    return fig


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=f"M in {QUICK_SIZES}, 30 steps after 20 settle steps")
    parser.add_argument("--sizes", type=int, nargs="+", default=None, help="node counts M (default: all of them)")
    parser.add_argument("--steps", type=int, default=None, help="timed control steps per run (default 100)")
    parser.add_argument("--settle", type=int, default=None, help="control steps before timing (default 50)")
    parser.add_argument("--model", type=Path, default=None,
                        help="family GNN moved onto each member (default the shipped data/local_trunk_gnn.npz)")
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES,
                        help="sensitivity modes (default: frozen full)")
    parser.add_argument("--from-csv", type=Path, default=None,
                        help="do not run: print the table and targets (and --plot) of an earlier --csv file")
    parser.add_argument("--csv", type=Path, default=None, help="write the table as CSV")
    parser.add_argument("--plot", type=Path, default=None, help="write the log-log figure (PNG)")
    args = parser.parse_args(argv)
    sizes, steps, settle = (QUICK_SIZES, 30, 20) if args.quick else (FULL_SIZES, 100, 50)
    sizes = tuple(args.sizes) if args.sizes else sizes
    steps = args.steps or steps
    settle = args.settle if args.settle is not None else settle
    if args.from_csv is not None:
        rows = read_csv(args.from_csv)
        if not rows:
            raise SystemExit(f"{args.from_csv}: no rows (expected a CSV written by --csv)")
        print_table(rows)
        for text in check_targets(rows, float(rows[0].get("dgemm_gflops", math.nan))):
            print(text)
        if args.plot:
            plot(rows, args.plot)
        return 0
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):  # the control loop's setting (tracking.blas_threads)
        gflops = dgemm_gflops()
        rows = run(sizes, steps, settle, tuple(args.modes), progress=lambda s: print(s, file=sys.stderr, flush=True),
                   model_path=args.model)
        gflops = max(gflops, dgemm_gflops())
    for r in rows:
        r["dgemm_gflops"] = gflops
    print(f"single-threaded BLAS; model {args.model or 'data/local_trunk_gnn.npz'}; MuJoCo plant at every M; N = 20, "
          f"nu = 6, {steps} timed steps "
          f"after {settle}")
    print_table(rows, gflops)
    for text in check_targets(rows, gflops):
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
