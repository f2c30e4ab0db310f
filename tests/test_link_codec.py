"""Codec tests: the checked-in vectors, round trips, and fuzzing of the stream decoder."""

from __future__ import annotations

import json
import random
import struct
from dataclasses import fields

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_link.tools import gen_vectors
from firmware_link import protocol as P
from firmware_link.errors import (
    CobsError, CrcError, FrameError, FrameLengthError, LinkError, MessageError, PayloadError,
)

VEC = json.loads((gen_vectors.VECTOR_DIR / "protocol_vectors.json").read_text())


def test_vectors_file_is_current():
    """A change to the wire format must show up as a diff of the vectors, not pass silently."""
    assert json.loads(gen_vectors.render()["protocol_vectors.json"]) == VEC


def test_crc_catalogue_check_value():
    assert P.crc16(b"123456789") == 0x29B1
    for v in VEC["crc_vectors"]:
        assert P.crc16(bytes.fromhex(v["data_hex"])) == v["crc"]


@pytest.mark.parametrize("v", VEC["cobs_vectors"], ids=lambda v: v["raw_hex"][:12] or "empty")
def test_cobs_vectors(v):
    raw, enc = bytes.fromhex(v["raw_hex"]), bytes.fromhex(v["cobs_hex"])
    assert P.cobs_encode(raw) == enc
    assert 0 not in enc
    assert P.cobs_decode(enc) == raw


@pytest.mark.parametrize("v", VEC["frames"], ids=lambda v: v["name"])
def test_frame_vectors_decode_to_their_meaning(v):
    frame = P.decode_frame(bytes.fromhex(v["frame_hex"]))
    assert (frame.type, frame.seq) == (v["type_code"], v["seq"])
    msg = frame.message()
    assert msg.TYPE.name == v["type"]
    assert {f.name: int(getattr(msg, f.name)) for f in fields(msg)} == v["fields"]
    assert P.encode_frame(msg, v["seq"]).hex() == v["frame_hex"]


@pytest.mark.parametrize("v", VEC["bad_frames"], ids=lambda v: v["name"])
def test_bad_frame_vectors_raise_typed_errors(v):
    with pytest.raises(FrameError) as info:
        P.decode_frame(bytes.fromhex(v["frame_hex"]))
    assert info.value.reason == v["error"]
    recs = P.Decoder().feed(bytes.fromhex(v["frame_hex"]))
    assert [r.reason for r in recs] == [v["error"]]


@pytest.mark.parametrize("v", VEC["bad_messages"], ids=lambda v: v["name"])
def test_bad_message_vectors(v):
    frame = P.decode_frame(bytes.fromhex(v["frame_hex"]))  # CRC is fine ...
    with pytest.raises(MessageError) as info:  # ... the message is not
        frame.message()
    assert info.value.reason == v["error"]


def test_field_overflow_is_a_payload_error():
    with pytest.raises(PayloadError):
        P.encode_frame(P.Drive(40000, 0, 100), 0)
    with pytest.raises(PayloadError):
        P.encode_body(1, 256)


# ------------------------------------------------------------------ property tests

u8, i16, u16 = st.integers(0, 255), st.integers(-32768, 32767), st.integers(0, 65535)
i32, u32 = st.integers(-(2**31), 2**31 - 1), st.integers(0, 2**32 - 1)
_STRATS = {"B": u8, "h": i16, "H": u16, "i": i32, "I": u32}


def _message_strategy():
    def for_cls(cls):
        codes = cls.FMT.lstrip("<")
        return st.tuples(*[_STRATS[c] for c in codes]).map(lambda t: cls(*t)) if codes else st.just(cls())

    return st.one_of(*[for_cls(c) for c in P.MESSAGE_TYPES.values()])


@settings(max_examples=400, deadline=None)
@given(msg=_message_strategy(), seq=u8)
def test_every_message_round_trips(msg, seq):
    wire = P.encode_frame(msg, seq)
    assert wire[-1] == 0 and 0 not in wire[:-1]
    assert len(wire) <= P.MAX_ENCODED + 1
    frame = P.decode_frame(wire)
    assert frame.seq == seq
    assert frame.message() == msg


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=600))
def test_cobs_round_trip_any_bytes(data):
    enc = P.cobs_encode(data)
    assert 0 not in enc
    assert P.cobs_decode(enc) == data


@settings(max_examples=300, deadline=None)
@given(msgs=st.lists(st.tuples(_message_strategy(), u8), max_size=8),
       splits=st.lists(st.integers(0, 400), max_size=10))
