"""The stereo source interface every camera backend implements, and the frame it delivers.

Template method (python-can's ``BusABC``): :meth:`StereoSource.read` owns the deadline, the
sequence-gap accounting and the closed check; a backend implements :meth:`_read_internal`.
"""

from __future__ import annotations

import abc
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..calibration import StereoCalibration
from ..errors import CameraDisconnected


@dataclass(frozen=True)
class Frame:
    """One rectified stereo frame.

    ``left``/``right`` are rectified 8-bit grey images of shape ``(rows, cols)``; ``color`` is the
    BGR reference image aligned with ``left`` when the camera has one; ``disparity`` is a
    device-computed map already in :mod:`perception.disparity` format (then the host matcher
    may be skipped). ``device_time`` is the camera's clock (s), ``host_time`` the host's
    monotonic clock at arrival (s).
    """

    left: np.ndarray
    right: np.ndarray
    seq: int
    device_time: float
    host_time: float
    color: np.ndarray | None = None
    disparity: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)``."""
        return (int(self.left.shape[1]), int(self.left.shape[0]))


@dataclass(frozen=True)
class CameraInfo:
    """What a source says about itself."""

    url: str
    backend: str
    calibration: StereoCalibration | None
    fps: float | None = None
    has_color: bool = False
    has_device_disparity: bool = False
    extra: dict[str, Any] = field(default_factory=dict)


class StereoSource(abc.ABC):
    """A context-managed source of :class:`Frame` objects.

    ``read(timeout)`` returns a frame or ``None`` on timeout; raises
    :class:`~perception.errors.CameraDisconnected` once the source is gone or closed.
    ``close()`` may be called any number of times.
    """

    def __init__(self) -> None:
        self._closed = False
        self._last_seq: int | None = None
        self.frames_read = 0
        self.frames_dropped = 0

    @property
    @abc.abstractmethod
    def camera_info(self) -> CameraInfo:
        """Description and calibration of this source."""

    @abc.abstractmethod
    def _read_internal(self, timeout: float | None) -> Frame | None:
        """Return the next frame, or None if none arrived within ``timeout`` seconds."""

    def _close_internal(self) -> None:  # noqa: B027 - optional hook
        """Release the backend's resources (called once)."""

    def read(self, timeout: float | None = 1.0) -> Frame | None:
        if self._closed:
            raise CameraDisconnected(f"{type(self).__name__} is closed")
        frame = self._read_internal(timeout)
        if frame is None:
            return None
        if self._last_seq is not None and frame.seq > self._last_seq + 1:
            self.frames_dropped += frame.seq - self._last_seq - 1
        self._last_seq = frame.seq
        self.frames_read += 1
        return frame

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._close_internal()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> StereoSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self):
        """Frames until the source ends (a replay without loop) or is closed."""
        while True:
            try:
                frame = self.read(timeout=None)
            except CameraDisconnected:
                return
            if frame is not None:
                yield frame


def now() -> float:
    """Host timestamp used for :attr:`Frame.host_time` (monotonic seconds)."""
    return time.monotonic()
