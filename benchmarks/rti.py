"""The control period at M = 1000 nodes on one core: each lever of the fast step measured side by side in one run.

The problem is the scalability one on the local trunk family (:mod:`gnnmpc_lite.sim.local_family`, the MuJoCo
plant at every M, the shipped family model ``data/local_trunk_gnn.npz`` moved onto the member, an EE circle
scaled to the member, light velocity weights on every node, an EE box; N = 20, nu = 6, 100 Hz) with frozen
sensitivities and the Toeplitz condenser. The configurations, each adding one lever to the previous:

* ``base``    - frozen step in one phase after the measurement, OSQP, float64 forward passes, a fresh rollout;
* ``split``   - RTI's preparation / feedback phases (``phases="split"``): the rollout, the linearization and the
  input part of the condensing move after the input is sent; the feedback is the free response and the QP;
* ``daqp``    - the same with the DAQP backend (dual active set, warm-started with the last active set);
* ``float32`` - the prediction's forward passes in single precision (``GNNDynamics.forward_dtype``);
* ``reuse``   - rollout reuse (``Reuse(every=20, tol=1e-3, keep_sensitivities=False)``): the last nominal shifted
  by one stage plus one model step, a fresh rollout on deviation or every 20 steps (:mod:`gnnmpc_lite.control.nominal`);
* ``keep``    - the reused nominals also keep the last fresh frozen sensitivities (``Reuse(keep_sensitivities=True)``;
  this configuration is the ``FAST`` preset): no Jacobian, and the Toeplitz preparation keeps its input responses,
  Hessian and rows.

Rounds alternate the configurations (rotating their order) so load changes hit all of them; thread CPU time is
the figure (wall time beside it). Reported: median and p95 of the whole period's CPU (feedback + preparation) and of
the feedback phase alone, each lever's ratio to the previous configuration and to ``base``, the EE error of the
timed steps as a fraction of the radius, and the budget: the time of 1 GFLOP at this run's single-thread dgemm rate
(the slower of before and after). Target (1000 nodes at 100 Hz): period <= budget, feedback <= budget / 5.

``--errors M``: each configuration's closed-loop error on the M-disc member over ``--error-steps`` steps (the
levers are kept only where the error stays within 5 % of ``base``); ``--trunk``: the same on the 4-node trunk's
40 mm circle; ``--full-sizes``: the full-sensitivity step (split, DAQP, float32, then with rollout reuse and kept
sensitivities: the previous stages' linearization shifted, one new stage) at several M, for the largest M within
the budget.

Run ``python -m benchmarks.rti`` (``--quick``: M = 100, fewer steps; ``--json PATH``, ``--plot PATH``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from gnnmpc_lite.control.options import EXACT, FAST, Fresh, RTIOptions, Reuse
from gnnmpc_lite.cli.result_tables import RTI_LABELS, rti_markdown
from gnnmpc_lite.timing import dgemm_gflops

CONFIGS = ("base", "split", "daqp", "float32", "reuse", "keep", "spread")


def controller_options(config: str, sensitivities: str = "frozen") -> RTIOptions:
    """The options of one configuration (module docstring): the levers of :data:`~gnnmpc_lite.control.options.FAST`
    added one by one to the one-phase step; ``spread`` with frozen sensitivities is ``FAST`` itself."""
    level = CONFIGS.index(config)
    reuse = FAST.prediction
    prediction = (Fresh() if level < 4 else Reuse(reuse.every, reuse.tol, False) if level == 4 else
                  Reuse(reuse.every, reuse.tol, True, spread=level >= 6))
    return EXACT.replace(sensitivities=sensitivities, phases="split" if level >= 1 else "single",
                         qp_backend=FAST.qp_backend if level >= 2 else EXACT.qp_backend,
                         precision=FAST.precision if level >= 3 else EXACT.precision, prediction=prediction)


def family_controller(M: int, config: str, steps: int, model_path=None, sensitivities: str = "frozen"):
    """``(plant, controller, reference, radius)`` of one configuration on the ``M``-disc MuJoCo member."""
    from benchmarks.scalability import make_controller, member_radius, transferred_model
    from gnnmpc_lite.control.references import circle
    from gnnmpc_lite.sim.local_family import local_trunk

    options = controller_options(config, sensitivities)
    model = transferred_model(M, model_path)
    plant = local_trunk(M)
    radius = member_radius(M)
    ref = circle(radius, 4.0, rest_pose=plant.rest_state(), seconds=(steps + 10) * plant.dt, dt=plant.dt,
                 base=np.zeros(3))
    ctrl = make_controller(model, plant, ref, options, radius)
    ctrl.set_reference(ref)
    return plant, ctrl, ref, radius


def ee_error(plant, ref, step: int, x) -> float:
    """End-effector distance (m) of the state ``x`` after control step ``step`` from the reference there."""
    return float(np.linalg.norm(x[-1, :3] - ref.x[min(step + 1, ref.x.shape[0] - 1), -1, :3]))


def run(M: int = 1000, rounds: int = 3, steps: int = 30, settle: int = 10, model_path=None, progress=print) -> dict:
    """Per configuration the pooled per-step timings (ms) of ``rounds`` rounds of ``steps`` timed steps."""
    loops = {}
    for config in CONFIGS:
        plant, ctrl, ref, radius = family_controller(M, config, rounds * (steps + settle), model_path)
        loops[config] = [plant, ctrl, plant.reset(), ref, radius]
    keys = ("cpu", "total", "feedback_cpu", "feedback", "shift", "linearize", "condense", "solve")
    pooled = {c: {k: [] for k in keys} | {"failures": 0, "ee_frac": []} for c in CONFIGS}
    for rnd in range(rounds):
        order = CONFIGS[rnd % len(CONFIGS):] + CONFIGS[:rnd % len(CONFIGS)]
        for config in order:
            plant, ctrl, x, ref, radius = loops[config]
            t0 = time.perf_counter()
            for i in range(settle + steps):
                u = ctrl.step(x)
                x = plant.step(u)
                if i >= settle:
                    pooled[config]["ee_frac"].append(ee_error(plant, ref, ctrl.n - 1, x) / radius)
            loops[config][2] = x
            t = ctrl.timings
            for k in keys:
                pooled[config][k] += list(1e3 * t[k][-steps:])
            pooled[config]["failures"] = int(ctrl.failures)
            if progress:
                progress(f"round {rnd + 1}/{rounds} {config:>7}: period {np.median(1e3 * t['cpu'][-steps:]):.2f} ms "
                         f"CPU, feedback {np.median(1e3 * t['feedback_cpu'][-steps:]):.2f} ms "
                         f"[{time.perf_counter() - t0:.0f} s]")
    return pooled


def closed_loop_errors(M: int, steps: int, settle: int = 50, model_path=None, progress=print) -> list[dict]:
    """Each configuration's closed loop on the ``M``-disc member: mean EE error as a fraction of the radius."""
    from gnnmpc_lite.control.tracking import run_tracking

    rows = []
    for config in CONFIGS:
        plant, ctrl, ref, radius = family_controller(M, config, steps + settle, model_path)
        res = run_tracking(plant, ctrl, ref, steps * plant.dt, settle_seconds=settle * plant.dt, plan_every=0)
        sm = res.summary()
        rows.append(dict(config=config, M=M, mean_frac=sm["mean_error_mm"] / (1e3 * radius),
                         mean_mm=sm["mean_error_mm"], max_mm=sm["max_error_mm"], failures=sm["qp_failures"],
                         cpu_ms=float(np.median(1e3 * res.timings["cpu"][-steps:]))))
        if progress:
            r = rows[-1]
            progress(f"M = {M} {config}: mean {100 * r['mean_frac']:.2f} % of the radius, {r['failures']} QP failures")
    return rows


