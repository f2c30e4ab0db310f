"""MCAP recording: record then replay bit-exactly, Foxglove-readable schemas, damage, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception import disparity as fmt
from perception.calibration import StereoCalibration
from perception.camera import EndOfStream, Frame, open_camera
from perception.camera.mcap_io import McapRecorder, epoch_of, record
from perception.errors import CameraError, FrameError
from robot.cli import main

DATA = Path(__file__).parent / "data" / "oakd-indoor-replay"
CALIB = StereoCalibration(f=441.25, cx=320.0, cy=200.0, baseline=0.075, width=64, height=40, doffs=0.5)


def _frames(n: int) -> list[Frame]:
    """Frames with everything a device can send: colour and int16 disparity with INVALID."""
    rng = np.random.default_rng(7)
    out = []
    for i in range(n):
        disp = rng.integers(-200, 1500, (40, 64)).astype(np.int16)
        disp[rng.random((40, 64)) < 0.2] = fmt.INVALID
        out.append(Frame(
            left=rng.integers(0, 256, (40, 64), dtype=np.uint8),
            right=rng.integers(0, 256, (40, 64), dtype=np.uint8),
            seq=10 + 2 * i,  # gaps are part of what is recorded
            device_time=100.0 + i / 30,
            host_time=5.0 + i,
            color=rng.integers(0, 256, (40, 64, 3), dtype=np.uint8),
            disparity=disp,
            meta={"name": f"f{i}", "exposure_us": 1000 + i},
        ))
    return out


def test_record_then_replay_bit_exact_with_colour_and_disparity(tmp_path: Path) -> None:
    src = _frames(4)
    path = tmp_path / "r.mcap"
    with McapRecorder(path, CALIB, camera_url="test://") as rec:
        for f in src:
            rec.write(f)
    with open_camera(f"replay://{path}") as cam:
        assert cam.camera_info.calibration.to_dict() == CALIB.to_dict()
        assert cam.camera_info.extra["recorded_from"] == "test://"
        got = list(cam)
        # the recorded gaps (seq 10, 12, 14, 16) are reported on replay as on the live camera
        assert cam.frames_dropped == 3
    assert len(got) == 4
    for a, b in zip(src, got, strict=True):
        for name in ("left", "right", "color", "disparity"):
            x, y = getattr(a, name), getattr(b, name)
            assert x.dtype == y.dtype and np.array_equal(x, y), name
        assert (a.seq, a.device_time) == (b.seq, b.device_time)
        assert b.meta["name"] == a.meta["name"] and b.meta["recorded_host_time"] == a.host_time


def test_recording_of_real_pairs_replays_identically(tmp_path: Path) -> None:
    path = tmp_path / "oak.mcap"
    with open_camera(f"replay://{DATA}") as cam:
        assert record(cam, path) == 3
    direct = list(open_camera(f"replay://{DATA}"))
    with open_camera(f"replay://{path}?start=1") as cam:
        replayed = list(cam)
    assert [f.seq for f in replayed] == [1, 2]
    for a, b in zip(direct[1:], replayed, strict=True):
        assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
        assert b.color is None and b.disparity is None
    with open_camera(f"replay://{path}?loop=1") as cam:
        seqs = [cam.read().seq for _ in range(7)]
    assert seqs == [0, 1, 2, 3, 4, 5, 6]


def test_channels_decode_with_only_the_schemas_in_the_file(tmp_path: Path) -> None:
    """What Foxglove does: build the protobuf types from the file's FileDescriptorSet."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.reader import make_reader

    src = _frames(1)[0]
    path = tmp_path / "r.mcap"
    with McapRecorder(path, CALIB) as rec:
        rec.write(src)
    seen = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages():
            if schema.encoding == "protobuf":
                fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
                pool = descriptor_pool.DescriptorPool()
                for fd in fds.file:
                    pool.Add(fd)
                cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
                seen[channel.topic] = (schema.name, cls.FromString(message.data))
            else:
                assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
                seen[channel.topic] = (schema.name, json.loads(message.data))
        summary = reader.get_summary()
    name, left = seen["/stereo/left/image"]
    assert name == "foxglove.CompressedImage" and left.format == "png"
    assert np.array_equal(cv2.imdecode(np.frombuffer(left.data, np.uint8), cv2.IMREAD_UNCHANGED), src.left)
    # the capture time on the Unix epoch (Frame.host_time is monotonic), not 0 or device time
    t = left.timestamp.seconds + left.timestamp.nanos * 1e-9
    assert t == pytest.approx(epoch_of(src.host_time), abs=1e-6) and t > 1.6e9
    name, cal = seen["/stereo/right/calibration"]
    assert name == "foxglove.CameraCalibration" and (cal.width, cal.height) == (64, 40)
    assert cal.P[3] == pytest.approx(-CALIB.f * CALIB.baseline)
    assert cal.K[2] == pytest.approx(CALIB.cx + CALIB.doffs)
    assert seen["/stereo/frame"][1]["seq"] == 10
    assert {c.topic for c in summary.channels.values()} >= {"/stereo/color/image", "/stereo/disparity"}


