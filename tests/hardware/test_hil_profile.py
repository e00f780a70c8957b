"""The hardware-like profile, one effect at a time: each against its defining law (the play operator's band, the
dead zone, the servo's speed limit, Coulomb friction's stick, the payload's sag, the latency's shift, the mocap's
rate, drops and swaps, and the gate that keeps every swapped marker from the controller)."""

import math

import numpy as np
import pytest

from gnnmpc_lite.hardware.fake_servo import FakeXM540
from gnnmpc_lite.hardware.mocap import OutlierGate, ProfileMocap
from gnnmpc_lite.hardware.profile import IDEAL, HILProfile, hil_profile
from gnnmpc_lite.hardware.transmission import Backlash, dead_zone, slack_split


def test_backlash_spool_stays_in_the_dead_band_and_lags_a_reversal_by_the_gap():
    b = Backlash(2.0, 1)
    theta = np.concatenate([np.linspace(0, 10, 51), np.linspace(10, -10, 101), np.linspace(-10, 5, 76)])
    spool = np.array([b(np.array([t]))[0] for t in theta])
    assert np.all(np.abs(theta - spool) <= 1.0 + 1e-12)  # |shaft - spool| <= b/2 always
    i = 51  # the first reversal at theta = 10: the spool holds until the shaft has crossed the whole gap
    held = (theta[i:] > 10 - 2.0 + 1e-9) & (np.arange(theta.size - i) < 50)
    assert np.all(spool[i:][held] == spool[i - 1])
    assert spool[i - 1] == pytest.approx(9.0)  # pushed at the lower side of the gap while the shaft rose
    assert np.ptp(np.array([Backlash(0.0, 1)(np.array([t]))[0] for t in theta]) - theta) == 0.0  # rigid
    with pytest.raises(ValueError, match="width"):
        Backlash(-1.0, 2)


def test_tendon_slack_is_a_dead_zone_after_the_pretension():
    a = np.linspace(-3, 3, 13)
    np.testing.assert_allclose(dead_zone(a, 0.5), np.where(np.abs(a) <= 0.5, 0.0, a - np.sign(a) * 0.5))
    assert slack_split(2.5, 2.0) == (0.0, 0.5)
    assert slack_split(1.5, 2.0) == (0.5, 0.0)
    with pytest.raises(ValueError, match="slack"):
        slack_split(-1.0, 2.0)


def test_servo_speed_limit_caps_the_shaft_speed():
    from gnnmpc_lite.hardware.control_table import DEG_PER_TICK, XM540_W270, encode

    s = FakeXM540(1, tau=0.0, max_speed_rpm=30.0)
    for name, value in (("torque_enable", 1), ("goal_position", 2048 + 2000)):
        f = XM540_W270[name]
        s.write(f.address, bytes(encode(f, value)), 0.0)
    v = (s.position_at(0.1) - s.position_at(0.0)) * DEG_PER_TICK / 0.1  # deg/s
    assert v == pytest.approx(30.0 * 6.0, rel=1e-9)  # 30 rpm = 180 deg/s
    with pytest.raises(ValueError, match="max_speed_rpm"):
        FakeXM540(1, max_speed_rpm=0.0)


class FakeBridge:
    """A bridge stand-in: a sim with n_node, a time and a state."""

    class Sim:
        n_node = 3

    def __init__(self):
        self.sim, self.time = self.Sim(), 0.0
        self.x = np.zeros((3, 6))

    def advance(self, dt=0.01):
        self.time += dt
        self.x[:, 0] = 0.01 * np.arange(3) + 0.05 * self.time  # nodes 10 mm apart, moving at 50 mm/s
        self.x[:, 2] = -0.08 * np.arange(1, 4)


