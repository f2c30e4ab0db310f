"""Where the hazard memory lays a rim, against the simulator's truth.

The wheeled robot drives straight at a negative obstacle's near edge (the scene's own
rectangle) with the closed loop's pipeline, remembering each frame on its true pose: the claim
is about where perception and the memory place missing ground, not about odometry. On every
frame that remembers cells, their near side in the corridor lies between the true rim and
``N = cell_m + VetoParams.negative_margin_m`` (8 cm) short of it: the memory's grid rounds a
cell holding missing ground out to its whole cell (up to 5 cm, the safe way), and the live veto
may measure the edge up to its own margin early (1.3-1.6 cm measured here: its drop-edge band
reaches a few rows below the edge). No cell's centre lies farther than ``N - cell_m / 2`` outside
the rectangle. Laid from the centres of the pipeline's own 5 cm bins (two roundings
stacked), the cells reached 10 cm short of seed 22's drop on every frame from 0.62 m here (the
seed-22 case fails so; seed 23's drop did on its first frame when met from 1.5 m out).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot.config import RobotConfig
from robot.mission import pattern_from_config
from robot.simulation import world_scene_for

from test_robot_terrain import _wheeled_robot_pipeline


def _outside(h, x, y):
    """Distance (m) of points outside rectangle ``h`` (0 inside)."""
    dx = np.maximum(np.maximum(h.x0 - x, x - h.x1), 0.0)
    dy = np.maximum(np.maximum(h.y0 - y, y - h.y1), 0.0)
    return np.hypot(dx, dy)


def _rim(h, x, y, c, s):
    """Forward distance (m, 1 mm steps) from ``(x, y)`` along ``(c, s)`` into rectangle ``h``."""
    d = np.arange(0.0, 3.0, 0.001)
    px, py = x + d * c, y + d * s
    inside = (px > h.x0) & (px < h.x1) & (py > h.y0) & (py < h.y1)
    return float(d[np.argmax(inside)]) if inside.any() else math.inf


def _drive_and_remember(world, seed, pick, heading, at):
    """``(rim, near side, worst cell centre outside)`` per frame with remembered cells, the
    robot driven at 0.3 m/s from its camera's point 1.0 m short of the rim to 0.45 m."""
    from dataclasses import replace

    from perception.camera import Frame
    from robot.sim.body import Pose2D
    from robot.sim.world import SimWorld

    scene = world_scene_for(world, seed, pattern_from_config(RobotConfig(spacing=1.2, legs=4)))
    h = pick(scene)
    body, rig, pipe = _wheeled_robot_pipeline()
    mp = pipe.memory.params
    a, hw = mp.camera_ahead_m, mp.corridor_half_width_m
    seen = []
    with SimWorld(replace(scene, obstacles=()), rig, robot=body, rng=seed,
                  start=Pose2D(*at(h, 1.0 + a), heading)) as w:
        w.step(0.3, 0.0, 0.0)
        for i in range(40):
            r = w.render_stereo()
            out = pipe.process(Frame(r.left, r.right, i, 0.1 * i, 0.1 * i), fuse=False)
            p = w.pose()
            pipe.remember(out, (p.x, p.y, p.yaw), 0.1 * i)
            c, s = math.cos(p.yaw), math.sin(p.yaw)
            cx, cy = p.x + a * c, p.y + a * s
            rim = min(_rim(h, cx + lat * s, cy - lat * c, c, s)
                      for lat in np.linspace(-hw, hw, 11))
            keys, xy, _ = pipe.memory._arrays()
            if keys:
                fwd = (xy[:, 0] - cx) * c + (xy[:, 1] - cy) * s
                lat = (xy[:, 0] - cx) * s - (xy[:, 1] - cy) * c
                corridor = np.abs(lat) <= hw
                near = float(fwd[corridor].min() - mp.cell_m / 2) if corridor.any() else math.inf
                seen.append((round(rim, 3), round(near, 3),
                             round(float(_outside(h, xy[:, 0], xy[:, 1]).max()), 3)))
            if rim < 0.45:
                break
            w.step(0.1, 0.3, 0.0)
        assert w.safety.count("fall") == 0
    return seen


def _drop(scene):
    return next(h for h in scene.holes if h.kind == "drop")


def _hole(scene):
    return next(h for h in scene.holes if h.kind == "hole")


def _first_step(scene):
    return min(scene.holes, key=lambda h: h.x0)


