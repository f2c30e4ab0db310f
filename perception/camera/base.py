"""The stereo source interface every camera backend implements, and the frame it delivers.

Template method (python-can's ``BusABC``): :meth:`StereoSource.read` owns the deadline, the
sequence-gap accounting and the closed check; a backend implements :meth:`_read_internal`.
"""

from __future__ import annotations

import abc
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import SplitResult, parse_qsl

import numpy as np

from ..calibration import StereoCalibration
from ..errors import CameraDisconnected, CameraError, FrameError


class EndOfStream(CameraDisconnected):
    """A finite source (a replay without ``loop``) has delivered its last frame."""


class CameraURLError(CameraError, ValueError):
    """A camera URL with a bad path or option; the message quotes the expected form."""


@dataclass(frozen=True)
class Frame:
    """One rectified stereo frame.

    ``left``/``right`` are rectified 8-bit grey images of shape ``(rows, cols)``; ``color`` is the
    BGR reference image aligned with ``left`` when the camera has one; ``disparity`` is a
    device-computed map already in :mod:`perception.disparity` format (then the host matcher
    may be skipped). ``device_time`` is the camera's clock (s), ``host_time`` the host's
    monotonic clock at arrival (s). ``gyro`` holds the camera's gyroscope samples since the
    previous frame, float64 ``(N, 4)``: time on the camera's clock (s) and the angular rate
    about the IMU's x, y, z axes (rad/s, :attr:`CameraInfo.extra` ``"gyro_up"`` names the
    robot's up axis in them); None when the camera has no gyroscope (or the recording none).
    """

    left: np.ndarray
    right: np.ndarray
    seq: int
    device_time: float
    host_time: float
    color: np.ndarray | None = None
    disparity: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    gyro: np.ndarray | None = None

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
        #: frames lost between two delivered ones (sequence gaps), summed
        self.frames_dropped = 0
        #: frames that arrived but could not be used (each also raised :class:`FrameError`)
        self.frame_errors = 0

    @property
    @abc.abstractmethod
    def camera_info(self) -> CameraInfo:
        """Description and calibration of this source."""

    @abc.abstractmethod
    def _read_internal(self, timeout: float | None) -> Frame | None:
        """Return the next frame, or None if none arrived within ``timeout`` seconds."""

    def _close_internal(self) -> None:
        """Release the backend's resources (called once)."""

    def read(self, timeout: float | None = 1.0) -> Frame | None:
        """The next frame, or None when none arrived within ``timeout`` seconds (None = wait).

        Raises :class:`~perception.errors.FrameError` for a frame that cannot be used (the
        source stays usable; the next read moves on), :class:`EndOfStream` at the end of a
        finite source, :class:`~perception.errors.CameraDisconnected` once gone or closed.
        """
        if self._closed:
            raise CameraDisconnected(f"{type(self).__name__} is closed")
        try:
            frame = self._read_internal(timeout)
        except FrameError:
            self.frame_errors += 1
            raise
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

    def stats(self) -> dict[str, int]:
        """Counters for health reporting: frames read, dropped (sequence gaps), unusable."""
        return {"frames_read": self.frames_read, "frames_dropped": self.frames_dropped,
                "frame_errors": self.frame_errors}

    def __iter__(self):
        """Frames until a finite source ends or the source is closed.

        A source that goes away (unplugged, stalled) raises its
        :class:`~perception.errors.CameraDisconnected` rather than ending the loop quietly;
        a :class:`FrameError` also propagates (the next iteration would continue).
        """
        while not self._closed:
            try:
                frame = self.read(timeout=None)
            except EndOfStream:
                return
            except CameraDisconnected:
                if self._closed:
                    return
                raise
            if frame is not None:
                yield frame


def now() -> float:
    """Host timestamp used for :attr:`Frame.host_time` (monotonic seconds)."""
    return time.monotonic()


def url_path(parts: SplitResult) -> str:
    """The file-system path of ``scheme://PATH``: ``replay:///abs`` and ``replay://rel/dir`` both work."""
    return parts.netloc + parts.path if parts.netloc else parts.path


def url_string(parts: SplitResult) -> str:
    """The URL as the user wrote it (``geturl()`` drops the ``//`` of ``replay:///abs``)."""
    return f"{parts.scheme}://{parts.netloc}{parts.path}" + (f"?{parts.query}" if parts.query else "")