def full_sizes(sizes, steps: int = 30, settle: int = 10, model_path=None, progress=print) -> list[dict]:
    """The full-sensitivity step on the members ``sizes``, without (``float32``: split, DAQP, float32) and with
    rollout reuse and kept sensitivities (``keep``): period and feedback CPU, and the EE error of the timed steps."""
    rows = []
    for M in sizes:
        for config in ("float32", "keep"):
            plant, ctrl, ref, radius = family_controller(M, config, steps + settle, model_path, sensitivities="full")
            x, err = plant.reset(), []
            for i in range(settle + steps):
                x = plant.step(ctrl.step(x))
                if i >= settle:
                    err.append(ee_error(plant, ref, ctrl.n - 1, x) / radius)
            t = ctrl.timings
            rows.append(dict(M=M, config=config, cpu_ms=float(np.median(1e3 * t["cpu"][-steps:])),
                             feedback_cpu_ms=float(np.median(1e3 * t["feedback_cpu"][-steps:])),
                             ee_mean_frac=float(np.mean(err)), failures=ctrl.failures))
            if progress:
                progress(f"full sensitivities, M = {M}, {config}: period {rows[-1]['cpu_ms']:.2f} ms CPU")
    return rows


def long_run(M: int, periods: int, settle: int = 50, config: str = "spread", model_path=None,
             progress=print) -> dict:
    """``periods`` control periods of one configuration (default ``spread``, the ``FAST`` preset: the default on a
    large member) after ``settle`` untimed ones: every period's thread CPU (ms), its feedback's, and the EE error."""
    plant, ctrl, ref, radius = family_controller(M, config, settle + periods, model_path)
    x, err, t0 = plant.reset(), [], time.perf_counter()
    for i in range(settle + periods):
        x = plant.step(ctrl.step(x))
        if i >= settle:
            err.append(ee_error(plant, ref, ctrl.n - 1, x) / radius)
        if progress and (i + 1) % 200 == 0:
            progress(f"long run M = {M} {config}: {i + 1}/{settle + periods} periods [{time.perf_counter() - t0:.0f} s]")
    t = ctrl.timings
    return dict(M=M, config=config, cpu=list(1e3 * t["cpu"][-periods:]),
                feedback_cpu=list(1e3 * t["feedback_cpu"][-periods:]), ee_mean_frac=float(np.mean(err)),
                failures=int(ctrl.failures))


