"""Colour + depth fusion on synthetic scenes whose truth is known by construction."""

from __future__ import annotations

import json

import numpy as np
import pytest

from perception import disparity as fmt
from perception.errors import InputError
from perception.fusion import (
    FusionParams, GroundColour, GroundColourTracker, Traversability, TraversabilityFuser, fuse,
    overlay,
)
from perception.segmentation import METHODS, segment

from fusion_scenes import Line, depth_obstacles, scene

RED_BOX = (40, 40, 200)   # BGR
BLUE_BOX = (180, 60, 60)


def _prf(pred: np.ndarray, gt: np.ndarray) -> tuple[float, float, float]:
    tp = float((pred & gt).sum())
    p = tp / max(float(pred.sum()), 1.0)
    r = tp / max(float(gt.sum()), 1.0)
    return p, r, 2 * p * r / max(p + r, 1e-9)


def test_obstacle_of_other_colour_is_red_and_ground_green():
    img, disp, line, gt, cal = scene(boxes=[(200, 300, 3.0, 0.25, RED_BOX)])
    obst = depth_obstacles(disp, line, 1.0)
    res = fuse(img, disp, line, obst, cal)
    cls = res.classes
    assert cls.shape == disp.shape and cls.dtype == np.uint8
    ground = (fmt.valid_mask(disp)) & ~gt
    # A margin around the box: the regions follow its edges only to within a pixel or two.
    inner = np.zeros_like(gt)
    rows, cols = np.nonzero(gt)
    inner[rows.min() + 2:rows.max() - 1, cols.min() + 2:cols.max() - 1] = True
    assert (cls[inner] == Traversability.OBSTACLE).mean() > 0.97
    assert (cls[ground] == Traversability.TRAVERSABLE).mean() > 0.97
    sky = ~fmt.valid_mask(disp)
    assert (cls[sky] == Traversability.UNKNOWN).mean() > 0.95
    assert res.ground_colour.source == "measured" and res.ground_colour.channels == "Lab"
    # And in the picture: red over the box, green over the ground.
    pic = overlay(img, cls).astype(int)
    box_px, ground_px = pic[inner].mean(axis=0), pic[ground].mean(axis=0)
    assert box_px[2] > box_px[1] + 60
    assert ground_px[1] > ground_px[2] + 40


def test_no_ground_gives_all_unknown_not_an_error():
    img, disp, _, _, cal = scene()
    res = fuse(img, disp, Line(False, reason="too few disparities"),
               np.zeros(disp.shape, bool), cal)
    assert (res.classes == Traversability.UNKNOWN).all()
    assert "no ground" in res.reason and "too few disparities" in res.reason
    assert res.steering is None
    json.dumps(res.to_dict())  # the summary is JSON-able in this case too


def test_no_disparity_at_all_gives_unknown():
    img, disp, line, _, cal = scene()
    empty = np.full(disp.shape, fmt.INVALID, fmt.DTYPE)
    res = fuse(img, empty, line, np.zeros(disp.shape, bool), cal)
    assert (res.classes == Traversability.UNKNOWN).all()
    assert res.steering is not None and max(res.steering.sector_free_m) == 0.0


def test_colour_removes_rough_ground_false_alarms_and_fills_missed_box_rows():
    img, disp, line, gt, cal = scene(boxes=[(200, 300, 3.0, 0.25, RED_BOX),
                                            (420, 470, 5.0, 0.3, BLUE_BOX)], rough_px=1.5)
    obst = depth_obstacles(disp, line, 1.0)
    considered = fmt.valid_mask(disp)
    p_depth, r_depth, f_depth = _prf(obst & considered, gt)
    assert p_depth < 0.2  # the bumps swamp the depth-only image
    # The paper's product: ground-coloured bumps vanish, the boxes' missed rows fill in.
    paper = FusionParams(colour_floor=0.0, cell_px=10)
    p_fused, r_fused, f_fused = _prf(fuse(img, disp, line, obst, cal, paper).obstacle
                                     & considered, gt)
    assert f_fused > f_depth + 0.5
    assert p_fused > 0.8 and r_fused > 0.9
    # The default keeps part of strong depth evidence (colour_floor): fewer false alarms
    # removed, but still far better than depth alone.
    p_def, r_def, f_def = _prf(fuse(img, disp, line, obst, cal).obstacle & considered, gt)
    assert f_def > f_depth + 0.2 and r_def > 0.9


def test_paper_product_misses_obstacle_painted_like_ground_and_floor_recovers_it():
    img, disp, line, gt, cal = scene(boxes=[(250, 350, 3.0, 0.3, (60, 110, 90))])
    obst = depth_obstacles(disp, line, 1.0)
    paper = fuse(img, disp, line, obst, cal, FusionParams(colour_floor=0.0, cell_px=10))
    assert (paper.classes[gt] == Traversability.OBSTACLE).mean() < 0.2
    floored = fuse(img, disp, line, obst, cal, FusionParams(colour_floor=0.5, cell_px=10))
    # Regions straddle the box where no colour edge marks it; most of what depth saw stays red.
    assert (floored.classes[gt & obst] == Traversability.OBSTACLE).mean() > 0.5


