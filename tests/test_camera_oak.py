"""oak:// conversions and reading loop on real host-side depthai objects (no device, no Pipeline).

``dai.ImgFrame``, ``dai.MessageGroup`` and a host ``dai.MessageQueue`` behave as on a device
pipeline's output, so the code that turns device messages into Frames runs unchanged. The
on-device test is marked ``oak`` and skips with a reason when no device is attached.
"""

from __future__ import annotations

import time
from datetime import timedelta
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception import disparity as fmt
from perception.calibration import StereoCalibration
from perception.errors import CameraDisconnected, CameraNotFound, FrameError

dai = pytest.importorskip("depthai")

from perception.camera import open_camera
from perception.camera.oak import OakStereo, disparity_to_fixed, frame_from_group, imgframe_to_u8

DATA = Path(__file__).parent / "data" / "oakd-indoor-replay"
T = dai.ImgFrame.Type


def _img(a: np.ndarray, typ, seq: int = 0, t: float = 0.0):
    f = dai.ImgFrame()
    f.setCvFrame(a, typ)
    f.setSequenceNum(seq)
    f.setTimestampDevice(timedelta(seconds=t))
    return f


def _real_pair() -> tuple[np.ndarray, np.ndarray]:
    left = cv2.imread(str(DATA / "corridor_left.png"), cv2.IMREAD_GRAYSCALE)[40:440]
    right = cv2.imread(str(DATA / "corridor_right.png"), cv2.IMREAD_GRAYSCALE)[40:440]
    return left, right  # 640x400, like the device's 400P output


def _group(left, right, seq: int, disp=None, disp_type=T.RAW16):
    g = dai.MessageGroup()
    g["left"] = _img(left, T.GRAY8, seq, seq / 30)
    g["right"] = _img(right, T.GRAY8, seq, seq / 30)
    if disp is not None:
        g["disparity"] = _img(disp, disp_type, seq, seq / 30)
    return g


def test_imgframe_to_u8_is_an_exact_copy() -> None:
    left, _ = _real_pair()
    f = _img(left, T.GRAY8)
    out = imgframe_to_u8(f)
    assert out.shape == (400, 640) and np.array_equal(out, left)
    out[0, 0] ^= 0xFF  # a copy: the device buffer is not ours to keep
    assert np.array_equal(imgframe_to_u8(f), left)
    with pytest.raises(FrameError, match="GRAY8"):
        imgframe_to_u8(_img(cv2.merge([left] * 3), T.BGR888i))


@pytest.mark.parametrize("bits", [3, 4, 5])
def test_subpixel_disparity_to_fixed_point(bits: int) -> None:
    rng = np.random.default_rng(bits)
    d_px = rng.uniform(0.5, 90.0, (400, 640))
    raw = np.round(d_px * (1 << bits)).astype(np.uint16)
    raw[rng.random(raw.shape) < 0.1] = 0  # the device's "no disparity"
    out = disparity_to_fixed(_img(raw, T.RAW16), bits)
    assert out.dtype == np.int16
    ok = raw > 0
    assert np.array_equal(out == fmt.INVALID, ~ok)
    # same disparity in pixels to within half a 1/16 step (exact for 3 and 4 bits)
    err = np.abs(fmt.to_float(out)[ok] - raw[ok] / (1 << bits))
    assert err.max() <= (0.0 if bits <= 4 else 1 / 32 + 1e-9)


def test_integer_disparity_raw8() -> None:
    raw = np.zeros((400, 640), np.uint8)
    raw[100, 200] = 95
    out = disparity_to_fixed(_img(raw, T.RAW8), 0)
    assert out[100, 200] == 95 * fmt.DPP and out[0, 0] == fmt.INVALID
    with pytest.raises(FrameError, match="RAW16 or RAW8"):
        disparity_to_fixed(_img(cv2.merge([raw] * 3), T.BGR888i), 3)


def test_group_to_frame_with_device_disparity() -> None:
    left, right = _real_pair()
    raw = np.full((400, 640), 8 * 20 + 4, np.uint16)  # 20.5 px at 3 fractional bits
    fr = frame_from_group(_group(left, right, 41, raw), subpixel_bits=3)
    assert np.array_equal(fr.left, left) and np.array_equal(fr.right, right)
    assert fr.seq == 41 and fr.device_time == pytest.approx(41 / 30, abs=1e-6)
    assert np.all(fmt.to_float(fr.disparity) == 20.5)
    calib = StereoCalibration(f=441.25, cx=320, cy=200, baseline=0.075, width=640, height=480)
    with pytest.raises(FrameError, match="calibration is 640x480"):
        frame_from_group(_group(left, right, 1), calibration=calib)
    g = dai.MessageGroup()
    g["left"] = _img(left, T.GRAY8)
    with pytest.raises(FrameError, match="lacks left/right"):
        frame_from_group(g)


def test_source_reads_a_queue_counts_gaps_times_out_and_sees_the_queue_close() -> None:
    left, right = _real_pair()
    q = dai.MessageQueue("stereo", 8, False)
    cam = OakStereo(q, None, stall_s=30.0)
    for seq in (0, 1, 4, 5):  # two frames lost on the "device"
        q.send(_group(left, right, seq))
    assert [cam.read(timeout=1.0).seq for _ in range(4)] == [0, 1, 4, 5]
    assert cam.frames_dropped == 2
    t = time.monotonic()
    assert cam.read(timeout=0.1) is None
    assert 0.05 < time.monotonic() - t < 1.0 and cam.timeouts == 1
    q.close()  # what an unplugged device does to its output queues
    with pytest.raises(CameraDisconnected, match="closed"):
        cam.read(timeout=0.1)
    cam.close()
    cam.close()


def test_stall_becomes_a_disconnect() -> None:
    q = dai.MessageQueue("stereo", 4, False)
    cam = OakStereo(q, None, stall_s=0.2)
    assert cam.read(timeout=0.1) is None
    with pytest.raises(CameraDisconnected, match="stalled"):
        cam.read(timeout=0.15)


def test_open_without_a_device_fails_fast() -> None:
    if dai.Device.getAllAvailableDevices():
        pytest.skip("an OAK device is attached")
    t = time.monotonic()
    with pytest.raises(CameraNotFound, match="no OAK device"):
        open_camera("oak://?resolution=400p")
    assert time.monotonic() - t < 5.0  # enumerates (~0.5 s) instead of dai.Pipeline()'s ~11 s


@pytest.mark.oak
def test_real_device_delivers_rectified_pairs_and_disparity() -> None:
    if not dai.Device.getAllAvailableDevices():
        pytest.skip("no OAK device attached")
    with open_camera("oak://?resolution=400p&fps=15&disparity=device") as cam:
        calib = cam.camera_info.calibration
        assert calib.size == (640, 400) and 0.03 < calib.baseline < 0.2
        frames = [cam.read(timeout=5.0) for _ in range(10)]
    assert all(f is not None and f.left.shape == (400, 640) for f in frames)
    assert all(f.disparity is not None and f.disparity.dtype == np.int16 for f in frames)


def test_iterating_a_source_that_disappears_raises_not_ends_quietly() -> None:
    left, right = _real_pair()
    q = dai.MessageQueue("stereo", 4, False)
    q.send(_group(left, right, 0))
    cam = OakStereo(q, None)
    it = iter(cam)
    assert next(it).seq == 0
    q.close()
    with pytest.raises(CameraDisconnected):
        next(it)
