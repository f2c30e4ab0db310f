"""Real KITTI road frames (tests/data/kitti, CC BY-NC-SA 3.0): the ground line that
``stereotrav analyze`` finds must be that of a camera 1.65 m above the road."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from perception.calibration_io import load_calibration

KITTI = Path(__file__).parent / "data" / "kitti"
KITTI_CAMERA_HEIGHT_M = 1.65  # KITTI's published mounting height of the stereo rig


def _analyze_json(capsys, *argv: str) -> dict:
    from perception.tools.analyze import register

    parser = argparse.ArgumentParser(prog="stereotrav")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["analyze", *argv, "--json"])
    assert args.func(args) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("calib", ["raw_calib_cam_to_cam.txt", "raw_calib_odometry_style.txt"])
def test_analyze_kitti_ground_line_is_a_camera_1_65_m_high(capsys, calib) -> None:
    cal_path = KITTI / calib
    report = _analyze_json(capsys, str(KITTI / "raw_0060_left.png"), str(KITTI / "raw_0060_right.png"),
                           "--calib", str(cal_path), "--disparity-range", "128")
    cal = load_calibration(cal_path, image_size=(1242, 375))
    g = report["ground"]
    assert g["found"], g
    # flat road: d(v) = B / h * (v - v_horizon), so the slope is baseline / height
    expected = cal.baseline / KITTI_CAMERA_HEIGHT_M
    assert abs(g["slope"] - expected) <= 0.15 * expected, (g["slope"], expected)
    assert abs(g["horizon_row"] - cal.cy) <= 40, (g["horizon_row"], cal.cy)
    assert abs(g["camera_height_m"] - KITTI_CAMERA_HEIGHT_M) <= 0.15 * KITTI_CAMERA_HEIGHT_M


def test_analyze_writes_the_confidence_image_beside_the_disparity(tmp_path, capsys) -> None:
    import cv2
    import numpy as np

    left = cv2.imread(str(KITTI / "k15_000000_crop_left.png"), 0)
    right = cv2.imread(str(KITTI / "k15_000000_crop_right.png"), 0)
    cv2.imwrite(str(tmp_path / "k_left.png"), left)
    cv2.imwrite(str(tmp_path / "k_right.png"), right)
    report = _analyze_json(capsys, str(tmp_path / "k_left.png"), str(tmp_path / "k_right.png"),
                           "-o", str(tmp_path / "out"))
    conf = cv2.imread(str(tmp_path / "out" / "k_confidence.png"), cv2.IMREAD_UNCHANGED)
    disp = cv2.imread(str(tmp_path / "out" / "k_disparity.png"), cv2.IMREAD_UNCHANGED)
    assert conf is not None and conf.dtype == np.uint8 and conf.shape == left.shape
    assert disp is not None and disp.shape[:2] == left.shape
    assert report["image_size"] == [left.shape[1], left.shape[0]]
    assert np.unique(conf).size > 10  # a ratio, not a mask


def _crop(i: str):
    import cv2
    import numpy as np

    left = cv2.imread(str(KITTI / f"k15_{i}_crop_left.png"), 0)
    right = cv2.imread(str(KITTI / f"k15_{i}_crop_right.png"), 0)
    png = cv2.imread(str(KITTI / f"k15_{i}_crop_disp.png"), cv2.IMREAD_UNCHANGED)
    gt = png.astype(np.float32) / 256
    gt[png == 0] = np.nan
    return left, right, gt


@pytest.mark.parametrize("frame", ["000000", "000001"])
def test_scanline_preset_fills_the_real_road_where_the_paper_matcher_does_not(frame) -> None:
    from perception.tools.bench_stereo import accuracy
    from perception.stereo import StereoMatcher, StereoParams, preset

    left, right, gt = _crop(frame)
    paper = accuracy(StereoMatcher(StereoParams(disparity_range=96)).match(left, right), gt)
    scan = accuracy(StereoMatcher(preset("scanline", disparity_range=96)).match(left, right), gt)
    assert scan["coverage"] >= 0.70 and scan["coverage"] >= 1.8 * paper["coverage"], (scan, paper)
    assert scan["bad2"] <= min(paper["bad2"], 0.07), (scan, paper)


def test_scanline_preset_on_middlebury_is_no_worse_than_sgbm(motorcycle) -> None:
    from perception.baselines import match_opencv
    from perception.tools.bench_stereo import accuracy
    from perception.stereo import StereoMatcher, preset

    left, right, gt = motorcycle
    scan = accuracy(StereoMatcher(preset("scanline", disparity_range=64)).match(left, right), gt)
    sgbm = accuracy(match_opencv(left, right, "sgbm", 64), gt)
    assert scan["bad2"] <= sgbm["bad2"] and scan["coverage"] >= 0.85, (scan, sgbm)


@pytest.mark.slow
def test_bench_stereo_accuracy_reads_real_frames_with_ground_truth(capsys) -> None:
    from perception.tools.bench_stereo import bench_stereo, find_gt_frames

    assert len(find_gt_frames(KITTI)) == 2
    assert bench_stereo(["--no-speed", "--accuracy", "--real-dev", str(KITTI),
                         "--kitti-disparities", "96"]) == 0
    out = capsys.readouterr().out
    assert "Middlebury scanline" in out and "KITTI scanline: coverage" in out
    assert "2 real KITTI frames" in out
