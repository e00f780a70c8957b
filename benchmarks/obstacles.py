"""Full-body obstacle avoidance on the trunk, judged by MuJoCo: the paper's scenarios, the circle, 20 random ones.

Run ``python -m benchmarks.obstacles`` (or ``gnnmpc-lite bench obstacles``); ``--quick`` runs the paper's two
scenarios, the two circle cases shortened to 6 s and 5 random scenarios; ``--figures DIR`` writes the rendered
frames and clearance plots (PNG), ``--json PATH`` every summary (notebook 06 loads it).

Every obstacle is a MuJoCo sphere that collides with the trunk (``TrunkSim(obstacle_contact=True)``) and
moves along the path the controller predicts (:mod:`gnnmpc_lite.obstacles.closed_loop`). Groups:

1. the paper's two: reference = rest, a 15 mm sphere at 30 mm/s on a straight line through where the middle
   node (disc 14) rests, then through where the end effector rests (5 mm to the side);
2. the 40 mm circle through a static 12 mm sphere, and through a 15 mm sphere crossing the path at 20 mm/s;
3. 20 random scenarios per seed (``--seeds``, default 0 and 1): radius 10-20 mm, speed 10-50 mm/s, aimed at a
   random node +-20 mm, from a random horizontal direction; reference = rest. Each line gives the
   reachability analysis (:mod:`gnnmpc_lite.obstacles.reachability`): the path's height and lateral distance from the
   axis, the sideways room it needs and the room the body has there;
4. the body between the nodes (:func:`~gnnmpc_lite.obstacles.closed_loop.body_scenarios`): two crossings at mid-height
   between node 2 and the end effector, one nearly head-on at node 2, with the barrier on the node points
   alone (``barrier-nodes``, the paper's terms) beside the barrier on the body;
5. many obstacles: the controller step with one sphere (through the end effector) against the same sphere
   plus 49 static ones around the trunk, in the same run (median thread-CPU ms per step, and the ratio).

Per method (none / barrier / halfspace / both, :func:`gnnmpc_lite.obstacles.avoidance.obstacle_avoidance` with the
defaults :data:`~gnnmpc_lite.obstacles.avoidance.TRUNK_AVOIDANCE`): contact-free scenarios (MuJoCo reports no contact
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

from gnnmpc_lite.cli.provenance import provenance
from gnnmpc_lite.timing import dgemm_gflops
from gnnmpc_lite.obstacles.avoidance import METHODS
from gnnmpc_lite.io import load_model, write_atomic
from gnnmpc_lite.obstacles import Obstacle
from gnnmpc_lite.obstacles.reachability import crossing_need, node_reach, reach_at
from gnnmpc_lite.obstacles.closed_loop import (
    BODY_RADIUS,
    PLANTS,
    Scenario,
    body_scenarios,
    circle_scenarios,
    paper_scenarios,
    random_scenarios,
    run_scenario,
)

#: Method variants beyond :data:`METHODS`: name -> (method, avoidance parameters).
VARIANTS = {"barrier-nodes": ("barrier", dict(body="nodes", lookahead=0.0)),
            "barrier-look3": ("barrier", dict(lookahead=3.0))}

ROOT = Path(__file__).resolve().parents[1]


def run(model, sc, m, **kw):
    """``run_scenario`` for a method or a variant of :data:`VARIANTS`."""
    method, params = VARIANTS.get(m, (m, {}))
    return run_scenario(model, sc, method, **params, **kw)


def many_obstacles(model, seconds: float, n_many: int = 50, seed: int = 0) -> dict:
    """Group 5 (module docstring): median controller CPU time per step, one sphere vs ``n_many``, same run."""
    rest_pose = PLANTS.get(1)[0].rest_state()
    sc = paper_scenarios(rest_pose, speed=0.05)[1]
    rng = np.random.default_rng(seed)
    others = []
    for _ in range(n_many - 1):  # static spheres 90 to 250 mm from the axis, at the trunk's heights
        a, rho = rng.uniform(0, 2 * np.pi), rng.uniform(0.09, 0.25)
        others.append(Obstacle([rho * np.cos(a), rho * np.sin(a), rng.uniform(-0.33, -0.02)], rng.uniform(0.01, 0.02)))
    many = Scenario(f"{sc.name} + {n_many - 1} static", sc.obstacles + tuple(others), min(seconds, sc.seconds))
    one = Scenario(sc.name, sc.obstacles, min(seconds, sc.seconds))
    out = {}
    for name, scen in (("one", one), ("many", many)):
        r = run_scenario(model, scen, "barrier")
        out[name] = dict(K=len(scen.obstacles), cpu_median_ms=float(np.median(1e3 * r.timings["cpu"])),
                         wall_median_ms=float(np.median(1e3 * r.timings["total"])),
                         contact_free=r.record.contact_free, qp_failures=int(r.qp_failures))
    out["ratio"] = out["many"]["cpu_median_ms"] / out["one"]["cpu_median_ms"]
    return out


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
    ap.add_argument("--methods", default=",".join(METHODS),
                    help="comma-separated subset of " + ", ".join(METHODS + tuple(VARIANTS)) + " (default: the four)")
    ap.add_argument("--n-random", type=int, default=None, help="number of random scenarios per seed (default 20, quick 5)")
    ap.add_argument("--seeds", default="0,1", help="comma-separated seeds of the random scenarios (default 0,1)")
    ap.add_argument("--groups", default="1,2,3,4,5",
                    help="comma-separated groups (1 paper, 2 circle, 3 random, 4 body, 5 many obstacles; default all)")
    ap.add_argument("--figures", type=Path, default=None, help="folder for frames and clearance plots (PNG)")
    ap.add_argument("--json", type=Path, default=None, help="write every summary and table to this JSON file")
    args = ap.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    bad = [m for m in methods if m not in METHODS and m not in VARIANTS]
    if bad:
        raise SystemExit(f"unknown method(s) {bad}; choose from {METHODS + tuple(VARIANTS)}")
    if not args.model.is_file():
        raise SystemExit(f"model file not found: {args.model}")
    for path in (args.json, args.figures):  # check the outputs before the long work
        folder = None if path is None else (path if path is args.figures else path.parent)
        if folder is not None and folder.exists() and not folder.is_dir():
            raise SystemExit(f"not a folder: {folder}")
        if folder is not None and not folder.exists() and not folder.parent.is_dir():
            raise SystemExit(f"cannot create {folder}: {folder.parent} is not a folder")
    model = load_model(args.model)
    gflops = dgemm_gflops()
    print(f"model {args.model.name}, N = 20 at 100 Hz; dgemm {gflops:.1f} GFLOP/s on this run")
    plant = PLANTS.get(1)[0]
    rest_pose = plant.rest_state()
    n_random = args.n_random if args.n_random is not None else (5 if args.quick else 20)
    chosen = {int(g) for g in args.groups.split(",") if g}
    seeds = [int(v) for v in args.seeds.split(",") if v]
    groups = [("1. paper scenarios", paper_scenarios(rest_pose)),
              ("2. circle", circle_scenarios(rest_pose, seconds=6.0 if args.quick else 12.0))]
    groups += [(f"3. random (seed {seed})", random_scenarios(rest_pose, n_random, seed)) for seed in seeds]
    groups += [("4. body between the nodes", body_scenarios(rest_pose))]
    groups = [g for g in groups if int(g[0][0]) in chosen]
    out = {"command": "python -m benchmarks.obstacles " + " ".join(argv if argv is not None else __import__("sys").argv[1:]),
           "dgemm_gflops": None, "methods": methods, "groups": {}}
    reach = node_reach(plant) if chosen & {3, 4} else None
    if reach is not None:
        print("node reach (mm, smallest over 4 input directions): " + ", ".join(f"{1e3 * r:.0f}" for r in reach))
        out["node_reach_mm"] = (1e3 * reach).tolist()
    start = time.perf_counter()
    for title, scenarios in groups:
        results = {m: [] for m in methods}
        per = []
        for j, sc in enumerate(scenarios):
            frames_at = ()
            if args.figures is not None and title.startswith("1."):
                frames_at = np.linspace(0.25, 0.75, 3) * sc.seconds
            by_method = {}
            info = {}
            if reach is not None and title[0] in "34" and len(sc.obstacles) == 1:
                z, d, need = crossing_need(sc.obstacles[0], rest_pose, BODY_RADIUS)
                room = float(reach_at(z, rest_pose, reach, plant.base_position))
                info = dict(z_mm=1e3 * z, lateral_mm=1e3 * d, need_mm=1e3 * need, reach_mm=1e3 * room,
                            within_reach=bool(need <= room))
            for m in methods:
                r = run(model, sc, m, frames_at=frames_at)
                results[m].append(r)
                by_method[m] = r
                per.append(dict(scenario=sc.name, method=m, **info, **r.summary()))
            flags = " ".join(f"{m}:{'ok' if by_method[m].record.contact_free else 'CONTACT %.1f' % (1e3 * by_method[m].record.penetration.max())}"
                             for m in methods)
            where = (f" [z {info['z_mm']:.0f} mm, need {info['need_mm']:.0f} mm, reach {info['reach_mm']:.0f} mm: "
                     f"{'within' if info['within_reach'] else 'BEYOND'}]" if info else "")
            print(f"  [{time.perf_counter() - start:6.0f} s] {sc.name}{where}: {flags}", flush=True)
            if args.figures is not None and not title.startswith("3."):
                figures(by_method, methods, args.figures, f"obstacles_{title[0]}_{j}")
        rows = table(results, methods)
        print_table(title, rows)
        if title[0] in "34" and reach is not None:
            within = [p for p in per if p.get("within_reach")]
            for m in methods:
                ok = sum(p["contact_free"] for p in within if p["method"] == m)
                print(f"  {m}: contact-free in {ok} of the {len(within) // len(methods)} crossings within reach")
        out["groups"][title] = {"table": rows, "runs": per}
        if args.json is not None:  # after every group, so a long run keeps what it has
            write_atomic(args.json, json.dumps(dict(out, dgemm_gflops=gflops), indent=2) + "\n")
    out["dgemm_gflops"] = gflops
    out["provenance"] = provenance(dgemm_gflops=gflops, command=out["command"])
    if 5 in chosen:
        many = many_obstacles(model, 2.0 if args.quick else 3.0)
        print(f"\n5. many obstacles (barrier, same run): {many['one']['K']} sphere {many['one']['cpu_median_ms']:.2f} ms, "
              f"{many['many']['K']} spheres {many['many']['cpu_median_ms']:.2f} ms CPU per step: ratio "
              f"{many['ratio']:.2f} (target <= 2); contact-free {many['one']['contact_free']} / "
              f"{many['many']['contact_free']}, QP failures {many['one']['qp_failures']} / {many['many']['qp_failures']}")
        out["many_obstacles"] = many
    if args.json is not None:
        write_atomic(args.json, json.dumps(out, indent=2) + "\n")
    return out


if __name__ == "__main__":
    main()
