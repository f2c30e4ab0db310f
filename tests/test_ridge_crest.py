"""A terrain world's ridge crest driven at head-on, against the simulator's truth.

The terrain worlds' ridges (``HillSpec``: seed 23's is 0.21 m high, sigma 0.56 m, slopes up to
about 12 deg) are drivable ground, but the closed loops stall on them. In the replays of seeds
21-23 (``robot/tools/stop_causes.py``) most of the classifier's own stops had nothing within
1 m by the truth. Most came just after a turn, but stops make the detour's turns. So this test
drives one crest straight, with no turn: the wheeled robot crosses seed 23's ridge westwards
along y = -2.32 (the corridor of its closed loop's corner stop at 37-40 s) at 0.15 m/s. It uses
the closed loop's pipeline and memory, with the true poses as odometry. On every frame whose
corridor is clear within 1 m by the truth, the robot should go.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from robot.config import RobotConfig
from robot.mission import pattern_from_config
from robot.simulation import world_scene_for
from test_robot_terrain import _wheeled_robot_pipeline


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "the classifier (its missing-floor rule, and the SVM) stops 70 of the 107 frames, from "
    "x 1.14 to 0.06: about 0.8 m before the crest (x 0.3) to just past it. negative_m reads "
    "0.49 m, the blind zone's edge, throughout. Past it the ridge's ground falls away below "
    "the climbing robot's plane, and one frame cannot tell that from a drop under the blind "
    "zone. The floor-seen go allows a 6 cm fall through the blind zone (a go or two where the "
    "fall starts; 0.15 m gives two more). Its record ends at the crest: the ground beyond was "
    "never in view as floor. Driving the corner on a 0.6 m arc stops too, on 52 of 62 frames"))
def test_driving_head_on_over_seed_23s_ridge_crest_goes_wherever_the_corridor_is_clear():
    from perception.camera import Frame
    from robot.sim.body import Pose2D
    from robot.sim.world import SimWorld

    scene = world_scene_for("terrain", 23, pattern_from_config(RobotConfig(spacing=1.2, legs=4)))
    body, rig, pipe = _wheeled_robot_pipeline()
    clear, stops = 0, []
    with SimWorld(replace(scene, obstacles=()), rig, robot=body, rng=23,
                  start=Pose2D(1.6, -2.32, math.pi)) as w:
        w.step(0.3, 0.0, 0.0)
        for i in range(107):                       # 1.6 m at 0.15 m/s, over the crest
            r = w.render_stereo()
            out = pipe.process(Frame(r.left, r.right, i, 0.1 * i, 0.1 * i), fuse=False)
            p = w.pose()
            pipe.remember(out, (p.x, p.y, p.yaw), 0.1 * i)
            hit = w.corridor(0.5, pose=p)
            if hit.distance is None or not hit.distance < 1.0:
                clear += 1
                if not out.traversable:
                    stops.append((round(p.x, 2), out.why_not))
            w.step(0.1, 0.15, 0.0)
        assert w.safety.count("fall") == 0
        assert w.pose().x < 0.1                    # it crossed the crest (driven regardless)
    assert clear >= 100, clear                     # nothing on this line by the truth
    assert not stops, (f"{len(stops)} of {clear} clear frames stopped: from x {stops[0][0]} "
                       f"({stops[0][1]}) to x {stops[-1][0]}")
