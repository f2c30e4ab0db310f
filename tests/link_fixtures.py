"""Shared helpers for the link tests: the two bases the conformance suite runs against.

``SimTarget`` serves the Python simulated base on a real pseudo-terminal; ``FirmwareTarget``
builds the C firmware with avr-gcc (once per test session, into a temporary directory) and runs
it on an emulated ATmega328P under simavr, its UART bridged to a pty by ``tests/firmware/harness.c``.
Both expose ``url`` (``serial://<pty>``), ``reset()`` (a reboot) and ``close()``.
"""

from __future__ import annotations

import functools
import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from firmware_link.simbase import BaseCore, SimBase

ROOT = Path(__file__).resolve().parents[1]
FIRMWARE_DIR = ROOT / "firmware_link" / "firmware"
HARNESS_SRC = ROOT / "tests" / "firmware" / "harness.c"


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


def firmware_missing() -> str | None:
    """Why the firmware cannot be built and emulated here (None if it can)."""
    if shutil.which("avr-gcc") is None:
        return "avr-gcc not installed (apt-get install gcc-avr avr-libc)"
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        return "simavr headers not installed (apt-get install simavr libsimavr-dev libelf-dev)"
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        return "no host C compiler for the simavr harness"
    return None


@functools.lru_cache(maxsize=1)
def build_firmware() -> tuple[Path, Path, Path]:
    """Build base.elf, the host library and the harness once per process; returns their paths."""
    out = Path(tempfile.mkdtemp(prefix="stereotrav-fw-"))
    make = ["make", "-s", "-C", str(FIRMWARE_DIR), f"BUILD={out}"]
    subprocess.run(make + ["all", "host"], check=True, capture_output=True, text=True)
    harness = out / "harness"
    subprocess.run(
        ["cc", "-O2", "-o", str(harness), str(HARNESS_SRC), "-lsimavr", "-lelf", "-lpthread"],
        check=True, capture_output=True, text=True,
    )
    return out / "base.elf", out / "libbase_host.so", harness


def need_firmware() -> tuple[Path, Path, Path]:
    why = firmware_missing()
    if why:
        pytest.skip(why)
    try:
        return build_firmware()
    except subprocess.CalledProcessError as exc:  # a build error is a failure, not a skip
        pytest.fail(f"firmware build failed: {exc.stderr or exc.stdout}")


class FirmwareTarget:
    name = "firmware"

    def __init__(self) -> None:
        elf, _, harness = need_firmware()
        self.proc = subprocess.Popen(
            [str(harness), str(elf), "-b", str(int.from_bytes(os.urandom(4), "little"))],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        deadline = time.monotonic() + 10
        path = None
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                break
            if line.startswith("PTY "):
                path = line.split()[1]
                break
        if path is None:
            self.close()
            pytest.fail("simavr harness did not report its pty")
        self.url = f"serial://{path}"

    def reset(self) -> None:
        self.proc.send_signal(signal.SIGUSR1)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for f in (self.proc.stdout, self.proc.stderr):
            if f:
                f.close()


TARGETS = {"sim": SimTarget, "firmware": FirmwareTarget}
