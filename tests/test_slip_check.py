"""The slip check (robot/slip_check.py) and the sim rig's gyro (robot/sim/gyro.py).

The last test drives seed 22's spot through the real loop and the real simulated base on a pty,
in lock-step as :mod:`robot.simulation` runs it (in-process here): at (1.502, 0.248, -0.069)
a turn in place turned the odometry -1.41 rad while the body turned +0.05 (last session's run);
the loop must STOP for good, the reason naming both figures, within a bound measured here.
"""

from __future__ import annotations

import math
import re
import time
from types import SimpleNamespace

import numpy as np
import pytest

from robot.slip_check import SlipCheck, SlipParams


def _samples(t0: float, t1: float, rate: float, rng, dt: float = 1 / 240, bias: float = 0.0):
    t = np.arange(t0 + dt, t1 + 1e-9, dt)
    z = rate + bias + rng.normal(0.0, SlipParams().noise_density / math.sqrt(dt), t.size)
    return np.column_stack([t, np.zeros_like(t), np.zeros_like(t), z])


def _drive(check: SlipCheck, odom_rate, gyro_rate, seconds: float, seed: int = 0,
           bias: float = 0.0):
    """Step the check at 10 Hz: odometry heading (whole mrad, as STATUS) and gyro samples."""
    rng = np.random.default_rng(seed)
    h, out = 0.0, None
    for k in range(int(round(seconds * 10))):
        t0, t1 = k / 10, (k + 1) / 10
        h += odom_rate(t1) * 0.1
        out = check.update(t1, (0.0, 0.0, round(math.remainder(h, 2 * math.pi), 3)),
                           _samples(t0, t1, gyro_rate(t1), rng, bias=bias)) or out
    return out


def test_agreeing_turns_with_the_gyro_noise_and_worst_bias_never_fire() -> None:
    bias = SlipParams().bias_bound   # the datasheet's worst zero-rate offset, uncalibrated
    for seed in range(5):
        chk = SlipCheck([0, 0, 1])
        rate = lambda t: -0.6 if (t % 8.0) < 4.0 else 0.6   # noqa: E731 - turns both ways
        assert _drive(chk, rate, rate, 30.0, seed, bias=bias) is None
        assert chk.steps > 250 and 0.0 < chk.worst[0] < 1.0


def test_a_turn_the_gyro_does_not_see_fires_and_names_both_figures() -> None:
    chk = SlipCheck([0, 0, 1])
    why = _drive(chk, lambda t: -0.6 if t > 1.0 else 0.0, lambda t: 0.0, 3.0)
    assert why is not None and why.startswith("slip:")
    assert re.fullmatch(r"slip: the odometry turned -0\.\d{3} rad in [\d.]+ s, "
                        r"the gyro [+-]0\.0\d\d rad \(bound 0\.\d{3} rad\)", why), why
    assert 1.0 < chk.fired_at <= 1.3    # 0.6 rad/s unseen: over the bound within 0.3 s
    assert chk.summary()["fired"] == why and chk.update(9.0, (0, 0, 0), None) == why  # latched


def test_the_bound_is_the_sum_its_docstring_names() -> None:
    p = SlipParams()
    b = p.bound(1.0, 0.5)
    assert b == pytest.approx(p.sigmas * p.noise_density + p.bias_bound + p.resolution_rad
                              + p.rough_rad + p.scale * 0.5)
    assert p.bound(1.0, 0.5, 0.09) == pytest.approx(b + 0.09)


def _real_time(check: SlipCheck, odom_rate, gyro_rate, seconds: float, status_lag: float):
    """Real time: the camera's clock 1000 s off the loop's, frames arriving 30 ms after their
    capture, STATUS (its own odometry, whole mrad) read ``status_lag`` after the capture."""
    rng = np.random.default_rng(1)
    h, out = 0.0, None
    for k in range(int(round(seconds * 10))):
        t0, t1 = k / 10, (k + 1) / 10
        g = _samples(t0, t1, 0.0, rng)
        g[:, 3] = [gyro_rate(t) for t in g[:, 0]] + g[:, 3]
        g[:, 0] += 1000.0
        t_status = t1 + status_lag
        h = sum(odom_rate(t) for t in np.arange(1, int(round(t_status * 240)) + 1) / 240) / 240
        out = check.update(t1 + 0.03, (0.0, 0.0, round(math.remainder(h, 2 * math.pi), 3)), g,
                           odom_time=t_status, frame_time=(t1 + 0.03, t1 + 1000.0)) or out
    return out


