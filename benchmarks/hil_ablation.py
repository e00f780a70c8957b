"""Which hardware effect costs which model: Table II's circle on the ``hil`` profile with one effect removed at a time.

Table II (:mod:`benchmarks.hardware_table`) puts every memoryless model at 4-6 mm on the hardware-like profile and
the GNN with an actuator memory at 1-2 mm. This ablation says where those millimetres come from. Each shipped
``hil`` model (``data/hil_*.npz``, trained through the robot interface on the full profile) runs the Table II
circle (40 mm, period 10 s, one period after a 1 s settle, plant seed 7, the tuning Table II chose for it, stored in
``data/hardware_table.json``) on

* the full profile (Table II's plant),
* the full profile with one effect switched off (:data:`EFFECTS`: each a set of
  :class:`~gnnmpc_lite.hardware.profile.HILProfile` fields set to their ideal value),
* every effect off (:data:`~gnnmpc_lite.hardware.profile.IDEAL`).

The models are not retrained: the question is what each effect does to a model that was fit with it present.
Reported per model and effect: the mean end-effector error (true simulator state) and its change against the
full profile, in mm and in percent. ``--offset-free`` runs the offset-free rows instead.

Run ``python -m benchmarks.hil_ablation [--models GNN,Koopman] [--json PATH] [--plot PATH]``; ``--seconds 2``
for a smoke run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from gnnmpc_lite.timing import dgemm_gflops
from benchmarks.hardware_table import KINDS, RUN_SEED, run

from gnnmpc_lite.cli.app import HelpFormatter
from gnnmpc_lite.io import write_atomic
from gnnmpc_lite.timing import blas_threads

ROOT = Path(__file__).resolve().parents[1]
#: One effect switched off: the :class:`HILProfile` fields set to their value in ``IDEAL``.
EFFECTS = {
    "servo lag and speed limit": ("servo_tau", "servo_max_rpm"),
    "spool backlash": ("backlash_deg",),
    "tendon slack": ("tendon_slack_mm",),
    "sheath friction": ("sheath_friction_n",),
    "payload": ("payload_extra_kg",),
    "latency": ("latency_steps",),
    "mocap faults": ("mocap_noise", "mocap_jitter", "mocap_drop", "mocap_swap"),
}


def profiles() -> dict:
    """``{row label: HILProfile}``: the full profile, each effect off, every effect off."""
    from gnnmpc_lite.hardware.profile import IDEAL, HILProfile

    full = HILProfile()
    rows = {"full profile (Table II)": full}
    for name, fields in EFFECTS.items():
        rows[f"without {name}"] = full.replace(**{f: getattr(IDEAL, f) for f in fields})
    rows["every effect off"] = IDEAL
    return rows


def ablation_run(label: str, kind: str, row: str, seconds: float, tuning: dict, offset_free: bool) -> dict:
    """One circle run of ``data/hil_<kind>.npz`` on the profile of ``row`` (a module function of plain arguments,
    so a worker process returns what a serial run does: every run builds its plant from :data:`RUN_SEED`)."""
    from gnnmpc_lite.registry import load_any

    model = load_any(ROOT / "data" / f"hil_{kind}.npz")
    t0 = time.perf_counter()
    with blas_threads(1):
        s, _ = run(model, "circle", seconds, tuning, offset_free, 40.0, 10.0, RUN_SEED, plan_every=0,
                   profile=profiles()[row])
    print(f"{label:<15} {row:<34} mean {s['mean_error_mm']:6.2f} mm  max {s['max_error_mm']:6.2f} mm  "
          f"QP fails {s['qp_failures']}  [{time.perf_counter() - t0:.0f} s]", flush=True)
    return {k: s[k] for k in ("mean_error_mm", "max_error_mm", "mean_xy_error_mm", "mean_z_error_mm", "qp_failures")}


def ablate(labels, seconds: float, offset_free: bool, jobs: int = 1) -> dict:
    """``{model: {row: summary}}`` of the circle runs (module docstring), in ``jobs`` worker processes."""
    from benchmarks.taskgraph import run_tasks

    table = json.loads((ROOT / "data" / "hardware_table.json").read_text())
    keys, tasks = [], []
    for label, kind in KINDS:
        if label not in labels:
            continue
        for row in profiles():
            keys.append((label, row))
            tasks.append((ablation_run, (label, kind, row, seconds, table["models"][label]["tuning"], offset_free)))
    out = {}
    for (label, row), summary in zip(keys, run_tasks(tasks, jobs)):
        out.setdefault(label, {})[row] = summary
    return out


def markdown(res: dict) -> str:
    """Rows: profiles; columns: models, each ``mean mm (change vs full)``
    (:func:`gnnmpc_lite.cli.result_tables.ablation_markdown`, the renderer of docs/results/hardware.md)."""
    from gnnmpc_lite.cli.result_tables import ablation_markdown

    return ablation_markdown(res)


def plot(res: dict, path: Path | None = None):
    """Grouped bars: the change of the mean error when each effect is removed, per model; saved to ``path`` (and
    closed) if given; returns the figure."""
    import matplotlib

    if path is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    labels = list(res)
    rows = list(next(iter(res.values())))[1:]
    fig, ax = plt.subplots(figsize=(11, 4.2))
    width = 0.8 / len(labels)
    for i, lab in enumerate(labels):
        full = res[lab][list(res[lab])[0]]["mean_error_mm"]
        ax.bar(np.arange(len(rows)) + i * width, [res[lab][r]["mean_error_mm"] - full for r in rows], width,
               label=f"{lab} (full profile {full:.2f} mm)")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xticks(np.arange(len(rows)) + 0.4 - width / 2)
    ax.set_xticklabels([r.replace("without ", "no ") for r in rows], rotation=25, ha="right")
    ax.set_ylabel("change of mean EE error [mm]")
    ax.set_title("Circle on the hil profile: one effect removed (negative: the effect cost that much)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the bars, not over them
    fig.tight_layout()
    if path is not None:
        from gnnmpc_lite.io import save_figure

        save_figure(fig, path, dpi=110)
    return fig


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    ap.add_argument("--models", default="GNN,GNN-memory,Koopman,SSM-optimal",
                    help="comma-separated model labels of Table II (GNN, GNN-memory, MLP, Koopman, SSM-orthogonal, "
                         "SSM-optimal)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                    help="worker processes, one run each at a time on one BLAS thread, with a serial run's errors "
                         "(default: the number of cores)")
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds of each circle run (Table II: 10)")
    ap.add_argument("--offset-free", action="store_true", help="run with offset-free tracking (default: off)")
    ap.add_argument("--json", type=Path, default=None, help="write the results here (default: none)")
    ap.add_argument("--plot", type=Path, default=None, help="draw the bar chart here (default: none)")
    a = ap.parse_args(argv)
    known = [lab for lab, _ in KINDS]
    labels = [s.strip() for s in a.models.split(",") if s.strip()]
    bad = [lab for lab in labels if lab not in known]
    if bad or not labels:
        raise SystemExit(f"--models must name some of {known}, got {a.models!r}")
    if a.jobs < 1:
        raise SystemExit(f"--jobs must be a number of processes >= 1, got {a.jobs}")
    if not (math.isfinite(a.seconds) and a.seconds > 0):
        raise SystemExit(f"--seconds must be a positive number, got {a.seconds}")
    from gnnmpc_lite.cli.outputs import SUMMARY_JSON, check_output_path

    if a.json is not None:
        check_output_path(a.json, own=SUMMARY_JSON, force=True)
    if a.plot is not None:
        check_output_path(a.plot, plot=True, force=True)
    with blas_threads(1):
        gflops = dgemm_gflops()
    print(f"dgemm {gflops:.1f} GFLOP/s (one thread)", flush=True)
    res = ablate(labels, a.seconds, a.offset_free, a.jobs)
    print(markdown(res))
    if a.json is not None:
        from gnnmpc_lite.cli.provenance import provenance

        write_atomic(a.json, json.dumps({"dgemm_gflops": gflops, "seconds": a.seconds, "offset_free": a.offset_free,
                                         "seed": RUN_SEED, "effects": EFFECTS, "results": res,
                                         "provenance": provenance(dgemm_gflops=gflops,
                                                                  dgemm_note="not needed: errors only")},
                                        indent=2) + "\n")
    if a.plot is not None:
        plot(res, a.plot)
        print(f"figure: {a.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
