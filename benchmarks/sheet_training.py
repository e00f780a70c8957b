"""The sheet's GNN: collect small sheets (at most 100 nodes), train one model, check its transfer up to 32 x 32.

Recipe: trajectories of the sheets ``--train-sides`` (default 4, 6 and 9: 16, 36 and 81 nodes) are collected with
the same input sequences (mixed excitation), every trajectory starting from rest moved by ``--start-perturbation``
per disc coordinate (so the out-of-plane motion, which no input drives, is in the data too); the sheets stack into
one disjoint graph with their node attributes and rest states (:mod:`gnnmpc_lite.sim.sheet_family`), and the library's own
``fit`` trains on it (rollout loss, the paper's pooled loss weight, the rest-stability penalty). The stability
report is computed on the largest training sheet, on which the model is saved (``sheet_model`` moves it to any
sheet).

Evaluation (``--eval-sides``, default 5 10 20 32): held-out quasi-periodic runs (seeds from 10_000, never used in
training) on MuJoCo; the 1 s open-loop RMSE of the centre disc against the no-motion predictor (it stays where it
is), and the spectral radius of the rest linearization (sparse ARPACK for large M); MuJoCo's time per step. Results
go to a JSON file and a plot.

Usage::

    python -m benchmarks.sheet_training                       # the shipped data/sheet_gnn.npz
    python -m benchmarks.sheet_training --evaluate-only --model data/sheet_gnn.npz

CPU: about 10 min on one core for the default recipe (589 s of training, under a minute of collection and
evaluation); run it with ``OPENBLAS_NUM_THREADS=1`` on a shared machine.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

EVAL_SEED = 10_000


def union_graph(graphs):
    """Disjoint union of ``graphs`` (the nodes of each contiguous, in order)."""
    from gnnmpc_lite.gnn.graph import Graph

    s, r, off = [], [], 0
    for g in graphs:
        s.append(g.senders + off), r.append(g.receivers + off)
        off += g.n_node
    return Graph(np.concatenate(s), np.concatenate(r), off)


def collect_sheet(n: int, n_traj: int, steps: int, seed: int, work: Path, start_perturbation: float, log=print):
    """Dataset of the ``n`` x ``n`` sheet (cached under ``work``); trajectory ``i`` from seed ``seed + i``."""
    from dataclasses import asdict

    from gnnmpc_lite.data import collect
    from gnnmpc_lite.sim.excitation import excitation_signal
    from gnnmpc_lite.sim.sheet_family import SheetParams, sheet

    plant = sheet(n, n, reset_perturbation=start_perturbation * np.sqrt(3 * n * n))  # sigma / sqrt(n_joint)
    sig = excitation_signal("mixed", plant.dt, plant.u_min, plant.u_max)
    path = work / f"sheet_{n}x{n}_mixed_{seed}_{steps}_p{start_perturbation:g}.npz"
    meta = {"family": "sheet", "side": n, "kind": "mixed", "params": asdict(SheetParams()),
            "start_perturbation": start_perturbation}
    t0 = time.perf_counter()
    ds = collect(plant, sig, path, n_traj=n_traj, steps=steps, seed=seed, meta=meta)
    log(f"  sheet {n}x{n}: {ds.n_traj} x {steps} steps in {time.perf_counter() - t0:.0f} s -> {path.name}")
    return ds


def spectral_radius_at_rest(model, n: int) -> float:
    """:math:`\\rho(A)` of the rest linearization of ``model`` on the ``n`` x ``n`` sheet (dense up to 6M = 600)."""
    from gnnmpc_lite.sim.sheet_family import rest_states
    from gnnmpc_lite.train.stability import sparse_spectral_radius

    lin = model.linearize(rest_states(n, n)[None], np.zeros((1, model.nu)))
    return sparse_spectral_radius(lin.sparse_A(0), dense_max=600)


def open_loop(model, plant, seed: int, steps: int = 100):
    """1 s open-loop RMSE (m) of the centre disc: model and no-motion, on one held-out quasi-periodic run."""
    from gnnmpc_lite.sim.excitation import quasi_periodic

    us = quasi_periodic(steps, plant.dt, plant.u_min, plant.u_max, seed)
    xs = [plant.reset(seed=seed)]
    t0 = time.perf_counter()
    for u in us:
        xs.append(plant.step(u))
    sim = (time.perf_counter() - t0) / steps
    xs = np.array(xs)
    pred = model.rollout(xs[0], us)
    err = np.sqrt(np.mean(np.sum((pred[1:, -1, :3] - xs[1:, -1, :3]) ** 2, axis=-1)))
    still = np.sqrt(np.mean(np.sum((xs[1:, -1, :3] - xs[0, -1, :3]) ** 2, axis=-1)))
    return float(err), float(still), sim, xs, pred


def evaluate(model, sides, n_runs: int, log=print) -> list:
    """Held-out open-loop error against no motion, rest spectral radius and MuJoCo time per sheet size."""
    from gnnmpc_lite.sim.sheet_family import sheet, sheet_model

    rows = []
    for n in sides:
        plant, mm = sheet(n, n), sheet_model(model, n, n)
        runs = [open_loop(mm, plant, EVAL_SEED + i)[:3] for i in range(n_runs)]
        err, still, sim = (np.array(v) for v in zip(*runs))
        rho = spectral_radius_at_rest(mm, n)
        row = dict(side=n, M=n * n, rmse_mm=1e3 * float(err.mean()), still_mm=1e3 * float(still.mean()),
                   ratio_still=float(err.mean() / still.mean()), rho_rest=float(rho),
                   mujoco_ms_per_step=1e3 * float(np.median(sim)), n_runs=n_runs)
        log(f"  {n}x{n} (M={n * n}): centre RMSE {row['rmse_mm']:.4f} mm, no-motion {row['still_mm']:.4f} mm (ratio "
            f"{row['ratio_still']:.3f}), rho at rest {rho:.6f}, MuJoCo {row['mujoco_ms_per_step']:.2f} ms/step")
        rows.append(row)
    return rows


def train(args, log=print):
    from gnnmpc_lite import GNNConfig, GNNDynamics, TrainConfig, fit, save_model
    from gnnmpc_lite.data import Dataset, one_step_samples
    from gnnmpc_lite.gnn.graph import grid
    from gnnmpc_lite.sim.sheet_family import node_attributes, node_order, rest_states, sheet_model
    from gnnmpc_lite.train.stability import stability_report

    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    sides = tuple(args.train_sides)
    if max(sides) ** 2 > 100:
        raise SystemExit(f"--train-sides: the sheets trained on have at most 100 nodes, got {max(sides)}^2")
    log(f"collecting sheets {sides}: {args.n_traj} training + {args.n_val} validation trajectories of {args.steps} steps")
    dss = [collect_sheet(n, args.n_traj + args.n_val, args.steps, args.seed, work, args.start_perturbation, log)
           for n in sides]
    x = np.concatenate([d.x for d in dss], axis=2)  # the sheets side by side, the same inputs
    u = dss[0].u
    for d in dss[1:]:
        assert np.array_equal(d.u, u), "the sheets must share the input sequences"
    attr = np.concatenate([node_attributes(n, n) for n in sides])
    rest = np.concatenate([rest_states(n, n) for n in sides])
    graph = union_graph([grid(n, n, node_order(n, n)) for n in sides])
    config = GNNConfig(psi_hidden=tuple(args.psi), msg_dim=args.msg, phi_hidden=tuple(args.phi), attr_dim=attr.shape[1],
                       rest_offset=True, attr_input=True)
    model = GNNDynamics.init(graph, u.shape[-1], dss[0].dt, config, seed=args.seed, node_attr=attr, node_rest=rest)
    n_tr = args.n_traj
    tr = Dataset(x[:n_tr], u[:n_tr], np.arange(n_tr), dss[0].dt, {})
    va = Dataset(x[n_tr:], u[n_tr:], np.arange(args.n_val), dss[0].dt, {})
    samples = one_step_samples(tr)
    weight = 1.0 / np.maximum((samples[2] - samples[0]).reshape(-1, 6).var(axis=0), 1e-18)  # pooled (the paper's)
    hist_all, t0 = [], time.perf_counter()
    for stage, (epochs, lr, mu) in enumerate(args.stages):
        cfg = TrainConfig(epochs=int(epochs), batch_size=args.batch_size, lr=lr, seed=args.seed + stage,
                          rollout_steps=args.rollout_steps, rollout_weight=1.0, patience=3, stop_patience=8,
                          l2=args.l2, stability_weight=mu, stability_bound=args.stability_bound)
        log(f"stage {stage + 1}: {int(epochs)} epochs, lr {lr:g}, stability weight {mu:g}")
        hist = fit(model, *samples, config=cfg, val=one_step_samples(va), trajectories=(tr.x, tr.u),
                   val_trajectories=(va.x, va.u), weight=weight, log=lambda line: log("  " + line),
                   normalize=stage == 0, rest=rest if mu > 0 else None)
        hist_all.append(dict(best_epoch=hist.best_epoch, epochs=len(hist.epoch)))
    seconds = time.perf_counter() - t0
    big = max(sides)
    off = sum(n * n for n in sides[:-1])
    saved = sheet_model(model, big, big)
    report = stability_report(saved, rest_states(big, big), va.x[..., off:, :], va.u)
    save_model(args.out, saved, report=report)
    log(f"saved {args.out}: training {seconds:.0f} s")
    for line in report.lines():
        log("  " + line)
    return saved, dict(train_s=seconds, stages=hist_all, phi_flops=saved.phi.flops_forward(),
                       psi_flops=saved.psi.flops_forward())


def plot(rows, path):
    import matplotlib.pyplot as plt

    ms = [r["M"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    ax[0].loglog(ms, [r["rmse_mm"] for r in rows], "o-", label="GNN (trained on M <= 100)")
    ax[0].loglog(ms, [r["still_mm"] for r in rows], "s--", label="no motion")
    ax[0].set_xlabel("nodes M = nx ny"), ax[0].set_ylabel("1 s open-loop centre RMSE (mm)"), ax[0].legend()
    ax[1].semilogx(ms, [r["rho_rest"] - 1 for r in rows], "o-")
    ax[1].axhline(1e-3, color="r", ls=":", label="target 1 + 1e-3")
    ax[1].set_xlabel("nodes M"), ax[1].set_ylabel("spectral radius at rest - 1"), ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _stage(text: str) -> tuple:
    parts = text.split(":")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"a stage is EPOCHS:LR:STABILITY_WEIGHT, got {text!r}")
    return int(parts[0]), float(parts[1]), float(parts[2])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="data/sheet_gnn.npz", help="model file to write (default %(default)s)")
    ap.add_argument("--model", default=None, help="with --evaluate-only: the model to evaluate (default --out)")
    ap.add_argument("--evaluate-only", action="store_true", help="skip training (default off)")
    ap.add_argument("--results", default="data/sheet_eval.json", help="JSON results (default %(default)s)")
    ap.add_argument("--plot", default="docs/figures/sheet_transfer.png", help="figure (default %(default)s)")
    ap.add_argument("--work", default="/tmp/gnnmpc_sheet", help="dataset cache folder (default %(default)s)")
    ap.add_argument("--train-sides", type=int, nargs="+", default=[4, 6, 9],
                    help="sides n of the n x n sheets trained on, n^2 <= 100 (default 4 6 9)")
    ap.add_argument("--eval-sides", type=int, nargs="+", default=[5, 10, 20, 32],
                    help="sides of the sheets evaluated (default 5 10 20 32)")
    ap.add_argument("--n-traj", type=int, default=16, help="training trajectories per sheet (default 16)")
    ap.add_argument("--n-val", type=int, default=3, help="validation trajectories per sheet (default 3)")
    ap.add_argument("--steps", type=int, default=300, help="control steps per trajectory (default 300)")
    ap.add_argument("--n-runs", type=int, default=2, help="held-out runs per evaluated sheet (default 2)")
    ap.add_argument("--start-perturbation", type=float, default=2e-4,
                    help="std (m) of each disc coordinate's offset from rest at a trajectory's start (default 2e-4)")
    ap.add_argument("--phi", type=int, nargs="+", default=[64, 64], help="phi hidden widths (default 64 64)")
    ap.add_argument("--psi", type=int, nargs="+", default=[32], help="psi hidden widths (default 32)")
    ap.add_argument("--msg", type=int, default=16, help="message size (default 16)")
    ap.add_argument("--stages", type=_stage, nargs="+", default=[(30, 2e-3, 0.0), (10, 5e-4, 1000.0)],
                    help="training stages EPOCHS:LR:STABILITY_WEIGHT, each continuing the last (default 30:2e-3:0 "
                         "10:5e-4:1000)")
    ap.add_argument("--batch-size", type=int, default=128, help="minibatch size (default 128)")
    ap.add_argument("--rollout-steps", type=int, default=10, help="rollout-loss horizon H (default 10)")
    ap.add_argument("--l2", type=float, default=1e-6, help="weight decay on the weight matrices (default 1e-6)")
    ap.add_argument("--stability-bound", type=float, default=0.99,
                    help="radius the rest-stability penalty pushes the stacked sheets' eigenvalues inside "
                         "(default 0.99)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the data and the weights (default 0)")
    args = ap.parse_args(argv)
    from gnnmpc_lite.io import load_model, write_atomic
    from gnnmpc_lite.timing import dgemm_gflops

    for p in (args.results, args.plot) + (() if args.evaluate_only else (args.out,)):
        if Path(p).is_dir():
            raise SystemExit(f"{p} is a directory; expected a file path")
    gflops = dgemm_gflops()
    print(f"dgemm {gflops:.1f} GFLOP/s (single thread)")
    info = {}
    if args.evaluate_only:
        model = load_model(args.model or args.out)
    else:
        model, info = train(args)
    print("held-out evaluation (quasi-periodic, seeds from 10000):")
    rows = evaluate(model, args.eval_sides, args.n_runs)
    cfg = model.config
    out = dict(model=str(args.model or args.out), phi=list(cfg.phi_hidden), psi=list(cfg.psi_hidden),
               msg=cfg.msg_dim, dgemm_gflops=gflops, train=info, rows=rows,
               recipe=" ".join(sys.argv[1:]) if argv is None else " ".join(argv))
    write_atomic(args.results, json.dumps(out, indent=1))
    plot(rows, args.plot)
    print(f"wrote {args.results} and {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
