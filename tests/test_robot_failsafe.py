"""Fault injection on the robot loop over real pseudo-terminals: the simulated base (and, where
avr-gcc and simavr are installed, the C firmware under simavr) against real perception and the
shipped ONNX model. Every time limit is judged on the base's clock: STATUS ``uptime_ms`` and
``rx_frames`` for the firmware, the simulated base's own clock (the same monotonic clock this
process reads) for the Python base.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from firmware_link import open_link
from firmware_link import protocol as P
from firmware_link.protocol import Param, State
from firmware_link.simbase import BaseCore, SimBase
from models.errors import FeatureError
from perception.camera import open_camera
from perception.camera.base import StereoSource, now
from perception.terrain import DEFAULT_SPEC
from robot.config import RobotConfig
from robot.errors import RobotError
from robot.loop import RobotLoop
from robot.mission import pattern_from_config
from robot.pipeline import PerceptionPipeline
from robot_fixtures import start_replay_host

FAR = 6  # frames 0..5 of the approach: the box 1.7-2.2 m ahead (traversable)
ROOT = Path(__file__).resolve().parents[1]


class ClearView(StereoSource):
    """The approach's far (clear) frames, served in a loop with fresh seq and stamps, at most
    ``fps``; ``stalled`` makes it deliver nothing (a camera that hangs)."""

    def __init__(self, folder: Path, fps: float = 10.0) -> None:
        super().__init__()
        src = open_camera(f"replay://{folder}")
        self.frames = [src.read(timeout=1.0) for _ in range(FAR)]
        self._info = src.camera_info
        src.close()
        self.period = 1.0 / fps
        self.n = 0
        self.next_due = 0.0
        self.stalled = False
        self.stall_after_next = False  # deliver one more frame, then stall
        self.delivered_at: float | None = None

    @property
    def camera_info(self):
        return self._info

    def _read_internal(self, timeout):
        t = time.monotonic()
        if self.stalled or t < self.next_due:
            wait = (timeout or 0.0) if self.stalled else min(self.next_due - t, timeout or 0.0)
            time.sleep(max(wait, 0.0))
            if self.stalled or time.monotonic() < self.next_due:
                return None
        f = self.frames[self.n % len(self.frames)]
        self.n += 1
        self.next_due = time.monotonic() + self.period
        self.delivered_at = time.monotonic()
        if self.stall_after_next:
            self.stalled, self.stall_after_next = True, False
        return dataclasses.replace(f, seq=self.n, host_time=now())


#: Where the deadman is not what a test is about, it is long enough for a live loop on a
#: machine shared by many (perception alone can take 0.5 s of wall time here under load).
RELAXED_DEADMAN_MS = 2500
#: Where it is: a live loop must keep it fed, a hung one must not; judged relative to it.
DEADMAN_MS = 1000


def _loop(camera, link, classifier, **cfg) -> RobotLoop:
    config = RobotConfig(**{"resume_frames": 2, "blocked_timeout": 1000.0,
                            "deadman_ms": RELAXED_DEADMAN_MS, **cfg})
    pipeline = PerceptionPipeline(camera.camera_info.calibration, classifier, DEFAULT_SPEC)
    return RobotLoop(camera, link, pipeline, config)


def _pattern():
    return pattern_from_config(RobotConfig(spacing=1.0, legs=4, speed=0.2))


@contextlib.contextmanager
def _searching_loop(folder: Path, classifier, **cfg):
    """A loop on the clear view and the simulated base on a pty, started and with the base
    running the pattern; yields ``(loop, link, base, camera)`` and closes link and camera."""
    link = open_link("pty://")
    base = link.sim_base
    camera = ClearView(folder)
    try:
        loop = _loop(camera, link, classifier, **cfg)
        loop.start(_pattern())
        assert _step_until(loop, lambda: base.core.state == State.SEARCHING, 10.0)
        yield loop, link, base, camera
    finally:
        link.close()
        camera.close()


def _base_state(link) -> State | None:
    st, _ = link.status_age()
    return None if st is None else State(int(st.state))


def _step_until(loop, pred, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        loop.step()
        if pred():
            return True
    return False


def _wait_until_armed(base, host, timeout_s: float = 90.0) -> None:
    """Until the host process has armed the simulated base (out of its boot FAILSAFE), or has
    exited, or ``timeout_s`` passed."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and host.poll() is None:
        with base.lock:
            if base.core.state != State.FAILSAFE:
                break
        time.sleep(0.02)


def _deadman_on_base_clock(statuses, deadman_ms: int) -> tuple[int, int]:
    """From the STATUS frames the base sent (its own clock, ``uptime_ms``, and its count of
    frames received, ``rx_frames``), check that the deadman fired within deadman + 50 ms of
    the last frame the base received, and not before deadman. Returns the bracket (ms) of the
    latency: (at least, at most)."""
    sts = sorted(statuses, key=lambda s: s.uptime_ms)
    armed = next(i for i, s in enumerate(sts) if s.state != State.FAILSAFE)  # after the boot
    sts = sts[armed:]
    fs = next(i for i, s in enumerate(sts) if s.state == State.FAILSAFE)
    assert sts[fs].faults & P.Fault.DEADMAN, sts[fs]
    # the status where rx_frames took its final value: the last frame arrived in (prev, this]
    final = sts[fs].rx_frames
    r = next(i for i, s in enumerate(sts) if s.rx_frames == final)
    assert r >= 1, "no STATUS from before the last frame: cannot bracket it"
    last_lo, last_hi = sts[r - 1].uptime_ms, sts[r].uptime_ms
    for s in sts[r:fs]:  # armed at most up to the deadman after the last frame (the latest
        # it can have arrived is last_hi: a starved base thread sends its STATUS sparsely)
        assert s.uptime_ms - last_hi < deadman_ms + 5 or s.state == State.FAILSAFE
        assert s.uptime_ms - last_hi >= deadman_ms or s.state != State.FAILSAFE, s
    late = [s for s in sts if s.uptime_ms > last_hi + deadman_ms + 50]
    assert late, "no STATUS late enough to judge"
    assert all(s.state == State.FAILSAFE and s.v_mm_s == 0 for s in late), \
        [(s.uptime_ms - last_hi, s.state) for s in late[:3]]
    return sts[fs - 1].uptime_ms - last_hi, sts[fs].uptime_ms - last_lo


