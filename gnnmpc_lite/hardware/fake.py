r"""A fake serial port with a chain of simulated XM540 servos behind it, a virtual clock, and fault injection.

The port behaves like a pyserial port with a read timeout: ``read(n)`` returns as soon as ``n`` bytes have arrived,
or whatever arrived when ``timeout`` seconds have passed. Time is virtual (:class:`VirtualClock`): a read that has to
wait advances the clock instead of sleeping, so tests with timeouts and delays run in microseconds, and a simulator
attached to the clock (``hil.TrunkSimBridge``) advances with it.

Faults, applied to the next packets in the order they are queued with :meth:`FakeSerialPort.inject` or drawn at
random with probabilities :class:`Faults` (seeded):

================ ====================================================================================
``drop_byte``    one byte of the reply is lost (the packet is short: the master times out)
``corrupt_byte`` one byte of the reply is XOR-ed with a non-zero value (caught by the CRC)
``bad_crc``      the reply's CRC is wrong
``wrong_id``     the reply comes, valid, from an ID that is not on the bus (``foreign_id``)
``delay``        the reply arrives ``delay`` seconds late (a reply later than the master's timeout must not be
                 taken for the next one)
``garbage``      random bytes (no header) arrive before the reply
``no_reply``     the servo does not answer
``corrupt_tx``   one byte of our instruction is damaged on the way: the addressed servo answers CRC Error (0x03),
                 a broadcast one is ignored by all servos
``drop_tx``      our instruction is lost entirely
================ ====================================================================================

A single byte error is always caught by CRC-16 (it detects every burst of up to 16 bits); multi-byte errors slip
through with probability 2^-16 and are not modelled.

CRC oracle. The servo side checks and frames packets with its *own* CRC-16 (:func:`servo_crc16`: a table built by
bit-by-bit polynomial division, written separately from ``protocol.crc16``), so a CRC bug in the protocol layer
makes every bus and robot test against these servos fail instead of agreeing with itself. Byte stuffing is shared
(``protocol.stuff``/``unstuff``); those are held by the e-manual examples in ``tests/test_protocol.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from . import protocol as P
from .fake_servo import FakeXM540

__all__ = ["VirtualClock", "Faults", "FakeSerialPort", "FAULT_KINDS", "FakeXM540"]

def _division_table(poly: int = 0x8005) -> tuple[int, ...]:
    """``T[i]``: remainder of :math:`i(x) x^{16}` divided by the generator, bit by bit (MSB first)."""
    out = []
    for i in range(256):
        reg = 0
        for bit in range(7, -1, -1):  # feed the 8 message bits of i, then the division by x^16 is implicit
            feedback = ((reg >> 15) ^ (i >> bit)) & 1
            reg = (reg << 1) & 0xFFFF
            if feedback:
                reg ^= poly
        out.append(reg)
    return tuple(out)


_SERVO_CRC_TABLE = _division_table()


def servo_crc16(data: bytes) -> int:
    """The servo side's CRC-16 (poly 0x8005, init 0, no reflection), independent of ``protocol.crc16``."""
    reg = 0
    for b in data:
        reg = (_SERVO_CRC_TABLE[(reg >> 8) ^ b] ^ (reg << 8)) & 0xFFFF
    return reg


def _status_packet(dxl_id: int, error: int, params: bytes) -> bytes:
    """A status packet framed by the servo side: ``FF FF FD 00 | ID | LEN | 55 | ERR | params | CRC``."""
    body = P.stuff(bytes([0x55, error]) + bytes(params))
    head = bytes([0xFF, 0xFF, 0xFD, 0x00, dxl_id]) + (len(body) + 2).to_bytes(2, "little")
    return head + body + servo_crc16(head + body).to_bytes(2, "little")


RX_FAULTS = ("drop_byte", "corrupt_byte", "bad_crc", "wrong_id", "delay", "garbage", "no_reply")
TX_FAULTS = ("corrupt_tx", "drop_tx")
FAULT_KINDS = RX_FAULTS + TX_FAULTS


class VirtualClock:
    """Simulated time in seconds. ``now()`` reads it, ``sleep(dt)`` and ``advance_to(t)`` move it forward and tell
    every listener ``f(t_old, t_new)`` (a simulator bridge steps itself there)."""

    def __init__(self, t0: float = 0.0):
        self.t = float(t0)
        self.listeners = []

    def now(self) -> float:
        return self.t

    def advance_to(self, t: float) -> None:
        if t > self.t:
            old, self.t = self.t, float(t)
            for listener in list(self.listeners):
                listener(old, self.t)

    def sleep(self, dt: float) -> None:
        if dt > 0:
            self.advance_to(self.t + dt)


