"""Shared helpers for the link tests: the two bases the conformance suite runs against.

``SimTarget`` serves the Python simulated base on a real pseudo-terminal; ``FirmwareTarget``
runs the C firmware on an emulated ATmega328P under simavr (built once per test session into a
temporary directory by :mod:`firmware_link.emulator`, its UART bridged to a pty by
``tests/firmware/harness.c``). ``HardwareTarget`` is a real base on ``STEREOTRAV_SERIAL_PORT``. All expose ``url`` (``serial://<pty>``), ``reset()`` and ``close()``.
"""

from __future__ import annotations

import contextlib
import functools
import os
import subprocess
from pathlib import Path

import pytest

from firmware_link import emulator
from firmware_link.simbase import BaseCore, SimBase


class SimTarget:
    name = "sim"

    def __init__(self) -> None:
        self.base = SimBase.on_pty().start()
        self.url = f"serial://{self.base.port_path}"

    def reset(self) -> None:
        with self.base.lock:
            self.base.core = BaseCore(now=self.base.clock())
            self.base._write(self.base.core.boot_frames())

    def close(self) -> None:
        self.base.close()


@functools.lru_cache(maxsize=1)
def _build() -> dict[str, Path]:
    return emulator.build()


def need_firmware() -> tuple[Path, Path, Path]:
    """(elf, host library, harness), built once; skips with the reason if impossible here."""
    why = emulator.missing()
    if why:
        pytest.skip(why)
    try:
        p = _build()
    except subprocess.CalledProcessError as exc:  # a build error is a failure, not a skip
        pytest.fail(f"firmware build failed: {exc.stderr or exc.stdout}")
    return p["elf"], p["host_lib"], p["harness"]


@functools.lru_cache(maxsize=1)
def _build_host() -> Path:
    import tempfile

    out = Path(tempfile.mkdtemp(prefix="stereotrav-fw-host-"))
    subprocess.run(["make", "-s", "-C", str(emulator.FIRMWARE_DIR), f"BUILD={out}", "host"],
                   check=True, capture_output=True, text=True)
    return out / "libbase_host.so"


def need_host_lib() -> Path:
    """The firmware's portable C compiled for this host (``libbase_host.so``): needs only
    ``cc`` and ``make``, not avr-gcc or simavr. Skips with the reason if they are missing."""
    import shutil

    for tool in ("cc", "make"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} not installed: the host-compiled firmware tests need a C compiler")
    try:
        return _build_host()
    except subprocess.CalledProcessError as exc:  # a build error is a failure, not a skip
        pytest.fail(f"host build of the firmware failed: {exc.stderr or exc.stdout}")


class FirmwareTarget:
    name = "firmware"

    def __init__(self) -> None:
        need_firmware()
        self.emu = emulator.EmulatedFirmware(_build())
        self.url = self.emu.url

    def reset(self) -> None:
        self.emu.reset()

    def close(self) -> None:
        self.emu.close()


class HardwareTarget:
    """A real base on ``STEREOTRAV_SERIAL_PORT`` (e.g. an Arduino running the firmware)."""

    name = "hw"

    def __init__(self) -> None:
        port = os.environ.get("STEREOTRAV_SERIAL_PORT")
        if not port:
            pytest.skip("set STEREOTRAV_SERIAL_PORT=/dev/serial/by-id/... to test a real base")
        self.url = f"serial://{port}"

    def reset(self) -> None:
        pytest.skip("cannot press the reset button of a real base from here")

    def close(self) -> None:
        pass


TARGETS = {"sim": SimTarget, "firmware": FirmwareTarget, "hw": HardwareTarget}


