"""Command line: ``gnnmpc-lite track | bench | collect | train | evaluate``.

Defaults reproduce the files shipped in ``data/`` (see the README, "Shipped data"). Paths default to the
``data/`` folder of the source checkout the package was installed from (``pip install -e .``).
"""

from __future__ import annotations

import argparse
import json
import runpy
import sys
import time
from pathlib import Path

import numpy as np

from .data import DATA_DIR as DATA
from .data import DEFAULT_EVAL, DEFAULT_MODEL, DEFAULT_TRAIN

ROOT = DATA.parent

# The shipped files: training set (50 x 20 s, mixed excitation, seeds 0..49) and held-out evaluation set
# (10 x 10 s quasi-periodic, seeds 10000..10009, cut into 100 windows of 1 s). Seeds are disjoint.
TRAIN_SEED, EVAL_SEED = 0, 10_000


def _progress_bar(done: int, total: int, eta: float) -> None:
    width = 30
    fill = int(width * done / total)
    end = "\n" if done == total or not sys.stderr.isatty() else "\r"
    sys.stderr.write(f"[{'#' * fill}{'.' * (width - fill)}] {done}/{total} trajectories, ETA {eta:5.0f} s{end}")
    sys.stderr.flush()


def cmd_collect(args) -> int:
    from .data import collect
    from .sim.excitation import excitation_signal
    from .sim.trunk import TrunkSim

    sim = TrunkSim()
    signal = excitation_signal(args.kind, sim.dt, sim.u_min, sim.u_max)
    steps = int(round(args.seconds / sim.dt))
    t0 = time.perf_counter()
    ds = collect(sim, signal, args.out, n_traj=args.n_traj, steps=steps, seed=args.seed,
                 meta={"kind": args.kind, "plant": "TrunkSim()"}, progress=_progress_bar)
    print(f"{args.out}: {ds.n_traj} trajectories x {ds.steps} steps, {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_train(args) -> int:
    from . import GNNConfig, GNNDynamics, TrainConfig, fit, save_model
    from .data import load_dataset, one_step_samples
    from .graph import chain
    from .io import write_atomic

    ds = load_dataset(args.data)
    x, u, y = one_step_samples(ds)
    model = GNNDynamics.init(chain(x.shape[1]), u.shape[1], ds.dt, GNNConfig(), seed=args.seed)
    cfg = TrainConfig(epochs=args.epochs, seed=args.seed, batch_size=args.batch_size, lr=args.lr)
    # validation split by whole trajectories (the last tenth), so it is not correlated with training
    n_val = max(1, ds.n_traj // 10)
    split = (ds.n_traj - n_val) * ds.steps
    t0 = time.perf_counter()
    hist = fit(model, x[:split], u[:split], y[:split], config=cfg, val=(x[split:], u[split:], y[split:]))
    seconds = time.perf_counter() - t0
    save_model(args.out, model)
    history = Path(args.out).with_suffix(".history.csv")
    rows = zip(hist.epoch, hist.train_loss, hist.val_loss, hist.lr, hist.elapsed)
    text = "epoch,train_loss,val_loss,lr,elapsed_s\n" + "".join(f"{e},{a:.6e},{b:.6e},{c:.3e},{d:.1f}\n"
                                                              for e, a, b, c, d in rows)
    write_atomic(history, text)
    print(f"saved {args.out} and {history.name}: best epoch {hist.best_epoch}, val loss {min(hist.val_loss):.3e}, "
          f"training time {seconds:.0f} s")
    return 0


def cmd_evaluate(args) -> int:
    from .data import evaluate_rmse_mm

    rmse = evaluate_rmse_mm(args.model, args.data)
    print(f"{'model':<28}{'windows':>8}{'EE RMSE over 1 s [mm]':>26}")
    print(f"{Path(args.model).name:<28}{rmse.size:>8}{rmse.mean():>17.2f} +- {rmse.std():.2f}")
    return 0


def cmd_bench(args) -> int:
    import importlib.util

    name = f"benchmarks.{args.which}"
    if importlib.util.find_spec("benchmarks") is None or importlib.util.find_spec(name) is None:
        raise SystemExit(f"benchmark module {name} not found (install the checkout with `pip install -e .`)")
    sys.argv = [name, *args.rest]
    runpy.run_module(name, run_name="__main__", alter_sys=True)
    return 0


def cmd_track(args) -> int:
    summary = track_main(args)
    print(json.dumps(summary, indent=2))
    return 0


def track_main(args) -> dict:
    """``gnnmpc-lite track``: closed-loop GNN-MPC on the MuJoCo trunk; writes ``--plot/--csv/--json``.

    ``args`` has ``shape, radius_mm, period, seconds, model`` and optional ``plot, csv, json`` paths.
    Returns the :meth:`TrackingResult.summary` dict.
    """
    from .io import load_model
    from .sim.trunk import TrunkSim
    from .tracking import make_reference, run_tracking, trunk_controller

    model_path = Path(args.model)
    if not model_path.is_file():
        raise SystemExit(f"model file not found: {model_path} (train one with `gnnmpc-lite train`)")
    model = load_model(model_path)
    plant = TrunkSim()
    ref = make_reference(args.shape, args.radius_mm, args.period, args.seconds, plant.rest_state(), plant.dt)
    ctrl = trunk_controller(model, plant, ref)
    t0 = time.perf_counter()

    def progress(done, total):
        end = "\n" if done == total or not sys.stderr.isatty() else "\r"
        if done == total or sys.stderr.isatty() or done % 500 == 0:
            sys.stderr.write(f"step {done}/{total} ({time.perf_counter() - t0:.0f} s){end}")

    res = run_tracking(plant, ctrl, ref, args.seconds, progress=progress)
    for name, write in (("plot", res.plot), ("csv", res.to_csv), ("json", res.to_json)):
        path = getattr(args, name, None)
        if path is not None:
            write(path)
    return res.summary()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gnnmpc-lite", description="Graph Neural MPC with local condensing.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("track", help="closed-loop GNN-MPC tracking on the simulated trunk (the main job)")
    p.add_argument("--shape", choices=("circle", "figure8"), default="circle")
    p.add_argument("--radius-mm", type=float, default=40.0, help="circle radius, or half-width of the eight")
    p.add_argument("--period", type=float, default=10.0, help="seconds per lap")
    p.add_argument("--seconds", type=float, default=20.0, help="closed-loop duration")
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    p.add_argument("--plot", type=Path, default=None)
    p.add_argument("--csv", type=Path, default=None)
    p.add_argument("--json", type=Path, default=None)
    p.set_defaults(func=cmd_track)

    p = sub.add_parser("bench", help="run a benchmark script from benchmarks/")
    p.add_argument("which", nargs="?", default="scaling",
                   choices=("scaling", "linearize", "tracking", "hil", "obstacles"))
    p.add_argument("rest", nargs=argparse.REMAINDER, help="arguments passed to the script (e.g. --quick)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("collect", help="collect trunk trajectories into a resumable dataset file")
    p.add_argument("--out", type=Path, default=DEFAULT_TRAIN)
    p.add_argument("--n-traj", type=int, default=50)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--kind", choices=("mixed", "random_walk", "quasi_periodic"), default="mixed")
    p.add_argument("--seed", type=int, default=TRAIN_SEED)
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("train", help="train the trunk GNN on a dataset (one line per epoch)")
    p.add_argument("--data", type=Path, default=DEFAULT_TRAIN)
    p.add_argument("--out", type=Path, default=DEFAULT_MODEL)
    p.add_argument("--epochs", type=int, default=100)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="open-loop end-effector RMSE on the held-out windows (Table I)")
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    p.add_argument("--data", type=Path, default=DEFAULT_EVAL)
    p.set_defaults(func=cmd_evaluate)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"gnnmpc-lite {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
