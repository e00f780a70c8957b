"""Table II's training stage: the node models' grids (architectures, the actuator memory, the rollout loss) and the
baselines, in worker processes, every point cached.

Used by :mod:`benchmarks.hardware_table`. Every task is a module function of plain arguments (paths, dicts, a
plant stamp), so a worker process runs it as the main one does: the same seeds and one BLAS thread give the same
bits as a serial run (``tests/hardware/test_hil_profile.py``).

The node models' grids, each point trained from scratch on the baselines' split (the first nine tenths of the
trajectories) and scored by the mean 1 s open-loop end-effector RMSE on the last tenth:

* ``GNN`` (:data:`GNN_GRID`): the default network, a smaller one, and the paper's hardware network (psi 4 x 50,
  phi 8 x 250, messages 50: ``GNNConfig.paper_hardware()``);
* ``GNN-memory`` (:data:`MEMORY_GRID`): the default network with the actuator memory of
  :mod:`gnnmpc_lite.gnn.memory` at two filter rates, alpha = 1 (the last input) and 0.1 (a 0.1 s filter); the paper's
  network is not searched with a memory, which would double the stage's longest task;
* the rollout loss (:data:`ROLLOUT`): the best one-step point of each row fine-tuned with the loss over 20-step
  rollouts (the recipe of the shipped trunk model, ``docs/results/training.md``), kept only where it scores better.

A point's model is cached as ``<name>.npz`` with its row (the grid point, ``val_rmse_mm``, ``train_s``) as
``<name>.json``: delete both to retrain it.
"""

from __future__ import annotations

import functools
import json
import time
from pathlib import Path

from gnnmpc_lite.io import write_atomic
from gnnmpc_lite.timing import blas_threads

#: GNN structures searched (one-step loss, ``epochs`` each): the default, a smaller network, the paper's hardware
#: network. Each row of the stored grid records its training time.
GNN_GRID = [dict(), dict(psi_hidden=(32, 32), msg_dim=16, phi_hidden=(64, 64)),
            dict(psi_hidden=(50,) * 4, msg_dim=50, phi_hidden=(250,) * 8)]
#: The memory GNN's points: the default network with the actuator memory at filter rate ``memory``.
MEMORY_GRID = [dict(memory=1.0), dict(memory=0.1)]
#: The rollout-loss fine-tuning of a row's best one-step point (TrainConfig fields; ``--quick`` shortens it).
ROLLOUT = dict(rollout_steps=20, lr=3e-4, epochs=30, time_budget=300.0)
ROLLOUT_QUICK = dict(rollout_steps=5, lr=3e-4, epochs=1)
#: The workers' log: printed at once (a worker's stdout is a pipe or a file, block-buffered otherwise).
LOG = functools.partial(print, flush=True)


def _row_path(out) -> Path:
    return Path(out).with_suffix(".json")


def cached_row(out):
    """The stored row of the point at ``out`` (``None`` unless both its model and its row exist)."""
    row = _row_path(out)
    return json.loads(row.read_text()) if Path(out).is_file() and row.is_file() else None


def train_gnn_point(params, train_path, epochs, out, plant, log=LOG, init=None, rollout=None):
    """One node-model grid point on the baselines' split of the dataset at ``train_path``: trained (from scratch,
    or fine-tuned from the model file ``init`` with the rollout loss, ``rollout``: TrainConfig fields), saved to
    ``out`` (stamped with ``plant``) with its row beside it, and scored. ``params``: GNNConfig fields and, for a
    memory model, ``memory`` (the filter rate). Returns the row: the point, ``val_rmse_mm``, ``train_s``; a
    cached point (:func:`cached_row`) is returned without training."""
    from gnnmpc_lite import GNNConfig, GNNDynamics, TrainConfig, fit
    from gnnmpc_lite.baselines.grid import split, val_score
    from gnnmpc_lite.data import load_dataset, one_step_samples
    from gnnmpc_lite.gnn.graph import chain
    from gnnmpc_lite.gnn.memory import InputMemory, memory_dataset
    from gnnmpc_lite.io import load_model, save_model

    row = cached_row(out)
    if row is not None:
        log(f"  {Path(out).stem}: cached, validation RMSE {row['val_rmse_mm']:.3f} mm")
        return row
    params = dict(params)
    rate = params.pop("memory", None)
    with blas_threads(1):
        ds = load_dataset(train_path)
        train, val = split(memory_dataset(ds, rate) if rate else ds)
        x, u, y = one_step_samples(train)
        if init is None:
            model = GNNDynamics.init(chain(x.shape[1]), u.shape[1], ds.dt, GNNConfig(**params), seed=0)
            config = TrainConfig(epochs=epochs, seed=0)
            extra = {}
        else:
            model = load_model(init)
            model = model.inner if isinstance(model, InputMemory) else model
            config = TrainConfig(seed=0, **rollout)
            extra = dict(trajectories=(train.x, train.u), val_trajectories=(val.x, val.u), normalize=False)
        t0 = time.perf_counter()
        fit(model, x, u, y, config=config, val=one_step_samples(val), progress=False, **extra)
        seconds = time.perf_counter() - t0
        model = InputMemory(model, rate) if rate else model
        score = val_score(model.inner if rate else model, val)
    save_model(out, model, plant=plant)
    name = {**params, **({"memory": rate} if rate else {})} or "default"
    log(f"  {Path(out).stem} {name}{' + rollout loss' if init else ''}: validation RMSE {score:.3f} mm "
        f"({seconds:.0f} s)")
    row = {**{k: list(v) if isinstance(v, tuple) else v for k, v in params.items()},
           **({"memory": rate} if rate else {}), **({"rollout": dict(rollout)} if init else {}),
           "val_rmse_mm": score, "train_s": seconds}
    write_atomic(_row_path(out), json.dumps(row) + "\n")
    return row


