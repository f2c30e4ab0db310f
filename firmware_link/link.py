"""Host driver: commands with ACK/timeout/retry, heartbeat, link health, reboot and reconnect.

:class:`Link` owns one :class:`Transport` (a byte pipe that can be reopened) and a reader thread
that feeds the pure :class:`~firmware_link.protocol.Decoder`. Commands block until their ACK
arrives, resending the *same* frame (same seq) on timeout; STOP is retried fastest and longest.
When the port goes away (adapter unplugged, pty closed) the reader marks the link disconnected
and keeps trying to reopen it, then sends HELLO; a changed boot id (or a BOOT frame) counts as a
base reboot. The driver knows transports only through this interface: ``serial://`` is in
:mod:`firmware_link.transports`, the simulated ``pty://`` and ``loop://`` in
:mod:`firmware_link.sim_transports`, and :func:`firmware_link.open_link` picks one by URL scheme.
"""

from __future__ import annotations

import math
import os
import signal
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from . import protocol as P
from .errors import (
    CommandRefused,
    LinkClosed,
    LinkDisconnected,
    LinkError,
    LinkTimeout,
    LinkWriteTimeout,
)
from .patterns import SearchPattern, pattern_to_message

__all__ = ["Link", "LinkHealth", "Transport", "block_host_signals"]


def block_host_signals() -> None:
    """Block SIGINT and SIGTERM in the calling (helper) thread, so the kernel hands them to the
    main thread: there they interrupt a blocking call and raise at once. Delivered to a helper
    thread instead, Python only flags them, and a main thread blocked in a system call would
    not see them until that call returns."""
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})


class Transport:
    """A reopenable byte pipe. ``read`` returns b"" on timeout and raises ``OSError`` when gone;
    ``write`` raises :class:`~firmware_link.errors.LinkWriteTimeout` when the other end does
    not take the bytes in bounded time (it never blocks for ever)."""

    description = "transport"

    def open(self) -> None:
        raise NotImplementedError

    def read(self, timeout: float) -> bytes:
        raise NotImplementedError

    def write(self, data: bytes) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


@dataclass(frozen=True)
class LinkHealth:
    """Snapshot of the link's health (see :attr:`Link.health`)."""

    connected: bool
    alive: bool  # a valid frame from the base within ``alive_timeout_s``
    rtt_s: float | None  # last round trip of a command acknowledged at the first attempt
    rtt_median_s: float | None
    crc_errors: int  # frames from the base this host could not decode
    seq_gaps: int  # base frames lost (gaps in the base's transmit seq)
    base_crc_errors: int | None  # the base's own count, from STATUS
    retries: int
    timeouts: int
    reboots: int
    reconnects: int
    boot_id: int | None
    last_rx_age_s: float | None


class _Pending:
    __slots__ = ("seq", "type", "event", "ack")

    def __init__(self, seq: int, msg_type: int) -> None:
        self.seq, self.type = seq, msg_type
        self.event = threading.Event()
        self.ack: P.Ack | None = None


