"""``oak://``: a Luxonis OAK (OAK-D, OAK-D Lite/Pro/S2) through depthai 3.x.

Form: ``oak://[DEVICE_ID_OR_NAME][?resolution=400p&fps=30&disparity=host|device&subpixel_bits=3
&stall=3&imu=200&imu_up=X,Y,Z]``.

The pipeline runs the two mono cameras (``CAM_B`` left, ``CAM_C`` right) into the on-device
StereoDepth node, which rectifies both; ``rectifiedLeft``/``rectifiedRight`` (and with
``disparity=device`` the ``disparity`` output, aligned to the rectified *left* image so it matches
our left-reference convention) go through a Sync node into one host queue. The calibration is read
from the device EEPROM (:func:`perception.calibration_io.from_depthai`). depthai is imported only
here and only when an ``oak://`` URL is opened.

Conversions live in plain functions (:func:`imgframe_to_u8`, :func:`disparity_to_fixed`,
:func:`frame_from_group`) and the reading loop in :class:`OakStereo`, which takes any depthai
``MessageQueue``: tests feed it host-built ``dai.ImgFrame``/``dai.MessageGroup`` objects through a
real host-side queue, with no device and no ``dai.Pipeline`` (which blocks ~11 s without one).

The gyroscope: on a device with an IMU (BMI270 or BNO08x) an IMU node sends ``GYROSCOPE_RAW`` at
``imu`` Hz (default 200; 0 = off) in batches of :data:`IMU_BATCH` to a second host queue, read
beside the frames; each Frame gets the samples up to its own device time
(:func:`gyro_from_imu`, :attr:`Frame.gyro`). The robot's up axis in the IMU's axes depends on
how the board and the camera are mounted: ``imu_up`` names it (without it the loop's slip
check stays off).
"""

from __future__ import annotations

import time
from dataclasses import replace
from datetime import timedelta
from typing import Any
from urllib.parse import SplitResult

import numpy as np

from .. import disparity as fmt
from ..calibration import StereoCalibration
from ..errors import CameraDisconnected, CameraError, CameraNotFound, FrameError
from .base import CameraInfo, Frame, StereoSource, UrlOptions, now, url_path, url_string
from .oak_imu import add_imu, gyro_from_imu, split_gyro

__all__ = ["RESOLUTIONS", "OakStereo", "add_imu", "disparity_to_fixed", "frame_from_group",
           "gyro_from_imu", "imgframe_to_u8", "open_oak"]

FORM = ("oak://[DEVICE_ID_OR_NAME][?resolution=400p|480p|720p|800p&fps=30&disparity=host|device"
        "&subpixel_bits=3&imu=200&imu_up=X,Y,Z]")
RESOLUTIONS = {"400p": (640, 400), "480p": (640, 480), "720p": (1280, 720), "800p": (1280, 800)}
STREAMS = ("left", "right", "disparity")


def _dai():
    try:
        import depthai as dai
    except ImportError as exc:  # pragma: no cover - depthai is a core dependency
        raise CameraError("oak:// needs the depthai package (pip install 'depthai>=3,<4')") from exc
    return dai


def imgframe_to_u8(img: Any, what: str = "image") -> np.ndarray:
    """A rectified mono ``dai.ImgFrame`` (GRAY8/RAW8) as a ``(rows, cols)`` uint8 array (a copy)."""
    dai = _dai()
    t = img.getType()
    if t not in (dai.ImgFrame.Type.GRAY8, dai.ImgFrame.Type.RAW8):
        raise FrameError(f"{what} frame has type {t}, expected GRAY8 or RAW8")
    w, h = img.getWidth(), img.getHeight()
    data = np.asarray(img.getData(), dtype=np.uint8)
    stride = img.getStride() or w
    if data.size < stride * h:
        raise FrameError(f"{what} frame is short: {data.size} bytes for {w}x{h} (stride {stride})")
    return np.array(data[: stride * h].reshape(h, stride)[:, :w])


