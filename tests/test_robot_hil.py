"""Hardware-in-the-loop tests of the robot loop: real perception, the shipped ONNX model, and
the simulated base (or the C firmware under simavr) behind a real pseudo-terminal."""

from __future__ import annotations

import signal
import time

from firmware_link import open_link
from firmware_link.protocol import State
from firmware_link.simbase import SimBase
from perception.camera import open_camera
from perception.camera.base import StereoSource
from perception.terrain import DEFAULT_SPEC
from robot.config import RobotConfig
from robot.loop import RobotLoop
from robot.mission import pattern_from_config
from robot.pipeline import PerceptionPipeline
from robot_fixtures import start_replay_host

FAR = 6    # frames 0..5: the box is 1.7-2.2 m ahead (traversable)
NEAR = 6   # frames 6..: the box is 0.30-0.34 m ahead (not traversable)


def _loop(camera, link, classifier, **cfg) -> RobotLoop:
    # The deadman is not what these tests are about: long enough for a live loop on a shared,
    # loaded machine (tests/test_robot_failsafe.py proves the deadman itself).
    config = RobotConfig(**{"resume_frames": 2, "blocked_timeout": 1000.0, "deadman_ms": 2500, **cfg})
    pipeline = PerceptionPipeline(camera.camera_info.calibration, classifier, DEFAULT_SPEC)
    return RobotLoop(camera, link, pipeline, config)


def _pattern():
    return pattern_from_config(RobotConfig(spacing=1.0, legs=4, speed=0.2))


def test_clear_scene_drives_and_obstacle_stops_on_the_wire_within_one_frame(approach, classifier):
    camera = open_camera(f"replay://{approach}")
    link = open_link("pty://")
    base = link.sim_base
    try:
        loop = _loop(camera, link, classifier)
        loop.start(_pattern())
        states = []
        for _ in range(10):
            rec = loop.step(read_timeout=1.0)
            with base.lock:
                states.append((rec, base.core.state))
        far = [r for r, _ in states if r.seq is not None and r.seq < FAR]
        assert all(r.traversable for r in far), [(r.seq, r.decision) for r in far]
        # GO after two good frames: the base is executing the pattern.
        assert any(s in (State.SEARCHING,) for r, s in states if r.seq is not None and r.seq < FAR)
        first_bad = next(i for i, (r, _) in enumerate(states) if r.seq is not None and r.seq >= NEAR)
        rec, state = states[first_bad]
        assert rec.traversable is False and rec.command == "stop"
        assert state not in (State.SEARCHING, State.DRIVING), state
    finally:
        link.close()
        camera.close()


class _Stalling(StereoSource):
    """A real replay that stops delivering frames after ``n`` (a camera that hangs)."""

    def __init__(self, inner, n: int) -> None:
        super().__init__()
        self.inner, self.n, self.stalled_at = inner, n, None
        self.last_frame_at: float | None = None  # when the last frame was handed out

    @property
    def camera_info(self):
        return self.inner.camera_info

    def _read_internal(self, timeout):
        if self.n > 0:
            frame = self.inner.read(timeout)
            if frame is not None:
                self.n -= 1
                self.last_frame_at = time.monotonic()
            return frame
        if self.stalled_at is None:
            self.stalled_at = time.monotonic()
        time.sleep(timeout or 0)
        return None

    def _close_internal(self):
        self.inner.close()


def test_stalled_camera_stops_the_base_within_200_ms(approach, classifier, tmp_path):
    from link_fixtures import PtyWire
    from firmware_link.protocol import MsgType

    camera = _Stalling(open_camera(f"replay://{approach}?loop=1"), n=4)
    base = SimBase.on_pty().start()
    wire = PtyWire(base.port_path, tmp_path)  # the STOP is timed where it passes the wire
    link = open_link(f"serial://{wire.path}")
    try:
        loop = _loop(camera, link, classifier, camera_timeout=0.15)
        loop.start(_pattern())
        searching = False
        while camera.stalled_at is None:  # the frames, then the stall (perhaps mid-perception)
            # the last frame's step waits as long as a running loop does, not the 1 s asked
            # of the first ones (a step's wait also bounds the stall guard's)
            loop.step(read_timeout=1.0 if camera.n > 1 else None)
            with base.lock:
                searching |= base.core.state == State.SEARCHING
        end = time.monotonic() + 1.0
        stop = None
        while stop is None and time.monotonic() < end:
            loop.step()
            stop = next((t for t, typ in list(wire.host_frames)
                         if t > camera.last_frame_at and typ == MsgType.STOP), None)
        assert searching, "the base never ran the pattern on the good frames"
        assert stop is not None, "no STOP 1 s after the camera stalled"
        assert stop - camera.last_frame_at <= 0.2, (
            stop - camera.last_frame_at, f"guard STOPs {loop.stall_guard.stops}",
            [(r.seq, r.command, r.reason, round((r.wall - camera.last_frame_at) * 1e3),
              {k: round(v) for k, v in r.timings_ms.items()}) for r in loop.records[-4:]])
        assert "camera" in loop.records[-1].reason
        with base.lock:
            assert base.core.state != State.SEARCHING
    finally:
        link.close()
        wire.close()
        base.close()
        camera.close()


