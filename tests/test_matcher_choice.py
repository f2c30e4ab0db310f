"""The robot's ``matcher`` key: every choice gives the fixed-point disparity, the default is the
matcher the shipped classifier was trained on, and bad values are named."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from perception.stereo import StereoMatcher, StereoParams
from perception.terrain import DEFAULT_SPEC
from robot.config import MATCHERS, ConfigError, load_config
from robot.pipeline import make_host_matcher

KITTI = Path(__file__).parent / "data" / "kitti"


def test_default_matcher_is_the_one_the_classifier_was_trained_on():
    cfg = load_config({}, {}, None)
    assert cfg.matcher == "kostavelis"
    assert cfg.to_dict()["matcher"] == "kostavelis"  # the run report records the config
    left = cv2.imread(str(KITTI / "k15_000000_crop_left.png"), 0)
    right = cv2.imread(str(KITTI / "k15_000000_crop_right.png"), 0)
    host = make_host_matcher(cfg.matcher, DEFAULT_SPEC)
    want = StereoMatcher(StereoParams(min_disparity=DEFAULT_SPEC.min_disparity,
                                      disparity_range=DEFAULT_SPEC.disparity_range)).match(left, right)
    np.testing.assert_array_equal(host(left, right), want)


@pytest.mark.parametrize("name", [m for m in MATCHERS if m != "device"])
def test_every_host_matcher_gives_fixed_point_disparity(name):
    left = cv2.imread(str(KITTI / "k15_000001_crop_left.png"), 0)
    right = cv2.imread(str(KITTI / "k15_000001_crop_right.png"), 0)
    disp = make_host_matcher(name, DEFAULT_SPEC)(left, right)
    assert disp.dtype == np.int16 and disp.shape == left.shape
    assert (disp != -32768).mean() > 0.1


def test_device_means_no_host_matcher_and_choice_comes_from_args_and_env():
    assert make_host_matcher("device", DEFAULT_SPEC) is None
    assert load_config({"matcher": "scanline"}, {}, None).matcher == "scanline"
    assert load_config({}, {"STEREOTRAV_MATCHER": "sgbm"}, None).matcher == "sgbm"
    with pytest.raises(ConfigError, match="matcher"):
        load_config({"matcher": "census"}, {}, None)
