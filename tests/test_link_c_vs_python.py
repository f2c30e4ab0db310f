"""Differential test: the C base core (compiled for the host) and the Python BaseCore, fed the
same random command scripts at the same 1 ms ticks, must answer with the same ACKs and report
the same states, faults and pattern progress."""

from __future__ import annotations

import ctypes

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_link import protocol as P
from firmware_link.drivetrain import KinematicDiffDrive
from firmware_link.simbase import BaseCore
from link_fixtures import need_host_lib

pytestmark = pytest.mark.firmware


@pytest.fixture(scope="module")
def clib():
    so = need_host_lib()  # only cc: no avr-gcc or simavr needed
    lib = ctypes.CDLL(str(so))
    lib.host_base_size.restype = ctypes.c_size_t
    lib.host_take_output.restype = ctypes.c_size_t
    return lib


class CBase:
    def __init__(self, lib, boot_id: int) -> None:
        self.lib = lib
        self.mem = ctypes.create_string_buffer(lib.host_base_size())
        lib.host_take_output(ctypes.create_string_buffer(8192), 8192)
        lib.base_init(self.mem, ctypes.c_uint32(boot_id), ctypes.c_uint8(1), ctypes.c_uint32(0))

    def _out(self) -> bytes:
        buf = ctypes.create_string_buffer(8192)
        n = self.lib.host_take_output(buf, 8192)
        return buf.raw[:n]

    def receive(self, data: bytes, now_ms: int) -> bytes:
        for b in data:
            self.lib.base_rx_byte(self.mem, ctypes.c_uint8(b), ctypes.c_uint32(now_ms))
        return self._out()

    def tick(self, now_ms: int) -> bytes:
        self.lib.base_tick(self.mem, ctypes.c_uint32(now_ms))
        return self._out()


_cmd = st.one_of(
    st.just(P.Arm()), st.just(P.Stop()), st.just(P.Go()), st.just(P.Heartbeat()),
    st.just(P.GetStatus()), st.builds(P.Hello, st.sampled_from([1, 2])),
    st.builds(P.Drive, st.integers(-4000, 4000), st.integers(-7000, 7000),
              st.sampled_from([0, 30, 120, 400, 6000])),
    st.builds(P.Search, st.sampled_from([0, 1, 2, 3, 4]), st.sampled_from([5, 3000, 9000]),
              st.sampled_from([0, 4, 9, 19]), st.sampled_from([5, 300, 2000]),
              st.integers(-3200, 3200), st.sampled_from([0, 20000]), st.sampled_from([0, 9000])),
    st.builds(P.SetParam, st.integers(0, 8), st.sampled_from([-1, 60, 150, 400, 1200, 9999])),
    st.builds(P.GetParam, st.integers(0, 8)),
    st.builds(P.SetHeading, st.sampled_from([-32768, -3143, -3142, -1571, 0, 785, 3142, 3143])),
)
# (gap before the command in ms, command, repeat it as a retry?)
_script = st.lists(st.tuples(st.integers(0, 600), _cmd, st.booleans()), min_size=1, max_size=12)


def _parse(data: bytes):
    return [f.message() for f in P.Decoder().feed(data) if isinstance(f, P.Frame)]


@settings(max_examples=40, deadline=None)
@given(script=_script)
def test_same_answers(clib, script):
    boot = 0x1234ABCD
    c = CBase(clib, boot)
    py = BaseCore(KinematicDiffDrive(), boot_id=boot, now=0.0)
    out_c, out_py = [], []
    now = 0
    seq = 0
    for gap, msg, retry in script:
        for _ in range(gap):
            now += 1
            out_c += _parse(c.tick(now))
            out_py += _parse(b"".join(py.tick(now / 1000)))
        seq = (seq + 1) & 0xFF
        frame = P.encode_frame(msg, seq)
        for _ in range(2 if retry else 1):
            out_c += _parse(c.receive(frame, now))
            out_py += _parse(b"".join(py.receive(frame, now / 1000)))
    for _ in range(100):
        now += 1
        out_c += _parse(c.tick(now))
        out_py += _parse(b"".join(py.tick(now / 1000)))
    acks_c = [m for m in out_c if isinstance(m, P.Ack)]
    acks_py = [m for m in out_py if isinstance(m, P.Ack)]
    assert acks_c == acks_py
    st_c = [(s.state, s.faults, s.leg, s.legs, s.rx_frames, s.crc_errors)
            for s in out_c if isinstance(s, P.Status)]
    st_py = [(s.state, s.faults, s.leg, s.legs, s.rx_frames, s.crc_errors)
             for s in out_py if isinstance(s, P.Status)]
    assert st_c == st_py
    pos_c = [(s.x_mm, s.y_mm) for s in out_c if isinstance(s, P.Status)]
    pos_py = [(s.x_mm, s.y_mm) for s in out_py if isinstance(s, P.Status)]
    for (xc, yc), (xp, yp) in zip(pos_c, pos_py):
        assert abs(xc - xp) <= 60 and abs(yc - yp) <= 60  # 10 ms vs 1 ms integration


@pytest.mark.parametrize("zero_rate", [1 / 200, 1 / 20])
def test_c_decoder_fuzz_agrees_with_python(clib, zero_rate):
    """Random bytes into the C base: it never crashes, answers exactly the CRC-valid frames the
    Python decoder finds in the same stream, and counts exactly the frames it rejects."""
    import numpy as np

    rng = np.random.default_rng(int(1 / zero_rate))
    data = rng.integers(1, 256, 1_000_000, dtype=np.uint8)
    data[rng.random(data.size) < zero_rate] = 0
    stream = data.tobytes()
    c = CBase(clib, 1)
    clib.host_crc_errors.restype = ctypes.c_uint16
    clib.host_rx_frames.restype = ctypes.c_uint16
    out = b""
    for i in range(0, len(stream), 4096):
        chunk = stream[i:i + 4096]
        clib.host_feed(c.mem, chunk, len(chunk), ctypes.c_uint32(0))
        out += c._out()
    items = P.Decoder().feed(stream)
    py_valid = sum(isinstance(x, P.Frame) for x in items)
    py_errors = len(items) - py_valid
    acks = [m for m in _parse(out) if isinstance(m, P.Ack)]
    assert py_errors > 1000
    assert clib.host_crc_errors(c.mem) == py_errors & 0xFFFF
    assert clib.host_rx_frames(c.mem) == py_valid
    assert len(acks) == py_valid  # every ACK answers a CRC-valid frame, nothing else