@dataclass(frozen=True)
class Faults:
    """Per-packet fault probabilities (each in [0, 1]); at most one reply fault and one instruction fault per packet."""

    drop_byte: float = 0.0
    corrupt_byte: float = 0.0
    bad_crc: float = 0.0
    wrong_id: float = 0.0
    delay: float = 0.0
    garbage: float = 0.0
    no_reply: float = 0.0
    corrupt_tx: float = 0.0
    drop_tx: float = 0.0

    def __post_init__(self):
        for f in fields(self):
            p = getattr(self, f.name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"fault probability `{f.name}` must be in [0, 1], got {p}")


class FakeSerialPort:
    r"""pyserial-like port in front of a chain of :class:`FakeXM540` servos.

    Parameters
    ----------
    servos : list of FakeXM540, optional
        The chain; default one ideal servo per entry of ``ids``.
    ids : sequence of int
        IDs of the default servos (default 1..6).
    clock : VirtualClock, optional
        Shared virtual time (default a new one).
    faults : Faults, optional
        Random fault probabilities (default none).
    seed : int
        Seed of the fault generator.
    latency : float
        Seconds from the end of an instruction to the first reply byte (USB latency + Return Delay Time).
    baudrate : int or None
        If given, bytes take ``10 / baudrate`` s each on the wire (8N1); ``None`` is instantaneous.
    delay : float
        Lateness of a ``delay`` fault in seconds (default 0.03).
    """

    def __init__(self, servos=None, *, ids=(1, 2, 3, 4, 5, 6), clock=None, faults=None, seed=0, latency=0.0,
                 baudrate=None, timeout=0.02, delay=0.03, foreign_id=200, log_size=200):
        self.servos = {s.dxl_id: s for s in (servos if servos is not None else [FakeXM540(i) for i in ids])}
        self.clock = clock if clock is not None else VirtualClock()
        self.faults = faults if faults is not None else Faults()
        self.rng = np.random.default_rng(seed)
        self.latency, self.delay, self.timeout = float(latency), float(delay), timeout
        self.byte_time = 0.0 if baudrate is None else 10.0 / float(baudrate)
        self.foreign_id = int(foreign_id)
        self.poll = 1e-4  # clock step of a non-blocking read (timeout 0) that finds nothing
        self._tx = bytearray()
        self._pending = []  # (arrival_time, byte) in arrival order
        self._queued = []
        self.injected = {k: 0 for k in FAULT_KINDS}
        self.log, self._log_size = [], log_size
        self.is_open = True

    # ------------------------------------------------------------------ faults
    def inject(self, *kinds: str) -> None:
        """Queue faults for the next packets: reply faults hit the next replies, ``*_tx`` the next instruction."""
        for k in kinds:
            if k not in FAULT_KINDS:
                raise ValueError(f"unknown fault {k!r}; expected one of {', '.join(FAULT_KINDS)}")
        self._queued.extend(kinds)

    def _take(self, allowed) -> str | None:
        for i, k in enumerate(self._queued):
            if k in allowed:
                return self._queued.pop(i)
        for k in allowed:
            if getattr(self.faults, k) and self.rng.random() < getattr(self.faults, k):
                return k
        return None

    def _record(self, direction: str, data: bytes, note: str = "") -> None:
        self.log.append((self.clock.now(), direction, bytes(data), note))
        del self.log[:-self._log_size]

    # ------------------------------------------------------------------ pyserial face
    @property
    def in_waiting(self) -> int:
        now = self.clock.now()
        return sum(1 for t, _ in self._pending if t <= now)

    def reset_input_buffer(self) -> None:
        """Drop the bytes that have arrived (not those still on the way)."""
        now = self.clock.now()
        self._pending = [(t, b) for t, b in self._pending if t > now]

    def close(self) -> None:
        self.is_open = False

    def read(self, n: int = 1) -> bytes:
        deadline = self.clock.now() + (self.timeout or 0.0)
        while True:
            now = self.clock.now()
            ready = 0
            while ready < len(self._pending) and ready < n and self._pending[ready][0] <= now:
                ready += 1
            if ready >= n or not self.timeout or now >= deadline:
                break
            nxt = self._pending[ready][0] if ready < len(self._pending) else np.inf
            self.clock.advance_to(min(nxt, deadline))
        if ready == 0 and not self.timeout:
            self.clock.advance_to(self.clock.now() + self.poll)
        out = bytes(b for _, b in self._pending[:ready])
        del self._pending[:ready]
        return out

    def write(self, data) -> int:
        data = bytes(data)
        self._tx += data
        self._record("tx", data)
        while True:
            start, end = P.split_packet(self._tx)
            del self._tx[:start]
            if end < 0:
                break
            end -= start
            packet = bytes(self._tx[:end])
            del self._tx[:end]
            self._handle(packet)
        return len(data)

    # ------------------------------------------------------------------ servo side
    def _handle(self, packet: bytes) -> None:
        fault = self._take(TX_FAULTS)
        if fault == "drop_tx":
            self.injected[fault] += 1
            return
        if fault == "corrupt_tx":
            self.injected[fault] += 1
            i = int(self.rng.integers(7, len(packet)))  # damage instruction..CRC, keep header, ID and length
            packet = packet[:i] + bytes([packet[i] ^ int(self.rng.integers(1, 256))]) + packet[i + 1:]
        t_start = self.clock.now() + self.latency + len(packet) * self.byte_time
        dxl_id = packet[4]
        crc = packet[-2] | (packet[-1] << 8)
        if servo_crc16(packet[:-2]) != crc:
            if dxl_id in self.servos:  # a unicast packet the servo could not trust
                self._reply(self.servos[dxl_id].dxl_id, 0x03, b"", t_start)
            return
        body = P.unstuff(packet[7:-2])
        inst, params = body[0], body[1:]
        now = self.clock.now()
        replies = []
        if inst == P.Instruction.SYNC_WRITE:
            addr, n = int.from_bytes(params[0:2], "little"), int.from_bytes(params[2:4], "little")
            for k in range(4, len(params), n + 1):
                servo = self.servos.get(params[k])
                if servo is not None:
                    servo.write(addr, params[k + 1:k + 1 + n], now)
        elif inst == P.Instruction.SYNC_READ:
            addr, n = int.from_bytes(params[0:2], "little"), int.from_bytes(params[2:4], "little")
            for i in params[4:]:
                if i in self.servos:
                    err, data = self.servos[i].read(addr, n, now)
                    replies.append((i, err, data))
        elif dxl_id in self.servos or dxl_id == P.BROADCAST_ID:
            targets = self.servos.values() if dxl_id == P.BROADCAST_ID else [self.servos[dxl_id]]
            for servo in targets:
                if inst == P.Instruction.PING:
                    replies.append((servo.dxl_id, 0, bytes(servo.memory[0:2]) + bytes(servo.memory[6:7])))
                elif inst == P.Instruction.READ:
                    addr, n = int.from_bytes(params[0:2], "little"), int.from_bytes(params[2:4], "little")
                    replies.append((servo.dxl_id, *servo.read(addr, n, now)))
                elif inst == P.Instruction.WRITE:
                    replies.append((servo.dxl_id, servo.write(int.from_bytes(params[0:2], "little"), params[2:],
                                                              now), b""))
                else:
                    replies.append((servo.dxl_id, 0x02, b""))  # not simulated: Instruction Error
            if dxl_id == P.BROADCAST_ID and inst != P.Instruction.PING:
                replies = []  # broadcast READ/WRITE get no status (e-manual)
        for i, err, data in replies:
            err |= self.servos[i].error_byte
            t_start = self._reply(i, err, data if not err & 0x7F else b"", t_start)

    def _reply(self, dxl_id: int, error: int, data: bytes, t_start: float) -> float:
        """Put one (possibly faulty) status packet on the wire from ``t_start``; return when the line is free."""
        fault = self._take(RX_FAULTS)
        note = ""
        if fault is not None:
            self.injected[fault] += 1
            note = fault
        if fault == "no_reply":
            self._record("rx", b"", note)
            return t_start
        if fault == "wrong_id":
            dxl_id = self.foreign_id
        pkt = bytearray(_status_packet(dxl_id, error, data))
        if fault == "drop_byte":
            del pkt[int(self.rng.integers(0, len(pkt)))]
        elif fault == "corrupt_byte":
            i = int(self.rng.integers(0, len(pkt)))
            pkt[i] ^= int(self.rng.integers(1, 256))
        elif fault == "bad_crc":
            pkt[-1] ^= 0x5A
        elif fault == "garbage":
            junk = self.rng.integers(0, 256, size=int(self.rng.integers(1, 24))).astype(np.uint8).tobytes()
            pkt = bytearray(junk.replace(P.HEADER[:3], b"\x00")) + pkt
        elif fault == "delay":
            t_start += self.delay
        self._record("rx", pkt, note)
        for k, b in enumerate(pkt):
            self._pending.append((t_start + k * self.byte_time, b))
        self._pending.sort(key=lambda tb: tb[0])
        return t_start + len(pkt) * self.byte_time
