"""Full-body obstacle avoidance on the trunk, judged by MuJoCo: the paper's scenarios, the circle, 20 random ones.

Run ``python -m benchmarks.obstacles`` (or ``gnnmpc-lite bench obstacles``); ``--quick`` runs the paper's two
scenarios, the two circle cases shortened to 6 s and 5 random scenarios; ``--figures DIR`` writes the rendered
frames and clearance plots (PNG), ``--json PATH`` every summary.

Every obstacle is a MuJoCo sphere that collides with the trunk (``TrunkSim(obstacle_contact=True)``) and
moves along the path the controller predicts (:mod:`gnnmpc_lite.scenarios`). Groups:

1. the paper's two: reference = rest, a 15 mm sphere at 30 mm/s on a straight line through where the middle
   node (disc 14) rests, then through where the end effector rests (5 mm to the side);
2. the 40 mm circle through a static 12 mm sphere, and through a 15 mm sphere crossing the path at 20 mm/s;
3. 20 random scenarios (seed 0): radius 10-20 mm, speed 10-50 mm/s, aimed at a random node +-20 mm, from a
   random horizontal direction; reference = rest.

Per method (none / barrier / halfspace / both, :func:`gnnmpc_lite.avoidance.obstacle_avoidance` with the
defaults :data:`~gnnmpc_lite.avoidance.TRUNK_AVOIDANCE`): contact-free scenarios (MuJoCo reports no contact
between obstacle and trunk at any control step), largest penetration depth (mm), smallest body clearance
(mm), mean end-effector deviation from its reference (mm), the SQP-RTI step's median wall and thread-CPU
time (ms; the machine is shared, CPU is what an idle machine shows as wall time), and QP failures.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from benchmarks._timing import dgemm_gflops
from gnnmpc_lite.avoidance import METHODS
from gnnmpc_lite.io import load_model, write_atomic
from gnnmpc_lite.scenarios import (PLANTS, circle_scenarios, paper_scenarios, random_scenarios, run_scenario)

ROOT = Path(__file__).resolve().parents[1]


def table(results: dict, methods) -> list[dict]:
    """Per method: the group's figures over its scenarios (``results[method]`` = list of ScenarioResult)."""
    rows = []
    for m in methods:
        s = [r.summary() for r in results[m]]
        cpu = np.concatenate([r.timings["cpu"] for r in results[m]])
        wall = np.concatenate([r.timings["total"] for r in results[m]])
        rows.append(dict(method=m, n=len(s), contact_free=sum(x["contact_free"] for x in s),
                         max_penetration_mm=max(x["max_penetration_mm"] for x in s),
                         min_body_clearance_mm=min(x["min_body_clearance_mm"] for x in s),
                         mean_ee_deviation_mm=float(np.mean([x["mean_ee_deviation_mm"] for x in s])),
                         step_median_ms=float(np.median(1e3 * wall)), cpu_median_ms=float(np.median(1e3 * cpu)),
                         qp_failures=int(sum(x["qp_failures"] for x in s))))
    return rows


def print_table(title: str, rows) -> None:
    print(f"\n{title}")
    head = (f"{'method':<10}{'contact-free':>14}{'max pen mm':>12}{'min clear mm':>14}{'EE dev mm':>11}"
            f"{'step ms':>9}{'cpu ms':>8}{'QP fails':>10}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['method']:<10}{r['contact_free']:>9d} / {r['n']:<2d}{r['max_penetration_mm']:>12.1f}"
              f"{r['min_body_clearance_mm']:>14.1f}{r['mean_ee_deviation_mm']:>11.2f}{r['step_median_ms']:>9.1f}"
              f"{r['cpu_median_ms']:>8.1f}{r['qp_failures']:>10d}", flush=True)


