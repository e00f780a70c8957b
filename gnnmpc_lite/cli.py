"""Command line: ``gnnmpc-lite track | bench | collect | train | evaluate``.

Defaults reproduce the files shipped in ``data/`` (see the README, "Shipped data"). Paths default to the
``data/`` folder of the source checkout the package was installed from (``pip install -e .``).
"""

from __future__ import annotations

import argparse
import json
import os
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


#: Figure formats ``--plot`` accepts (those matplotlib's Agg backend writes), checked before any work starts.
PLOT_FORMATS = ("png", "pdf", "svg", "jpg", "jpeg", "eps", "ps", "tif", "tiff", "webp")
MAX_SECONDS = 24 * 3600.0  # longest --seconds accepted (a day at 100 Hz is 8.6 million steps)


def check_output_path(path, *, plot: bool = False) -> Path:
    """Refuse, before any long work starts, an output path that could not be written afterwards.

    ``path`` must not be a directory, its folder must exist or be creatable and must accept a new file (probed
    with a temporary file that is removed again), and a plot needs a known suffix (:data:`PLOT_FORMATS`).
    Raises ``ValueError`` naming the path; returns it as a ``Path``.
    """
    import tempfile

    path = Path(path)
    if path.is_dir():
        raise ValueError(f"output path {path} is a directory, expected a file path")
    if plot and path.suffix.lower().lstrip(".") not in PLOT_FORMATS:
        raise ValueError(f"plot path {path} must end in one of {', '.join('.' + f for f in PLOT_FORMATS)}, "
                         f"got {path.suffix or 'no suffix'}")
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=parent, prefix=f".{path.name}.", suffix=".probe"):
            pass
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror or exc}") from exc
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"cannot write {path}: the file is not writable")
    return path


def _seconds(value: float, name: str = "--seconds") -> float:
    """A duration: finite, > 0 and at most :data:`MAX_SECONDS`."""
    if not np.isfinite(value) or not 0 < value <= MAX_SECONDS:
        raise ValueError(f"`{name}` must be a finite number of seconds in (0, {MAX_SECONDS:.0f}], got {value}")
    return float(value)


def _progress_bar(done: int, total: int, eta: float) -> None:
    width = 30
    fill = int(width * done / total)
    end = "\n" if done == total or not sys.stderr.isatty() else "\r"
    sys.stderr.write(f"[{'#' * fill}{'.' * (width - fill)}] {done}/{total} trajectories, ETA {eta:5.0f} s{end}")
    sys.stderr.flush()


def plant_from_args(args, **plant_kwargs):
    """The plant of ``--plant PATH`` (a plant description JSON, :mod:`gnnmpc_lite.sim.description`), else
    the built-in ``TrunkSim()``; ``plant_kwargs`` go to its constructor."""
    path = getattr(args, "plant", None)
    if path is None:
        from .sim.trunk import TrunkSim

        return TrunkSim(**plant_kwargs)
    from .sim.description import load_plant

    return load_plant(path, **plant_kwargs)


def _own_output(args, default) -> None:
    if getattr(args, "plant", None) is not None and Path(args.out) == Path(default):
        raise ValueError(f"--out must be given with --plant, so the shipped {Path(default).name} is not overwritten")