def test_mocap_rate_drops_and_swaps_and_the_gate_rejects_every_swap():
    bridge = FakeBridge()
    mocap = ProfileMocap(bridge, rate=100.0, drop=0.05, swap=0.1, seed=3)
    gate = OutlierGate(mocap, gate=0.01, max_rejects=3)
    passed = []
    for _ in range(2000):
        bridge.advance()
        p, t = gate.read()
        passed.append(p)
        truth = bridge.x[:, :3]
        # the controller only ever sees a frame whose markers are in order: never a swapped one
        assert np.all(np.diff(p[:, 2]) < 0)
        assert np.max(np.abs(p - truth)) < 0.01 + 1e-9
    st = mocap.stats
    assert st["frames"] == 2000
    assert 50 < st["dropped"] < 150 and 100 < st["swapped"] < 300
    assert gate.rejected + gate.relabelled == st["swapped"]  # each swapped frame rejected (or relabelled), no other
    # at 50 Hz a reader at 100 Hz sees each frame twice: frames j = 0..50 at t = j / 50 over 0.01..1.00 s
    bridge2 = FakeBridge()
    m2 = ProfileMocap(bridge2, rate=50.0)
    stamps = []
    for _ in range(100):
        bridge2.advance()
        stamps.append(m2.read()[1])
    np.testing.assert_allclose(sorted(set(stamps)), np.arange(51) / 50.0, atol=1e-12)


def test_without_the_gate_swaps_reach_the_reader():
    bridge = FakeBridge()
    mocap = ProfileMocap(bridge, swap=0.2, seed=1)
    seen = 0
    for _ in range(200):
        bridge.advance()
        p, _ = mocap.read()
        seen += int(np.any(np.diff(p[:, 2]) > 0))
    assert seen == mocap.stats["swapped"] > 0


def test_profile_defaults_are_physical_and_validated():
    p = HILProfile()
    assert (p.servo_tau, p.servo_max_rpm, p.latency_steps, p.mocap_rate) == (0.02, 30.0, 1, 100.0)
    assert p.backlash_deg > 0 and p.tendon_slack_mm > 2.0 and p.sheath_friction_n > 0 and p.payload_extra_kg > 0
    assert 0 < p.mocap_swap < p.mocap_drop < 0.05
    with pytest.raises(ValueError, match="backlash_deg"):
        HILProfile(backlash_deg=-1.0)
    with pytest.raises(ValueError, match="tip_force"):
        HILProfile(tip_force=(1.0, 2.0))
    with pytest.raises(TypeError, match="HILProfile"):
        hil_profile(profile={"servo_tau": 0.0})


def _hold(profile, u, steps, seed=0):
    plant, robot, bridge, gate = hil_profile(profile, seed=seed, settle_time=0.2)
    with plant:
        plant.reset(seed=seed)
        for _ in range(steps):
            plant.step(u)
        return plant, bridge, gate


def test_profile_chain_effects_in_the_simulator():
    """Friction, payload and latency, each switched on alone on the ideal chain, against the law that defines it."""
    u = np.array([0.0, 0.0, 0.0, 0.0, 0.3, 0.0])  # a small pull: below the breakaway of 5 N sheath friction
    free, _, _ = _hold(IDEAL, u, 40)
    stuck, bridge, _ = _hold(IDEAL.replace(sheath_friction_n=5.0), u, 40)
    move = lambda pl: np.linalg.norm(pl.true_state()[-1, :3] - pl.rest_state()[-1, :3])  # noqa: E731
    assert bridge.sim.model.tendon_frictionloss.min() == 5.0
    assert move(stuck) < 0.7 * move(free)  # Coulomb friction holds part of a small pull (0.43 vs 0.78 mm)
    heavy, hb, _ = _hold(IDEAL.replace(payload_extra_kg=0.05), u, 40)
    assert hb.sim.model.body_mass[hb.sim.model.body("payload").id] == pytest.approx(0.15)
    assert move(heavy) < move(free)  # more weight at the tip: gravity straightens the bent trunk more
    # latency: a step sent at k acts one period later than on the ideal chain
    first = {}
    for name, prof in (("ideal", IDEAL), ("late", IDEAL.replace(latency_steps=1))):
        plant, robot, bridge, gate = hil_profile(prof, settle_time=0.1)
        with plant:
            plant.reset(seed=0)
            first[name] = []
            for _ in range(2):
                plant.step(np.r_[0.5, 0, 0, 0, 0, 0])
                first[name].append(bridge.sim.u_applied[0])
    # (0.39 mm, not 0.5, at the first midpoint: the robot's 5 deg/step profile velocity ramps the shaft)
    assert first["ideal"][0] > 0.3 and first["late"][0] == 0.0 and first["late"][1] > 0.3


