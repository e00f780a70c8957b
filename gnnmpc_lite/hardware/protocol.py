r"""Dynamixel Protocol 2.0 framing: CRC-16, byte stuffing, instruction and status packets.

An instruction packet is (e-manual, "Protocol 2.0", Instruction Packet)::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | P_1 ... P_N | CRC_L CRC_H

and a status packet is the same with ``INST = 0x55`` followed by one ERROR byte before the parameters.
``LEN`` counts everything after itself: instruction (+ error), parameters and the two CRC bytes,
``LEN = N + 3`` for an unstuffed instruction packet. All multi-byte fields are little-endian.

Byte stuffing (e-manual, "Packet Process"): on sending, wherever ``FF FF FD`` appears in the span from the
instruction through the last parameter, one extra ``FD`` is inserted after it; ``LEN`` is then set to the stuffed
length and the CRC is taken over the stuffed packet. On receiving, the CRC is checked over the stuffed bytes and only
then is the stuffing removed. The stuffed stream can never contain the header ``FF FF FD 00`` inside a packet body.

The CRC is CRC-16 with generator polynomial :math:`x^{16} + x^{15} + x^{2} + 1` (``0x8005``), initial value 0,
no reflection, no final XOR (e-manual, "CRC Calculation"), computed over header through last parameter.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from .._checks import as_int

__all__ = [
    "BROADCAST_ID", "HEADER", "Instruction", "StatusPacket", "crc16", "stuff", "unstuff",
    "instruction_packet", "status_packet", "parse_status", "split_packet",
    "ping_packet", "read_packet", "write_packet", "sync_read_packet", "sync_write_packet", "bulk_read_packet",
    "DynamixelError", "CommunicationError", "PacketTimeoutError", "PacketCRCError", "PacketFormatError",
    "DeviceError", "ResultFailError", "InstructionError", "DeviceCRCError", "DataRangeError", "DataLengthError",
    "DataLimitError", "AccessError", "HardwareAlertError", "device_error",
]

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC  # 253 (0xFD) and 255 (0xFF) are never IDs: they would collide with the header
_STUFF_PATTERN = b"\xff\xff\xfd"


class Instruction(IntEnum):
    """Instruction codes (e-manual, Protocol 2.0, "Instruction")."""

    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    BULK_READ = 0x92
    BULK_WRITE = 0x93


from .errors import (  # noqa: F401  (re-exported: the protocol's errors live next door)
    AccessError, CommunicationError, DataLengthError, DataLimitError, DataRangeError, DeviceCRCError, DeviceError,
    DynamixelError, HardwareAlertError, InstructionError, PacketCRCError, PacketFormatError, PacketTimeoutError,
    ResultFailError, device_error,
)

# --------------------------------------------------------------------------------------------------- CRC
def _make_crc_table(poly: int = 0x8005) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ poly) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _make_crc_table()


def crc16(data: bytes) -> int:
    r"""CRC-16 of ``data`` with polynomial :math:`x^{16}+x^{15}+x^2+1` (0x8005), init 0, MSB first.

    Table-driven: :math:`c \leftarrow (c \ll 8) \oplus T[(c \gg 8) \oplus b]` for every byte ``b``, where
    ``T[i]`` is the remainder of ``i << 8`` (the table is computed from the polynomial, not stored).

    Parameters
    ----------
    data : bytes
        Header through last (stuffed) parameter.

    Returns
    -------
    int
        The CRC in ``0 .. 0xFFFF``; it is sent low byte first.

    Examples
    --------
    >>> hex(crc16(bytes.fromhex("FFFFFD00010300 01")))  # the e-manual's ping to ID 1 ends in 19 4E
    '0x4e19'
    """
    crc = 0
    for b in bytes(data):
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


# --------------------------------------------------------------------------------------------------- stuffing
def stuff(body: bytes) -> bytes:
    r"""Insert ``FD`` after every ``FF FF FD`` in ``body`` (instruction through last parameter).

    Matches are found in the unstuffed input and may overlap only as the input allows (``FF FF FF FD`` has one).
    """
    body = bytes(body)
    if _STUFF_PATTERN not in body:
        return body
    out = bytearray()
    for i, b in enumerate(body):
        out.append(b)
        if b == 0xFD and i >= 2 and body[i - 2] == 0xFF and body[i - 1] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    r"""Remove the ``FD`` that follows every ``FF FF FD`` in a stuffed ``body``: the inverse of :func:`stuff`.

    Raises ``PacketFormatError`` if a ``FF FF FD`` is followed by anything but ``FD`` (not a stuffed stream).
    """
    body = bytes(body)
    if _STUFF_PATTERN not in body:
        return body
    out = bytearray()
    i = 0
    while i < len(body):
        b = body[i]
        out.append(b)
        i += 1
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            if i >= len(body) or body[i] != 0xFD:
                raise PacketFormatError("byte stuffing violated: FF FF FD not followed by FD")
            i += 1
    return bytes(out)


# --------------------------------------------------------------------------------------------------- packets
def _check_id(dxl_id, name="dxl_id", allow_broadcast=True) -> int:
    if isinstance(dxl_id, bool) or not isinstance(dxl_id, int):
        raise TypeError(f"`{name}` must be an int, got {type(dxl_id).__name__}")
    if not (0 <= dxl_id <= MAX_ID or (allow_broadcast and dxl_id == BROADCAST_ID)):
        extra = " or 254 (broadcast)" if allow_broadcast else ""
        raise ValueError(f"`{name}` must be in 0..252{extra}, got {dxl_id}")
    return dxl_id


def _frame(dxl_id: int, body: bytes) -> bytes:
    body = stuff(body)
    length = len(body) + 2
    if length > 0xFFFF:
        raise ValueError(f"packet body too long: {len(body)} bytes")
    head = HEADER + bytes([dxl_id, length & 0xFF, length >> 8])
    crc = crc16(head + body)
    return head + body + bytes([crc & 0xFF, crc >> 8])


def instruction_packet(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    r"""Frame an instruction packet ``FF FF FD 00 | ID | LEN | INST | params | CRC`` (stuffed, LEN and CRC fixed).

    Parameters
    ----------
    dxl_id : int
        0..252, or 254 for broadcast.
    instruction : int
        An :class:`Instruction` code (0..255).
    params : bytes
        The unstuffed parameters.

    Returns
    -------
    bytes
        The packet as sent on the wire.
    """
    _check_id(dxl_id)
    if not 0 <= int(instruction) <= 0xFF:
        raise ValueError(f"`instruction` must be a byte, got {instruction}")
    return _frame(dxl_id, bytes([int(instruction)]) + bytes(params))


def status_packet(dxl_id: int, error: int = 0, params: bytes = b"") -> bytes:
    """Frame a status packet ``... | ID | LEN | 55 | ERROR | params | CRC`` as a servo sends it."""
    _check_id(dxl_id, allow_broadcast=False)
    if not 0 <= int(error) <= 0xFF:
        raise ValueError(f"`error` must be a byte, got {error}")
    return _frame(dxl_id, bytes([Instruction.STATUS, int(error)]) + bytes(params))


@dataclass(frozen=True)
class StatusPacket:
    """A parsed status packet: the replying ``dxl_id``, the raw ``error`` byte and unstuffed ``params``."""

    dxl_id: int
    error: int
    params: bytes

    @property
    def error_number(self) -> int:
        return self.error & 0x7F

    @property
    def alert(self) -> bool:
        return bool(self.error & 0x80)


def split_packet(buffer: bytes) -> tuple[int, int]:
    """Locate the first framed packet in ``buffer``: ``(start, end)`` with ``buffer[start:end]`` the packet.

    Returns ``(start, -1)`` when a header was found at ``start`` but the packet is incomplete, and
    ``(len(buffer) - k, -1)`` (keeping a possible partial header of ``k < 4`` bytes) when there is no header.
    A header with an impossible length (< 3) is skipped. The CRC is not checked here.
    """
    start = buffer.find(HEADER)
    while start >= 0:
        if len(buffer) - start < 7:
            return start, -1
        length = buffer[start + 5] | (buffer[start + 6] << 8)
        if length >= 3:
            end = start + 7 + length
            return (start, end) if end <= len(buffer) else (start, -1)
        start = buffer.find(HEADER, start + 1)
    keep = 0
    for k in (3, 2, 1):
        if len(buffer) >= k and buffer[-k:] == HEADER[:k]:
            keep = k
            break
    return len(buffer) - keep, -1


def parse_status(packet: bytes, *, raise_on_error: bool = True) -> StatusPacket:
    r"""Check and decode one complete status packet.

    Order of checks (e-manual, "Processing Order of Reception"): header, length, CRC over the stuffed bytes,
    then un-stuffing, then the instruction must be 0x55; finally the ERROR byte is decoded.

    Parameters
    ----------
    packet : bytes
        Exactly one packet, header to CRC.
    raise_on_error : bool
        Raise the :class:`DeviceError` subclass that names a non-zero ERROR byte (default). The alert bit alone
        raises :class:`HardwareAlertError`.

    Returns
    -------
    StatusPacket

    Raises
    ------
    PacketFormatError, PacketCRCError, DeviceError
    """
    packet = bytes(packet)
    if len(packet) < 11 or packet[:4] != HEADER:
        raise PacketFormatError(f"not a status packet (too short or bad header): {packet.hex(' ')}")
    length = packet[5] | (packet[6] << 8)
    if len(packet) != 7 + length:
        raise PacketFormatError(f"length field says {length} bytes follow, packet has {len(packet) - 7}")
    crc = crc16(packet[:-2])
    got = packet[-2] | (packet[-1] << 8)
    if crc != got:
        raise PacketCRCError(f"CRC mismatch: computed 0x{crc:04X}, received 0x{got:04X}")
    body = unstuff(packet[7:-2])
    if body[0] != Instruction.STATUS:
        raise PacketFormatError(f"instruction 0x{body[0]:02X} is not a status (0x55)")
    status = StatusPacket(dxl_id=packet[4], error=body[1], params=body[2:])
    if raise_on_error:
        exc = device_error(status.dxl_id, status.error)
        if exc is not None:
            raise exc
    return status


# --------------------------------------------------------------------------------------------------- builders
def _u16(v, name: str = "address", minimum: int = 0) -> bytes:
    """``v`` as two little-endian bytes, refusing non-integers and values outside ``minimum .. 0xFFFF`` by name."""
    return as_int(v, name, low=minimum, high=0xFFFF).to_bytes(2, "little")


def ping_packet(dxl_id: int) -> bytes:
    """PING (0x01): the servo answers with model number (2 bytes) and firmware version (1 byte)."""
    return instruction_packet(dxl_id, Instruction.PING)


def read_packet(dxl_id: int, address: int, length: int) -> bytes:
    """READ (0x02) ``length`` bytes from ``address``: params ``addr(2) | length(2)``."""
    return instruction_packet(dxl_id, Instruction.READ, _u16(address) + _u16(length, "length", 1))


def write_packet(dxl_id: int, address: int, data: bytes) -> bytes:
    """WRITE (0x03) ``data`` at ``address``: params ``addr(2) | data``."""
    return instruction_packet(dxl_id, Instruction.WRITE, _u16(address) + bytes(data))


def sync_read_packet(address: int, length: int, ids) -> bytes:
    """SYNC READ (0x82), broadcast: params ``addr(2) | length(2) | id_1 ... id_n``; replies come in that order."""
    ids = [_check_id(i, "ids", allow_broadcast=False) for i in ids]
    return instruction_packet(BROADCAST_ID, Instruction.SYNC_READ,
                              _u16(address) + _u16(length, "length", 1) + bytes(ids))


def sync_write_packet(address: int, length: int, data: dict) -> bytes:
    """SYNC WRITE (0x83), broadcast: params ``addr(2) | length(2) | (id | data[id] (length bytes))...``."""
    params = bytearray(_u16(address) + _u16(length, "length", 1))
    for dxl_id, chunk in data.items():
        _check_id(dxl_id, "data key", allow_broadcast=False)
        if len(chunk) != length:
            raise ValueError(f"sync write data for ID {dxl_id} must be {length} bytes, got {len(chunk)}")
        params += bytes([dxl_id]) + bytes(chunk)
    return instruction_packet(BROADCAST_ID, Instruction.SYNC_WRITE, bytes(params))


def bulk_read_packet(requests) -> bytes:
    """BULK READ (0x92), broadcast: params ``(id | addr(2) | length(2))...`` for ``requests = [(id, addr, len)]``."""
    params = bytearray()
    for dxl_id, address, length in requests:
        params += (bytes([_check_id(dxl_id, "requests id", allow_broadcast=False)]) + _u16(address)
                   + _u16(length, "length", 1))
    return instruction_packet(BROADCAST_ID, Instruction.BULK_READ, bytes(params))