def _target(kind):
    from link_fixtures import FirmwareTarget, SimTarget

    return SimTarget() if kind == "sim" else FirmwareTarget()


@pytest.mark.parametrize("kind", ["sim", pytest.param("firmware", marks=pytest.mark.firmware)])
def test_a_step_that_hangs_lets_the_deadman_fire(kind, approach, classifier):
    """The loop hangs inside perception: nothing else (no helper thread) feeds the deadman."""
    deadman = DEADMAN_MS
    target = _target(kind)
    camera = ClearView(approach)
    link = open_link(target.url, auto_heartbeat_s=0.1)  # the interactive opt-in: the loop turns it off
    try:
        loop = _loop(camera, link, classifier, deadman_ms=deadman)
        loop.start(_pattern())
        assert link.get_param(Param.DEADMAN_MS) == deadman  # set by the loop, read back
        assert _step_until(loop, lambda: _base_state(link) == State.SEARCHING, 10.0)
        for _ in range(5):  # a live loop keeps the base going
            loop.step()
        assert _base_state(link) == State.SEARCHING, [(r.command, r.reason) for r in loop.records[-6:]]
        release = threading.Event()
        real = loop.pipeline.process
        loop.pipeline.process = lambda *a, **k: (release.wait(10), real(*a, **k))[1]
        hung = threading.Thread(target=loop.step, daemon=True)
        hung.start()
        time.sleep((deadman + 400) / 1000)
        sts = list(link.statuses)
        release.set()
        hung.join(5)
        lo, hi = _deadman_on_base_clock(sts, deadman)
        print(f"{kind}: deadman fired {lo}..{hi} ms after the last frame (deadman {deadman} ms)")
    finally:
        link.close()
        camera.close()
        target.close()


def test_frozen_host_process_lets_the_deadman_fire(approach, tmp_path):
    """SIGSTOP freezes the whole host, threads and all: the base must stop on its own."""
    deadman = DEADMAN_MS
    base = SimBase.on_pty().start()
    host = start_replay_host(approach, base.port_path, tmp_path / "run", deadman)
    try:
        _wait_until_armed(base, host)
        assert host.poll() is None, host.stderr.read().decode()
        time.sleep(1.0)  # the loop running, the base under its control
        with base.lock:
            assert base.core.state != State.FAILSAFE
            assert base.core.params[Param.DEADMAN_MS] == deadman
        frozen = base.clock()
        host.send_signal(signal.SIGSTOP)
        time.sleep((deadman + 300) / 1000)
        with base.lock:
            fired, last_rx, state = base.core.deadman_time, base.core.last_valid, base.core.state
            v = base.core.v_cmd
        assert state == State.FAILSAFE and v == 0
        assert last_rx - frozen <= 0.02  # nothing but frames already on the wire
        assert fired - last_rx <= deadman / 1000 + 0.05, fired - last_rx
        assert fired - frozen <= deadman / 1000 + 0.05, fired - frozen
        print(f"frozen host: deadman fired {(fired - frozen) * 1e3:.0f} ms after SIGSTOP, "
              f"{(fired - last_rx) * 1e3:.0f} ms after the last frame (deadman {deadman} ms)")
    finally:
        host.send_signal(signal.SIGKILL)
        host.wait(5)
        base.close()


@pytest.mark.parametrize("kind", ["sim", pytest.param("firmware", marks=pytest.mark.firmware)])
def test_camera_stall_stops_on_the_wire_within_200ms_and_goes_again(kind, approach, classifier,
                                                                    tmp_path):
    """The STOP is timed where it passes the wire (this process's clock, like the camera's)."""
    with _firmware_searching_loop(approach, classifier, tmp_path, kind=kind,
                                  camera_timeout=0.1) as (loop, link, wire, camera):
        camera.stalled = True
        last = camera.delivered_at
        end = time.monotonic() + 2.0
        while time.monotonic() < end and _first_stop_on_the_wire(wire, last) is None:
            loop.step()
        stopped = _first_stop_on_the_wire(wire, last)
        assert stopped is not None, "still driving 2 s after the camera stalled"
        last_ms = sum(loop.records[-2].timings_ms.get(k, 0) for k in ("perception", "fusion"))
        assert stopped - last <= 0.2, (stopped - last, f"last frame's perception {last_ms:.0f} ms")
        assert "camera" in loop.records[-1].reason
        _step_until(loop, lambda: False, 0.2)
        assert _base_state(link) not in (State.SEARCHING, State.DRIVING)
        print(f"{kind}, camera stall: STOP on the wire {(stopped - last) * 1e3:.0f} ms after the "
              f"last frame (its perception {last_ms:.0f} ms)")
        camera.stalled = False
        n = len(loop.records)
        assert _step_until(loop, lambda: _base_state(link) == State.SEARCHING, 5.0), \
            [r.reason for r in loop.records[-5:]]
        assert "go" in [r.command for r in loop.records[n:]]



