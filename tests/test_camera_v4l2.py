"""v4l2:// code path driven through OpenCV on generated side-by-side video files (lossless FFV1).

The backend opens a regular file with OpenCV's default backend and a device with CAP_V4L2; all
else (grab thread, split, rectification, sequence numbering, faults) is the same code. A real
device test runs when STEREOTRAV_V4L2_DEVICE names one.
"""

from __future__ import annotations

import itertools
import json
import os
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception.calibration import StereoCalibration
from perception.calibration_io import apply_maps, load_calibration, save_opencv_stereo
from perception.camera import CameraURLError, EndOfStream, open_camera
from perception.camera.v4l2 import next_seq, split_pair
from perception.errors import CalibrationError, CameraDisconnected, CameraNotFound, FrameError

DATA = Path(__file__).parent / "data" / "oakd-indoor-replay"
NAMES = ["corridor", "cycles", "desk"]
W, H = 320, 240  # half-size views keep the video small


def _views() -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    for name in NAMES:
        pair = []
        for side in ("left", "right"):
            g = cv2.resize(cv2.imread(str(DATA / f"{name}_{side}.png"), cv2.IMREAD_GRAYSCALE), (W, H),
                           interpolation=cv2.INTER_AREA)
            # tint so colour survives and differs per channel
            pair.append(cv2.merge([g, (g // 2 + 40).astype(np.uint8), 255 - g]))
        out.append(tuple(pair))
    return out


def _write_video(path: Path, frames: list[np.ndarray], fps: float = 10.0) -> Path:
    h, w = frames[0].shape[:2]
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (w, h), True)
    assert wr.isOpened(), "OpenCV cannot write FFV1 here"
    for f in frames:
        wr.write(f)
    wr.release()
    return path


@pytest.fixture(scope="module")
def sbs_video(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    views = _views()
    path = tmp_path_factory.mktemp("v4l2") / "sbs.avi"
    _write_video(path, [np.hstack([left, right]) for left, right in views])
    return path, views


@pytest.fixture(scope="module")
def calib_yaml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    K = np.array([[230.0, 0, 161.0], [0, 230.0, 119.0], [0, 0, 1]])
    D = [-0.15, 0.05, 0.0, 0.0, 0.0]
    return save_opencv_stereo(tmp_path_factory.mktemp("cal") / "stereo.yaml", K, D, K, D, np.eye(3),
                              [-0.06, 0, 0], (W, H))


def test_side_by_side_video_is_split_rectified_and_numbered(sbs_video, calib_yaml: Path) -> None:
    path, views = sbs_video
    ref = load_calibration(calib_yaml)
    with open_camera(f"v4l2://{path}?layout=sbs&calib={calib_yaml}") as cam:
        info = cam.camera_info
        assert info.backend == "v4l2" and info.has_color and info.extra["rectify"]
        assert info.extra["device_frame"] == (2 * W, H)
        frames = []
        while True:
            try:
                frames.append(cam.read(timeout=5.0))
            except EndOfStream:
                break
        assert cam.frames_dropped == 0
    assert [f.seq for f in frames] == [0, 1, 2]
    assert [f.device_time for f in frames] == pytest.approx([0.0, 0.1, 0.2])
    for f, (left_bgr, right_bgr) in zip(frames, views, strict=True):
        want_l, want_r = apply_maps(ref, cv2.cvtColor(left_bgr, cv2.COLOR_BGR2GRAY),
                                    cv2.cvtColor(right_bgr, cv2.COLOR_BGR2GRAY))
        assert np.array_equal(f.left, want_l) and np.array_equal(f.right, want_r)
        lx, ly = ref.maps[0], ref.maps[1]
        assert np.array_equal(f.color, cv2.remap(left_bgr, lx, ly, cv2.INTER_LINEAR))


def test_swap_top_bottom_and_raw_frames(tmp_path: Path) -> None:
    views = _views()
    tb = _write_video(tmp_path / "tb.avi", [np.vstack([right, left]) for left, right in views])
    with open_camera(f"v4l2://{tb}?layout=tb&swap=1&calib=none") as cam:
        assert cam.camera_info.calibration is None
        f = cam.read(timeout=5.0)
    left_bgr, right_bgr = views[0]
    assert np.array_equal(f.left, cv2.cvtColor(left_bgr, cv2.COLOR_BGR2GRAY))
    assert np.array_equal(f.right, cv2.cvtColor(right_bgr, cv2.COLOR_BGR2GRAY))
    assert np.array_equal(f.color, left_bgr)


def test_two_files_as_two_devices(tmp_path: Path, calib_yaml: Path) -> None:
    views = _views()
    lp = _write_video(tmp_path / "l.avi", [v[0] for v in views])
    rp = _write_video(tmp_path / "r.avi", [v[1] for v in views])
    with open_camera(f"v4l2://{lp},{rp}?calib={calib_yaml}") as cam:
        assert cam.camera_info.extra["layout"] == "two-devices"
        f = cam.read(timeout=5.0)
        assert cam.sync_errors == 0 and f.meta["device_times"] == [0.0, 0.0]
    want_l, want_r = apply_maps(load_calibration(calib_yaml), cv2.cvtColor(views[0][0], cv2.COLOR_BGR2GRAY),
                                cv2.cvtColor(views[0][1], cv2.COLOR_BGR2GRAY))
    assert np.array_equal(f.left, want_l) and np.array_equal(f.right, want_r)


def test_calibration_must_be_given_and_match(sbs_video, tmp_path: Path) -> None:
    path, _ = sbs_video
    with pytest.raises(CameraURLError, match="calib=FILE"):
        open_camera(f"v4l2://{path}")
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps(
        StereoCalibration(f=400, cx=320, cy=200, baseline=0.06, width=640, height=400).to_dict()))
    with pytest.raises(CalibrationError, match="640x400.*320x240"):
        open_camera(f"v4l2://{path}?calib={wrong}")


def test_missing_device_and_bad_options(sbs_video, calib_yaml: Path) -> None:
    path, _ = sbs_video
    t = time.monotonic()
    with pytest.raises(CameraNotFound):
        open_camera(f"v4l2:///dev/video-none?calib={calib_yaml}")
    assert time.monotonic() - t < 2.0
    with pytest.raises(CameraURLError, match="layout"):
        open_camera(f"v4l2://{path}?layout=diagonal&calib=none")
    with pytest.raises(CameraURLError, match="unknown option"):
        open_camera(f"v4l2://{path}?colour=1&calib=none")


def test_close_midway_and_twice(sbs_video) -> None:
    path, _ = sbs_video
    cam = open_camera(f"v4l2://{path}?calib=none")
    assert cam.read(timeout=5.0) is not None
    t = time.monotonic()
    cam.close()
    cam.close()
    assert time.monotonic() - t < 3.0
    assert not cam._thread.is_alive()


def _y4m_writer(fifo: Path, frames: list[np.ndarray], hold_s: float) -> threading.Thread:
    """A live feed through a named pipe: frames, then silence (a stall), then the pipe closes."""
    h, w = frames[0].shape

    def run() -> None:
        with open(fifo, "wb") as fh:
            fh.write(f"YUV4MPEG2 W{w} H{h} F10:1 Ip A1:1 Cmono\n".encode())
            for f in frames:
                fh.write(b"FRAME\n" + f.tobytes())
            fh.flush()
            time.sleep(hold_s)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def test_live_feed_that_stalls_then_vanishes_is_a_typed_disconnect(tmp_path: Path) -> None:
    fifo = tmp_path / "feed.y4m"
    os.mkfifo(fifo)
    views = [cv2.cvtColor(np.hstack(v), cv2.COLOR_BGR2GRAY) for v in _views()]
    writer = _y4m_writer(fifo, views, hold_s=1.5)
    cam = open_camera(f"v4l2://{fifo}?calib=none&stall=0.5")
    try:
        frames = [cam.read(timeout=2.0) for _ in range(3)]
        assert [f.seq for f in frames] == [0, 1, 2]  # from the feed's timestamps at 10 fps
        assert np.array_equal(frames[1].left, views[1][:, :W])
        t = time.monotonic()
        with pytest.raises(CameraDisconnected, match="no frame|stalled"):
            while time.monotonic() - t < 5.0:
                assert cam.read(timeout=0.2) is None  # stalled: reads time out, never hang
        assert time.monotonic() - t < 2.5 and cam.timeouts >= 1
        with pytest.raises(CameraDisconnected):
            cam.read(timeout=0.1)  # stays disconnected
    finally:
        cam.close()
        writer.join(timeout=3.0)


def test_split_pair_and_sequence_from_timestamps() -> None:
    frame = np.arange(4 * 6).reshape(4, 6).astype(np.uint8)
    a, b = split_pair(frame, "sbs")
    assert np.array_equal(a, frame[:, :3]) and np.array_equal(b, frame[:, 3:])
    with pytest.raises(FrameError, match="odd"):
        split_pair(frame[:, :5], "sbs")
    # 30 fps: a 100 ms step means two frames were lost
    assert next_seq(None, None, 0.0, 30.0) == 0
    assert next_seq(5, 1.0, 1.0 + 1 / 30, 30.0) == 6
    assert next_seq(5, 1.0, 1.1, 30.0) == 8
    assert next_seq(5, 1.0, 1.0, 30.0) == 6  # a repeated stamp still advances by one
    assert next_seq(5, 1.0, 1.7, None) == 6  # unknown rate: no guess


@pytest.mark.v4l2
def test_real_v4l2_device() -> None:
    dev = os.environ.get("STEREOTRAV_V4L2_DEVICE")
    if not dev:
        pytest.skip("no V4L2 stereo camera: set STEREOTRAV_V4L2_DEVICE=/dev/videoN (and _CALIB)")
    calib = os.environ.get("STEREOTRAV_V4L2_CALIB", "none")
    with open_camera(f"v4l2://{dev}?calib={calib}") as cam:
        frames = [cam.read(timeout=3.0) for _ in range(10)]
    assert all(f is not None for f in frames)
    assert all(b.seq > a.seq for a, b in itertools.pairwise(frames))
