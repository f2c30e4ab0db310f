"""Write the machine-readable test vectors (``vectors/*.json``) that the Python and C tests read.

``python -m firmware_link.tools.gen_vectors`` regenerates them from :mod:`firmware_link.protocol` and
:mod:`firmware_link.patterns`; the tests check the checked-in files still match, so a change to
the wire format or the geometry shows up as a diff to review rather than passing silently.
"""

from __future__ import annotations

import json
import sys
from dataclasses import fields
from pathlib import Path

from .. import protocol as P
from ..patterns import PatternKind, SearchPattern, waypoints

#: ``firmware_link/vectors/``, beside the package's code (the C tests read it there too)
VECTOR_DIR = Path(__file__).parent.parent / "vectors"


def _fields(msg: P.Message) -> dict:
    return {f.name: int(getattr(msg, f.name)) for f in fields(msg)}


def protocol_vectors() -> dict:
    msgs: list[tuple[str, P.Message, int]] = [
        ("hello", P.Hello(P.PROTOCOL_VERSION), 0),
        ("heartbeat", P.Heartbeat(), 1),
        ("arm", P.Arm(), 2),
        ("stop", P.Stop(), 3),
        ("stop_seq_255", P.Stop(), 255),
        ("stop_seq_0", P.Stop(), 0),
        ("go", P.Go(), 4),
        ("search_square", P.Search(1, 1000, 8, 300, 0, 0, 0), 5),
        ("search_sector", P.Search(2, 2500, 9, 250, -1571, 0, 0), 6),
        ("search_parallel", P.Search(3, 1000, 0, 400, 785, 20000, 6000), 7),
        ("drive", P.Drive(250, -500, 300), 8),
        ("drive_reverse", P.Drive(-32768, 32767, 65535), 9),
        ("set_param_deadman", P.SetParam(int(P.Param.DEADMAN_MS), 300), 10),
        ("set_param_negative", P.SetParam(0x7F, -1), 11),
        ("get_param", P.GetParam(int(P.Param.MAX_SPEED_MM_S)), 12),
        ("get_status", P.GetStatus(), 13),
        ("set_heading", P.SetHeading(-1571), 14),
        ("set_heading_max", P.SetHeading(3142), 15),
        ("ack_ok", P.Ack(3, P.MsgType.STOP, P.Result.OK, P.State.IDLE, 0), 0),
        ("ack_not_armed", P.Ack(8, P.MsgType.DRIVE, P.Result.NOT_ARMED, P.State.FAILSAFE, 0), 1),
        ("ack_hello", P.Ack(0, P.MsgType.HELLO, P.Result.OK, P.State.FAILSAFE, -559038737), 2),
        ("status", P.Status(3, 0x20, 1234, 7, -1500, 250000, 3141, 300, -200, 4, 9, 812,
                            7400, 0xDEADBEEF, 123456), 3),
        ("boot", P.Boot(1, 0x01020304, 0, 1), 0),
    ]
    good = []
    for name, msg, seq in msgs:
        frame = P.encode_frame(msg, seq)
        good.append({
            "name": name, "type": msg.TYPE.name, "type_code": int(msg.TYPE), "seq": seq,
            "fields": _fields(msg), "payload_hex": msg.payload().hex(), "frame_hex": frame.hex(),
        })
    stop = P.encode_frame(P.Stop(), 3)
    body = P.cobs_decode(stop[:-1])
    bad_crc = bytearray(body)
    bad_crc[-1] ^= 0x01
    flipped = bytearray(stop)
    flipped[2] ^= 0x10
    # CRC-valid frames the *message* layer must reject (the base answers them with an ACK code).
    unknown = P.cobs_encode(P.encode_body(0x42, 14, b"")) + b"\x00"
    short_drive = P.cobs_encode(P.encode_body(P.MsgType.DRIVE, 15, b"\x01\x02")) + b"\x00"
    bad = [
        {"name": "crc_flipped", "frame_hex": (P.cobs_encode(bytes(bad_crc)) + b"\x00").hex(),
         "error": "crc"},
        {"name": "bit_flip_in_type", "frame_hex": bytes(flipped).hex(), "error": "crc"},
        {"name": "too_short", "frame_hex": (P.cobs_encode(b"\x04\x03\x00") + b"\x00").hex(),
         "error": "length"},
        {"name": "cobs_overrun", "frame_hex": "0504030000", "error": "cobs"},
        {"name": "too_long", "frame_hex": ("ff" + "11" * 200 + "00"), "error": "length"},
    ]
    bad_messages = [
        {"name": "unknown_type", "frame_hex": unknown.hex(), "error": "unknown_type",
         "ack_result": "UNKNOWN_TYPE"},
        {"name": "drive_short_payload", "frame_hex": short_drive.hex(), "error": "payload",
         "ack_result": "BAD_LENGTH"},
    ]
    cobs = [
        {"raw_hex": r.hex(), "cobs_hex": P.cobs_encode(r).hex()}
        for r in (b"", b"\x00", b"\x00\x00", b"\x11\x22\x00\x33", b"\x11\x22\x33\x44",
                  bytes(range(1, 255)), bytes(range(1, 256)), bytes(range(0, 256)))
    ]
    crc = [{"data_hex": d.hex(), "crc": P.crc16(d)}
           for d in (b"123456789", b"", b"\x00", b"\xff" * 8, bytes(range(64)))]
    return {
        "format": "stereotrav-link-vectors", "version": P.PROTOCOL_VERSION,
        "crc": "CRC-16/CCITT-FALSE poly=0x1021 init=0xFFFF refin=false refout=false xorout=0",
        "crc_vectors": crc, "cobs_vectors": cobs, "frames": good,
        "bad_frames": bad, "bad_messages": bad_messages,
        "enums": {
            "MsgType": {m.name: int(m) for m in P.MsgType},
            "State": {m.name: int(m) for m in P.State},
            "Result": {m.name: int(m) for m in P.Result},
            "Fault": {m.name: int(m) for m in P.Fault if m.name != "NONE"},
            "Param": {m.name: int(m) for m in P.Param},
        },
        "params": {p.name: list(v) for p, v in P.PARAM_LIMITS.items()},
    }


