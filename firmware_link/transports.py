"""The real link transport behind ``open_link(url)``: ``serial://``.

``serial:///dev/ttyUSB0?baud=115200`` -- pyserial, exclusive open, low-latency mode where the
driver supports it (FTDI's 16 ms latency timer otherwise dominates the round trip), DTR left as
pyserial sets it (an Arduino resets; the base boots in FAILSAFE, so that is safe). The simulated
schemes (``pty://``, ``loop://``) are in :mod:`firmware_link.sim_transports`; both register in
:data:`firmware_link.LINK_BACKENDS`.
"""

from __future__ import annotations

import select
from urllib.parse import SplitResult, parse_qs

from .errors import LinkDisconnected, LinkWriteTimeout, UnknownSchemeError
from .link import Transport


def query_options(url: SplitResult, allowed: dict[str, type], form: str) -> dict:
    """The URL's query options, each converted by ``allowed[key]`` (refused with ``form``)."""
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
    """A serial port through pyserial (also used for pty slaves).

    ``write_timeout_s``: a write the port does not take within this long raises
    :class:`~firmware_link.errors.LinkWriteTimeout` (without it a base that stops reading
    blocks the writer for ever once the port's buffer is full)."""

    #: well below any deadman: a write that cannot go out is an error, not a wait
    WRITE_TIMEOUT_S = 0.1

    def __init__(self, path: str, baud: int = 115200, exclusive: bool = True,
                 write_timeout_s: float = WRITE_TIMEOUT_S) -> None:
        self.path, self.baud, self.exclusive = path, baud, exclusive
        self.write_timeout_s = write_timeout_s
        self.description = f"serial port {path}"
        self._port = None
        self.low_latency = False

    def open(self) -> None:
        import serial

        try:
            port = serial.Serial(self.path, self.baud, timeout=0, exclusive=self.exclusive,
                                 write_timeout=self.write_timeout_s)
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
        except serial.SerialTimeoutException as exc:
            raise LinkWriteTimeout(f"{self.path}: the port took no bytes for "
                                   f"{self.write_timeout_s * 1000:.0f} ms") from exc
        except (serial.SerialException, ValueError, TypeError) as exc:
            raise OSError(str(exc)) from exc

    def close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception:  # noqa: BLE001 - closing a vanished port may raise anything
                pass


def open_serial(url: SplitResult, **link_kwargs):
    from .link import Link

    form = "serial:///dev/ttyUSB0?baud=115200&exclusive=1&write_timeout_ms=100"
    if not url.path:
        raise UnknownSchemeError(f"serial URL needs a device path: {form}")
    q = query_options(url, {"baud": int, "exclusive": int, "write_timeout_ms": int}, form)
    wt = q.get("write_timeout_ms")
    t = SerialTransport(url.path, q.get("baud", 115200), bool(q.get("exclusive", 1)),
                        SerialTransport.WRITE_TIMEOUT_S if wt is None else wt / 1000)
    return Link(t, **link_kwargs)


__all__ = ["SerialTransport", "open_serial", "query_options"]
