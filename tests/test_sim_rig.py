"""Stereo rig ground truth: geometry of the calibration, SGBM against GT disparity, mask classes."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from perception import disparity as fmt
from perception.baselines import match_opencv
from robot.sim.errors import SceneError, WorldClosedError
from robot.sim.rig import RigConfig
from robot.sim.scene import HoleSpec, Lighting, ObstacleSpec, SceneSpec
from robot.sim.world import MASK_GROUND, MASK_NEGATIVE, MASK_NONE, MASK_OBSTACLE, SimWorld

FLAT = SceneSpec(setting="outdoor", ground="gravel", lighting=Lighting(shadow=False))


def test_oakd_like_default_rig():
    rig = RigConfig()
    cal = rig.calibration()
    assert (cal.width, cal.height) == (640, 400)
    assert cal.f == pytest.approx(440.4, abs=0.5)  # 72 deg HFOV, like the OAK-D at 400P
    assert cal.baseline == 0.075
    # Ground comes into view about half a metre ahead.
    assert 0.4 < rig.nearest_ground_m() < 0.55


def test_depth_of_flat_ground_matches_calibration_geometry():
    """Depth per row agrees with the pinhole model of the reported calibration (cy, f, pitch)."""
    rig = RigConfig(width=160, height=100)
    with SimWorld(FLAT, rig) as w:
        r = w.render_stereo()
    cal = r.calibration
    rows = np.arange(rig.height)
    a = np.arctan((rows - cal.cy) / cal.f)
    pitch = math.radians(rig.pitch_deg)
    with np.errstate(invalid="ignore", divide="ignore"):
        z_model = rig.mount_height / np.sin(pitch + a) * np.cos(a)
    col = r.depth[:, int(cal.cx)]
    sel = (r.mask[:, int(cal.cx)] == MASK_GROUND) & (z_model > 0) & (z_model < 20)
    assert sel.sum() > 50
    rel = np.abs(col[sel] - z_model[sel]) / z_model[sel]
    assert np.max(rel) < 2e-3
    # A principal point half a pixel off would already show as a 0.3 % error near the bottom.
    a_off = np.arctan((rows - (cal.cy + 0.5)) / cal.f)
    z_off = rig.mount_height / np.sin(pitch + a_off) * np.cos(a_off)
    assert np.median(np.abs(col[sel] - z_off[sel]) / z_off[sel]) > np.median(rel) * 5


@pytest.mark.parametrize("ground", ["gravel", "grass"])
def test_sgbm_agrees_with_ground_truth_on_textured_ground(ground):
    """OpenCV SGBM on a rendered pair: within 1 px of GT on >= 95 % of textured ground pixels
    it matched (measured 98-99 %), and it matches most of them."""
    scene = SceneSpec(setting="outdoor", ground=ground, terrain="rough", roughness=0.02,
                      lighting=Lighting(shadow=False), bumps=3)
    rig = RigConfig(noise_sigma=1.0, gain_right=1.03)
    with SimWorld(scene, rig, rng=5) as w:
        r = w.render_stereo()
    d = fmt.to_float(match_opencv(r.left, r.right, "sgbm", 96))
    gt = fmt.to_float(r.disparity)
    g = r.left.astype(np.float32)
    m = cv2.blur(g, (5, 5))
    sd = np.sqrt(np.maximum(cv2.blur(g * g, (5, 5)) - m * m, 0))
    textured = (r.mask == MASK_GROUND) & np.isfinite(gt) & (sd > 3)
    textured[:, :96] = False  # SGBM cannot match where the right view has no partner
    matched = textured & np.isfinite(d)
    assert textured.sum() > 100_000
    assert matched.sum() / textured.sum() > 0.85
    within = np.abs(d - gt)[matched] <= 1.0
    assert within.mean() > 0.95, f"only {within.mean():.3f} within 1 px"


def test_gt_disparity_shifts_left_view_onto_right():
    """Warping the right image by the GT disparity reproduces the left image (x_r = x_l - d)."""
    rig = RigConfig(width=320, height=200)
    with SimWorld(FLAT, rig) as w:
        r = w.render_stereo()
    gt = fmt.to_float(r.disparity)
    ys, xs = np.mgrid[0:rig.height, 0:rig.width].astype(np.float32)
    warped = cv2.remap(r.right, xs - np.nan_to_num(gt, nan=0.0), ys, cv2.INTER_LINEAR)
    sel = (r.mask == MASK_GROUND) & (xs - np.nan_to_num(gt) > 2)
    err_gt = np.abs(warped.astype(int) - r.left.astype(int))[sel].mean()
    shifted = cv2.remap(r.right, xs - np.nan_to_num(gt, nan=0.0) + 1.0, ys, cv2.INTER_LINEAR)
    err_off = np.abs(shifted.astype(int) - r.left.astype(int))[sel].mean()
    assert err_gt < 0.6 * err_off


def test_mask_classes_box_hole_and_sky():
    scene = SceneSpec(
        setting="outdoor", ground="grass",
        obstacles=(ObstacleSpec("box", 1.2, 0.3, 0.0, (0.3, 0.3, 0.3)),),
        holes=(HoleSpec(0.8, 1.6, -0.8, -0.1, 0.4),),
    )
    rig = RigConfig(width=320, height=200)
    with SimWorld(scene, rig) as w:
        r = w.render_stereo()
    counts = np.bincount(r.mask.ravel(), minlength=4)
    assert counts[MASK_OBSTACLE] > 500 and counts[MASK_NEGATIVE] > 300
    assert counts[MASK_GROUND] > counts[MASK_OBSTACLE]
    assert np.all(r.mask[0] == MASK_NONE)  # sky at the top, no disparity there
    assert np.all(r.disparity[0] == fmt.INVALID)
    # The box stands at +y (left of the robot): left half of the image.
    ob = np.argwhere(r.mask == MASK_OBSTACLE)
    assert ob[:, 1].mean() < rig.width / 2
    neg = np.argwhere(r.mask == MASK_NEGATIVE)
    assert neg[:, 1].mean() > rig.width / 2  # hole at -y: right half
    # Obstacle depth: the box's front face is 1.05 m ahead (seen along the tilted axis).
    z = r.depth[r.mask == MASK_OBSTACLE]
    assert 0.95 < np.nanmin(z) < 1.3


def test_bad_rig_and_closed_world_raise_typed_errors():
    with pytest.raises(SceneError):
        RigConfig(width=4)
    with pytest.raises(SceneError):
        RigConfig(near=2.0, far=1.0)
    w = SimWorld(FLAT, RigConfig(width=64, height=40))
    w.close()
    w.close()
    with pytest.raises(WorldClosedError):
        w.render_stereo()