#: Patterns whose parameters are exact on the wire (mm, mrad), so the base gets the same numbers.
PATTERN_CASES = [
    (PatternKind.EXPANDING_SQUARE, 1000, 12, 300, 0, 0, 0, (0, 0)),
    (PatternKind.EXPANDING_SQUARE, 1500, 20, 300, 785, 0, 0, (1234, -567)),
    (PatternKind.EXPANDING_SQUARE, 2000, 9, 500, -2356, 0, 0, (-100000, 250000)),
    (PatternKind.EXPANDING_SQUARE, 777, 31, 300, 3141, 0, 0, (0, 0)),
    (PatternKind.SECTOR, 3000, 9, 300, 0, 0, 0, (0, 0)),
    (PatternKind.SECTOR, 2500, 18, 300, 1571, 0, 0, (5000, 5000)),
    (PatternKind.SECTOR, 60000, 0, 300, -3000, 0, 0, (0, 0)),
    (PatternKind.SECTOR, 10000, 13, 300, 100, 0, 0, (-3000, 20)),
    (PatternKind.PARALLEL_TRACK, 1000, 0, 400, 0, 10000, 5000, (0, 0)),
    (PatternKind.PARALLEL_TRACK, 2000, 0, 400, 2000, 50000, 21000, (300, -300)),
    (PatternKind.PARALLEL_TRACK, 1500, 5, 400, -1000, 8000, 9000, (0, 0)),
    (PatternKind.PARALLEL_TRACK, 5000, 0, 400, 600, 1000000, 60000, (0, 0)),
]


def pattern_vectors() -> dict:
    cases = []
    for kind, sp, legs, speed, hd, alen, awid, origin in PATTERN_CASES:
        area = (alen / 1000, awid / 1000) if kind == PatternKind.PARALLEL_TRACK else None
        pat = SearchPattern(kind, sp / 1000, legs, speed / 1000, hd / 1000, area)
        pts = waypoints(pat, (origin[0] / 1000, origin[1] / 1000))
        cases.append({
            "kind": kind.name, "kind_code": int(kind), "spacing_mm": sp, "legs": legs,
            "speed_mm_s": speed, "start_heading_mrad": hd, "area_length_mm": alen,
            "area_width_mm": awid, "origin_mm": list(origin),
            "waypoints_mm": [[round(x * 1000), round(y * 1000)] for x, y in pts],
        })
    return {
        "format": "stereotrav-pattern-vectors", "version": 1,
        "frame": "odometry, x forward, y left, heading CCW from +x; mm",
        "tolerance_mm": 2, "cases": cases,
    }


def render() -> dict[str, str]:
    def dump(obj: dict) -> str:
        return json.dumps(obj, indent=1, sort_keys=False) + "\n"

    return {"protocol_vectors.json": dump(protocol_vectors()),
            "pattern_vectors.json": dump(pattern_vectors())}


def main(argv: list[str] | None = None) -> int:
    for name, text in render().items():
        (VECTOR_DIR / name).write_text(text)
        print(f"wrote {VECTOR_DIR / name}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
