"""Closed-loop GNN-MPC through the hardware chain vs the same controller on the simulator directly.

Run ``python -m benchmarks.hil`` (``--quick``: 4 s of tracking instead of two periods; ``--model PATH``;
``--json PATH`` writes every summary; ``--plot PATH`` draws reference vs direct vs HIL end-effector paths).

The chain is ``TrunkRobot -> DynamixelBus -> Protocol 2.0 bytes -> FakeSerialPort -> 6 FakeXM540 ->
TrunkSimBridge -> TrunkSim``, the measurement comes back through ``SimMocap`` and the robot's filtered finite
differences (:func:`gnnmpc_lite.hardware.hil_trunk`, seen in millimetres through ``SimInputPlant``). Circle of
radius 40 mm, period 10 s, 2 s settle then two periods (20 s), N = 20 at 100 Hz
with ``EXACT`` and :data:`gnnmpc_lite.control.tracking.PLAIN_TUNING` (no offset-free estimate: the comparison is of
the chain, not of the controller); every run uses the same model, tuning and reference.

Cases:

* ``direct``: ``TrunkSim()`` (true MuJoCo velocities, real-valued inputs);
* ``HIL ideal``: ideal servos, no rate limit, raw finite-difference velocities (``tau=0, rate_limit=inf,
  velocity_tau=0``) -- differs from ``direct`` only by tick-quantised goals and estimated velocities;
* ``HIL robot defaults``: ``hil_trunk()`` as it comes: 5 deg/step rate limit, 10 ms velocity low-pass;
* ``HIL realistic``: plus a 20 ms servo lag, a 1 Mbps wire and a 1 ms USB latency;
* stress, beyond the target: ``HIL realistic`` plus 0.2 mm mocap jitter (differentiated into the velocity
  estimate), or plus 0.1 % of packets hit by each of seven bus faults (each retry costs a 20 ms timeout, so the
  robot overruns its period and the step is late).

Columns: end-effector error (mean, max, mm; the true simulator state, not the jittered mocap), ratio of the mean
to the direct run's, the SQP-RTI step's wall time (median, p95, ms), the whole loop's wall time per control step
(controller + bus + simulator, ms), the robot's overruns, bus retries and QP failures. Errors are deterministic
(virtual time); wall times depend on the machine's load (set ``OPENBLAS_NUM_THREADS=1`` on a shared machine).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from gnnmpc_lite.cli.app import HelpFormatter
from gnnmpc_lite.io import atomic_open, load_model, write_atomic
from gnnmpc_lite.control.options import EXACT
from gnnmpc_lite.control.tracking import PLAIN_TUNING, make_reference, run_tracking, trunk_controller

#: The controller of every run: Algorithm 1 as written with the plain weights.
PLAIN = dict(options=EXACT, **PLAIN_TUNING)

_FAULTS = ("drop_byte", "corrupt_byte", "bad_crc", "garbage", "drop_tx", "corrupt_tx", "no_reply")
REALISTIC = dict(tau=0.02, baudrate=1_000_000, latency=0.001)
ACCEPTANCE = "HIL realistic"  # the case tests/test_hil_tracking.py checks (4 s) against the 1.5x target
CASES = [  # name, hil_trunk keyword arguments (None: the simulator directly)
    ("direct", None),
    ("HIL ideal", dict(tau=0.0, rate_limit=np.inf, velocity_tau=0.0)),
    ("HIL robot defaults", {}),
    ("HIL realistic", REALISTIC),
    ("HIL realistic + mocap jitter", dict(REALISTIC, mocap_noise=2e-4, seed=1)),
    ("HIL realistic + bus faults", dict(REALISTIC, faults="0.001", seed=1)),
]


def run_case(model, hil_kwargs, seconds, radius_mm=40.0, period=10.0):
    """One closed-loop run on ``TrunkSim`` (``hil_kwargs=None``) or through ``hil_trunk(**hil_kwargs)``.

    Returns ``(summary dict, TrackingResult)``; the summary adds ``loop_ms_per_step`` and, for HIL runs,
    ``overruns``, ``bus_retries``, ``rate_limited`` and ``resends``.
    """
    from gnnmpc_lite.hardware import Faults, SimInputPlant, hil_trunk
    from gnnmpc_lite.sim.trunk import TrunkSim

    sim = TrunkSim()
    ref = make_reference("circle", radius_mm, period, seconds, sim.rest_state(), sim.dt)
    extra = {}
    t0 = time.perf_counter()
    if hil_kwargs is None:
        res = run_tracking(sim, trunk_controller(model, sim, ref, **PLAIN), ref, seconds)
    else:
        kw = dict(hil_kwargs)
        if isinstance(kw.get("faults"), str):
            kw["faults"] = Faults(**{k: float(kw["faults"]) for k in _FAULTS})
        robot, bridge = hil_trunk(sim, **kw)
        plant = SimInputPlant(robot, bridge)
        with plant:
            res = run_tracking(plant, trunk_controller(model, plant, ref, **PLAIN), ref, seconds)
        extra = {"overruns": robot.stats["overruns"], "rate_limited": robot.stats["rate_limited"],
                 "resends": robot.stats["resends"], "bus_retries": robot.bus.stats["retries"]}
    wall = time.perf_counter() - t0
    s = res.summary()
    s["loop_ms_per_step"] = 1e3 * wall / res.timings["total"].size
    s.update(extra)
    return s, res


def plot_paths(results: dict, path) -> None:
    """Reference vs every run's end-effector path (top view) and the errors over time, saved to ``path``."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.6), gridspec_kw={"width_ratios": [1.0, 1.4]})
    first = next(iter(results.values()))
    i = first.node
    ax.plot(1e3 * first.x_ref[:, i, 0], 1e3 * first.x_ref[:, i, 1], "k--", lw=1.2, label="reference")
    for name, res in results.items():
        ax.plot(1e3 * res.x[:, i, 0], 1e3 * res.x[:, i, 1], lw=1.0, label=name)
        ax2.plot(res.t, res.errors_mm, lw=0.9, label=name)
    ax.set(xlabel="x [mm]", ylabel="y [mm]", title="end effector, top view")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7)
    ax2.set(xlabel="t [s]", ylabel="end-effector error [mm]", title="tracking error")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, dpi=120, format=Path(path).suffix[1:] or "png")
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    parser.add_argument("--model", type=Path, default=ROOT / "data" / "trunk_gnn.npz", help="GNN model file (.npz)")
    parser.add_argument("--quick", action="store_true", help="4 s of tracking (default: two periods, 20 s)")
    parser.add_argument("--only", default=None,
                        help="run only direct and the cases whose name contains this text (default: every case)")
    parser.add_argument("--json", type=Path, default=None, help="write every summary here (default: printed only)")
    parser.add_argument("--plot", type=Path, default=None,
                        help="write the comparison plot here (PNG) (default: no plot)")
    args = parser.parse_args(argv)
    if not args.model.is_file():
        raise SystemExit(f"model file not found: {args.model}")
    model = load_model(args.model)
    seconds = 4.0 if args.quick else 20.0
    head = (f"{'case':<31}{'mean mm':>9}{'max mm':>9}{'ratio':>7}{'med ms':>8}{'p95 ms':>8}{'loop ms':>9}"
            f"{'overrun':>8}{'retries':>8}{'fails':>6}")
    print(f"model {args.model.name}, circle 40 mm / 10 s, N = 20, 100 Hz, {seconds:.0f} s after a 2 s settle")
    print(head)
    print("-" * len(head))
    out, results, base = {}, {}, None
    for name, kw in CASES:
        if args.only and kw is not None and args.only not in name:
            continue
        s, res = run_case(model, kw, seconds)
        base = s["mean_error_mm"] if kw is None else base
        s["ratio_to_direct"] = s["mean_error_mm"] / base
        out[name], results[name] = s, res
        print(f"{name:<31}{s['mean_error_mm']:>9.2f}{s['max_error_mm']:>9.2f}{s['ratio_to_direct']:>7.2f}"
              f"{s['step_time_median_ms']:>8.2f}{s['step_time_p95_ms']:>8.2f}{s['loop_ms_per_step']:>9.2f}"
              f"{s.get('overruns', 0):>8d}{s.get('bus_retries', 0):>8d}{s['qp_failures']:>6d}", flush=True)
    for name in ("HIL ideal", "HIL robot defaults", ACCEPTANCE):
        if name in out:
            r = out[name]["ratio_to_direct"]
            print(f"{name} / direct mean error: {r:.2f} (target <= 1.5: {'met' if r <= 1.5 else 'MISSED'})")
    if args.json is not None:
        write_atomic(args.json, json.dumps(out, indent=2) + "\n")
    if args.plot is not None:
        plot_paths(results, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
