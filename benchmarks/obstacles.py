"""Full-body obstacle avoidance on the simulated trunk: the same circle with and without the sphere constraints.

Run ``python -m benchmarks.obstacles`` (``--quick``: half a circle, ``--model PATH``, ``--json PATH``).

Case: circle of radius 40 mm, period 10 s (two periods, 2 s settle) with a sphere of radius 12 mm centred on
the end effector's path a quarter period in (visual only in MuJoCo, ``obstacle_contact=False``, so the figure
is the controller's, not contact forces). With avoidance every node and stage gets the linearized sphere
constraint of :mod:`gnnmpc_lite.obstacles` (margin 3 mm), through ``SQPRTIController(constraint_fn=...)``.

Columns: minimum clearance ``||p - o|| - r`` over the run for every node (mm, true plant positions; negative:
inside the sphere), end-effector tracking error (mean, max, mm; the reference goes through the sphere, so the
error with avoidance includes the detour), SQP-RTI step wall time (median, p95 ms), the time to build the
obstacle constraints plus condensing (median ms), QP failures and OSQP set-ups.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from gnnmpc_lite.io import load_model, write_atomic
from gnnmpc_lite.obstacles import Obstacle, obstacle_distances, obstacle_rows
from gnnmpc_lite.qp import QPSettings, QPSolver
from gnnmpc_lite.tracking import make_reference, run_tracking, trunk_controller


class _CountingSolver(QPSolver):
    """``QPSolver`` that counts how often OSQP was set up (a fixed row count should give one set-up)."""

    setups = 0

    def solve(self, qp, **kw):
        res = super().solve(qp, **kw)
        self.setups += int(res.setup)
        return res


def run(model, avoid: bool, seconds: float, radius_mm=40.0, period=10.0, obstacle_mm=12.0, margin_mm=3.0):
    """One closed-loop run; returns a summary dict."""
    from gnnmpc_lite.sim.trunk import TrunkSim

    plant = TrunkSim(obstacles=1, obstacle_contact=False)
    ref = make_reference("circle", radius_mm, period, seconds, plant.rest_state(), plant.dt)
    ob = Obstacle(ref.x[int(round(period / 4 / plant.dt)), -1, :3], 1e-3 * obstacle_mm)
    plant.set_obstacle(0, ob.center, ob.radius)
    solver = _CountingSolver(QPSettings(check_termination=10))
    fn = (lambda x_hat, step: obstacle_rows(x_hat, [ob], margin=1e-3 * margin_mm)) if avoid else None
    ctrl = trunk_controller(model, plant, ref, solver=solver, constraint_fn=fn)
    res = run_tracking(plant, ctrl, ref, seconds)
    s = res.summary()
    s["min_clearance_mm"] = (1e3 * obstacle_distances(res.x[:, :, :3], ob)[..., 0].min(axis=0)).tolist()
    s["condense_median_ms"] = float(np.median(1e3 * res.timings["condense"]))
    s["osqp_setups"] = solver.setups
    return s


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="half a circle instead of two periods")
    ap.add_argument("--model", default=str(ROOT / "data" / "trunk_gnn.npz"))
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    model = load_model(args.model)
    seconds = 5.0 if args.quick else 20.0
    out = {}
    print(f"{'case':<18} {'min clearance per node [mm]':<34} {'mean/max err mm':>16} {'step med/p95 ms':>16} "
          f"{'cond ms':>8} {'fail':>5} {'setups':>6}")
    for name, avoid in (("no avoidance", False), ("avoidance", True)):
        t0 = time.perf_counter()
        s = out[name] = run(model, avoid, seconds)
        clear = " ".join(f"{v:7.1f}" for v in s["min_clearance_mm"])
        print(f"{name:<18} {clear:<34} {s['mean_error_mm']:7.2f}/{s['max_error_mm']:<7.2f} "
              f"{s['step_time_median_ms']:7.2f}/{s['step_time_p95_ms']:<7.2f} {s['condense_median_ms']:8.2f} "
              f"{s['qp_failures']:5d} {s['osqp_setups']:6d}   ({time.perf_counter() - t0:.0f} s)")
    if args.json:
        write_atomic(args.json, json.dumps(out, indent=2) + "\n")
    return out


if __name__ == "__main__":
    main()