class PtyWire:
    """The cable between a host and a base's pty, which a test can cut, join again, mute one
    way or make noisy -- for a base whose pty it does not own (the C firmware under simavr).

    The host opens ``path`` (a symlink to a fresh pty, moved on :meth:`join` like a re-plugged
    adapter's name); a thread copies bytes between it and ``base_port``. :meth:`cut` closes the
    host's side (its port reads EIO, as when a USB adapter is pulled) while the base keeps
    running and sending into the void. ``mute_base`` drops what the base sends (its STATUS
    stops reaching the host while it still receives). ``ber`` flips each bit, both ways, with
    that probability. Every frame the base sends is decoded here too (``statuses`` with the
    base's own clock, ``uptime_ms``), a logic analyser on its TX line, so timings during a cut
    can be judged on the base's clock; ``host_frames`` is every frame the host sent that
    reached the base, with the wire's receive time (this process's monotonic clock)."""

    def __init__(self, base_port: str, tmp: Path, ber: float = 0.0, seed: int = 0) -> None:
        import threading
        import tty

        import numpy as np

        from firmware_link import protocol as P

        self._P = P
        self.base_fd = os.open(base_port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.base_fd)
        self.path = Path(tmp) / "wire"
        self.ber = ber
        self.mute_base = False
        # one generator per direction: where the flips fall is fixed by the seed and the byte
        # count of that direction, not by how the two streams interleave in time
        self._rng = {d: np.random.default_rng([seed, i]) for i, d in enumerate(("to_host", "to_base"))}
        self.flipped_to = {"to_host": 0, "to_base": 0}
        self._from_base, self._from_host = P.Decoder(), P.Decoder()
        self.statuses: list = []
        self.host_frames: list[tuple[float, int]] = []
        self._lock = threading.Lock()
        self._master: int | None = None
        self._slave: int | None = None
        self._stop = threading.Event()
        self.join()
        self._thread = threading.Thread(target=self._run, name="pty-wire", daemon=True)
        self._thread.start()

    def join(self) -> None:
        """A new host side (a fresh pty) behind ``path``."""
        import tty

        m, s = os.openpty()
        tty.setraw(s)  # raw like a serial port; our slave fd stays open: no EIO before the host
        os.set_blocking(m, False)
        tmp = self.path.with_suffix(".new")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        os.symlink(os.ttyname(s), tmp)
        with self._lock:
            self._master, self._slave = m, s
        os.replace(tmp, self.path)

    def cut(self) -> None:
        """Pull the cable: the host's port goes away; the base hears nothing from now on."""
        with self._lock:
            fds, self._master, self._slave = (self._master, self._slave), None, None
        for fd in fds:
            if fd is not None:
                os.close(fd)

    @property
    def flipped(self) -> int:
        return sum(self.flipped_to.values())

    def _noise(self, data: bytes, way: str) -> bytes:
        if self.ber <= 0 or not data:
            return data
        import numpy as np

        flips = self._rng[way].random((len(data), 8)) < self.ber
        if not flips.any():
            return data
        self.flipped_to[way] += int(flips.sum())
        mask = np.packbits(flips, axis=1).ravel()
        return (np.frombuffer(data, np.uint8) ^ mask).tobytes()

    def _decode_base(self, data: bytes) -> None:
        for item in self._from_base.feed(data):
            if isinstance(item, self._P.Frame) and item.type == self._P.MsgType.STATUS:
                with contextlib.suppress(Exception):
                    self.statuses.append(item.message())

    def _decode_host(self, data: bytes, t: float) -> None:
        for item in self._from_host.feed(data):
            if isinstance(item, self._P.Frame):
                self.host_frames.append((t, int(item.type)))

    def _run(self) -> None:
        import select
        import time

        while not self._stop.is_set():
            with self._lock:
                master = self._master
            fds = [self.base_fd] + ([master] if master is not None else [])
            try:
                ready, _, _ = select.select(fds, [], [], 0.01)
            except (OSError, ValueError):
                continue  # the host side was closed under us: next round
            for fd in ready:
                try:
                    data = os.read(fd, 4096)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    data = b""
                if not data:
                    continue
                if fd == self.base_fd:
                    self._decode_base(data)
                    with self._lock:
                        out = None if self.mute_base else self._master
                        if out is not None:
                            with contextlib.suppress(OSError):
                                os.write(out, self._noise(data, "to_host"))
                else:
                    data = self._noise(data, "to_base")
                    self._decode_host(data, time.monotonic())
                    with contextlib.suppress(OSError):
                        os.write(self.base_fd, data)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1)
        self.cut()
        with contextlib.suppress(OSError):
            os.close(self.base_fd)