def period_figures(cpu, feedback, budget: float) -> dict:
    """Median, p95, p99 and max of the period (ms), the feedback's median and max, the periods over ``budget``."""
    cpu, feedback = np.asarray(cpu), np.asarray(feedback)
    return dict(periods=int(cpu.size), median_ms=float(np.median(cpu)), p95_ms=float(np.percentile(cpu, 95)),
                p99_ms=float(np.percentile(cpu, 99)), max_ms=float(np.max(cpu)),
                over_budget=int(np.sum(cpu > budget)), feedback_median_ms=float(np.median(feedback)),
                feedback_max_ms=float(np.max(feedback)))


def summarize(pooled: dict, gflops: tuple) -> dict:
    rate = min(gflops)
    budget = 1e3 / rate  # ms for 1 GFLOP at the run's (slower) dgemm rate
    out = {"dgemm_gflops": list(gflops), "budget_ms": budget, "configs": {}}
    prev = None
    for config in CONFIGS:
        p = {k: np.asarray(v) for k, v in pooled[config].items() if k not in ("failures", "ee_frac")}
        row = {f"{k}_ms": float(np.median(v)) for k, v in p.items()}
        row["ee_mean_frac"] = float(np.mean(pooled[config]["ee_frac"]))
        row.update(cpu_p95_ms=float(np.percentile(p["cpu"], 95)), cpu_p99_ms=float(np.percentile(p["cpu"], 99)),
                   cpu_max_ms=float(np.max(p["cpu"])), over_budget=int(np.sum(p["cpu"] > budget)),
                   feedback_cpu_p95_ms=float(np.percentile(p["feedback_cpu"], 95)),
                   failures=pooled[config]["failures"])
        row["ratio_to_base"] = row["cpu_ms"] / float(np.median(pooled["base"]["cpu"]))
        row["ratio_to_previous"] = 1.0 if prev is None else row["cpu_ms"] / out["configs"][prev]["cpu_ms"]
        row["period_met"] = row["cpu_ms"] <= budget
        row["feedback_met"] = row["feedback_cpu_ms"] <= budget / 5
        out["configs"][config] = row
        prev = config
    return out


