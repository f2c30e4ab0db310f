"""The simulated link schemes behind ``open_link(url)``: ``pty://`` and ``loop://``.

- ``pty://?deadman_ms=400`` -- starts a :class:`~firmware_link.simbase.SimBase` on a real
  pseudo-terminal and opens its slave with pyserial, exactly like a USB adapter.
- ``loop://?ber=1e-3&drop=1e-4&insert=1e-4&seed=1`` -- a simulated base on an in-process socket
  pair, optionally behind a noisy channel that flips bits, drops and inserts bytes in both
  directions (the lossy-channel tests use it).

They reach the driver only through the URL registry (:data:`firmware_link.LINK_BACKENDS`), so
the host driver (:mod:`firmware_link.link`) and the serial transport import nothing simulated.
"""

from __future__ import annotations

import random
import select
import socket
from urllib.parse import SplitResult

from .errors import LinkDisconnected
from .link import Transport
from .transports import SerialTransport, query_options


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


def open_pty(url: SplitResult, **link_kwargs):
    from . import protocol as P
    from .link import Link
    from .simbase import SimBase

    form = "pty://?deadman_ms=400&boot_id=N"
    q = query_options(url, {"deadman_ms": int, "boot_id": int, "status_ms": int}, form)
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
    q = query_options(url, {"ber": float, "drop": float, "insert": float, "seed": int}, form)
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


__all__ = ["LoopTransport", "NoisyChannel", "open_loop", "open_pty"]