def test_killed_host_leaves_the_base_in_failsafe_within_its_deadman(approach, tmp_path):
    deadman = 0.3
    base = SimBase.on_pty().start()
    with base.lock:
        from firmware_link.protocol import Param

        base.core.params[Param.DEADMAN_MS] = int(deadman * 1000)
    # the host writes the deadman to the base with SET_PARAM
    host = start_replay_host(approach, base.port_path, tmp_path / "run", int(deadman * 1000))
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60:
            with base.lock:
                armed = base.core.state != State.FAILSAFE
            if armed or host.poll() is not None:
                break
            time.sleep(0.02)
        assert host.poll() is None, host.stderr.read().decode()
        assert armed, "the host never armed the base"
        time.sleep(0.5)  # a few loop iterations with the base under host control
        with base.lock:
            assert base.core.params[Param.DEADMAN_MS] == int(deadman * 1000)
        killed = base.clock()  # the base's clock (here the same monotonic clock as ours)
        host.send_signal(signal.SIGKILL)
        host.wait(5)
        time.sleep(deadman + 0.3)
        with base.lock:
            assert base.core.state == State.FAILSAFE
            assert base.core.v_cmd == 0 and base.core.w_cmd == 0
            fired, last_rx = base.core.deadman_time, base.core.last_valid
        assert fired is not None and fired - killed <= deadman + 0.05, (fired - killed, last_rx - killed)
    finally:
        if host.poll() is None:
            host.kill()
        base.close()


def _replay_once(approach, classifier) -> list[tuple]:
    camera = open_camera(f"replay://{approach}")
    link = open_link("pty://")
    t = [0.0]

    def clock():
        t[0] += 0.05
        return t[0]

    try:
        config = RobotConfig(resume_frames=2, blocked_timeout=1000.0, camera_timeout=10.0,
                             deadman_ms=2500)
        pipeline = PerceptionPipeline(camera.camera_info.calibration, classifier, DEFAULT_SPEC)
        loop = RobotLoop(camera, link, pipeline, config, clock=clock)
        # The base runs on its own; its first STATUS must be in before the first step, or
        # whether frame 0 is healthy depends on how fast this process got there (warm caches
        # on the second replay: frame 0 unhealthy, every later decision one frame late).
        link.wait_status(lambda s: True, 5.0)
        loop.start(_pattern())
        while not loop.camera_ended:
            loop.step(read_timeout=1.0)
        return [r.key() for r in loop.records if r.seq is not None]
    finally:
        link.close()
        camera.close()


def test_replay_of_a_recorded_run_gives_the_same_decisions_twice(approach, classifier):
    first = _replay_once(approach, classifier)
    second = _replay_once(approach, classifier)
    assert len(first) == 10
    assert first == second
    assert {k[4] for k in first} >= {"stop", "go"}  # the run did both, so the check can fail


def test_go_and_stop_reach_the_c_firmware_under_simavr(approach, classifier):
    from link_fixtures import FirmwareTarget

    target = FirmwareTarget()  # skips with the reason when avr-gcc/simavr are missing
    camera = open_camera(f"replay://{approach}")
    link = open_link(target.url)
    try:
        loop = _loop(camera, link, classifier)
        loop.start(_pattern())
        seen = []
        for _ in range(10):
            rec = loop.step(read_timeout=1.0)
            after = link.clock()  # the first STATUS sent after this step's command was ACKed
            st = link.wait_status(lambda s: True, 0.5, newer_than=after)
            seen.append((rec, State(int(st.state))))
        assert any(s == State.SEARCHING for r, s in seen if r.seq is not None and r.seq < FAR)
        r, s = next((r, s) for r, s in seen if r.seq is not None and r.seq >= NEAR)
        assert r.command == "stop" and s != State.SEARCHING
    finally:
        link.close()
        camera.close()
        target.close()
