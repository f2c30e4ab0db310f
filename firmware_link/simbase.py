"""The simulated robot base: the protocol's state machine, pattern executor and a drivetrain.

:class:`BaseCore` is pure (bytes and time in, bytes out; the clock is an argument), so tests can
drive it deterministically; :class:`SimBase` runs a core in a thread on a file descriptor -- the
master side of a real pseudo-terminal (:meth:`SimBase.on_pty`) or one end of a socket pair -- and
is what ``pty://`` / ``loop://`` and ``stereotrav base-sim --pty`` start. It implements
PROTOCOL.md exactly as the C firmware does (the same conformance suite runs against both).
"""

from __future__ import annotations

import errno
import math
import os
import select
import struct
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from . import protocol as P
from .drivetrain import Drivetrain, KinematicDiffDrive
from .errors import MessageError, PatternError
from .patterns import SearchPattern, leg_count, pattern_from_message, waypoints

__all__ = ["BaseCore", "SimBase", "PatternExecutor"]

# Executor gains, shared with firmware/base.c.
ARRIVE_M = 0.02  # a waypoint closer than this is reached
TURN_IN_PLACE_RAD = 0.15  # heading error above which the base turns on the spot
K_HEADING = 5.0  # rad/s per rad of heading error
K_DIST = 4.0  # 1/s: m/s per m to the waypoint (slows down on arrival)
DEDUP_DEPTH = 4  # frames remembered for duplicate detection
EPS = 1e-6  # s
HEADING_MAX_MRAD = 3142  # SET_HEADING's range: -pi..pi in whole mrad


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _clamp(x: float, lim: float) -> float:
    return max(-lim, min(lim, x))


class PatternExecutor:
    """Follows a pattern's waypoints from the base's own odometry (turn, then drive the leg)."""

    def __init__(self, pattern: SearchPattern, origin: tuple[float, float]) -> None:
        self.pattern = pattern
        self.points = waypoints(pattern, origin)
        self.legs = leg_count(pattern)
        self.leg = 0

    @property
    def done(self) -> bool:
        return self.leg >= self.legs

    def along(self, x: float, y: float) -> float:
        """Distance along the current leg (projection), metres."""
        if self.done:
            return 0.0
        (ax, ay), (bx, by) = self.points[self.leg], self.points[self.leg + 1]
        lx, ly = bx - ax, by - ay
        n = math.hypot(lx, ly)
        return 0.0 if n == 0 else ((x - ax) * lx + (y - ay) * ly) / n

    def command(
        self, pose: tuple[float, float, float], max_v: float, max_w: float
    ) -> tuple[float, float]:
        """Velocity command for ``pose``; advances past reached waypoints."""
        x, y, th = pose
        while not self.done:
            (ax, ay), (bx, by) = self.points[self.leg], self.points[self.leg + 1]
            seg = math.hypot(bx - ax, by - ay)
            dist = math.hypot(bx - x, by - y)
            if dist < ARRIVE_M or (seg > 0 and self.along(x, y) >= seg):
                self.leg += 1
                continue
            err = _wrap(math.atan2(by - y, bx - x) - th)
            w = _clamp(K_HEADING * err, max_w)
            if abs(err) > TURN_IN_PLACE_RAD:
                return 0.0, w
            v = min(self.pattern.speed_mps, max_v, K_DIST * dist)
            return v, w
        return 0.0, 0.0


@dataclass
class _Params:
    values: dict[P.Param, int]

    def __getitem__(self, p: P.Param) -> int:
        return self.values[p]


