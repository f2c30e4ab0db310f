"""The wire protocol between host and base: COBS framing, CRC-16, and every message type.

This module is the executable form of ``PROTOCOL.md``: pure functions and value objects, no I/O.
A frame on the wire is ``COBS(body) + b"\\x00"`` with ``body = [type][seq][payload][crc16 LE]``;
:func:`encode_frame` builds one, :func:`decode_frame` checks one (raising a typed
:class:`~firmware_link.errors.FrameError`), and :class:`Decoder` is the resynchronising stream
parser: feed it any bytes, get back :class:`Frame` objects and :class:`DecodeErrorRecord` entries,
never an exception. :func:`parse_message` turns a frame into a typed message
(:class:`~firmware_link.errors.MessageError` if the type or payload is wrong).
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass, field, fields
from typing import ClassVar, Union

from .errors import CobsError, CrcError, FrameLengthError, PayloadError, UnknownTypeError

PROTOCOL_VERSION = 1
#: body = type(1) + seq(1) + payload(<= MAX_PAYLOAD) + crc(2)
MAX_PAYLOAD = 60
MIN_BODY = 4
MAX_BODY = MAX_PAYLOAD + 4
#: COBS adds one byte per 254 (so one here); plus the 0x00 delimiter
MAX_ENCODED = MAX_BODY + 1
DELIMITER = 0


# --------------------------------------------------------------------------- CRC and COBS


def _make_crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _make_crc_table()


def crc16(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor.

    ``crc16(b"123456789") == 0x29B1`` (the catalogue check value).
    """
    for b in bytes(data):
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]
    return crc


def cobs_encode(data: bytes | bytearray) -> bytes:
    """Consistent Overhead Byte Stuffing: the result contains no 0x00 byte (delimiter not added)."""
    out = bytearray([0])
    code_at = 0
    code = 1
    for b in data:
        if b == 0:
            out[code_at] = code
            code_at = len(out)
            out.append(0)
            code = 1
        else:
            out.append(b)
            code += 1
            if code == 0xFF:
                out[code_at] = code
                code_at = len(out)
                out.append(0)
                code = 1
    out[code_at] = code
    return bytes(out)


def cobs_decode(data: bytes | bytearray) -> bytes:
    """Inverse of :func:`cobs_encode` (input without the delimiter).

    Raises
    ------
    CobsError
        If the input contains 0x00 or a code byte runs past the end.
    """
    out = bytearray()
    i = 0
    n = len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise CobsError("zero byte inside a COBS frame")
        end = i + code
        if end > n:
            raise CobsError(f"COBS code {code} at offset {i} runs past the end ({n} bytes)")
        chunk = data[i + 1 : end]
        if 0 in chunk:
            raise CobsError("zero byte inside a COBS frame")
        out += chunk
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


# --------------------------------------------------------------------------- enums


class MsgType(enum.IntEnum):
    """Message type byte. Host-to-base types are below 0x80, base-to-host at or above."""

    HELLO = 0x01
    HEARTBEAT = 0x02
    ARM = 0x03
    STOP = 0x04
    GO = 0x05
    SEARCH = 0x06
    DRIVE = 0x07
    SET_PARAM = 0x08
    GET_PARAM = 0x09
    GET_STATUS = 0x0A
    SET_HEADING = 0x0B
    ACK = 0x80
    STATUS = 0x81
    BOOT = 0x82


class State(enum.IntEnum):
    """Base state machine (see PROTOCOL.md, "States")."""

    FAILSAFE = 0
    IDLE = 1
    DRIVING = 2
    SEARCHING = 3
    PAUSED = 4


class Result(enum.IntEnum):
    """Result code in an ACK."""

    OK = 0
    NOT_ARMED = 1
    NO_PATTERN = 2
    BAD_LENGTH = 3
    BAD_VALUE = 4
    UNKNOWN_TYPE = 5
    UNKNOWN_PARAM = 6
    BAD_VERSION = 7
    NOT_STOPPED = 8


