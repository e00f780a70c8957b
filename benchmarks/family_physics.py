"""A family model on members whose physics differs from the nominal one: open loop and closed loop.

Members (:data:`CASES`) are the nominal local trunk member with some of its
:class:`~gnnmpc_lite.sim.local_family.LocalTrunkParams` scaled: none; disc mass +20 %; foundation stiffness +20 %;
every damping -20 %; a tip disc of 2x and 5x the disc mass; spine (backbone) and shear stiffness together +20 % and
+50 %. For each member and size ``M`` (default 100):

* **open loop**: the 1 s end-effector RMSE of the model's rollout against MuJoCo over the no-motion error (the
  tip stays where it is), on held-out inputs as ``benchmarks/local_family_training.py`` evaluates them: quasi-periodic
  runs (seeds from 10 000) and step runs (:func:`step_inputs`: a new level, uniform in the bounds, every 0.25 s;
  seeds from 10 500), each from rest, ``--n-runs`` of each (default 3), the ratio of the mean errors;
* **closed loop**: the member controller (:func:`~gnnmpc_lite.control.member.member_controller`, the step of
  :func:`~gnnmpc_lite.control.options.options_for`: ``FAST`` from 30 nodes) along the member's circle
  (:func:`~gnnmpc_lite.control.member.member_reference`, radius 0.4 of *this* member's reach, period 4 s, as
  ``gnnmpc-lite track --plant`` builds it), ``--settle`` s (default 0.5) then ``--seconds`` s (default 6) of
  tracking; the mean end-effector error as a percentage of the radius, and the QP failures. ``--offset-free GAIN``
  adds the disturbance estimate (:mod:`~gnnmpc_lite.control.offset_free`) to that step (with ``FAST``'s reused
  prediction the estimate enters the offsets of the reused nominal).

A model that sees the member's physics (``N_ATTR_PHYS`` node attributes, :mod:`gnnmpc_lite.sim.local_physics`) is
given the member's parameters, as ``gnnmpc-lite track --plant`` gives them; the others see only the member's size.

Usage::

    python -m benchmarks.family_physics                                    # the shipped family model, M = 100
    python -m benchmarks.family_physics --model data/local_trunk_gnn_randomized.npz --sizes 100 1000 --json out.json
    python -m benchmarks.family_physics --cases stiff+50 --sizes 30 --n-runs 1 --seconds 2   # a quick look
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace

import numpy as np

from gnnmpc_lite.sim.local_family import FAMILY_MODEL, LocalTrunkParams

EVAL_SEED = 10_000  # quasi-periodic runs (benchmarks/local_family_training.py); steps from EVAL_SEED + STEP_OFFSET
STEP_OFFSET = 500
STEP_HOLD_S = 0.25
PERIOD_S = 4.0
DAMPINGS = ("backbone_damping", "shear_damping", "foundation_damping")

#: ``name -> (label, {field: factor on the nominal value})``.
CASES = {
    "none": ("none", {}),
    "mass+20": ("disc mass +20 %", {"disc_mass": 1.2}),
    "foundation+20": ("foundation stiffness +20 %", {"foundation_stiffness": 1.2}),
    "damping-20": ("dampings -20 %", {k: 0.8 for k in DAMPINGS}),
    "tip2x": ("tip disc 2x mass", {"tip_mass_factor": 2.0}),
    "tip5x": ("tip disc 5x mass", {"tip_mass_factor": 5.0}),
    "stiff+20": ("spine and shear stiffness +20 %", {"backbone_stiffness": 1.2, "shear_stiffness": 1.2}),
    "stiff+50": ("spine and shear stiffness +50 %", {"backbone_stiffness": 1.5, "shear_stiffness": 1.5}),
}


def case_params(name: str) -> LocalTrunkParams:
    """The ``LocalTrunkParams`` of case ``name`` (:data:`CASES`): the nominal ones with the case's factors."""
    if name not in CASES:
        raise ValueError(f"unknown case {name!r}; expected one of {', '.join(CASES)}")
    base = LocalTrunkParams()
    return replace(base, **{k: getattr(base, k) * f for k, f in CASES[name][1].items()})


