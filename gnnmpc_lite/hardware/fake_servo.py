r"""A simulated XM540-W270: control-table memory, access rules, torque gating and a first-order position response.

Position response while torque is enabled (Operating Mode 3, 4 or 5), after Goal Position :math:`g` is written at
:math:`t_0` with the shaft at :math:`p_0`:

.. math::  \dot p = \mathrm{clip}\big((g - p)/\tau,\; -v_{\max},\; v_{\max}\big),

i.e. a first-order lag with time constant :math:`\tau` whose speed saturates at the Profile Velocity(112)
:math:`v_{\max}` (0 = no limit, as on the real servo). :math:`\tau = 0` and no profile is an ideal servo
(:math:`p = g` at once). Solved in closed form: a ramp at :math:`v_{\max}` until :math:`|g-p| = v_{\max}\tau`,
then the exponential. With torque off the shaft stays where it is. Present Current is a cartoon (proportional to
the position error, clipped at Current Limit(38)); voltage and temperature are constants.

Write rules, as the e-manual states them: read-only or undefined bytes -> Access Error (0x07); EEPROM (address < 64)
while torque is on -> Access Error; a write that covers part of an item -> Data Length Error (0x05); a value outside
the item's range -> Data Range Error (0x04); Goal Position outside Min/Max Position Limit in Position Control
Mode (3) -> Data Limit Error (0x06).
"""

from __future__ import annotations

import math

import numpy as np

from .control_table import DEG_PER_TICK, RPM_PER_VELOCITY_UNIT, XM540_W270, XM540_W270_MODEL_NUMBER, OperatingMode
from .control_table import decode, encode

__all__ = ["FakeXM540"]

_MEMORY_SIZE = 148
_FIRMWARE = 48  # a simulated firmware version
_DEFAULTS = {
    "model_number": XM540_W270_MODEL_NUMBER, "firmware_version": _FIRMWARE, "baud_rate": 3, "return_delay_time": 250,
    "operating_mode": OperatingMode.POSITION, "secondary_id": 255, "protocol_type": 2, "moving_threshold": 10,
    "temperature_limit": 80, "max_voltage_limit": 160, "min_voltage_limit": 95, "pwm_limit": 885,
    "current_limit": 2047, "velocity_limit": 128, "max_position_limit": 4095, "min_position_limit": 0,
    "shutdown": 52, "status_return_level": 2, "velocity_i_gain": 1920, "velocity_p_gain": 100,
    "position_p_gain": 800, "present_input_voltage": 120, "present_temperature": 30,
}
_BYTE_OWNER = {}
for _f in XM540_W270.values():
    for _a in range(_f.address, _f.address + _f.size):
        _BYTE_OWNER[_a] = _f
_POSITION_MODES = (OperatingMode.POSITION, OperatingMode.EXTENDED_POSITION, OperatingMode.CURRENT_BASED_POSITION)


