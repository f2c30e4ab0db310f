"""The drivable robot in the simulated world, and the ``sim://`` camera backend."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import pytest

from perception.camera import open_camera, register_backend
from perception.camera.base import StereoSource
from perception.errors import CameraDisconnected, CameraError
from robot.sim.body import BodyConfig
from robot.sim.camera import open_sim_camera
from robot.sim.errors import SceneError
from robot.sim.rig import RigConfig
from robot.sim.scene import ObstacleSpec, SceneSpec
from robot.sim.world import SimWorld
from robot.sim.worlds import build_world

TINY = RigConfig(width=96, height=60)


@pytest.mark.parametrize("model", ["wheeled", "box"])
def test_driven_straight_at_a_wall_reports_a_collision(model):
    wall = ObstacleSpec("wall", 1.05, 0.0, 0.0, (0.1, 2.0, 0.8))  # near face at x = 1.0
    with SimWorld(SceneSpec(obstacles=(wall,)), TINY, robot=BodyConfig(model=model)) as w:
        assert w.contacts() == []
        hit_at = None
        for k in range(80):
            w.step(0.05, 0.5, 0.0)
            if hit_at is None and w.contacts():
                hit_at = k
        assert hit_at is not None, "no contact while driving into the wall"
        contacts = w.contacts()
        assert contacts and contacts[0].kind == "wall" and contacts[0].normal_force > 0
        pose, odom = w.pose(), w.odometry()
        # The per-physics-step record saw it too: one long push is one collision event.
        assert w.safety.count("collision") == 1 and w.safety.count("fall") == 0
    half = BodyConfig().length / 2
    assert pose.x == pytest.approx(1.0 - half, abs=0.02)  # stopped at the wall
    if model == "box":
        assert odom.x > pose.x + 0.5  # commanded wheel speeds kept integrating: overshoot
    else:
        # The motors stall against the wall (torque below the tyres' grip): the encoders stop.
        assert odom.x == pytest.approx(pose.x, abs=0.05)


def test_driven_in_a_circle_returns_near_start_by_odometry():
    v, wz = 0.3, 0.6
    period = 2 * math.pi / wz
    with SimWorld(SceneSpec(), TINY, robot=True) as w:
        dt = 0.05
        for _ in range(int(round(period / dt))):
            w.step(dt, v, wz)
        odom, pose = w.odometry(), w.pose()
        radius = v / wz
    # The acceleration ramp makes the circle lag a little; far less than its 1 m diameter.
    assert math.hypot(odom.x, odom.y) < 0.1 * 2 * radius
    assert math.hypot(pose.x - odom.x, pose.y - odom.y) < 0.02  # nothing blocked it


def test_acceleration_limits_and_command_validation():
    cfg = BodyConfig(max_accel=0.5, max_v=0.8)
    with SimWorld(SceneSpec(), TINY, robot=cfg) as w:
        w.step(0.2, 5.0, 0.0)
        v, _ = w.velocity()
        assert v == pytest.approx(0.5 * 0.2, abs=0.01)
        for _ in range(20):
            w.step(0.2, 5.0, 0.0)
        assert w.velocity()[0] == pytest.approx(0.8)  # clipped to max_v
        with pytest.raises(SceneError):
            w.step(0.1, float("nan"), 0.0)
        with pytest.raises(SceneError):
            w.step(-1.0, 0.1, 0.0)
    with SimWorld(SceneSpec(), TINY) as w, pytest.raises(SceneError):
        w.step(0.1, 0.1, 0.0)  # no robot in this world


def test_worlds_have_private_clients_and_coexist():
    a = build_world(1, "arena", rig=TINY)
    b = build_world(2, "outdoor", rig=TINY)
    try:
        assert a.client != b.client
        a.step(0.5, 0.4, 0.0)
        assert a.pose().x > 0.05 and b.pose().x == pytest.approx(0.0, abs=1e-3)
        ra = a.render_stereo()
        a.close()
        rb = b.render_stereo()  # still works after the other world is gone
        assert ra.left.shape == rb.left.shape == (60, 96)
        assert not np.array_equal(ra.color, rb.color)
    finally:
        a.close()
        b.close()


def test_robot_carries_the_rig():
    with build_world(3, "arena", rig=TINY) as w:
        before = w.camera_pose().position.copy()
        w.step(1.0, 0.5, 0.0)
        after = w.camera_pose().position
        moved = w.pose().x
    assert moved > 0.2
    assert after[0] - before[0] == pytest.approx(moved, abs=0.02)
    # The wheeled body stands on its wheels and casters: level within a few millimetres.
    assert after[2] == pytest.approx(TINY.mount_height, abs=0.005)


def test_sim_camera_backend_frames_and_errors():
    cam = open_sim_camera(urlsplit("sim://?seed=4&world=arena&width=96&height=60&advance=1"))
    assert isinstance(cam, StereoSource)
    info = cam.camera_info
    assert info.backend == "sim" and info.calibration.size == (96, 60) and info.has_color
    cam.world.body.command(0.5, 0.0)
    f1 = cam.read()
    f2 = cam.read()
    assert f1.left.shape == (60, 96) and f1.color.shape == (60, 96, 3)
    assert f2.seq == f1.seq + 1 and f2.device_time > f1.device_time
    assert f2.meta["pose"][0] > f1.meta["pose"][0]  # advance=1 drove the robot
    cam.close()
    cam.close()
    with pytest.raises(CameraDisconnected):
        cam.read()
    for bad in ("sim://?seed=x", "sim://?colour=1", "sim://?world=moon", "sim://host/path"):
        with pytest.raises(CameraError):
            open_sim_camera(urlsplit(bad))


def test_sim_scheme_through_open_camera_and_entry_point():
    data = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    ref = data["project"]["entry-points"]["stereotrav.cameras"]["sim"]
    assert ref == "robot.sim.camera:open_sim_camera"
    register_backend("sim", ref)  # what the installed entry point resolves to
    with open_camera("sim://?seed=1&world=indoor&width=96&height=60") as cam:
        frame = cam.read()
        assert frame is not None and frame.left.dtype == np.uint8


def test_pybullet_robot_is_a_firmware_link_drivetrain():
    from firmware_link.drivetrain import Drivetrain

    from robot.sim.drivetrain import SimDrivetrain

    with build_world(5, "arena", rig=TINY) as w:
        dt = SimDrivetrain(w)
        assert isinstance(dt, Drivetrain)
        dt.set_velocity(0.4, 0.0)
        for _ in range(10):
            dt.step(0.1)
        x, y, th = dt.pose()
        assert x > 0.2 and abs(y) < 0.01 and abs(th) < 0.01
        assert w.pose().x == pytest.approx(x, abs=0.02)
    from firmware_link.simbase import BaseCore

    with build_world(5, "arena", rig=TINY) as w:
        base = BaseCore(drivetrain=SimDrivetrain(w), boot_id=1)
        for k in range(1, 11):
            base.tick(0.05 * k)
        assert w.time == pytest.approx(0.5, abs=0.01)  # the base's clock drives the world
        assert w.pose().x == pytest.approx(0.0, abs=1e-3)  # booted in FAILSAFE: stands still
    with SimWorld(SceneSpec(), TINY) as w, pytest.raises(SceneError):
        SimDrivetrain(w)  # no robot in this world


def test_obstacle_course_puts_an_obstacle_ahead_and_is_the_robot_default():
    from robot.config import RobotConfig

    url = urlsplit(RobotConfig().camera)
    assert url.scheme == "sim"
    with build_world(1, "obstacle-course", rig=TINY) as w:
        hit = w.corridor(0.4)
        assert hit.kind == "box" and hit.distance == pytest.approx(1.6 - 0.2, abs=0.05)
        assert w.scene.room == (-8.0, 8.0, -8.0, 8.0)
    cam = open_sim_camera(url._replace(query=url.query + "&width=96&height=60"))
    try:
        assert cam.read().left.shape == (60, 96)
    finally:
        cam.close()


def _contact_loads(w) -> dict[int, float]:
    """Normal force (N) on each link of the robot from the ground, summed over contacts."""
    import pybullet as p

    loads: dict[int, float] = {}
    for c in p.getContactPoints(w.body.body, physicsClientId=w.client):
        loads[c[3]] = loads.get(c[3], 0.0) + c[9]
    return loads


def test_the_wheeled_robot_stands_on_its_wheels_and_a_caster_gives_only_past_its_preload():
    import pybullet as p

    from robot.sim.body import WheeledBody as B

    cfg = BodyConfig()
    with SimWorld(SceneSpec(), TINY, robot=cfg) as w:
        w.step(1.0, 0.0, 0.0)
        loads = _contact_loads(w)
        weight = cfg.mass * 9.81
        # level, nearly all the weight on the wheels (traction), the rear caster on its stop
        assert abs(math.degrees(w.body.roll_pitch()[1])) < 0.1
        assert loads.get(0, 0) + loads.get(1, 0) >= 0.9 * weight, loads
        assert loads.get(3, 0) < B.CASTER_PRELOAD_N
        # pressed down over the rear caster: it carries more than its preload and compresses
        # by the spring's rate, within its seal friction
        rear = w.body.CASTERS[1]
        for _ in range(240):
            at = p.getLinkState(w.body.body, rear, physicsClientId=w.client)[0]
            p.applyExternalForce(w.body.body, -1, [0, 0, -40.0], at, p.WORLD_FRAME,
                                 physicsClientId=w.client)
            w.step(1 / 240, 0.0, 0.0)
        f = _contact_loads(w)[rear]
        x = p.getJointState(w.body.body, rear, physicsClientId=w.client)[0]
        assert f > B.CASTER_PRELOAD_N + 10
        want = (f - B.CASTER_PRELOAD_N) / B.CASTER_RATE_N_PER_M
        slack = (B.CASTER_FRICTION_N + 1.0) / B.CASTER_RATE_N_PER_M
        assert want - slack <= x <= want + slack, (f, x, want)


def test_on_seed_22s_ridge_the_robot_turns_in_place_where_a_stiff_caster_held_it():
    # The spot where casters that pushed 30 N at any compression carried the robot and its
    # wheels spun (the body turned +0.02 rad of a commanded -1.44 here): now it turns with
    # its odometry.
    from robot.config import RobotConfig
    from robot.mission import pattern_from_config
    from robot.sim.body import Pose2D
    from robot.simulation import world_scene_for

    scene = world_scene_for("terrain", 22, pattern_from_config(
        RobotConfig(spacing=1.2, legs=4, speed=0.3)))
    with SimWorld(scene, TINY, robot=BodyConfig(), start=Pose2D(1.502, 0.248, -0.069)) as w:
        w.step(0.5, 0.0, 0.0)
        y0, o0 = w.pose().yaw, w.odometry().yaw
        w.step(2.4, 0.0, -0.6)
        w.step(0.5, 0.0, 0.0)
        turned = math.remainder(w.pose().yaw - y0, 2 * math.pi)
        odom = math.remainder(w.odometry().yaw - o0, 2 * math.pi)
        assert turned < -1.2 and abs(turned - odom) < 0.1, (turned, odom)
        assert w.safety.count("fall") == 0