def test_threshold_grows_with_distance():
    # Same score everywhere; only the distance-dependent part of the threshold differs.
    img, disp, line, gt, cal = scene(boxes=[(100, 200, 1.5, 0.2, RED_BOX),
                                            (400, 500, 8.0, 0.8, RED_BOX)])
    obst = depth_obstacles(disp, line, 1.0)
    flat = fuse(img, disp, line, obst, cal, FusionParams(threshold=0.3, threshold_per_m=0.0))
    grow = fuse(img, disp, line, obst, cal,
                FusionParams(threshold=0.3, threshold_per_m=0.12, threshold_max=1.0))
    near = gt.copy()
    near[:, 300:] = False
    far = gt & ~near
    seen_far = far & flat.obstacle
    assert seen_far.sum() > 0.5 * far.sum()
    # tau <= 1 cannot exceed 0.3 + 0.12 * 8 m, so the far box is let through; the near one stays.
    assert (grow.classes[seen_far] == Traversability.OBSTACLE).mean() < 0.05
    seen_near = near & flat.obstacle
    assert seen_near.sum() > 0.5 * near.sum()
    assert (grow.classes[seen_near] == Traversability.OBSTACLE).mean() > 0.95


def test_steering_points_away_from_the_blocked_side():
    # A wide box on the right half, near: the best heading is to the left (positive).
    img, disp, line, _, cal = scene(boxes=[(330, 640, 2.0, 0.4, RED_BOX)])
    res = fuse(img, disp, line, depth_obstacles(disp, line, 1.0), cal)
    st = res.steering
    assert st is not None
    assert st.best_heading_rad > 0
    right = [f for h, f in zip(st.sector_headings_rad, st.sector_free_m) if h < -0.1]
    assert max(right) == pytest.approx(2.0, abs=0.3)
    assert st.best_free_m > 5.0
    assert list(st.sector_headings_rad) == sorted(st.sector_headings_rad, reverse=True)


def test_steering_free_distance_matches_box_depth_straight_ahead():
    img, disp, line, _, cal = scene(boxes=[(250, 390, 4.0, 0.3, RED_BOX)])
    res = fuse(img, disp, line, depth_obstacles(disp, line, 1.0), cal)
    assert res.steering.free_ahead_m == pytest.approx(4.0, rel=0.1)
    assert res.steering.best_heading_rad != 0.0


def test_ground_colour_is_tracked_while_ground_is_hidden_then_dropped():
    img, disp, line, _, cal = scene()
    obst = depth_obstacles(disp, line, 1.0)
    fuser = TraversabilityFuser(FusionParams(colour_max_age=2), cal)
    first = fuser.fuse(img, disp, line, obst)
    assert first.ground_colour.source == "measured"
    # Ground hidden: every pixel an obstacle, so no seeds; the colour is carried over.
    hidden = np.ones(disp.shape, bool)
    second = fuser.fuse(img, disp, line, hidden)
    assert second.ground_colour.source == "tracked"
    assert second.ground_colour.value == first.ground_colour.value
    assert fuser.fuse(img, disp, line, hidden).ground_colour.age == 2
    assert fuser.fuse(img, disp, line, hidden).ground_colour.source == "none"


def test_tracker_averages_measurements():
    tr = GroundColourTracker(alpha=0.5, max_age=3)
    tr.update(GroundColour((0.0, 0.0), "ab", 100, "measured"))
    out = tr.update(GroundColour((10.0, -4.0), "ab", 100, "measured"))
    assert out.value == (5.0, -2.0)


def test_ground_colour_robust_to_obstacle_pixels_near_line():
    # A low box within the ground tolerance gets into the seeds; the trimmed mean ignores it.
    img, disp, line, _, cal = scene(boxes=[(0, 640, 1.2, 0.02, RED_BOX)])
    clean = fuse(*scene()[:3], np.zeros(disp.shape, bool), cal).ground_colour
    res = fuse(img, disp, line, np.zeros(disp.shape, bool), cal)
    diff = np.linalg.norm(np.subtract(res.ground_colour.value, clean.value))
    assert diff < 3.0


def test_grey_input_uses_lightness():
    img, disp, line, gt, cal = scene(boxes=[(200, 300, 3.0, 0.25, (230, 230, 230))])
    grey = img.mean(axis=2).astype(np.uint8)
    res = fuse(grey, disp, line, depth_obstacles(disp, line, 1.0), cal)
    assert res.ground_colour.channels == "L"
    assert (res.classes[gt] == Traversability.OBSTACLE).mean() > 0.8


def test_calibration_for_other_resolution_is_scaled():
    img, disp, line, _, cal = scene(boxes=[(250, 390, 4.0, 0.3, RED_BOX)])
    from dataclasses import replace
    big = replace(cal, f=cal.f * 2, cx=cal.cx * 2, cy=cal.cy * 2, width=1280, height=800)
    res = fuse(img, disp, line, depth_obstacles(disp, line, 1.0), big)
    assert res.steering.free_ahead_m == pytest.approx(4.0, rel=0.1)


