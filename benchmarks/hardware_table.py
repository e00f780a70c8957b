"""Table II on the hardware-like trunk: every model trained through the robot interface, tracking with and without offset-free MPC.

Run ``python -m benchmarks.hardware_table`` (or ``gnnmpc-lite bench hardware_table``). One command, every stage
cached in ``--work`` (default ``out/hardware``, git-ignored; delete a file to redo its stage):

1. data: ``gnnmpc-lite collect --plant hil`` (the ``hil`` profile, :mod:`gnnmpc_lite.hardware.profile`, through
   ``TrunkRobot``, the fake XM540 bus, MuJoCo and the faulty mocap with its outlier gate): ``--n-traj``
   trajectories of ``--traj-seconds`` s (seed 1000 + i) of the inputs the paper found best for each model
   (``--excitation per-kind``, the default, :data:`PER_KIND`: random walks for the node models and Koopman,
   quasi-periodic inputs for SSM; ``mixed`` one set of both kinds for all, or one kind, as ``collect --kind``), plus
   4 held-out trajectories of mixed inputs (seed 5000 + i);
2. models, each selected by a grid on the same validation split (the mean 1 s open-loop end-effector RMSE on the
   last tenth of the trajectories, :mod:`gnnmpc_lite.baselines.grid`): GNN (``GNN_GRID``, trained from scratch,
   the paper's hardware network among its points), GNN-memory (the GNN with the actuator memory of
   :mod:`gnnmpc_lite.gnn.memory`, ``MEMORY_GRID``), each node row's best point also fine-tuned with the rollout
   loss (``ROLLOUT``), MLP, Koopman, SSM-orthogonal, SSM-optimal (:mod:`benchmarks.hardware_training`, every
   point cached);
3. Table I on the held-out trajectories (open-loop evidence for what each model misses);
4. cost weights and the paper's input filter per model, by the same grid (:data:`TUNING_GRID`) on a tuning
   reference (circle of 30 mm, period 8 s) that is not the test reference, then the offset-free estimate's gain
   (:data:`OFFSET_FREE_GAINS`) on the same reference;
5. Table II: circle (40 mm, 10 s) and figure-eight (80 x 40 mm, 10 s) after a 1 s settle on a fresh profile
   plant (seed 7), each with
   and without offset-free tracking (:mod:`gnnmpc_lite.control.offset_free`): mean and max end-effector error (true
   simulator state), the step's thread CPU time median / p95, QP failures; the GNN's improvement over the best
   baseline next to the paper's 63.6 %; the paper-style figure (``--plot``).

Stages 1, 2, 4 and 5 are one task graph in ``--jobs`` worker processes (:mod:`benchmarks.taskgraph`): a model
trains as soon as its dataset is there and runs as soon as it is trained, so the two cores stay busy while the
paper's network, the longest task, trains. Every task is seeded on its own, so the results do not depend on the
order or on ``--jobs``.

``--quick`` (CI, notebook): 6 trajectories of 4 s, the first grid point of every model, GNN 3 epochs, default
weights, 3 s runs -- it checks that the pipeline runs, its numbers mean nothing. ``--json`` writes every figure
with the seeds and the profile.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np

from gnnmpc_lite.timing import dgemm_gflops

from benchmarks.hardware_training import GNN_GRID, LOG, MEMORY_GRID, NODE_ROWS, ROLLOUT, training_tasks
from benchmarks.taskgraph import Task, run_graph
from gnnmpc_lite.control.options import EXACT
from gnnmpc_lite.control.tracking import PLAIN_TUNING
from gnnmpc_lite.registry import controller_for, load_any, offset_free_for
from gnnmpc_lite.cli.app import HelpFormatter
from gnnmpc_lite.io import write_atomic
from gnnmpc_lite.control.tracking import make_reference, run_tracking
from gnnmpc_lite.timing import blas_threads

ROOT = Path(__file__).resolve().parents[1]
PAPER = {"improvement_pct": 63.6, "figure8_mm": {"GNN": 6.25, "Koopman": 23.76, "SSM": 17.15},
         "circle_mm": {"GNN": 3.67, "Koopman": 19.60, "SSM": 15.77}, "solve_ms": {"Koopman": 332, "SSM": 2.9,
                                                                                   "GNN": 9.11}}
KINDS = (("GNN", "gnn"), ("GNN-memory", "gnn_memory"), ("MLP", "mlp"), ("Koopman", "koopman"),
         ("SSM-orthogonal", "ssm_orth"), ("SSM-optimal", "ssm_opt"))
#: The node models' rows: the GNN-MPC as the paper ran it, and with the actuator memory (not a baseline).
GNN_ROWS = ("GNN", "GNN-memory")
#: ``--excitation per-kind``: the training data the paper found best for each model (random walks for the GNN and
#: Koopman, quasi-periodic inputs for SSM; the MLP and the memory GNN, node-state models like the GNN, take the GNN's).
PER_KIND = {"gnn": "random_walk", "gnn_memory": "random_walk", "mlp": "random_walk", "koopman": "random_walk", "ssm_orth": "quasi_periodic",
            "ssm_opt": "quasi_periodic"}
#: Controller settings searched per model on the tuning reference: weights, and the paper's input low-pass
#: (T_f = 0.24 s) with the reference shifted by 19 steps.
TUNING_GRID = [{"q_pos": 1e4, "rate": 0.3},
               {"q_pos": 1e4, "rate": 0.3, "filter_time_constant": 0.24, "reference_shift": 19}]
SETTLE_SECONDS = 1.0
#: Table II's input weight and offset-free estimate: the models are compared under PLAIN_TUNING's r = 1e-3, not the
#: 4-node trunk's default controller (TRUNK_TUNING, TRUNK_OFFSET_FREE). The estimate's gain is chosen per model from
#: OFFSET_FREE_GAINS on the tuning reference (with the tuning chosen without it); OFFSET_FREE_GAIN where none is
#: (``--quick``). A model whose prediction reacts strongly to an input change (the memory GNN, whose feature
#: ``u - z`` is the input's rate at alpha = 1) needs a slower estimate than one that sees the input alone.
OFFSET_FREE_GAIN = 0.2
OFFSET_FREE_GAINS = (0.2, 0.1, 0.05)
TRAIN_SEED, EVAL_SEED, RUN_SEED = 1000, 5000, 7


def profile_plant(seed, profile=None):
    """The ``hil`` profile's plant (``profile``: a :class:`~gnnmpc_lite.hardware.profile.HILProfile`, default the
    documented one), seeded."""
    from gnnmpc_lite.hardware.profile import hil_profile

    return hil_profile(profile, seed=seed)[0]


def collect_data(path, n_traj, seconds, seed, log, kind="mixed", profile=None):
    """``gnnmpc-lite collect --plant hil --kind KIND`` (the same call; ``profile``: default the documented one),
    resumable; returns ``path``."""
    from gnnmpc_lite.data import collect
    from gnnmpc_lite.sim.excitation import excitation_signal

    plant = profile_plant(seed, profile)
    signal = excitation_signal(kind, plant.dt, plant.u_min, plant.u_max)
    t0 = time.perf_counter()
    collect(plant, signal, path, n_traj=n_traj, steps=int(round(seconds / plant.dt)), seed=seed,
                 meta={"kind": kind, "plant": "hil", **({"profile": json.dumps(profile.changes())} if profile else {})},
                 progress=lambda d, n, eta: log(f"  collect {path.name}: {d}/{n} ({time.perf_counter() - t0:.0f} s)"))
    plant.close()
    return path


def run(model, shape, seconds, tuning, offset_free, radius_mm, period, seed, plan_every=20, profile=None):
    """One closed-loop run on a fresh profile plant (``profile``: default the documented one); ``tuning``: cost
    weights, the input filter and reference shift, and ``offset_free_gain`` (used with ``offset_free``). Returns
    ``(summary, TrackingResult)``."""
    plant = profile_plant(seed, profile)
    try:
        ref = make_reference(shape, radius_mm, period, seconds, plant.rest_state(), plant.dt,
                             base=plant.base_position, orientation=plant.base_orientation)
        tuning = dict(tuning)
        options = EXACT.replace(**{k: tuning.pop(k) for k in ("filter_time_constant", "reference_shift") if k in tuning})
        gain = tuning.pop("offset_free_gain", OFFSET_FREE_GAIN)
        if offset_free:
            options = options.replace(offset_free=dataclasses.replace(offset_free_for(model), gain=gain))
        ctrl = controller_for(model, plant, ref, options=options, **{"r": PLAIN_TUNING["r"], **tuning})
        res = run_tracking(plant, ctrl, ref, seconds, settle_seconds=SETTLE_SECONDS, plan_every=plan_every,
                           seed=seed)
    finally:
        plant.close()
    s = res.summary()
    cpu = 1e3 * res.timings["cpu"]
    s.update(cpu_median_ms=float(np.median(cpu)), cpu_p95_ms=float(np.percentile(cpu, 95)),
             rejected_frames=int(plant.gate.rejected if plant.gate is not None else 0))
    parts = res.error_parts()
    s.update(mean_xy_error_mm=parts["mean_xy_error_mm"], mean_z_error_mm=parts["mean_z_error_mm"])
    return s, res


def model_runs(label, path, seconds, tune_seconds, profile, cache, log=LOG) -> None:
    """One model's tuning runs (:data:`TUNING_GRID` on the tuning circle, then :data:`OFFSET_FREE_GAINS` with the
    chosen tuning and offset-free tracking; none if ``tune_seconds`` is 0) and its four Table II runs with the chosen
    tuning and gain, saved to ``cache`` (:func:`save_result`); a module function of plain
    arguments for the worker processes (each run on a fresh, seeded plant: the errors do not depend on the process)."""
    with blas_threads(1):
        model = load_any(path)
        rec = {"runs": {}, "grid": []}
        best = {}
        if tune_seconds > 0:
            scores = []
            for tuning in TUNING_GRID:
                s, _ = run(model, "circle", tune_seconds, tuning, False, 30.0, 8.0, RUN_SEED + 1, plan_every=0,
                           profile=profile)
                scores.append(s["mean_error_mm"] if s["max_error_mm"] < 40 else np.inf)
                rec["grid"].append({"tuning": tuning, "mean_error_mm": s["mean_error_mm"]})
                log(f"  {label} tuning {tuning}: {s['mean_error_mm']:.2f} mm")
            best = TUNING_GRID[int(np.argmin(scores))]
            scores = []
            for gain in OFFSET_FREE_GAINS:
                tuning = {**best, "offset_free_gain": gain}
                s, _ = run(model, "circle", tune_seconds, tuning, True, 30.0, 8.0, RUN_SEED + 1, plan_every=0,
                           profile=profile)
                scores.append(s["mean_error_mm"] if s["max_error_mm"] < 40 else np.inf)
                rec["offset_free_grid"] = rec.get("offset_free_grid", []) + [{"offset_free_gain": gain,
                                                                               "mean_error_mm": s["mean_error_mm"]}]
                log(f"  {label} offset-free gain {gain:g}: {s['mean_error_mm']:.2f} mm")
            best = {**best, "offset_free_gain": OFFSET_FREE_GAINS[int(np.argmin(scores))]}
        rec["tuning"] = best
        for shape in ("circle", "figure8"):
            for of in (False, True):
                key = f"{shape}{' offset-free' if of else ''}"
                s, res = run(model, shape, seconds, best, of, 40.0, 10.0, RUN_SEED, profile=profile)
                rec[key], rec["runs"][key] = s, res
                log(f"  {label:<15} {key:<22} mean {s['mean_error_mm']:6.2f}  max {s['max_error_mm']:6.2f} mm  cpu "
                    f"median {s['cpu_median_ms']:6.2f} p95 {s['cpu_p95_ms']:6.2f} ms  QP fails {s['qp_failures']}")
    save_result(cache, rec)


def work_folder(work: Path, profile) -> Path:
    """Where a profile's stages are cached: ``work`` itself for the documented profile, else a folder named by the
    profile's plant fingerprint (``work/profile_<16 hex>``), so runs on different profiles never share a cache."""
    from gnnmpc_lite.fingerprint import plant_fingerprint

    return work if not profile.changes() else work / f"profile_{plant_fingerprint(profile).fingerprint}"


