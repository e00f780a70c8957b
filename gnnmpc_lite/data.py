r"""Trajectory datasets: collection from a plant, resumable atomic files, training samples and evaluation windows.

A dataset holds ``n`` trajectories of equal length ``T`` steps:

* ``x (n, T+1, M, 6)`` — measured node states, ``x[:, 0]`` the state after ``reset``;
* ``u (n, T, nu)`` — the inputs applied between them;
* ``seeds (n,)`` — the seed of each trajectory (its excitation signal and reset), so any one regenerates alone.

Training uses one-step samples :math:`(x_t, u_t, x_{t+1})`; evaluation uses open-loop windows: from the
measured :math:`x_{t_0}` the model is rolled out under the recorded inputs and compared with the measurements.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ._checks import as_float_array
from .io import load_arrays, read_scalar, save_arrays

__all__ = ["Dataset", "collect", "load_dataset", "one_step_samples", "windows", "open_loop_rmse"]

DATASET_FORMAT = "gnnmpc-lite/dataset"
DATASET_VERSION = 1


@dataclass(frozen=True)
class Dataset:
    """Trajectories from one plant (see the module docstring for shapes)."""

    x: np.ndarray
    u: np.ndarray
    seeds: np.ndarray
    dt: float
    meta: dict

    @property
    def n_traj(self) -> int:
        """Number of trajectories ``n``."""
        return int(self.x.shape[0])

    @property
    def steps(self) -> int:
        """Control steps per trajectory ``T``."""
        return int(self.u.shape[1])


def _save(path, x, u, seeds, dt, meta) -> None:
    save_arrays(path, {"x": x, "u": u, "seeds": np.asarray(seeds, dtype=np.int64), "dt": np.array(float(dt)),
                       "meta": np.array(json.dumps(meta, sort_keys=True))},
                fmt=DATASET_FORMAT, version=DATASET_VERSION)


def load_dataset(path) -> Dataset:
    """Load and validate a dataset file written by :func:`collect`.

    Checked: ``x (n, T+1, M, 6)`` and ``u (n, T, nu)`` real (float or integer, not bool or complex) and finite,
    every dimension >= 1; ``seeds (n,)`` integers; ``dt`` one finite number > 0; ``meta`` a JSON object.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        On a truncated, corrupted or foreign file, an unknown version, or any of the checks above; the message
        names the file.
    """
    a = load_arrays(path, fmt=DATASET_FORMAT, versions=(DATASET_VERSION,))
    for key in ("x", "u", "seeds"):
        if key not in a:
            raise ValueError(f"{path}: dataset entry `{key}` is missing")
    x, u, seeds = a["x"], a["u"], a["seeds"]
    for key, arr, kinds in (("x", x, "fiu"), ("u", u, "fiu"), ("seeds", seeds, "iu")):
        if arr.dtype.kind not in kinds:
            raise ValueError(f"{path}: dataset entry `{key}` must be {'integer' if kinds == 'iu' else 'real'}, "
                             f"got dtype {arr.dtype}")
    dt = read_scalar(a, "dt", path)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"{path}: dataset `dt` must be a finite number of seconds > 0, got {dt}")
    try:
        meta = json.loads(read_scalar(a, "meta", path, "U"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: dataset `meta` is not valid JSON: {exc}") from exc
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: dataset `meta` must be a JSON object, got {type(meta).__name__}")
    n = x.shape[0] if x.ndim == 4 else -1
    if x.ndim != 4 or x.shape[-1] != 6 or u.ndim != 3 or u.shape[:2] != (n, x.shape[1] - 1) or seeds.shape != (n,):
        raise ValueError(f"{path}: inconsistent dataset shapes x {x.shape}, u {u.shape}, seeds {seeds.shape}; "
                         f"expected x (n, T+1, M, 6), u (n, T, nu), seeds (n,)")
    if min(n, u.shape[1], x.shape[2], u.shape[2]) < 1:
        raise ValueError(f"{path}: dataset has an empty dimension: x {x.shape}, u {u.shape} (need n, T, M, nu >= 1)")
    x, u = x.astype(np.float64, copy=False), u.astype(np.float64, copy=False)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
        bad = np.flatnonzero(~(np.isfinite(x).reshape(n, -1).all(axis=1) & np.isfinite(u).reshape(n, -1).all(axis=1)))
        bad = bad.tolist()
        raise ValueError(f"{path}: dataset holds non-finite values in trajectories {bad}")
    return Dataset(x, u, seeds.astype(np.int64, copy=False), float(dt), meta)


def collect(plant, signal: Callable[[int, np.random.Generator], np.ndarray], path, *, n_traj: int, steps: int,
            seed: int, meta: dict | None = None, progress: Callable[[int, int, float], None] | None = None) -> Dataset:
    r"""Run ``n_traj`` trajectories of ``steps`` control steps on ``plant`` and store them at ``path``.

    Trajectory ``i`` uses seed ``seed + i`` for both ``plant.reset(seed=...)`` and the excitation signal, so it
    is reproducible on its own. After every trajectory the file is rewritten atomically; if ``path`` already
    holds a compatible partial collection (same ``seed``, ``steps``, ``dt`` and ``meta``), the finished
    trajectories are kept and the collection resumes after them. A file holding more than ``n_traj`` is left
    as it is and its first ``n_traj`` trajectories are returned.

    A trajectory whose states are not finite or change shape (a diverged simulation, a lost sensor) is refused
    before it is written: ``ValueError`` names its index and seed, and the file keeps the trajectories before it,
    so a later call resumes there.

    Parameters
    ----------
    plant : object
        Has ``dt``, ``reset(seed=None) -> (M, 6)`` and ``step(u (nu,)) -> (M, 6)``.
    signal : callable
        ``signal(steps, rng) -> (steps, nu)`` input sequence within the plant's limits.
    path : str or Path
    n_traj, steps, seed : int
    meta : dict, optional
        JSON-serialisable description stored with the data (e.g. the signal kind); part of the resume check.
    progress : callable, optional
        ``progress(done, total, eta_seconds)`` after each trajectory.

    Returns
    -------
    Dataset
    """
    for name, val in (("n_traj", n_traj), ("steps", steps)):
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
            raise ValueError(f"`{name}` must be a positive int, got {val!r}")
    meta = dict(meta or {})
    meta.update(seed=int(seed), steps=int(steps))
    path = Path(path)
    xs, us, seeds = [], [], []
    if path.exists():
        old = load_dataset(path)
        if old.meta != meta or old.dt != float(plant.dt):
            raise ValueError(f"{path} holds a different collection (meta {old.meta}, dt {old.dt}); "
                             f"expected meta {meta}, dt {plant.dt}: remove it or choose another path")
        if old.n_traj >= n_traj:
            return Dataset(old.x[:n_traj], old.u[:n_traj], old.seeds[:n_traj], old.dt, old.meta)
        xs, us, seeds = list(old.x), list(old.u), list(old.seeds)
    t0, done_before = time.perf_counter(), len(xs)
    for i in range(len(xs), n_traj):
        s = int(seed) + i
        u_seq = as_float_array(signal(steps, np.random.default_rng(s)), "signal(...)", (steps, None))
        x = [np.asarray(plant.reset(seed=s), dtype=float)]
        for u in u_seq:
            x.append(np.asarray(plant.step(u), dtype=float))
        shape = xs[0].shape[1:] if xs else x[0].shape
        if len(shape) != 2 or shape[1] != 6 or any(xi.shape != shape for xi in x):
            raise ValueError(f"trajectory {i} (seed {s}): plant states must all have shape (M, 6) = {shape}, got "
                             f"{sorted({xi.shape for xi in x})}; {path} keeps the {len(xs)} trajectories before it")
        x = np.array(x)
        if not np.all(np.isfinite(x)):
            k = int(np.flatnonzero(~np.isfinite(x).reshape(len(x), -1).all(axis=1))[0])
            raise ValueError(f"trajectory {i} (seed {s}) has non-finite plant states from step {k} on (diverged?); "
                             f"refused before writing: {path} keeps the {len(xs)} trajectories before it")
        xs.append(x), us.append(u_seq), seeds.append(s)
        _save(path, np.array(xs), np.array(us), seeds, plant.dt, meta)
        if progress is not None:
            rate = (time.perf_counter() - t0) / (i + 1 - done_before)
            progress(i + 1, n_traj, rate * (n_traj - i - 1))
    return load_dataset(path)


def one_step_samples(ds: Dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All one-step samples of a dataset: ``x (S, M, 6)``, ``u (S, nu)``, ``x_next (S, M, 6)``, ``S = n T``."""
    m, nu = ds.x.shape[2], ds.u.shape[2]
    return ds.x[:, :-1].reshape(-1, m, 6), ds.u.reshape(-1, nu), ds.x[:, 1:].reshape(-1, m, 6)


