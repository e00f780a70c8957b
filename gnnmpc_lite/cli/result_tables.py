"""The table kinds of the result pages: one function per kind turns stored result files into Markdown.

Each formatter takes the :class:`~gnnmpc_lite.cli.results.Result` objects a block names and the block's options
(strings) and returns the block's text; it is registered under its name with :func:`table`. A missing key in a
result file raises :class:`~gnnmpc_lite.cli.results.ResultKeyError`, which the renderer reports with the page, the
marker and the key. Only the standard library is used (the renderer runs with the core alone).
"""

from __future__ import annotations

import math
import statistics
from pathlib import Path

from .provenance import format_commit, provenance_line

__all__ = ["FORMATTERS", "RTI_LABELS", "table", "rti_markdown", "ablation_markdown"]

#: ``{kind: formatter}``: the table kinds a ``<!-- result: ... table=KIND -->`` block may name.
FORMATTERS: dict = {}


def table(name: str):
    """Register the decorated function as the formatter of table kind ``name``."""
    def register(fn):
        FORMATTERS[name] = fn
        return fn
    return register


def _figure_extra(figure: str | None) -> str:
    return f", figure `{figure}`" if figure else ""


# --- the control period at 1000 nodes (benchmarks/rti.py) -------------------------------------------------------

RTI_LABELS = {"base": "base: frozen, single phase, OSQP, float64, fresh rollout",
              "split": "+ RTI preparation / feedback split", "daqp": "+ DAQP instead of OSQP",
              "float32": "+ float32 forward passes (prediction path)", "reuse": "+ rollout reuse (every 20, 1 mm)",
              "keep": "+ kept sensitivities for reused nominals",
              "spread": "+ each refresh spread over four periods (FAST)"}