class FakeXM540:
    r"""One simulated servo.

    Parameters
    ----------
    dxl_id : int
        Its ID (0..252).
    position : int
        Initial Present Position in ticks (default 2048, the middle of one turn).
    tau : float
        Time constant of the position response in seconds (default 0.0: ideal).
    max_speed_rpm : float
        The motor's own speed limit (rpm; the XM540-W270's no-load speed is 30 rpm at 12 V), applied on top of
        Profile Velocity: :math:`v_{\max} = \min(\text{profile}, \text{max speed})` (default ``inf``: none).
    """

    def __init__(self, dxl_id: int, position: int = 2048, tau: float = 0.0, max_speed_rpm: float = math.inf):
        if not (0 <= int(dxl_id) <= 252):
            raise ValueError(f"`dxl_id` must be in 0..252, got {dxl_id}")
        if not (np.isfinite(tau) and tau >= 0):
            raise ValueError(f"`tau` must be >= 0 seconds, got {tau}")
        self.tau = float(tau)
        if not max_speed_rpm > 0:  # also refuses NaN
            raise ValueError(f"`max_speed_rpm` must be > 0 (inf: no limit), got {max_speed_rpm}")
        self.max_speed = float(max_speed_rpm) * 360.0 / 60.0 / DEG_PER_TICK  # ticks/s
        self.memory = bytearray(_MEMORY_SIZE)
        for name, value in _DEFAULTS.items():
            self._poke(name, value)
        self._poke("id", int(dxl_id))
        self._poke("goal_position", int(position))
        self.hardware_error = 0  # set bits here (e.g. 0x20 overload) to raise the alert bit in every status
        # motion segments: (t0, p0, goal, tracking, vmax); the previous one answers queries older than t0
        self._seg = (0.0, float(position), float(position), False, math.inf)
        self._prev = self._seg

    # ------------------------------------------------------------------ memory
    @property
    def dxl_id(self) -> int:
        return self.memory[7]

    def peek(self, name: str) -> int:
        """Value of control-table item ``name`` as stored (present values as of the last refresh)."""
        f = XM540_W270[name]
        return decode(f, self.memory[f.address:f.address + f.size])

    def _poke(self, name: str, value: int) -> None:
        f = XM540_W270[name]
        self.memory[f.address:f.address + f.size] = encode(f, int(value))

    @property
    def torque_enabled(self) -> bool:
        return bool(self.memory[64])

    @property
    def error_byte(self) -> int:
        """Alert bit (0x80) when a hardware error is latched."""
        return 0x80 if self.hardware_error else 0

    # ------------------------------------------------------------------ motion
    def position_at(self, t: float) -> float:
        """Shaft position in (fractional) ticks at time ``t``."""
        t0, p0, goal, tracking, vmax = self._seg if t >= self._seg[0] else self._prev
        if not tracking:
            return p0
        dt, e = max(t - t0, 0.0), goal - p0
        band = vmax * self.tau
        t_ramp = max(abs(e) - band, 0.0) / vmax if math.isfinite(vmax) else 0.0
        if dt < t_ramp:
            return p0 + math.copysign(vmax * dt, e)
        e_band = math.copysign(min(abs(e), band), e) if math.isfinite(vmax) else e
        if self.tau == 0.0:
            return goal
        return goal - e_band * math.exp(-(dt - t_ramp) / self.tau)

    def velocity_at(self, t: float, h: float = 1e-4) -> float:
        """Shaft speed in ticks/s at ``t`` (backward difference over ``h``, exact on each closed-form piece)."""
        return (self.position_at(t) - self.position_at(t - h)) / h

    def _new_segment(self, now: float) -> None:
        p = self.position_at(now)
        tracking = self.torque_enabled and self.peek("operating_mode") in _POSITION_MODES
        prof = self.peek("profile_velocity")
        vmax = prof * RPM_PER_VELOCITY_UNIT * 360.0 / 60.0 / DEG_PER_TICK if prof else math.inf  # ticks/s
        vmax = min(vmax, self.max_speed)
        self._prev = self._seg
        self._seg = (now, p, float(self.peek("goal_position")), tracking, vmax)

    def refresh(self, now: float) -> None:
        """Write the present values at time ``now`` into memory (done before every read)."""
        p = self.position_at(now)
        v = self.velocity_at(now) * DEG_PER_TICK / 360.0 * 60.0 / RPM_PER_VELOCITY_UNIT
        err = self.peek("goal_position") - p if self.torque_enabled else 0.0
        limit = self.peek("current_limit")
        self._poke("present_position", round(p))
        self._poke("present_velocity", round(v))
        self._poke("present_current", int(np.clip(round(2.0 * err), -limit, limit)))
        self._poke("moving", int(abs(v) > self.peek("moving_threshold")))
        self._poke("realtime_tick", int(now * 1000.0) % 32768)
        self._poke("hardware_error_status", self.hardware_error)

    # ------------------------------------------------------------------ instructions
    def read(self, address: int, length: int, now: float) -> tuple[int, bytes]:
        """READ: ``(error_number, data)``; reads past the table are Access Errors."""
        if address < 0 or length < 1 or address + length > _MEMORY_SIZE:
            return 0x07, b""
        self.refresh(now)
        return 0, bytes(self.memory[address:address + length])

    def write(self, address: int, data: bytes, now: float) -> int:
        """WRITE: returns the error number (0 on success); nothing is written unless every check passes."""
        end = address + len(data)
        if address < 0 or not data or end > _MEMORY_SIZE:
            return 0x07
        fields = []
        for a in range(address, end):
            f = _BYTE_OWNER.get(a)
            if f is None or not f.writable:
                return 0x07
            if f.eeprom and self.torque_enabled:
                return 0x07
            if not fields or fields[-1] is not f:
                fields.append(f)
        if fields[0].address < address or fields[-1].address + fields[-1].size > end:
            return 0x05
        mode = self.peek("operating_mode")
        for f in fields:
            value = decode(f, data[f.address - address:f.address - address + f.size])
            if f.range is not None and not f.range[0] <= value <= f.range[1]:
                return 0x04
            if f.name == "goal_position":
                if mode == OperatingMode.POSITION:
                    if not self.peek("min_position_limit") <= value <= self.peek("max_position_limit"):
                        return 0x06
                elif abs(value) > 1_048_575:
                    return 0x04
        self.memory[address:end] = data
        if any(f.name in ("goal_position", "torque_enable", "profile_velocity", "operating_mode") for f in fields):
            self._new_segment(now)
        return 0
