"""The data and model commands of ``gnnmpc-lite``: ``collect``, ``train`` and ``evaluate`` (``report``: :mod:`.report`).

Collect trajectories from a plant, fit the GNN to them (with the rest-stability penalty, continued from a model,
within a time budget), evaluate it against the held-out set and the paper's Table I, and store its stability
report; the parser that calls them is :mod:`gnnmpc_lite.cli`.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from .._checks import same_period
from .args import (check_model_plant, closing_plant, data_plant_stamp, dated_report, duration,
                   load_dataset_arg, matching_plant, plant_for_structure, plant_from_args, plant_stamp)
from ..data import DATA_DIR as DATA
from .outputs import HISTORY_CSV, MODEL_FILE, check_output_path

__all__ = ["EVAL_SEED", "OUT_MODEL", "OUT_TRAIN", "TRAIN_SEED", "cmd_collect", "cmd_evaluate", "cmd_train"]

#: Default outputs of ``collect`` and ``train`` (and ``train``'s default input): in the working directory.
OUT_TRAIN, OUT_MODEL = Path("trunk_train.npz"), Path("trunk_gnn.npz")

# The shipped files: training set (50 x 20 s, mixed excitation, seeds 0..49) and held-out evaluation set
# (10 x 10 s quasi-periodic, seeds 10000..10009, cut into 100 windows of 1 s). Seeds are disjoint.
TRAIN_SEED, EVAL_SEED = 0, 10_000


def _progress_bar(done: int, total: int, eta: float) -> None:
    width = 30
    fill = int(width * done / total)
    end = "\n" if done == total or not sys.stderr.isatty() else "\r"
    sys.stderr.write(f"[{'#' * fill}{'.' * (width - fill)}] {done}/{total} trajectories, ETA {eta:5.0f} s{end}")
    sys.stderr.flush()


def _own_output(args, default) -> None:
    if getattr(args, "plant", None) is not None and Path(args.out) == Path(default):
        raise ValueError(f"--out must be given with --plant, so the default {Path(default).name} (the built-in "
                         "trunk's name) is not used for another plant")


def cmd_collect(args) -> int:
    from ..data import collect
    from ..sim.excitation import excitation_signal

    check_output_path(args.out)
    seconds = duration(args.seconds)
    if args.n_traj < 1:
        raise ValueError(f"`--n-traj` must be >= 1, got {args.n_traj}")
    _own_output(args, OUT_TRAIN)
    free_decay = getattr(args, "free_decay", False)
    if free_decay:
        sim, signal, kind = _free_decay_plant(args)
    else:
        sim = plant_from_args(args)
        signal, kind = excitation_signal(args.kind, sim.dt, sim.u_min, sim.u_max), args.kind
    steps = int(round(seconds / sim.dt))
    stamp = plant_stamp(args)  # the plant's fingerprint, which `train` copies into the model file
    meta = {"kind": kind, "plant": str(args.plant) if args.plant else "TrunkSim()",
            "plant_stamp": {"fingerprint": stamp.fingerprint, "plant": stamp.plant, "family": stamp.family}}
    t0 = time.perf_counter()
    with closing_plant(sim):  # the hil plant's torque goes off however the collection ends
        ds = collect(sim, signal, args.out, n_traj=args.n_traj, steps=steps, seed=args.seed, meta=meta,
                     progress=_progress_bar)
    print(f"{args.out}: {ds.n_traj} trajectories x {ds.steps} steps, {time.perf_counter() - t0:.1f} s")
    return 0


def _free_decay_plant(args):
    """``collect --free-decay``: the plant with ``reset_perturbation = --perturbation`` (every joint turned from
    rest by a random rotation, N(0, p^2 / n_joint) rad per component, zero velocity) and a zero input signal."""
    if str(getattr(args, "plant", None)) == "hil":
        raise ValueError("--free-decay needs a simulated plant whose reset can turn the joints (the built-in trunk or "
                         "a plant description JSON); got --plant hil, a robot whose reset holds the rest pose")
    p = float(args.perturbation)
    if not (np.isfinite(p) and 0 < p <= 1.0):
        raise ValueError(f"`--perturbation` must be a joint angle in (0, 1] rad, got {args.perturbation}")
    sim = plant_from_args(args, reset_perturbation=p)
    return sim, lambda n, rng: np.zeros((n, sim.nu)), f"free_decay (perturbation {p:g} rad, zero input)"


def cmd_train(args) -> int:
    from .. import GNNConfig, GNNDynamics, TrainConfig, fit, save_model
    from ..data import one_step_samples
    from ..gnn.graph import chain
    from ..io import write_atomic
    from ..train.stability import rest_from_data, stability_report

    force = getattr(args, "force", False)
    check_output_path(args.out, own=MODEL_FILE, force=force)
    history = check_output_path(Path(args.out).with_suffix(".history.csv"), own=HISTORY_CSV, force=force)
    if args.epochs < 1 or args.batch_size < 1 or not (np.isfinite(args.lr) and args.lr > 0):
        raise ValueError(f"need --epochs >= 1, --batch-size >= 1 and a finite --lr > 0, got {args.epochs}, "
                         f"{args.batch_size}, {args.lr}")
    _own_output(args, OUT_MODEL)
    ds = load_dataset_arg(args.data)  # every input opened and checked before training starts
    held = ds if args.eval is None else load_dataset_arg(args.eval, "--eval")
    if held is not ds and not same_period(held.dt, ds.dt):
        raise ValueError(f"--eval {args.eval} has dt={held.dt} s but --data has dt={ds.dt} s")
    if held is not ds and (held.x.shape[-2:] != ds.x.shape[-2:] or held.u.shape[-1] != ds.u.shape[-1]):
        raise ValueError(f"--eval {args.eval} has {held.x.shape[-2]} nodes and {held.u.shape[-1]} inputs but --data "
                         f"has {ds.x.shape[-2]} nodes and {ds.u.shape[-1]} inputs")
    rate = getattr(args, "memory", None)
    plant = None if args.plant is None else matching_plant(plant_for_structure(args), ds.x.shape[-2], ds.u.shape[-1],
                                                           ds.dt)
    if rate is not None:  # a memory model: its network trains on the memory features of the recorded inputs
        from ..gnn.memory import memory_dataset

        ds, held = memory_dataset(ds, rate), (None if held is ds else memory_dataset(held, rate))
        held = ds if held is None else held
    x, u, y = one_step_samples(ds)
    stamp = _training_plant(args, ds)
    graph = chain(x.shape[1]) if plant is None else plant.graph
    init = getattr(args, "init", None)
    if init is None:
        model = GNNDynamics.init(graph, u.shape[1], ds.dt, GNNConfig(), seed=args.seed)
    else:
        model = _init_model(init, ds.x.shape[-2], u.shape[1], ds.dt, rate)
    cfg = TrainConfig(epochs=args.epochs, seed=args.seed, batch_size=args.batch_size, lr=args.lr,
                      rollout_steps=args.rollout_steps, rollout_weight=args.rollout_weight,
                      stability_weight=getattr(args, "stability_weight", 0.0),
                      stability_bound=getattr(args, "stability_bound", 1.0),
                      time_budget=getattr(args, "time_budget", None))
    rest = plant.rest_state() if plant is not None else rest_from_data(ds.x)
    # validation split by whole trajectories (the last tenth), so it is not correlated with training
    n_val = max(1, ds.n_traj // 10)
    n_tr = ds.n_traj - n_val
    split = n_tr * ds.steps
    t0 = time.perf_counter()
    hist = fit(model, x[:split], u[:split], y[:split], config=cfg, val=(x[split:], u[split:], y[split:]),
               trajectories=(ds.x[:n_tr], ds.u[:n_tr]), val_trajectories=(ds.x[n_tr:], ds.u[n_tr:]),
               normalize=init is None, rest=rest, log=print)
    seconds = time.perf_counter() - t0
    if hist.diverged:  # the weights turned non-finite: never write a model (nor its history) from such a run
        raise ValueError(f"training diverged ({hist.stopped}); no model written to {args.out} (try a smaller --lr "
                         f"than {args.lr:g})")
    x_held, u_held = (ds.x[n_tr:], ds.u[n_tr:]) if held is ds else (held.x, held.u)
    report = dated_report(stability_report(model, rest, x_held, u_held),
                          f"the validation trajectories of {Path(args.data).name} ({n_val} trajectories)" if held is ds
                          else f"{Path(args.eval).name} ({held.n_traj} trajectories)")
    if rate is not None:
        from ..gnn.memory import InputMemory

        model = InputMemory(model, rate)
    save_model(args.out, model, report=report, plant=stamp)
    rows = zip(hist.epoch, hist.train_loss, hist.val_loss, hist.lr, hist.elapsed)
    text = "epoch,train_loss,val_loss,lr,elapsed_s\n" + "".join(f"{e},{a:.6e},{b:.6e},{c:.3e},{d:.1f}\n"
                                                              for e, a, b, c, d in rows)
    write_atomic(history, text)
    best = hist.val_loss[hist.best_epoch - 1] if hist.best_epoch else hist.initial_val_loss
    print(f"saved {args.out} and {history.name}: best epoch {hist.best_epoch}, val loss {best:.3e}, "
          f"training time {seconds:.0f} s")
    where = "the validation trajectories" if held is ds else str(args.eval)
    if stamp is None:
        print(f"WARNING: {Path(args.data).name} does not record the plant it was collected on, so {Path(args.out).name} "
              "records no plant fingerprint (pass --plant to record it)", file=sys.stderr)
    else:
        print(f"trained on {stamp.plant} (plant fingerprint {stamp.fingerprint}, recorded in {Path(args.out).name})")
    print(f"stability report (stored in {Path(args.out).name}; open-loop windows from {where}):")
    for line in report.lines():
        print(f"  {line}", file=sys.stderr if line.startswith("WARNING") else sys.stdout)
    if report.unstable:
        hint = "--rollout-steps 10, " if args.rollout_steps == 1 else "more data near rest, "
        if not cfg.stability_weight:
            hint += "--stability-weight 1000 (a penalty on the eigenvalues at rest outside the unit circle), "
        print(f"  try {hint}a longer --rollout-steps or another seed; an unstable model can still serve MPC over a "
              "short horizon, but check its open-loop figures first", file=sys.stderr)
    return 0


def _training_plant(args, ds):
    """The stamp a trained model records: ``--plant``'s, else the dataset's (``collect`` records it); a ``--plant``
    other than the dataset's plant is refused by name."""
    from_data = data_plant_stamp(ds)
    if args.plant is None:
        return from_data
    stamp = plant_stamp(args)
    if from_data is not None and from_data.fingerprint != stamp.fingerprint:
        raise ValueError(f"--data {args.data} was collected on {from_data.plant} (plant fingerprint "
                         f"{from_data.fingerprint}) but --plant is {stamp.plant} (fingerprint {stamp.fingerprint}); "
                         "train on data of the plant the model is for")
    return stamp