def figures(results: dict, methods, folder: Path, stem: str) -> None:
    """Clearance vs time per node for every method (one row), and the rendered frames (if any)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from gnnmpc_lite.io import atomic_open

    folder.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(methods), figsize=(3.6 * len(methods), 3.0), sharey=True)
    for ax, m in zip(np.atleast_1d(axes), methods):
        r = results[m]
        r.plot_clearance(ax, label=f"{m}: {'no contact' if r.record.contact_free else 'CONTACT'}")
    np.atleast_1d(axes)[0].legend(fontsize=7, loc="upper right")
    fig.suptitle(results[methods[0]].scenario.name, fontsize=10)
    fig.tight_layout()
    with atomic_open(folder / f"{stem}_clearance.png", "wb") as fh:
        fig.savefig(fh, dpi=110, format="png")
    plt.close(fig)
    shown = [m for m in methods if results[m].frames]
    if shown:
        times = sorted(results[shown[0]].frames)
        fig, axes = plt.subplots(len(shown), len(times), figsize=(2.6 * len(times), 2.2 * len(shown)), squeeze=False)
        for a, m in enumerate(shown):
            for b, t in enumerate(times):
                ax = axes[a, b]
                ax.imshow(results[m].frames[t])
                ax.set_xticks([])
                ax.set_yticks([])
                if a == 0:
                    ax.set_title(f"t = {t:.1f} s", fontsize=9)
                if b == 0:
                    ax.set_ylabel(m, fontsize=9)
        fig.tight_layout()
        with atomic_open(folder / f"{stem}_frames.png", "wb") as fh:
            fig.savefig(fh, dpi=100, format="png")
        plt.close(fig)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="paper scenarios, circle cases of 6 s, 5 random scenarios")
    ap.add_argument("--model", type=Path, default=ROOT / "data" / "trunk_gnn.npz", help="trained GNN model (.npz)")
    ap.add_argument("--methods", default=",".join(METHODS), help="comma-separated subset of " + ", ".join(METHODS))
    ap.add_argument("--n-random", type=int, default=None, help="number of random scenarios (default 20, quick 5)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random scenarios")
    ap.add_argument("--groups", default="1,2,3", help="comma-separated scenario groups to run (1 paper, 2 circle, 3 random)")
    ap.add_argument("--figures", type=Path, default=None, help="folder for frames and clearance plots (PNG)")
    ap.add_argument("--json", type=Path, default=None, help="write every summary and table to this JSON file")
    args = ap.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise SystemExit(f"unknown method(s) {bad}; choose from {METHODS}")
    if not args.model.is_file():
        raise SystemExit(f"model file not found: {args.model}")
    model = load_model(args.model)
    print(f"model {args.model.name}, N = 20 at 100 Hz; dgemm {dgemm_gflops(n=500, repeats=3):.1f} GFLOP/s on this run")
    rest_pose = PLANTS.get(1)[0].rest_state()
    n_random = args.n_random if args.n_random is not None else (5 if args.quick else 20)
    groups = [("1. paper scenarios", paper_scenarios(rest_pose)),
              ("2. circle", circle_scenarios(rest_pose, seconds=6.0 if args.quick else 12.0)),
              (f"3. random (seed {args.seed})", random_scenarios(rest_pose, n_random, args.seed))]
    chosen = {int(g) for g in args.groups.split(",") if g}
    groups = [g for g in groups if int(g[0][0]) in chosen]
    out = {"methods": methods, "groups": {}}
    start = time.perf_counter()
    for title, scenarios in groups:
        results = {m: [] for m in methods}
        per = []
        for j, sc in enumerate(scenarios):
            frames_at = ()
            if args.figures is not None and title.startswith("1."):
                frames_at = np.linspace(0.25, 0.75, 3) * sc.seconds
            by_method = {}
            for m in methods:
                r = run_scenario(model, sc, m, frames_at=frames_at)
                results[m].append(r)
                by_method[m] = r
                per.append(dict(scenario=sc.name, method=m, **r.summary()))
            flags = " ".join(f"{m}:{'ok' if by_method[m].record.contact_free else 'CONTACT'}" for m in methods)
            print(f"  [{time.perf_counter() - start:6.0f} s] {sc.name}: {flags}", flush=True)
            if args.figures is not None and not title.startswith("3."):
                figures(by_method, methods, args.figures, f"obstacles_{title[0]}_{j}")
        rows = table(results, methods)
        print_table(title, rows)
        out["groups"][title] = {"table": rows, "runs": per}
    if groups and title.startswith("3."):
        free = {sc.name for sc in scenarios if any(r.record.contact_free for m in methods for r in results[m]
                                                    if r.scenario is sc)}
        print(f"\nrandom scenarios contact-free with at least one method: {len(free)} / {len(scenarios)}")
        out["random_free_with_some_method"] = len(free)
    if args.json is not None:
        write_atomic(args.json, json.dumps(out, indent=2) + "\n")
    return out


if __name__ == "__main__":
    main()
