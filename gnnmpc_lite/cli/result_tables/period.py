"""The control period's tables: the levers at 1000 nodes and on the 4-node trunk (``benchmarks/rti.py``) and the
step against an old commit's (``benchmarks/step.py``)."""

from __future__ import annotations

from ..provenance import format_commit, provenance_line
from .registry import table


def _figure_extra(figure: str | None) -> str:
    return f", figure `{figure}`" if figure else ""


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