def rti_markdown(s: dict) -> str:
    """The tables of one ``benchmarks.rti`` summary ``s`` (its ``--json``): the levers at M, the long run, the
    closed-loop errors on a member and on the 4-node trunk, the full-sensitivity step."""
    label = lambda c: RTI_LABELS.get(c, c)  # noqa: E731
    out = [f"Budget: 1 GFLOP at the run's slower dgemm rate ({min(s['dgemm_gflops']):.1f} GFLOP/s) = "
           f"**{s['budget_ms']:.1f} ms**; feedback target **{s['budget_ms'] / 5:.1f} ms**.", "",
           "| configuration | period CPU [ms] (p95) | max | feedback CPU [ms] (p95) | x previous | x base | rollout | "
           "linearize | condense | QP | EE error / radius | QP failures |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for c, r in s["configs"].items():
        out.append(f"| {label(c)} | {r['cpu_ms']:.1f} ({r['cpu_p95_ms']:.1f}) | {r.get('cpu_max_ms', float('nan')):.1f} | "
                   f"{r['feedback_cpu_ms']:.2f} ({r['feedback_cpu_p95_ms']:.2f}) | {r['ratio_to_previous']:.2f} | "
                   f"{r['ratio_to_base']:.2f} | {r['shift_ms']:.1f} | {r['linearize_ms']:.1f} | {r['condense_ms']:.1f} | "
                   f"{r['solve_ms']:.2f} | {100 * r['ee_mean_frac']:.1f} % | {r['failures']} |")
    if s.get("long"):
        r = s["long"]
        out += ["", f"{r['periods']} periods in a row of `FAST` on the {r['M']}-disc member, after 50 settling ones:", "",
                "| median [ms] | p95 | p99 | max | periods over the budget | feedback median / max [ms] | "
                "EE error / radius | QP failures |", "| --- | --- | --- | --- | --- | --- | --- | --- |",
                f"| {r['median_ms']:.2f} | {r['p95_ms']:.2f} | {r['p99_ms']:.2f} | {r['max_ms']:.2f} | "
                f"{r['over_budget']} | {r['feedback_median_ms']:.2f} / {r['feedback_max_ms']:.2f} | "
                f"{100 * r['ee_mean_frac']:.2f} % | {r['failures']} |"]
    if s.get("errors"):
        base = s["errors"][0]["mean_frac"]
        out += ["", f"Closed loop on the {s['errors'][0]['M']}-disc member (MuJoCo):", "",
                "| configuration | mean EE error / radius | x base | max [mm] | step CPU [ms] | QP failures |",
                "| --- | --- | --- | --- | --- | --- |"]
        out += [f"| {label(r['config'])} | {100 * r['mean_frac']:.2f} % | {r['mean_frac'] / base:.3f} | "
                f"{r['max_mm']:.4f} | {r['cpu_ms']:.1f} | {r['failures']} |" for r in s["errors"]]
    if s.get("trunk"):
        out += [""] + trunk_markdown(s["trunk"], s.get("trunk_caption", "The 4-node trunk's 40 mm circle (MuJoCo, "
                                                                         "shipped model):"))
    if s.get("full"):
        out += ["", "Full sensitivities (split, DAQP, float32; then with rollout reuse and kept sensitivities):", "",
                "| M | configuration | period CPU [ms] | feedback CPU [ms] | within the budget | EE error / radius |",
                "| --- | --- | --- | --- | --- | --- |"]
        out += [f"| {r['M']} | {label(r['config'])} | {r['cpu_ms']:.1f} | {r['feedback_cpu_ms']:.1f} "
                f"| {'yes' if r['cpu_ms'] <= s['budget_ms'] else 'no'} | {100 * r['ee_mean_frac']:.1f} % |"
                for r in s["full"]]
    return "\n".join(out)


def trunk_markdown(rows, caption: str) -> list:
    """The levers on the 4-node trunk (``benchmarks.rti.trunk_errors`` rows): caption, then one row per
    configuration with its error relative to the first row's."""
    base = rows[0]["mean_mm"]
    return [caption, "", "| configuration | mean / max EE error [mm] | x first row | step CPU [ms] | feedback CPU [ms] "
            "| QP failures |", "| --- | --- | --- | --- | --- | --- |"] + [
        f"| {r['config']} | {r['mean_mm']:.3f} / {r['max_mm']:.3f} | {r['mean_mm'] / base:.3f} | "
        f"{r['cpu_ms']:.2f} | {r['feedback_cpu_ms']:.2f} | {r['failures']} |" for r in rows]


@table("rti_trunk")
def rti_trunk(result) -> str:
    """The levers on the 4-node trunk stored on their own (``{"trunk": rows, "provenance": ...}``)."""
    return "\n".join([provenance_line(result.provenance, result.path), ""] + trunk_markdown(
        result.data["trunk"], result.data.get("trunk_caption", "The 4-node trunk's 40 mm circle (MuJoCo):")))


@table("rti_levers")
def rti_levers(result, figure=None) -> str:
    """One ``benchmarks.rti`` run: its provenance line, then :func:`rti_markdown`."""
    return provenance_line(result.provenance, result.path, _figure_extra(figure)) + "\n\n" + rti_markdown(result.data)


@table("rti_runs")
def rti_runs(*results) -> str:
    """One row per ``benchmarks.rti`` run: dgemm, budget, the base period, the last lever's period and feedback."""
    out = ["| run | dgemm [GFLOP/s] | budget [ms] | base period [ms] | all levers: period [ms] (p95) "
           "| feedback [ms] (target) |", "| --- | --- | --- | --- | --- | --- |"]
    for r in results:
        s, p = r.data, r.provenance
        last = list(s["configs"].values())[-1]
        note = f", {p['note']}" if p.get("note") else ""
        commit = f"stored at `{p['stored_at']}`" if p["commit"] == "unknown" else f"commit {format_commit(p)}"
        out.append(f"| `{r.path.rsplit('/', 1)[-1]}`: {commit}{note} | "
                   + " / ".join(f"{v:.1f}" for v in s["dgemm_gflops"])
                   + f" | {s['budget_ms']:.1f} | {s['configs']['base']['cpu_ms']:.1f} | {last['cpu_ms']:.1f} "
                   f"({last['cpu_p95_ms']:.1f}) | {last['feedback_cpu_ms']:.2f} ({s['budget_ms'] / 5:.1f}) |")
    return "\n".join(out)


# --- obstacle avoidance (benchmarks/obstacles.py) ------------------------------------------------------------------

def _obstacle_cell(run: dict) -> str:
    if run["contact_free"]:
        return f"free ({run['min_body_clearance_mm']:.1f} mm, EE {run['mean_ee_deviation_mm']:.1f} mm)"
    return f"**contact {run['max_penetration_mm']:.1f} mm** ({run['closest_disc']})"


def _obstacle_group(title: str, group: dict, command: str, dgemm: float) -> list[str]:
    methods = [r["method"] for r in group["table"]]
    runs = group["runs"]
    reach = bool(runs) and "need_mm" in runs[0]
    out = [f"**{title}** (`{command}`, dgemm {dgemm:.1f} GFLOP/s)", "",
           "| scenario | " + ("path z mm | lateral mm | need mm | reach mm | " if reach else "")
           + " | ".join(methods) + " |", "|---|" + ("---|---|---|---|" if reach else "") + "---|" * len(methods)]
    for name in dict.fromkeys(r["scenario"] for r in runs):
        per = {r["method"]: r for r in runs if r["scenario"] == name}
        first = per[methods[0]]
        where = (f"{first['z_mm']:.0f} | {first['lateral_mm']:.0f} | {first['need_mm']:.0f} | "
                 f"{first['reach_mm']:.0f}{'' if first['within_reach'] else ' (beyond)'} | " if reach else "")
        out.append(f"| {name} | {where}" + " | ".join(_obstacle_cell(per[m]) for m in methods) + " |")
    out.append("")
    for t in group["table"]:
        out.append(f"- {t['method']}: contact-free {t['contact_free']} / {t['n']}, largest penetration "
                   f"{t['max_penetration_mm']:.1f} mm, mean EE deviation {t['mean_ee_deviation_mm']:.2f} mm, step median "
                   f"{t['step_median_ms']:.1f} ms wall / {t['cpu_median_ms']:.1f} ms CPU, QP failures {t['qp_failures']}")
    if reach:
        within = [r for r in runs if r["within_reach"]]
        for m in methods:
            mine = [r for r in within if r["method"] == m]
            out.append(f"- {m}: contact-free in {sum(r['contact_free'] for r in mine)} of {len(mine)} crossings "
                       "within reach")
    return out


@table("obstacles")
def obstacles(*results) -> str:
    """``benchmarks.obstacles`` runs: one provenance line for all, then every group of every file in order (the
    scenario table, the per-method summary, the crossings within reach) and the many-obstacles step ratio."""
    first = results[0].provenance
    commits = ", ".join(f"`{r.path.rsplit('/', 1)[-1]}` `{r.provenance['commit']}`" for r in results)
    out = [f"*Machine: {first['machine']} · dgemm: per table · commit: the commit that stored each JSON file "
           f"({commits}).*", ""]
    for r in results:
        s = r.data
        for title, group in s.get("groups", {}).items():
            out += _obstacle_group(title, group, s["command"], s["dgemm_gflops"]) + [""]
        if s.get("many_obstacles"):
            one, many = s["many_obstacles"]["one"], s["many_obstacles"]["many"]
            out += [f"**5. many obstacles** (`{s['command']}`, dgemm {s['dgemm_gflops']:.1f} GFLOP/s): barrier with "
                    f"{one['K']} sphere {one['cpu_median_ms']:.2f} ms, with {many['K']} spheres "
                    f"{many['cpu_median_ms']:.2f} ms median CPU per controller step: **ratio "
                    f"{s['many_obstacles']['ratio']:.2f}** (target <= 2); wall {one['wall_median_ms']:.1f} / "
                    f"{many['wall_median_ms']:.1f} ms; contact-free {one['contact_free']} / {many['contact_free']}, "
                    f"QP failures {one['qp_failures']} / {many['qp_failures']}", ""]
    return "\n".join(out)


# --- scalability (benchmarks/scalability.py, benchmarks/local_family_training.py) ----------------------------------

@table("scalability_members")
def scalability_members(result) -> str:
    """The local family in closed loop (``benchmarks.scalability --csv``): stage medians, errors, the condensers."""
    rows, p = result.data["rows"], result.provenance
    budget = 1e3 / p["dgemm_gflops"]
    out = [provenance_line(p, result.path, f", rows in `{result.data['rows_csv']}` (p95 columns there); budget "
                                           f"1 GFLOP = {budget:.1f} ms"), "",
           "| M | mode | options | rollout | linearize | condense | QP | total | CPU | EE mean [mm] | EE / radius "
           "| QP failures | MuJoCo [ms/step] |",
           "| ---: | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        options = ("EXACT" if r["M"] < 30 else "FAST") + (", full" if r["mode"] == "full" else "")
        rollout = "-" if r["rollout_ms"] == 0 else f"{r['rollout_ms']:.2f}"
        out.append(f"| {r['M']} | {r['mode']} | {options} | {rollout} | {r['linearize_ms']:.2f} | "
                   f"{r['condense_ms']:.2f} | {r['QP_ms']:.2f} | {r['total_ms']:.2f} | {r['cpu_ms']:.2f} | "
                   f"{r['ee_mean_mm']:.4f} | {100 * r['ee_mean_frac']:.1f} % | {r['qp_failures']} | "
                   f"{r['mujoco_ms']:.1f} |")
    frozen = {r["M"]: r for r in rows if r["mode"] == "frozen"}
    full = {r["M"]: r for r in rows if r["mode"] == "full"}
    out += ["", "Condensing the frozen controller's last problem (thread CPU), same run:", "",
            "| M | Toeplitz [ms] | generic [ms] | generic / Toeplitz |", "| ---: | ---: | ---: | ---: |"]
    out += [f"| {m} | {r['toeplitz_ms']:.1f} | {r['generic_ms']:.1f} | {r['generic_ms'] / r['toeplitz_ms']:.1f} |"
            for m, r in frozen.items()]
    top = max(frozen)
    slope = {k: math.log(frozen[top][k] / frozen[100][k]) / math.log(top / 100) for k in ("toeplitz_ms", "generic_ms")}
    ratio = frozen[top]["generic_ms"] / frozen[top]["toeplitz_ms"]
    out += ["", f"Against the targets: every row on MuJoCo; the M = {top} median period within the budget with the "
            f"default (frozen, `FAST`): {frozen[top]['cpu_ms']:.2f} ms against {budget:.1f} ms, "
            f"{'met' if frozen[top]['cpu_ms'] <= budget else 'missed'}; with full sensitivities "
            f"{full[top]['cpu_ms']:.2f} ms, {'met' if full[top]['cpu_ms'] <= budget else 'missed'} "
            "([realtime.md](realtime.md#against-the-targets) says what limits it). Condense log-log slope between "
            f"M = 100 and {top} (thread CPU): {slope['toeplitz_ms']:.2f} (Toeplitz) and {slope['generic_ms']:.2f} "
            f"(generic), {'both' if max(slope.values()) <= 1.1 else 'not both'} <= 1.1. Toeplitz against generic at "
            f"M = {top}: {ratio:.1f}x ({'the goal of 10x met' if ratio >= 10 else 'the goal of 10x missed on this run'})."]
    return "\n".join(out)


@table("local_trunk_eval")
def local_trunk_eval(result) -> str:
    """The family model's held-out open loop per member (``benchmarks.local_family_training --evaluate-only``)."""
    out = [provenance_line(result.provenance, result.path), "",
           "| M | GNN [mm] | no motion [mm] | GNN / no motion | spectral radius at rest | MuJoCo [ms per 10 ms step] |",
           "| ---: | ---: | ---: | ---: | ---: | ---: |"]
    out += [f"| {r['M']} | {r['rmse_mm']:.3f} | {r['still_mm']:.3f} | {r['ratio_still']:.3f} | {r['rho_rest']:.4f} | "
            f"{r['mujoco_ms_per_step']:.1f} |" for r in result.data["rows"]]
    return "\n".join(out)


@table("family_physics")
def family_physics(*results) -> str:
    """Family models on members of changed physics (``benchmarks.family_physics --json``), one file per model: per
    member, each model's open-loop ratio (quasi-periodic / steps) and closed-loop mean error in % of the radius."""
    out = [provenance_line(r.provenance, r.path) for r in results]
    names = [f"`{Path(r.data['model']).name}`" for r in results]
    first = results[0].data
    out += ["", f"Closed loop: {first['settle']:g} s settle, then {first['seconds']:g} s of the circle; open loop: "
            f"{first['n_runs']} held-out runs of each input kind, 1 s.", "",
            "| M | member | " + " | ".join(f"{n}: open loop (quasi-periodic / steps) | {n}: closed loop [% of R]"
                                          for n in names) + " |",
            "| ---: | --- | " + " | ".join("---: | ---:" for _ in names) + " |"]
    keyed = [{(row["M"], row["case"]): row for row in r.data["rows"]} for r in results]
    for row in first["rows"]:
        cells = []
        for rows in keyed:
            r = rows.get((row["M"], row["case"]))
            cells += (["-", "-"] if r is None else
                      [f"{r['qp_ratio']:.3f} / {r['steps_ratio']:.3f}",
                       f"{r['mean_error_pct']:.2f}" if "mean_error_pct" in r else "-"])
        out.append(f"| {row['M']} | {row['label']} | " + " | ".join(cells) + " |")
    return "\n".join(out)


# --- Table II on the hil profile (benchmarks/hardware_table.py, benchmarks/hil_ablation.py) -------------------------

CASES = ("circle", "circle offset-free", "figure8", "figure8 offset-free")


def _tuning_label(t: dict) -> str:
    if t.get("filter_time_constant") is None:
        return "no filter"
    return f"filter {t['filter_time_constant']:g} s + shift {t.get('reference_shift', 0)}"


@table("hardware_table")
def hardware_table(result) -> str:
    """Table II on the ``hil`` profile: open loop, the chosen tuning, the four runs, the step's CPU, QP failures;
    the tuning runs; GNN-MPC against the best baseline. The smallest mean of each column is bold."""
    s = result.data
    models = s["models"]
    best = {c: min(m[c]["mean_error_mm"] for m in models.values()) for c in CASES}
    best_open = min(m["open_loop_mm"] for m in models.values())
    bold = lambda text, yes: f"**{text}**" if yes else text  # noqa: E731
    out = [provenance_line(result.provenance, result.path), "",
           "| model | open loop 1 s EE RMSE (mm) | tuning chosen | " + " | ".join(
               f"{c} mean / max (mm)" for c in CASES) + " | step CPU median / p95 (ms) | QP failures |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for label, m in models.items():
        cells = [bold(f"{m[c]['mean_error_mm']:.2f}", m[c]["mean_error_mm"] == best[c]) + f" / {m[c]['max_error_mm']:.2f}"
                 for c in CASES]
        open_loop = bold(f"{m['open_loop_mm']:.2f} +- {m['open_loop_std_mm']:.2f}", m["open_loop_mm"] == best_open)
        med = statistics.median(m[c]["cpu_median_ms"] for c in CASES)
        p95 = max(m[c]["cpu_p95_ms"] for c in CASES)
        out.append(f"| {label} | {open_loop} | {_tuning_label(m['tuning'])} | " + " | ".join(cells)
                   + f" | {med:.2f} / {p95:.2f} | {sum(m[c]['qp_failures'] for c in CASES)} |")
    grid = s["tuning_grid"]
    out += ["", "Tuning runs (circle 30 mm, period 8 s, 3 s; mean error mm), same run:", "",
            "| model | " + " | ".join(_tuning_label(t) for t in grid) + " |", "| --- |" + " --- |" * len(grid)]
    out += [f"| {label} | " + " | ".join(f"{g['mean_error_mm']:.2f}" for g in m["grid"]) + " |"
            for label, m in models.items()]
    out += ["", f"GNN-MPC against the best baseline (mean error), next to the paper's "
            f"+{s['paper']['improvement_pct']:.1f} %:", "",
            "| case | GNN mm | best baseline | its mm | improvement |", "| --- | --- | --- | --- | --- |"]
    for c in CASES:
        imp = s["improvement_pct"][c]
        out.append(f"| {c} | {models['GNN'][c]['mean_error_mm']:.2f} | {imp['best_baseline']} | "
                   f"{models[imp['best_baseline']][c]['mean_error_mm']:.2f} | {imp['pct']:.1f} % |")
    return "\n".join(out)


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


# --- tracking on the 4-node trunk (benchmarks/tracking.py, benchmarks/baselines.py) -----------------------------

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


STEP_CASES = {"circle": "40 mm circle, the default model and controller", "obstacle": "the same through one sphere",
              "m1000": "condense + QP, M = 1000 chain, N = 20"}


@table("step_ab")
def step_ab(result) -> str:
    """``benchmarks.step --json``: per case the old and new medians of the step's thread CPU, their ratio, the median
    of the per-round ratios and the target, then the circle's stage medians."""
    cases, p = result.data["cases"], result.provenance
    out = [provenance_line(p, result.path, f"; old: {p['old']}" if p.get("old") else ""), "",
           "| case | old [ms] | new [ms] | ratio | median of the per-round ratios | target |",
           "| --- | --- | --- | --- | --- | --- |"]
    for name, c in cases.items():
        out.append(f"| {STEP_CASES.get(name, name)} | {c['old']['cpu_ms']:.2f} | {c['new']['cpu_ms']:.2f} | "
                   f"{c['ratio_cpu']:.2f} | {c['ratio_round_median']:.2f} ({len(c['ratio_per_round'])} rounds) | "
                   f"{c['target']:.2f} |")
    c = cases["circle"]
    stages = ", ".join(f"{k} {c['old'][k + '_ms']:.2f} -> {c['new'][k + '_ms']:.2f}" for k in ("linearize", "condense", "solve"))
    out += ["", f"Stages of the circle (ms, old -> new): {stages}."]
    return "\n".join(out)


@table("default_tuning")
def default_tuning(result) -> str:
    """``benchmarks.default_tuning --json`` runs: one row per setting (weights, estimate gain, score, the servo runs'
    means, kept or not), the setting the trunk ships marked, then the rejected settings of ``rejected_lighter_rate``."""
    from ..control.trunk_mpc import TRUNK_OFFSET_FREE, TRUNK_TUNING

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