def step_inputs(steps: int, dt: float, u_min, u_max, seed, hold: float = STEP_HOLD_S) -> np.ndarray:
    """Piecewise-constant inputs ``(steps, nu)``: a level uniform in ``[u_min, u_max]`` per input, a new one every
    ``hold`` seconds (the first from t = 0), from ``numpy.random.default_rng(seed)``."""
    lo, hi = np.asarray(u_min, float), np.asarray(u_max, float)
    k = max(1, int(round(hold / dt)))
    levels = np.random.default_rng(seed).uniform(lo, hi, size=(-(-steps // k), lo.size))
    return np.repeat(levels, k, axis=0)[:steps]


def open_loop(model, plant, kind: str, n_runs: int, steps: int = 100) -> dict:
    """Mean 1 s end-effector RMSE (mm) of ``model``'s rollout and of no motion on ``plant``, ``kind``
    ``"quasi_periodic"`` or ``"steps"``; ``ratio`` = model / no motion."""
    from gnnmpc_lite.sim.excitation import quasi_periodic

    errs, still = [], []
    for i in range(n_runs):
        if kind == "quasi_periodic":
            seed = EVAL_SEED + i
            us = quasi_periodic(steps, plant.dt, plant.u_min, plant.u_max, seed)
        else:
            seed = EVAL_SEED + STEP_OFFSET + i
            us = step_inputs(steps, plant.dt, plant.u_min, plant.u_max, seed)
        xs = [plant.reset(seed=seed)]
        for u in us:
            xs.append(plant.step(u))
        xs = np.array(xs)
        pred = model.rollout(xs[0], us)
        errs.append(np.sqrt(np.mean(np.sum((pred[1:, -1, :3] - xs[1:, -1, :3]) ** 2, axis=-1))))
        still.append(np.sqrt(np.mean(np.sum((xs[1:, -1, :3] - xs[0, -1, :3]) ** 2, axis=-1))))
    return dict(rmse_mm=1e3 * float(np.mean(errs)), still_mm=1e3 * float(np.mean(still)),
                ratio=float(np.mean(errs) / np.mean(still)))


def closed_loop(model, plant, seconds: float, settle: float, offset_free: float | None = None) -> dict:
    """The member controller on ``plant`` along its circle (module docstring): mean error (mm, % of the radius), QP
    failures, median thread CPU per period; ``offset_free``: the disturbance estimate's gain (``None``: none)."""
    from gnnmpc_lite.control.member import RADIUS_FRACTION, member_controller, member_radius, member_reference
    from gnnmpc_lite.control.offset_free import OffsetFree
    from gnnmpc_lite.control.options import options_for
    from gnnmpc_lite.control.tracking import run_tracking

    params = plant.family_params
    radius = member_radius(plant.n_node, RADIUS_FRACTION, params)
    ref = member_reference("circle", plant, radius, PERIOD_S, seconds)
    options = options_for(model)
    if offset_free is not None:
        options = options.replace(offset_free=OffsetFree(gain=offset_free))
    ctrl = member_controller(model, plant, ref, options, radius)
    res = run_tracking(plant, ctrl, ref, seconds, settle_seconds=settle, plan_every=0, progress=False)
    s = res.summary()
    return dict(radius_mm=1e3 * radius, mean_error_mm=s["mean_error_mm"], max_error_mm=s["max_error_mm"],
                mean_error_pct=100 * s["mean_error_mm"] / (1e3 * radius), qp_failures=s["qp_failures"],
                period_median_ms=res.periods()["period_median_ms"])


def run(model_path=None, sizes=(100,), cases=tuple(CASES), n_runs: int = 3, seconds: float = 6.0,
        settle: float = 0.5, closed: bool = True, log=print, offset_free: float | None = None) -> list[dict]:
    """One row per (size, case): the open-loop ratios and the closed-loop error (module docstring)."""
    from gnnmpc_lite.io import load_model
    from gnnmpc_lite.sim.local_family import local_trunk, member_model

    family = load_model(FAMILY_MODEL if model_path is None else model_path)
    rows = []
    for m in sizes:
        for name in cases:
            t0 = time.perf_counter()
            params = case_params(name)
            model = member_model(family, m, params)  # a model with physics attributes sees the member's
            plant = local_trunk(m, params)
            row = dict(M=m, case=name, label=CASES[name][0], factors=CASES[name][1])
            for kind, key in (("quasi_periodic", "qp"), ("steps", "steps")):
                ol = open_loop(model, plant, kind, n_runs)
                row.update({f"{key}_ratio": ol["ratio"], f"{key}_rmse_mm": ol["rmse_mm"],
                            f"{key}_still_mm": ol["still_mm"]})
            if closed:
                row.update(closed_loop(model, local_trunk(m, params), seconds, settle, offset_free))
            row["seconds"] = time.perf_counter() - t0
            rows.append(row)
            if log is not None:
                cl = (f", closed loop {row['mean_error_pct']:.2f} % of {row['radius_mm']:.3f} mm "
                      f"({row['qp_failures']} QP failures)") if closed else ""
                log(f"  M={m:5d} {row['label']:34s} open loop {row['qp_ratio']:.3f} / {row['steps_ratio']:.3f}"
                    f"{cl}  [{row['seconds']:.0f} s]")
    return rows


def targets(rows, open_max: float = 0.2, closed_max: float = 2.0) -> list[str]:
    """One line per row: met or not (open loop <= ``open_max`` on both inputs, closed loop <= ``closed_max`` %)."""
    out = []
    for r in rows:
        ok_ol = max(r["qp_ratio"], r["steps_ratio"]) <= open_max
        ok_cl = r.get("mean_error_pct", np.nan) <= closed_max
        out.append(f"M={r['M']} {r['label']}: open loop {'met' if ok_ol else 'NOT met'}, "
                   f"closed loop {'met' if ok_cl else 'NOT met'}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(FAMILY_MODEL), help="family model file (default the shipped one)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[100], help="member sizes M (default 100)")
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES),
                    help="members (default all: %(default)s)")
    ap.add_argument("--n-runs", type=int, default=3, help="held-out runs per input kind (default 3)")
    ap.add_argument("--seconds", type=float, default=6.0, help="closed-loop tracking seconds (default 6)")
    ap.add_argument("--settle", type=float, default=0.5, help="closed-loop settle seconds (default 0.5)")
    ap.add_argument("--open-loop-only", action="store_true", help="skip the closed loop (default off)")
    ap.add_argument("--offset-free", type=float, default=None, metavar="GAIN",
                    help="closed loop with the offset-free estimate at this gain in (0, 1] (default none)")
    ap.add_argument("--json", default=None, help="write the rows with provenance to this file (default none)")
    args = ap.parse_args(argv)
    if args.n_runs < 1 or args.seconds <= 0 or args.settle < 0:
        raise SystemExit("need --n-runs >= 1, --seconds > 0 and --settle >= 0")
    if args.offset_free is not None and not 0 < args.offset_free <= 1:
        raise SystemExit(f"--offset-free must be a gain in (0, 1], got {args.offset_free}")
    from gnnmpc_lite.timing import dgemm_gflops

    gflops = dgemm_gflops()
    print(f"model {args.model}; dgemm {gflops:.1f} GFLOP/s (single thread); closed loop {args.settle:g} s settle + "
          f"{args.seconds:g} s of the circle")
    rows = run(args.model, args.sizes, args.cases, args.n_runs, args.seconds, args.settle, not args.open_loop_only,
               offset_free=args.offset_free)
    if not args.open_loop_only:
        for line in targets(rows):
            print("  " + line)
    if args.json:
        from gnnmpc_lite.cli.provenance import provenance
        from gnnmpc_lite.io import write_atomic

        gflops_after = dgemm_gflops()
        out = dict(model=args.model, sizes=args.sizes, n_runs=args.n_runs, seconds=args.seconds, settle=args.settle,
                   offset_free=args.offset_free,
                   step_hold_s=STEP_HOLD_S, period_s=PERIOD_S, rows=rows,
                   provenance=provenance(dgemm_gflops=[gflops, gflops_after]))
        write_atomic(args.json, json.dumps(out, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
