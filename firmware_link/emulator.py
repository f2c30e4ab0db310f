"""Build the C base firmware and run it under simavr (development and benchmark helper).

``build(out_dir)`` compiles ``firmware/`` with avr-gcc (``base.elf``), the same C for the host
(``libbase_host.so``, for vector tests) and, if the repository's ``tests/firmware/harness.c`` is
present, the simavr harness that bridges the emulated UART to a pty. The harness links the
GPL-3 simavr library, so it stays a test tool outside the package; this module only runs it.
:class:`EmulatedFirmware` starts one emulated base and exposes ``url`` (``serial://<pty>``).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

from .errors import LinkError

FIRMWARE_DIR = Path(__file__).with_name("firmware")
HARNESS_SRC = Path(__file__).resolve().parents[1] / "tests" / "firmware" / "harness.c"


class FirmwareUnavailable(LinkError):
    """The toolchain, simavr or the harness source is missing here."""


def missing() -> str | None:
    """Why the firmware cannot be built and emulated here (``None`` if it can)."""
    if shutil.which("avr-gcc") is None:
        return "avr-gcc not installed (apt-get install gcc-avr avr-libc)"
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        return "simavr headers not installed (apt-get install simavr libsimavr-dev libelf-dev)"
    if shutil.which("cc") is None:
        return "no host C compiler (cc) for the simavr harness"
    if shutil.which("make") is None:
        return "make not installed"
    if not HARNESS_SRC.exists():
        return f"harness source not found at {HARNESS_SRC} (run from a source checkout)"
    return None


def build(out_dir: str | Path | None = None) -> dict[str, Path]:
    """Compile firmware, host library and harness into ``out_dir`` (default: a new tmp dir).

    Raises
    ------
    FirmwareUnavailable
        If :func:`missing` gives a reason.
    subprocess.CalledProcessError
        If a compiler fails (a real build error).
    """
    why = missing()
    if why:
        raise FirmwareUnavailable(why)
    out = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="stereotrav-fw-"))
    subprocess.run(["make", "-s", "-C", str(FIRMWARE_DIR), f"BUILD={out}", "all", "host"],
                   check=True, capture_output=True, text=True)
    harness = out / "harness"
    subprocess.run(["cc", "-O2", "-o", str(harness), str(HARNESS_SRC), "-lsimavr", "-lelf",
                    "-lpthread"], check=True, capture_output=True, text=True)
    return {"elf": out / "base.elf", "host_lib": out / "libbase_host.so", "harness": harness}


class EmulatedFirmware:
    """One emulated ATmega328P running the base firmware; its UART is ``url``."""

    def __init__(self, paths: dict[str, Path], boot_seed: int | None = None) -> None:
        seed = int.from_bytes(os.urandom(4), "little") if boot_seed is None else boot_seed
        self.proc = subprocess.Popen(
            [str(paths["harness"]), str(paths["elf"]), "-b", str(seed)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        path = None
        assert self.proc.stdout is not None
        for line in self.proc.stdout:  # simavr prints a few "Loaded ..." lines first
            if line.startswith("PTY "):
                path = line.split()[1]
                break
        if path is None:
            err = self.proc.stderr.read() if self.proc.stderr else ""
            self.close()
            raise FirmwareUnavailable(f"simavr harness did not start: {err.strip()}")
        self.port_path = path
        self.url = f"serial://{path}"

    def reset(self) -> None:
        """Press the reset button (the firmware reboots into FAILSAFE)."""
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

    def __enter__(self) -> "EmulatedFirmware":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