class Link:
    """A connection to one base.

    Parameters
    ----------
    transport : Transport
    ack_timeout_s : float
        Wait per attempt before resending a command.
    retries : int
        Resends after the first attempt (STOP: until ``stop_deadline_s``).
    stop_retry_s, stop_deadline_s : float
        STOP is resent every ``stop_retry_s`` until ACKed or ``stop_deadline_s`` passed.
    auto_heartbeat_s : float or None
        Opt-in (default ``None``: off). If set, the reader thread sends a HEARTBEAT when nothing
        went out for this long. Only for an interactive session that must keep a base moving
        between typed commands: it keeps the deadman fed even when the caller has hung, so a
        control loop never sets it and sends its own heartbeats (the robot loop switches it off
        on any link it is given).
    reconnect_s : float
        Interval between reopen attempts after a disconnect.
    on_reboot : callable, optional
        Called from the reader thread with the new boot id.
    owned : tuple
        Objects with ``close()`` closed together with the link (e.g. a simulated base).
    """

    def __init__(
        self,
        transport: Transport,
        *,
        ack_timeout_s: float = 0.03,
        retries: int = 3,
        stop_retry_s: float = 0.01,
        stop_deadline_s: float = 0.1,
        auto_heartbeat_s: float | None = None,
        alive_timeout_s: float = 0.35,
        reconnect_s: float = 0.2,
        on_reboot: Callable[[int], None] | None = None,
        owned: tuple = (),
        clock: Callable[[], float] = time.monotonic,
        hello: bool = True,
    ) -> None:
        self.transport = transport
        self.ack_timeout_s = ack_timeout_s
        self.retries = retries
        self.stop_retry_s = stop_retry_s
        self.stop_deadline_s = stop_deadline_s
        self.auto_heartbeat_s = auto_heartbeat_s
        self.alive_timeout_s = alive_timeout_s
        self.reconnect_s = reconnect_s
        self.on_reboot = on_reboot
        self.clock = clock
        self._owned = owned
        self._decoder = P.Decoder()
        self._seq = os.urandom(1)[0]  # a restarted host does not repeat the last seq
        self._seq_lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._pending: dict[int, _Pending] = {}
        self._status: P.Status | None = None
        self._status_time: float | None = None
        self._status_cv = threading.Condition()
        self._rtts: deque[float] = deque(maxlen=64)
        self._last_rx: float | None = None
        self._last_tx = 0.0
        self._resync = False  # a write timed out: part of a frame may be in the port
        self.write_timeouts = 0
        self._base_seq: int | None = None
        self.crc_errors = 0
        self.seq_gaps = 0
        self.retry_count = 0
        self.timeout_count = 0
        self.reboots = 0
        self.reconnects = 0
        self.boot_id: int | None = None
        self.boots_seen: list[P.Boot] = []
        self.frames_rx = 0
        self.status_rx = 0
        #: the most recent ACKs received (any seq), for tools and tests
        self.acks: deque[P.Ack] = deque(maxlen=256)
        #: the most recent STATUS frames received
        self.statuses: deque[P.Status] = deque(maxlen=512)
        self._reply_for: int | None = None  # GET_STATUS seq whose STATUS comes next
        self._replies: dict[int, P.Status] = {}
        self._closed = False
        self._connected = False
        #: byte taps: ``callback(direction, data, t)`` with every chunk written ("tx") or read
        #: ("rx"), for recordings; see :meth:`add_tap`
        self._taps: list[Callable[[str, bytes, float], None]] = []
        self.transport.open()
        self._connected = True
        self._write(b"\x00")  # flush whatever half frame the base may hold
        self._stop_evt = threading.Event()
        self._reader = threading.Thread(target=self._run, name="link-reader", daemon=True)
        self._reader.start()
        if hello:
            try:
                self.hello()
            except LinkError:
                pass  # a base that is booting answers later; health shows it

    # ------------------------------------------------------------------ I/O
    def _write(self, data: bytes) -> None:
        """Write ``data``; a timed-out write raises :class:`LinkWriteTimeout` (the link stays
        connected, and the next write starts with a delimiter: the base drops the torn frame)."""
        with self._write_lock:
            if self._resync:
                data = b"\x00" + data
            try:
                self.transport.write(data)
                self._resync = False
            except LinkWriteTimeout:
                self._resync = True
                self.write_timeouts += 1
                raise
            except OSError as exc:
                self._connected = False
                raise LinkDisconnected(f"{self.transport.description}: {exc}") from exc
            self._last_tx = self.clock()
            self._tap("tx", data, self._last_tx)

    def add_tap(self, callback: Callable[[str, bytes, float], None]) -> None:
        """Also hand every chunk of bytes written or read to ``callback(direction, data, t)``
        (``t`` on the link's clock). Called on the writing thread or the reader thread: keep
        it short; an exception in it is ignored so a recorder can never break the link."""
        self._taps = [*self._taps, callback]

    def remove_tap(self, callback: Callable[[str, bytes, float], None]) -> None:
        self._taps = [t for t in self._taps if t is not callback]

    def _tap(self, direction: str, data: bytes, t: float) -> None:
        for tap in self._taps:
            try:
                tap(direction, bytes(data), t)
            except Exception:  # noqa: BLE001 - a recorder must never break the link
                pass

    def _run(self) -> None:
        block_host_signals()
        while not self._stop_evt.is_set():
            if not self._connected:
                if not self._try_reopen():
                    self._stop_evt.wait(self.reconnect_s)
                continue
            try:
                data = self.transport.read(0.01)
            except (OSError, LinkError):
                self._connected = False
                continue
            if data:
                if self._taps:
                    self._tap("rx", data, self.clock())
                self._on_bytes(data)
            hb = self.auto_heartbeat_s
            # no extra heartbeat while a command is in flight: its retries feed the deadman
            if hb is not None and not self._pending and self.clock() - self._last_tx >= hb:
                try:
                    self._send_new(P.Heartbeat())
                except LinkError:
                    pass

    def _try_reopen(self) -> bool:
        try:
            self.transport.close()
        except OSError:
            pass
        try:
            self.transport.open()
        except (OSError, LinkError):
            return False
        self._decoder.reset()
        self._base_seq = None
        self._connected = True
        self.reconnects += 1
        try:
            self._write(b"\x00")
            self._send_new(P.Hello(P.PROTOCOL_VERSION))  # the ACK carries the boot id
        except LinkError:
            pass
        return True

    def _on_bytes(self, data: bytes) -> None:
        now = self.clock()
        for item in self._decoder.feed(data):
            if isinstance(item, P.DecodeErrorRecord):
                self.crc_errors += 1
                continue
            try:
                msg = item.message()
            except LinkError:
                self.crc_errors += 1
                continue
            self.frames_rx += 1
            self._last_rx = now
            if self._base_seq is not None:
                gap = (item.seq - self._base_seq - 1) & 0xFF
                self.seq_gaps += gap
            self._base_seq = item.seq
            if isinstance(msg, P.Ack):
                self.acks.append(msg)
                if msg.acked_type == P.MsgType.GET_STATUS and msg.ok:
                    self._reply_for = msg.acked_seq  # the base sends its STATUS right after
                if msg.acked_type == P.MsgType.HELLO and msg.result in (P.Result.OK, P.Result.BAD_VERSION):
                    self._note_boot_id(msg.value & 0xFFFFFFFF)
                pend = self._pending.get(msg.acked_seq)
                if pend is not None and pend.type == msg.acked_type and pend.ack is None:
                    pend.ack = msg
                    pend.event.set()
            elif isinstance(msg, P.Status):
                self._note_boot_id(msg.boot_id)
                self.status_rx += 1
                self.statuses.append(msg)
                with self._status_cv:
                    if self._reply_for is not None:
                        self._replies[self._reply_for] = msg
                        self._reply_for = None
                        if len(self._replies) > 64:
                            self._replies.pop(next(iter(self._replies)))
                    self._status, self._status_time = msg, now
                    self._status_cv.notify_all()
            elif isinstance(msg, P.Boot):
                self.boots_seen.append(msg)
                self._base_seq = item.seq
                self._note_boot_id(msg.boot_id, forced=True)

    def _note_boot_id(self, boot_id: int, forced: bool = False) -> None:
        """Track the base's boot id; a change, or a BOOT frame after the first, is a reboot."""
        if self.boot_id is None:
            self.boot_id = boot_id
            return
        if boot_id == self.boot_id and not forced:
            return
        self.boot_id = boot_id
        self.reboots += 1
        if self.on_reboot is not None:
            self.on_reboot(boot_id)

    # ------------------------------------------------------------------ commands
    def _next_seq(self) -> int:
        with self._seq_lock:
            self._seq = (self._seq + 1) & 0xFF
            return self._seq

    def _send_new(self, msg: P.Message) -> None:
        """Fire and forget (never waits for an ACK)."""
        self._write(P.encode_frame(msg, self._next_seq()))

    def command(
        self,
        msg: P.Message,
        *,
        timeout_s: float | None = None,
        retries: int | None = None,
        deadline_s: float | None = None,
        check: bool = True,
    ) -> P.Ack:
        """Send ``msg``, wait for its ACK, resend the same frame on timeout.

        Raises
        ------
        LinkTimeout
            No ACK after all attempts (or past ``deadline_s``).
        CommandRefused
            The ACK's result is not OK (only with ``check=True``).
        LinkDisconnected, LinkClosed
        """
        if self._closed:
            raise LinkClosed("link is closed")
        if not self._connected:
            raise LinkDisconnected(f"{self.transport.description} is disconnected")
        per_try = self.ack_timeout_s if timeout_s is None else timeout_s
        tries = 1 + (self.retries if retries is None else retries)
        seq = self._next_seq()
        frame = P.encode_frame(msg, seq)
        pend = _Pending(seq, msg.TYPE)
        self._pending[seq] = pend
        start = self.clock()
        end = None if deadline_s is None else start + deadline_s
        try:
            attempt = 0
            while True:
                sent_at = self.clock()
                # a retry starts with a delimiter: a corrupted tail of an earlier frame cannot
                # swallow it
                self._write(frame if attempt == 0 else b"\x00" + frame)
                wait = per_try if end is None else max(0.0, min(per_try, end - sent_at))
                if pend.event.wait(wait):
                    ack = pend.ack
                    assert ack is not None
                    if attempt == 0:  # Karn: only unambiguous samples
                        self._rtts.append(self.clock() - sent_at)
                    break
                attempt += 1
                out_of_time = end is not None and self.clock() >= end
                if (end is None and attempt >= tries) or out_of_time:
                    self.timeout_count += 1
                    raise LinkTimeout(
                        f"no ACK for {msg.TYPE.name} seq {seq} after {attempt} attempt(s), "
                        f"{(self.clock() - start) * 1000:.1f} ms"
                    )
                self.retry_count += 1
        finally:
            self._pending.pop(seq, None)
        if check and not ack.ok:
            raise CommandRefused(ack)
        return ack

    def send_raw(self, data: bytes) -> None:
        """Write bytes as they are (tests and tools: crafted or corrupted frames)."""
        self._write(data)

    def hello(self) -> P.Ack:
        """Exchange HELLO; returns the ACK (``value & 0xFFFFFFFF`` is the base's boot id)."""
        return self.command(P.Hello(P.PROTOCOL_VERSION))

    def stop(self, deadline_s: float | None = None) -> P.Ack:
        """STOP, resent every ``stop_retry_s`` until ACKed or the deadline (default 100 ms)."""
        return self.command(
            P.Stop(), timeout_s=self.stop_retry_s,
            deadline_s=self.stop_deadline_s if deadline_s is None else deadline_s,
        )

    def arm(self) -> P.Ack:
        return self.command(P.Arm())

    def go(self) -> P.Ack:
        return self.command(P.Go())

    def heartbeat(self) -> P.Ack:
        return self.command(P.Heartbeat())

    def send_heartbeat(self) -> None:
        """One HEARTBEAT from the caller's thread, not waiting for its ACK: the deadman needs
        only the frame, and a control loop must not block on it (link health comes from STATUS)."""
        if self._closed:
            raise LinkClosed("link is closed")
        if not self._connected:
            raise LinkDisconnected(f"{self.transport.description} is disconnected")
        self._send_new(P.Heartbeat())

    def search(self, pattern: SearchPattern) -> P.Ack:
        """Load ``pattern`` (the base starts it on :meth:`go`); ACK ``value`` = number of legs."""
        return self.command(pattern_to_message(pattern))

    def drive(self, v_mps: float, w_radps: float, ttl_s: float) -> P.Ack:
        """Direct drive for ``ttl_s`` seconds (the base clamps to its limits)."""
        if not all(math.isfinite(x) for x in (v_mps, w_radps, ttl_s)) or ttl_s <= 0:
            raise LinkError(f"drive({v_mps}, {w_radps}, {ttl_s}): values must be finite, ttl > 0")
        v = max(-32768, min(32767, round(v_mps * 1000)))
        w = max(-32768, min(32767, round(w_radps * 1000)))
        ttl = max(1, min(65535, round(ttl_s * 1000)))
        return self.command(P.Drive(v, w, ttl))

    def set_heading(self, heading_rad: float) -> P.Ack:
        """Set the base's odometry heading (wrapped to -pi..pi, whole mrad); the base accepts it
        only while stopped (else NOT_STOPPED: :class:`CommandRefused`). ACK ``value`` = mrad."""
        if not math.isfinite(heading_rad):
            raise LinkError(f"set_heading({heading_rad}): must be finite")
        h = round(math.remainder(heading_rad, 2 * math.pi) * 1000)
        return self.command(P.SetHeading(max(-3142, min(3142, h))))

    def set_param(self, param: P.Param | int, value: int) -> int:
        return self.command(P.SetParam(int(param), int(value))).value

    def get_param(self, param: P.Param | int) -> int:
        return self.command(P.GetParam(int(param))).value

    def status_age(self) -> tuple[P.Status | None, float | None]:
        """The latest STATUS and how long ago (s, on this link's clock) it arrived at the host.

        Freshness is judged on the STATUS's own receive time, never on when the caller asks."""
        with self._status_cv:
            st, t = self._status, self._status_time
        if st is None or t is None:
            return None, None
        return st, max(0.0, self.clock() - t)

    def status(self, max_age_s: float | None = None) -> P.Status | None:
        """The latest STATUS (``None`` if none yet, or older than ``max_age_s``)."""
        with self._status_cv:
            st, t = self._status, self._status_time
        if st is None or (max_age_s is not None and self.clock() - t > max_age_s):
            return None
        return st

    def request_status(self, timeout_s: float = 1.0) -> P.Status:
        """GET_STATUS and return the STATUS the base sent in reply (not a periodic one).

        The base sends the STATUS right after the ACK, so ``timeout_s`` only has to cover a host
        that is slow to read it (a loaded machine stalls the reader thread for 100s of ms)."""
        ack = self.command(P.GetStatus())
        end = self.clock() + timeout_s
        with self._status_cv:
            while ack.acked_seq not in self._replies:
                left = end - self.clock()
                if left <= 0:
                    raise LinkTimeout(f"no STATUS after the ACK of GET_STATUS seq {ack.acked_seq}")
                self._status_cv.wait(left)
            return self._replies.pop(ack.acked_seq)

    def wait_status(
        self,
        predicate: Callable[[P.Status], bool],
        timeout_s: float,
        newer_than: float | None = None,
    ) -> P.Status:
        """Block until a STATUS satisfying ``predicate`` arrives; raises :class:`LinkTimeout`."""
        end = self.clock() + timeout_s
        with self._status_cv:
            while True:
                st, t = self._status, self._status_time
                if st is not None and (newer_than is None or (t is not None and t > newer_than)):
                    if predicate(st):
                        return st
                    newer_than = t
                left = end - self.clock()
                if left <= 0:
                    raise LinkTimeout(f"no matching STATUS within {timeout_s:.2f} s (last: {st})")
                self._status_cv.wait(left)

    @property
    def health(self) -> LinkHealth:
        now = self.clock()
        age = None if self._last_rx is None else now - self._last_rx
        rtts = list(self._rtts)
        st = self._status
        return LinkHealth(
            connected=self._connected,
            alive=self._connected and age is not None and age <= self.alive_timeout_s,
            rtt_s=rtts[-1] if rtts else None,
            rtt_median_s=statistics.median(rtts) if rtts else None,
            crc_errors=self.crc_errors,
            seq_gaps=self.seq_gaps,
            base_crc_errors=None if st is None else st.crc_errors,
            retries=self.retry_count,
            timeouts=self.timeout_count,
            reboots=self.reboots,
            reconnects=self.reconnects,
            boot_id=self.boot_id,
            last_rx_age_s=age,
        )

    def close(self) -> None:
        """Stop the reader, close the port and anything the link owns; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._stop_evt.set()
        self._reader.join(timeout=1.0)
        try:
            self.transport.close()
        except OSError:
            pass
        for obj in self._owned:
            obj.close()

    def __enter__(self) -> "Link":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
