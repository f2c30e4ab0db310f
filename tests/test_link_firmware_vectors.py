"""The C firmware's codec and integer pattern geometry against the checked-in JSON vectors.

The firmware's portable core (link_proto.c, pattern.c, base.c) is compiled for the host and
called through ctypes, so the C reads the same vectors the Python tests read.
"""

from __future__ import annotations

import ctypes
import json

import pytest

from firmware_link.tools import gen_vectors
from firmware_link.patterns import PatternKind, SearchPattern
from firmware_link.errors import PatternError
from link_fixtures import need_host_lib

pytestmark = pytest.mark.firmware
VDIR = gen_vectors.VECTOR_DIR
PVEC = json.loads((VDIR / "protocol_vectors.json").read_text())
GVEC = json.loads((VDIR / "pattern_vectors.json").read_text())


class Pattern(ctypes.Structure):
    _fields_ = [
        ("kind", ctypes.c_uint8), ("spacing_mm", ctypes.c_uint16), ("legs", ctypes.c_uint8),
        ("speed_mm_s", ctypes.c_uint16), ("heading_mrad", ctypes.c_int16),
        ("area_length_mm", ctypes.c_uint32), ("area_width_mm", ctypes.c_uint32),
        ("n_legs", ctypes.c_uint8), ("ox_mm", ctypes.c_int32), ("oy_mm", ctypes.c_int32),
    ]


@pytest.fixture(scope="module")
def lib():
    so = need_host_lib()  # only cc: no avr-gcc or simavr needed
    return ctypes.CDLL(str(so))


def test_crc(lib):
    for v in PVEC["crc_vectors"]:
        data = bytes.fromhex(v["data_hex"])
        assert lib.link_crc16(data, len(data)) & 0xFFFF == v["crc"]


def test_cobs(lib):
    for v in PVEC["cobs_vectors"]:
        raw, enc = bytes.fromhex(v["raw_hex"]), bytes.fromhex(v["cobs_hex"])
        out = ctypes.create_string_buffer(len(raw) + len(raw) // 254 + 2)
        n = lib.link_cobs_encode(raw, len(raw), out)
        assert out.raw[:n] == enc
        back = ctypes.create_string_buffer(len(enc) + 1)
        assert lib.link_cobs_decode(enc, len(enc), back) == len(raw)
        assert back.raw[: len(raw)] == raw


def _decode(lib, frame: bytes):
    body = ctypes.create_string_buffer(64)
    blen = ctypes.c_uint8()
    rc = lib.link_decode_frame(frame[:-1], len(frame) - 1, body, ctypes.byref(blen))
    return rc, body.raw[: blen.value]


def test_frames(lib):
    for v in PVEC["frames"]:
        frame = bytes.fromhex(v["frame_hex"])
        rc, body = _decode(lib, frame)
        assert rc == 0, v["name"]
        assert body[0] == v["type_code"] and body[1] == v["seq"]
        assert body[2:].hex() == v["payload_hex"]
        out = ctypes.create_string_buffer(70)
        payload = bytes.fromhex(v["payload_hex"])
        n = lib.link_encode_frame(v["type_code"], v["seq"], payload, len(payload), out)
        assert out.raw[:n].hex() == v["frame_hex"]


def test_bad_frames(lib):
    codes = {"cobs": 1, "length": 2, "crc": 3}
    for v in PVEC["bad_frames"]:
        rc, _ = _decode(lib, bytes.fromhex(v["frame_hex"]))
        assert rc == codes[v["error"]], v["name"]


@pytest.mark.parametrize("case", GVEC["cases"], ids=lambda c: f"{c['kind']}-{c['spacing_mm']}-{c['legs']}")
def test_integer_waypoints_match_python_geometry(lib, case):
    p = Pattern(case["kind_code"], case["spacing_mm"], case["legs"], case["speed_mm_s"],
                case["start_heading_mrad"], case["area_length_mm"], case["area_width_mm"], 0,
                *case["origin_mm"])
    assert lib.pattern_init(ctypes.byref(p)) == 0
    assert p.n_legs == len(case["waypoints_mm"]) - 1
    tol = GVEC["tolerance_mm"]
    x, y = ctypes.c_int32(), ctypes.c_int32()
    for i, (wx, wy) in enumerate(case["waypoints_mm"]):
        lib.pattern_waypoint(ctypes.byref(p), i, ctypes.byref(x), ctypes.byref(y))
        assert abs(x.value - wx) <= tol and abs(y.value - wy) <= tol, (i, x.value, y.value, wx, wy)


@pytest.mark.parametrize(
    "kind,spacing,legs,speed,area",
    [(1, 1000, 0, 300, (0, 0)), (2, 1000, 19, 300, (0, 0)), (3, 2000, 0, 300, (10000, 1000)),
     (1, 5, 3, 300, (0, 0)), (2, 1000, 9, 5, (0, 0)), (9, 1000, 9, 300, (0, 0)),
     (3, 1000, 0, 300, (2_000_000, 5000)), (1, 1000, 4, 300, (0, 0)), (3, 1000, 3, 300, (5000, 5000))],
)
def test_c_validation_agrees_with_python(lib, kind, spacing, legs, speed, area):
    p = Pattern(kind, spacing, legs, speed, 0, area[0], area[1], 0, 0, 0)
    c_ok = lib.pattern_init(ctypes.byref(p)) == 0
    try:
        SearchPattern(kind, spacing / 1000, legs, speed / 1000, 0.0,
                      (area[0] / 1000, area[1] / 1000) if kind == PatternKind.PARALLEL_TRACK else None)
        py_ok = True
    except PatternError:
        py_ok = False
    assert c_ok == py_ok


def test_cordic_accuracy(lib):
    import math

    c, s = ctypes.c_int32(), ctypes.c_int32()
    worst = 0.0
    for k in range(-400, 401):
        a = k * 0.0157
        lib.cordic_cossin(ctypes.c_int32(round(a * 1e7)), ctypes.byref(c), ctypes.byref(s))
        worst = max(worst, abs(c.value / 2**28 - math.cos(a)), abs(s.value / 2**28 - math.sin(a)))
    assert worst < 1e-6  # <= 1 mm at 1 km
    lib.cordic_atan2.restype = ctypes.c_int32
    mag = ctypes.c_int32()
    for y, x in [(1, 1), (-5000, 3), (300000, -400000), (0, -7), (-1, -1000000)]:
        got = lib.cordic_atan2(y, x, ctypes.byref(mag)) / 1e7
        assert got == pytest.approx(math.atan2(y, x), abs=3e-7)
        assert mag.value == pytest.approx(math.hypot(x, y), abs=1.5)
