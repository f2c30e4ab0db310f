"""Build the C base firmware and run it under simavr (development and benchmark helper).

``build(out_dir)`` compiles ``firmware/`` with avr-gcc (``base.elf``), the same C for the host
(``libbase_host.so``, for vector tests) and, if the repository's ``tests/firmware/harness.c`` is
present, the simavr harness that bridges the emulated UART to a pty. The harness links the
GPL-3 simavr library, so it stays a test tool outside the package; this module only runs it.
:class:`EmulatedFirmware` starts one emulated base and exposes ``url`` (``serial://<pty>``).
With ``lockstep=True`` the emulated base's motors and encoders belong to the caller and so does
its time: :meth:`EmulatedFirmware.advance` runs it to a simulated time with the wheels' travel
given and returns the PWM duty and direction the firmware sets (:class:`MotorOutputs`), so a
simulated robot's wheels are driven by the flashed binary.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .errors import LinkError

#: Wheel surface speed at full PWM duty (the firmware's MOTOR_FULL_MM_S and the harness's).
MOTOR_FULL_MPS = 1.5


@dataclass(frozen=True)
class MotorOutputs:
    """What the firmware drives: PWM duty 0..255 and direction per wheel, at AVR time ``t``."""

    duty_left: int
    reverse_left: bool
    duty_right: int
    reverse_right: bool
    t: float

    def wheel_speeds(self) -> tuple[float, float]:
        """Wheel surface speeds (m/s) the duty commands: ``duty / 255 * MOTOR_FULL_MPS``."""
        sl = -1.0 if self.reverse_left else 1.0
        sr = -1.0 if self.reverse_right else 1.0
        return (sl * self.duty_left / 255 * MOTOR_FULL_MPS, sr * self.duty_right / 255 * MOTOR_FULL_MPS)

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

    def __init__(self, paths: dict[str, Path], boot_seed: int | None = None,
                 lockstep: bool = False) -> None:
        seed = int.from_bytes(os.urandom(4), "little") if boot_seed is None else boot_seed
        self.lockstep = lockstep
        self.proc = subprocess.Popen(
            [str(paths["harness"]), str(paths["elf"]), "-b", str(seed)] + (["-l"] if lockstep else []),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            stdin=subprocess.PIPE if lockstep else subprocess.DEVNULL, bufsize=1,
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

    def advance(self, t_s: float, left_m: float, right_m: float) -> MotorOutputs:
        """Lock-step mode: run the AVR to simulated time ``t_s`` while the wheels' total travel
        moves to ``left_m`` / ``right_m``; the motor outputs after it."""
        if not self.lockstep:
            raise FirmwareUnavailable("advance() needs EmulatedFirmware(lockstep=True)")
        assert self.proc.stdin is not None and self.proc.stdout is not None
        try:
            self.proc.stdin.write(f"A {t_s * 1e6:.0f} {left_m * 1e6:.0f} {right_m * 1e6:.0f}\n")
            self.proc.stdin.flush()
            line = self.proc.stdout.readline()
        except (BrokenPipeError, OSError) as exc:
            raise FirmwareUnavailable(f"simavr harness gone: {exc}") from None
        parts = line.split()
        if len(parts) != 6 or parts[0] != "P":
            err = self.proc.stderr.read() if self.proc.poll() is not None and self.proc.stderr else ""
            raise FirmwareUnavailable(f"simavr harness answered {line!r} {err.strip()}")
        dl, rl, dr, rr, t_us = (int(float(v)) for v in parts[1:])
        return MotorOutputs(dl, bool(rl), dr, bool(rr), t_us / 1e6)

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
        for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            if f:
                f.close()

    def __enter__(self) -> "EmulatedFirmware":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
