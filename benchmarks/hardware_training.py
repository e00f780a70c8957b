"""Table II's training stage: the node models' grids (architectures, the actuator memory, the rollout loss) and the
baselines, in worker processes, every point cached.

Used by :mod:`benchmarks.hardware_table`. Every task is a module function of plain arguments (paths, dicts, a
plant stamp), so a worker process runs it as the main one does: the same seeds and one BLAS thread give the same
bits as a serial run (``tests/hardware/test_table_two.py``).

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
``<name>.json``, and reused only for the same point (a changed grid point, number of epochs or fine-tuning, or a
fine-tuning whose starting model was retrained, retrains it); delete both to retrain it anyway. The stage is a task
graph (:func:`training_tasks`, run by :mod:`benchmarks.taskgraph` with the collection before it and the runs after
it): a row's fine-tuning starts as soon as its own points are done, not when the slowest point of every row is.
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
#: The rollout-loss fine-tuning of a row's best one-step point (TrainConfig fields; ``--quick`` shortens it). A
#: fixed number of epochs, not a time budget: how many epochs fit in a budget depends on the machine, so the
#: model would too (about 300 s on the 2-core VM).
ROLLOUT = dict(rollout_steps=20, lr=3e-4, epochs=30)
ROLLOUT_QUICK = dict(rollout_steps=5, lr=3e-4, epochs=1)
#: The workers' log: printed at once (a worker's stdout is a pipe or a file, block-buffered otherwise).
LOG = functools.partial(print, flush=True)


def _row_path(out) -> Path:
    return Path(out).with_suffix(".json")


_SCORES = ("val_rmse_mm", "train_s")


def cached_row(out, point=None):
    """The stored row of the point at ``out``: ``None`` unless both its model and its row exist and, if ``point`` is
    given, the row is of that point (its fields other than the scores equal ``point``)."""
    row = _row_path(out)
    if not (Path(out).is_file() and row.is_file()):
        return None
    stored = json.loads(row.read_text())
    if point is not None and {k: v for k, v in stored.items() if k not in _SCORES} != point:
        return None
    return stored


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

    params = dict(params)
    rate = params.pop("memory", None)
    start = None if init is None else cached_row(init)  # a fine-tuning is of the model it starts from
    point = {**{k: list(v) if isinstance(v, tuple) else v for k, v in params.items()},
             **({"memory": rate} if rate else {}),
             **({"rollout": dict(rollout), "start": {k: v for k, v in (start or {}).items() if k != "train_s"}}
                if init else {"epochs": int(epochs)})}
    row = cached_row(out, point)
    if row is not None:
        log(f"  {Path(out).stem}: cached, validation RMSE {row['val_rmse_mm']:.3f} mm")
        return row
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
    row = {**point, "val_rmse_mm": score, "train_s": seconds}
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


#: The node-model rows of Table II: label -> (kind, grid).
NODE_ROWS = {"GNN": ("gnn", GNN_GRID), "GNN-memory": ("gnn_memory", MEMORY_GRID)}
#: The pool's order (:class:`benchmarks.taskgraph.Task` ``cost``): a row's rollout fine-tuning and its selection
#: start before any other ready task, as they hold up that row's runs.
FOLLOW_UP_COST = 1e6


def select_row(label, points, out, plant, log=LOG) -> list:
    """A node row's model: the best of its points (``[(row, model path)]``, by ``val_rmse_mm``) saved to ``out``
    stamped with ``plant``. Returns the rows, in the order given."""
    from gnnmpc_lite.io import load_model, save_model

    best = min(points, key=lambda rp: rp[0]["val_rmse_mm"])[1]
    save_model(out, load_model(best), plant=plant)
    log(f"  {label}: {Path(best).name} selected")
    return [row for row, _ in points]


def training_tasks(kinds, work: Path, train_of: dict, epochs: int, quick: bool, plant, after: dict) -> list:
    """The training stage as a task graph (:func:`benchmarks.taskgraph.run_graph`) for the models of ``kinds``
    (``[(label, kind)]``): each node row's grid points (the largest network first), the rollout fine-tuning of its
    best point once they are done, and the selection of the row's best of all its points into
    ``work/hil_<kind>.npz`` (task ``<kind>``, its result the row's grid rows); each baseline by its own grid (task
    ``<kind>``). ``after[kind]``: the keys of the tasks that make the model's training data. A baseline whose file
    exists gets no task; a node row whose file exists keeps its tasks, which return its cached points at once."""
    from benchmarks.taskgraph import Task

    tasks = []
    for label, kind in kinds:
        out = work / f"hil_{kind}.npz"
        if label not in NODE_ROWS:
            if not out.is_file():
                tasks.append(Task(kind, train_baseline, (kind, train_of[kind], quick, out, plant), after[kind], 200))
            continue
        grid = NODE_ROWS[label][1][:1] if quick else NODE_ROWS[label][1]
        points = [work / f"hil_{kind}_point{i}.npz" for i in range(len(grid))]
        keys = tuple(f"{kind}/point{i}" for i in range(len(grid)))
        for key, params, point in zip(keys, grid, points):
            tasks.append(Task(key, train_gnn_point, (params, train_of[kind], epochs, point, plant), after[kind],
                              _size(params)))
        rollout = work / f"hil_{kind}_rollout.npz"

        def rollout_args(results, keys=keys, grid=grid, points=points, kind=kind, rollout=rollout):
            best = min(range(len(keys)), key=lambda i: results[keys[i]]["val_rmse_mm"])  # the first of equals
            return (grid[best], train_of[kind], epochs, rollout, plant, LOG, points[best],
                    ROLLOUT_QUICK if quick else ROLLOUT)

        def select_args(results, keys=keys, points=points, label=label, kind=kind, rollout=rollout, out=out):
            rows = [results[k] for k in keys] + [results[f"{kind}/rollout"]]
            return (label, list(zip(rows, points + [rollout])), out, plant)

        tasks.append(Task(f"{kind}/rollout", train_gnn_point, rollout_args, keys, FOLLOW_UP_COST))
        tasks.append(Task(kind, select_row, select_args, keys + (f"{kind}/rollout",), FOLLOW_UP_COST))
    return tasks


def _size(params) -> int:
    """A grid point's rough cost for the pool's order: its phi width times its depth."""
    phi = params.get("phi_hidden", (128, 128, 128))
    return sum(phi) * len(phi)