class Fault(enum.IntFlag):
    """Fault bits in STATUS. Latched bits are cleared by ARM."""

    NONE = 0
    DEADMAN = 0x01  # latched: no valid frame within the deadman time
    TTL_EXPIRED = 0x02  # a DRIVE ran out (cleared by the next DRIVE, SEARCH or ARM)
    BOOT = 0x04  # latched: base has (re)booted and not been armed since
    LOW_BATTERY = 0x08
    RX_OVERFLOW = 0x10  # bytes were lost in the receive buffer
    PATTERN_DONE = 0x20  # the last pattern ran to its end


class Param(enum.IntEnum):
    """Parameter ids for SET_PARAM / GET_PARAM."""

    DEADMAN_MS = 1
    MAX_SPEED_MM_S = 2
    MAX_ANGULAR_MRAD_S = 3
    MAX_ACCEL_MM_S2 = 4
    STATUS_PERIOD_MS = 5
    MAX_TTL_MS = 6
    WHEEL_BASE_MM = 7


#: id -> (default, minimum, maximum); the C firmware has the same table (params.h)
PARAM_LIMITS: dict[Param, tuple[int, int, int]] = {
    Param.DEADMAN_MS: (400, 50, 5000),
    Param.MAX_SPEED_MM_S: (1000, 0, 3000),
    Param.MAX_ANGULAR_MRAD_S: (2000, 0, 6000),
    Param.MAX_ACCEL_MM_S2: (1500, 100, 10000),
    Param.STATUS_PERIOD_MS: (50, 50, 100),
    Param.MAX_TTL_MS: (1000, 50, 5000),
    Param.WHEEL_BASE_MM: (200, 50, 2000),
}


# --------------------------------------------------------------------------- messages


@dataclass(frozen=True)
class Message:
    """Base of all messages: ``TYPE`` and a ``struct`` format for the payload."""

    TYPE: ClassVar[MsgType]
    FMT: ClassVar[str] = "<"

    def payload(self) -> bytes:
        return struct.pack(self.FMT, *self._fields())

    def _fields(self) -> tuple:
        return tuple(int(getattr(self, f.name)) for f in fields(self))

    @classmethod
    def from_payload(cls, payload: bytes) -> "Message":
        size = struct.calcsize(cls.FMT)
        if len(payload) != size:
            raise PayloadError(
                f"{cls.TYPE.name} payload must be {size} bytes, got {len(payload)}"
            )
        return cls(*struct.unpack(cls.FMT, payload))


@dataclass(frozen=True)
class Hello(Message):
    TYPE: ClassVar[MsgType] = MsgType.HELLO
    FMT: ClassVar[str] = "<B"
    version: int = PROTOCOL_VERSION


@dataclass(frozen=True)
class Heartbeat(Message):
    TYPE: ClassVar[MsgType] = MsgType.HEARTBEAT


@dataclass(frozen=True)
class Arm(Message):
    TYPE: ClassVar[MsgType] = MsgType.ARM


@dataclass(frozen=True)
class Stop(Message):
    TYPE: ClassVar[MsgType] = MsgType.STOP


@dataclass(frozen=True)
class Go(Message):
    TYPE: ClassVar[MsgType] = MsgType.GO


@dataclass(frozen=True)
class GetStatus(Message):
    TYPE: ClassVar[MsgType] = MsgType.GET_STATUS


@dataclass(frozen=True)
class Search(Message):
    """Load a search pattern (executed on GO from the pose at the time SEARCH arrives)."""

    TYPE: ClassVar[MsgType] = MsgType.SEARCH
    FMT: ClassVar[str] = "<BHBHhII"
    kind: int
    spacing_mm: int
    legs: int
    speed_mm_s: int
    start_heading_mrad: int
    area_length_mm: int = 0
    area_width_mm: int = 0


@dataclass(frozen=True)
class Drive(Message):
    TYPE: ClassVar[MsgType] = MsgType.DRIVE
    FMT: ClassVar[str] = "<hhH"
    v_mm_s: int
    w_mrad_s: int
    ttl_ms: int


