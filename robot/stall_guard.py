"""The camera's watch while the loop is inside perception: a camera stall is answered with STOP
on the wire within ``camera_timeout`` of the last frame, however long that frame's perception
takes on a loaded machine.

While :meth:`RobotLoop.step` runs the pipeline on a frame, nothing in the loop's thread can look
at the camera; at load 15-18 one frame's perception took 200-270 ms, so a stall that began just
after that frame was answered only after it (the 200 ms promise missed). The guard does the
camera wait for the loop during perception only, and only once perception has outlasted
``camera_timeout``: then it reads the camera (so a perception shorter than that changes nothing);
a frame that has arrived is kept for the loop's next step (the newest one: the loop still
prefers a newer one waiting, as a live camera's newest-frame queue gives it) and the watch goes
on from that frame's arrival; if none has arrived, it sends one STOP.

Why a helper thread may do this and nothing else (the rule is: liveness only from the loop):

- It can only stop the base: it sends STOP and nothing else (no GO, DRIVE, HEARTBEAT, ARM).
  The loop learns of it before it decides (:meth:`StallGuard.finish` joins the guard first)
  and drops to STOPPED: GO again needs ``resume_frames`` good frames, decided by the loop.
- It cannot keep a hung loop's base alive: it acts only while a perception call is running
  and sends at most one STOP per call, so a loop that hangs in perception gives the base at
  most one extra valid frame; the deadman still latches FAILSAFE (at most ``camera_timeout``
  later, with the motors already off from that STOP).
- It judges the camera, not the loop: a slow perception with a live camera finds a frame
  waiting and sends nothing, so a loaded machine is not turned into a stopped robot.

It reads its own monotonic clock (never the loop's injected clocks) and is used only on real
time (see ``RobotLoop(stall_guard=...)``): in lock-step simulation and in a recorded run's
replay the camera is read from the loop's thread alone.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)

#: The guard's camera reads are this long (s): how late after ``camera_timeout`` its STOP can be.
SLICE_S = 0.01


class StallGuard:
    """Watches ``camera`` between :meth:`watch` and :meth:`finish` (one perception call), in a
    thread of its own for that call (none is left running between steps)."""

    def __init__(self, camera, stop: Callable[[], object], timeout_s: float) -> None:
        self.camera, self._stop_fn, self.timeout_s = camera, stop, timeout_s
        self._lock = threading.Lock()
        self._watching = threading.Event()
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self._frame = None
        self._error: BaseException | None = None
        self._stopped_at: float | None = None
        self.stops = 0
        self.sent_at: float | None = None  # when the last STOP was handed to the link

    @property
    def reading(self) -> bool:
        """A guard read is still in progress (the loop must not read the camera itself)."""
        if self._thread is not None and not self._thread.is_alive():
            self._thread = None
        return self._thread is not None

    def watch(self, last_arrival: float, timeout_s: float | None = None) -> None:
        """The loop enters perception; the frame it holds arrived at ``last_arrival``. STOP if
        no frame follows within ``timeout_s`` of it (default: the guard's ``timeout_s``)."""
        if self.reading or self._frame is not None or self._error is not None:
            return  # a read-ahead frame is waiting: the camera is not stalled
        self._stopped_at = None
        self._done.clear()
        self._watching.set()
        limit = self.timeout_s if timeout_s is None else timeout_s
        self._thread = threading.Thread(target=self._watch, args=(last_arrival, limit),
                                        name="stall-guard", daemon=True)
        self._thread.start()

    def finish(self) -> float | None:
        """The loop left perception: end the watch; returns when the guard sent STOP
        (monotonic), or None. No STOP can leave the guard after this returns (a STOP being
        sent is waited for); a read still in progress finishes on its own (:meth:`wait_read`)."""
        self._done.set()
        with self._lock:
            self._watching.clear()
            stopped, self._stopped_at = self._stopped_at, None
        return stopped

    def wait_read(self, timeout: float) -> None:
        """Wait up to ``timeout`` for the guard's read in progress (the loop heartbeats between)."""
        if self._thread is not None:
            self._thread.join(timeout)

    def take(self):
        """The frame read ahead (or the camera's exception, raised here), once; else None.
        A newer frame already waiting wins (as from a live camera's newest-frame queue; the
        older one counts as dropped); an error on that read is raised by the next call."""
        if self.reading:
            return None
        frame, err = self._frame, self._error
        self._frame = self._error = None
        if err is not None:
            raise err
        if frame is None:
            return None
        try:
            newer = self.camera.read(timeout=0.0)
        except Exception as exc:  # noqa: BLE001 - e.g. EndOfStream: the loop sees it next read
            self._error, newer = exc, None
        return frame if newer is None else newer

    def _watch(self, last: float, limit: float) -> None:
        from firmware_link.link import block_host_signals

        block_host_signals()  # Ctrl-C and SIGTERM are the loop's (main thread's)
        while True:
            # nothing to do (and no camera read) until the newest frame is ``limit`` old
            if self._done.wait(max(0.0, last + limit - time.monotonic())):
                return
            frame = self._read_or_stop(last)
            if frame is None:
                return
            # a frame came: the newest is kept for the loop (an older one is dropped, as a
            # live camera's newest-frame queue would) and the watch goes on from its arrival
            self._frame = frame
            last = getattr(frame, "host_time", None) or time.monotonic()

    def _read_or_stop(self, last: float):
        """Read until a frame comes (returned) or the watch ends (None); one STOP if the
        first read at the deadline finds nothing."""
        first = True
        while self._watching.is_set():
            try:  # at the deadline, as long as the loop's own read would wait; then in slices
                frame = self.camera.read(timeout=0.005 if first else SLICE_S)
                first = False
            except Exception as exc:  # noqa: BLE001 - handed to the loop, raised in its thread
                self._error = exc
                return None
            if frame is not None:
                return frame
            if self._stopped_at is None:
                with self._lock:  # finish() cannot pass while a STOP is on its way
                    if not self._watching.is_set():
                        return None
                    self.sent_at = time.monotonic()
                    try:
                        self._stop_fn()
                    except Exception as exc:  # noqa: BLE001 - the loop's own STOP follows anyway
                        log.warning("stall guard: STOP failed: %s", exc)
                    self._stopped_at = time.monotonic()
                self.stops += 1
                log.warning("camera: no frame for %.0f ms during perception: STOP sent",
                            (time.monotonic() - last) * 1e3)
        return None
