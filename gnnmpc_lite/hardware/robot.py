r"""``TrunkRobot``: the tendon-driven trunk on six Dynamixel XM540-W270 as a plant with the face of ``TrunkSim``.

Per control step (period ``dt``, fixed-rate schedule :math:`t_k = t_0 + k\,dt`):

1. the input :math:`u_k` (motor offsets from the rest angles, degrees) is checked (shape (6,), finite) and bounded,

   .. math:: c_k = c_{k-1} + \mathrm{clip}\big(\mathrm{clip}(u_k, u_{\min}, u_{\max}) - c_{k-1},\,-r,\,r\big),

   where :math:`r` is the per-step rate limit (5 deg by default); :math:`c_k` is what is sent;
2. Goal Position = rest + :math:`c_k` (ticks) is sent to all motors by one SYNC WRITE, then read back together with
   present current/velocity/position by one SYNC READ (a lost broadcast write is re-sent; it has no reply);
3. the robot waits until :math:`t_{k+1}` and reads node positions :math:`p` (M, 3) from the motion capture;
4. velocities are filtered finite differences over the mocap timestamps :math:`s_k`:

   .. math:: \tilde v_k = \frac{p_k - p_{k-1}}{s_k - s_{k-1}}, \qquad
             v_k = v_{k-1} + \alpha_k (\tilde v_k - v_{k-1}), \qquad \alpha_k = \frac{s_k - s_{k-1}}{\tau_v + s_k - s_{k-1}},

   a first-order low-pass (time constant :math:`\tau_v`, ``velocity_tau``; 0 gives raw differences). A frame whose
   timestamp did not advance keeps the previous velocity; more than ``max_stale`` of them in a row raise. A frame
   with a non-finite position or timestamp raises :class:`MocapError` and leaves the filter untouched, so the next
   good frame differences against the last good one (one bad frame never poisons later velocities).

Safety: torque is enabled on ``__enter__`` only after Goal Position was set to Present Position (no jump), and
disabled on ``__exit__`` for every motor even when the body raised (and on ``__enter__`` itself if any motor fails
partway); a non-finite input is refused before anything is written. Torque-off is confirmed by reading Torque
Enable back; a motor whose write failed (a transient ``OSError``) or that still reads 1 is retried, a
``KeyboardInterrupt`` during the shutdown is held until every motor was tried, and a motor that is still not
confirmed off is named in :class:`TorqueOffError`.

Reset distance. ``reset`` ramps every motor from where it is to its rest angle. It never ramps further than
``step`` could have moved it: on ``__enter__``, with torque still off, each motor's present offset from its rest
angle must lie inside its offset limits widened by ``ramp_margin`` (default 5 deg, one rate-limited step),

.. math::  u_{\min,j} - m \le \theta_j - \theta^{\mathrm{rest}}_j \le u_{\max,j} + m,

otherwise ``__enter__`` raises ``ValueError`` naming the motors before any motor is energised (a ``rest_angles``
typo such as ``present + 720`` would otherwise wind the tendons two turns).
"""

from __future__ import annotations

import math
import time
from typing import Protocol, runtime_checkable

import numpy as np

from .._checks import as_float_array, as_int
from .control_table import DEG_PER_TICK, XM540_W270_MODEL_NUMBER, OperatingMode, rpm_to_velocity
from .protocol import CommunicationError, DynamixelError

__all__ = ["TrunkRobot", "MocapSource", "MocapError", "TorqueOffError", "DEFAULT_LIMITS_DEG"]

DEFAULT_LIMITS_DEG = np.array([51.0, 81.0, 31.0, 81.0, 31.0, 51.0])
_STATE_FIELDS = ("goal_position", "present_current", "present_velocity", "present_position")


@runtime_checkable
class MocapSource(Protocol):
    """Anything that reports node positions: ``read() -> (positions (M, 3), timestamp seconds)``."""

    def read(self) -> tuple[np.ndarray, float]:
        ...


