"""Closed-loop GNN-MPC through the hardware chain (issue 6): TrunkRobot -> Protocol 2.0 bytes -> fake XM540s ->
MuJoCo trunk, against the same controller on ``TrunkSim`` directly.

The oracle is the direct simulation run: same model, same tuning, same reference, same plant physics; the HIL run
adds everything the hardware adds (tick-quantised goals, a 20 ms servo lag, a 1 Mbps wire with 1 ms latency, the
robot's 5 deg/step rate limit, velocities from filtered mocap finite differences). Everything runs in virtual time,
so the result does not depend on the machine's load.
"""

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="MuJoCo is needed for the trunk simulator")

from gnnmpc_lite.hardware.control_table import DEG_PER_TICK  # noqa: E402
from gnnmpc_lite.hardware.hil import SimInputPlant, hil_trunk  # noqa: E402
from gnnmpc_lite.control.references import circle  # noqa: E402
from gnnmpc_lite.control.options import EXACT  # noqa: E402
from gnnmpc_lite.control.tracking import PLAIN_TUNING, run_tracking, trunk_controller  # noqa: E402

SHIPPED = Path(__file__).resolve().parents[2] / "data" / "trunk_gnn.npz"
needs_model = pytest.mark.skipif(not SHIPPED.is_file(), reason=f"shipped model {SHIPPED} is missing")

SECONDS, SETTLE = 4.0, 1.5  # the circle's start-up transient is over after ~1 s of tracking
# the realistic chain: servo lag, wire time and USB latency; TrunkRobot's default rate limit and velocity filter
HIL_SETTINGS = dict(tau=0.02, baudrate=1_000_000, latency=0.001, settle_time=0.1)


def _spy_goals(port):
    """Record every Goal Position(116) a servo accepts: ``{id: [ticks, ...]}``."""
    goals = {}
    for i, servo in port.servos.items():
        goals[i] = []

        def write(address, data, now, _orig=servo.write, _log=goals[i]):
            err = _orig(address, data, now)
            if err == 0 and address <= 116 < address + len(data):
                off = 116 - address
                _log.append(int.from_bytes(bytes(data[off:off + 4]), "little", signed=True))
            return err

        servo.write = write
    return goals


#: The controller of the fidelity comparison: Algorithm 1 as written with the plain weights, whose error (about
#: 0.5 mm, a vertical offset) is far above what the hardware chain adds.
PLAIN = dict(options=EXACT, **PLAIN_TUNING)


def closed_loop_runs(hil_settings=HIL_SETTINGS, controller=PLAIN):
    """Direct and HIL runs of the same controller (``trunk_controller`` keywords; ``{}``: the default controller) on
    the 40 mm, 10 s circle (``SECONDS`` after ``SETTLE``)."""
    from gnnmpc_lite.io import load_model
    from gnnmpc_lite.sim.trunk import TrunkSim

    model = load_model(SHIPPED)
    sim = TrunkSim()
    ref = circle(0.04, 10.0, rest_pose=sim.rest_state(), seconds=SECONDS, dt=sim.dt)
    direct = run_tracking(sim, trunk_controller(model, sim, ref, **controller), ref, SECONDS, settle_seconds=SETTLE,
                          plan_every=0)

    robot, bridge = hil_trunk(TrunkSim(), **hil_settings)
    goals = _spy_goals(robot.bus.port)
    plant = SimInputPlant(robot, bridge)
    with plant:
        hil = run_tracking(plant, trunk_controller(model, plant, ref, **controller), ref, SECONDS,
                           settle_seconds=SETTLE, plan_every=0)
    return dict(direct=direct, hil=hil, robot=robot, bridge=bridge, goals=goals, ref=ref)


@pytest.fixture(scope="module")
def runs():
    if not SHIPPED.is_file():
        pytest.skip(f"shipped model {SHIPPED} is missing")
    return closed_loop_runs()


@needs_model
def test_hil_tracks_the_circle_within_1p5x_of_the_direct_simulation(runs):
    d, h = runs["direct"].summary(), runs["hil"].summary()
    assert d["qp_failures"] == 0 and h["qp_failures"] == 0, (d, h)
    # the comparison means something only if the direct run itself tracks the 40 mm circle
    assert d["mean_error_mm"] < 3.0, d
    # the acceptance criterion, no absolute slack (measured ratio 1.2 at these settings)
    assert h["mean_error_mm"] <= 1.5 * d["mean_error_mm"], (d, h)
    assert h["max_error_mm"] < 10.0, h


