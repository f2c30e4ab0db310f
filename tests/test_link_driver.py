"""Host driver behaviour: retries with the same seq, STOP deadline, health, reboot, reconnect.

A bare pseudo-terminal whose master the test reads and writes stands in for a base that is
silent or misbehaves; the simulated base serves the reconnect test.
"""

from __future__ import annotations

import math
import os
import time
import tty

import pytest

from firmware_link import open_link
from firmware_link import protocol as P
from firmware_link.drivetrain import KinematicDiffDrive
from firmware_link.errors import LinkDisconnected, LinkError, LinkTimeout, UnknownSchemeError
from firmware_link.simbase import SimBase


@pytest.fixture
def bare_pty():
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    yield master, os.ttyname(slave)
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def _drain(master, wait=0.05):
    time.sleep(wait)
    out = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except BlockingIOError:
            return out
        if not chunk:
            return out
        out += chunk


def _frames(data):
    return [f for f in P.Decoder().feed(data) if isinstance(f, P.Frame)]


def test_command_retries_with_the_same_seq(bare_pty):
    master, path = bare_pty
    with open_link(f"serial://{path}", hello=False, auto_heartbeat_s=None) as link:
        with pytest.raises(LinkTimeout):
            link.command(P.Arm(), timeout_s=0.02, retries=3)
        frames = _frames(_drain(master))
        assert len(frames) == 4 and {f.type for f in frames} == {P.MsgType.ARM}
        assert len({f.seq for f in frames}) == 1
        h = link.health
        assert h.retries == 3 and h.timeouts == 1 and not h.alive


def test_stop_is_retried_until_its_deadline(bare_pty):
    master, path = bare_pty
    """Judged on the link's own send times (its tap) and by ratio to the cadence this machine
    gave, not on a count of wall-clock slices: on a loaded machine each 10 ms wait wakes late,
    so fewer resends fit in 100 ms, but every one of them must still be the same frame, none
    faster than ``stop_retry_s``, and the resending must go on until the deadline."""
    with open_link(f"serial://{path}", hello=False, auto_heartbeat_s=None) as link:
        sent: list[float] = []
        link.add_tap(lambda d, data, t: sent.append(t) if d == "tx" else None)
        retry, deadline = link.stop_retry_s, link.stop_deadline_s
        t = link.clock()
        with pytest.raises(LinkTimeout):
            link.stop()
        took = link.clock() - t
        frames = _frames(_drain(master))
        assert len(frames) == len(sent) and len({f.seq for f in frames}) == 1  # the same frame
        gaps = [b - a for a, b in zip(sent, sent[1:])]
        assert len(sent) >= 3 and min(gaps) >= 0.9 * retry, gaps  # never faster than the cadence
        late = max(gaps)  # this machine's cadence: retry plus the worst wake-up lateness
        assert deadline - (sent[-1] - t) <= late, (sent[-1] - t, gaps)  # resent up to the deadline
        assert deadline <= took <= deadline + late + 0.01, (took, gaps)
        # ratio: the resends are what the deadline holds at the cadence actually achieved
        assert len(sent) >= deadline / late, (len(sent), gaps)


def test_health_counts_crc_errors_gaps_and_goes_stale(bare_pty):
    master, path = bare_pty
    st = P.Status(1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 7400, 42, 0)
    with open_link(f"serial://{path}", hello=False, auto_heartbeat_s=None) as link:
        for seq in (0, 1, 2, 5):  # frames 3 and 4 lost
            os.write(master, P.encode_frame(st, seq))
        bad = bytearray(P.encode_frame(st, 6))
        bad[5] ^= 0x40
        os.write(master, bytes(bad))
        time.sleep(0.1)
        h = link.health
        assert h.seq_gaps == 2 and h.crc_errors == 1 and h.alive and h.boot_id == 42
        assert link.status().boot_id == 42
        time.sleep(0.4)
        assert not link.health.alive
        assert link.status(max_age_s=0.2) is None and link.status() is not None


def test_reboot_detected_from_boot_id_and_boot_frame(bare_pty):
    master, path = bare_pty
    seen = []
    with open_link(f"serial://{path}", hello=False, auto_heartbeat_s=None,
                   on_reboot=seen.append) as link:
        st = P.Status(1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 7400, 1000, 0)
        os.write(master, P.encode_frame(st, 0))
        time.sleep(0.05)
        assert link.health.reboots == 0
        os.write(master, P.encode_frame(P.Boot(1, 1000, 0, 2), 0))  # same id, but it booted
        time.sleep(0.05)
        os.write(master, P.encode_frame(st.__class__(**{**st.__dict__, "boot_id": 2000}), 1))
        time.sleep(0.05)
        assert link.health.reboots == 2 and seen == [1000, 2000]


def test_unplug_and_replug_reconnects(tmp_path):
    """The port vanishes (adapter unplugged), comes back under the same by-id name."""
    byid = tmp_path / "usb-stereotrav-base-if00"
    b1 = SimBase.on_pty().start()
    byid.symlink_to(b1.port_path)
    link = open_link(f"serial://{byid}", reconnect_s=0.05)
    try:
        boot1 = link.health.boot_id
        link.arm()
        b1.close()  # unplug
        byid.unlink()
        t = time.monotonic()
        while link.health.connected and time.monotonic() - t < 2:
            time.sleep(0.01)
        assert not link.health.connected
        with pytest.raises(LinkDisconnected):
            link.arm()
        b2 = SimBase.on_pty().start()  # replug: a new device node, same by-id link
        byid.symlink_to(b2.port_path)
        try:
            t = time.monotonic()
            while not (link.health.connected and link.health.boot_id != boot1):
                assert time.monotonic() - t < 3, link.health
                time.sleep(0.01)
            h = link.health
            assert h.reconnects == 1 and h.reboots == 1
            assert link.request_status().state == P.State.FAILSAFE  # a new base: not armed
            assert link.arm().ok
        finally:
            link.close()
            b2.close()
    finally:
        link.close()
        b1.close()


