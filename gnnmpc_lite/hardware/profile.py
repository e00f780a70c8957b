r"""The ``hil`` profile: a hardware-like trunk with the effects the paper credits the GNN with capturing.

One named, documented set of non-idealities on the existing chain (``TrunkRobot -> fake XM540 bus -> MuJoCo ->
mocap``), each a parameter of :class:`HILProfile` with a physical default:

============================  ===========================================  ==========================================
effect                        where                                        default
============================  ===========================================  ==========================================
servo position loop lag       ``FakeXM540(tau=)``, first order             20 ms (XM540 with the default gains)
servo speed limit             ``FakeXM540(max_speed_rpm=)``                30 rpm (XM540-W270 no-load, 12 V)
spool backlash (dead band)    :class:`~.transmission.Backlash`             1.0 deg total gap per spool
tendon slack                  pretension lost, then a dead zone            2.5 mm (the 2 mm pretension + 0.5 mm)
sheath friction (Coulomb)     MuJoCo ``tendon_frictionloss``               1.0 N per tendon (forces reach 40 N)
unmodelled payload            tip payload mass                             +50 g on the 100 g payload
latency                       ``TrunkSim(delay_steps=)``                   1 control period (10 ms)
mocap rate and noise          :class:`~.mocap.ProfileMocap`                100 Hz, 0.2 mm marker noise
mocap time-stamp jitter                                                    1 ms
dropped frames                                                             1 % of frames
marker swaps (outliers)       rejected by :class:`~.mocap.OutlierGate`     0.5 % of frames, 10 mm gate
============================  ===========================================  ==========================================

The simulator under the profile is built from ``TrunkParams`` changed by the profile (pretension, payload,
friction), so it differs from the plain ``TrunkSim()`` any shipped model was trained on. :func:`hil_profile`
wires it: ``plant`` (a :class:`~.hil.SimInputPlant`, inputs in mm, true state for scoring), the robot, the bridge
and the gate; ``gnnmpc-lite collect --plant hil`` and ``benchmarks/hardware_table.py`` use it.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

import numpy as np

from .bus import DynamixelBus
from .fake import FakeSerialPort, VirtualClock
from .fake_servo import FakeXM540
from .hil import SimInputPlant, TrunkSimBridge
from .mocap import OutlierGate, ProfileMocap
from .robot import DEFAULT_LIMITS_DEG, TrunkRobot
from .transmission import slack_split

__all__ = ["HILProfile", "IDEAL", "ProfilePlant", "hil_profile", "load_profile"]


@dataclass(frozen=True)
class HILProfile:
    """The hardware-like effects (module docstring table); every field has a physical default.

    Parameters
    ----------
    servo_tau : float
        Position-loop time constant (s).
    servo_max_rpm : float
        Motor speed limit (rpm; ``inf``: none).
    backlash_deg : float
        Total spool gap (deg of shaft angle).
    tendon_slack_mm : float
        Slack of each tendon pair (mm): first the pretension is lost, the rest is a dead zone.
    sheath_friction_n : float
        Coulomb friction on every tendon (N, MuJoCo ``tendon_frictionloss``).
    payload_extra_kg : float
        Mass added to the 0.1 kg tip payload (kg).
    latency_steps : int
        Actuation latency (control periods).
    mocap_rate : float
        Frame rate (Hz).
    mocap_noise : float
        Marker noise (m).
    mocap_jitter : float
        Time-stamp jitter (s).
    mocap_drop, mocap_swap : float
        Per-frame probabilities of a dropped frame and of a marker swap.
    outlier_gate : float
        Rejection distance of :class:`~.mocap.OutlierGate` (m; ``inf``: no gate, every swap reaches the robot).
    tip_force : tuple of 3 float
        A constant world force on the tip (N), off by default (for offset-free tests).
    """

    servo_tau: float = 0.02
    servo_max_rpm: float = 30.0
    backlash_deg: float = 1.0
    tendon_slack_mm: float = 2.5
    sheath_friction_n: float = 1.0
    payload_extra_kg: float = 0.05
    latency_steps: int = 1
    mocap_rate: float = 100.0
    mocap_noise: float = 2e-4
    mocap_jitter: float = 1e-3
    mocap_drop: float = 0.01
    mocap_swap: float = 0.005
    outlier_gate: float = 0.01
    tip_force: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "tip_force":
                v = np.asarray(v, dtype=float)
                if v.shape != (3,) or not np.all(np.isfinite(v)):
                    raise ValueError(f"HILProfile.tip_force must be 3 finite numbers (N), got {self.tip_force!r}")
                object.__setattr__(self, f.name, tuple(float(a) for a in v))
                continue
            if f.name == "latency_steps":  # a count of periods: finite and integral (int(inf) would overflow)
                if (isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) or v < 0
                        or int(v) != v):
                    raise ValueError(f"HILProfile.latency_steps must be an integer >= 0 (control periods), got {v!r}")
                object.__setattr__(self, f.name, int(v))
                continue
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or math.isnan(v) or v < 0:
                raise ValueError(f"HILProfile.{f.name} must be a number >= 0, got {v!r}")
            object.__setattr__(self, f.name, float(v))  # numpy scalars are the numbers they are
        if self.servo_max_rpm == 0 or self.mocap_rate == 0 or self.outlier_gate == 0:
            raise ValueError("HILProfile.servo_max_rpm, mocap_rate and outlier_gate must be > 0")
        if self.mocap_drop >= 1 or self.mocap_swap >= 1:
            raise ValueError("HILProfile.mocap_drop and mocap_swap must be probabilities < 1")

    def replace(self, **changes) -> "HILProfile":
        """A copy with ``changes``."""
        return dataclasses.replace(self, **changes)

    def changes(self) -> dict:
        """The fields that differ from the documented profile ``HILProfile()`` (``{}`` for it)."""
        base = HILProfile()
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if getattr(self, f.name) != getattr(base, f.name)}


def load_profile(path) -> HILProfile:
    """The profile a JSON file describes: an object of :class:`HILProfile` fields, each replacing the documented
    default (``{"sheath_friction_n": 0.5}``; ``"inf"`` or ``Infinity`` for an unlimited speed or gate).

    Raises
    ------
    ValueError
        The file is not a JSON object, names a field :class:`HILProfile` does not have, or gives a value the field
        refuses (the field's own check).
    """
    import json
    from pathlib import Path

    if not Path(path).is_file():
        raise FileNotFoundError(f"profile file not found: {path} (a JSON object of HILProfile fields)")
    try:
        d = json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc}); expected an object of HILProfile fields") from exc
    if not isinstance(d, dict):
        raise ValueError(f"{path}: expected a JSON object of HILProfile fields, got {type(d).__name__}")
    names = [f.name for f in dataclasses.fields(HILProfile)]
    unknown = sorted(set(d) - set(names))
    if unknown:
        raise ValueError(f"{path}: unknown HILProfile field(s) {unknown}; the fields are {names}")
    d = {k: float(v) if v == "inf" else v for k, v in d.items()}
    return HILProfile(**d)


#: Every effect off: the chain of ``hil_trunk`` with ideal servos, rigid spools, exact mocap at the control rate.
IDEAL = HILProfile(servo_tau=0.0, servo_max_rpm=math.inf, backlash_deg=0.0, tendon_slack_mm=0.0,
                   sheath_friction_n=0.0, payload_extra_kg=0.0, latency_steps=0, mocap_noise=0.0, mocap_jitter=0.0,
                   mocap_drop=0.0, mocap_swap=0.0, outlier_gate=math.inf)


def hil_profile(profile: HILProfile | None = None, *, seed: int = 0, params=None, nodes=None, **robot_kwargs):
    r"""Wire the hardware-like trunk: ``(plant, robot, bridge, gate)``.

    Parameters
    ----------
    profile : HILProfile, optional
        Default ``HILProfile()``.
    seed : int
        Seeds the mocap faults and the bus.
    params : TrunkParams, optional
        The trunk before the profile's changes (default ``TrunkParams()``).
    nodes : optional
        ``TrunkSim(nodes=)``.
    robot_kwargs
        To :class:`~.robot.TrunkRobot` (default ``settle_time=0.5``, ``velocity_tau=0.01``).

    Returns
    -------
    plant : SimInputPlant
        Inputs in mm, ``dt`` 0.01 s; ``true_state()`` the simulator's noise-free state. Enter it with ``with``.
    robot : TrunkRobot
    bridge : TrunkSimBridge
    gate : OutlierGate
        ``gate.rejected`` counts the rejected frames, ``mocap.stats`` the faults injected.
    """
    from ..sim.mjcf import TrunkParams
    from ..sim.trunk import TrunkSim

    prof = HILProfile() if profile is None else profile
    if not isinstance(prof, HILProfile):
        raise TypeError(f"`profile` must be a HILProfile, got {type(prof).__name__}")
    base = TrunkParams() if params is None else params
    pretension, dead = slack_split(prof.tendon_slack_mm, base.pretension_mm)
    p = dataclasses.replace(base, pretension_mm=pretension, payload_mass=base.payload_mass + prof.payload_extra_kg)
    sim = TrunkSim(nodes=nodes, params=p, delay_steps=int(prof.latency_steps))
    sim.model.tendon_frictionloss[:] = prof.sheath_friction_n
    clock = VirtualClock()
    servos = [FakeXM540(i, tau=prof.servo_tau, max_speed_rpm=prof.servo_max_rpm) for i in range(1, 7)]
    port = FakeSerialPort(servos, clock=clock, seed=seed)
    bus = DynamixelBus(port, clock=clock.now)
    limits = robot_kwargs.get("u_max", DEFAULT_LIMITS_DEG)
    force = None if not any(prof.tip_force) else prof.tip_force
    bridge = TrunkSimBridge(sim, port, limits_deg=limits, backlash_deg=prof.backlash_deg, dead_zone_mm=dead,
                            tip_force=force)
    mocap = ProfileMocap(bridge, rate=prof.mocap_rate, noise_std=prof.mocap_noise, jitter_std=prof.mocap_jitter,
                         drop=prof.mocap_drop, swap=prof.mocap_swap, seed=seed)
    gate = OutlierGate(mocap, gate=prof.outlier_gate, max_rejects=3) if math.isfinite(prof.outlier_gate) else None
    source = mocap if gate is None else gate

    def on_reset(s):
        bridge.reset(s)
        bridge.backlash.reset()
        if gate is not None:
            gate.reset()

    robot_kwargs.setdefault("dt", sim.dt)
    robot_kwargs.setdefault("settle_time", 0.5)
    robot = TrunkRobot(bus, source, clock=clock.now, sleep=clock.sleep, on_reset=on_reset, **robot_kwargs)
    plant = ProfilePlant(robot, bridge, mocap, gate, prof)
    return plant, robot, bridge, gate


class ProfilePlant(SimInputPlant):
    """The profile's robot as a plant in simulator units (:class:`~.hil.SimInputPlant`) that also offers the
    simulator's ``rest_state``, ``base_position``, ``base_orientation`` and ``graph`` (for references and models),
    and enters the robot (torque on) at the first ``reset`` when not entered with ``with``: a simulated chain, so
    ``gnnmpc-lite collect/track --plant hil`` can use it like ``TrunkSim``.

    Attributes
    ----------
    mocap : ProfileMocap
    gate : OutlierGate or None
    profile : HILProfile
    """

    def __init__(self, robot, bridge, mocap, gate, profile):
        super().__init__(robot, bridge)
        self.mocap, self.gate, self.profile = mocap, gate, profile
        self.sim = bridge.sim

    def reset(self, seed=None) -> np.ndarray:
        if not self.robot.entered:
            self.robot.__enter__()
        return super().reset(seed=seed)

    def rest_state(self) -> np.ndarray:
        """The simulator's rest state under the profile (its payload, pretension and friction)."""
        return self.sim.rest_state()

    @property
    def base_position(self):
        return self.sim.base_position

    @property
    def base_orientation(self):
        return self.sim.base_orientation

    @property
    def graph(self):
        return self.sim.graph

    def close(self) -> None:
        """Torque off (if entered)."""
        self.robot.__exit__(None, None, None)