class _LinkJudgements:
    """When the loop judged the link (read the STATUS) and ended each step, on the loop's
    clock: a STATUS silence is answered by the first judgement after ``link_timeout``, and
    the STOP goes out before that step ends."""

    def __init__(self, loop) -> None:
        self.loop, self.reads, self.ends = loop, [], []
        real = loop._status

        def status(now):
            self.reads.append(now)
            return real(now)
        loop._status = status

    def step(self) -> None:
        self.loop.step()
        self.ends.append(time.monotonic())

    def bound(self, link_timeout: float) -> tuple[float, float, float]:
        """``(bound, longest gap between judgements, longest judgement-to-step-end)``."""
        gap = max(b - a for a, b in zip(self.reads, self.reads[1:]))
        after = max(e - r for r, e in zip(self.reads, self.ends))
        return link_timeout + gap + after, gap, after


def test_status_stopped_while_the_base_still_receives_stops_within_link_timeout(approach, classifier):
    with _searching_loop(approach, classifier, link_timeout=0.3) as (loop, link, base, camera):
        judged = _LinkJudgements(loop)
        judged.step()  # one before the silence: on a busy machine the first after it may stop
        with base.lock:
            base.core.last_status = math.inf  # the base goes on receiving, but sends no STATUS
        stopped = None
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            judged.step()
            with base.lock:
                if base.core.state != State.SEARCHING:
                    stopped = base.clock()
                    break
        assert stopped is not None
        last_status = link._status_time  # when the last STATUS reached the host
        bound, gap, after = judged.bound(0.3)
        assert stopped - last_status <= bound, (stopped - last_status, gap, after)
        print(f"STATUS silence: STOP at the base {(stopped - last_status) * 1e3:.0f} ms after the "
              f"last STATUS arrived (link_timeout 300 ms, judgements {gap * 1e3:.0f} ms apart, "
              f"STOP sent {after * 1e3:.0f} ms after one)")
        assert "link" in loop.records[-1].reason
        with base.lock:
            assert base.core.state != State.FAILSAFE  # the loop kept the deadman fed


class _Rewire:
    """The base's wire, cut and joined again: the same base (core and clock) behind a new pty,
    reached by the host through a symlink that is moved like a re-plugged adapter's name."""

    def __init__(self, tmp: Path) -> None:
        self.core = BaseCore(now=time.monotonic())
        self.path = tmp / "base-port"
        self.base = SimBase.on_pty(core=self.core).start()
        os.symlink(self.base.port_path, self.path)

    def cut(self) -> None:
        old = self.base
        self.base = SimBase.on_pty(core=self.core)  # same core: it keeps its clock and state
        self.base._thread = threading.Thread(target=self.base._run, daemon=True)
        self.base._thread.start()  # no start(): no BOOT frame, no deadman reset
        old._stop.set()
        old._thread.join(1)
        for fd in old._close_fds:
            os.close(fd)
        old._close_fds = ()

    def join(self) -> None:
        tmp = self.path.with_suffix(".new")
        os.symlink(self.base.port_path, tmp)
        os.replace(tmp, self.path)

    def close(self) -> None:
        self.base.close()


@pytest.mark.parametrize("rearm", ["never", "healthy"])
def test_link_cut_fails_safe_and_reconnect_follows_the_rearm_policy(rearm, approach, classifier,
                                                                    tmp_path):
    deadman = DEADMAN_MS
    wire = _Rewire(tmp_path)
    camera = ClearView(approach)
    link = open_link(f"serial://{wire.path}")
    try:
        loop = _loop(camera, link, classifier, deadman_ms=deadman, rearm=rearm, rearm_after_s=0.5)
        loop.start(_pattern())
        assert _step_until(loop, lambda: wire.core.state == State.SEARCHING, 10.0)
        cut_at = time.monotonic()
        wire.cut()
        assert _step_until(loop, lambda: not link.health.connected and
                           time.monotonic() - cut_at > (deadman + 100) / 1000, 5.0)
        end = time.monotonic() + 1.0  # the base is a thread here: on a loaded machine, let it run
        while wire.core.state != State.FAILSAFE and time.monotonic() < end:
            time.sleep(0.01)
        with wire.base.lock:
            assert wire.core.state == State.FAILSAFE and wire.core.faults & P.Fault.DEADMAN
            assert wire.core.deadman_time - cut_at <= deadman / 1000 + 0.05
            print(f"link cut: deadman fired {(wire.core.deadman_time - cut_at) * 1e3:.0f} ms "
                  f"after the cut (deadman {deadman} ms)")
        assert loop.records[-1].command == "stop" and "link" in loop.records[-1].reason
        wire.join()
        assert _step_until(loop, lambda: link.health.connected and loop.failsafe_events, 5.0)
        ev = loop.failsafe_events[-1]
        assert "deadman" in ev.cause
        if rearm == "never":
            _step_until(loop, lambda: False, 1.5)
            assert wire.core.state == State.FAILSAFE and loop.failsafe_latched
            assert ev.rearmed_t is None and "not re-armed" in ev.action
            assert all(r.command == "stop" for r in loop.records[-5:])
        else:
            assert _step_until(loop, lambda: wire.core.state == State.SEARCHING, 5.0)
            assert ev.rearmed_t is not None and ev.rearmed_t - ev.t >= 0.5
            assert link.reboots == 0  # the same base, not a reboot
    finally:
        link.close()
        camera.close()
        wire.close()