def test_profile_closed_loop_sees_no_swapped_marker():
    plant, bridge, gate = _hold(HILProfile(mocap_swap=0.05), np.zeros(6), 150, seed=2)
    assert plant.mocap.stats["swapped"] > 0
    assert gate.rejected + gate.relabelled == plant.mocap.stats["swapped"]
    truth = plant.true_state()[:, :3]
    meas = gate.read()[0]
    assert np.max(np.linalg.norm(meas - truth, axis=1)) < 0.005


class ScriptedFrames:
    """A mocap source that reports the given frames in turn, frame ``j`` at ``t = j / 100``."""

    def __init__(self, frames):
        self.frames, self.j, self.n_node = list(frames), 0, 3

    def read(self):
        p, self.j = self.frames[self.j], self.j + 1
        return np.array(p, dtype=float), self.j / 100.0


def _hanging(t):
    return np.column_stack([0.01 * np.arange(3) + 0.05 * t, np.zeros(3), -0.08 * np.arange(1, 4)])


def test_the_gate_never_accepts_a_non_finite_frame_first_or_after_a_lost_track():
    # issue 32 row 7: a non-finite frame without a track was accepted; the next good frames were then rejected
    lost = _hanging(0.01)
    lost[1] = np.nan
    good = [_hanging(j / 100.0) for j in range(20)]
    jump = [g + [0.1, 0, 0] for g in good]  # a real 100 mm jump: rejected max_rejects times, then a new track
    frames = [lost] + good[2:6] + jump[6:9] + [lost] + jump[10:14]
    gate = OutlierGate(ScriptedFrames(frames), gate=0.01, max_rejects=3)
    gate.keep_history = True
    p, _ = gate.read()
    assert not np.all(np.isfinite(p))  # passed on as lost (the robot refuses it), never taken as the track
    for j in range(2, 6):  # the next good frames start the track and pass unchanged
        np.testing.assert_array_equal(gate.read()[0], good[j])
    for j in range(6, 9):  # the jump: rejected, the last good frame reported
        np.testing.assert_array_equal(gate.read()[0], good[5])
    p, _ = gate.read()  # the track is lost now: the non-finite frame must not start the new one
    assert not np.all(np.isfinite(p))
    for j in range(10, 14):
        np.testing.assert_array_equal(gate.read()[0], jump[j])
    assert all(np.all(np.isfinite(q)) for _, q in gate.accepted_frames)


@pytest.mark.parametrize("bad", [math.inf, 1.5, -1, "2"])
def test_an_impossible_latency_is_refused_naming_the_field(bad):
    # issue 32 row 9: latency_steps=inf raised OverflowError from int(inf)
    with pytest.raises(ValueError, match=r"HILProfile\.latency_steps must be an integer >= 0 .*got"):
        HILProfile(latency_steps=bad)


def test_numpy_integers_are_accepted_as_the_numbers_they_are():
    # issue 32 row 10: np.int64(2) for latency_steps was refused as "must be a number >= 0"
    p = HILProfile(latency_steps=np.int64(2), servo_max_rpm=np.int32(20), backlash_deg=np.float32(0.5))
    assert p.latency_steps == 2 and type(p.latency_steps) is int
    assert p.servo_max_rpm == 20.0 and p.backlash_deg == 0.5
    assert p == HILProfile(latency_steps=2, servo_max_rpm=20.0, backlash_deg=0.5)


