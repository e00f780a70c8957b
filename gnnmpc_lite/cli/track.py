"""``gnnmpc-lite track``: closed-loop MPC with a model of any kind on the trunk, a member of any size or any plant.

The model is moved onto the plant's graph where it can be (a family model on a member of another size,
:func:`gnnmpc_lite.registry.on_plant`), the tuning and the reference's size come from the plant, and the
controller's step is ``--step auto`` (:func:`gnnmpc_lite.control.options.options_for`), ``exact`` or ``fast``.
The summary names the error and the control period's figures against the budget of 1 GFLOP of single-thread
dgemm on thread CPU (:mod:`gnnmpc_lite.timing`).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from .._checks import same_period
from ..control.options import EXACT, FAST
from ..timing import dgemm_gflops
from .args import check_model_plant, closing_plant, duration, plant_from_args
from .outputs import SUMMARY_JSON, TRACK_CSV, check_output_path

__all__ = ["STEP_CHOICES", "STEP_PRESETS", "cmd_track", "track_main"]

#: ``--step``: the controller presets by name (``auto``: :func:`~gnnmpc_lite.control.options.options_for`).
STEP_PRESETS = {"exact": EXACT, "fast": FAST}
STEP_CHOICES = ("auto", *STEP_PRESETS)



def cmd_track(args) -> int:
    summary = track_main(args)
    print(json.dumps(summary, indent=2))
    return 0


#: ``--radius-mm`` on a plant that is not a member of the local trunk family (the built-in trunk's circle).
TRUNK_RADIUS_MM = 40.0


def track_main(args) -> dict:
    """``gnnmpc-lite track``: closed-loop MPC with a model of any kind on the MuJoCo trunk (or ``--plant``, a member
    of the local trunk family of any size with ``--nodes``, or a sheet); writes ``--plot/--csv/--json``.

    ``args`` has ``shape, period, seconds, model`` and optional ``radius_mm, radius_frac, step, plant, nodes, plot,
    csv, json``. Returns the :meth:`TrackingResult.summary` dict with the :meth:`TrackingResult.periods` against
    the budget of 1 GFLOP of single-thread dgemm, and the reference's size.
    """
    from ..control.member import RADIUS_FRACTION, member_radius, member_reference
    from ..control.options import options_for
    from ..control.tracking import make_reference, run_tracking
    from ..control.sheet_reference import sheet_radius, sheet_reference
    from ..registry import controller_for, default_model, default_offset_free, load_any, offset_free_for
    from ..sim.local_family import is_member
    from ..sim.sheet_family import is_sheet_member
    from ..timing import gflop_budget_ms

    force = getattr(args, "force", False)
    own = {"json": SUMMARY_JSON, "csv": TRACK_CSV, "plot": None}
    for name in ("json", "csv", "plot"):  # every output checked before the run, not after it
        if getattr(args, name, None) is not None:
            check_output_path(getattr(args, name), plot=name == "plot", own=own[name], force=force)
    seconds = duration(args.seconds)
    settle = duration(getattr(args, "settle", 2.0), "--settle", zero=True)
    radius_mm, frac = getattr(args, "radius_mm", None), getattr(args, "radius_frac", None)
    if not np.isfinite(args.period) or args.period <= 0:
        raise ValueError(f"`--period` must be a finite number of seconds > 0, got {args.period}")
    if radius_mm is not None and not (np.isfinite(radius_mm) and radius_mm > 0):
        raise ValueError(f"`--radius-mm` must be a finite number > 0, got {radius_mm}")
    if frac is not None and not (np.isfinite(frac) and 0 < frac <= 1):
        raise ValueError(f"`--radius-frac` must be a fraction of the reach in (0, 1], got {frac}")
    tuning = {}
    r = getattr(args, "input_weight", None)
    if r is not None:
        if not (np.isfinite(r) and r >= 0):
            raise ValueError(f"`--input-weight` must be a finite number >= 0, got {r}")
        tuning["r"] = float(r)
    if args.model is not None and not Path(args.model).is_file():
        raise FileNotFoundError(f"model file not found: {args.model} (train one with `gnnmpc-lite train`)")
    plant = plant_from_args(args)
    with closing_plant(plant):  # the hil plant's torque goes off however the run ends
        sheet = is_sheet_member(plant)
        member = is_member(plant) or sheet
        if frac is not None and not member and radius_mm is None:
            raise ValueError(f"`--radius-frac` {frac} needs a plant whose reach is known (a member of the local trunk "
                             "family, e.g. --plant data/plants/local_trunk_100.json, or a sheet); for this plant give "
                             "--radius-mm")
        model_path = Path(args.model) if args.model is not None else default_model(plant)
        model = load_any(model_path, plant)  # any kind (registry); a family GNN moved onto the member's graph
        check_model_plant(args, model_path)  # trained on this plant (or forced, loudly)
        if not same_period(model.dt, plant.dt):
            raise ValueError(f"model {model_path} has dt={model.dt} s but the plant steps dt={plant.dt} s")
        if radius_mm is None:
            params = getattr(plant, "family_params", None)
            frac = RADIUS_FRACTION if frac is None else frac
            if sheet:
                radius_mm = 1e3 * sheet_radius(plant, frac)
            elif member:
                radius_mm = 1e3 * member_radius(plant.n_node, frac, params)
            else:
                radius_mm = TRUNK_RADIUS_MM
        if sheet:
            ref = sheet_reference(args.shape, plant, 1e-3 * radius_mm, args.period, seconds)
        elif member:
            ref = member_reference(args.shape, plant, 1e-3 * radius_mm, args.period, seconds)
        else:
            ref = make_reference(args.shape, radius_mm, args.period, seconds, plant.rest_state(), plant.dt,
                                 base=plant.base_position, orientation=plant.base_orientation)
        step = getattr(args, "step", "auto")
        options = options_for(model) if step == "auto" else STEP_PRESETS[step]
        preset = next((name for name, o in STEP_PRESETS.items() if o == options), "custom")
        offset_free = getattr(args, "offset_free", None)
        if offset_free is None:  # the default: registry.default_offset_free
            offset_free = default_offset_free(model, plant, options)
        if offset_free:
            options = options.replace(offset_free=offset_free_for(model))
        ctrl = controller_for(model, plant, ref, options=options, **tuning)
        t0 = time.perf_counter()

        def progress(done, total):
            end = "\n" if done == total or not sys.stderr.isatty() else "\r"
            if done == total or sys.stderr.isatty() or done % 500 == 0:
                settle_steps = int(round(settle / plant.dt))
                sys.stderr.write(f"step {done}/{total} ({settle_steps} settle + {total - settle_steps} tracking, "
                                 f"{time.perf_counter() - t0:.0f} s){end}")

        res = run_tracking(plant, ctrl, ref, seconds, settle_seconds=settle, progress=progress)
    gflops = dgemm_gflops()
    budget = gflop_budget_ms(gflops)
    kind = getattr(model, "kind", "gnn")
    where = "TrunkSim" if getattr(args, "plant", None) is None else f"plant {Path(args.plant).name}, M={plant.n_node}"
    title = f"{args.shape}, {radius_mm:.3g} mm, {args.period:g} s per lap; model {model_path.name} ({kind}); {where}"
    s, p = res.summary(), res.periods(budget)
    extra = {"reference_mm": float(radius_mm), "nodes": int(plant.n_node), "step": preset,
             "offset_free": bool(offset_free)}
    for name in ("json", "csv", "plot"):  # the summary first
        path = getattr(args, name, None)
        if path is not None:
            (res.plot(path, title=title) if name == "plot" else res.to_json(path, budget, extra) if name == "json"
             else res.to_csv(path))
    T, S = res.u.shape[0], res.settle_steps
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"tracked {T * plant.dt:g} s ({T} steps) after a {S * plant.dt:g} s settle phase ({S} steps, the trunk "
          f"moving to the path's start): the errors cover the tracking only, the step times all {S + T} steps",
          file=sys.stderr)
    print(f"{args.shape} of {radius_mm:.3g} mm on M={plant.n_node} nodes: mean error {s['mean_error_mm']:.4g} mm "
          f"({100 * s['mean_error_mm'] / radius_mm:.2f} % of the reference's size), max {s['max_error_mm']:.4g} mm, "
          f"{s['qp_failures']} QP failures; step {preset}" + (" (auto)" if step == "auto" else "")
          + (", offset-free" if offset_free else ""), file=sys.stderr)
    print(f"{res.controller} step: median {s['step_time_median_ms']:.1f} ms, p95 {s['step_time_p95_ms']:.1f} ms; "
          f"this machine: single-thread dgemm {gflops:.1f} GFLOP/s, load average {load:.1f} (a busy or "
          "slower machine gives longer steps)", file=sys.stderr)
    print(f"period (thread CPU, {p['periods']} tracking steps): median {p['period_median_ms']:.2f} ms, p95 "
          f"{p['period_p95_ms']:.2f}, p99 {p['period_p99_ms']:.2f}, max {p['period_max_ms']:.2f}; feedback median "
          f"{p['feedback_median_ms']:.2f} ms; {p['over_budget']} over the budget of {budget:.2f} ms (1 GFLOP of "
          "single-thread dgemm)", file=sys.stderr)
    return s | p | extra