def test_truncated_recording_delivers_what_it_has_then_a_typed_error(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    src = _frames(6)
    with McapRecorder(path, CALIB, chunk_size=4096) as rec:
        for f in src:
            rec.write(f)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])  # as if the recorder was killed
    with open_camera(f"replay://{cut}") as cam:
        got = []
        with pytest.raises(FrameError, match="damaged|ends inside"):
            while True:
                got.append(cam.read(timeout=2.0))
        with pytest.raises(EndOfStream):
            cam.read(timeout=2.0)
    assert 1 <= len(got) < 6
    for a, b in zip(src, got):
        assert np.array_equal(a.left, b.left) and np.array_equal(a.disparity, b.disparity)


def test_not_an_mcap_and_empty_recording(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"hello, not mcap")
    with pytest.raises(CameraError, match="not a readable MCAP"):
        open_camera(f"replay://{bad}")
    empty = tmp_path / "empty.mcap"
    McapRecorder(empty, CALIB).close()
    with pytest.raises(CameraError, match="no frames"):
        open_camera(f"replay://{empty}")


def test_record_stops_on_a_stalled_camera_and_keeps_the_file(tmp_path: Path) -> None:
    out = tmp_path / "stall.mcap"
    # one frame every 100 s: the first arrives at once, then reads time out
    with open_camera(f"replay://{DATA}?fps=0.01&rate=1&loop=1") as cam:
        with pytest.raises(CameraError, match="stalled"):
            record(cam, out, frames=5, timeout=0.1)
    with open_camera(f"replay://{out}") as cam:
        assert len(list(cam)) == 1


