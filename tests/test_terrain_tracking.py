"""Ground-line tracking through pitch and roll changes: the temporal prior (the previous
frame's ground line and lateral slope) must follow a real change of the camera's pose over the
ground, not hold on to the old line. Ray-cast sequences (exact, fast) and a PyBullet sequence
of the wheeled robot driving over a ridge at an angle (rendered ground truth)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception import disparity as fmt
from perception.calibration import StereoCalibration
from perception.terrain import DEFAULT_SPEC, TerrainAnalyzer
from perception.tools.scenes import Box, Scene, render_scene

CALIB = StereoCalibration(f=440.0, cx=320.0, cy=199.0, baseline=0.075, width=640, height=400)
HEIGHT = 0.40
BOX = (Box((-0.3, 0.2), (2.0, 2.4), 0.4),)


def _run(seq, track=True):
    an = TerrainAnalyzer(DEFAULT_SPEC, CALIB, track=track, roll=True)
    out = []
    for k, (pitch, roll) in enumerate(seq):
        sc = Scene(CALIB, HEIGHT, pitch, roll_deg=roll, boxes=BOX)
        r = render_scene(sc, texture_fraction=0.6, noise_px=0.25, outlier_fraction=0.01, rng=k)
        out.append((sc, r, an.analyze(r.disp)))
    return out


def test_ground_line_follows_pitch_and_roll_steps():
    # A robot's camera over bumps: pitch 12..21 degrees, roll -8..+9 degrees, in steps.
    seq = [(15, 0), (15, 0), (17, 3), (19, 6), (21, 9), (21, 9), (18, 6), (15, 3), (12, 0),
           (12, -4), (12, -8), (20, -8), (20, 0), (10, 0), (10, 0)]
    for sc, r, res in _run(seq):
        g = res.ground
        assert g, (sc.pitch_deg, sc.roll_deg, g.reason)
        s, c = sc.true_line  # the centre column's line
        v = np.arange(g.rows[0], g.rows[1] + 1)
        err = float(np.max(np.abs(g.disparity_at(v) - (s * v + c))))
        assert err <= 0.3, (sc.pitch_deg, sc.roll_deg, g.source, err)
        # The lateral slope the analyzer took out is the roll's: d(d)/du = B/h cos(p) sin(roll).
        want = CALIB.baseline / HEIGHT * math.cos(math.radians(sc.pitch_deg)) * math.sin(math.radians(sc.roll_deg))
        assert res.lateral_slope == pytest.approx(want, abs=0.003), (sc.pitch_deg, sc.roll_deg)
        # What matters downstream: the floor is not an obstacle, the box still is.
        assert res.obstacle[r.labels == 1].mean() <= 0.05, (sc.pitch_deg, sc.roll_deg)
        assert res.obstacle[r.labels == 2].mean() >= 0.8, (sc.pitch_deg, sc.roll_deg)


def test_a_sudden_pitch_change_is_followed_not_held():
    seq = [(15, 0)] * 3 + [(21, 0)] * 2 + [(11, 0)] * 2
    res = _run(seq)
    assert [x[2].ground.source for x in res[:3]] == ["hough", "tracked", "tracked"]
    for sc, _, r in res:
        s, c = sc.true_line
        v = np.arange(r.ground.rows[0], r.ground.rows[1] + 1)
        assert np.max(np.abs(r.ground.disparity_at(v) - (s * v + c))) <= 0.3, sc.pitch_deg
    # ... and the roll estimate is dropped with the line when the ground is lost.
    an = TerrainAnalyzer(DEFAULT_SPEC, CALIB, roll=True)
    an.analyze(render_scene(Scene(CALIB, HEIGHT, 15, roll_deg=8), texture_fraction=0.6, rng=1).disp)
    assert an._lateral != 0
    lost = an.analyze(np.full((400, 640), fmt.INVALID, np.int16))
    assert not lost.ground and lost.lateral_slope == 0.0 and an._lateral == 0.0


def test_rendered_ridge_crossing_keeps_the_near_ground_ground():
    """The wheeled body drives over a 15 degree ridge crossed 20 degrees off square: the camera
    pitches and rolls with the chassis. On the ground ahead in the bottom quarter of the image
    (about 0.6-1.2 m, the stop zone) the tracked analysis must not see obstacles."""
    from robot.sim.body import BodyConfig
    from robot.sim.rig import RigConfig
    from robot.sim.scene import HillSpec, SceneSpec
    from robot.sim.world import MASK_GROUND, SimWorld

    rig = RigConfig(width=320, height=200).with_(mount_x=0.2)
    h = math.tan(math.radians(15)) * 0.6 / math.exp(-0.5)
    scene = SceneSpec(setting="outdoor", ground="grass", fine_area=(-1, 6, -3, 3),
                      hills=(HillSpec(2.0, 0.0, h, 0.6, length=5.0, yaw=math.pi / 2 + 0.35),))
    rng = np.random.default_rng(0)
    an = TerrainAnalyzer(DEFAULT_SPEC, rig.calibration(), roll=True)
    false_share, pitch, roll = [], [], []
    with SimWorld(scene, rig, robot=BodyConfig(), rng=0) as w:
        for _ in range(34):
            w.step(0.2, 0.45, 0.0)
            r = w.render_stereo()
            rp = w.body.roll_pitch()
            roll.append(abs(math.degrees(rp[0])))
            pitch.append(abs(math.degrees(rp[1])))
            # Matcher-like input: 60 % of the pixels, 0.3 px noise.
            d = fmt.to_float(r.disparity) + rng.normal(0, 0.3, r.disparity.shape)
            d[rng.random(d.shape) > 0.6] = np.nan
            res = an.analyze(fmt.from_float(d, min_valid=0.0))
            near = (r.mask == MASK_GROUND) & (np.arange(200)[:, None] >= 150) & np.isfinite(d)
            false_share.append(float(res.obstacle[near].mean()) if res.ground else 1.0)
        assert w.safety.count("fall") == 0
    assert max(pitch) > 10 and max(roll) > 3  # the simulator really tipped the camera
    # Measured here: median 0.02, 90th percentile 0.34 (the prior before this tracker: 0.065 and
    # 0.50). What is left is the crest: one v-disparity line cannot hold the far side of a
    # ridge falling away from the plane the robot stands on (it is seen below that plane).
    assert np.percentile(false_share, 90) <= 0.4, np.round(false_share, 2)
    assert np.median(false_share) <= 0.05, np.round(false_share, 2)