def print_summary(s: dict, M: int) -> None:
    print(f"M = {M}, frozen sensitivities, N = 20; dgemm {s['dgemm_gflops'][0]:.1f} / {s['dgemm_gflops'][1]:.1f} "
          f"GFLOP/s (before / after): budget 1 GFLOP = {s['budget_ms']:.1f} ms, feedback budget "
          f"{s['budget_ms'] / 5:.1f} ms")
    print(f"{'config':>7} {'period CPU':>11} {'p95':>7} {'max':>7} {'feedback CPU':>13} {'p95':>7} {'x prev':>7} "
          f"{'x base':>7} {'rollout':>8} {'lin':>6} {'cond':>6} {'QP':>6} {'EE err':>7} {'fail':>5}")
    for c, r in s["configs"].items():
        print(f"{c:>7} {r['cpu_ms']:>9.2f}ms {r['cpu_p95_ms']:>7.2f} {r['cpu_max_ms']:>7.2f} {r['feedback_cpu_ms']:>11.2f}ms "
              f"{r['feedback_cpu_p95_ms']:>7.2f} {r['ratio_to_previous']:>7.2f} {r['ratio_to_base']:>7.2f} "
              f"{r['shift_ms']:>8.2f} {r['linearize_ms']:>6.2f} {r['condense_ms']:>6.2f} {r['solve_ms']:>6.2f} "
              f"{100 * r['ee_mean_frac']:>6.2f}% {r['failures']:>5d}")
    best = s["configs"][CONFIGS[-1]]
    print(f"target period <= {s['budget_ms']:.1f} ms: {'met' if best['period_met'] else 'MISSED'} "
          f"({best['cpu_ms']:.2f} ms; max {best['cpu_max_ms']:.2f} ms, {best['over_budget']} periods over); "
          f"feedback <= {s['budget_ms'] / 5:.1f} ms: "
          f"{'met' if best['feedback_met'] else 'MISSED'} ({best['feedback_cpu_ms']:.2f} ms)")


LABELS = RTI_LABELS


def markdown(s: dict) -> str:
    """The summary's tables in Markdown (:func:`gnnmpc_lite.cli.result_tables.rti_markdown`, the renderer of
    docs/results/realtime.md)."""
    return rti_markdown(s)


def plot(s: dict, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.6))
    names = list(s["configs"])
    x = np.arange(len(names))
    period = [s["configs"][c]["cpu_ms"] for c in names]
    feedback = [s["configs"][c]["feedback_cpu_ms"] for c in names]
    ax.bar(x - 0.2, period, 0.4, label="whole period (thread CPU)")
    ax.bar(x + 0.2, feedback, 0.4, label="feedback phase (latency)")
    ax.axhline(s["budget_ms"], color="k", ls="--", lw=1, label=f"budget: 1 GFLOP of dgemm ({s['budget_ms']:.1f} ms)")
    ax.axhline(s["budget_ms"] / 5, color="0.5", ls=":", lw=1, label="feedback budget (1/5)")
    ax.set_xticks(x, names)
    ax.set_ylabel("ms per control step")
    ax.set_title(f"M = {s.get('M', 1000)} nodes, frozen RTI, one core: each lever added")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


TRUNK_CASES = (  # name, options
    ("EXACT (full, single, OSQP)", EXACT),
    ("full, split, DAQP", controller_options("daqp", "full")),
    ("full, split, DAQP, float32, reuse, kept", controller_options("keep", "full")),
    ("frozen, single, OSQP", controller_options("base")),
    ("frozen, split, DAQP", controller_options("daqp")),
    ("+ float32", controller_options("float32")),
    ("+ rollout reuse", controller_options("reuse")),
    ("+ kept sensitivities", controller_options("keep")),
    ("+ spread refresh (FAST)", FAST),
)