class BaseCore:
    """The base's protocol state machine, pure: call :meth:`receive` and :meth:`tick`.

    Parameters
    ----------
    drivetrain : Drivetrain, optional
        What the base moves (default :class:`KinematicDiffDrive`).
    boot_id : int, optional
        32-bit id that changes every boot (default random).
    now : float
        Boot time on the caller's clock, seconds.
    """

    def __init__(
        self,
        drivetrain: Drivetrain | None = None,
        boot_id: int | None = None,
        now: float = 0.0,
        battery_mv: int = 7400,
        reset_cause: int = 1,
    ) -> None:
        self.drivetrain = drivetrain if drivetrain is not None else KinematicDiffDrive()
        self.boot_id = int.from_bytes(os.urandom(4), "little") if boot_id is None else boot_id
        self.boot_time = now
        self.reset_cause = reset_cause
        self.params = {p: lim[0] for p, lim in P.PARAM_LIMITS.items()}
        self.state = P.State.FAILSAFE
        self.faults = P.Fault.BOOT
        self.decoder = P.Decoder()
        self.rx_frames = 0
        self.crc_errors = 0
        self.tx_seq = 0
        self.battery_mv = battery_mv
        self.executor: PatternExecutor | None = None
        # SET_HEADING: the odometry frame the base reports = this rigid transform of the
        # drivetrain's (rotation, then offset), so a drivetrain that integrates its own pose
        # (the simulated world's wheel odometry) needs no setter
        self._odom_rot = 0.0
        self._odom_off = (0.0, 0.0)
        self.v_cmd = 0.0
        self.w_cmd = 0.0
        self._v_target = 0.0
        self._w_target = 0.0
        self.drive_until = 0.0
        self.last_valid = now
        self.last_tick = now
        self.last_status = now
        #: base-clock time the deadman last latched FAILSAFE (None: never), for tests and tools
        self.deadman_time: float | None = None
        # The last DEDUP_DEPTH CRC-valid frames and their ACKs: a retry is answered, not re-run,
        # even if a heartbeat slipped in between the original and the retry.
        self._recent: list[tuple[tuple[int, bytes], P.Ack]] = []
        self.executed = 0  # commands executed (not counting duplicates)
        #: (seq, type, payload) of the last commands executed, newest last (for tests and tools)
        self.journal: deque[tuple[int, int, bytes]] = deque(maxlen=4096)

    # ------------------------------------------------------------------ output helpers
    def _frame(self, msg: P.Message) -> bytes:
        out = P.encode_frame(msg, self.tx_seq)
        self.tx_seq = (self.tx_seq + 1) & 0xFF
        return out

    def boot_frames(self) -> list[bytes]:
        """The BOOT announcement sent once at start."""
        return [self._frame(P.Boot(P.PROTOCOL_VERSION, self.boot_id, self.state, self.reset_cause))]

    def odometry(self) -> tuple[float, float, float]:
        """The base's odometry pose: the drivetrain's, in the frame SET_HEADING last set."""
        x, y, th = self.drivetrain.pose()
        c, s = math.cos(self._odom_rot), math.sin(self._odom_rot)
        return (c * x - s * y + self._odom_off[0], s * x + c * y + self._odom_off[1],
                _wrap(th + self._odom_rot))

    def _set_heading(self, heading: float) -> None:
        """Rotate the odometry frame about the base's position so its heading is ``heading``."""
        x, y, th = self.odometry()
        xd, yd, _ = self.drivetrain.pose()
        self._odom_rot = _wrap(self._odom_rot + _wrap(heading - th))
        c, s = math.cos(self._odom_rot), math.sin(self._odom_rot)
        self._odom_off = (x - (c * xd - s * yd), y - (s * xd + c * yd))

    def status(self, now: float) -> P.Status:
        x, y, th = self.odometry()
        ex = self.executor
        leg, legs, along = (0, 0, 0.0)
        if ex is not None:
            leg, legs, along = ex.leg, ex.legs, ex.along(x, y)
        return P.Status(
            self.state, int(self.faults), self.rx_frames & 0xFFFF, self.crc_errors & 0xFFFF,
            _i32(round(x * 1000)), _i32(round(y * 1000)), round(_wrap(th) * 1000),
            _i16(round(self.v_cmd * 1000)), _i16(round(self.w_cmd * 1000)),
            min(leg, 255), min(legs, 255), _i32(round(along * 1000)), self.battery_mv,
            self.boot_id, int((now - self.boot_time) * 1000) & 0xFFFFFFFF,
        )

    # ------------------------------------------------------------------ motion helpers
    def _halt(self) -> None:
        """Motors to zero at once (STOP, failsafe, TTL: not ramped)."""
        self.v_cmd = self.w_cmd = self._v_target = self._w_target = 0.0
        self.drivetrain.set_velocity(0.0, 0.0)

    def _pattern_pending(self) -> bool:
        return self.executor is not None and not self.executor.done

    def _stopped_state(self) -> P.State:
        return P.State.PAUSED if self._pattern_pending() else P.State.IDLE

    # ------------------------------------------------------------------ input
    def receive(self, data: bytes, now: float) -> list[bytes]:
        """Feed received bytes; returns the frames to send (ACKs, STATUS for GET_STATUS)."""
        out: list[bytes] = []
        for item in self.decoder.feed(data):
            if isinstance(item, P.DecodeErrorRecord):
                self.crc_errors += 1  # every undecodable frame: no reply
                continue
            out += self._handle(item, now)
        return out

    def _handle(self, frame: P.Frame, now: float) -> list[bytes]:
        self._check_deadlines(now)  # a frame that arrives after a deadline does not undo it
        self.rx_frames += 1
        self.last_valid = now  # any CRC-valid frame proves the host is alive
        key = (frame.seq, struct.pack("<B", frame.type) + frame.payload)
        for old_key, old_ack in self._recent:
            if old_key == key:
                # A retry of a command already executed: acknowledge again, do not execute.
                out = [self._frame(old_ack)]
                if frame.type == P.MsgType.GET_STATUS:
                    out.append(self._frame(self.status(now)))
                return out
        result, value = self._execute(frame, now)
        ack = P.Ack(frame.seq, frame.type, result, self.state, value)
        self._recent = [(key, ack), *self._recent[: DEDUP_DEPTH - 1]]
        out = [self._frame(ack)]
        if frame.type == P.MsgType.GET_STATUS and result == P.Result.OK:
            out.append(self._frame(self.status(now)))
        return out

    def _execute(self, frame: P.Frame, now: float) -> tuple[P.Result, int]:
        if frame.type >= 0x80:
            return P.Result.UNKNOWN_TYPE, 0
        try:
            msg = P.parse_message(frame)
        except MessageError as exc:
            return (P.Result.BAD_LENGTH if exc.reason == "payload" else P.Result.UNKNOWN_TYPE), 0
        self.executed += 1
        self.journal.append((frame.seq, frame.type, frame.payload))
        S = P.State
        armed = self.state != S.FAILSAFE
        if isinstance(msg, P.Hello):
            res = P.Result.OK if msg.version == P.PROTOCOL_VERSION else P.Result.BAD_VERSION
            return res, struct.unpack("<i", struct.pack("<I", self.boot_id))[0]
        if isinstance(msg, (P.Heartbeat, P.GetStatus)):
            return P.Result.OK, 0
        if isinstance(msg, P.Stop):
            self._halt()
            if self.state in (S.DRIVING, S.SEARCHING):
                self.state = self._stopped_state()
            return P.Result.OK, 0
        if isinstance(msg, P.Arm):
            if self.state == S.FAILSAFE:
                self.state = self._stopped_state()
            self.faults &= ~(P.Fault.DEADMAN | P.Fault.BOOT | P.Fault.TTL_EXPIRED)
            return P.Result.OK, 0
        if isinstance(msg, P.SetParam):
            try:
                pid = P.Param(msg.param)
            except ValueError:
                return P.Result.UNKNOWN_PARAM, 0
            _, lo, hi = P.PARAM_LIMITS[pid]
            if not lo <= msg.value <= hi:
                return P.Result.BAD_VALUE, self.params[pid]
            self.params[pid] = msg.value
            return P.Result.OK, msg.value
        if isinstance(msg, P.GetParam):
            try:
                return P.Result.OK, self.params[P.Param(msg.param)]
            except ValueError:
                return P.Result.UNKNOWN_PARAM, 0
        if not armed:
            return P.Result.NOT_ARMED, 0
        if isinstance(msg, P.Drive):
            if msg.ttl_ms == 0:
                return P.Result.BAD_VALUE, 0
            ttl = min(msg.ttl_ms, self.params[P.Param.MAX_TTL_MS]) / 1000
            vmax = self.params[P.Param.MAX_SPEED_MM_S] / 1000
            wmax = self.params[P.Param.MAX_ANGULAR_MRAD_S] / 1000
            self._v_target = _clamp(msg.v_mm_s / 1000, vmax)
            self._w_target = _clamp(msg.w_mrad_s / 1000, wmax)
            self.drive_until = now + ttl
            self.faults &= ~P.Fault.TTL_EXPIRED
            self.state = S.DRIVING
            return P.Result.OK, 0
        if isinstance(msg, P.Search):
            try:
                pattern = pattern_from_message(msg)
            except PatternError:
                return P.Result.BAD_VALUE, 0
            self._halt()
            x, y, _ = self.odometry()
            self.executor = PatternExecutor(pattern, (x, y))
            self.faults &= ~(P.Fault.PATTERN_DONE | P.Fault.TTL_EXPIRED)
            self.state = S.PAUSED
            return P.Result.OK, self.executor.legs
        if isinstance(msg, P.SetHeading):
            if self.state in (S.DRIVING, S.SEARCHING):
                return P.Result.NOT_STOPPED, 0
            if abs(msg.heading_mrad) > HEADING_MAX_MRAD:
                return P.Result.BAD_VALUE, 0
            self._set_heading(msg.heading_mrad / 1000)
            return P.Result.OK, msg.heading_mrad
        if isinstance(msg, P.Go):
            if not self._pattern_pending():
                return P.Result.NO_PATTERN, 0
            self.state = S.SEARCHING
            return P.Result.OK, 0
        return P.Result.UNKNOWN_TYPE, 0  # pragma: no cover - every host type handled above

    # ------------------------------------------------------------------ time
    def _check_deadlines(self, now: float) -> None:
        """Deadman and TTL; run on every tick *and* before a frame is handled."""
        S = P.State
        # (EPS: compare times as the firmware's integer milliseconds do, immune to float rounding)
        if self.state != S.FAILSAFE and now - self.last_valid > self.params[P.Param.DEADMAN_MS] / 1000 + EPS:
            self._halt()
            self.state = S.FAILSAFE
            self.faults |= P.Fault.DEADMAN
            self.deadman_time = now
        if self.state == S.DRIVING and now >= self.drive_until - EPS:
            self._halt()
            self.faults |= P.Fault.TTL_EXPIRED
            self.state = self._stopped_state()

    def tick(self, now: float) -> list[bytes]:
        """Advance to ``now``: deadman, TTL, pattern executor, drivetrain, periodic STATUS."""
        dt = max(0.0, now - self.last_tick)
        self.last_tick = now
        S = P.State
        self._check_deadlines(now)
        if self.state == S.SEARCHING and self.executor is not None:
            vmax = self.params[P.Param.MAX_SPEED_MM_S] / 1000
            wmax = self.params[P.Param.MAX_ANGULAR_MRAD_S] / 1000
            self._v_target, self._w_target = self.executor.command(
                self.odometry(), vmax, wmax
            )
            if self.executor.done:
                self._halt()
                self.faults |= P.Fault.PATTERN_DONE
                self.state = S.IDLE
        if self.state in (S.DRIVING, S.SEARCHING):
            # Ramp towards the target within the acceleration limit (stops are not ramped).
            a = self.params[P.Param.MAX_ACCEL_MM_S2] / 1000 * dt
            self.v_cmd += _clamp(self._v_target - self.v_cmd, a)
            aw = a / max(self.params[P.Param.WHEEL_BASE_MM] / 2000, 1e-3)
            self.w_cmd += _clamp(self._w_target - self.w_cmd, aw)
            self.drivetrain.set_velocity(self.v_cmd, self.w_cmd)
        self.drivetrain.step(dt)
        out: list[bytes] = []
        period = self.params[P.Param.STATUS_PERIOD_MS] / 1000
        if now - self.last_status >= period - EPS:
            # on a fixed grid, so a late thread does not lower the rate; no bursts to catch up
            self.last_status = now if now - self.last_status > 2 * period else self.last_status + period
            out.append(self._frame(self.status(now)))
        return out