@pytest.mark.parametrize("rearm", ["never", "healthy"])
def test_base_reboot_is_detected_stopped_and_the_mission_resent_per_policy(rearm, approach,
                                                                         classifier):
    with _searching_loop(approach, classifier, rearm=rearm,
                         rearm_after_s=0.5) as (loop, link, base, camera):
        with base.lock:  # power cycle: a new core, new boot id, no pattern, BOOT frame
            base.core = BaseCore(now=base.clock())
            base._write(base.core.boot_frames())
            fresh = base.core
        assert _step_until(loop, lambda: loop.failsafe_events, 3.0)
        assert link.reboots == 1 and "rebooted" in loop.failsafe_events[-1].cause
        _step_until(loop, lambda: False, 0.3)
        with base.lock:
            assert any(t == P.MsgType.STOP for _, t, _ in fresh.journal)  # STOP to the new boot
        if rearm == "never":
            _step_until(loop, lambda: False, 1.0)
            assert fresh.state == State.FAILSAFE and fresh.executor is None
            assert loop.failsafe_latched
        else:   # (re-armed once healthy for rearm_after_s: a few frames; a loaded host's
            # frames took over 5 s beside two busy processes and a second test worker)
            assert _step_until(loop, lambda: fresh.state == State.SEARCHING, 20.0)
            with base.lock:
                types = [t for _, t, _ in fresh.journal]
            assert P.MsgType.SEARCH in types and types.index(P.MsgType.ARM) < types.index(P.MsgType.SEARCH)
            assert fresh.executor is not None and fresh.executor.legs == 4


def _short_mission(camera, link, classifier) -> RobotLoop:
    """A three-leg 0.3 m mission stepped until done (at most 600 steps, 60 s of frames at 10 fps;
    a step count, not wall time: a loaded host steps slower and needs fewer steps, as the base
    covers more ground per step): the bit-error runs."""
    loop = _loop(camera, link, classifier)
    loop.start(pattern_from_config(RobotConfig(spacing=0.3, legs=3, speed=0.3)))
    for _ in range(600):
        if loop.done:
            break
        loop.step()
    print(f"short mission: {len(loop.records)} steps, done={loop.done}")
    return loop


def test_bit_errors_on_the_link_during_a_whole_mission(approach, classifier):
    """1e-3 bit errors both ways (about one frame in ten corrupted): the mission completes."""
    # As in the firmware twin below: the host sends the base little, and a loaded host's mission
    # takes fewer steps (21 beside two busy processes and a second test worker). Seed 3 flips
    # its first host-to-base byte at 214, which that run never sent (the base saw no error:
    # nothing to prove); seed 5 flips bytes 27, 30, 55 and 209 that way, 36, 79 and 176 the
    # other.
    link = open_link("loop://?ber=1e-3&seed=5")
    camera = ClearView(approach)
    try:
        loop = _short_mission(camera, link, classifier)
        h = link.health
        assert loop.done, (loop.records[-3:], h, loop.failsafe_events)
        assert h.crc_errors > 0 and link.sim_base.core.crc_errors > 0  # errors really happened
        with link.sim_base.lock:
            assert link.sim_base.core.state != State.FAILSAFE
    finally:
        link.close()
        camera.close()


class _FlakyPipeline:
    """A real pipeline whose classifier fails (FeatureError) for frames ``bad``."""

    def __init__(self, inner, bad: range) -> None:
        self.inner, self.bad = inner, bad

    def process(self, frame, **kw):
        if frame.seq in self.bad:
            raise FeatureError(f"feature vector of frame {frame.seq} has NaN")
        return self.inner.process(frame, **kw)


def test_model_error_mid_mission_stops_and_carries_on(approach, classifier):
    link = open_link("pty://")
    base = link.sim_base
    camera = ClearView(approach)
    try:
        loop = _loop(camera, link, classifier)
        loop.pipeline = _FlakyPipeline(loop.pipeline, range(8, 11))
        loop.start(_pattern())
        seen = []
        for _ in range(20):
            rec = loop.step(read_timeout=1.0)
            with base.lock:
                seen.append((rec, base.core.state))
        bad = [(r, s) for r, s in seen if r.seq in range(8, 11)]
        assert bad and all(r.command == "stop" and "FeatureError" in r.reason and
                           s != State.SEARCHING for r, s in bad)
        after = [(r, s) for r, s in seen if r.seq is not None and r.seq > 12]
        assert any(s == State.SEARCHING for _, s in after)
        assert loop.perception_errors == 3
    finally:
        link.close()
        camera.close()


def test_a_base_that_does_not_take_the_deadman_refuses_the_mission(approach, classifier):
    link = open_link("pty://")
    camera = ClearView(approach)
    try:
        loop = _loop(camera, link, classifier, deadman_ms=450)
        link.get_param = lambda p: 400  # a base that ignores SET_PARAM
        with pytest.raises(RobotError, match="DEADMAN_MS = 400"):
            loop.start(_pattern())
    finally:
        link.close()
        camera.close()


def _run_host(args, tmp_path, faulthandler: bool = False, **kw):
    env = dict(os.environ, PYTHONPATH=str(ROOT), STEREOTRAV_DEADMAN_MS=str(RELAXED_DEADMAN_MS))
    if faulthandler:
        env["PYTHONFAULTHANDLER"] = "1"
    return subprocess.Popen([sys.executable, "-m", "robot.cli", "run", *args,
                             "--out", str(tmp_path / "run")], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, **kw)


def test_sigterm_stops_the_base_writes_the_report_and_exits_143(approach, tmp_path):
    base = SimBase.on_pty().start()
    host = _run_host(["--camera", f"replay://{approach}?loop=1", "--link",
                      f"serial://{base.port_path}", "--quiet"], tmp_path)
    try:
        _wait_until_armed(base, host)
        end = time.monotonic() + 60  # until the loop has decided (GO): a loaded host is slow
        while time.monotonic() < end and host.poll() is None:
            with base.lock:
                if base.core.state == State.SEARCHING:
                    break
            time.sleep(0.05)
        time.sleep(0.3)
        with base.lock:
            n = len(base.core.journal)
        host.send_signal(signal.SIGTERM)
        out, err = host.communicate(timeout=60)
        assert host.returncode == 143, err
        assert "Traceback" not in err, err
        with base.lock:
            tail = [t for _, t, _ in list(base.core.journal)[n:]]
            assert P.MsgType.STOP in tail and base.core.state not in (State.SEARCHING, State.DRIVING)
        import json

        summary = json.loads((tmp_path / "run" / "summary.json").read_text())
        assert summary["result"] == "interrupted (SIGTERM)"
        assert (tmp_path / "run" / "decisions.csv").read_text().count("\n") > 2
    finally:
        if host.poll() is None:
            host.kill()
        base.close()