def disparity_to_fixed(img: Any, subpixel_bits: int) -> np.ndarray:
    """The device's disparity output as our int16 fixed-point map (``DPP`` = 16, INVALID where 0).

    With subpixel on, the device sends RAW16 holding ``d * 2**subpixel_bits`` (3..5 bits); without,
    RAW8 (or GRAY8) holding whole pixels. The device marks "no disparity" with 0.
    """
    dai = _dai()
    t = img.getType()
    w, h = img.getWidth(), img.getHeight()
    if t == dai.ImgFrame.Type.RAW16:
        raw = np.asarray(img.getData(), dtype=np.uint8)
        if raw.size < 2 * w * h:
            raise FrameError(f"disparity frame is short: {raw.size} bytes for {w}x{h} RAW16")
        raw = raw[: 2 * w * h].view("<u2").reshape(h, w).astype(np.int32)
        bits = int(subpixel_bits)
    elif t in (dai.ImgFrame.Type.RAW8, dai.ImgFrame.Type.GRAY8):
        raw = imgframe_to_u8(img, "disparity").astype(np.int32)
        bits = 0
    else:
        raise FrameError(f"disparity frame has type {t}, expected RAW16 or RAW8")
    if not 0 <= bits <= 8:
        raise FrameError(f"subpixel_bits must be 0..8, got {bits}")
    shift = fmt.FRACTION_BITS - bits
    # scale to 1/16 px; extra fractional bits are rounded away, never truncated
    scaled = raw << shift if shift >= 0 else (raw + (1 << (-shift - 1))) >> -shift
    out = np.clip(scaled, 0, np.iinfo(np.int16).max).astype(np.int16)
    out[raw == 0] = fmt.INVALID
    return out


def _seconds(td: Any) -> float:
    return td.total_seconds() if isinstance(td, timedelta) else float(td)


def frame_from_group(
    group: Any, *, subpixel_bits: int = 3, calibration: StereoCalibration | None = None,
    host_time: float | None = None,
) -> Frame:
    """Convert one synced ``dai.MessageGroup`` (``left``, ``right``[, ``disparity``]) to a Frame."""
    names = set(group.getMessageNames())
    if not {"left", "right"} <= names:
        raise FrameError(f"OAK message group lacks left/right (has {sorted(names)})")
    left_f, right_f = group["left"], group["right"]
    left = imgframe_to_u8(left_f, "left")
    right = imgframe_to_u8(right_f, "right")
    if left.shape != right.shape:
        raise FrameError(f"OAK left {left.shape} and right {right.shape} differ")
    if calibration is not None and (left.shape[1], left.shape[0]) != calibration.size:
        raise FrameError(
            f"OAK frame is {left.shape[1]}x{left.shape[0]}, calibration is {calibration.width}x{calibration.height}"
        )
    disp = None
    if "disparity" in names:
        disp = disparity_to_fixed(group["disparity"], subpixel_bits)
        if disp.shape != left.shape:
            raise FrameError(f"OAK disparity {disp.shape} does not match the images {left.shape}")
    seq_l, seq_r = left_f.getSequenceNum(), right_f.getSequenceNum()
    return Frame(
        left=left, right=right, seq=int(seq_l), device_time=_seconds(left_f.getTimestampDevice()),
        host_time=now() if host_time is None else host_time, disparity=disp,
        meta={"right_seq": int(seq_r), "host_synced_time": _seconds(left_f.getTimestamp())},
    )


