"""Link transports behind ``open_link(url)``: ``serial://``, ``pty://`` and ``loop://``.

- ``serial:///dev/ttyUSB0?baud=115200`` -- pyserial, exclusive open, low-latency mode where the
  driver supports it (FTDI's 16 ms latency timer otherwise dominates the round trip), DTR left
  as pyserial sets it (an Arduino resets; the base boots in FAILSAFE, so that is safe).
- ``pty://?deadman_ms=400`` -- starts a :class:`~firmware_link.simbase.SimBase` on a real
  pseudo-terminal and opens its slave with pyserial, exactly like a USB adapter.
- ``loop://?ber=1e-3&drop=1e-4&insert=1e-4&seed=1`` -- a simulated base on an in-process socket
  pair, optionally behind a noisy channel that flips bits, drops and inserts bytes in both
  directions (the lossy-channel tests use it).
"""

from __future__ import annotations

import os
import random
import select
import socket
from urllib.parse import SplitResult, parse_qs

from .errors import LinkDisconnected, UnknownSchemeError
from .link import Transport


def _query(url: SplitResult, allowed: dict[str, type], form: str) -> dict:
    out = {}
    for key, vals in parse_qs(url.query, keep_blank_values=True).items():
        if key not in allowed:
            raise UnknownSchemeError(f"unknown option {key!r} in {url.geturl()!r}; expected {form}")
        try:
            out[key] = allowed[key](vals[-1])
        except ValueError as exc:
            raise UnknownSchemeError(f"bad value for {key!r} in {url.geturl()!r}: {exc}") from exc
    return out


class SerialTransport(Transport):
    """A serial port through pyserial (also used for pty slaves)."""

    def __init__(self, path: str, baud: int = 115200, exclusive: bool = True) -> None:
        self.path, self.baud, self.exclusive = path, baud, exclusive
        self.description = f"serial port {path}"
        self._port = None
        self.low_latency = False

    def open(self) -> None:
        import serial

        try:
            port = serial.Serial(self.path, self.baud, timeout=0, exclusive=self.exclusive)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkDisconnected(f"cannot open {self.path}: {exc}") from exc
        try:
            port.set_low_latency_mode(True)
            self.low_latency = True
        except (ValueError, OSError, AttributeError, NotImplementedError):
            self.low_latency = False  # ptys and some drivers refuse; that is fine
        self._port = port

    def read(self, timeout: float) -> bytes:
        import serial

        port = self._port
        if port is None:
            raise OSError("port not open")
        try:
            r, _, _ = select.select([port.fileno()], [], [], timeout)
            if not r:
                return b""
            data = port.read(4096)
        except (serial.SerialException, ValueError, TypeError) as exc:
            raise OSError(str(exc)) from exc
        if not data:
            # readable but no data: the device is gone (pyserial signals this as an exception
            # on most versions; keep the check in case it does not)
            raise OSError(f"{self.path}: device disconnected")
        return data

    def write(self, data: bytes) -> None:
        import serial

        port = self._port
        if port is None:
            raise OSError("port not open")
        try:
            port.write(data)
        except (serial.SerialException, ValueError, TypeError) as exc:
            raise OSError(str(exc)) from exc

    def close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception:  # noqa: BLE001 - closing a vanished port may raise anything
                pass


class NoisyChannel:
    """Corrupts a byte stream: bit flips (per bit), byte drops and inserted random bytes.

    Each direction draws from its own seeded generator, so the corruption of one direction does
    not depend on how the reader and writer threads interleave (a seed gives the same errors)."""

    def __init__(self, ber: float = 0.0, drop: float = 0.0, insert: float = 0.0, seed: int = 0):
        self.ber, self.drop, self.insert = ber, drop, insert
        self.rng = random.Random(seed)
        self._rngs = {0: self.rng, 1: random.Random(seed ^ 0x5EED5EED)}
        self.flipped = self.dropped = self.inserted = 0

    def apply(self, data: bytes, direction: int = 0) -> bytes:
        """Corrupt ``data`` travelling in ``direction`` (0 = host to base, 1 = base to host)."""
        if not (self.ber or self.drop or self.insert):
            return data
        rng = self._rngs[direction]
        out = bytearray()
        for b in data:
            if self.insert and rng.random() < self.insert:
                out.append(rng.randrange(256))
                self.inserted += 1
            if self.drop and rng.random() < self.drop:
                self.dropped += 1
                continue
            if self.ber:
                for bit in range(8):
                    if rng.random() < self.ber:
                        b ^= 1 << bit
                        self.flipped += 1
            out.append(b)
        return bytes(out)