def test_decoder_reassembles_any_chunking(msgs, splits):
    stream = b"".join(P.encode_frame(m, s) for m, s in msgs)
    cuts = sorted({min(c, len(stream)) for c in splits})
    d = P.Decoder()
    got = []
    prev = 0
    for c in [*cuts, len(stream)]:
        got += d.feed(stream[prev:c])
        prev = c
    assert [(f.seq, f.message()) for f in got] == [(s, m) for m, s in msgs]


@settings(max_examples=200, deadline=None)
@given(garbage=st.binary(max_size=300), msg=_message_strategy(), seq=u8)
def test_decoder_resyncs_after_garbage(garbage, msg, seq):
    """Garbage, then one delimiter, then a frame: the frame always comes through intact."""
    d = P.Decoder()
    items = d.feed(garbage + b"\x00" + P.encode_frame(msg, seq))
    frames = [i for i in items if isinstance(i, P.Frame)]
    assert frames and frames[-1].message() == msg and frames[-1].seq == seq


def _fuzz_stream(rng: np.random.Generator, nbytes: int, zero_rate: float) -> bytes:
    data = rng.integers(1, 256, nbytes, dtype=np.uint8)
    data[rng.random(nbytes) < zero_rate] = 0
    return data.tobytes()


@pytest.mark.parametrize("seed,zero_rate,chunks", [(1, 1 / 256, 10), (2, 1 / 40, 7), (3, 1 / 8, 3)])
def test_random_stream_yields_no_message(seed, zero_rate, chunks):
    """10 MB of random bytes over the three cases (more with the other fuzz tests), with
    delimiters from rare to dense: typed records only, and no *message* (CRC-valid, known
    type, exact payload length) that nobody sent."""
    rng = np.random.default_rng(seed)
    d = P.Decoder()
    crc_valid = 0
    for _ in range(chunks):
        chunk = _fuzz_stream(rng, 500_000, zero_rate)
        for item in d.feed(chunk):
            if isinstance(item, P.Frame):
                crc_valid += 1
                with pytest.raises(MessageError):
                    item.message()
            else:
                assert item.reason in {"cobs", "length", "crc"}
    assert d.errors > 1000  # the stream really was full of candidate frames
    # Expected CRC-valid garbage frames: candidates x 2^-16; allow a generous bound.
    assert crc_valid <= max(3, d.errors // 2000)


def test_random_single_frames_raise_only_typed_errors():
    rng = random.Random(7)
    n_ok = 0
    for _ in range(20_000):
        blob = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 80)))
        try:
            P.decode_frame(blob)
            n_ok += 1
        except (CobsError, FrameLengthError, CrcError):
            pass
        except LinkError as exc:  # pragma: no cover - would be a wrong error class
            pytest.fail(f"unexpected error class {type(exc).__name__}")
    assert n_ok <= 3


def test_interleaved_frames_and_noise_never_invent_a_message():
    """Real frames separated by noise bursts: every message decoded was sent, and every frame
    whose preceding noise ended in a delimiter is recovered."""
    rng = np.random.default_rng(11)
    sent, stream, expect = set(), bytearray(), 0
    for i in range(3000):
        noise = _fuzz_stream(rng, int(rng.integers(0, 60)), 1 / 30)
        msg = P.Drive(int(rng.integers(-2000, 2000)), int(rng.integers(-3000, 3000)), 100 + i % 200)
        seq = i & 0xFF
        sent.add((seq, msg))
        stream += noise + b"\x00" + P.encode_frame(msg, seq)
        expect += 1
    got = []
    for item in P.Decoder().feed(bytes(stream)):
        if isinstance(item, P.Frame):
            try:
                got.append((item.seq, item.message()))
            except MessageError:
                continue
    assert set(got) <= sent
    assert len(got) == expect


def test_overlong_input_is_bounded():
    d = P.Decoder()
    recs = d.feed(b"\x05" * 10_000 + b"\x00" + P.encode_frame(P.Stop(), 9))
    assert recs[0].reason == "length" and recs[0].nbytes == 10_000
    assert isinstance(recs[1], P.Frame) and recs[1].type == P.MsgType.STOP
    assert len(d._buf) == 0


def test_struct_sizes_match_spec():
    sizes = {c.TYPE.name: struct.calcsize(c.FMT) for c in P.MESSAGE_TYPES.values()}
    assert sizes["SEARCH"] == 16 and sizes["ACK"] == 8 and sizes["STATUS"] == 36
    assert max(sizes.values()) <= P.MAX_PAYLOAD