def test_real_time_streams_are_compared_on_one_clock() -> None:
    turns = lambda t: -0.6 if (t % 4.0) < 2.0 else 0.6   # noqa: E731 - a turn change every 2 s
    for lag in (0.0, 0.1, 0.25):   # STATUS newer than the frame's last gyro sample by up to 0.25 s
        chk = SlipCheck([0, 0, 1], SlipParams(skew_s=0.05))
        assert _real_time(chk, turns, turns, 12.0, lag) is None, (lag, chk.worst)
        assert chk.steps > 100
    chk = SlipCheck([0, 0, 1], SlipParams(skew_s=0.05))
    why = _real_time(chk, lambda t: -0.6 if t > 2.0 else 0.0, lambda t: 0.0, 4.0, 0.1)
    assert why is not None and 2.0 < chk.fired_at < 2.6


def test_no_gyro_turns_the_check_off_and_says_so() -> None:
    chk = SlipCheck([0, 0, 1])
    for k in range(30):
        assert chk.update(k / 10, (0, 0, -0.06 * k), None) is None   # a turn: no gyro to judge
    assert chk.summary()["state"] == "off: no gyro on the frames" and chk.steps == 0
    chk = SlipCheck(None)
    assert chk.update(0.1, (0, 0, 0), np.zeros((0, 4))) is None
    assert chk.summary()["state"] == "off: no gyro axis known"


def test_a_new_boot_restarts_the_comparison() -> None:
    chk = SlipCheck([0, 0, 1])
    rng = np.random.default_rng(0)
    for k in range(10):
        assert chk.update((k + 1) / 10, (0, 0, 1.2), _samples(k / 10, (k + 1) / 10, 0.0, rng),
                          boot=1) is None
    # the rebooted base's odometry starts again at 0: a jump, not a turn
    assert chk.update(1.1, (0, 0, 0.0), _samples(1.0, 1.1, 0.0, rng), boot=2) is None
    assert chk.update(1.2, (0, 0, 0.0), _samples(1.1, 1.2, 0.0, rng), boot=2) is None


def test_the_sim_gyro_sees_the_body_turn_with_its_datasheet_errors() -> None:
    from robot.sim.body import BodyConfig, Pose2D
    from robot.sim.rig import RigConfig
    from robot.sim.scene import SceneSpec
    from robot.sim.world import SimWorld

    with SimWorld(SceneSpec(), RigConfig(width=32, height=20), robot=BodyConfig(),
                  start=Pose2D(0, 0, 0), rng=3) as w:
        w.step(0.5, 0.0, 0.0)
        w.take_gyro()
        y0 = w.pose().yaw
        w.step(2.0, 0.0, 0.6)
        g = w.take_gyro()
        turned = math.remainder(w.pose().yaw - y0, 2 * math.pi)
        bias = w.gyro.bias
    assert g.shape == (480, 4)                       # one sample a physics step (240 Hz)
    assert np.allclose(np.diff(g[:, 0]), 1 / 240)
    assert np.all(np.abs(bias) <= SlipParams().bias_bound)
    integral = float(np.sum(g[:, 3]) / 240)
    assert turned > 0.8
    assert abs(integral - turned) <= 2.0 * abs(bias[2]) + 5e-3   # bias x 2 s plus noise
    with SimWorld(SceneSpec(), RigConfig(width=32, height=20), robot=BodyConfig(), rng=4) as w2:
        assert not np.allclose(w2.gyro.bias, bias)   # seeded per world


def test_sim_camera_frames_carry_the_samples_since_the_last_frame() -> None:
    from robot.sim.body import BodyConfig
    from robot.sim.camera import SimCamera
    from robot.sim.rig import RigConfig
    from robot.sim.scene import SceneSpec
    from robot.sim.world import SimWorld

    world = SimWorld(SceneSpec(), RigConfig(width=32, height=20), robot=BodyConfig(), rng=1)
    with SimCamera(world, fps=10.0, advance=True) as cam:
        assert cam.camera_info.extra["gyro_up"] == [0.0, 0.0, 1.0]
        f1, f2 = cam.read(), cam.read()
    assert f1.gyro.shape == f2.gyro.shape == (24, 4)      # 240 Hz over a 0.1 s frame period
    assert f1.gyro[-1, 0] == pytest.approx(f1.device_time) and f2.gyro[0, 0] > f1.device_time
    with SimCamera(SimWorld(SceneSpec(), RigConfig(width=32, height=20))) as still:
        assert still.read().gyro is None                  # no robot, no gyro