@pytest.mark.slow
@pytest.mark.parametrize("world, seed, pick, heading, at", [
    # seed 23's drop met along leg 3 (heading -x at y = -1.2), on the ridge, climbing 8-10 deg
    ("terrain", 23, _drop, math.pi, lambda h, d: (h.x1 + d, -1.2)),
    # seed 23's hole met along leg 4 (heading +y at x = -1.2)
    ("terrain", 23, _hole, math.pi / 2, lambda h, d: (-1.2, h.y0 - d)),
    # seed 22's drop met along leg 4, climbing 11 deg (10 cm short before the points were laid;
    # on the sprung casters 10 cm again, from the live veto: known, see the xfail)
    pytest.param("terrain", 22, _drop, math.pi / 2, lambda h, d: (-1.2, h.y0 - d),
                 marks=pytest.mark.xfail(strict=True, reason=(
                     "on the sprung casters (robot/sim/body.py) the live veto measures this "
                     "rim 4-8 cm early from 0.67 m to the stop distance (2.4-4.1 cm on the "
                     "stiff casters), past negative_margin_m's 3 cm, so the cells lie 10 cm "
                     "short; cause not found (the body's pitch on the 11 deg climb?)"))),
    # the stairs' first step down, flat
    ("stairs", 5, _first_step, 0.0, lambda h, d: (h.x0 - d, 0.0)),
], ids=["seed23-drop", "seed23-hole", "seed22-drop", "stairs-step"])
def test_the_remembered_near_side_lies_within_a_cell_and_the_vetos_margin_of_the_true_rim(
        world, seed, pick, heading, at):
    from robot.hazard_memory import MemoryParams
    from robot.pipeline import VetoParams

    n = MemoryParams().cell_m + VetoParams().negative_margin_m
    seen = _drive_and_remember(world, seed, pick, heading, at)
    assert len(seen) >= 5, seen                                    # remembered from ~0.65 m on
    assert all(0.0 <= rim - near <= n for rim, near, _ in seen), (n, seen)
    assert all(out <= n - MemoryParams().cell_m / 2 for _, _, out in seen), (n, seen)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "from the ridge's flank the frames facing north-west see the crest beside the rim as "
    "missing ground (here a cell 24 cm north of the rim from heading 2.86 on; in seed 23's "
    "closed loop one frame's 67 points 14-19 cm outside it, its veto on them alone): "
    "measured against the robot's plane, which extended up the flank lies above the crest: "
    "the laid cells' pixels see ground 7-15 cm below it (median per cell), or pass over the "
    "crest to the field beyond. Laid only where the per-sector local fit "
    "(robot/sector_ground.py) "
    "also calls the pixel missing, the worst cell was 14.1 cm out; with that fit also taking "
    "up ground past a gap at a drivable slope, 9.1 cm on 5 frames (scratch probes, not built). "
    "Those cells widen the loop's lane (logged 0.97 m off the leg; 0.86 m with both changes), "
    "though its box in leg 4's hole's lane came after a later classifier stop on the crest"))
def test_turning_in_place_beside_seed_23s_drop_on_the_ridge_lays_no_cell_beyond_the_rim():
    """Seed 23's closed loop, 50.9-53.5 s: stopped before the drop on leg 3 (true pose (0.69,
    -1.20)), it turned in place to face the leg's way (west) and back to north-west. Here the
    same turn on the true pose: every remembered cell's centre must lie within the rim's
    bound (``N - cell_m / 2``, as above) of the drop; missing ground elsewhere is the crest."""
    from dataclasses import replace

    from perception.camera import Frame
    from robot.hazard_memory import MemoryParams
    from robot.pipeline import VetoParams
    from robot.sim.body import Pose2D
    from robot.sim.world import SimWorld

    scene = world_scene_for("terrain", 23, pattern_from_config(RobotConfig(spacing=1.2, legs=4)))
    h = _drop(scene)
    n = MemoryParams().cell_m + VetoParams().negative_margin_m
    body, rig, pipe = _wheeled_robot_pipeline()
    worst = []
    with SimWorld(replace(scene, obstacles=()), rig, robot=body, rng=23,
                  start=Pose2D(0.69, -1.20, 2.45)) as w:
        w.step(0.3, 0.0, 0.0)
        for i, rate in enumerate([0.6] * 11 + [-0.6] * 11):   # 2.45 -> ~3.1 -> ~2.45 rad
            r = w.render_stereo()
            out = pipe.process(Frame(r.left, r.right, i, 0.1 * i, 0.1 * i), fuse=False)
            p = w.pose()
            pipe.remember(out, (p.x, p.y, p.yaw), 0.1 * i)
            keys, xy, _ = pipe.memory._arrays()
            if keys:
                o = _outside(h, xy[:, 0], xy[:, 1])
                k = int(np.argmax(o))
                cell = tuple(round(float(v), 3) for v in xy[k])
                worst.append((round(p.yaw, 2), round(float(o[k]), 3), cell))
            w.step(0.1, 0.0, rate)
        assert w.safety.count("fall") == 0
    assert worst, "the drop beside the stop was never remembered"
    bound = n - MemoryParams().cell_m / 2
    beyond = [f for f in worst if f[1] > bound]   # (heading, m outside, that cell)
    assert not beyond, (f"{len(beyond)} of {len(worst)} frames hold a cell more than {bound} m "
                        f"outside the rim: first at heading {beyond[0][0]} ({beyond[0][1]} m, the "
                        f"cell at {beyond[0][2]}), at most {max(f[1] for f in beyond)} m")