def _init_model(path, n_node: int, nu: int, dt: float, rate=None):
    """``train --init``: the GNN model at ``path``, checked against the dataset's nodes, inputs and period (a memory
    model's network, when ``--memory RATE`` asks for the same memory)."""
    from ..io import load_model

    if not Path(path).is_file():
        raise FileNotFoundError(f"--init: no such model file: {path}")
    model = load_model(path)
    has = getattr(model, "rate", None)
    if has != rate:
        raise ValueError(f"--init {path} is {'a model without a memory' if has is None else f'a memory model of rate {has:g}'} "
                         f"but --memory is {'not given' if rate is None else f'{rate:g}'}: they must agree")
    model = model.inner if has is not None else model
    if (model.graph.n_node, model.nu) != (n_node, nu) or not same_period(model.dt, dt):
        raise ValueError(f"--init {path} has M={model.graph.n_node} nodes, nu={model.nu}, dt={model.dt} s but --data "
                         f"has M={n_node}, nu={nu}, dt={dt} s")
    return model


def cmd_evaluate(args) -> int:
    from ..comparison import format_table, shipped_paths, table_one
    from ..registry import default_model, load_any
    from ..sim.local_family import is_member
    from ..sim.sheet_family import is_sheet_member

    if args.model is not None and not Path(args.model).is_file():
        raise FileNotFoundError(f"--model: no such file: {args.model}")
    plant = None if args.plant is None else plant_for_structure(args)
    if args.model is None and plant is not None and (is_member(plant) or is_sheet_member(plant)):  # its family model
        paths = [default_model(plant)]
    elif args.model is None:  # Table I: every shipped model, with the paper's figures
        paths = shipped_paths(DATA)
        if not paths:
            raise FileNotFoundError(f"no shipped model files in {DATA}")
    else:
        paths = [args.model]
    if plant is not None:  # each model must be one of this plant's, or a family GNN moved onto it
        for path in paths:
            model = load_any(path, plant)
            matching_plant(plant, model.n_node, model.nu, model.dt)
    if not Path(args.data).is_file():
        raise FileNotFoundError(f"--data: no such file: {args.data}")
    ds = load_dataset_arg(args.data)
    against = plant_stamp(args) if plant is not None else data_plant_stamp(ds)
    if against is not None:  # each model trained on the plant of the data (or forced, loudly)
        for path in paths:
            check_model_plant(args, path, against)
    if plant is not None and ds.x.shape[-2] != plant.n_node:
        raise ValueError(f"--data {args.data} has M={ds.x.shape[-2]} nodes but the plant has M={plant.n_node} "
                         f"(collect the data on it: `gnnmpc-lite collect --plant {args.plant}"
                         + (f" --nodes {args.nodes}" if getattr(args, "nodes", None) is not None else "") + "`)")
    paper = _is_trunk_data(ds)  # the paper's figures belong to the trunk only
    rows, t0 = [], time.perf_counter()
    for i, path in enumerate(paths):  # one model at a time, so the user sees progress
        sys.stderr.write(f"[{i + 1}/{len(paths)}] {Path(path).name}: open-loop windows ... ")
        sys.stderr.flush()
        rows += table_one([path], args.data, plant=plant)
        sys.stderr.write(f"done ({time.perf_counter() - t0:.0f} s)\n")
    print(format_table(rows, paper=paper))
    if not paper:
        print(f"(no paper column: {Path(args.data).name} was not collected on the trunk of the paper's Table I)",
              file=sys.stderr)
    return 0


def _is_trunk_data(ds) -> bool:
    """Whether a dataset was collected on the built-in trunk (the robot of the paper's Table I column)."""
    plant = str(ds.meta.get("plant", ""))
    return plant == "TrunkSim()" or Path(plant).name == "trunk.json"