def trunk_errors(seconds: float = 20.0, progress=print) -> list[dict]:
    """Each lever's effect on the closed-loop error: the 40 mm / 10 s circle on the MuJoCo trunk with the shipped
    model (``TRUNK_TUNING``), mean and max end-effector error and the step's CPU median, per configuration."""
    from gnnmpc_lite.data import DEFAULT_MODEL
    from gnnmpc_lite.io import load_model
    from gnnmpc_lite.sim.trunk import TrunkSim
    from gnnmpc_lite.control.tracking import make_reference, run_tracking, trunk_controller

    shipped = load_model(DEFAULT_MODEL)
    rows = []
    for name, options in TRUNK_CASES:
        plant = TrunkSim()
        ref = make_reference("circle", 40.0, 10.0, seconds + 2.0, plant.rest_state(), plant.dt)
        ctrl = trunk_controller(shipped, plant, ref, options=options)
        res = run_tracking(plant, ctrl, ref, seconds, plan_every=0)
        sm = res.summary()
        rows.append(dict(config=name, mean_mm=sm["mean_error_mm"], max_mm=sm["max_error_mm"],
                         cpu_ms=float(np.median(1e3 * res.timings["cpu"])),
                         feedback_cpu_ms=float(np.median(1e3 * res.timings["feedback_cpu"])),
                         failures=sm["qp_failures"]))
        if progress:
            r = rows[-1]
            progress(f"trunk {name}: mean {r['mean_mm']:.3f} mm, max {r['max_mm']:.3f} mm, "
                     f"step {r['cpu_ms']:.2f} ms CPU")
    return rows


