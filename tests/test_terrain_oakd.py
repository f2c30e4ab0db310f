"""Terrain analysis on real OAK-D pairs: the floor is ground, furniture and hands are obstacles.

The pairs have no ground truth; ``tests/data/oakd-indoor/regions.json`` holds hand-drawn boxes
on the floor and on obstacles, and the checks are loose enough to survive matcher tuning but
fail when the ground line misses the floor (then the floor box turns red).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception.calibration import StereoCalibration
from perception.stereo import StereoMatcher, StereoParams
from perception.terrain import (
    LABEL_GROUND,
    LABEL_OBSTACLE,
    FeatureSpec,
    TerrainAnalyzer,
    label_pixels,
)

DATA = Path(__file__).parent / "data" / "oakd-indoor"
REGIONS = {k: v for k, v in json.loads((DATA / "regions.json").read_text()).items() if not k.startswith("_")}
SPEC = FeatureSpec(disparity_range=96, tolerance_px=2.0)


@pytest.fixture(scope="module")
def calib() -> StereoCalibration:
    return StereoCalibration.load_json(DATA / "calibration.json")


@pytest.fixture(scope="module")
def matcher() -> StereoMatcher:
    return StereoMatcher(StereoParams(disparity_range=96))


@pytest.mark.parametrize("scene", sorted(REGIONS))
def test_floor_is_ground_and_obstacles_are_red(scene, calib, matcher):
    left = cv2.imread(str(DATA / f"{scene}_left.png"), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(DATA / f"{scene}_right.png"), cv2.IMREAD_GRAYSCALE)
    disp = matcher.match(left, right)
    res = TerrainAnalyzer(SPEC, calib, track=False).analyze(disp)
    assert res.ground, res.ground.reason
    height, pitch = res.ground.camera_pose(calib)
    # Hand-held indoor shots, looking down. Loose: where the floor shows only in the bottom
    # rows, slope and horizon trade off against each other along the visible part.
    assert 0.3 <= height <= 2.5 and 0 <= math.degrees(pitch) <= 45, (height, math.degrees(pitch))
    labels = label_pixels(disp, res.ground, SPEC.tolerance_px)
    for x0, y0, x1, y1 in REGIONS[scene]["floor"]:
        lab = labels[y0:y1, x0:x1]
        lab = lab[lab > 0]
        ground, obstacle = np.mean(lab == LABEL_GROUND), np.mean(lab == LABEL_OBSTACLE)
        assert ground >= 0.8 and ground >= 5 * obstacle, (scene, "floor", ground, obstacle)
    for x0, y0, x1, y1 in REGIONS[scene]["obstacle"]:
        lab = labels[y0:y1, x0:x1]
        lab = lab[lab > 0]
        assert np.mean(lab == LABEL_OBSTACLE) >= 0.6, (scene, "obstacle", np.mean(lab == LABEL_OBSTACLE))