def windows(ds: Dataset, length: int) -> tuple[np.ndarray, np.ndarray]:
    """Non-overlapping open-loop windows of ``length`` steps.

    Returns
    -------
    xs : ndarray, shape (W, length+1, M, 6)
        Measured states of each window (``xs[:, 0]`` is the initial state).
    us : ndarray, shape (W, length, nu)
        Recorded inputs.
    """
    if isinstance(length, bool) or not isinstance(length, (int, np.integer)) or not 1 <= length <= ds.steps:
        raise ValueError(f"`length` must be an int in [1, {ds.steps}], got {length!r}")
    per = ds.steps // length
    xs = np.stack([ds.x[:, w * length:w * length + length + 1] for w in range(per)], axis=1)
    us = np.stack([ds.u[:, w * length:(w + 1) * length] for w in range(per)], axis=1)
    return xs.reshape((-1,) + xs.shape[2:]), us.reshape((-1,) + us.shape[2:])


def open_loop_rmse(model, xs, us, node: int = -1) -> np.ndarray:
    r"""Open-loop position RMSE of one node per window, in metres.

    .. math::

        \mathrm{RMSE}_w = \Bigl(\frac{1}{L} \sum_{t=1}^{L} \lVert \hat p_{w,t} - p_{w,t} \rVert^2\Bigr)^{1/2},
        \qquad \hat x_{w} = \mathrm{rollout}(x_{w,0}, u_w)

    (the metric of the paper's Table I, with ``node=-1`` the end effector).

    Parameters
    ----------
    model : object with ``rollout(x0 (M, 6), us (L, nu)) -> (L+1, M, 6)``
    xs : ndarray, shape (W, L+1, M, 6)
    us : ndarray, shape (W, L, nu)
    node : int

    Returns
    -------
    ndarray, shape (W,)
    """
    xs = as_float_array(xs, "xs", (None, None, None, 6))
    us = as_float_array(us, "us", (xs.shape[0], xs.shape[1] - 1, None))
    out = np.empty(xs.shape[0])
    for w in range(xs.shape[0]):
        pred = model.rollout(xs[w, 0], us[w])
        err = pred[1:, node, :3] - xs[w, 1:, node, :3]
        out[w] = np.sqrt(np.mean(np.sum(err**2, axis=-1)))
    return out