def main(argv=None) -> None:
    from gnnmpc_lite.cli.app import HelpFormatter

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    ap.add_argument("--nodes", type=int, default=1000, help="number of nodes M (default 1000)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds per configuration (default 3)")
    ap.add_argument("--steps", type=int, default=30, help="timed steps per round (default 30)")
    ap.add_argument("--settle", type=int, default=10, help="untimed steps before each round's timed ones (default 10)")
    ap.add_argument("--model", type=Path, default=None,
                    help="family GNN model file (default: the shipped family model, data/local_trunk_gnn.npz)")
    ap.add_argument("--quick", action="store_true", help="M = 100, one round of 10 steps, a smoke run (default: off)")
    ap.add_argument("--errors", type=int, default=None, metavar="M",
                    help="also run each configuration's closed loop on the M-disc member for the error (default: off)")
    ap.add_argument("--error-steps", type=int, default=300,
                    help="control steps of each --errors closed loop, after 50 settling steps (default 300)")
    ap.add_argument("--full-sizes", type=int, nargs="*", default=(),
                    help="members M on which to time the full-sensitivity step (split, DAQP, float32) (default: none)")
    ap.add_argument("--periods", type=int, default=0, metavar="P",
                    help="also time P periods in a row of the FAST preset (the default on a large member) after 50 "
                         "settling ones: median, p95, p99, max, periods over the budget (default: off)")
    ap.add_argument("--trunk", action="store_true",
                    help="also run the 4-node trunk's 40 mm circle with each lever, the closed-loop error "
                         "(default: off)")
    ap.add_argument("--json", type=Path, default=None, help="write the summary as JSON here (default: none)")
    ap.add_argument("--plot", type=Path, default=None, help="draw the bar chart here (default: none)")
    ap.add_argument("--markdown", action="store_true", help="also print the tables as Markdown (default: off)")
    ap.add_argument("--from-json", type=Path, default=None,
                    help="print the tables of a stored run (its --json file) instead of measuring (default: off)")
    args = ap.parse_args(argv)
    from gnnmpc_lite.cli.outputs import check_output_path

    try:  # refused before the long work, not after it
        if args.json is not None:
            check_output_path(args.json)
        if args.plot is not None:
            check_output_path(args.plot, plot=True)
    except ValueError as exc:
        raise SystemExit(str(exc))
    if args.from_json is not None:
        print(markdown(json.loads(args.from_json.read_text())))
        return
    if args.quick:
        args.nodes, args.rounds, args.steps, args.settle = 100, 1, 10, 5
        args.error_steps = min(args.error_steps, 100)
    before = dgemm_gflops()
    pooled = run(args.nodes, args.rounds, args.steps, args.settle, args.model,
                 progress=lambda m: print(m, file=sys.stderr, flush=True))
    s = summarize(pooled, (before, dgemm_gflops()))
    s["M"] = args.nodes
    print_summary(s, args.nodes)
    log = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    if args.errors:
        s["errors"] = closed_loop_errors(args.errors, args.error_steps, model_path=args.model, progress=log)
        base = s["errors"][0]["mean_frac"]
        print(f"closed loop on the {args.errors}-disc member ({args.error_steps} steps): mean EE error / radius")
        for r in s["errors"]:
            print(f"  {r['config']:>7} {100 * r['mean_frac']:.3f} % ({r['mean_frac'] / base:.3f}x base), "
                  f"{r['failures']} QP failures, step {r['cpu_ms']:.2f} ms CPU")
    if args.full_sizes:
        s["full"] = full_sizes(args.full_sizes, model_path=args.model, progress=log)
        for config in ("float32", "keep"):
            rows = [r for r in s["full"] if r["config"] == config]
            within = [r["M"] for r in rows if r["cpu_ms"] <= s["budget_ms"]]
            print(f"full sensitivities ({LABELS[config]}, cumulative): " + ", ".join(
                f"M = {r['M']}: {r['cpu_ms']:.2f} ms ({100 * r['ee_mean_frac']:.1f} %)" for r in rows)
                + f"; largest M within the budget: {max(within) if within else 'none'}")
    if args.periods:
        run_ = long_run(args.nodes, args.periods, model_path=args.model, progress=log)
        s["long"] = dict(period_figures(run_["cpu"], run_["feedback_cpu"], s["budget_ms"]), M=args.nodes,
                         config=run_["config"], ee_mean_frac=run_["ee_mean_frac"], failures=run_["failures"])
        r = s["long"]
        print(f"{r['periods']} periods in a row, M = {args.nodes}, FAST: median {r['median_ms']:.2f} ms, p95 "
              f"{r['p95_ms']:.2f}, p99 {r['p99_ms']:.2f}, max {r['max_ms']:.2f} ms against the budget "
              f"{s['budget_ms']:.1f} ms: {r['over_budget']} over; feedback median {r['feedback_median_ms']:.2f} ms "
              f"(target {s['budget_ms'] / 5:.1f}); EE error {100 * r['ee_mean_frac']:.2f} % of the radius, "
              f"{r['failures']} QP failures")
    if args.trunk:
        s["trunk"] = trunk_errors(10.0 if args.quick else 20.0, progress=log)
        base = s["trunk"][0]["mean_mm"]
        print("4-node trunk, 40 mm circle (MuJoCo, shipped model): mean / max EE error, step CPU, feedback CPU")
        for r in s["trunk"]:
            print(f"  {r['config']:<28} {r['mean_mm']:.3f} / {r['max_mm']:.3f} mm ({r['mean_mm'] / base:.3f}x), "
                  f"{r['cpu_ms']:.2f} ms, feedback {r['feedback_cpu_ms']:.2f} ms, {r['failures']} QP failures")
    if args.markdown:
        print(markdown(s))
    if args.json is not None:
        from gnnmpc_lite.cli.provenance import provenance
        from gnnmpc_lite.io import write_atomic

        s["provenance"] = provenance(dgemm_gflops=s["dgemm_gflops"], dgemm_note="single thread, thread CPU")
        write_atomic(args.json, json.dumps(s, indent=2).encode())
    if args.plot is not None:
        plot(s, args.plot)


if __name__ == "__main__":
    main()
