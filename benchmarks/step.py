"""The SQP-RTI control step of this checkout against an old commit's, measured side by side in one run.

Three cases, each run by ``benchmarks/_step_worker.py`` in a fresh process, once against this checkout and once
against an old commit (default ``5d89407``, main before the options object and the subpackages) checked out into a
temporary folder
with ``git archive``:

* ``circle`` — closed loop on the MuJoCo trunk along the 40 mm / 10 s circle with the shipped model
  (``TRUNK_TUNING``, N = 20, 100 Hz), 300 steps; the controller's time per step and per stage;
* ``obstacle`` — the same with one 12 mm sphere on the path (3 mm margin, one half-space row per node and stage);
* ``m1000`` — condense + OSQP solve on a 1000-node chain (N = 20, nu = 6, every node's position tracked, a box
  on the end node); the new code keeps one ``Condenser``, the old one calls ``condense`` (there was no other way).

The two versions alternate round by round (old first in even rounds), so a load change on this shared machine
hits both; BLAS runs single-threaded in both. Reported: medians of the pooled per-step times (wall and thread CPU
time), the ratio new / old of each and the median of the per-round ratios, the per-stage medians, and this machine's
dgemm rate before and after. The target (``--target``, default 1.02) is the largest ratio new / old of thread CPU
accepted: a restructuring must not slow the step down.

Run ``python -m benchmarks.step`` or ``gnnmpc-lite bench step`` (``--quick``: one round, fewer steps;
``--json PATH``, ``--plot PATH``).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

from gnnmpc_lite.timing import dgemm_gflops

ROOT = Path(__file__).resolve().parents[1]
WORKER = Path(__file__).resolve().parent / "_step_worker.py"
CASES = ("circle", "obstacle", "m1000")
STAGES = ("shift", "linearize", "condense", "solve")


def checkout(commit: str, dest: Path) -> Path:
    """Extract ``commit`` of this repository into ``dest`` (``git archive``); returns ``dest``."""
    try:
        tar = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", commit], check=True,
                             capture_output=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        raise SystemExit(f"cannot check out {commit} from {ROOT} (a git checkout with that commit is needed): {exc}")
    with tarfile.open(fileobj=io.BytesIO(tar)) as tf:
        tf.extractall(dest, filter="data")
    return dest


def measure(code_root: Path, case: str, steps: int, model: Path) -> dict:
    """One worker run against the ``gnnmpc_lite`` in ``code_root``."""
    env = dict(os.environ, PYTHONPATH=str(code_root), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, str(WORKER), case, "--model", str(model), "--steps", str(steps)],
                         check=True, capture_output=True, text=True, env=env, cwd=tempfile.gettempdir())
    return json.loads(out.stdout.strip().splitlines()[-1])


def summarize(runs: dict, target: float = 1.02) -> dict:
    """Pooled medians per version and case, and the ratios new / old (wall, CPU, and per-round median ratio)."""
    table = {}
    for case in CASES:
        row = {}
        for ver in ("old", "new"):
            pooled = {k: np.concatenate([r[k] for r in runs[ver][case]]) for k in runs[ver][case][0]}
            total = pooled["condense_qp"] if case == "m1000" else pooled["total"]
            row[ver] = {"wall_ms": float(np.median(total)), "cpu_ms": float(np.median(pooled["cpu"]))}
            if case != "m1000":
                row[ver].update({f"{k}_ms": float(np.median(pooled[k])) for k in STAGES})
        key = "condense_qp" if case == "m1000" else "total"
        per_round = [np.median(n[key]) / np.median(o[key]) for o, n in zip(runs["old"][case], runs["new"][case])]
        row["ratio_wall"] = row["new"]["wall_ms"] / row["old"]["wall_ms"]
        row["ratio_cpu"] = row["new"]["cpu_ms"] / row["old"]["cpu_ms"]
        row["ratio_per_round"] = [float(r) for r in per_round]
        row["ratio_round_median"] = float(np.median(per_round))
        row["target"] = target
        table[case] = row
    return table


def print_table(table: dict, gflops: tuple) -> None:
    print(f"dgemm {gflops[0]:.1f} GFLOP/s before, {gflops[1]:.1f} after (single thread)")
    head = (f"{'case':<10}{'old ms':>9}{'new ms':>9}{'ratio':>8}{'old cpu':>9}{'new cpu':>9}{'ratio':>8}"
            f"{'rounds':>8}{'target':>8}  met")
    print(head)
    print("-" * len(head))
    for case, r in table.items():
        met = "yes" if r["ratio_cpu"] <= r["target"] else "no"
        print(f"{case:<10}{r['old']['wall_ms']:9.2f}{r['new']['wall_ms']:9.2f}{r['ratio_wall']:8.2f}"
              f"{r['old']['cpu_ms']:9.2f}{r['new']['cpu_ms']:9.2f}{r['ratio_cpu']:8.2f}{r['ratio_round_median']:8.2f}"
              f"{r['target']:8.2f}  {met}")
    print("\nper-stage medians (ms), old -> new:")
    for case in ("circle", "obstacle"):
        r = table[case]
        parts = "  ".join(f"{k} {r['old'][k + '_ms']:.2f} -> {r['new'][k + '_ms']:.2f}" for k in STAGES)
        print(f"  {case:<9} {parts}")
    print("  (new: `shift` is 0 because linearize_rollout makes the nominal rollout and the linearization one sweep)")


def plot(table: dict, path, old: str = "old") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gnnmpc_lite.io import atomic_open

    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for ax, case in zip(axes[:2], ("circle", "obstacle")):
        r = table[case]
        bottom = np.zeros(2)
        for k in STAGES:
            vals = np.array([r["old"][k + "_ms"], r["new"][k + "_ms"]])
            ax.bar([f"old ({old})", "this checkout"], vals, bottom=bottom, label=k)
            bottom += vals
        ax.set_title(f"{case}: step median {r['old']['wall_ms']:.1f} -> {r['new']['wall_ms']:.1f} ms "
                     f"({r['ratio_wall']:.2f}x)", fontsize=9)
        ax.set_ylabel("ms per control step (medians per stage)")
        ax.legend(fontsize=8)
    r = table["m1000"]
    axes[2].bar(["before", "after"], [r["old"]["wall_ms"], r["new"]["wall_ms"]], color=["0.6", "C0"])
    axes[2].set_title(f"M = 1000 chain: condense + QP ({r['ratio_wall']:.2f}x)", fontsize=9)
    axes[2].set_ylabel("ms")
    fig.tight_layout()
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, dpi=120, format=Path(path).suffix[1:] or "png")
    plt.close(fig)


def main(argv=None) -> dict:
    from gnnmpc_lite.cli.app import HelpFormatter

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    ap.add_argument("--old-commit", default="5d89407",
                    help="the commit to compare with (default: 5d89407, main before the options object and the subpackages)")
    ap.add_argument("--target", type=float, default=1.02, help="largest accepted ratio new / old of thread CPU (default: 1.02)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating old/new rounds per case (default: 3)")
    ap.add_argument("--steps", type=int, default=300, help="closed-loop steps per run (default: 300)")
    ap.add_argument("--m1000-repeats", type=int, default=10, help="condense + QP repeats per M = 1000 run (default: 10)")
    ap.add_argument("--model", type=Path, default=ROOT / "data" / "trunk_gnn.npz", help="the model file (default: data/trunk_gnn.npz in the checkout)")
    ap.add_argument("--old-model", type=Path, default=None,
                    help="the old commit's model file, when its default model was another (default: --model)")
    ap.add_argument("--quick", action="store_true", help="one round, 120 steps, 4 repeats (default: off)")
    ap.add_argument("--json", type=Path, default=None, help="write the summary table as JSON (default: none)")
    ap.add_argument("--plot", type=Path, default=None, help="bar chart of the stage medians, PNG/PDF/SVG (default: none)")
    args = ap.parse_args(argv)
    from gnnmpc_lite.cli import check_output_path

    for path in (args.json, args.plot):
        if path is not None:
            check_output_path(path)
    for path in (args.model, args.old_model):
        if path is not None and not path.is_file():
            raise SystemExit(f"model file not found: {path}")
    rounds, steps, reps = (1, 120, 4) if args.quick else (args.rounds, args.steps, args.m1000_repeats)
    gf0 = dgemm_gflops()
    runs = {"old": {c: [] for c in CASES}, "new": {c: [] for c in CASES}}
    with tempfile.TemporaryDirectory(prefix="gnnmpc-old-") as tmp:
        old_root = checkout(args.old_commit, Path(tmp))
        for r in range(rounds):
            for case in CASES:
                order = ("old", "new") if r % 2 == 0 else ("new", "old")
                for ver in order:
                    code = old_root if ver == "old" else ROOT
                    print(f"round {r + 1}/{rounds}: {case:<9} {ver}", file=sys.stderr, flush=True)
                    model = (args.old_model if ver == "old" and args.old_model is not None else args.model).resolve()
                    runs[ver][case].append(measure(code, case, reps if case == "m1000" else steps, model))
    gf1 = dgemm_gflops()
    table = summarize(runs, args.target)
    print_table(table, (gf0, gf1))
    if args.json is not None:
        from gnnmpc_lite.io import write_atomic

        write_atomic(args.json, json.dumps({"dgemm_gflops": [gf0, gf1], "cases": table}, indent=2) + "\n")
    if args.plot is not None:
        plot(table, args.plot, args.old_commit)
    return table


if __name__ == "__main__":
    main()