def test_a_sigterm_landing_in_a_link_write_ends_the_loop_not_logged_as_a_link_fault(approach, classifier):
    """The loop takes any ``Exception`` from a link call as a health event and goes on; the
    SIGTERM handler's exception must not be one (it was: under load it landed in a heartbeat's
    write now and then and the host ran on)."""
    from robot import run as run_mod

    with _searching_loop(approach, classifier) as (loop, link, base, camera):
        def tx_then_signal(fn, *args):
            os.kill(os.getpid(), signal.SIGTERM)  # delivered while still inside the link call
            return fn(*args)

        old = signal.signal(signal.SIGTERM, run_mod._on_sigterm)
        errors = loop.link_errors
        try:
            loop._tx, loop._last_tx_wall = tx_then_signal, -math.inf  # a command and a heartbeat due
            with pytest.raises(run_mod._Terminate):
                for _ in range(3):
                    loop.step()
        finally:
            signal.signal(signal.SIGTERM, old)
        assert loop.link_errors == errors


def _fill_pty(path: str) -> int:
    """Write to the pty slave ``path`` until its buffer is full (what a host sends to a base
    that has stopped reading piles up there); the number of bytes that went in."""
    fd = os.open(path, os.O_WRONLY | os.O_NOCTTY | os.O_NONBLOCK)
    n, took = 0, 1
    try:
        # (the kernel moves bytes on to the line discipline's buffer a moment after a write
        # first finds the port full: full means a second attempt, later, takes nothing)
        while took and n < 1 << 24:
            took = 0
            with contextlib.suppress(BlockingIOError):
                while True:
                    took += os.write(fd, b"\x00" * 256)
            n += took
            time.sleep(0.05)
    finally:
        os.close(fd)
    assert not took, f"the pty took {n} bytes and is still not full"
    return n


def test_a_base_that_stops_reading_mid_mission_cannot_hang_the_host(approach, tmp_path):
    """The base stops reading its pty mid-mission (its port's buffer full, so a write would
    wait for ever): the base's deadman fires, the host sees the FAILSAFE in the STATUS the base
    still sends, its writes time out instead of blocking, and it ends with its report."""
    base = SimBase.on_pty().start()
    host = _run_host(["--camera", f"replay://{approach}?loop=1", "--link",
                      f"serial://{base.port_path}", "--quiet"], tmp_path, faulthandler=True)
    try:
        _wait_until_armed(base, host)
        end = time.monotonic() + 60
        while time.monotonic() < end and host.poll() is None:
            with base.lock:
                if base.core.state == State.SEARCHING:
                    break
            time.sleep(0.05)
        base.reading = False
        assert _fill_pty(base.port_path) > 0
        deaf_at = time.monotonic()
        try:
            out, err = host.communicate(timeout=120)  # tells "ends" from "hangs for ever"
        except subprocess.TimeoutExpired:
            host.send_signal(signal.SIGABRT)
            out, err = host.communicate(timeout=30)
            pytest.fail(f"host still running 120 s after its base stopped reading:\n{err[-6000:]}")
        ended_s = time.monotonic() - deaf_at
        assert "Traceback" not in err, err
        with base.lock:
            assert base.core.state == State.FAILSAFE and base.core.faults & P.Fault.DEADMAN
        import json

        summary = json.loads((tmp_path / "run" / "summary.json").read_text())
        assert summary["result"].startswith("base in FAILSAFE"), summary["result"]
        assert host.returncode == 1 and summary["failsafe_events"], summary
        print(f"host ended {ended_s:.2f} s after its base stopped reading (deadman "
              f"{RELAXED_DEADMAN_MS} ms)")
    finally:
        if host.poll() is None:
            host.kill()
        base.close()


