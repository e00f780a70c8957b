r"""Hyper-parameter selection and training of the Table I baselines on the GNN's dataset.

Every baseline is chosen the same way: fit on the first nine tenths of the trajectories (the GNN's training
split, ``gnnmpc-lite train``), score each grid point by the Table I metric — the mean end-effector RMSE of 1 s
open-loop windows (:func:`gnnmpc_lite.data.open_loop_rmse`) — on the last tenth (the GNN's validation
trajectories), keep the best. The structural grid is searched at a fixed ridge, then the ridge for the winning
structure (a coordinate search; :data:`GRIDS`). The grid, every score and the winner are written into the
model's ``meta``. The GNN row of Table I is the shipped model's configuration (``GNNConfig()`` defaults), not
searched.

``python -m gnnmpc_lite.baselines.grid KIND --data TRAIN.npz --out MODEL.npz`` trains one baseline.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time

import numpy as np

from ..data import Dataset, load_dataset, open_loop_rmse, open_loop_view, windows

__all__ = ["GRIDS", "KINDS", "split", "val_score", "select"]

#: Structural grids (searched at ``ridge=1e-6``) and the ridge grid searched for the winner.
GRIDS = {
    "koopman": {"structure": [dict(outputs="tip", delays=d, degree=p) for d in (1, 2) for p in (1, 2)]
                + [dict(outputs="positions", delays=1, degree=p) for p in (1, 2)],
                "ridge": (1e-8, 1e-6, 1e-4, 1e-2)},
    "ssm_orth": {"structure": [dict(delays=d, dim=r, dec_degree=2, dyn_degree=p)
                               for d, r, p in itertools.product((2, 4), (4, 6), (2, 3))],
                 "ridge": (1e-8, 1e-6, 1e-4)},
    "mlp": {"structure": [dict(hidden=(128, 128)), dict(hidden=(256, 256))], "ridge": ()},
}
GRIDS["ssm_opt"] = GRIDS["ssm_orth"]
KINDS = tuple(GRIDS)


def split(ds: Dataset) -> tuple[Dataset, Dataset]:
    """Training and validation trajectories: the first nine tenths and the last tenth (as ``gnnmpc-lite train``)."""
    n_val = max(1, ds.n_traj // 10)
    cut = ds.n_traj - n_val

    def sub(sl):
        return Dataset(ds.x[sl], ds.u[sl], ds.seeds[sl], ds.dt, ds.meta)

    return sub(slice(0, cut)), sub(slice(cut, None))


def val_score(model, val: Dataset, window_s: float = 1.0) -> float:
    """Mean 1 s open-loop end-effector RMSE (mm) on the validation windows (``inf`` if a prediction diverges)."""
    if hasattr(model, "feature_dataset"):  # a memory model: its network on the memory features (Table I's rule)
        val = model.feature_dataset(val)
    xs, us = windows(val, int(round(window_s / val.dt)))
    view = open_loop_view(model)
    with np.errstate(all="ignore"):
        e = 1e3 * open_loop_rmse(view, xs, us)
    return float(np.mean(e)) if np.all(np.isfinite(e)) else float("inf")


def _fit(kind: str, train: Dataset, val: Dataset, params: dict, log):
    if kind == "koopman":
        from .koopman import fit_koopman

        return fit_koopman(train.x, train.u, train.dt, **params)
    if kind in ("ssm_orth", "ssm_opt"):
        from .ssm import fit_ssm

        proj = "orthogonal" if kind == "ssm_orth" else "optimal"
        return fit_ssm(train.x, train.u, train.dt, projection=proj, refine=5, **params)
    from ..data import one_step_samples
    from ..train.loop import TrainConfig
    from .mlp_model import MLPDynamics, fit_mlp

    x, u, y = one_step_samples(train)
    model = MLPDynamics.init(x.shape[1], u.shape[1], train.dt, params["hidden"], seed=0)
    hist = fit_mlp(model, x, u, y, val=one_step_samples(val), config=TrainConfig(),
                   log=log)
    model.meta.update(best_epoch=hist.best_epoch, epochs_run=len(hist.epoch), train_seconds=hist.elapsed[-1])
    return model


def select(kind: str, ds: Dataset, *, log=print, quick: bool = False):
    """Grid-search ``kind`` (one of :data:`KINDS`) on ``ds`` (module docstring); returns the winning model."""
    if kind not in GRIDS:
        raise ValueError(f"`kind` must be one of {KINDS}, got {kind!r}")
    train, val = split(ds)
    grid = GRIDS[kind]
    structures = grid["structure"][:1] if quick else grid["structure"]
    rows, best = [], (np.inf, None, None)
    t0 = time.perf_counter()

    def run(params):
        nonlocal best
        model = _fit(kind, train, val, params, None if kind != "mlp" else log)
        score = val_score(model, val)
        rows.append({**{k: list(v) if isinstance(v, tuple) else v for k, v in params.items()}, "val_rmse_mm": score})
        if log is not None:
            log(f"{kind} {params}: validation RMSE {score:.3f} mm ({time.perf_counter() - t0:.0f} s)")
        if score < best[0]:
            best = (score, params, model)

    base_ridge = {} if kind == "mlp" else {"ridge": 1e-6}
    for params in structures:
        run({**params, **base_ridge})
    if not quick:
        winner = dict(best[1])
        for ridge in grid["ridge"]:
            if ridge != winner.get("ridge"):
                run({**winner, "ridge": ridge})
    score, params, model = best
    model.meta.update(grid=rows, winner={k: list(v) if isinstance(v, tuple) else v for k, v in params.items()},
                      val_rmse_mm=score, selection="mean 1 s open-loop EE RMSE on the last tenth of the trajectories",
                      kind_label=kind)
    return model


def main(argv=None) -> int:
    from .files import save_baseline

    p = argparse.ArgumentParser(prog="python -m gnnmpc_lite.baselines.grid", description=__doc__.split("\n")[0])
    p.add_argument("kind", choices=KINDS, help="which baseline to select and train")
    p.add_argument("--data", required=True, help="training dataset (gnnmpc-lite collect)")
    p.add_argument("--out", required=True, help="model file to write")
    p.add_argument("--quick", action="store_true", help="first grid point only (smoke test)")
    args = p.parse_args(argv)
    from ..fingerprint import dataset_plant

    ds = load_dataset(args.data)
    model = select(args.kind, ds, log=lambda s: print(s, file=sys.stderr, flush=True), quick=args.quick)
    save_baseline(args.out, model, plant=dataset_plant(ds.meta))  # the plant the data records, if it does
    print(f"saved {args.out}: winner {model.meta['winner']}, validation RMSE {model.meta['val_rmse_mm']:.3f} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
