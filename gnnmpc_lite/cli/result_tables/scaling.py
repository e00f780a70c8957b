"""The tables of scale and avoidance: the local family in closed loop and held out (``benchmarks/scalability.py``,
``benchmarks/local_family_training.py``), on changed physics (``benchmarks/family_physics.py``), and the obstacle
scenarios (``benchmarks/obstacles.py``)."""

from __future__ import annotations

import math
from pathlib import Path

from ..provenance import provenance_line
from .registry import table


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
    member, each model's open-loop ratio (quasi-periodic / steps) and closed-loop mean error in % of the radius
    (a run with ``--offset-free GAIN`` is named with its gain)."""
    out = [provenance_line(r.provenance, r.path) for r in results]
    names = [f"`{Path(r.data['model']).name}`" + (f" + offset-free {r.data['offset_free']:g}"
                                                  if r.data.get("offset_free") else "") for r in results]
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