def cmd_collect(args) -> int:
    from .data import collect
    from .sim.excitation import excitation_signal

    check_output_path(args.out)
    seconds = _seconds(args.seconds)
    if args.n_traj < 1:
        raise ValueError(f"`--n-traj` must be >= 1, got {args.n_traj}")
    _own_output(args, DEFAULT_TRAIN)
    sim = plant_from_args(args)
    signal = excitation_signal(args.kind, sim.dt, sim.u_min, sim.u_max)
    steps = int(round(seconds / sim.dt))
    t0 = time.perf_counter()
    ds = collect(sim, signal, args.out, n_traj=args.n_traj, steps=steps, seed=args.seed,
                 meta={"kind": args.kind, "plant": str(args.plant) if args.plant else "TrunkSim()"},
                 progress=_progress_bar)
    print(f"{args.out}: {ds.n_traj} trajectories x {ds.steps} steps, {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_train(args) -> int:
    from . import GNNConfig, GNNDynamics, TrainConfig, fit, save_model
    from .data import load_dataset, one_step_samples
    from .graph import chain
    from .io import write_atomic
    from .stability import rest_from_data, stability_report

    check_output_path(args.out)
    check_output_path(Path(args.out).with_suffix(".history.csv"))
    if args.epochs < 1 or args.batch_size < 1 or not args.lr > 0:
        raise ValueError(f"need --epochs >= 1, --batch-size >= 1 and --lr > 0, got {args.epochs}, "
                         f"{args.batch_size}, {args.lr}")
    _own_output(args, DEFAULT_MODEL)
    ds = load_dataset(args.data)
    x, u, y = one_step_samples(ds)
    plant = None if args.plant is None else _matching(plant_from_args(args), ds.x.shape[-2], u.shape[1], ds.dt)
    graph = chain(x.shape[1]) if plant is None else plant.graph
    model = GNNDynamics.init(graph, u.shape[1], ds.dt, GNNConfig(), seed=args.seed)
    cfg = TrainConfig(epochs=args.epochs, seed=args.seed, batch_size=args.batch_size, lr=args.lr,
                      rollout_steps=args.rollout_steps, rollout_weight=args.rollout_weight)
    # validation split by whole trajectories (the last tenth), so it is not correlated with training
    n_val = max(1, ds.n_traj // 10)
    n_tr = ds.n_traj - n_val
    split = n_tr * ds.steps
    t0 = time.perf_counter()
    hist = fit(model, x[:split], u[:split], y[:split], config=cfg, val=(x[split:], u[split:], y[split:]),
               trajectories=(ds.x[:n_tr], ds.u[:n_tr]), val_trajectories=(ds.x[n_tr:], ds.u[n_tr:]))
    seconds = time.perf_counter() - t0
    held = ds if args.eval is None else load_dataset(args.eval)
    if held is not ds and abs(held.dt - ds.dt) > 1e-9 * ds.dt:
        raise ValueError(f"--eval {args.eval} has dt={held.dt} s but --data has dt={ds.dt} s")
    x_held, u_held = (ds.x[n_tr:], ds.u[n_tr:]) if held is ds else (held.x, held.u)
    rest = plant.rest_state() if plant is not None else rest_from_data(ds.x)
    report = stability_report(model, rest, x_held, u_held)
    save_model(args.out, model, report=report)
    history = Path(args.out).with_suffix(".history.csv")
    rows = zip(hist.epoch, hist.train_loss, hist.val_loss, hist.lr, hist.elapsed)
    text = "epoch,train_loss,val_loss,lr,elapsed_s\n" + "".join(f"{e},{a:.6e},{b:.6e},{c:.3e},{d:.1f}\n"
                                                              for e, a, b, c, d in rows)
    write_atomic(history, text)
    print(f"saved {args.out} and {history.name}: best epoch {hist.best_epoch}, val loss {min(hist.val_loss):.3e}, "
          f"training time {seconds:.0f} s")
    where = "the validation trajectories" if held is ds else str(args.eval)
    print(f"stability report (stored in {Path(args.out).name}; open-loop windows from {where}):")
    for line in report.lines():
        print(f"  {line}", file=sys.stderr if line.startswith("WARNING") else sys.stdout)
    if report.unstable:
        hint = "--rollout-steps 10, " if args.rollout_steps == 1 else "more data near rest, "
        print(f"  try {hint}a longer --rollout-steps or another seed; an unstable model can still serve MPC over a "
              "short horizon, but check its open-loop figures first", file=sys.stderr)
    return 0


def _matching(plant, n_node: int, nu: int, dt: float):
    """``plant`` if its nodes, inputs and period match a dataset's or model's, else a ValueError naming both."""
    if (plant.n_node, plant.nu) != (n_node, nu) or abs(plant.dt - dt) > 1e-9 * dt:
        raise ValueError(f"--plant has M={plant.n_node} nodes, nu={plant.nu}, dt={plant.dt} s but the data/model "
                         f"has M={n_node}, nu={nu}, dt={dt} s")
    return plant


def cmd_evaluate(args) -> int:
    from .baselines.table import format_table, shipped_paths, table_one
    from .io import load_any

    if args.model is None:  # Table I: every shipped model, with the paper's figures
        paths = shipped_paths(DATA)
        if not paths:
            raise FileNotFoundError(f"no shipped model files in {DATA}")
    else:
        paths = [args.model]
        if args.plant is not None:  # the model must be one of this plant's
            model = load_any(args.model)
            _matching(plant_from_args(args), model.n_node, model.nu, model.dt)
    print(format_table(table_one(paths, args.data)))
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
    """``gnnmpc-lite track``: closed-loop MPC with a model of any kind on the MuJoCo trunk (or ``--plant``); writes
    ``--plot/--csv/--json``.

    ``args`` has ``shape, radius_mm, period, seconds, model`` and optional ``plant, plot, csv, json`` paths.
    Returns the :meth:`TrackingResult.summary` dict.
    """
    from .baselines.adapter import controller_for
    from .io import load_any
    from .tracking import make_reference, run_tracking

    for name in ("json", "csv", "plot"):  # every output checked before the run, not after it
        if getattr(args, name, None) is not None:
            check_output_path(getattr(args, name), plot=name == "plot")
    seconds = _seconds(args.seconds)
    if not (np.isfinite(args.period) and args.period > 0 and np.isfinite(args.radius_mm) and args.radius_mm > 0):
        raise ValueError(f"need a finite --period > 0 and --radius-mm > 0, got {args.period} and {args.radius_mm}")
    model_path = Path(args.model)
    if not model_path.is_file():
        raise SystemExit(f"model file not found: {model_path} (train one with `gnnmpc-lite train`)")
    model = load_any(model_path)  # any kind: GNN, MLP, Koopman, SSM, each with its MPC (baselines.adapter)
    plant = plant_from_args(args)
    if abs(model.dt - plant.dt) > 1e-9 * plant.dt:
        raise ValueError(f"model {model_path} has dt={model.dt} s but the plant steps dt={plant.dt} s")
    ref = make_reference(args.shape, args.radius_mm, args.period, seconds, plant.rest_state(), plant.dt,
                         base=plant.base_position, orientation=plant.base_orientation)
    ctrl = controller_for(model, plant, ref)
    t0 = time.perf_counter()

    def progress(done, total):
        end = "\n" if done == total or not sys.stderr.isatty() else "\r"
        if done == total or sys.stderr.isatty() or done % 500 == 0:
            sys.stderr.write(f"step {done}/{total} ({time.perf_counter() - t0:.0f} s){end}")

    res = run_tracking(plant, ctrl, ref, seconds, progress=progress)
    for name, write in (("json", res.to_json), ("csv", res.to_csv), ("plot", res.plot)):  # the summary first
        path = getattr(args, name, None)
        if path is not None:
            write(path)
    return res.summary()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gnnmpc-lite", description="Graph Neural MPC with local condensing.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("track", help="closed-loop MPC tracking on the simulated trunk (the main job), any model kind")
    p.add_argument("--shape", choices=("circle", "figure8"), default="circle", help="reference path of the end effector")
    p.add_argument("--radius-mm", type=float, default=40.0, help="circle radius, or half-width of the eight")
    p.add_argument("--period", type=float, default=10.0, help="seconds per lap")
    p.add_argument("--seconds", type=float, default=20.0, help="closed-loop duration")
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="model file (.npz) of any kind: GNN (default), MLP, Koopman or SSM")
    p.add_argument("--plot", type=Path, default=None, help="write the tracking plot here (.png, .pdf, .svg, ...)")
    p.add_argument("--csv", type=Path, default=None, help="write one row per sample here")
    p.add_argument("--json", type=Path, default=None, help="write the summary here")
    p.add_argument("--plant", type=Path, default=None,
                   help="plant description JSON (e.g. data/plants/asl_trunk.json); default the built-in trunk")
    p.set_defaults(func=cmd_track)

    p = sub.add_parser("bench", help="run a benchmark script from benchmarks/")
    p.add_argument("which", nargs="?", default="scaling",
                   choices=("scaling", "scalability", "linearize", "tracking", "hil", "obstacles", "step",
                            "family_cache", "baselines"),
                   help="which benchmark (benchmarks/NAME.py)")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="arguments passed to the script (e.g. --quick)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("collect", help="collect trunk trajectories into a resumable dataset file")
    p.add_argument("--out", type=Path, default=DEFAULT_TRAIN, help="dataset file; an interrupted run resumes")
    p.add_argument("--n-traj", type=int, default=50, help="number of trajectories")
    p.add_argument("--seconds", type=float, default=20.0, help="length of each trajectory")
    p.add_argument("--kind", choices=("mixed", "random_walk", "quasi_periodic"), default="mixed",
                   help="input excitation (mixed: drawn per trajectory)")
    p.add_argument("--seed", type=int, default=TRAIN_SEED, help="seed of the first trajectory (one per trajectory)")
    p.add_argument("--plant", type=Path, default=None,
                   help="plant description JSON (e.g. data/plants/asl_trunk.json); default the built-in trunk")
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("train", help="train the GNN on a dataset (one line per epoch), then print and store "
                                     "its stability report")
    p.add_argument("--data", type=Path, default=DEFAULT_TRAIN, help="training dataset (gnnmpc-lite collect)")
    p.add_argument("--out", type=Path, default=DEFAULT_MODEL, help="model file to write (+ .history.csv)")
    p.add_argument("--epochs", type=int, default=100, help="maximum epochs (early stopping after 15 without gain)")
    p.add_argument("--batch-size", type=int, default=256, help="one-step samples per minibatch")
    p.add_argument("--lr", type=float, default=1e-3, help="initial Adam step size")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial weights and the minibatches")
    p.add_argument("--rollout-steps", type=int, default=1,
                   help="H > 1 adds the H-step rollout loss (backpropagation through the rollout); 1 = one-step only")
    p.add_argument("--rollout-weight", type=float, default=1.0, help="weight of the rollout loss")
    p.add_argument("--eval", type=Path, default=None,
                   help="held-out dataset for the report's open-loop RMSE (default: the validation trajectories)")
    p.add_argument("--plant", type=Path, default=None,
                   help="plant description JSON (e.g. data/plants/asl_trunk.json); default the built-in trunk")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="open-loop end-effector RMSE on the held-out windows (Table I)")
    p.add_argument("--model", type=Path, default=None,
                   help="one model file of any kind (default: every shipped model in data/, with the paper's figures)")
    p.add_argument("--data", type=Path, default=DEFAULT_EVAL, help="held-out dataset (windows of 1 s)")
    p.add_argument("--plant", type=Path, default=None,
                   help="plant description JSON (e.g. data/plants/asl_trunk.json); default the built-in trunk")
    p.set_defaults(func=cmd_evaluate)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, TypeError, OSError) as exc:  # bad input or an unwritable/unreadable file: exit code 2
        print(f"gnnmpc-lite {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