# -- a turn in place blocked by a post, through the real loop and base -----------------------------

class _LockstepCamera:
    """The world in this process, stepped as robot.simulation's world process does: one frame
    period per read, the base ticked every ``tick`` physics steps; tiny frames (the pipeline
    here does not look at them)."""

    def __init__(self, world, base, drive, fps: float = 10.0, tick: int = 2) -> None:
        from perception.camera.base import CameraInfo

        self.world, self.base, self.drive, self.tick = world, base, drive, tick
        self.frame_steps = round(1.0 / (fps * world.physics_dt))
        self.n, self.seq = 0, 0
        self.camera_info = CameraInfo(url="sim://", backend="sim", calibration=None,
                                      extra={"gyro_up": [0.0, 0.0, 1.0]})
        self.true_yaw: list[tuple[float, float]] = []
        self.true_xy: list[tuple[float, float, float]] = []   # (t, x, y) per frame

    def _odom(self):
        o = self.world.odometry()
        return (o.x, o.y, o.yaw)

    def read(self, timeout=None):
        from perception.camera.base import Frame

        w, dt = self.world, self.world.physics_dt
        for k in range(0, self.frame_steps, self.tick):
            self.drive._pose = self._odom()
            self.base.tick_to((self.n + k) * dt)
            w.step(self.tick * dt, *self.drive.cmd)
        self.n += self.frame_steps
        self.drive._pose = self._odom()
        self.base.set_time(self.n * dt)
        self.seq += 1
        pose = w.pose()
        self.true_yaw.append((self.n * dt, pose.yaw))
        self.true_xy.append((self.n * dt, pose.x, pose.y))
        img = np.zeros((8, 8), np.uint8)
        return Frame(left=img, right=img, seq=self.seq, device_time=self.n * dt,
                     host_time=time.monotonic(), gyro=w.take_gyro())

    def close(self) -> None:
        pass


class _ClearPipeline:
    """Perception that says "clear" on every frame: the stop can only come from the slip."""

    def process(self, frame, fuse=True):
        return SimpleNamespace(traversable=True, ground_found=True, decision=1.0, fusion=None,
                               corridor_clear_m=math.nan, timings_ms={}, why_not="", vetoes=())


def _post_scene(post):
    """Flat grass with one post (6 cm across, 0.5 m tall) at ``post``."""
    from robot.sim.scene import ObstacleSpec, SceneSpec

    return SceneSpec(setting="outdoor", ground="grass", obstacles=(
        ObstacleSpec("cylinder", post[0], post[1], 0.0, (0.06, 0.06, 0.5), texture="metal"),))


def _spot_run(check: bool, steps: int, recoveries: int = 3, start=(0.0, 0.0, 0.0),
              pattern=None, params=None, camera_out=None, post=(0.15, -0.22)):
    """A spot where the body cannot turn in place: a post 2 cm off its right side, beside
    the front corner, which the chassis meets a few degrees into a right turn (the wheels
    then spin: the slip the gyro sees). The base turns in place to face a leg south;
    ``check`` off leaves the loop without a gyro axis, ``recoveries`` the slip recovery's
    bound (0: the honest end at once); ``start``, ``pattern``, ``params`` (RecoveryParams)
    and ``post`` replace the defaults; ``camera_out`` (a list) gets the camera (its true
    poses and the world's safety record). Returns (records, loop summary, true yaw per
    frame)."""
    from firmware_link import open_link
    from firmware_link.patterns import PatternKind, SearchPattern
    from firmware_link.protocol import Param
    from robot.config import RobotConfig
    from robot.loop import RobotLoop
    from robot.slip_recovery import RecoveryParams
    from robot.sim.body import BodyConfig, Pose2D
    from robot.sim.rig import RigConfig
    from robot.sim.world import SimWorld
    from robot.simulation import LockstepDrivetrain, _lockstep_base_class

    scene = _post_scene(post)
    body = BodyConfig()
    world = SimWorld(scene, RigConfig(width=32, height=20).with_(mount_x=body.length / 2),
                     robot=body, start=Pose2D(*start), rng=22)
    drive = LockstepDrivetrain()
    base = _lockstep_base_class().on_pty(drivetrain=drive)
    base.start()
    link = open_link(f"serial://{base.port_path}", auto_heartbeat_s=None, ack_timeout_s=0.5,
                     stop_retry_s=0.05, stop_deadline_s=3.0)
    camera = _LockstepCamera(world, base, drive)
    try:
        for _ in range(5):          # settle on the ground, as a mission's first frames do
            camera.read()
        link.set_param(Param.MAX_ANGULAR_MRAD_S, 600)   # a brisk turn in place
        loop = RobotLoop(camera, link, _ClearPipeline(), RobotConfig(),
                         clock=lambda: camera.n * world.physics_dt, poll_status=True)
        if not check:
            loop.slip.check = loop.slip.recovery.check = SlipCheck(None)
        loop.slip.recovery.p = params or RecoveryParams(max_recoveries=recoveries)
        # one leg heading south-west: the base turns in place -2.3 rad to face it
        loop.start(pattern or SearchPattern(PatternKind.PARALLEL_TRACK, 1.2, legs=1,
                                            speed_mps=0.3, start_heading_rad=-1.5,
                                            area_m=(2.0, 1.2)))
        if camera_out is not None:
            camera_out.append(camera)
        records = [loop.step() for _ in range(steps)]
        return records, loop.summary(), {round(t, 3): y for t, y in camera.true_yaw}
    finally:
        link.close()
        base.close()
        world.close()