class UrlOptions:
    """The ``?key=value`` options of a camera URL, validated against the keys a backend knows.

    Each getter converts and range-checks one option; a bad value or an unknown key raises
    :class:`CameraURLError` quoting ``form`` (the backend's expected URL form).
    """

    def __init__(self, parts: SplitResult, known: Iterable[str], form: str) -> None:
        self.form = form
        self.url = url_string(parts)
        try:
            pairs = parse_qsl(parts.query, keep_blank_values=True, strict_parsing=bool(parts.query))
        except ValueError:
            raise CameraURLError(f"cannot parse options of {self.url!r}; expected {form}") from None
        self.values: dict[str, str] = {}
        known = set(known)
        for key, value in pairs:
            if key not in known:
                raise CameraURLError(
                    f"unknown option {key!r} in {self.url!r}; expected {form} "
                    f"(options: {', '.join(sorted(known))})"
                )
            self.values[key] = value

    def _bad(self, key: str, why: str) -> CameraURLError:
        return CameraURLError(f"option {key}={self.values.get(key)!r} in {self.url!r}: {why}; expected {self.form}")

    def str(self, key: str, default: str | None = None, choices: Iterable[str] | None = None) -> str | None:
        v = self.values.get(key, default)
        if v is not None and choices is not None and v not in set(choices):
            raise self._bad(key, f"must be one of {', '.join(choices)}")
        return v

    def float(self, key: str, default: float | None, minimum: float | None = None) -> float | None:
        if key not in self.values:
            return default
        try:
            v = float(self.values[key])
        except ValueError:
            raise self._bad(key, "not a number") from None
        if np.isnan(v) or (minimum is not None and v < minimum):
            raise self._bad(key, f"must be >= {minimum}")
        return v

    def int(self, key: str, default: int | None, minimum: int | None = None) -> int | None:
        if key not in self.values:
            return default
        try:
            v = int(self.values[key])
        except ValueError:
            raise self._bad(key, "not an integer") from None
        if minimum is not None and v < minimum:
            raise self._bad(key, f"must be >= {minimum}")
        return v

    def bool(self, key: str, default: bool) -> bool:
        if key not in self.values:
            return default
        v = self.values[key].lower()
        if v in ("1", "true", "yes", "on", ""):
            return True
        if v in ("0", "false", "no", "off"):
            return False
        raise self._bad(key, "must be 0 or 1")


class _Raiser:
    """A job that re-raises an error met while producing jobs, in its place in the order."""

    def __init__(self, exc: BaseException) -> None:
        self.exc = exc

    def __call__(self) -> Any:
        raise self.exc


class Prefetcher:
    """Run decode jobs ahead of the reader on a small thread pool, delivering results in order.

    ``jobs`` yields zero-argument callables (each decodes one frame); ``get(timeout)`` returns the
    next result, None if it is not ready within ``timeout``, re-raises the job's exception (a
    :class:`FrameError` for that frame only; later jobs continue), and raises ``end()`` (default
    :class:`EndOfStream`) once the jobs run out. OpenCV's decoders release the GIL, so two workers decode two frames at once.
    ``depth=0`` runs each job inline on the reader's thread.
    """

    _END = object()

    def __init__(self, jobs: Iterable[Any], *, depth: int = 4, workers: int = 2,
                 end: Any = None) -> None:
        import collections
        from concurrent.futures import ThreadPoolExecutor

        self._jobs = iter(jobs)
        self._depth = max(0, int(depth))
        self._end = end
        self._exhausted = False
        self._queue: collections.deque = collections.deque()
        self._pool = ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="replay-decode") \
            if self._depth else None
        self._fill()

    def _next_job(self) -> Any:
        if self._exhausted:
            return self._END
        try:
            return next(self._jobs)
        except StopIteration:
            self._exhausted = True
            return self._END
        except Exception as exc:  # noqa: BLE001 - any producer error is delivered in order
            self._exhausted = True
            return _Raiser(exc)

    def _fill(self) -> None:
        if self._pool is None:
            return
        while len(self._queue) < self._depth and not self._exhausted:
            job = self._next_job()
            if job is self._END:
                break
            self._queue.append(self._pool.submit(job))

    def get(self, timeout: float | None) -> Any:
        from concurrent.futures import TimeoutError as FutureTimeout

        if self._pool is None:
            job = self._next_job()
            if job is self._END:
                raise self._end_error()
            return job()
        if not self._queue:
            raise self._end_error()
        head = self._queue[0]
        try:
            result = head.result(timeout=timeout)
        except FutureTimeout:
            return None
        except BaseException:
            self._queue.popleft()
            self._fill()
            raise
        self._queue.popleft()
        self._fill()
        return result

    def _end_error(self) -> BaseException:
        return self._end() if callable(self._end) else EndOfStream("end of stream")

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
            self._queue.clear()