def test_cli_record_and_camera(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli.mcap"
    assert main(["record", "--camera", f"replay://{DATA}?loop=1", "--out", str(out), "--frames", "5"]) == 0
    assert "5 frames" in capsys.readouterr().out
    assert main(["camera", "--camera", f"replay://{out}", "--frames", "5"]) == 0
    text = capsys.readouterr().out
    assert "replay-mcap" in text and "read 5 frames" in text and "640x480" in text
    assert main(["record", "--camera", f"replay://{tmp_path}/missing", "--out", str(out)]) == 2
    assert "not found" in capsys.readouterr().err


def test_calibration_given_at_replay_must_fit_the_recording(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    with McapRecorder(path, CALIB) as rec:
        rec.write(_frames(1)[0])
    other = tmp_path / "other.json"
    other.write_text(json.dumps({**CALIB.to_dict(), "width": 640, "height": 400}))
    from perception.errors import CalibrationError

    with pytest.raises(CalibrationError, match="640x400"):
        open_camera(f"replay://{path}?calib={other}")
    with open_camera(f"replay://{path}?calib=none") as cam:
        assert cam.camera_info.calibration is None


def test_camera_save_writes_a_replayable_folder(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    src = _frames(2)
    with McapRecorder(path, CALIB) as rec:
        for f in src:
            rec.write(f)
    out = tmp_path / "pairs"
    assert main(["camera", "--camera", f"replay://{path}", "--frames", "2", "--save", str(out)]) == 0
    with open_camera(f"replay://{out}") as cam:
        assert cam.camera_info.calibration.to_dict() == CALIB.to_dict()
        got = list(cam)
    assert [g.meta["name"] for g in got] == ["000010", "000012"]
    for a, b in zip(src, got, strict=True):
        assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
        assert np.array_equal(a.color, b.color)
    assert (out / "000010_disp.png").is_file()


def test_record_skips_an_unusable_frame_and_keeps_its_gap(tmp_path: Path) -> None:
    import shutil

    pairs = tmp_path / "pairs"
    shutil.copytree(DATA, pairs)
    (pairs / "cycles_left.png").unlink()
    out = tmp_path / "gap.mcap"
    with open_camera(f"replay://{pairs}") as cam:
        assert record(cam, out) == 2
        assert cam.frame_errors == 1
    with open_camera(f"replay://{out}") as cam:
        assert [f.seq for f in cam] == [0, 2]
        assert cam.frames_dropped == 1


def test_recording_hygiene_json_meta_no_empty_channels_increasing_times(tmp_path: Path) -> None:
    """Frame metadata lands as JSON values (never reprs); only channels with messages are
    declared; log times strictly increase per channel even for frames with equal host times."""
    from mcap.reader import make_reader

    frames = [Frame(left=np.full((40, 64), i, np.uint8), right=np.full((40, 64), i, np.uint8), seq=i,
                    device_time=0.0, host_time=7.0,
                    meta={"pose": np.array([[1.5, 2.0], [3.0, 4.0]]), "n": np.int64(3),
                          "obj": object()})
              for i in range(3)]
    path = tmp_path / "h.mcap"
    with McapRecorder(path, CALIB) as rec:
        for f in frames:
            rec.write(f)
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        counts = summary.statistics.channel_message_counts
        declared = {c.id: c.topic for c in summary.channels.values()}
        assert set(declared.values()) == {"/stereo/left/image", "/stereo/right/image", "/stereo/frame",
                                          *("/stereo/left/calibration", "/stereo/right/calibration")}
        assert all(counts.get(cid, 0) > 0 for cid in declared)
        last: dict[str, int] = {}
        infos = []
        for _s, ch, m in reader.iter_messages(log_time_order=False):
            assert m.log_time > last.get(ch.topic, 0)
            last[ch.topic] = m.log_time
            if ch.topic == "/stereo/frame":
                infos.append(json.loads(m.data))
    assert infos[0]["meta"] == {"pose": [[1.5, 2.0], [3.0, 4.0]], "n": 3}
    assert infos[0]["meta_dropped"] == ["obj"]
    assert "array(" not in path.read_bytes().decode("latin-1")


def test_cli_record_says_when_frames_cannot_be_met(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "short.mcap"
    assert main(["record", "--camera", f"replay://{DATA}", "--out", str(out), "--frames", "5"]) == 1
    cap = capsys.readouterr()
    assert "3 frames" in cap.out and "only 3 of the 5 frames" in cap.err


def test_damaged_recording_replays_up_to_the_damage_and_exits_non_zero(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "r.mcap"
    with McapRecorder(path, CALIB, chunk_size=4096) as rec:
        for f in _frames(6):
            rec.write(f)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    assert main(["camera", "--camera", f"replay://{cut}", "--frames", "6"]) == 1
    cap = capsys.readouterr()
    import re

    m = re.search(r"damaged at byte (\d+) of (\d+) .*replayed the (\d+) frames", cap.err)
    assert m, cap.err
    offset, size, n = map(int, m.groups())
    assert 0 < offset <= size == len(data[: int(len(data) * 0.6)])
    assert f"read {n} frames" in cap.out and 1 <= n < 6
    # re-recording a damaged recording says so too
    assert main(["record", "--camera", f"replay://{cut}", "--out", str(tmp_path / "again.mcap")]) == 1
    assert "damaged at byte" in capsys.readouterr().err