@dataclass(frozen=True)
class SetParam(Message):
    TYPE: ClassVar[MsgType] = MsgType.SET_PARAM
    FMT: ClassVar[str] = "<Bi"
    param: int
    value: int


@dataclass(frozen=True)
class GetParam(Message):
    TYPE: ClassVar[MsgType] = MsgType.GET_PARAM
    FMT: ClassVar[str] = "<B"
    param: int


@dataclass(frozen=True)
class SetHeading(Message):
    """Set the odometry's heading (only while the motors are stopped; the position is kept)."""

    TYPE: ClassVar[MsgType] = MsgType.SET_HEADING
    FMT: ClassVar[str] = "<h"
    heading_mrad: int


@dataclass(frozen=True)
class Ack(Message):
    """Reply to every host frame. ``value``: boot id for HELLO, the value for GET/SET_PARAM."""

    TYPE: ClassVar[MsgType] = MsgType.ACK
    FMT: ClassVar[str] = "<BBBBi"
    acked_seq: int
    acked_type: int
    result: int
    state: int
    value: int = 0

    def __post_init__(self) -> None:
        # Unknown codes stay plain ints so a newer base does not break an older host.
        for name, enum_cls in (("acked_type", MsgType), ("result", Result), ("state", State)):
            v = getattr(self, name)
            try:
                object.__setattr__(self, name, enum_cls(v))
            except ValueError:
                pass

    @property
    def ok(self) -> bool:
        return self.result == Result.OK


@dataclass(frozen=True)
class Status(Message):
    """Periodic base report (10-20 Hz) and the reply to GET_STATUS."""

    TYPE: ClassVar[MsgType] = MsgType.STATUS
    FMT: ClassVar[str] = "<BBHHiihhhBBiHII"
    state: int
    faults: int
    rx_frames: int
    crc_errors: int
    x_mm: int
    y_mm: int
    heading_mrad: int
    v_mm_s: int
    w_mrad_s: int
    leg: int
    legs: int
    along_mm: int
    battery_mv: int
    boot_id: int
    uptime_ms: int

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "state", State(self.state))
        except ValueError:
            pass
        object.__setattr__(self, "faults", Fault(self.faults & 0xFF))


@dataclass(frozen=True)
class Boot(Message):
    """Sent once by the base right after it starts (also answers the "did it reset?" question)."""

    TYPE: ClassVar[MsgType] = MsgType.BOOT
    FMT: ClassVar[str] = "<BIBB"
    version: int
    boot_id: int
    state: int
    reset_cause: int = 0


MESSAGE_TYPES: dict[int, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        Hello, Heartbeat, Arm, Stop, Go, Search, Drive, SetParam, GetParam, GetStatus,
        SetHeading, Ack, Status, Boot,
    )
}
AnyMessage = Union[
    Hello, Heartbeat, Arm, Stop, Go, Search, Drive, SetParam, GetParam, GetStatus, SetHeading,
    Ack, Status, Boot,
]


# --------------------------------------------------------------------------- frames


@dataclass(frozen=True)
class Frame:
    """A CRC-valid frame: type byte, sequence number and raw payload."""

    type: int
    seq: int
    payload: bytes

    def message(self) -> AnyMessage:
        return parse_message(self)


@dataclass(frozen=True)
class DecodeErrorRecord:
    """What the stream decoder found instead of a frame (``reason`` as in :class:`FrameError`)."""

    reason: str
    detail: str
    nbytes: int  # bytes discarded, delimiter excluded


def encode_body(msg_type: int, seq: int, payload: bytes = b"") -> bytes:
    if not 0 <= msg_type <= 0xFF or not 0 <= seq <= 0xFF:
        raise PayloadError(f"type {msg_type} and seq {seq} must be 0..255")
    if len(payload) > MAX_PAYLOAD:
        raise PayloadError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    head = bytes((msg_type, seq)) + payload
    return head + struct.pack("<H", crc16(head))


