"""The trunk controller's default settings, chosen on tuning references that are not the reported cases.

Run ``python -m benchmarks.default_tuning`` (or ``gnnmpc-lite bench default_tuning``). Every setting is run on
the tuning set, and the default is the setting with the lowest score, the mean of its runs' mean errors, among
those that pass the robustness screen (no run's max error above 3 mm after the settle phase, no QP failure).

Tuning set (none of them is a case of ``benchmarks/tracking.py`` or the CLI's defaults, which report the 40 mm
circle and figure-eight at 10 s per lap):

* a 28 mm circle at 7 s per lap and a 32 mm figure-eight at 13 s per lap, on the reachable surface;
* the same circle with 0.5 mm / 10 mm/s measurement noise (seed 7), with one step of actuation delay, and driven
  through the simulated Dynamixel servos and their bus (``hardware.hil.hil_trunk``: first-order servo lag
  ``tau = 20 ms``, encoder ticks, 1 ms bus latency), the actuator a hardware user's controller meets, and through
  servos twice as slow (``tau = 40 ms``): the margin a setting must keep against an actuator slower than assumed.

The grid: the input-level weight ``r`` (per squared 8 mm of input, :data:`TRUNK_TUNING`), the rate weight, the
velocity and terminal weights, and the offset-free gain ``L`` (``None``: offset-free off), for each ``--model``. ``--seconds`` sets the tracking time
per run (default one lap of each path), after a 2 s settle. Errors only: no timing, so the run may share the
machine.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from gnnmpc_lite.cli.app import HelpFormatter
from gnnmpc_lite.cli.outputs import SUMMARY_JSON, check_output_path
from gnnmpc_lite.control.offset_free import OffsetFree
from gnnmpc_lite.control.options import EXACT
from gnnmpc_lite.control.tracking import make_reference, run_tracking, trunk_controller
from gnnmpc_lite.io import load_model, write_atomic

#: name, shape, radius (mm), period (s), TrunkSim keyword arguments
TUNING_SET = [
    ("circle 28 mm / 7 s", "circle", 28.0, 7.0, {}),
    ("figure8 32 mm / 13 s", "figure8", 32.0, 13.0, {}),
    ("circle 28 mm / 7 s + noise", "circle", 28.0, 7.0, {"noise_std": (0.5e-3, 10e-3), "seed": 7}),
    ("circle 28 mm / 7 s + delay", "circle", 28.0, 7.0, {"delay_steps": 1}),
    ("circle 28 mm / 7 s, servos", "circle", 28.0, 7.0, {"servos": 0.02}),
    ("circle 28 mm / 7 s, slow servos", "circle", 28.0, 7.0, {"servos": 0.04}),
]
#: The servo bridge of the servo runs (``hardware.hil.hil_trunk``; each run gives its own lag ``tau``, s).
SERVOS = dict(baudrate=1_000_000, latency=0.001, settle_time=0.1)
#: The robustness screen: largest error after the settle phase a setting may show on any tuning run (mm).
SPIKE_MM = 3.0


def run(model, shape, radius_mm, period, plant_kw, seconds, gain, **tuning) -> dict:
    """One closed-loop run of the tuning set; returns mean / max / horizontal / vertical errors (mm)."""
    from contextlib import nullcontext

    from gnnmpc_lite.hardware.hil import SimInputPlant, hil_trunk
    from gnnmpc_lite.sim.trunk import TrunkSim

    plant_kw = dict(plant_kw)
    servos = plant_kw.pop("servos", None)
    plant = TrunkSim(**plant_kw)
    ref = make_reference(shape, radius_mm, period, seconds, plant.rest_state(), plant.dt)
    if servos is not None:
        plant = SimInputPlant(*hil_trunk(plant, tau=servos, **SERVOS))
    options = EXACT if gain is None else EXACT.replace(offset_free=OffsetFree(gain=gain))
    with plant if servos is not None else nullcontext():  # the servos' torque goes off however the run ends
        ctrl = trunk_controller(model, plant, ref, options=options, **tuning)
        res = run_tracking(plant, ctrl, ref, seconds, seed=plant_kw.get("seed"))
    s = res.summary()
    d = 1e3 * (res.x[:, res.node, :3] - res.x_ref[:, res.node, :3])
    return {"mean_mm": s["mean_error_mm"], "max_mm": s["max_error_mm"],
            "xy_mm": float(np.mean(np.hypot(d[:, 0], d[:, 1]))), "z_mm": float(np.mean(np.abs(d[:, 2]))),
            "qp_failures": int(s["qp_failures"])}


def floats(text: str) -> list:
    """``"1e-5,3e-6"`` -> ``[1e-05, 3e-06]``; ``none`` -> ``None`` (offset-free off)."""
    return [None if v.strip().lower() == "none" else float(v) for v in text.split(",")]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    parser.add_argument("--model", type=Path, action="append", default=None,
                        help="GNN model file (.npz); repeat for several (default: data/trunk_gnn.npz)")
    parser.add_argument("--r", default="1e-3,1e-5,3e-6,0", help="input-level weights r, comma-separated")
    parser.add_argument("--rate", default="0.3", help="rate weights, comma-separated")
    parser.add_argument("--q-vel", default="0", help="velocity weights q_vel (1/(m/s)^2), comma-separated")
    parser.add_argument("--q-terminal", default="1", help="terminal weight factors, comma-separated")
    parser.add_argument("--gain", default="none,0.2",
                        help="offset-free gains L in (0, 1], comma-separated; 'none': offset-free off")
    parser.add_argument("--seconds", type=float, default=None,
                        help="tracking seconds per run (default: one lap of each path)")
    parser.add_argument("--json", type=Path, default=None, help="write every run's figures here")
    args = parser.parse_args(argv)
    models = args.model or [ROOT / "data" / "trunk_gnn.npz"]
    for m in models:
        if not m.is_file():
            raise SystemExit(f"model file not found: {m}")
    if args.json is not None:
        check_output_path(args.json, own=SUMMARY_JSON)
    grid = list(itertools.product(models, floats(args.r), floats(args.rate), floats(args.q_vel),
                                  floats(args.q_terminal), floats(args.gain)))
    print(f"{len(grid)} settings x {len(TUNING_SET)} tuning runs; score = mean of the runs' mean errors (mm)")
    out, t0 = [], time.perf_counter()
    for k, (path, r, rate, q_vel, q_terminal, gain) in enumerate(grid, 1):
        model = load_model(path)
        runs = {}
        for name, shape, radius, period, plant_kw in TUNING_SET:
            seconds = args.seconds or period
            runs[name] = run(model, shape, radius, period, plant_kw, seconds, gain, r=r, rate=rate, q_vel=q_vel,
                             q_terminal=q_terminal)
        score = float(np.mean([v["mean_mm"] for v in runs.values()]))
        worst = max(v["max_mm"] for v in runs.values())
        fails = sum(v["qp_failures"] for v in runs.values())
        robust = worst <= SPIKE_MM and fails == 0
        out.append({"model": path.name, "r": r, "rate": rate, "q_vel": q_vel, "q_terminal": q_terminal,
                    "gain": gain, "score_mm": score,
                    "worst_max_mm": worst, "qp_failures": fails, "robust": robust, "runs": runs})
        cols = "  ".join(f"{v['mean_mm']:.3f}" for v in runs.values())
        print(f"[{k}/{len(grid)} {time.perf_counter() - t0:.0f} s] {path.name} r={r:g} rate={rate:g} q_vel={q_vel:g} "
              f"q_terminal={q_terminal:g} L={gain}: "
              f"score {score:.4f}, worst max {worst:.2f}, fails {fails}{'' if robust else ' (NOT robust)'} | {cols}",
              flush=True)
    best = min((o for o in out if o["robust"]), key=lambda o: o["score_mm"], default=None)
    print("best robust setting:", None if best is None else
          {k: best[k] for k in ("model", "r", "rate", "q_vel", "q_terminal", "gain", "score_mm", "worst_max_mm")})
    if args.json is not None:
        write_atomic(args.json, json.dumps({"tuning_set": [t[0] for t in TUNING_SET], "spike_mm": SPIKE_MM,
                                            "settings": out, "best": best}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