def _line(x_mm, z_mm=(-80.0, -160.0, -240.0)):
    """Three nodes hanging at heights ``z_mm``, all displaced by ``x_mm`` sideways (positions in m)."""
    return np.column_stack([np.full(3, 1e-3 * x_mm), np.zeros(3), 1e-3 * np.asarray(z_mm)])


def test_the_gate_rejects_a_frame_just_beyond_its_distance_and_accepts_one_inside():
    # gate 10 mm around a still trunk: 9 mm off is accepted, 15 mm off is rejected (the last frame reported)
    frames = [_line(0.0), _line(0.0), _line(9.0), _line(9.0), _line(24.0)]
    gate = OutlierGate(ScriptedFrames(frames), gate=0.01, max_rejects=3)
    for j in range(4):
        np.testing.assert_array_equal(gate.read()[0], frames[j])
    p, t = gate.read()
    np.testing.assert_array_equal(p, frames[3])
    assert t == pytest.approx(0.04) and gate.rejected == 1


def test_the_shape_prior_refuses_two_nodes_at_the_same_height():
    # nodes 5 mm apart in height; a frame that lifts node 1 to node 0's height moves it 5 mm (inside the 10 mm gate)
    # and must be rejected by the shape prior alone (strictly decreasing heights)
    z = (-80.0, -85.0, -90.0)
    level = _line(0.0, (-80.0, -80.0, -90.0))
    frames = [_line(0.0, z), _line(0.0, z), level]
    gate = OutlierGate(ScriptedFrames(frames), gate=0.01, max_rejects=3)
    gate.read(), gate.read()
    np.testing.assert_array_equal(gate.read()[0], frames[1])
    assert gate.rejected == 1


def test_the_gate_predicts_with_the_velocity_of_the_last_two_frames():
    # sideways at 5 mm per frame, then 10 mm per frame: each frame lies within 5 mm of the constant-velocity
    # prediction (gate 6 mm) but 10 mm from the last frame, so only a prediction with velocity accepts them
    xs = [0.0, 5.0, 15.0, 25.0, 35.0]
    frames = [_line(x) for x in xs]
    gate = OutlierGate(ScriptedFrames(frames), gate=0.006, max_rejects=3)
    for f in frames:
        np.testing.assert_array_equal(gate.read()[0], f)
    assert gate.rejected == 0


def test_rejections_that_are_not_in_a_row_never_drop_the_track():
    # outliers (a plausible 50 mm jump) between good frames, then two in a row (fewer than max_rejects = 3): each
    # is rejected, however many came before with good frames between them
    good, out = _line(0.0), _line(50.0)
    frames = [good, good] + [out, good] * 5 + [out, out]
    gate = OutlierGate(ScriptedFrames(frames), gate=0.01, max_rejects=3)
    for f in frames:
        np.testing.assert_array_equal(gate.read()[0], good)
    assert gate.rejected == 7


@pytest.mark.parametrize("max_rejects", [1, 3])
def test_a_real_jump_is_followed_after_exactly_max_rejects_rejections(max_rejects):
    good, jump = _line(0.0), _line(50.0)
    frames = [good, good] + [jump] * (max_rejects + 2)
    gate = OutlierGate(ScriptedFrames(frames), gate=0.01, max_rejects=max_rejects)
    gate.read(), gate.read()
    for _ in range(max_rejects):
        np.testing.assert_array_equal(gate.read()[0], good)
    np.testing.assert_array_equal(gate.read()[0], jump)  # the track is dropped: the jump starts a new one
    assert gate.rejected == max_rejects


def test_the_gate_is_reset_with_the_plant():
    plant, robot, bridge, gate = hil_profile(seed=0, settle_time=0.1)
    gate.read()
    assert gate.predict(bridge.time) is not None  # a track
    robot.on_reset(0)  # what the robot calls on reset(): the simulator, the spools and the gate start afresh
    assert gate.predict(bridge.time) is None
