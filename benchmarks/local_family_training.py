"""The local trunk family's GNN: collect small members, train one model, check its transfer to M = 100 and 1000.

Recipe: trajectories of the members ``--train-sizes`` (default 6, 12 and 30 discs, all <= 30) are
collected with the same input sequences, so the members stack into one disjoint graph of 48 nodes with their node
attributes and rest states (:mod:`gnnmpc_lite.sim.local_family`); the library's own ``fit`` trains on it (the
rollout loss, patience schedule; per-node weights by default, the pooled weight with ``--pooled-weight``, which the
shipped model used), and the stability report is computed on the 30-disc member. The
model is saved on the 30-disc chain (``on_graph`` moves it to any member).

Evaluation (``--eval-sizes``, default 10 30 100 1000): held-out quasi-periodic runs (seeds from 10_000, never
used in training) of every member on MuJoCo; 1 s open-loop end-effector RMSE of the model next to the no-motion
predictor (the tip stays where it is), and the spectral radius of the linearization at rest (sparse ARPACK for
large M). Results go to a JSON file and a plot.

Usage::

    python -m benchmarks.local_family_training --out data/local_trunk_gnn.npz --epochs 25 --pooled-weight  # shipped
    python -m benchmarks.local_family_training --evaluate-only --model data/local_trunk_gnn.npz
    python -m benchmarks.local_family_training --phi 64 64 --psi 32 --msg 16 --out /tmp/small.npz

The candidate ``data/local_trunk_gnn_candidate.npz`` (11 attributes, ``pre_s`` included; docs/high_dimension.md):
stage 1 ``--epochs 70 --pooled-weight --out /tmp/s1.npz``, then each continuing the previous (``--init``) with
``--pooled-weight`` and: ``--lr 5e-4 --l2 1e-4 --z-weight 0.3 --epochs 20``; ``--lr 5e-4 --l2 1e-3 --z-weight 0.3
--epochs 20``; the same with ``--start-perturbation 1e-6 --epochs 10``; ``--lr 5e-4 --l2 1e-3 --start-perturbation
1e-6 --epochs 10`` (the candidate). The shipped ``data/local_trunk_gnn.npz`` continues the candidate with the
rest-stability penalty: ``--pooled-weight --lr 5e-4 --l2 1e-3 --start-perturbation 1e-6 --stability-weight 1000
--epochs 10``, then ``--lr 3e-4 --epochs 6 --stability-bound 0.985`` (the same options otherwise).

Domain randomisation (docs/high_dimension.md "One model for a range of physics"): ``--randomize K`` stacks ``K`` slots
of members of drawn physics (:func:`gnnmpc_lite.sim.local_physics.randomized_params`) beside the nominal ones, driven
by the same inputs; ``--physics`` gives the model the members' physics as node attributes (an ``--init`` model of the
table is widened with zero weights on them); ``--nominal-weight`` weighs the nominal members' nodes more. The shipped
``data/local_trunk_gnn_randomized.npz``: ``--init data/local_trunk_gnn.npz --physics --randomize 6 --nominal-weight 4
--pooled-weight --lr 1e-3 --l2 1e-3 --start-perturbation 1e-6 --stability-weight 1000 --stability-bound 0.985
--n-traj 16 --n-val 4 --epochs 32``.

CPU heavy: run it with ``nice -n 10`` and single-threaded BLAS on a shared machine.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

EVAL_SEED = 10_000


def union_graph(sizes):
    """Disjoint union of ``chain(M)`` for ``M`` in ``sizes`` (nodes of each member contiguous)."""
    from gnnmpc_lite.gnn.graph import Graph, chain

    s, r, off = [], [], 0
    for m in sizes:
        g = chain(m)
        s.append(g.senders + off), r.append(g.receivers + off)
        off += m
    return Graph(np.concatenate(s), np.concatenate(r), off)


def collect_member(m: int, n_traj: int, steps: int, seed: int, kind: str, work: Path, log=print,
                   start_perturbation: float = 0.0, params=None):
    """Dataset of member ``m`` (cached under ``work``), trajectory ``i`` from seed ``seed + i``; with
    ``start_perturbation > 0`` every trajectory starts from rest moved by i.i.d. N(0, sigma^2) per disc coordinate
    (``sigma = start_perturbation`` m), which excites every mode (the axial zig-zag too) near rest. ``params``: the
    member's ``LocalTrunkParams`` (default nominal; another member's file name carries a hash of them)."""
    import hashlib
    from dataclasses import asdict

    from gnnmpc_lite.data import collect
    from gnnmpc_lite.sim.excitation import excitation_signal
    from gnnmpc_lite.sim.local_family import LocalTrunkParams, local_trunk

    p = LocalTrunkParams() if params is None else params
    plant = local_trunk(m, p, reset_perturbation=start_perturbation * np.sqrt(3 * m))  # MujocoPlant: sigma / sqrt(n_joint)
    sig = excitation_signal(kind, plant.dt, plant.u_min, plant.u_max)
    tag = f"_p{start_perturbation:g}" if start_perturbation else ""
    if p != LocalTrunkParams():
        tag += "_" + hashlib.sha256(json.dumps(asdict(p), sort_keys=True).encode()).hexdigest()[:10]
    path = work / f"local_trunk_{m}_{kind}_{seed}_{steps}{tag}.npz"
    t0 = time.perf_counter()
    meta = {"family": "local_trunk", "M": m, "kind": kind, "params": asdict(p)}  # resume check
    if start_perturbation:
        meta["start_perturbation"] = start_perturbation
    ds = collect(plant, sig, path, n_traj=n_traj, steps=steps, seed=seed, meta=meta)
    if log is not None:
        log(f"  member M={m}: {ds.n_traj} x {steps} steps ({kind}) in {time.perf_counter() - t0:.0f} s -> {path.name}")
    return ds


def randomized_members(sizes, n_slots: int, n_traj: int, steps: int, seed: int, work: Path, width: int, log=print,
                       start_perturbation: float = 0.0):
    """Members of drawn physics to stack beside the nominal ones: ``(x (n_traj, steps+1, n_slots sum M, 6), attr,
    rest, params)``. Slot ``j`` holds the members ``sizes``, each with its own
    :func:`~gnnmpc_lite.sim.local_physics.randomized_params` of seed ``(seed, j, M)``, driven by the nominal members'
    input sequences (trajectory ``i`` from seed ``seed + i``), so every member stacks into one disjoint graph with its
    own static node attributes (``width`` columns: the table, or the table and the physics)."""
    from gnnmpc_lite.sim.local_family import node_attributes, rest_states
    from gnnmpc_lite.sim.local_physics import randomized_params

    xs, attrs, rests, drawn, t0 = [], [], [], [], time.perf_counter()
    for j in range(n_slots):
        for m in sizes:
            p = randomized_params((seed, j, m))
            d = collect_member(m, n_traj, steps, seed, "mixed", work, None, start_perturbation, p)
            xs.append(d.x), attrs.append(node_attributes(m, width, p)), rests.append(rest_states(m, p))
            drawn.append(p)
    log(f"  {n_slots} randomised slots of members {tuple(sizes)}: {len(drawn)} members x {n_traj} trajectories in "
        f"{time.perf_counter() - t0:.0f} s")
    return np.concatenate(xs, axis=2), np.concatenate(attrs), np.concatenate(rests), drawn


def member_model(model, m: int):
    from gnnmpc_lite.sim.local_family import member_model as move

    return move(model, m)


def spectral_radius_at_rest(model, m: int, dense_max: int = 600) -> float:
    r""":math:`\rho(A)` of the ``m``-disc member's linearization at rest, zero input: dense up to ``6M = dense_max``,
    then :func:`gnnmpc_lite.train.stability.sparse_spectral_radius` (Arnoldi, shift-invert on a ring of the circle and a
    climb to the top of the eigenvalue branch: a search from the real axis can miss the top complex pair)."""
    from gnnmpc_lite.sim.local_family import rest_states
    from gnnmpc_lite.train.stability import sparse_spectral_radius

    lin = model.linearize(rest_states(m)[None], np.zeros((1, model.nu)))
    return sparse_spectral_radius(lin.sparse_A(0), dense_max=dense_max)


def evaluate(model, sizes, n_runs: int, steps: int = 100, log=print) -> list[dict]:
    """Held-out open-loop 1 s EE RMSE (model and no-motion), spectral radius at rest, per member size."""
    from gnnmpc_lite.sim.excitation import quasi_periodic
    from gnnmpc_lite.sim.local_family import local_trunk

    rows = []
    for m in sizes:
        plant, mm = local_trunk(m), member_model(model, m)
        errs, still, sim_s = [], [], []
        for i in range(n_runs):
            seed = EVAL_SEED + i
            us = quasi_periodic(steps, plant.dt, plant.u_min, plant.u_max, seed)
            xs = [plant.reset(seed=seed)]
            t0 = time.perf_counter()
            for u in us:
                xs.append(plant.step(u))
            sim_s.append((time.perf_counter() - t0) / steps)
            xs = np.array(xs)
            pred = mm.rollout(xs[0], us)
            errs.append(np.sqrt(np.mean(np.sum((pred[1:, -1, :3] - xs[1:, -1, :3]) ** 2, axis=-1))))
            still.append(np.sqrt(np.mean(np.sum((xs[1:, -1, :3] - xs[0, -1, :3]) ** 2, axis=-1))))
        rho = spectral_radius_at_rest(mm, m)
        row = dict(M=m, rmse_mm=1e3 * float(np.mean(errs)), still_mm=1e3 * float(np.mean(still)),
                   ratio_still=float(np.mean(errs) / np.mean(still)), rho_rest=rho,
                   mujoco_ms_per_step=1e3 * float(np.median(sim_s)), n_runs=n_runs)
        log(f"  M={m:5d}: EE RMSE {row['rmse_mm']:.3f} mm, no-motion {row['still_mm']:.3f} mm "
            f"(ratio {row['ratio_still']:.3f}), rho at rest {rho:.6f}, MuJoCo {row['mujoco_ms_per_step']:.1f} ms/step")
        rows.append(row)
    return rows


def train(args, log=print):
    from gnnmpc_lite import GNNConfig, GNNDynamics, TrainConfig, fit, save_model
    from gnnmpc_lite.data import one_step_samples
    from gnnmpc_lite.sim.local_family import N_ATTR, N_ATTR_PHYS, node_attributes, rest_states
    from gnnmpc_lite.train.stability import stability_report

    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    sizes = tuple(args.train_sizes)
    log(f"collecting members {sizes}: {args.n_traj} training + {args.n_val} validation trajectories of {args.steps} steps")
    dss = [collect_member(m, args.n_traj + args.n_val, args.steps, args.seed, "mixed", work, log,
                          args.start_perturbation) for m in sizes]
    x = np.concatenate([d.x for d in dss], axis=2)  # (n, T+1, sum M, 6): the members side by side, same inputs
    u = dss[0].u
    for d in dss[1:]:
        assert np.array_equal(d.u, u), "members must share the input sequences"
    width = N_ATTR_PHYS if args.physics else N_ATTR
    attr = np.concatenate([node_attributes(m, width) for m in sizes])
    rest = np.concatenate([rest_states(m) for m in sizes])
    union = list(sizes)
    if args.randomize:  # domain randomisation: members of drawn physics beside the nominal ones, same inputs
        xr, ar, rr, _ = randomized_members(sizes, args.randomize, args.n_traj + args.n_val, args.steps, args.seed,
                                           work, width, log, args.start_perturbation)
        x, attr, rest = np.concatenate([x, xr], axis=2), np.concatenate([attr, ar]), np.concatenate([rest, rr])
        union += list(sizes) * args.randomize
    config = GNNConfig(psi_hidden=tuple(args.psi), msg_dim=args.msg, phi_hidden=tuple(args.phi),
                       attr_dim=attr.shape[1], rest_offset=True, attr_input=not args.no_attr_input)
    if args.init is None:
        model = GNNDynamics.init(union_graph(union), u.shape[-1], dss[0].dt, config, seed=args.seed, node_attr=attr,
                                 node_rest=rest)
    else:  # continue training a saved family model (its architecture; the union of the members again)
        from gnnmpc_lite.io import load_model
        from gnnmpc_lite.sim.local_physics import with_physics_attributes

        model = load_model(args.init)
        if args.physics and model.config.attr_dim == N_ATTR:  # zero weights on the physics: the same function
            model = with_physics_attributes(model)
        model = model.on_graph(union_graph(union), attr, rest)
        log(f"continuing from {args.init} ({model.config})")
    n_tr = args.n_traj
    from gnnmpc_lite.data import Dataset

    tr = Dataset(x[:n_tr], u[:n_tr], np.arange(n_tr), dss[0].dt, {})
    va = Dataset(x[n_tr:], u[n_tr:], np.arange(args.n_val), dss[0].dt, {})
    cfg = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                      rollout_steps=args.rollout_steps, rollout_weight=args.rollout_weight, patience=4,
                      stop_patience=10, l2=args.l2, stability_weight=args.stability_weight,
                      stability_bound=args.stability_bound)
    t0 = time.perf_counter()
    samples = one_step_samples(tr)
    weight = None  # fit's default: every node's own increment scale (train.node_weights)
    if args.pooled_weight:  # the paper's weight: one inverse variance per state component, pooled over nodes
        weight = 1.0 / np.maximum((samples[2] - samples[0]).reshape(-1, 6).var(axis=0), 1e-12)
    if args.randomize and args.nominal_weight != 1.0:  # the nominal members' nodes (the first ones) weigh more
        from gnnmpc_lite.train import node_weights

        weight = node_weights(samples[0], samples[2]) if weight is None else np.tile(weight, (x.shape[2], 1))
        weight[:sum(sizes)] *= args.nominal_weight
    if args.z_weight != 1.0:  # the axial components: MuJoCo's implicit damping makes them not quite one-hop local
        from gnnmpc_lite.train import node_weights

        weight = node_weights(samples[0], samples[2]) if weight is None else weight.copy()
        weight[..., [2, 5]] *= args.z_weight
    hist = fit(model, *samples, config=cfg, val=one_step_samples(va), trajectories=(tr.x, tr.u),
               val_trajectories=(va.x, va.u), weight=weight, log=lambda line: log("  " + line),
               normalize=args.init is None,  # a continued model keeps the feature scalings its weights were fitted to
               rest=rest if args.stability_weight > 0 else None)
    seconds = time.perf_counter() - t0
    m30 = member_model(model, max(sizes))
    off = sum(sizes[:-1])
    report = stability_report(m30, rest_states(max(sizes)), va.x[..., off:off + max(sizes), :], va.u)
    from gnnmpc_lite.fingerprint import plant_fingerprint

    family = plant_fingerprint(Path(__file__).resolve().parents[1] / "data" / "plants" / "local_trunk_30.json")
    save_model(args.out, m30, report=report, plant=family)  # the generator with default params: every size matches
    log(f"saved {args.out}: best epoch {hist.best_epoch}, training {seconds:.0f} s")
    for line in report.lines():
        log("  " + line)
    return m30, dict(train_s=seconds, best_epoch=hist.best_epoch, epochs=len(hist.epoch), randomize=args.randomize,
                     physics=args.physics, nominal_weight=args.nominal_weight, n_traj=args.n_traj,
                     phi_flops=m30.phi.flops_forward(), psi_flops=m30.psi.flops_forward())


def plot(rows, path):
    import matplotlib.pyplot as plt

    ms = [r["M"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    ax[0].loglog(ms, [r["rmse_mm"] for r in rows], "o-", label="GNN (trained on M <= 30)")
    ax[0].loglog(ms, [r["still_mm"] for r in rows], "s--", label="no motion")
    ax[0].set_xlabel("discs M"), ax[0].set_ylabel("1 s open-loop EE RMSE (mm)"), ax[0].legend()
    ax[1].semilogx(ms, [r["rho_rest"] - 1 for r in rows], "o-")
    ax[1].axhline(1e-3, color="r", ls=":", label="target 1 + 1e-3")
    ax[1].set_xlabel("discs M"), ax[1].set_ylabel("spectral radius at rest - 1"), ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="data/local_trunk_gnn.npz", help="model file to write (default %(default)s)")
    ap.add_argument("--model", default=None, help="with --evaluate-only: the model to evaluate (default --out)")
    ap.add_argument("--evaluate-only", action="store_true", help="skip training (default off)")
    ap.add_argument("--results", default="data/local_trunk_eval.json", help="JSON results (default %(default)s)")
    ap.add_argument("--plot", default="docs/figures/local_trunk_transfer.png", help="figure (default %(default)s)")
    ap.add_argument("--work", default="/tmp/gnnmpc_local_family", help="dataset cache folder (default %(default)s)")
    ap.add_argument("--train-sizes", type=int, nargs="+", default=[6, 12, 30], help="members trained on (default 6 12 30)")
    ap.add_argument("--eval-sizes", type=int, nargs="+", default=[10, 30, 100, 1000],
                    help="members evaluated (default 10 30 100 1000)")
    ap.add_argument("--n-traj", type=int, default=24, help="training trajectories per member (default 24)")
    ap.add_argument("--n-val", type=int, default=4, help="validation trajectories per member (default 4)")
    ap.add_argument("--steps", type=int, default=300, help="control steps per trajectory (default 300)")
    ap.add_argument("--n-runs", type=int, default=3, help="held-out runs per evaluated member (default 3)")
    ap.add_argument("--phi", type=int, nargs="+", default=[64, 64], help="phi hidden widths (default 64 64)")
    ap.add_argument("--psi", type=int, nargs="+", default=[32], help="psi hidden widths (default 32)")
    ap.add_argument("--msg", type=int, default=16, help="message size (default 16)")
    ap.add_argument("--epochs", type=int, default=40, help="maximum epochs (default 40)")
    ap.add_argument("--batch-size", type=int, default=128, help="minibatch size (default 128)")
    ap.add_argument("--lr", type=float, default=2e-3, help="initial Adam step (default 2e-3)")
    ap.add_argument("--rollout-steps", type=int, default=10, help="rollout-loss horizon H (default 10)")
    ap.add_argument("--rollout-weight", type=float, default=1.0, help="rollout-loss weight (default 1.0)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the data and the weights (default 0)")
    ap.add_argument("--no-attr-input", action="store_true",
                    help="do not feed phi the attribute-input products (default: fed, GNNConfig.attr_input)")
    ap.add_argument("--pooled-weight", action="store_true",
                    help="loss weight pooled over nodes (the paper's) instead of per node (default: per node)")
    ap.add_argument("--l2", type=float, default=1e-6, help="weight decay on the weight matrices (default 1e-6)")
    ap.add_argument("--z-weight", type=float, default=1.0,
                    help="factor on the loss weight of the axial (z) position and velocity (default 1.0)")
    ap.add_argument("--start-perturbation", type=float, default=0.0,
                    help="std (m) of each disc coordinate's offset from rest at the start of every trajectory (default 0)")
    ap.add_argument("--randomize", type=int, default=0,
                    help="slots of members with randomised physics (gnnmpc_lite.sim.local_physics) stacked beside the "
                         "nominal ones, each the members --train-sizes with their own draws (default 0: none)")
    ap.add_argument("--nominal-weight", type=float, default=1.0,
                    help="with --randomize: factor on the loss weight of the nominal members' nodes (default 1)")
    ap.add_argument("--physics", action="store_true",
                    help="the members' physics as node attributes (N_ATTR_PHYS; an --init model of the table is "
                         "widened with zero weights on them; default off: hidden)")
    ap.add_argument("--init", default=None, help="continue training this family model file (default: fresh weights)")
    ap.add_argument("--stability-weight", type=float, default=0.0,
                    help="weight of the rest-stability penalty (gnnmpc_lite.train.penalty) on the stacked members' "
                         "rest linearization (default 0: off)")
    ap.add_argument("--stability-bound", type=float, default=1.0,
                    help="radius the penalty pushes the stacked members' rest eigenvalues inside (default 1.0); below 1 "
                         "it leaves a margin for the longer members")
    args = ap.parse_args(argv)
    from gnnmpc_lite.io import load_model

    for p in (args.results, args.plot) + (() if args.evaluate_only else (args.out,)):
        if Path(p).is_dir():
            raise SystemExit(f"{p} is a directory; expected a file path")
    from gnnmpc_lite.timing import dgemm_gflops

    gflops = dgemm_gflops()
    print(f"dgemm {gflops:.1f} GFLOP/s (single thread)")
    info = {}
    if args.evaluate_only:
        model = load_model(args.model or args.out)
    else:
        model, info = train(args)
    print("held-out evaluation (quasi-periodic, seeds from 10000):")
    rows = evaluate(model, args.eval_sizes, args.n_runs)
    cfg = model.config
    out = dict(model=str(args.model or args.out), phi=list(cfg.phi_hidden), psi=list(cfg.psi_hidden), msg=cfg.msg_dim,
               phi_flops=model.phi.flops_forward(), psi_flops=model.psi.flops_forward(), dgemm_gflops=gflops,
               train=info, rows=rows)
    from gnnmpc_lite.cli.provenance import provenance
    from gnnmpc_lite.io import write_atomic

    out["provenance"] = provenance(dgemm_gflops=gflops)
    write_atomic(args.results, json.dumps(out, indent=1))
    plot(rows, args.plot)
    print(f"wrote {args.results} and {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
