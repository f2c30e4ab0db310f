"""``stereotrav bench link``: STOP-to-ACK round trip to the simulated base and the firmware.

Measures, in one run: the baseline (a bare pty echo of the same 6-byte STOP frame, so the cost
of the pseudo-terminal and of Python threads on this machine), the simulated base over a pty,
and the C firmware on an emulated ATmega328P under simavr at 115200 baud (skipped with the
reason if the toolchain is missing). Prints median and p99 and the ratios to the baseline.
"""

from __future__ import annotations

import argparse
import os
import platform
import select
import statistics
import threading
import time
import tty

from .. import protocol as P


def _machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} logical cores, Python {platform.python_version()}"


def _stats(xs: list[float]) -> tuple[float, float]:
    xs = sorted(xs)
    return statistics.median(xs), xs[min(len(xs) - 1, int(round(0.99 * (len(xs) - 1))))]


def _pty_echo(n: int) -> list[float]:
    """Baseline: write a STOP frame to a pty, an echo thread bounces it, read it back."""
    import serial

    master, slave = os.openpty()
    tty.setraw(slave)
    stop = threading.Event()

    def echo() -> None:
        while not stop.is_set():
            r, _, _ = select.select([master], [], [], 0.05)
            if r:
                os.write(master, os.read(master, 4096))

    th = threading.Thread(target=echo, daemon=True)
    th.start()
    port = serial.Serial(os.ttyname(slave), 115200, timeout=0.5)
    frame = P.encode_frame(P.Stop(), 1)
    out = []
    for _ in range(n):
        t = time.perf_counter()
        port.write(frame)
        got = b""
        while len(got) < len(frame):
            got += port.read(len(frame) - len(got))
        out.append(time.perf_counter() - t)
    stop.set()
    th.join()
    port.close()
    os.close(master)
    os.close(slave)
    return out


def _stops(url: str, n: int) -> tuple[list[float], int]:
    from .. import open_link

    with open_link(url) as link:
        for _ in range(20):  # warm up
            link.stop()
        out = []
        for _ in range(n):
            t = time.perf_counter()
            link.stop()
            out.append(time.perf_counter() - t)
        return out, link.health.retries


def bench_link(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="stereotrav bench link", description=__doc__)
    ap.add_argument("-n", type=int, default=300, help="round trips per target (default 300)")
    ap.add_argument("--no-firmware", action="store_true", help="skip the simavr firmware")
    args = ap.parse_args(argv)
    print(f"machine: {_machine()}")
    base = _pty_echo(args.n)
    b_med, b_p99 = _stats(base)
    print(f"baseline  pty echo of a STOP frame       median {b_med * 1e3:7.3f} ms  "
          f"p99 {b_p99 * 1e3:7.3f} ms")
    rows = [("simulated base over pty", "pty://")]
    emu = None
    if not args.no_firmware:
        from .. import emulator

        why = emulator.missing()
        if why:
            print(f"firmware: skipped ({why})")
        else:
            emu = emulator.EmulatedFirmware(emulator.build())
            rows.append(("C firmware, simavr, 115200 baud", emu.url))
    try:
        for name, url in rows:
            lat, retries = _stops(url, args.n)
            med, p99 = _stats(lat)
            print(f"STOP->ACK {name:<31} median {med * 1e3:7.3f} ms  p99 {p99 * 1e3:7.3f} ms  "
                  f"({med / b_med:.1f}x / {p99 / b_p99:.1f}x baseline; {retries} retries)")
    finally:
        if emu is not None:
            emu.close()
    # STOP 6 bytes + ACK 14 bytes at 117647 baud (UBRR 16 with U2X at 16 MHz)
    print("wire time alone: 20 bytes 8N1 = 1.70 ms (simavr times 11 bits a byte: 1.87 ms)")
    return 0