@pytest.mark.parametrize("bad", [
    dict(image=np.zeros((400, 640, 4), np.uint8)),
    dict(disp=np.zeros((400, 640), np.float32)),
    dict(obstacle=np.zeros((400, 640), np.uint8)),
    dict(obstacle=np.zeros((200, 640), bool)),
])
def test_bad_inputs_raise_input_error(bad):
    img, disp, line, _, cal = scene()
    kw = dict(image=img, disp=disp, obstacle=np.zeros(disp.shape, bool))
    kw.update(bad)
    with pytest.raises(InputError):
        fuse(kw["image"], kw["disp"], line, kw["obstacle"], cal)


@pytest.mark.parametrize("kw", [dict(downsample=3), dict(segmentation="felzenszwalb"),
                                dict(colour_floor=1.5), dict(threshold=0.9)])
def test_bad_params_name_the_field(kw):
    with pytest.raises(InputError, match=next(iter(kw))):
        FusionParams(**kw)


def test_params_round_trip_and_reject_unknown_keys():
    p = FusionParams(cell_px=8, colour_floor=0.25)
    assert FusionParams.from_dict(p.to_dict()) == p
    with pytest.raises(InputError, match="bogus"):
        FusionParams.from_dict({"bogus": 1})


@pytest.mark.parametrize("method", METHODS)
def test_segmentations_cover_image_and_follow_a_colour_edge(method):
    rng = np.random.default_rng(1)
    img = np.full((120, 160, 3), (60, 110, 90), np.uint8)
    img[:, 83:] = (40, 40, 200)  # an edge that is not on the 10-pixel grid
    img = np.clip(img + rng.normal(0, 4, img.shape), 0, 255).astype(np.uint8)
    lab = segment(img, method, 10)
    assert lab.shape == img.shape[:2] and lab.dtype == np.int32 and lab.min() == 0
    n = lab.max() + 1
    assert set(np.unique(lab)) == set(range(n))
    # Fraction of pixels whose region is mostly on the other side of the edge.
    side = np.zeros(img.shape[:2], bool)
    side[:, 83:] = True
    frac = np.bincount(lab.ravel(), weights=side.ravel(), minlength=n) / np.bincount(lab.ravel())
    wrong = (side != (frac[lab] >= 0.5)).mean()
    if method == "grid":
        assert wrong > 0.01  # the grid cannot follow it ...
    else:
        assert wrong < 0.005  # ... the edge-following methods do


def test_fuse_meets_time_budget_smoke():
    # Not the benchmark (see `stereotrav bench fusion`): a generous guard against a 10x regression.
    import time
    img, disp, line, _, cal = scene(boxes=[(200, 300, 3.0, 0.25, RED_BOX)], rough_px=1.0)
    obst = depth_obstacles(disp, line, 1.0)
    fuse(img, disp, line, obst, cal)
    t = time.perf_counter()
    for _ in range(3):
        fuse(img, disp, line, obst, cal)
    assert (time.perf_counter() - t) / 3 < 0.3


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), rows=st.integers(8, 48), cols=st.integers(8, 64),
       slope=st.floats(-1.0, 2.0), intercept=st.floats(-40.0, 40.0),
       invalid=st.floats(0.0, 1.0), grey=st.booleans(), k=st.sampled_from([1, 2, 4]))
def test_fuse_total_on_arbitrary_inputs(seed, rows, cols, slope, intercept, invalid, grey, k):
    """Any well-typed input gives a well-formed map; nothing but InputError may escape."""
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 256, (rows, cols) if grey else (rows, cols, 3), dtype=np.uint8)
    d = rng.uniform(0, 64, (rows, cols))
    d[rng.uniform(size=d.shape) < invalid] = np.nan
    disp = fmt.from_float(d)
    obst = fmt.valid_mask(disp) & (rng.uniform(size=d.shape) < 0.3)
    from perception.calibration import StereoCalibration
    cal = StereoCalibration(f=50.0, cx=cols / 2, cy=rows / 2, baseline=0.1, width=cols, height=rows)
    try:
        res = fuse(img, disp, Line(True, slope, intercept), obst, cal,
                   FusionParams(downsample=k, cell_px=4))
    except InputError:
        assert rows // k < 2 or cols // k < 2  # the only refusal: too small for the factor
        return
    assert res.classes.shape == (rows, cols) and res.classes.dtype == np.uint8
    assert set(np.unique(res.classes)) <= {0, 1, 2}
    if not fmt.valid_mask(disp).any():
        assert (res.classes == Traversability.UNKNOWN).all()
    # Without any depth evidence nothing becomes an obstacle, whatever the colours.
    calm = fuse(img, disp, Line(True, slope, intercept), np.zeros_like(obst), cal,
                FusionParams(downsample=k, cell_px=4))
    assert not (calm.classes == Traversability.OBSTACLE).any()
    st_ = res.steering
    assert st_ is not None
    assert all(0.0 <= f <= 10.0 for f in st_.sector_free_m)
    json.dumps(res.to_dict())