class OakStereo(StereoSource):
    """Frames from a depthai output queue of synced stereo message groups.

    Parameters
    ----------
    queue : depthai.MessageQueue
        Delivers ``dai.MessageGroup`` objects with ``left``, ``right`` [and ``disparity``].
    calibration : rectified geometry at the output size
    pipeline, device : kept alive while reading, stopped on close (None for a host-fed queue)
    stall_s : no frame for this long while reading -> CameraDisconnected
    imu_queue : depthai.MessageQueue of ``dai.IMUData`` (the gyro), or None without one
    """

    def __init__(
        self, queue: Any, calibration: StereoCalibration | None, *, subpixel_bits: int = 3,
        device_disparity: bool = False, pipeline: Any = None, device: Any = None,
        stall_s: float = 3.0, url: str = "oak://", extra: dict[str, Any] | None = None,
        imu_queue: Any = None,
    ) -> None:
        super().__init__()
        self._queue = queue
        self._pipeline = pipeline
        self._device = device
        self.calibration = calibration
        self.subpixel_bits = subpixel_bits
        self.stall_s = stall_s
        self.timeouts = 0
        self._last_arrival = time.monotonic()
        self._imu_queue = imu_queue
        self._gyro = np.zeros((0, 4))   # samples read, not yet handed to a frame
        self._info = CameraInfo(
            url=url, backend="oak", calibration=calibration, has_device_disparity=device_disparity,
            extra=dict(extra or {}),
        )

    @property
    def camera_info(self) -> CameraInfo:
        return self._info

    def _read_internal(self, timeout: float | None) -> Frame | None:
        dai = _dai()
        try:
            if timeout is None:
                msg = self._queue.get()
            else:
                msg = self._queue.get(timeout=timedelta(seconds=max(timeout, 0.0)))
        except dai.MessageQueue.QueueException as exc:
            raise CameraDisconnected(f"{self._info.url}: device queue closed ({exc})") from None
        except RuntimeError as exc:  # XLink errors when the device is unplugged
            raise CameraDisconnected(f"{self._info.url}: device lost ({exc})") from None
        if msg is None:
            self.timeouts += 1
            if time.monotonic() - self._last_arrival > self.stall_s:
                raise CameraDisconnected(f"{self._info.url}: no frame for {self.stall_s:g} s (stalled)")
            return None
        self._last_arrival = time.monotonic()
        frame = frame_from_group(msg, subpixel_bits=self.subpixel_bits,
                                 calibration=self.calibration, host_time=self._last_arrival)
        if self._imu_queue is None:
            return frame
        new = [gyro_from_imu(m) for m in self._imu_queue.tryGetAll()]
        mine, self._gyro = split_gyro(np.concatenate([self._gyro, *new]), frame.device_time)
        return replace(frame, gyro=mine)

    def _close_internal(self) -> None:
        for obj, method in ((self._pipeline, "stop"), (self._device, "close")):
            if obj is not None:
                try:
                    getattr(obj, method)()
                except RuntimeError:
                    pass

    def stats(self) -> dict[str, int]:
        return {**super().stats(), "timeouts": self.timeouts}


def _build_pipeline(dai: Any, device: Any, size: tuple[int, int], fps: float, device_disparity: bool,
                    subpixel_bits: int, imu_hz: int = 0) -> tuple[Any, Any, Any]:
    """The on-device graph (depthai 3.x); needs a device, so never called in tests."""
    pipeline = dai.Pipeline(device)
    mono = {}
    for name, socket in (("left", dai.CameraBoardSocket.CAM_B), ("right", dai.CameraBoardSocket.CAM_C)):
        cam = pipeline.create(dai.node.Camera).build(socket)
        mono[name] = cam.requestOutput(size, type=dai.ImgFrame.Type.GRAY8, fps=fps)
    stereo = pipeline.create(dai.node.StereoDepth)
    mono["left"].link(stereo.left)
    mono["right"].link(stereo.right)
    stereo.setRectification(True)
    stereo.setLeftRightCheck(True)
    stereo.setDepthAlign(dai.StereoDepthConfig.AlgorithmControl.DepthAlign.RECTIFIED_LEFT)
    stereo.setSubpixel(subpixel_bits > 0)
    if subpixel_bits > 0:
        stereo.setSubpixelFractionalBits(subpixel_bits)
    sync = pipeline.create(dai.node.Sync)
    stereo.rectifiedLeft.link(sync.inputs["left"])
    stereo.rectifiedRight.link(sync.inputs["right"])
    if device_disparity:
        stereo.disparity.link(sync.inputs["disparity"])
    queue = sync.out.createOutputQueue(maxSize=4, blocking=False)
    return pipeline, queue, (add_imu(dai, pipeline, imu_hz) if imu_hz > 0 else None)