class LoopTransport(Transport):
    """In-process simulated base on a socket pair, optionally behind a :class:`NoisyChannel`."""

    def __init__(self, base_kwargs: dict | None = None, channel: NoisyChannel | None = None):
        from .simbase import SimBase

        self.description = "loop://"
        self._host, base_sock = socket.socketpair()
        self._base_sock = base_sock
        self.base = SimBase(base_sock.fileno(), **(base_kwargs or {}))
        self.channel = channel
        self._open = False

    def open(self) -> None:
        if self._host is None:
            raise LinkDisconnected("loop:// was closed")
        if not self._open:
            self.base.start()
            self._open = True

    def read(self, timeout: float) -> bytes:
        if self._host is None:
            raise OSError("closed")
        r, _, _ = select.select([self._host], [], [], timeout)
        if not r:
            return b""
        data = self._host.recv(4096)
        if not data:
            raise OSError("loop base closed")
        return self.channel.apply(data, 1) if self.channel else data

    def write(self, data: bytes) -> None:
        if self._host is None:
            raise OSError("closed")
        self._host.sendall(self.channel.apply(data) if self.channel else data)

    def close(self) -> None:
        # Closing the transport is only done by Link.close(); reopen attempts call close+open,
        # which for loop:// must not tear the base down.
        pass

    def shutdown(self) -> None:
        self.base.close()
        sock, self._host = self._host, None
        if sock is not None:
            sock.close()
        try:
            self._base_sock.detach()  # the SimBase closed the fd itself
        except OSError:
            pass


class _Closer:
    def __init__(self, fn) -> None:
        self.close = fn


def open_serial(url: SplitResult, **link_kwargs):
    from .link import Link

    form = "serial:///dev/ttyUSB0?baud=115200&exclusive=1"
    if not url.path:
        raise UnknownSchemeError(f"serial URL needs a device path: {form}")
    q = _query(url, {"baud": int, "exclusive": int}, form)
    t = SerialTransport(url.path, q.get("baud", 115200), bool(q.get("exclusive", 1)))
    return Link(t, **link_kwargs)


def open_pty(url: SplitResult, **link_kwargs):
    from . import protocol as P
    from .link import Link
    from .simbase import SimBase

    form = "pty://?deadman_ms=400&boot_id=N"
    q = _query(url, {"deadman_ms": int, "boot_id": int, "status_ms": int}, form)
    base = SimBase.on_pty(drivetrain=link_kwargs.pop("drivetrain", None))
    if "boot_id" in q:
        base.core.boot_id = q["boot_id"]
    if "deadman_ms" in q:
        base.core.params[P.Param.DEADMAN_MS] = q["deadman_ms"]
    if "status_ms" in q:
        base.core.params[P.Param.STATUS_PERIOD_MS] = q["status_ms"]
    base.start()
    t = SerialTransport(base.port_path or "", 115200, True)
    try:
        link = Link(t, owned=(base,), **link_kwargs)
    except BaseException:
        base.close()
        raise
    link.sim_base = base  # for tests and tools that want to look inside
    return link


def open_loop(url: SplitResult, **link_kwargs):
    from .link import Link

    form = "loop://?ber=1e-3&drop=1e-4&insert=1e-4&seed=1"
    q = _query(url, {"ber": float, "drop": float, "insert": float, "seed": int}, form)
    channel = None
    if any(q.get(k) for k in ("ber", "drop", "insert")):
        channel = NoisyChannel(q.get("ber", 0.0), q.get("drop", 0.0), q.get("insert", 0.0),
                               q.get("seed", 0))
    base_kwargs = {}
    if "drivetrain" in link_kwargs:
        base_kwargs["drivetrain"] = link_kwargs.pop("drivetrain")
    t = LoopTransport(base_kwargs, channel)
    link = Link(t, owned=(_Closer(t.shutdown),), **link_kwargs)
    link.sim_base = t.base
    return link


__all__ = ["SerialTransport", "LoopTransport", "NoisyChannel", "open_serial", "open_pty",
           "open_loop"]
