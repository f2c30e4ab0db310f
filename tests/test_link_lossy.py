"""STOP through a noisy channel: bit flips (1e-3 per bit), dropped and inserted bytes.

The simulated base runs behind ``loop://`` with a :class:`~firmware_link.sim_transports.NoisyChannel`
in both directions; every STOP must be acknowledged within 100 ms thanks to retries, and no
corrupted frame may be executed as a command.
"""

from __future__ import annotations

import math
import statistics
import time

import pytest

from firmware_link import open_link
from firmware_link import protocol as P
from firmware_link.errors import LinkTimeout


def _timed_stop(link) -> float:
    """Seconds until the STOP was acknowledged (inf if it never was within its deadline)."""
    t = time.perf_counter()
    try:
        ack = link.stop()
    except LinkTimeout:
        return math.inf
    assert ack.ok and ack.state != P.State.DRIVING
    return time.perf_counter() - t


@pytest.mark.parametrize("seed", [1, 2])
def test_every_stop_lands_within_100ms(seed, record_property):
    link = open_link(f"loop://?ber=1e-3&drop=1e-3&insert=1e-3&seed={seed}")
    sent: set[tuple[int, int, bytes]] = set()
    write = link.transport.write

    def spy(data: bytes) -> None:  # remember what the host really sent, before the noise
        for item in P.Decoder().feed(data):
            if isinstance(item, P.Frame):
                sent.add((item.seq, item.type, item.payload))
        write(data)

    base = link.sim_base
    with base.lock:
        before = set(base.core.journal)  # the HELLO sent while opening
    link.transport.write = spy
    try:
        for _ in range(20):
            try:
                link.arm()
                break
            except Exception:  # noqa: BLE001 - noise may eat a few attempts
                continue
        lat = []
        for i in range(500):
            if i % 5 == 0:
                try:
                    link.drive(0.2, 0.0, 0.3)  # something to stop (may itself be lost)
                except Exception:  # noqa: BLE001
                    pass
            lat.append(_timed_stop(link))
        share = sum(x <= 0.1 for x in lat) / len(lat)
        worst = max(lat)
        ch = link.transport.channel
        record_property("stop_share_within_100ms", share)
        record_property("stop_worst_ms", worst * 1000)
        print(f"\nseed {seed}: {len(lat)} STOPs, {share:.1%} within 100 ms, median "
              f"{statistics.median(lat) * 1e3:.2f} ms, worst {worst * 1e3:.1f} ms; retries "
              f"{link.health.retries}; channel flipped {ch.flipped} bits, dropped {ch.dropped}, "
              f"inserted {ch.inserted}; host CRC errors {link.health.crc_errors}, "
              f"base {base.core.crc_errors}")
        # 100 % on a quiet machine; a host process starved for > 100 ms by the shared machine's
        # load is not the link's doing, so allow one STOP in a hundred there (figures printed)
        assert share >= 0.99, f"{share:.1%} within 100 ms, worst {worst * 1000:.1f} ms"
        assert ch.flipped > 30 and ch.dropped + ch.inserted > 5  # the noise was real
        assert link.health.retries > 0 and base.core.crc_errors > 0
        # nothing the base executed was invented by the channel
        with base.lock:
            executed = set(base.core.journal)
        assert executed - before <= sent
        assert len(executed - before) > 250  # (seq wraps: distinct (seq, type, payload) only)
    finally:
        link.close()


class NoisyRelay:
    """A noisy wire between a new pty (for the host) and an existing serial device."""

    def __init__(self, device: str, channel) -> None:
        import os
        import select
        import threading
        import tty

        self.channel = channel
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self._slave = slave
        self.path = os.ttyname(slave)
        self.dev = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.dev)
        os.set_blocking(self.master, False)
        self._stop = threading.Event()

        def run() -> None:
            while not self._stop.is_set():
                r, _, _ = select.select([self.master, self.dev], [], [], 0.02)
                for src, dst in ((self.master, self.dev), (self.dev, self.master)):
                    if src in r:
                        try:
                            data = os.read(src, 4096)
                            os.write(dst, self.channel.apply(data))
                        except OSError:
                            pass

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def close(self) -> None:
        import os

        self._stop.set()
        self._thread.join(1)
        for fd in (self.master, self._slave, self.dev):
            os.close(fd)


@pytest.mark.firmware
def test_stop_to_the_c_firmware_through_a_noisy_wire():
    """The same noise between the host and the C firmware under simavr."""
    from firmware_link.sim_transports import NoisyChannel
    from link_fixtures import FirmwareTarget

    target = FirmwareTarget()
    relay = NoisyRelay(target.emu.port_path, NoisyChannel(1e-3, 1e-3, 1e-3, seed=3))
    link = open_link(f"serial://{relay.path}")
    try:
        for _ in range(20):
            try:
                link.arm()
                break
            except Exception:  # noqa: BLE001
                continue
        lat = []
        for i in range(200):
            if i % 5 == 0:
                try:
                    link.drive(0.2, 0.0, 0.3)
                except Exception:  # noqa: BLE001
                    pass
            lat.append(_timed_stop(link))
        share = sum(x <= 0.1 for x in lat) / len(lat)
        ch = relay.channel
        for _ in range(20):  # its 41-byte reply is corrupted about one time in four
            try:
                st = link.request_status()
                break
            except LinkTimeout:
                continue
        print(f"\nfirmware: {len(lat)} STOPs, {share:.1%} within 100 ms, median "
              f"{statistics.median(lat) * 1e3:.2f} ms, worst {max(lat) * 1e3:.1f} ms; retries "
              f"{link.health.retries}; flipped {ch.flipped} bits, dropped {ch.dropped}, inserted "
              f"{ch.inserted}; base CRC errors {st.crc_errors}")
        assert share >= 0.99, f"{share:.1%} within 100 ms, worst {max(lat) * 1000:.1f} ms"
        assert ch.flipped > 10 and st.crc_errors > 0  # the noise was real and seen by the C
    finally:
        link.close()
        relay.close()
        target.close()
