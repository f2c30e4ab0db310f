"""``v4l2://``: USB stereo cameras through OpenCV's V4L2 backend, rectified with a calibration file.

Forms::

    v4l2:///dev/video0?layout=sbs&width=2560&height=720&fps=30&calib=stereo.yaml
    v4l2:///dev/video0,/dev/video2?calib=stereo.yaml           (two devices, left first)
    v4l2://0?calib=...                                        (device index)

``layout`` says how one device packs the pair: ``sbs`` (side by side, left half = left camera;
``swap=1`` if yours is the other way) or ``tb`` (top/bottom). ``width``/``height``/``fps``/
``fourcc`` are requested from the driver for the *whole* device frame. ``calib=`` names the
stereo calibration (any format :func:`perception.calibration_io.load_calibration` reads; two
comma-separated ROS files work too); ``calib=none`` delivers unrectified frames without one
(for calibrating). The calibration must be for one camera's image size.

A path to a regular file (a recorded side-by-side video) or a named pipe (a live feed, e.g. from
ffmpeg or gstreamer) opens through OpenCV's default backend and runs the very same code (threaded
grab, split, rectify, sequence numbering, stall detection for the pipe) -- that is how it is tested
here without a device. Frames are grabbed on a thread so ``read(timeout)`` can time out; a
device that delivers nothing for ``stall=`` seconds (default 3) raises
:class:`~perception.errors.CameraDisconnected`. Sequence numbers come from the frame index (files)
or the driver's timestamps and ``fps`` (devices), so dropped frames show up as gaps.
"""

from __future__ import annotations

import os
import queue
import stat
import threading
import time
from dataclasses import dataclass
from urllib.parse import SplitResult

import cv2
import numpy as np

from ..calibration import StereoCalibration
from ..calibration_io import load_calibration
from ..errors import CalibrationError, CameraDisconnected, CameraError, CameraNotFound, FrameError
from .base import (
    CameraInfo,
    CameraURLError,
    EndOfStream,
    Frame,
    StereoSource,
    UrlOptions,
    url_path,
    url_string,
)

__all__ = ["V4L2Stereo", "next_seq", "open_v4l2", "split_pair"]

FORM = ("v4l2:///dev/videoN[,/dev/videoM][?layout=sbs|tb&width=W&height=H&fps=F&fourcc=MJPG"
        "&swap=0&stall=3&calib=FILE[,FILE]|none]")