def save_result(path, rec) -> None:
    """One model's record as JSON, with the end-effector paths and plans of its runs (for the figure)."""
    out = {k: v for k, v in rec.items() if k != "runs"}
    out["paths"] = {key: {"x": res.x[:, res.node, :3].tolist(), "x_ref": res.x_ref[:, res.node, :3].tolist(),
                          "plans": {str(n): p.tolist() for n, p in res.plans.items()}}
                    for key, res in rec["runs"].items()}
    write_atomic(path, json.dumps(out, default=float) + "\n")


def load_result(path) -> dict:
    """:func:`save_result`'s record, its runs as objects with ``x``, ``x_ref`` ``(T, 1, 3)``, ``node`` and ``plans``."""
    from types import SimpleNamespace

    rec = json.loads(Path(path).read_text())
    rec["runs"] = {key: SimpleNamespace(x=np.asarray(p["x"])[:, None], x_ref=np.asarray(p["x_ref"])[:, None], node=0,
                                        plans={int(n): np.asarray(v) for n, v in p["plans"].items()})
                   for key, p in rec.pop("paths").items()}
    return rec


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    parser.add_argument("--work", type=Path, default=ROOT / "out" / "hardware",
                        help="folder for the dataset, the models and the cache of every stage")
    parser.add_argument("--n-traj", type=int, default=50, help="training trajectories (the paper's protocol)")
    parser.add_argument("--traj-seconds", type=float, default=20.0, help="seconds per trajectory (the paper's protocol)")
    parser.add_argument("--epochs", type=int, default=40, help="GNN training epochs per grid point")
    parser.add_argument("--excitation", choices=("per-kind", "mixed", "random_walk", "quasi_periodic"),
                        default="per-kind",
                        help="inputs of the training trajectories (the held-out ones stay mixed): per-kind (the "
                             "paper's protocol, the default) trains each model on the kind the paper found best for "
                             "it (PER_KIND: random walks for the GNN and Koopman, quasi-periodic inputs for SSM); "
                             "mixed trains all on one set of both kinds; a choice other than mixed is cached in a "
                             "subfolder of --work named after it")
    parser.add_argument("--seconds", type=float, default=10.0, help="seconds of each Table II run (one period)")
    parser.add_argument("--tune-seconds", type=float, default=3.0, help="seconds of each tuning run")
    parser.add_argument("--only", default=None, help="only the models whose label contains one of these comma-separated texts (their runs are cached; "
                             "default: every model, and the table)")
    parser.add_argument("--profile", type=Path, default=None, metavar="FILE",
                        help="a JSON object of HILProfile fields replacing the documented profile's (e.g. "
                             "{\"sheath_friction_n\": 0.5, \"tendon_slack_mm\": 1.0}); its runs are cached in a "
                             "folder of --work named by the profile's fingerprint (default: the documented profile)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                        help="worker processes: the datasets, the grid points and the models, and the models' "
                             "runs, each on one BLAS thread, with the results of a serial run (default: the number "
                             "of cores)")
    parser.add_argument("--quick", action="store_true", help="smoke run (see the module docstring)")
    parser.add_argument("--assemble", action="store_true",
                        help="only the table, JSON and figure from the models whose runs are cached (default: run "
                             "what is missing)")
    parser.add_argument("--json", type=Path, default=None, help="write every figure here (default: printed only)")
    parser.add_argument("--plot", type=Path, default=None, help="write the tracking figure (PNG) here (default: no figure)")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        raise ValueError(f"`--jobs` must be a number of processes >= 1, got {args.jobs}")
    from gnnmpc_lite.cli.outputs import SUMMARY_JSON, check_output_path

    if args.json is not None:
        check_output_path(args.json, own=SUMMARY_JSON, force=True)
    if args.plot is not None:
        check_output_path(args.plot, plot=True, force=True)
    log = lambda s: print(s, flush=True)  # noqa: E731
    from gnnmpc_lite.fingerprint import plant_fingerprint
    from gnnmpc_lite.hardware.profile import HILProfile, load_profile

    profile = load_profile(args.profile) if args.profile is not None else HILProfile()  # checked before any work
    hil_plant = plant_fingerprint(profile)  # every model records the plant it was trained on
    if args.quick:
        args.n_traj, args.traj_seconds, args.epochs, args.seconds, args.tune_seconds = 6, 4.0, 3, 3.0, 0.0
        args.work = args.work / "quick"
    args.work = work_folder(args.work, profile)
    if args.excitation != "mixed":
        args.work = args.work / args.excitation
    args.work.mkdir(parents=True, exist_ok=True)
    if profile.changes():
        write_atomic(args.work / "profile.json", json.dumps(profile.changes(), indent=2) + "\n")
    with blas_threads(1):
        gflops = dgemm_gflops()
    log(f"dgemm {gflops:.1f} GFLOP/s (one thread)")

    eval_path = args.work / "hil_eval.npz"
    if args.excitation == "per-kind":  # one training set per excitation, each model on the paper's (PER_KIND)
        sets = {e: args.work / f"hil_train_{e}.npz" for e in sorted(set(PER_KIND.values()))}
        train_of = {k: sets[e] for k, e in PER_KIND.items()}
    else:
        sets = {args.excitation: args.work / "hil_train.npz"}
        train_of = {k: sets[args.excitation] for _, k in KINDS}
    wanted = [w.strip().lower() for w in (args.only or "").split(",") if w.strip()]
    kinds = [(lab, k) for lab, k in KINDS if not wanted or any(w in lab.lower() for w in wanted)]
    paths = {label: args.work / f"hil_{kind}.npz" for label, kind in kinds}
    caches = {label: args.work / f"result_{kind}.json" for label, kind in kinds}
    if args.assemble:  # only what has run
        for label in [lab for lab, _ in kinds if not caches[lab].is_file()]:
            log(f"  {label}: no cached runs ({caches[label].name}), left out of the table (--assemble)")
        kinds = [(lab, k) for lab, k in kinds if caches[lab].is_file()]
    # One graph: the datasets, then every model's training as soon as its data are there, then each model's runs
    # as soon as it is trained (benchmarks.taskgraph; each task's result does not depend on the order).
    data_key = {path: f"data/{path.stem}" for path in [*sets.values(), eval_path]}
    tasks = [Task(data_key[path], collect_data, (path, args.n_traj, args.traj_seconds, TRAIN_SEED, LOG, excitation,
                                                 profile), cost=1e7) for excitation, path in sets.items()]
    tasks.append(Task(data_key[eval_path], collect_data, (eval_path, 2 if args.quick else 4, args.traj_seconds,
                                                          EVAL_SEED, LOG, "mixed", profile), cost=1e3))
    tasks += training_tasks(kinds, args.work, train_of, args.epochs, args.quick, hil_plant,
                            {kind: (data_key[train_of[kind]],) for _, kind in kinds})
    trained = {t.key for t in tasks}
    for label, kind in kinds:
        if caches[label].is_file():  # this model's runs are done (delete the file to redo them)
            log(f"  {label}: runs cached in {caches[label].name}")
        else:
            tasks.append(Task(f"runs/{kind}", model_runs, (label, paths[label], args.seconds, args.tune_seconds,
                                                           profile, caches[label]),
                              tuple(k for k in (kind,) if k in trained), 1e4))
    log(f"{len(tasks)} tasks (datasets, grid points and models, runs) in {min(args.jobs, len(tasks))} process(es)")
    with blas_threads(1):  # each worker on one BLAS thread
        done = run_graph(tasks, args.jobs)
    grids = {label: done[kind] for label, kind in kinds if label in NODE_ROWS and kind in done}
    from gnnmpc_lite.comparison import format_table, table_one

    table = table_one([paths[lab] for lab, _ in kinds], eval_path)
    log("Table I on the profile's held-out trajectories (open loop, 1 s, end effector)\n" + format_table(table))
    orth, opt = paths.get("SSM-orthogonal"), paths.get("SSM-optimal")
    ssm_diff = None
    if orth is not None and opt is not None:
        a, b = load_any(orth), load_any(opt)
        wa, wb = np.asarray(a.W), np.asarray(b.W)
        ssm_diff = float(np.max(np.abs(wa - wb))) if wa.shape == wb.shape else float("inf")
        log(f"SSM-optimal vs SSM-orthogonal: largest encoder difference {ssm_diff:.3e}")
    results = {label: load_result(caches[label]) for label, _ in kinds}
    for (label, _), row in zip(kinds, table):  # the open loop of each model, from this run's Table I
        results[label].update(open_loop_mm=row["mean_mm"], open_loop_std_mm=row["std_mm"])
    if args.only:
        log("partial run (--only): run again without --only to assemble Table II from the cached results")
        return 0
    cases = [f"{s}{o}" for s in ("circle", "figure8") for o in ("", " offset-free")]
    head = f"{'model':<16}{'open loop mm':>14}" + "".join(f"{c:>24}" for c in cases) + f"{'cpu med/p95 ms':>18}{'fails':>7}"
    lines = [head + "   (each case: mean / max mm)", "-" * len(head)]
    for label, r in results.items():
        cells = "".join(f"{r[c]['mean_error_mm']:>14.2f} / {r[c]['max_error_mm']:<7.2f}" for c in cases)
        med = np.median([r[c]["cpu_median_ms"] for c in cases])
        p95 = max(r[c]["cpu_p95_ms"] for c in cases)
        fails = sum(r[c]["qp_failures"] for c in cases)
        lines.append(f"{label:<16}{r['open_loop_mm']:>8.2f} +- {r['open_loop_std_mm']:<4.2f}{cells}"
                     f"{med:>10.2f} / {p95:<6.2f}{fails:>7}")
    log("Table II (hardware-like profile)\n" + "\n".join(lines))
    summary = {"dgemm_gflops": gflops, "seeds": {"train": TRAIN_SEED, "eval": EVAL_SEED, "runs": RUN_SEED},
               "profile": dataclasses.asdict(profile), "profile_changes": profile.changes(), "n_traj": args.n_traj, "traj_seconds": args.traj_seconds,
               "excitation": args.excitation,
               "training_data": {k: str(path.name) for k, path in train_of.items()},
               "gnn_epochs": args.epochs, "seconds": args.seconds, "tuning_grid": TUNING_GRID,
               "offset_free_gains": OFFSET_FREE_GAINS, "jobs": args.jobs, "gnn_grid": GNN_GRID,
               "memory_grid": MEMORY_GRID, "rollout": ROLLOUT,
               "paper": PAPER, "ssm_encoder_difference": ssm_diff, "models": {}, "improvement_pct": {}}
    base = {k: r for k, r in results.items() if k not in GNN_ROWS}
    for gnn_label in [k for k in GNN_ROWS if k in results] if base else []:
        key = "improvement_pct" if gnn_label == "GNN" else "improvement_pct_memory"
        summary.setdefault(key, {})
        for c in cases:
            err = {k: r[c]["mean_error_mm"] for k, r in base.items()}
            best_label = min(err, key=err.get)
            gnn = results[gnn_label][c]["mean_error_mm"]
            imp = 100.0 * (err[best_label] - gnn) / err[best_label]
            summary[key][c] = {"pct": imp, "best_baseline": best_label}
            log(f"{gnn_label}-MPC vs the best baseline, {c}: {gnn:.2f} mm vs {err[best_label]:.2f} mm ({best_label}): "
                f"{imp:+.1f} % (paper, hardware: 63.6 %)")
    for label, r in results.items():
        summary["models"][label] = {k: v for k, v in r.items() if k != "runs"}
        summary["models"][label]["grid_models"] = grids.get(label)
    summary["open_loop"] = {r["label"]: {"mean_mm": r["mean_mm"], "std_mm": r["std_mm"]} for r in table}
    summary["missing"] = [lab for lab, _ in kinds if lab not in results]
    if args.json is not None:
        from gnnmpc_lite.cli.provenance import provenance

        summary["provenance"] = provenance(dgemm_gflops=gflops,
                                           dgemm_note="the step CPU columns; the errors do not depend on it")
        write_atomic(args.json, json.dumps(summary, indent=2, default=float) + "\n")
    if args.plot is not None:
        from benchmarks.baselines import plot

        plot({lab: {"runs": {"circle": r["runs"]["circle offset-free"], "figure8": r["runs"]["figure8 offset-free"]},
                    "circle": r["circle offset-free"], "figure8": r["figure8 offset-free"]}
              for lab, r in results.items()}, args.plot)
        log(f"figure: {args.plot} (offset-free runs)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