def _i32(v: int) -> int:
    return max(-(2**31), min(2**31 - 1, v))


def _i16(v: int) -> int:
    return max(-32768, min(32767, v))


class SimBase:
    """A :class:`BaseCore` served on a file descriptor by a background thread.

    Parameters
    ----------
    fd : int
        Read/write descriptor (pty master, socket); set non-blocking here.
    core : BaseCore, optional
    tick_s : float
        Control period (the deadman and TTL resolve to this).
    clock : callable
        Monotonic seconds (injectable).
    """

    STALL_S = 0.02  # a tick this late is recorded in :attr:`stalls`

    def __init__(
        self,
        fd: int,
        core: BaseCore | None = None,
        *,
        tick_s: float = 0.005,
        clock: Callable[[], float] = time.monotonic,
        drivetrain: Drivetrain | None = None,
        close_fds: tuple[int, ...] = (),
    ) -> None:
        self.fd = fd
        self.clock = clock
        self.core = core if core is not None else BaseCore(drivetrain, now=clock())
        self.tick_s = tick_s
        self.port_path: str | None = None
        self._close_fds = (fd, *close_fds)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.lock = threading.Lock()  # hold it to inspect or change the core from outside
        self.dropped_tx = 0
        self._rx_gate = threading.Lock()  # held around each read: see :attr:`reading`
        #: (from, to) on the base's clock of each tick the thread ran more than STALL_S late (the
        #: host did not schedule it: a real base's timer does not stall), newest last, for tests
        self.stalls: deque[tuple[float, float]] = deque(maxlen=256)
        self._reading = True
        os.set_blocking(fd, False)

    @property
    def reading(self) -> bool:
        """False: the base stops reading its port (a hung UART receive, for fault injection)
        while it keeps ticking and sending STATUS; what the host writes piles up in the port.
        Setting it waits for a read in progress: once ``reading = False`` returns, the base
        reads no byte more (its thread may be woken by bytes already, mid-``select``)."""
        return self._reading

    @reading.setter
    def reading(self, value: bool) -> None:
        with self._rx_gate:
            self._reading = bool(value)

    @classmethod
    def on_pty(cls, **kwargs) -> "SimBase":
        """Open a real pseudo-terminal and serve on its master; ``port_path`` is the slave."""
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo or line editing before the host opens the port
        base = cls(master, close_fds=(slave,), **kwargs)
        base.port_path = os.ttyname(slave)
        return base

    def start(self) -> "SimBase":
        if self._thread is None:
            with self.lock:
                self.core.last_tick = self.core.last_valid = self.clock()
                self._write(self.core.boot_frames())
            self._thread = threading.Thread(target=self._run, name="simbase", daemon=True)
            self._thread.start()
        return self

    def _write(self, frames: list[bytes]) -> None:
        for f in frames:
            try:
                os.write(self.fd, f)
            except BlockingIOError:
                self.dropped_tx += 1  # nobody reading: a UART drops bytes too
            except OSError:
                self.dropped_tx += 1

    def _run(self) -> None:
        from .link import block_host_signals

        block_host_signals()  # in a host's process (tests, loop://) its signals are the host's
        next_tick = self.clock()
        while not self._stop.is_set():
            timeout = max(0.0, next_tick - self.clock())
            try:
                r, _, _ = select.select([self.fd] if self._reading else [], [], [], timeout)
            except (OSError, ValueError):
                return
            if r:
                try:
                    with self._rx_gate:  # a select begun while reading does not read after
                        data = os.read(self.fd, 4096) if self._reading else b""
                except BlockingIOError:
                    data = b""
                except OSError as exc:
                    if exc.errno != errno.EIO:
                        return
                    data = b""
                    time.sleep(self.tick_s)
                if data:
                    with self.lock:
                        self._write(self.core.receive(data, self.clock()))
            now = self.clock()
            if now - next_tick > self.STALL_S:
                self.stalls.append((next_tick, now))
            if now >= next_tick:
                with self.lock:
                    self._write(self.core.tick(now))
                next_tick = max(next_tick + self.tick_s, now)

    def close(self) -> None:
        """Stop serving and close the descriptors (for a pty: the "adapter" is unplugged)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        for fd in self._close_fds:
            try:
                os.close(fd)
            except OSError:
                pass
        self._close_fds = ()

    def __enter__(self) -> "SimBase":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