@pytest.mark.slow
def test_ctrl_c_to_the_process_group_of_a_simulated_run(tmp_path):
    """Ctrl-C in a terminal reaches the host and the simulator's children alike."""
    # (what the host inherits matters: a SIGINT ignored here would be ignored in the host too)
    # A shell gives a foreground job the default SIGINT; this test may itself run in the
    # background (`cmd &` ignores SIGINT in the job, and the host would inherit SIG_IGN).
    inherited = signal.getsignal(signal.SIGINT)
    host = _run_host(["--duration", "600"], tmp_path, faulthandler=True,
                     preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        # wait for the live status line: the mission is running
        buf = ""
        end = time.monotonic() + 180
        os.set_blocking(host.stdout.fileno(), False)
        while time.monotonic() < end and "searching" not in buf and host.poll() is None:
            time.sleep(0.2)
            try:
                buf += host.stdout.read() or ""
            except (BlockingIOError, TypeError):
                pass
        assert "searching" in buf or "stopped" in buf, buf
        with open(f"/proc/{host.pid}/status") as f:  # what the host does with SIGINT
            masks = " ".join(x.strip() for x in f if x.startswith(("SigBlk", "SigIgn")))
        os.killpg(host.pid, signal.SIGINT)
        os.set_blocking(host.stdout.fileno(), True)
        try:
            out, err = host.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            host.send_signal(signal.SIGABRT)  # faulthandler: every thread's stack on stderr
            out, err = host.communicate(timeout=30)
            pytest.fail(f"host still running 120 s after SIGINT to its group (SIGINT in the "
                        f"test process: {inherited}; the host's {masks}); its stacks:\n"
                        f"{err[-6000:]}")
        assert host.returncode == 130, err
        assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
        import json

        summary = json.loads((tmp_path / "run" / "summary.json").read_text())
        assert summary["result"] == "interrupted (SIGINT)"
    finally:
        if host.poll() is None:
            os.killpg(host.pid, signal.SIGKILL)


def _busy(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen(["nice", "-n", "5", sys.executable, "-c", "while 1: pass"])
            for _ in range(n)]


@pytest.mark.slow
def test_same_seed_same_decisions_on_an_idle_and_a_loaded_machine(tmp_path):
    """The simulation runs on simulated time: two busy processes beside one of the runs change
    how long it takes, not what it decides."""
    from robot.run import run_mission

    def run(name):
        cfg = RobotConfig(duration=4.0, out=str(tmp_path / name), report_frames=0)
        s = run_mission(cfg, seed=3, quiet=True)
        recs = [(round(r.t, 3), *r.key(), None if r.decision is None else round(r.decision, 4),
                 None if r.odom is None else tuple(round(v, 3) for v in r.odom), r.reason)
                for r in s["records"]]
        return recs, s

    first, s1 = run("idle")
    hogs = _busy(2)
    try:
        second, s2 = run("loaded")
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    assert len(first) >= 40 and first[-1][0] >= 4.0  # simulated seconds
    assert {r[5] for r in first} >= {"stop", "go"}  # it decided something
    assert first == second
    assert not s1["failsafe_events"] and not s2["failsafe_events"]
    assert s1["camera"] == "sim://?seed=3&world=flat"  # what ran, not the config's default URL
    csv1 = [line.split(",", 2)[::2] for line in (tmp_path / "idle" / "decisions.csv").read_text().splitlines()]
    csv2 = [line.split(",", 2)[::2] for line in (tmp_path / "loaded" / "decisions.csv").read_text().splitlines()]
    assert csv1[0] == ["t", "seq,healthy,traversable,ground,decision,command,v,w,mode,reason,why_not,odom_x,odom_y,odom_heading"]
    assert csv1 == csv2  # identical apart from the wall column


@pytest.mark.firmware
@pytest.mark.parametrize("rearm", ["never", "healthy"])
def test_firmware_reboot_is_detected_and_the_mission_resent_per_policy(rearm, approach,
                                                                       classifier):
    """The C firmware under simavr, reset button pressed mid-mission."""
    target = _target("firmware")
    camera = ClearView(approach)
    link = open_link(target.url)
    try:
        loop = _loop(camera, link, classifier, rearm=rearm, rearm_after_s=0.5)
        loop.start(_pattern())
        assert _step_until(loop, lambda: _base_state(link) == State.SEARCHING, 10.0)
        boot = link.boot_id
        target.reset()
        assert _step_until(loop, lambda: loop.failsafe_events, 5.0)
        assert link.reboots == 1 and link.boot_id != boot
        assert "rebooted" in loop.failsafe_events[-1].cause
        # the step that saw the reboot stops (healthy or not: the STATUS it had may still be
        # the old boot's, when the BOOT frame came first)
        assert loop.records[-1].command == "stop" and loop.records[-1].mode == "stopped"
        if rearm == "never":
            _step_until(loop, lambda: False, 1.5)
            st, _ = link.status_age()
            assert st.state == State.FAILSAFE and st.legs == 0 and st.boot_id == link.boot_id
            assert loop.failsafe_latched and loop.failsafe_events[-1].rearmed_t is None
            assert all(r.command == "stop" for r in loop.records[-5:])
            return
        assert _step_until(loop, lambda: _base_state(link) == State.SEARCHING, 8.0)
        st, _ = link.status_age()
        assert st.legs == 4 and st.boot_id == link.boot_id  # the pattern was sent to the new boot
        assert loop.failsafe_events[-1].rearmed_t is not None
    finally:
        link.close()
        camera.close()
        target.close()


@contextlib.contextmanager
def _firmware_on_a_wire(tmp_path, kind="firmware", **wire_kw):
    """The C firmware under simavr (or the simulated base) behind a
    :class:`link_fixtures.PtyWire` the test controls; yields ``(target, wire)``."""
    from link_fixtures import PtyWire

    target = _target(kind)
    port = target.emu.port_path if kind == "firmware" else target.base.port_path
    wire = PtyWire(port, tmp_path, **wire_kw)
    try:
        yield target, wire
    finally:
        wire.close()
        target.close()


@pytest.mark.firmware
@pytest.mark.parametrize("rearm", ["never", "healthy"])
def test_firmware_link_cut_fails_safe_and_reconnect_follows_the_rearm_policy(rearm, approach,
                                                                             classifier, tmp_path):
    """The C firmware under simavr: the host's pty is closed mid-mission (the base keeps
    running); the deadman is judged on the firmware's own STATUS clock, seen on its TX line."""
    deadman = DEADMAN_MS
    with _firmware_on_a_wire(tmp_path) as (_target_, wire):
        camera = ClearView(approach)
        link = open_link(f"serial://{wire.path}")
        try:
            loop = _loop(camera, link, classifier, deadman_ms=deadman, rearm=rearm,
                         rearm_after_s=0.5)
            loop.start(_pattern())
            assert _step_until(loop, lambda: _base_state(link) == State.SEARCHING, 10.0)
            cut_at = time.monotonic()
            wire.cut()
            assert _step_until(loop, lambda: not link.health.connected and
                               time.monotonic() - cut_at > (deadman + 300) / 1000, 5.0)
            assert loop.records[-1].command == "stop" and "link" in loop.records[-1].reason
            during = list(wire.statuses)
            assert during[-1].state == State.FAILSAFE and during[-1].faults & P.Fault.DEADMAN
            lo, hi = _deadman_on_base_clock(during, deadman)
            print(f"firmware link cut: deadman fired {lo}..{hi} ms after the last frame it "
                  f"received, on its clock (deadman {deadman} ms)")
            boot = link.boot_id
            wire.join()
            assert _step_until(loop, lambda: link.health.connected and loop.failsafe_events, 5.0)
            ev = loop.failsafe_events[-1]
            assert "deadman" in ev.cause
            assert link.reboots == 0 and link.boot_id == boot  # the same base, not a reboot
            if rearm == "never":
                _step_until(loop, lambda: False, 1.5)
                assert _base_state(link) == State.FAILSAFE and loop.failsafe_latched
                assert ev.rearmed_t is None and "not re-armed" in ev.action
                assert all(r.command == "stop" for r in loop.records[-5:])
            else:
                assert _step_until(loop, lambda: _base_state(link) == State.SEARCHING, 5.0)
                assert ev.rearmed_t is not None and ev.rearmed_t - ev.t >= 0.5
                st, _ = link.status_age()
                assert st.legs == 4 and not st.faults & P.Fault.DEADMAN  # the pattern kept
        finally:
            link.close()
            camera.close()


@contextlib.contextmanager
def _firmware_searching_loop(folder: Path, classifier, tmp_path, wire_kw=None, kind="firmware",
                             **cfg):
    """:func:`_searching_loop` with the C firmware (or ``kind`` "sim") behind a wire: yields
    ``(loop, link, wire, camera)`` with the base running the pattern."""
    with _firmware_on_a_wire(tmp_path, kind, **(wire_kw or {})) as (_t, wire):
        link = open_link(f"serial://{wire.path}")
        camera = ClearView(folder)
        try:
            loop = _loop(camera, link, classifier, **cfg)
            loop.start(_pattern())
            assert _step_until(loop, lambda: _base_state(link) == State.SEARCHING, 10.0)
            yield loop, link, wire, camera
        finally:
            link.close()
            camera.close()


def _first_stop_on_the_wire(wire, after: float) -> float | None:
    return next((t for t, typ in list(wire.host_frames) if t > after and typ == P.MsgType.STOP),
                None)


@pytest.mark.firmware
def test_firmware_frozen_host_process_lets_the_deadman_fire(approach, tmp_path):
    """SIGSTOP on a ``stereotrav run`` process driving the C firmware: judged on the firmware's
    STATUS clock (its ``uptime_ms`` and ``rx_frames``)."""
    deadman = DEADMAN_MS
    with _firmware_on_a_wire(tmp_path) as (_t, wire):
        host = start_replay_host(approach, str(wire.path), tmp_path / "run", deadman)
        try:
            end = time.monotonic() + 90
            while time.monotonic() < end and host.poll() is None and not any(
                    s.state != State.FAILSAFE for s in list(wire.statuses)):
                time.sleep(0.05)
            assert host.poll() is None, host.stderr.read().decode()
            time.sleep(1.0)  # the loop running, the base under its control
            assert wire.statuses[-1].state != State.FAILSAFE
            frozen = time.monotonic()
            host.send_signal(signal.SIGSTOP)
            time.sleep((deadman + 400) / 1000)
            sent = [t for t, _ in list(wire.host_frames)]
            assert sent[-1] - frozen <= 0.02  # nothing but frames already on the wire
            lo, hi = _deadman_on_base_clock(list(wire.statuses), deadman)
            print(f"firmware, frozen host: deadman fired {lo}..{hi} ms after the last frame it "
                  f"received, on its clock (deadman {deadman} ms)")
        finally:
            host.send_signal(signal.SIGKILL)
            host.wait(5)


@pytest.mark.firmware
def test_firmware_status_stopped_while_it_still_receives_stops_within_link_timeout(
        approach, classifier, tmp_path):
    with _firmware_searching_loop(approach, classifier, tmp_path,
                                  link_timeout=0.3) as (loop, link, wire, camera):
        judged = _LinkJudgements(loop)
        # a judgement before the silence: on a busy machine the first one after it may already
        # answer it, and the gap between judgements needs two (CI-like run: max() of nothing)
        judged.step()
        wire.mute_base = True  # the firmware goes on receiving; its STATUS no longer arrives
        muted = time.monotonic()
        end = time.monotonic() + 3.0
        while time.monotonic() < end and _first_stop_on_the_wire(wire, muted) is None:
            judged.step()
        stopped = _first_stop_on_the_wire(wire, muted)
        assert stopped is not None, "no STOP 3 s after STATUS stopped arriving"
        last_status = link._status_time
        bound, gap, after = judged.bound(0.3)
        assert stopped - last_status <= bound, (stopped - last_status, gap, after)
        assert "link" in loop.records[-1].reason
        _step_until(loop, lambda: False, 0.3)
        st = wire.statuses[-1]  # what the firmware says on its TX line (the host hears none)
        assert st.state not in (State.SEARCHING, State.DRIVING, State.FAILSAFE), st
        print(f"firmware, STATUS silence: STOP on the wire {(stopped - last_status) * 1e3:.0f} ms "
              f"after the last STATUS arrived (link_timeout 300 ms, judgements {gap * 1e3:.0f} ms "
              f"apart, STOP sent {after * 1e3:.0f} ms after one)")


@pytest.mark.firmware
def test_firmware_bit_errors_on_the_link_during_a_whole_mission(approach, classifier, tmp_path):
    """1e-3 bit errors both ways between the host and the C firmware: the mission completes."""
    # The host sends only a few hundred bytes to the base in this short mission: at 1e-3 some
    # seeds flip none of them (nothing to prove). Seed 4 flips bits 38, 87, 123, 162 and 175
    # bytes into that direction, within the mission start and its first heartbeats.
    with _firmware_on_a_wire(tmp_path, ber=1e-3, seed=4) as (_t, wire):
        link = open_link(f"serial://{wire.path}")
        camera = ClearView(approach)
        try:
            loop = _short_mission(camera, link, classifier)
            h = link.health
            assert loop.done, (loop.records[-3:], h, loop.failsafe_events)
            st = wire.statuses[-1]
            # errors really happened, both ways
            assert wire.flipped_to["to_base"] > 0 and wire.flipped_to["to_host"] > 0
            assert h.crc_errors > 0 and st.crc_errors > 0
            assert not loop.failsafe_events and st.state != State.FAILSAFE
            print(f"firmware, bit errors: {wire.flipped_to} bits flipped, host CRC errors "
                  f"{h.crc_errors}, firmware CRC errors {st.crc_errors}, mission done")
        finally:
            link.close()
            camera.close()


@pytest.mark.parametrize("kind", ["sim", pytest.param("firmware", marks=pytest.mark.firmware)])
def test_camera_stall_during_a_slow_perception_stops_within_200ms(kind, approach, classifier,
                                                                  tmp_path):
    """The stall begins while the loop is inside the last frame's perception, and that takes
    350 ms (slower than one perception at load 18 here): the stall guard's STOP reaches the
    wire within 200 ms of the last frame all the same; GO again only from the loop."""
    slow_s = 0.35
    with _firmware_searching_loop(approach, classifier, tmp_path, kind=kind,
                                  camera_timeout=0.1) as (loop, link, wire, camera):
        real = loop.pipeline.process

        def slow(frame, **kw):
            if frame.seq == camera.n and camera.stalled:  # the last frame before the stall
                time.sleep(slow_s)
            return real(frame, **kw)

        loop.pipeline.process = slow
        camera.stall_after_next = True
        while not camera.stalled:
            loop.step()
        last = camera.delivered_at
        rec = loop.step()  # (its perception: the last frame's, unless the read was before it)
        end = time.monotonic() + 2.0
        while time.monotonic() < end and _first_stop_on_the_wire(wire, last) is None:
            rec = loop.step()
        stopped = _first_stop_on_the_wire(wire, last)
        assert stopped is not None, "no STOP 2 s after the camera stalled"
        sent = loop.stall_guard.sent_at - last
        assert stopped - last <= 0.2, (stopped - last, f"handed to the link after {sent:.3f} s")
        assert loop.stall_guard is not None and loop.stall_guard.stops >= 1  # one per perception
        assert rec.command == "stop" and "camera" in rec.reason, rec
        _step_until(loop, lambda: False, 0.3)
        assert _base_state(link) not in (State.SEARCHING, State.DRIVING)
        assert all(r.command in ("stop", "none") for r in loop.records[-3:])
        print(f"{kind}, camera stall in a {slow_s * 1e3:.0f} ms perception: STOP on the wire "
              f"{(stopped - last) * 1e3:.0f} ms after the last frame (sent by the guard at {sent * 1e3:.0f} ms)")
        camera.stalled = False
        n = len(loop.records)
        assert _step_until(loop, lambda: _base_state(link) == State.SEARCHING, 5.0)
        assert "go" in [r.command for r in loop.records[n:]]  # the loop's GO, after good frames


def test_the_stall_guard_cannot_keep_a_hung_loop_alive(approach, classifier):
    """Loop hung in perception and camera stalled at once: the guard sends its one STOP (the
    motors stop early) and nothing more, so the deadman still latches FAILSAFE."""
    deadman = DEADMAN_MS
    link = open_link("pty://")
    camera = ClearView(approach)
    try:
        loop = _loop(camera, link, classifier, deadman_ms=deadman, camera_timeout=0.1)
        loop.start(_pattern())
        assert _step_until(loop, lambda: _base_state(link) == State.SEARCHING, 10.0)
        release = threading.Event()
        real = loop.pipeline.process
        loop.pipeline.process = lambda *a, **k: (release.wait(10), real(*a, **k))[1]
        camera.stall_after_next = True
        camera.next_due = time.monotonic()  # the hung step must get its frame (10 fps camera)
        hung = threading.Thread(target=loop.step, daemon=True)
        hung.start()
        time.sleep((deadman + 400) / 1000)
        sts = list(link.statuses)
        stops = loop.stall_guard.stops
        release.set()
        hung.join(5)
        assert stops == 1
        lo, hi = _deadman_on_base_clock(sts, deadman)
        stopped = [s for s in sts if s.state == State.PAUSED]
        assert stopped, "the guard's STOP did not stop the base before the deadman"
        print(f"hung loop + stalled camera: one guard STOP, deadman fired {lo}..{hi} ms after it")
    finally:
        link.close()
        camera.close()


def test_rearm_after_a_host_stall_waits_its_healthy_time_from_the_event(approach, classifier):
    """A hung step trips the deadman while every input still looks healthy to the host: the
    re-arm (policy "healthy") still waits ``rearm_after_s`` counted from the FAILSAFE, not from
    inputs that were healthy before it (the soak re-armed such trips at once)."""
    deadman, after = 600, 1.0
    link = open_link("pty://")
    base = link.sim_base
    camera = ClearView(approach)
    try:
        loop = _loop(camera, link, classifier, deadman_ms=deadman, rearm="healthy",
                     rearm_after_s=after)
        loop.start(_pattern())
        assert _step_until(loop, lambda: base.core.state == State.SEARCHING, 10.0)
        _step_until(loop, lambda: False, after + 0.2)  # healthy for longer than rearm_after_s
        real = loop.pipeline.process
        loop.pipeline.process = lambda *a, **k: (time.sleep((deadman + 300) / 1000), real(*a, **k))[1]
        loop.step()  # hangs past the deadman
        loop.pipeline.process = real
        assert _step_until(loop, lambda: loop.failsafe_events and
                           loop.failsafe_events[-1].rearmed_t is not None, 5.0)
        ev = loop.failsafe_events[-1]
        assert "deadman" in ev.cause and ev.rearmed_t - ev.t >= after, ev
    finally:
        link.close()
        camera.close()
