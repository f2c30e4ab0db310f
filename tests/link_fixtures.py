"""Shared helpers for the link tests: the two bases the conformance suite runs against.

``SimTarget`` serves the Python simulated base on a real pseudo-terminal; ``FirmwareTarget``
runs the C firmware on an emulated ATmega328P under simavr (built once per test session into a
temporary directory by :mod:`firmware_link.emulator`, its UART bridged to a pty by
``tests/firmware/harness.c``). ``HardwareTarget`` is a real base on ``STEREOTRAV_SERIAL_PORT``. All expose ``url`` (``serial://<pty>``), ``reset()`` and ``close()``.
"""

from __future__ import annotations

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