def split_pair(frame: np.ndarray, layout: str, swap: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Split one device frame ``(rows, cols[, 3])`` into (left, right) views."""
    h, w = frame.shape[:2]
    if layout == "sbs":
        if w % 2:
            raise FrameError(f"side-by-side frame width {w} is odd")
        a, b = frame[:, : w // 2], frame[:, w // 2:]
    elif layout == "tb":
        if h % 2:
            raise FrameError(f"top/bottom frame height {h} is odd")
        a, b = frame[: h // 2], frame[h // 2:]
    else:
        raise CameraURLError(f"layout must be sbs or tb, got {layout!r}; expected {FORM}")
    return (b, a) if swap else (a, b)


def next_seq(prev_seq: int | None, prev_t: float | None, t: float, fps: float | None) -> int:
    """Sequence number of a frame stamped ``t`` s after one stamped ``prev_t`` with ``prev_seq``.

    With a known frame rate a timestamp step of ``k`` periods means ``k - 1`` frames were lost
    (the driver dropped them); without one, or with a non-increasing clock, count one.
    """
    if prev_seq is None or prev_t is None:
        return 0
    if fps and fps > 0 and t > prev_t:
        return prev_seq + max(1, round((t - prev_t) * fps))
    return prev_seq + 1


def _kind(spec: str) -> str:
    """``device`` (V4L2 node or index), ``stream`` (named pipe/socket), ``file`` or ``missing``."""
    if spec.isdigit():
        return "device"
    try:
        mode = os.stat(spec).st_mode
    except OSError:
        return "missing"
    if stat.S_ISCHR(mode):
        return "device"
    if stat.S_ISFIFO(mode) or stat.S_ISSOCK(mode):
        return "stream"
    return "file" if stat.S_ISREG(mode) else "missing"


@dataclass
class _Capture:
    spec: str
    cap: cv2.VideoCapture
    is_file: bool


def _open_capture(spec: str, width: int | None, height: int | None, fps: float | None,
                  fourcc: str | None) -> _Capture:
    kind = _kind(spec)
    if kind == "device":
        cap = cv2.VideoCapture(int(spec) if spec.isdigit() else spec, cv2.CAP_V4L2)
    elif kind in ("file", "stream"):
        # a recorded video, or a live feed through a named pipe: same code path, default backend
        cap = cv2.VideoCapture(spec)
    else:
        raise CameraNotFound(f"no video device or file {spec!r}; expected {FORM}")
    is_file = kind == "file"
    if not cap.isOpened():
        cap.release()
        raise CameraNotFound(f"OpenCV cannot open {spec!r} (busy, no permission, or not a camera)")
    if kind == "device":
        if fourcc:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*fourcc[:4].ljust(4)))
        if width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        if fps:
            cap.set(cv2.CAP_PROP_FPS, fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 2)  # latest frames, not a backlog
    return _Capture(spec, cap, is_file)


class V4L2Stereo(StereoSource):
    """One side-by-side device or two devices, grabbed on a thread, split and rectified."""

    def __init__(
        self,
        specs: list[str],
        *,
        layout: str = "sbs",
        swap: bool = False,
        width: int | None = None,
        height: int | None = None,
        fps: float | None = None,
        fourcc: str | None = None,
        calibration: StereoCalibration | None = None,
        stall_s: float = 3.0,
        url: str = "",
    ) -> None:
        super().__init__()
        if len(specs) not in (1, 2):
            raise CameraURLError(f"one or two devices expected, got {len(specs)}; expected {FORM}")
        self._caps: list[_Capture] = []
        try:
            for spec in specs:
                self._caps.append(_open_capture(spec, width, height, fps, fourcc))
        except CameraError:
            for c in self._caps:
                c.cap.release()
            raise
        self.layout, self.swap, self.stall_s = layout, swap, stall_s
        self.calibration = calibration
        self.is_file = all(c.is_file for c in self._caps)
        cap0 = self._caps[0].cap
        self.fps = fps or (cap0.get(cv2.CAP_PROP_FPS) or None)
        fw, fh = int(cap0.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap0.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if len(specs) == 1:
            view = (fw // 2, fh) if layout == "sbs" else (fw, fh // 2)
        else:
            view = (fw, fh)
        self.view_size = view
        if calibration is not None and view[0] > 0 and view != calibration.size:
            self._release()
            raise CalibrationError(
                f"calibration {calibration.source} is for {calibration.width}x{calibration.height} "
                f"views but {url or specs} delivers {view[0]}x{view[1]} per camera"
            )
        self._info = CameraInfo(
            url=url, backend="v4l2", calibration=calibration, fps=self.fps, has_color=True,
            extra={"devices": specs, "layout": layout if len(specs) == 1 else "two-devices",
                   "device_frame": (fw, fh), "rectify": calibration is not None and calibration.maps is not None},
        )
        #: times a read returned None because no frame came in time
        self.timeouts = 0
        #: two-device frames whose timestamps differ by more than half a period
        self.sync_errors = 0
        # a file is replayed without loss; a live camera keeps only the freshest frames
        self._queue: queue.Queue = queue.Queue(maxsize=8 if self.is_file else 2)
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._last_arrival = time.monotonic()
        self._thread = threading.Thread(target=self._grab_loop, name="v4l2-grab", daemon=True)
        self._thread.start()

    @property
    def camera_info(self) -> CameraInfo:
        return self._info

    # -- grab thread ---------------------------------------------------------------------
    def _grab_loop(self) -> None:
        prev_seq: int | None = None
        prev_t: float | None = None
        fails_since = None
        try:
            while not self._stop.is_set():
                ok = all(c.cap.grab() for c in self._caps)
                images = [c.cap.retrieve()[1] if ok else None for c in self._caps]
                if not ok or any(i is None for i in images):
                    if self.is_file:
                        self._put(EndOfStream(f"end of video {self._caps[0].spec}"))
                        return
                    fails_since = fails_since or time.monotonic()
                    if time.monotonic() - fails_since > self.stall_s:
                        self._put(CameraDisconnected(
                            f"{self._info.url}: no frame for {self.stall_s:g} s (unplugged or stalled)"))
                        return
                    time.sleep(0.005)
                    continue
                fails_since = None
                stamps = [c.cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0 for c in self._caps]
                if self.is_file:
                    seq = int(self._caps[0].cap.get(cv2.CAP_PROP_POS_FRAMES)) - 1
                else:
                    seq = next_seq(prev_seq, prev_t, stamps[0], self.fps)
                prev_seq, prev_t = seq, stamps[0]
                self._last_arrival = time.monotonic()
                self._put((seq, stamps, images, self._last_arrival))
        except Exception as exc:  # noqa: BLE001 - an error on the thread must reach the reader
            self._put(CameraDisconnected(f"{self._info.url}: capture failed: {exc}"))

    def _put(self, item: object) -> None:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.05)
                return
            except queue.Full:
                if not self.is_file:  # live: the oldest frame goes; its seq gap is counted
                    try:
                        self._queue.get_nowait()
                    except queue.Empty:
                        pass

    # -- reader side ------------------------------------------------------------------------
    def _read_internal(self, timeout: float | None) -> Frame | None:
        if self._error is not None:
            raise self._error
        try:
            item = self._queue.get(timeout=timeout)
        except queue.Empty:
            self.timeouts += 1
            if not self.is_file and time.monotonic() - self._last_arrival > self.stall_s:
                self._error = CameraDisconnected(f"{self._info.url}: stalled, no frame for {self.stall_s:g} s")
                raise self._error from None
            return None
        if isinstance(item, BaseException):
            self._error = item
            raise item
        seq, stamps, images, arrival = item
        return self._make_frame(seq, stamps, images, arrival)

    def _make_frame(self, seq: int, stamps: list[float], images: list[np.ndarray], arrival: float) -> Frame:
        if len(images) == 1:
            left_c, right_c = split_pair(images[0], self.layout, self.swap)
        else:
            left_c, right_c = images
            if left_c.shape != right_c.shape:
                raise FrameError(f"frame {seq}: left {left_c.shape} and right {right_c.shape} differ")
            if self.fps and abs(stamps[0] - stamps[1]) > 0.5 / self.fps:
                self.sync_errors += 1
        if (left_c.shape[1], left_c.shape[0]) != self.view_size:
            raise FrameError(f"frame {seq}: views are {left_c.shape[1]}x{left_c.shape[0]}, expected "
                             f"{self.view_size[0]}x{self.view_size[1]}")
        grey = [cv2.cvtColor(v, cv2.COLOR_BGR2GRAY) if v.ndim == 3 else v for v in (left_c, right_c)]
        color = left_c if left_c.ndim == 3 else None
        calib = self.calibration
        if calib is not None and calib.maps is not None:
            lx, ly, rx, ry = calib.maps
            grey = [cv2.remap(grey[0], lx, ly, cv2.INTER_LINEAR), cv2.remap(grey[1], rx, ry, cv2.INTER_LINEAR)]
            if color is not None:
                color = cv2.remap(color, lx, ly, cv2.INTER_LINEAR)
        elif color is not None:
            color = np.ascontiguousarray(color)
        meta = {"device_times": stamps} if len(stamps) > 1 else {}
        return Frame(left=grey[0], right=grey[1], seq=seq, device_time=stamps[0], host_time=arrival,
                     color=color, meta=meta)

    def _release(self) -> None:
        for c in self._caps:
            c.cap.release()
        self._caps = []

    def _close_internal(self) -> None:
        self._stop.set()
        thread = getattr(self, "_thread", None)
        if thread is not None:
            thread.join(timeout=2.0)
            if thread.is_alive():
                # a driver stuck inside read(): releasing under it can crash, so leave it
                return
        self._release()

    def stats(self) -> dict[str, int]:
        return {**super().stats(), "timeouts": self.timeouts, "sync_errors": self.sync_errors}


def open_v4l2(parts: SplitResult) -> StereoSource:
    """Factory for ``v4l2://`` (see the module docstring)."""
    spec = url_path(parts)
    if not spec:
        raise CameraURLError(f"v4l2 URL {url_string(parts)!r} names no device; expected {FORM}")
    opts = UrlOptions(parts, ("layout", "width", "height", "fps", "fourcc", "swap", "stall", "calib"), FORM)
    specs = [s for s in spec.split(",") if s]
    calib_arg = opts.str("calib")
    if calib_arg is None:
        raise CameraURLError(
            f"{url_string(parts)!r}: a USB stereo camera needs calib=FILE (its stereo calibration; "
            f"see stereotrav calibrate), or calib=none for raw frames; expected {FORM}"
        )
    calibration = None
    if calib_arg.lower() != "none":
        files = calib_arg.split(",")
        calibration = load_calibration(files if len(files) > 1 else files[0])
    return V4L2Stereo(
        specs,
        layout=opts.str("layout", "sbs", choices=("sbs", "tb")) or "sbs",
        swap=opts.bool("swap", False),
        width=opts.int("width", None, minimum=1), height=opts.int("height", None, minimum=1),
        fps=opts.float("fps", None, minimum=0.1), fourcc=opts.str("fourcc"),
        calibration=calibration, stall_s=opts.float("stall", 3.0, minimum=0.1) or 3.0,
        url=url_string(parts),
    )