def train_baseline(kind, train_path, quick, out, plant, log=LOG):
    """The baseline ``kind`` selected by its grid (:func:`gnnmpc_lite.baselines.grid.select`) on the dataset at
    ``train_path``, saved to ``out`` stamped with ``plant``."""
    from gnnmpc_lite.baselines.files import save_baseline
    from gnnmpc_lite.baselines.grid import select
    from gnnmpc_lite.data import load_dataset

    with blas_threads(1):
        model = select(kind, load_dataset(train_path), log=lambda s: log(f"  {kind}: {s}"), quick=quick)
    save_baseline(out, model, plant=plant)
    return None


def run_tasks(tasks, jobs: int):
    """``[fn(*args) for fn, args in tasks]``, in ``jobs`` worker processes when ``jobs > 1`` (the standard library's
    process pool; every task a module function of plain arguments, so each result is the one a serial run gives)."""
    if jobs <= 1 or len(tasks) <= 1:
        return [fn(*args) for fn, args in tasks]
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=min(jobs, len(tasks))) as pool:
        futures = [pool.submit(fn, *args) for fn, args in tasks]
        return [f.result() for f in futures]


#: The node-model rows of Table II: label -> (kind, grid).
NODE_ROWS = {"GNN": ("gnn", GNN_GRID), "GNN-memory": ("gnn_memory", MEMORY_GRID)}


def train_models(kinds, work: Path, train_of: dict, epochs: int, quick: bool, jobs: int, plant, log=print) -> dict:
    """Every model of ``kinds`` (``[(label, kind)]``) whose file ``work/hil_<kind>.npz`` is missing: the node rows'
    grid points and the baselines in ``jobs`` processes (the largest network first), then the rollout fine-tuning of
    each node row's best point, then each node row's best of all its points copied to its file. Returns the grid
    rows per node label (``{label: [row, ...]}``, the rollout point last)."""
    from gnnmpc_lite.io import load_model, save_model

    paths = {label: work / f"hil_{kind}.npz" for label, kind in kinds}
    tasks, owners = [], []
    for label, kind in kinds:
        if paths[label].is_file():
            continue
        if label in NODE_ROWS:
            grid = NODE_ROWS[label][1][:1] if quick else NODE_ROWS[label][1]
            for i, params in enumerate(grid):
                point = work / f"hil_{kind}_point{i}.npz"
                tasks.append((train_gnn_point, (params, train_of[kind], epochs, point, plant)))
                owners.append((label, point))
        else:
            tasks.append((train_baseline, (kind, train_of[kind], quick, paths[label], plant)))
            owners.append((label, None))
    order = sorted(range(len(tasks)), key=lambda t: -_size(tasks[t]))  # the longest first: the pool ends together
    if tasks:
        log(f"training {len(tasks)} grid points and models in {min(jobs, len(tasks))} process(es)")
    done = run_tasks([tasks[t] for t in order], jobs)
    rows = [None] * len(tasks)
    for t, row in zip(order, done):
        rows[t] = row
    grids = {}
    for (label, point), row in zip(owners, rows):
        if point is not None:
            grids.setdefault(label, []).append((row, point))
    tune = []
    for label, points in grids.items():
        kind = NODE_ROWS[label][0]
        row, best = min(points, key=lambda rp: rp[0]["val_rmse_mm"])
        params = {k: v for k, v in row.items() if k not in ("val_rmse_mm", "train_s", "rollout")}
        out = work / f"hil_{kind}_rollout.npz"
        tune.append((label, out, (train_gnn_point, (params, train_of[kind], epochs, out, plant, LOG, best,
                                                    ROLLOUT_QUICK if quick else ROLLOUT))))
    for (label, out, _), row in zip(tune, run_tasks([task for *_, task in tune], jobs)):
        grids[label].append((row, out))
    for label, points in grids.items():
        best = min(points, key=lambda rp: rp[0]["val_rmse_mm"])[1]
        save_model(paths[label], load_model(best), plant=plant)
        log(f"  {label}: {best.name} selected")
    return {label: [row for row, _ in points] for label, points in grids.items()}


def _size(task) -> int:
    """A task's rough cost for the pool's order: a GNN point's phi width, a baseline's fixed guess."""
    fn, args = task
    if fn is train_gnn_point:
        params = args[0]
        return sum(params.get("phi_hidden", (128, 128, 128))) * len(params.get("phi_hidden", (128, 128, 128)))
    return 200