def _turned(a: float, b: float) -> float:
    return math.remainder(b - a, 2 * math.pi)


def test_a_turn_blocked_by_a_post_without_recovery_stops_the_loop_for_good() -> None:
    # Without the check the base turns on: its odometry leaves the body by over a radian
    # (measured -1.9) while the chassis presses against the post.
    cams: list = []
    recs, _, true_yaw = _spot_run(False, 40, camera_out=cams)
    go = next(r for r in recs if r.command == "go")
    last = recs[-1]
    lost = _turned(go.odom[2], last.odom[2]) - _turned(true_yaw[round(go.t, 3)],
                                                      true_yaw[round(last.t, 3)])
    assert lost < -1.0, lost
    assert [e[4] for e in cams[0].world.safety.events if e[0] == "collision"] == ["cylinder"]
    # With it and no recovery allowed: STOP for good, the reason naming both figures, soon
    # after the GO.
    recs, summary, true_yaw = _spot_run(True, 40, recoveries=0)
    go = next(r for r in recs if r.command == "go")
    stop = next(r for r in recs if r.mode == "gave up")
    assert stop.command == "stop" and stop.reason.startswith("slip: the odometry turned -")
    assert "the gyro" in stop.reason and "bound" in stop.reason
    # measured 0.5 s after the GO: 0.2 s of free turn to the post, then 0.3 s to a 0.08 rad
    # disagreement (lock-step: the same on any host)
    assert stop.t - go.t <= 0.55, stop.t - go.t
    lost = _turned(go.odom[2], stop.odom[2]) - _turned(true_yaw[round(go.t, 3)],
                                                      true_yaw[round(stop.t, 3)])
    assert -0.3 < lost < -0.05, lost          # caught while the error is still small
    later = recs[recs.index(stop):]
    assert all(r.mode == "gave up" and r.command in ("stop", "none") for r in later)
    assert len(later) > 20 and {r.reason for r in later} == {stop.reason}
    fired = summary["slip_check"]["fired"]
    assert summary["slip_check"]["state"] == "on" and stop.reason == (
        f"{fired}; 0 recoveries already (at most 0)")
    assert summary["slip_recovery"]["recoveries"] == []


def test_a_recording_replays_the_gyro_samples_and_the_up_axis_exactly(tmp_path) -> None:
    pytest.importorskip("mcap")
    from perception.camera import open_camera
    from perception.camera.mcap_io import record
    from robot.sim.body import BodyConfig
    from robot.sim.camera import SimCamera
    from robot.sim.rig import RigConfig
    from robot.sim.scene import SceneSpec
    from robot.sim.world import SimWorld

    path = tmp_path / "gyro.mcap"
    world = SimWorld(SceneSpec(), RigConfig(width=32, height=20), robot=BodyConfig(), rng=2)
    world.body.command(0.0, 0.5)
    kept = []

    class Keep(SimCamera):
        def _read_internal(self, timeout):
            f = super()._read_internal(timeout)
            kept.append(f.gyro.copy())
            return f

    with Keep(world, fps=10.0, advance=True) as cam:
        assert record(cam, path, frames=3) == 3
    with open_camera(f"replay://{path}") as rep:
        assert rep.camera_info.extra["gyro_up"] == [0.0, 0.0, 1.0]
        got = [rep.read(timeout=5).gyro for _ in range(3)]
    assert all(np.array_equal(a, b) for a, b in zip(kept, got, strict=True))
    assert got[2][:, 3].mean() > 0.3          # the turn is in it