def test_exclusive_open(bare_pty):
    _, path = bare_pty
    with open_link(f"serial://{path}", hello=False):
        with pytest.raises(LinkDisconnected):
            open_link(f"serial://{path}", hello=False)


@pytest.mark.parametrize("url", ["nope://x", "serial://", "pty://?deadman=3", "loop://?ber=abc"])
def test_bad_urls(url):
    with pytest.raises(UnknownSchemeError):
        open_link(url)


def test_missing_device():
    with pytest.raises(LinkDisconnected):
        open_link("serial:///dev/does-not-exist-stereotrav")


def test_pty_url_options_and_close_twice():
    link = open_link("pty://?deadman_ms=200&boot_id=77")
    assert link.get_param(P.Param.DEADMAN_MS) == 200
    assert link.health.boot_id == 77
    assert os.path.exists(link.sim_base.port_path)
    with pytest.raises(LinkError):
        link.drive(float("nan"), 0, 1)
    link.close()
    link.close()
    with pytest.raises(LinkError):
        link.stop()


def test_injected_drivetrain_moves():
    dt = KinematicDiffDrive(wheel_base_m=0.3)
    # a caller that sleeps while the base drives: the interactive opt-in keeps the deadman fed
    with open_link("loop://", drivetrain=dt, auto_heartbeat_s=0.1) as link:
        link.arm()
        link.drive(0.4, 0.5, 0.5)
        time.sleep(0.6)
        x, y, th = dt.pose()
        assert x > 0.05 and th > 0.05  # the base drove *our* drivetrain
        st = link.request_status()
        assert st.state == P.State.IDLE
        assert math.isclose(st.x_mm / 1000, x, abs_tol=0.002)


def test_base_sim_cli_serves_until_killed(tmp_path):
    import signal
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    byid = tmp_path / "base"
    proc = subprocess.Popen(
        [sys.executable, "-m", "robot.cli", "base-sim", "--pty", "--link", str(byid),
         "--boot-id", "0x1234"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=root,
    )
    try:
        path = proc.stdout.readline().strip()
        assert path == str(byid) and os.path.realpath(path).startswith("/dev/pts/")
        with open_link(f"serial://{path}") as link:
            assert link.health.boot_id == 0x1234
            assert link.arm().state == P.State.IDLE
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
        proc.stdout.close()
        proc.stderr.close()
    assert not byid.exists()  # the symlink is removed on exit


def _fill_port(link) -> int:
    """Write until the port takes no more (its buffer is full): the bytes that went in."""
    from firmware_link.errors import LinkWriteTimeout

    n = 0
    for _ in range(1000):
        try:
            link.send_raw(b"\x00" * 1024)
        except LinkWriteTimeout:
            return n
        n += 1024
    raise AssertionError(f"the port took {n} bytes and is still not full")


def _settle_full(link, base) -> int:
    """Fill the port until it stays full: a pty is two buffers, and the kernel moves bytes from
    the first into the reader's (``FIONREAD``) in a worker that a loaded machine may run late,
    which frees room after a fill saw none. Full = a whole fill pass (its write timed out with
    no room) during which the reader's count did not move."""
    import fcntl
    import struct
    import termios

    def queued() -> int:
        return struct.unpack("i", fcntl.ioctl(base.fd, termios.FIONREAD, b"\0\0\0\0"))[0]

    n = _fill_port(link)
    while True:
        q = queued()
        more = _fill_port(link)
        n += more
        if more == 0 and queued() == q:
            return n


def test_a_base_that_stops_reading_cannot_block_a_write():
    """Once a base stops reading its pty and the port's buffer is full, a write raises the
    typed LinkWriteTimeout after the write timeout instead of waiting for ever (it used to:
    the Ctrl-C hang of the lock-step run), and the link works again when the base reads."""
    import threading

    from firmware_link.errors import LinkWriteTimeout
    from firmware_link.transports import SerialTransport

    base = SimBase.on_pty().start()
    link = open_link(f"serial://{base.port_path}?write_timeout_ms=100")
    try:
        link.stop()
        base.reading = False  # returns once the base's thread reads no more
        outcome: dict = {}

        def attempt():
            outcome["filled"] = _settle_full(link, base)
            for name, call in (("heartbeat", link.send_heartbeat), ("stop", link.stop)):
                t = time.monotonic()
                try:
                    call()
                    outcome[name] = "sent"
                except LinkError as exc:
                    outcome[name] = exc
                outcome[name + "_s"] = time.monotonic() - t

        th = threading.Thread(target=attempt, daemon=True)
        th.start()
        th.join(20.0)  # the bound only tells a hang (for ever) from a timeout (0.1 s)
        assert not th.is_alive(), "a write to a base that stopped reading blocked the caller"
        assert outcome["filled"] >= 1024
        assert isinstance(outcome["heartbeat"], LinkWriteTimeout), outcome
        assert isinstance(outcome["stop"], LinkWriteTimeout), outcome
        assert outcome["heartbeat_s"] >= 0.1 * 0.9  # it did wait its timeout
        assert link.write_timeouts >= 2 and link.health.connected
        base.reading = True  # the base reads again: the torn frame is dropped, STOP goes out
        deadline = time.monotonic() + 20
        while True:
            try:
                assert link.stop().ok
                break
            except LinkError:
                assert time.monotonic() < deadline
    finally:
        link.close()
        base.close()
    assert SerialTransport.WRITE_TIMEOUT_S < 0.2  # well below any deadman (>= 150 ms in tests)