def open_oak(parts: SplitResult) -> StereoSource:
    """Factory for ``oak://`` (see the module docstring)."""
    from ..calibration_io import from_depthai

    opts = UrlOptions(parts, ("resolution", "fps", "disparity", "subpixel_bits", "stall", "imu",
                              "imu_up"), FORM)
    res = opts.str("resolution", "400p", choices=tuple(RESOLUTIONS)) or "400p"
    fps = opts.float("fps", 30.0, minimum=1.0) or 30.0
    device_disparity = opts.str("disparity", "host", choices=("host", "device")) == "device"
    bits = opts.int("subpixel_bits", 3, minimum=0) or 0
    if bits not in (0, 3, 4, 5):
        raise CameraError(f"subpixel_bits must be 0 (off), 3, 4 or 5; expected {FORM}")
    stall = opts.float("stall", 3.0, minimum=0.1) or 3.0
    imu_hz = opts.int("imu", 200, minimum=0) or 0
    if 0 < imu_hz < 100:
        raise CameraError(f"imu must be 0 (off) or at least 100 Hz, got {imu_hz}; expected {FORM}")
    imu_up = _axis(opts.str("imu_up", ""), FORM)
    dai = _dai()
    wanted = url_path(parts).strip("/")
    # enumerate first: an absent device then fails in ~0.5 s instead of dai.Pipeline()'s ~11 s
    available = dai.Device.getAllAvailableDevices()
    if not available:
        raise CameraNotFound("no OAK device found (check the USB cable and udev rules)")
    if wanted and not any(wanted in (d.getDeviceId(), d.name) for d in available):
        raise CameraNotFound(
            f"OAK {wanted!r} not found; available: {', '.join(d.getDeviceId() for d in available)}"
        )
    try:
        device = dai.Device(dai.DeviceInfo(wanted)) if wanted else dai.Device()
        size = RESOLUTIONS[res]
        calibration = from_depthai(device.readCalibration(), *size, source=f"oak://{device.getDeviceId()}")
        if str(getattr(device, "getConnectedIMU", lambda: "NONE")()).upper() in ("", "NONE"):
            imu_hz = 0   # e.g. the Kickstarter OAK-D Lite has none
        pipeline, queue, imu_queue = _build_pipeline(dai, device, size, fps, device_disparity, bits,
                                                     imu_hz)
        pipeline.start()
    except RuntimeError as exc:
        raise CameraError(f"cannot start OAK pipeline: {exc}") from exc
    return OakStereo(
        queue, calibration, subpixel_bits=bits, device_disparity=device_disparity,
        pipeline=pipeline, device=device, stall_s=stall, url=url_string(parts), imu_queue=imu_queue,
        extra={"device_id": device.getDeviceId(), "resolution": res, "fps": fps,
               "imu_hz": imu_hz, "gyro_up": imu_up if imu_queue is not None else None},
    )


def _axis(text: str, form: str) -> list[float] | None:
    """``X,Y,Z`` as a unit vector (None for empty)."""
    if not text:
        return None
    try:
        v = np.array([float(x) for x in text.split(",")], float)
    except ValueError:
        v = np.zeros(0)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise CameraError(f"imu_up must be three numbers X,Y,Z (not all 0), got {text!r}; expected {form}")
    return (v / np.linalg.norm(v)).tolist()