class MocapError(RuntimeError):
    """The motion capture returned non-finite positions or stopped updating."""


class TorqueOffError(DynamixelError):
    """Torque could not be confirmed off for some motors: cut the power."""


class TrunkRobot:
    r"""The trunk robot as a plant: ``reset(seed) -> x (M, 6)``, ``step(u (6,)) -> x (M, 6)``, use inside ``with``.

    Parameters
    ----------
    bus : DynamixelBus
        The servo bus.
    mocap : MocapSource
        Node positions (M, 3) with timestamps.
    ids : sequence of int
        Motor IDs in input order (default 1..6).
    dt : float
        Control period in seconds (default 0.01).
    rest_angles : array (6,), optional
        Rest angles in degrees (absolute servo angles); default: the present angles at ``__enter__``.
    u_min, u_max : array (6,), optional
        Offset limits in degrees (default -/+ (51, 81, 31, 81, 31, 51)).
    rate_limit : float
        Largest change of the commanded offset per step, degrees (default 5; ``inf`` disables it).
    ramp_margin : float
        Degrees beyond the offset limits that a motor's present angle may lie from its rest angle on ``__enter__``
        (default 5; see "Reset distance" above). ``inf`` disables the check.
    max_stale : int
        Mocap frames in a row whose timestamp did not advance before :class:`MocapError` (default 5, >= 0).
    verify_retries : int
        Re-sends of a goal write whose read-back disagrees (default 2, >= 0).
    torque_off_retries : int
        Extra rounds of torque-off for motors not confirmed off on exit (default 3, >= 0; see ``__exit__``).
    velocity_tau : float
        Time constant of the velocity low-pass in seconds (default 0.01).
    settle_time : float
        Seconds to hold the rest pose in ``reset`` before measuring (default 1.0).
    operating_mode : int
        Written to Operating Mode(11) on enter (default 4, extended position: no wrap at one turn).
    on_reset : callable, optional
        ``on_reset(seed)`` called by ``reset`` after settling (a simulator bridge resets the simulation here; a
        real robot ignores ``seed``).
    clock, sleep : callable
        Time source and sleep (default ``time.monotonic``, ``time.sleep``; the fake bus passes virtual ones).
    n_node : int, optional
        Number of tracked nodes M (default ``mocap.n_node`` if it has one, else from the first frame).
    """

    nu = 6

    def __init__(self, bus, mocap, *, ids=(1, 2, 3, 4, 5, 6), dt=0.01, rest_angles=None, u_min=None, u_max=None,
                 rate_limit=5.0, ramp_margin=5.0, velocity_tau=0.01, settle_time=1.0,
                 operating_mode=OperatingMode.EXTENDED_POSITION,
                 on_reset=None, clock=None, sleep=None, n_node=None, max_stale=5, verify_retries=2,
                 model_number=XM540_W270_MODEL_NUMBER, torque_off_retries=3):
        if not isinstance(mocap, MocapSource):
            raise TypeError(f"`mocap` must have read() -> (positions (M, 3), timestamp), got {type(mocap).__name__}")
        self.bus, self.mocap = bus, mocap
        self.ids = [int(i) for i in ids]
        if len(self.ids) != self.nu or len(set(self.ids)) != self.nu:
            raise ValueError(f"`ids` must be {self.nu} distinct motor IDs, got {list(ids)}")
        self.dt = float(dt)
        for name, v in (("dt", self.dt), ("velocity_tau", velocity_tau), ("settle_time", settle_time)):
            if not (np.isfinite(v) and v >= 0) or (name == "dt" and v == 0):
                raise ValueError(f"`{name}` must be a finite number >= 0 (dt > 0), got {v}")
        self.u_max = as_float_array(DEFAULT_LIMITS_DEG if u_max is None else u_max, "u_max", (self.nu,)).copy()
        self.u_min = as_float_array(-DEFAULT_LIMITS_DEG if u_min is None else u_min, "u_min", (self.nu,)).copy()
        if np.any(self.u_min > 0) or np.any(self.u_max < 0):
            raise ValueError(f"limits must contain the rest pose 0: u_min={self.u_min}, u_max={self.u_max}")
        self.rate_limit = float(rate_limit)
        if not self.rate_limit > 0:
            raise ValueError(f"`rate_limit` must be > 0 degrees per step, got {rate_limit}")
        self.ramp_margin = float(ramp_margin)
        if not self.ramp_margin >= 0:  # also refuses NaN
            raise ValueError(f"`ramp_margin` must be >= 0 degrees, got {ramp_margin}")
        max_stale = as_int(max_stale, "max_stale", low=0)
        verify_retries = as_int(verify_retries, "verify_retries", low=0)
        self.torque_off_retries = int(as_int(torque_off_retries, "torque_off_retries", low=0))
        self.rest_angles = None if rest_angles is None else as_float_array(rest_angles, "rest_angles", (self.nu,))
        self.velocity_tau, self.settle_time = float(velocity_tau), float(settle_time)
        self.operating_mode, self.model_number = int(operating_mode), model_number
        self.on_reset, self.max_stale, self.verify_retries = on_reset, int(max_stale), int(verify_retries)
        self.clock = time.monotonic if clock is None else clock
        self.sleep = time.sleep if sleep is None else sleep
        self._n_node = n_node if n_node is not None else getattr(mocap, "n_node", None)
        self._entered = False
        self.command = np.zeros(self.nu)  # offsets actually sent (deg)
        self.motor_state = {}
        self.stats = {"steps": 0, "overruns": 0, "saturated": 0, "rate_limited": 0, "resends": 0, "stale_frames": 0}

    # ------------------------------------------------------------------ plant face
    @property
    def n_node(self) -> int:
        if self._n_node is None:
            raise RuntimeError("n_node is known after the first mocap frame (reset), or pass n_node=")
        return self._n_node

    def reset(self, seed=None) -> np.ndarray:
        r"""Ramp every motor back to its rest angle (rate-limited), hold ``settle_time``, then measure.

        ``seed`` goes to ``on_reset`` (a simulator) and is otherwise ignored: a real robot cannot be reseeded.
        Returns the state (M, 6) with zero velocity.
        """
        self._require_entered()
        self._check_reset_distance(self.command)  # holds after __enter__'s check: step keeps it (defence in depth)
        self._deadline = self.clock()
        while np.any(self.command != 0.0):
            self._apply(self.command - np.clip(self.command, -self.rate_limit, self.rate_limit))
            self._wait()
        for _ in range(int(math.ceil(self.settle_time / self.dt))):
            self._apply(self.command)
            self._wait()
        if self.on_reset is not None:
            self.on_reset(seed)
        self._deadline = self.clock()
        p, s = self._read_mocap()
        self._p, self._s, self._v, self._stale = p, s, np.zeros_like(p), 0
        return np.concatenate([p, self._v], axis=1)

    def step(self, u) -> np.ndarray:
        r"""Apply motor offsets ``u`` (6,) in degrees for one period; return the state x (M, 6) = [p, v]."""
        self._require_entered()
        u = as_float_array(u, "u", (self.nu,))
        if not hasattr(self, "_p"):
            raise RuntimeError("call reset() before step()")
        target = np.clip(u, self.u_min, self.u_max)
        self.stats["saturated"] += int(np.any(target != u))
        delta = np.clip(target - self.command, -self.rate_limit, self.rate_limit)
        self.stats["rate_limited"] += int(np.any(delta != target - self.command))
        self._apply(self.command + delta)
        self._wait()
        self.stats["steps"] += 1
        return self._observe()

    # ------------------------------------------------------------------ internals
    def _check_reset_distance(self, offsets: np.ndarray) -> None:
        """Refuse offsets (deg) from rest outside ``[u_min - ramp_margin, u_max + ramp_margin]`` by motor ID."""
        lo, hi = self.u_min - self.ramp_margin, self.u_max + self.ramp_margin
        bad = np.flatnonzero((offsets < lo) | (offsets > hi))
        if bad.size:
            parts = "; ".join(f"ID {self.ids[j]}: {offsets[j]:+.1f} deg, allowed [{lo[j]:+.1f}, {hi[j]:+.1f}]"
                              for j in bad)
            raise ValueError("present angle too far from `rest_angles` (offset limits widened by `ramp_margin`="
                             f"{self.ramp_margin:g} deg); reset() would ramp it there: {parts}. Check `rest_angles` "
                             "(absolute degrees) or move the motor closer first")

    @property
    def entered(self) -> bool:
        """Whether the robot is inside its ``with`` block (torque on)."""
        return self._entered

    def _require_entered(self):
        if not self._entered:
            raise RuntimeError("TrunkRobot must be used as a context manager: `with TrunkRobot(...) as robot:`")

    def _apply(self, command: np.ndarray) -> None:
        """Send offsets ``command`` (deg) as goal positions and verify them by reading back."""
        command = np.asarray(command, dtype=np.float64)
        if not np.all(np.isfinite(command)):  # defence in depth: never write NaN to a motor
            raise ValueError("refusing to send a non-finite motor command")
        ticks = self._rest_ticks + np.rint(command / DEG_PER_TICK).astype(np.int64)
        for attempt in range(self.verify_retries + 1):
            if attempt:
                self.stats["resends"] += 1
            self.bus.sync_write_field("goal_position", self.ids, ticks)
            state = self.bus.sync_read_fields(_STATE_FIELDS, self.ids)
            if np.array_equal(state["goal_position"], ticks):
                break
        else:
            bad = [i for i, g, t in zip(self.ids, state["goal_position"], ticks) if g != t]
            raise CommunicationError(f"goal position not taken by ID(s) {bad} after {self.verify_retries + 1} tries")
        self.command = command.copy()
        self.motor_state = {
            "angle_deg": (state["present_position"] - self._rest_ticks) * DEG_PER_TICK,
            "velocity_rpm": state["present_velocity"] * 0.229,
            "current_ma": state["present_current"] * 2.69,
        }

    def _wait(self) -> None:
        self._deadline += self.dt
        remaining = self._deadline - self.clock()
        if remaining > 0:
            self.sleep(remaining)
        else:
            self.stats["overruns"] += 1
            self._deadline = self.clock()

    def _read_mocap(self):
        p, s = self.mocap.read()
        try:
            p = np.array(p, dtype=np.float64)
        except (TypeError, ValueError):
            raise MocapError(f"mocap positions must be a real (M, 3) array, got {type(p).__name__}") from None
        if p.ndim != 2 or p.shape[1] != 3 or (self._n_node is not None and p.shape[0] != self._n_node):
            raise MocapError(f"mocap positions must have shape (M, 3) with M={self._n_node}, got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise MocapError(f"mocap lost node(s) {np.where(~np.all(np.isfinite(p), axis=1))[0].tolist()}")
        try:
            s = float(s)
        except (TypeError, ValueError):
            raise MocapError(f"mocap timestamp must be a real number of seconds, got {s!r}") from None
        if not math.isfinite(s):
            raise MocapError(f"mocap timestamp must be finite, got {s}")
        self._n_node = p.shape[0]
        return p, s

    def _observe(self) -> np.ndarray:
        p, s = self._read_mocap()
        gap = s - self._s
        if gap <= 0:
            self._stale += 1
            self.stats["stale_frames"] += 1
            if self._stale > self.max_stale:
                raise MocapError(f"mocap timestamp has not advanced for {self._stale} steps")
            return np.concatenate([self._p, self._v], axis=1)
        alpha = gap / (self.velocity_tau + gap)
        self._v = self._v + alpha * ((p - self._p) / gap - self._v)
        self._p, self._s, self._stale = p, s, 0
        return np.concatenate([p, self._v], axis=1)

    # ------------------------------------------------------------------ torque
    def __enter__(self):
        try:
            for i in self.ids:
                model, _ = self.bus.ping(i)
                if self.model_number is not None and model != self.model_number:
                    raise ValueError(f"motor ID {i} is model {model}, expected {self.model_number}")
            for i in self.ids:
                self.bus.write_field(i, "torque_enable", 0)
                self.bus.write_field(i, "operating_mode", self.operating_mode)
            present = self.bus.sync_read_fields(["present_position"], self.ids)["present_position"]
            if self.rest_angles is None:
                self.rest_angles = present * DEG_PER_TICK
            self._rest_ticks = np.rint(self.rest_angles / DEG_PER_TICK).astype(np.int64)
            self._check_reset_distance((present - self._rest_ticks) * DEG_PER_TICK)  # before any motor is energised
            speed = self.rate_limit / self.dt * 60.0 / 360.0  # rpm that the rate limit allows
            profile = 0 if not np.isfinite(speed) else int(min(max(rpm_to_velocity(speed), 1), 32767))
            for i, p in zip(self.ids, present):
                self.bus.write_field(i, "profile_velocity", profile)
                self.bus.write_field(i, "goal_position", int(p))  # hold where it is: no jump on torque-on
            for i in self.ids:
                self.bus.write_field(i, "torque_enable", 1)
            self.command = (present - self._rest_ticks) * DEG_PER_TICK
        except BaseException:
            self._torque_off()
            raise
        self._entered = True
        return self

    def __exit__(self, exc_type, exc, tb):
        self._entered = False
        self._torque_off()
        return False

    def _torque_off(self) -> None:
        """Switch torque off on every motor and confirm it by reading Torque Enable(64) back.

        Each motor gets an acknowledged write of 0 and a read-back; motors whose write or read failed (an
        ``OSError`` of the port, a bus error) or that still read 1 (a servo that acknowledged without applying
        it) are tried again, ``torque_off_retries`` more rounds, ``dt`` apart. A ``KeyboardInterrupt`` arriving
        meanwhile is held until every motor was tried, then re-raised. Raises :class:`TorqueOffError` naming
        each motor not confirmed off and its last error.
        """
        pending, errors, interrupt = list(self.ids), {}, None
        alert = getattr(self.bus, "raise_on_alert", None)
        if alert is not None:
            self.bus.raise_on_alert = False  # a latched hardware alert must not hide the torque read-back
        try:
            for attempt in range(self.torque_off_retries + 1):
                if attempt:
                    self._pause(self.dt)
                failed = []
                for i in pending:
                    try:
                        self.bus.write_field(i, "torque_enable", 0)
                        state = self.bus.read_field(i, "torque_enable")
                        if state != 0:
                            raise TorqueOffError(f"acknowledged torque-off but reads Torque Enable = {state}")
                        errors.pop(i, None)
                    except KeyboardInterrupt as err:  # finish switching the others off first
                        interrupt = interrupt or err
                        errors[i] = err
                        failed.append(i)
                    except Exception as err:  # e.g. a serial OSError on one motor must not skip the others
                        errors[i] = err
                        failed.append(i)
                pending = failed
                if not pending:
                    break
        finally:
            if alert is not None:
                self.bus.raise_on_alert = alert
        if pending:
            raise TorqueOffError(f"torque-off not confirmed after {self.torque_off_retries + 1} tries for " + "; ".join(
                f"ID {i}: {type(errors[i]).__name__}: {errors[i]}" for i in pending) + ": cut the power") from interrupt
        if interrupt is not None:
            raise interrupt

    def _pause(self, seconds: float) -> None:
        """Sleep, letting a KeyboardInterrupt cut the pause short (the retry follows anyway)."""
        try:
            self.sleep(seconds)
        except KeyboardInterrupt:
            pass