def encode_frame(msg: Message, seq: int) -> bytes:
    """The bytes to write for ``msg`` with sequence number ``seq`` (delimiter included).

    Raises
    ------
    PayloadError
        If a field does not fit its wire type.
    """
    try:
        payload = msg.payload()
    except struct.error as exc:
        raise PayloadError(f"{msg.TYPE.name}: {exc}") from exc
    return cobs_encode(encode_body(msg.TYPE, seq, payload)) + b"\x00"


def decode_frame(data: bytes | bytearray) -> Frame:
    """Check one frame (with or without its trailing delimiter) and return it.

    Raises
    ------
    CobsError, FrameLengthError, CrcError
    """
    if data and data[-1] == 0:
        data = data[:-1]
    if len(data) > MAX_ENCODED:
        raise FrameLengthError(f"encoded frame of {len(data)} bytes exceeds {MAX_ENCODED}")
    body = cobs_decode(data)
    if len(body) < MIN_BODY:
        raise FrameLengthError(f"frame body of {len(body)} bytes is shorter than {MIN_BODY}")
    if len(body) > MAX_BODY:
        raise FrameLengthError(f"frame body of {len(body)} bytes exceeds {MAX_BODY}")
    want = struct.unpack_from("<H", body, len(body) - 2)[0]
    got = crc16(body[:-2])
    if want != got:
        raise CrcError(f"CRC mismatch: frame says {want:#06x}, body gives {got:#06x}")
    return Frame(body[0], body[1], bytes(body[2:-2]))


def parse_message(frame: Frame) -> AnyMessage:
    """Typed message for a CRC-valid frame.

    Raises
    ------
    UnknownTypeError
        The type byte is not defined.
    PayloadError
        The payload length does not match the type.
    """
    cls = MESSAGE_TYPES.get(frame.type)
    if cls is None:
        raise UnknownTypeError(f"unknown message type {frame.type:#04x}")
    return cls.from_payload(frame.payload)  # type: ignore[return-value]


@dataclass
class Decoder:
    """Resynchronising stream decoder: bytes in, frames and error records out, no I/O.

    Everything up to a 0x00 is one candidate frame; a broken one becomes a
    :class:`DecodeErrorRecord` and decoding resumes after the next delimiter, so one corrupt
    byte costs at most the frame it hit and the one after it. Runs of delimiters (empty
    frames) are ignored, which lets a sender flush the receiver with a leading 0x00.
    """

    max_encoded: int = MAX_ENCODED
    _buf: bytearray = field(default_factory=bytearray)
    _overflow: int = 0
    frames: int = 0
    errors: int = 0

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame | DecodeErrorRecord]:
        out: list[Frame | DecodeErrorRecord] = []
        data = bytes(data)
        start = 0
        while True:
            z = data.find(b"\x00", start)
            chunk = data[start:] if z < 0 else data[start:z]
            room = self.max_encoded - len(self._buf)
            if len(chunk) > room:
                self._overflow += len(chunk) - max(room, 0)
                chunk = chunk[: max(room, 0)]
            self._buf += chunk
            if z < 0:
                break
            start = z + 1
            out_item = self._finish()
            if out_item is not None:
                out.append(out_item)
        return out

    def _finish(self) -> Frame | DecodeErrorRecord | None:
        buf, over = self._buf, self._overflow
        self._buf = bytearray()
        self._overflow = 0
        if not buf and not over:
            return None
        if over:
            self.errors += 1
            return DecodeErrorRecord(
                "length", f"no delimiter within {self.max_encoded} bytes", len(buf) + over
            )
        try:
            frame = decode_frame(buf)
        except (CobsError, FrameLengthError, CrcError) as exc:
            self.errors += 1
            return DecodeErrorRecord(exc.reason, str(exc), len(buf))
        self.frames += 1
        return frame

    def reset(self) -> None:
        """Drop any partial frame (e.g. after reopening the port)."""
        self._buf = bytearray()
        self._overflow = 0
