"""The tracking tables of the 4-node trunk and the hardware-like profile: the closed-loop cases and the default's
tuning (``benchmarks/tracking.py``, ``benchmarks/default_tuning.py``), the model comparison (``benchmarks/baselines.py``),
the hardware chain (``benchmarks/hil.py``), Table II and its ablation (``benchmarks/hardware_table.py``,
``benchmarks/hil_ablation.py``)."""

from __future__ import annotations

import math
import statistics

from ..provenance import provenance_line
from .registry import table


CASES = ("circle", "circle offset-free", "figure8", "figure8 offset-free")


def _tuning_label(t: dict) -> str:
    text = ("no filter" if t.get("filter_time_constant") is None
            else f"filter {t['filter_time_constant']:g} s + shift {t.get('reference_shift', 0)}")
    return text + (f", offset-free gain {t['offset_free_gain']:g}" if "offset_free_gain" in t else "")


@table("hardware_table")
def hardware_table(result) -> str:
    """Table II on the ``hil`` profile: open loop, the chosen tuning, the four runs, the step's CPU, QP failures;
    the tuning runs; GNN-MPC against the best baseline. The smallest mean of each column is bold."""
    s = result.data
    models = s["models"]
    best = {c: min(m[c]["mean_error_mm"] for m in models.values()) for c in CASES}
    best_open = min((m["open_loop_mm"] for m in models.values() if math.isfinite(m["open_loop_mm"])), default=None)
    bold = lambda text, yes: f"**{text}**" if yes else text  # noqa: E731
    out = [provenance_line(result.provenance, result.path), "",
           "| model | open loop 1 s EE RMSE (mm) | tuning chosen | " + " | ".join(
               f"{c} mean / max (mm)" for c in CASES) + " | step CPU median / p95 (ms) | QP failures |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    if "excitation" in s:
        kinds = {"per-kind": "each model on the inputs the paper found best for it (random walks for the node models "
                             "and Koopman, quasi-periodic inputs for SSM)", "mixed": "every model on one set of both "
                             "kinds"}
        out[1:1] = ["", f"Training data: {s['n_traj']} trajectories of {s['traj_seconds']:g} s per set, "
                        f"{kinds.get(s['excitation'], s['excitation'])}; the GNN's grid points {s['gnn_epochs']} "
                        "epochs each."]
    if s.get("profile_changes"):
        out[1:1] = ["", "Profile: the documented `hil` profile with " + ", ".join(
            f"`{k}` = {v:g}" for k, v in s["profile_changes"].items()) + "."]
    for label, m in models.items():
        cells = [bold(f"{m[c]['mean_error_mm']:.2f}", m[c]["mean_error_mm"] == best[c]) + f" / {m[c]['max_error_mm']:.2f}"
                 for c in CASES]
        open_loop = (bold(f"{m['open_loop_mm']:.2f} +- {m['open_loop_std_mm']:.2f}", m["open_loop_mm"] == best_open)
                     if math.isfinite(m["open_loop_mm"]) else "diverges on a held-out window (NaN)")
        med = statistics.median(m[c]["cpu_median_ms"] for c in CASES)
        p95 = max(m[c]["cpu_p95_ms"] for c in CASES)
        out.append(f"| {label} | {open_loop} | {_tuning_label(m['tuning'])} | " + " | ".join(cells)
                   + f" | {med:.2f} / {p95:.2f} | {sum(m[c]['qp_failures'] for c in CASES)} |")
    grid = s["tuning_grid"]
    out += ["", "Tuning runs (circle 30 mm, period 8 s, 3 s; mean error mm), same run:", "",
            "| model | " + " | ".join(_tuning_label(t) for t in grid) + " |", "| --- |" + " --- |" * len(grid)]
    out += [f"| {label} | " + " | ".join(f"{g['mean_error_mm']:.2f}" for g in m["grid"]) + " |"
            for label, m in models.items()]
    gains = s.get("offset_free_gains")
    if gains and all(m.get("offset_free_grid") for m in models.values()):
        out += ["", "Offset-free estimate gain, with each model's tuning above (the same reference, offset-free; mean "
                "error mm):", "", "| model | " + " | ".join(f"gain {g:g}" for g in gains) + " |",
                "| --- |" + " --- |" * len(gains)]
        out += [f"| {label} | " + " | ".join(f"{g['mean_error_mm']:.2f}" for g in m["offset_free_grid"]) + " |"
                for label, m in models.items()]
    out += ["", f"GNN-MPC against the best baseline (mean error), next to the paper's "
            f"+{s['paper']['improvement_pct']:.1f} %:", "",
            "| case | GNN mm | best baseline | its mm | improvement |", "| --- | --- | --- | --- | --- |"]
    for c in CASES:
        imp = s["improvement_pct"][c]
        out.append(f"| {c} | {models['GNN'][c]['mean_error_mm']:.2f} | {imp['best_baseline']} | "
                   f"{models[imp['best_baseline']][c]['mean_error_mm']:.2f} | {imp['pct']:.1f} % |")
    if "improvement_pct_memory" in s:
        out += ["", "The GNN with the actuator memory against the same best baseline:", "",
                "| case | GNN-memory mm | best baseline | its mm | improvement |", "| --- | --- | --- | --- | --- |"]
        for c in CASES:
            imp = s["improvement_pct_memory"][c]
            out.append(f"| {c} | {models['GNN-memory'][c]['mean_error_mm']:.2f} | {imp['best_baseline']} | "
                       f"{models[imp['best_baseline']][c]['mean_error_mm']:.2f} | {imp['pct']:.1f} % |")
    grids = {label: m["grid_models"] for label, m in models.items() if m.get("grid_models")}
    if grids:
        out += ["", "The node models' grid points (validation: 1 s open-loop EE RMSE on the last tenth of the training "
                "trajectories; each point's training time, wall, one BLAS thread, "
                + (f"{s['jobs']} tasks at a time):" if "jobs" in s else "`--jobs` tasks at a time):"),
                "", "| model | point | validation RMSE (mm) | training (s) |", "| --- | --- | --- | --- |"]
        for label, rows in grids.items():
            chosen = min(r["val_rmse_mm"] for r in rows)
            for r in rows:
                score = bold(f"{r['val_rmse_mm']:.3f}", r["val_rmse_mm"] == chosen)
                seconds = f"{r['train_s']:.0f}" if "train_s" in r else "not recorded"
                out.append(f"| {label} | {_grid_point(r)} | {score} | {seconds} |")
    return "\n".join(out)


def _grid_point(row: dict) -> str:
    """A node-model grid point in words: its network, its memory, its rollout fine-tuning."""
    if "phi_hidden" in row:
        net = f"psi {_widths(row['psi_hidden'])}, phi {_widths(row['phi_hidden'])}, messages {row['msg_dim']}"
    else:
        net = "default network"
    if row.get("memory"):
        net += f", memory alpha = {row['memory']:g}"
    if row.get("rollout"):
        net += f" + rollout loss H = {row['rollout']['rollout_steps']}"
    return net


def _widths(layers) -> str:
    layers = list(layers)
    return f"{len(layers)} x {layers[0]}" if len(set(layers)) == 1 else " / ".join(map(str, layers))


def ablation_markdown(res: dict) -> str:
    """Rows: profiles; columns: models, each ``mean mm (change vs full)`` (``benchmarks.hil_ablation``)."""
    labels = list(res)
    rows = list(next(iter(res.values())))
    lines = ["| plant | " + " | ".join(labels) + " |", "| --- |" + " --- |" * len(labels)]
    for row in rows:
        cells = []
        for lab in labels:
            full = res[lab][rows[0]]["mean_error_mm"]
            m = res[lab][row]["mean_error_mm"]
            cells.append(f"{m:.2f}" if row == rows[0] else f"{m:.2f} ({m - full:+.2f}, {100 * (m - full) / full:+.0f} %)")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


@table("hil_ablation")
def hil_ablation(result) -> str:
    """One effect of the ``hil`` profile off at a time: each model's mean error and its change."""
    return (provenance_line(result.provenance, result.path, ". Mean EE error, mm (change against the full profile)")
            + "\n\n" + ablation_markdown(result.data["results"]))


TRACKING_CASES = {"circle": "circle, radius 40 mm, period 10 s", "figure8": "figure-eight 80 x 40 mm, period 10 s",
                  "circle, flat reference": "circle, flat reference",
                  "figure8, flat reference": "figure-eight, flat reference",
                  "circle + noise 0.5 mm": "circle + measurement noise 0.5 mm",
                  "figure8 + noise 0.5 mm": "figure-eight + noise 0.5 mm",
                  "circle + delay 1 step": "circle + 1 step actuation delay",
                  "figure8 + delay 1 step": "figure-eight + 1 step delay",
                  "circle + payload +50%": "circle + tip payload +50 %",
                  "figure8 + payload +50%": "figure-eight + payload +50 %"}


@table("tracking_cases")
def tracking_cases(result) -> str:
    """``benchmarks.tracking --json`` cases beside the stored ``before`` figures: mean (bold), horizontal and max
    error, the previous default's mean / max, the step's thread CPU median and the QP failures."""
    cases, before = result.data["cases"], result.data["before"]["cases"]
    out = [provenance_line(result.provenance, result.path), "",
           "| case | mean error [mm] | horizontal [mm] | max [mm] | before: mean / max [mm] | step CPU median [ms] "
           "| QP failures |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, c in cases.items():
        b = before[name]
        out.append(f"| {TRACKING_CASES.get(name, name)} | **{c['mean_error_mm']:.3f}** | {c['mean_xy_error_mm']:.3f} | "
                   f"{c['max_error_mm']:.2f} | {b['mean_error_mm']:.2f} / {b['max_error_mm']:.2f} | "
                   f"{c['cpu_median_ms']:.2f} | {c['qp_failures']} |")
    return "\n".join(out)


@table("baselines_closed_loop")
def baselines_closed_loop(result) -> str:
    """``benchmarks.baselines --json``: per model its open-loop error, the circle and the figure-eight (mean / xy /
    max, the best mean in bold), the step's median and larger p95 over both shapes, thread CPU, QP failures, weights."""
    models = result.data["models"]
    best = {shape: min(m[shape]["mean_error_mm"] for m in models.values()) for shape in ("circle", "figure8")}
    names = {"Koopman": "Koopman (condensed once)", "SSM (orthogonal projection)": "SSM, orthogonal",
             "SSM (optimal projection)": "SSM, optimal"}
    out = [provenance_line(result.provenance, result.path), "",
           "| model | open loop [mm] | circle mean / xy / max [mm] | figure-eight mean / xy / max [mm] | step median / "
           "p95 [ms] | step CPU [ms] | QP failures | weights (q_pos, rate) |",
           "| --- | --- | --- | --- | --- | --- | --- | --- |"]

    def shape_cell(m, shape):
        s = m[shape]
        mean = f"{s['mean_error_mm']:.2f}"
        mean = f"**{mean}**" if s["mean_error_mm"] == best[shape] else mean
        return f"{mean} / {s['mean_xy_error_mm']:.2f} / {s['max_error_mm']:.2f}"

    for name, m in models.items():
        c, f = m["circle"], m["figure8"]
        t = m["tuning"]
        out.append(f"| {names.get(name, name)} | {m['open_loop_mm']:.2f} | {shape_cell(m, 'circle')} | "
                   f"{shape_cell(m, 'figure8')} | {(c['step_time_median_ms'] + f['step_time_median_ms']) / 2:.1f} / "
                   f"{max(c['step_time_p95_ms'], f['step_time_p95_ms']):.1f} | "
                   f"{(c['cpu_median_ms'] + f['cpu_median_ms']) / 2:.1f} | {c['qp_failures'] + f['qp_failures']} | "
                   f"{t['q_pos']:.0e}, {t['rate']:g} |".replace("e+04", "e4").replace("e+03", "e3"))
    return "\n".join(out)


HIL_CASES = {"direct": "direct `TrunkSim`", "HIL ideal": "HIL, ideal servos (no lag, no rate limit)",
             "HIL robot defaults": "HIL, `TrunkRobot` defaults (5 deg/step rate limit, 10 ms velocity filter)",
             "HIL realistic": "**HIL realistic** (defaults + 20 ms servo lag, 1 Mbps, 1 ms USB latency)",
             "HIL realistic + mocap jitter": "HIL realistic + 0.2 mm mocap jitter (stress)",
             "HIL realistic + bus faults": "HIL realistic + 0.1 % of packets hit by each bus fault (stress)"}


@table("hil_chain")
def hil_chain(result) -> str:
    """``benchmarks.hil --json``: per case the mean and max error, the ratio to the direct run (the target <= 1.5 on
    the realistic chain), the step's median wall time and the bus retries."""
    out = [provenance_line(result.provenance, result.path), "",
           "| case | mean [mm] | max [mm] | ratio to direct | step median [ms] | bus retries |",
           "| --- | --- | --- | --- | --- | --- |"]
    for name, c in result.data["cases"].items():
        ratio = f"{c['ratio_to_direct']:.2f}"
        if name == "HIL realistic":
            ratio = f"**{ratio}** (target <= 1.5)"
        retries = c.get("bus_retries")
        out.append(f"| {HIL_CASES.get(name, name)} | {c['mean_error_mm']:.2f} | {c['max_error_mm']:.2f} | {ratio} | "
                   f"{c['step_time_median_ms']:.2f} | {'-' if retries is None else retries} |")
    return "\n".join(out)


@table("default_tuning")
def default_tuning(result) -> str:
    """``benchmarks.default_tuning --json`` runs: one row per setting (weights, estimate gain, score, the servo runs'
    means, kept or not), the setting the trunk ships marked, then the rejected settings of ``rejected_lighter_rate``."""
    from ...control.trunk_mpc import TRUNK_OFFSET_FREE, TRUNK_TUNING

    d = result.data
    shipped = (TRUNK_TUNING["r"], TRUNK_TUNING["rate"], TRUNK_TUNING["q_terminal"], TRUNK_OFFSET_FREE.gain)
    chosen = lambda s: (s["r"], s["rate"], s["q_terminal"], s["gain"]) == shipped  # noqa: E731
    out = [provenance_line(result.provenance, result.path), "",
           "| r | rate | terminal weight | estimate gain L | score [mm] | servos / slow servos, mean [mm] | kept |",
           "| --- | --- | --- | --- | --- | --- | --- |"]
    for run in d["runs"]:
        for s in run["settings"]:
            servo = f"{s['runs']['circle 28 mm / 7 s, servos']['mean_mm']:.3f} / " \
                    f"{s['runs']['circle 28 mm / 7 s, slow servos']['mean_mm']:.3f}"
            kept = ("**yes: the default**" if chosen(s) else "yes") if s["robust"] else "no"
            score = f"**{s['score_mm']:.3f}**" if chosen(s) else f"{s['score_mm']:.3f}"
            out.append(f"| {s['r']:g} | {s['rate']:g} | {s['q_terminal']:g} | {s['gain']:g} | {score} | {servo} | {kept} |")
    for s in d.get("rejected_lighter_rate", {}).get("settings", []):
        servo = s["runs"]["circle 28 mm / 7 s, servos"]["mean_mm"]
        out.append(f"| {s['r']:g} | {s['rate']:g} | {s['q_terminal']:g} | {s['gain']:g} | {s['score_mm']:.2f} | "
                   f"{servo:.1f} / - (20 ms servos only) | no: oscillates through the servos |")
    return "\n".join(out)