@needs_model
def test_the_default_controller_through_the_servos_beats_the_plain_one(runs):
    """The default controller (offset-free, TRUNK_TUNING) is not fragile on the hardware chain's servo lag: through
    the same servos it stays stable and tracks at most half the plain controller's error (measured 0.11 against
    0.60 mm); a setting with a lighter rate weight or a twice faster estimate oscillates here
    (benchmarks/default_tuning.py)."""
    default = closed_loop_runs(controller={})["hil"].summary()
    plain = runs["hil"].summary()
    assert default["qp_failures"] == 0 and default["max_error_mm"] < 3.0, default
    assert default["mean_error_mm"] <= 0.5 * plain["mean_error_mm"], (default, plain)


@needs_model
def test_hil_run_wrote_only_finite_bounded_goals_and_left_torque_off(runs):
    robot, bridge, goals = runs["robot"], runs["bridge"], runs["goals"]
    steps = int(round((SECONDS + SETTLE) / robot.dt))
    assert robot.stats["steps"] == steps and robot.stats["overruns"] == 0, robot.stats
    rest = np.rint(robot.rest_angles / DEG_PER_TICK).astype(int)
    lo = rest + np.floor(robot.u_min / DEG_PER_TICK).astype(int)
    hi = rest + np.ceil(robot.u_max / DEG_PER_TICK).astype(int)
    for j, i in enumerate(robot.ids):
        g = np.array(goals[i])
        assert g.size >= steps  # every control step wrote this motor's goal (a NaN would not survive np.rint)
        assert np.all((lo[j] <= g) & (g <= hi[j])), (i, g.min(), g.max(), lo[j], hi[j])
    u_sim = np.array([u for _, u, _ in bridge.history])
    assert u_sim.shape[0] >= steps and np.all(np.isfinite(u_sim))
    assert np.all(np.abs(u_sim) <= bridge.sim.u_max + 1e-9)
    assert np.all(np.isfinite(runs["hil"].u)) and np.all(np.isfinite(runs["hil"].x))
    for i in robot.ids:
        assert robot.bus.port.servos[i].peek("torque_enable") == 0


class OpenLoop:
    """The controller face ``run_tracking`` uses, replaying a fixed input sequence (no model, no QP)."""

    def __init__(self, us):
        self.us, self.k = np.asarray(us, dtype=float), 0
        self.ocp = type("OCPFace", (), {"nu": self.us.shape[1]})()
        self.timings, self.statuses, self.failures = [], [], 0

    def reset(self):
        self.k = 0

    def set_reference(self, ref):
        pass

    def step(self, x):
        self.k += 1
        return self.us[(self.k - 1) % len(self.us)]

    def plan_states(self):
        return None


def test_run_tracking_scores_the_true_state_not_the_noisy_mocap():
    """Through ``run_tracking`` on the HIL plant with 1 mm mocap noise: every recorded state must be the
    simulator's noise-free state at that measurement (recorded here, at the mocap read), never the measurement."""
    from gnnmpc_lite.control.references import rest
    from gnnmpc_lite.sim.trunk import TrunkSim

    robot, bridge = hil_trunk(TrunkSim(), mocap_noise=1e-3, settle_time=0.0, seed=2)
    truth, measured = [], []
    read = robot.mocap.read

    def spy_read():  # the oracle: what the simulator holds at the instant of each measurement
        truth.append(np.array(bridge.sim.true_state()))
        p, t = read()
        measured.append(np.array(p))
        return p, t

    robot.mocap.read = spy_read
    plant = SimInputPlant(robot, bridge)
    S, T = 3, 12
    ref = rest(bridge.sim.rest_state(), seconds=(T + 1) * plant.dt, dt=plant.dt)
    us = np.zeros((5, 6))
    us[:, 4] = np.linspace(1.0, 5.0, 5)  # the trunk moves, so stale or shifted states would differ too
    with plant:
        result = run_tracking(plant, OpenLoop(us), ref, T * plant.dt, settle_seconds=S * plant.dt, plan_every=0)
    assert len(truth) == 1 + S + T  # reset + one read per step
    truth, measured = np.array(truth[S:]), np.array(measured[S:])  # result.x[j] is taken after S + j reads
    np.testing.assert_array_equal(result.x, truth)
    jitter = np.abs(result.x[:, :, :3] - measured)
    assert 1e-5 < jitter.max() < 6e-3  # 1 mm mocap noise: present in the measurement, absent from the score
    assert np.abs(np.diff(truth[:, -1, :3], axis=0)).max() > 1e-5  # and the state did change over the run
