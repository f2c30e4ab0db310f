"""The C base firmware as the closed-loop simulation's base: the flashed binary drives the robot.

``stereotrav run --base firmware`` starts this process instead of the Python simulated base. It
builds the firmware (``firmware_link/firmware``) with avr-gcc, runs it on an emulated ATmega328P
under simavr (``tests/firmware/harness.c`` in lock-step mode, see
:class:`firmware_link.emulator.EmulatedFirmware`) with its UART on a real pty for the host, and
bridges it to the world process: at every control tick the world sends the simulated time and
the wheels' travel (from the PyBullet wheel joints, so slip shows in the encoder counts), the
harness runs the AVR to that time feeding quadrature edges, and the PWM duty and direction the
firmware sets go back to the world as wheel speeds. So the pattern executor, the deadman, the
TTL and the STOPs are the firmware's own, on simulated time like the rest of the world.

Needs ``gcc-avr avr-libc simavr libsimavr-dev libelf-dev`` (``firmware_link.emulator.missing``
says what is absent); the harness links GPL-3 simavr, so it stays a test tool out of the package.
"""

from __future__ import annotations

import tempfile

from .base_process import answer_world, ignore_host_signals


def serve_firmware_base(conn_world, conn_host, deadman_ms: int) -> None:  # noqa: ARG001
    """The base process for ``--base firmware`` (same pipes as the Python base's)."""
    from firmware_link import emulator

    ignore_host_signals()
    try:
        paths = emulator.build(tempfile.mkdtemp(prefix="stereotrav-fw-"))
        fw = emulator.EmulatedFirmware(paths, boot_seed=1, lockstep=True)
    except Exception as exc:  # noqa: BLE001 - reported to the host as one line
        conn_host.send(("error", f"firmware base: {exc}"))
        return
    conn_host.send(fw.port_path)

    def answer(msg):
        _kind, t, _pose, wheels = msg
        out = fw.advance(t, float(wheels[0]), float(wheels[1]))
        vl, vr = out.wheel_speeds()
        return ("wheels", vl, vr)

    try:
        answer_world(conn_world, conn_host, answer)
    finally:
        fw.close()
