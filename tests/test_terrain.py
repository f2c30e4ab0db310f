"""Terrain stages on analytic scenes: ray-cast floors, boxes and pits with known geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception import disparity as fmt
from perception.calibration import StereoCalibration
from perception.errors import CalibrationError, InputError
from perception.terrain import (
    DEFAULT_SPEC,
    LABEL_GROUND,
    LABEL_NEGATIVE,
    LABEL_OBSTACLE,
    FeatureSpec,
    GroundLine,
    GroundParams,
    TerrainAnalyzer,
    compute_features,
    fit_ground_line,
    ground_band,
    label_pixels,
    obstacle_mask,
    vdisparity,
)
from perception.tools.scenes import Box, Pit, Scene, default_scene, render_scene


def _calib(width: int = 640, height: int = 400, f: float = 400.0, baseline: float = 0.1) -> StereoCalibration:
    return StereoCalibration(f=f, cx=width / 2, cy=height / 2, baseline=baseline, width=width, height=height)


def _naive_vdisparity(disp: np.ndarray, rng_px: int, dmin: int, bpp: int) -> np.ndarray:
    out = np.zeros((disp.shape[0], rng_px * bpp), np.int64)
    for v in range(disp.shape[0]):
        for raw in disp[v]:
            if raw == fmt.INVALID:
                continue
            b = math.floor((raw / fmt.DPP - dmin) * bpp + 0.5)
            if 0 <= b < rng_px * bpp:
                out[v, b] += 1
    return out


# --------------------------------------------------------------------------------------------
# v-disparity


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    bpp=st.sampled_from([1, 2, 4, 16]),
    dmin=st.integers(0, 5),
    rng_px=st.integers(2, 24),
)
def test_vdisparity_matches_per_row_loop(seed, bpp, dmin, rng_px):
    r = np.random.default_rng(seed)
    disp = r.integers(-40, (dmin + rng_px + 3) * fmt.DPP, size=(7, 9)).astype(np.int16)
    disp[r.random(disp.shape) < 0.2] = fmt.INVALID
    vd = vdisparity(disp, rng_px, dmin, bpp)
    assert vd.dtype == np.int32 and vd.shape == (7, rng_px * bpp)
    np.testing.assert_array_equal(vd, _naive_vdisparity(disp, rng_px, dmin, bpp))


def test_vdisparity_counts_only_valid_in_range_pixels():
    disp = np.full((3, 4), fmt.INVALID, np.int16)
    disp[0, 0] = 5 * fmt.DPP  # bin 5
    disp[0, 1] = 5 * fmt.DPP + 7  # 5.44 px rounds to 5
    disp[1, 2] = 5 * fmt.DPP + 8  # 5.5 px rounds up to 6
    disp[2, 3] = 64 * fmt.DPP  # out of a 64-wide range
    vd = vdisparity(disp, 64)
    assert vd[0, 5] == 2 and vd[1, 6] == 1 and vd.sum() == 3


@pytest.mark.parametrize(
    "kwargs",
    [
        {"disp_int16": np.zeros((4, 4), np.float32), "disparity_range": 8},
        {"disp_int16": np.zeros(16, np.int16), "disparity_range": 8},
        {"disp_int16": np.zeros((4, 4), np.int16), "disparity_range": 8, "bins_per_px": 3},
        {"disp_int16": np.zeros((4, 4), np.int16), "disparity_range": 1},
        {"disp_int16": np.zeros((4, 4), np.int16), "disparity_range": 8, "min_disparity": -1},
    ],
)
def test_vdisparity_rejects_bad_input(kwargs):
    with pytest.raises(InputError):
        vdisparity(**kwargs)


# --------------------------------------------------------------------------------------------
# Ground line


SCENES = {
    "robot-0.5m-10deg": Scene(_calib(), 0.5, 10.0, default_scene().boxes, default_scene().pits),
    "low-0.3m-5deg": Scene(_calib(), 0.3, 5.0, (Box((-0.5, 0.1), (1.2, 1.5), 0.4),)),
    "high-1.0m-20deg": Scene(
        _calib(baseline=0.12), 1.0, 20.0,
        (Box((-0.6, 0.0), (2.0, 2.5), 0.8), Box((0.5, 1.0), (3.0, 3.3), 1.0)),
    ),
    "level-0.6m-0deg-wide": Scene(_calib(f=320.0), 0.6, 0.0, (Box((-0.3, 0.3), (2.0, 2.4), 0.7),)),
}


@pytest.mark.parametrize("name", sorted(SCENES))
@pytest.mark.parametrize("bpp", [1, 4])
@pytest.mark.parametrize("with_calibration", [False, True])
def test_ground_line_recovers_the_floor(name, bpp, with_calibration):
    scene = SCENES[name]
    r = render_scene(scene, texture_fraction=0.6, noise_px=0.2, outlier_fraction=0.01, rng=7)
    spec = FeatureSpec(bins_per_px=bpp)
    calib = scene.calibration if with_calibration else None
    ground = TerrainAnalyzer(spec, calib, track=False).analyze(r.disp).ground
    true_s, true_c = scene.true_line
    assert ground, ground.reason
    assert abs(ground.slope / true_s - 1) <= 0.02
    assert abs(ground.intercept - true_c) <= 1.0
    # The ground's rows reach the image bottom, or the row where it leaves the disparity range.
    last = min(scene.calibration.height - 1, (spec.disparity_range - 1 - true_c) / true_s)
    assert ground.rows[1] >= last - 3


def test_ground_line_next_to_a_wall_is_not_pulled_by_it():
    calib = _calib()
    scene = Scene(calib, 0.5, 10.0, wall_z=1.0)  # floor only in the bottom quarter
    r = render_scene(scene, texture_fraction=0.6, noise_px=0.2, rng=3)
    ground = fit_ground_line(vdisparity(r.disp, 64), image_width=640)
    true_s, true_c = scene.true_line
    assert ground
    assert abs(ground.slope / true_s - 1) <= 0.02 and abs(ground.intercept - true_c) <= 1.0


def test_camera_pose_from_line_matches_the_scene():
    scene = SCENES["high-1.0m-20deg"]
    s, c = scene.true_line
    h, pitch = GroundLine(True, s, c).camera_pose(scene.calibration)
    assert h == pytest.approx(1.0, rel=1e-9) and math.degrees(pitch) == pytest.approx(20.0, abs=1e-9)


def test_empty_map_gives_falsy_result_with_reason():
    disp = np.full((400, 640), fmt.INVALID, np.int16)
    g = fit_ground_line(vdisparity(disp, 64), image_width=640)
    assert not g and "empty" in g.reason
    assert math.isnan(g.disparity_at(10.0))


def test_wall_filling_the_view_gives_falsy_result_with_reason():
    calib = _calib()
    # Camera 0.5 m from a wall, looking level: the floor is hidden (untextured, as on a
    # uniform floor) so only the wall carries disparity.
    r = render_scene(Scene(calib, 0.5, 0.0, wall_z=0.5), texture_fraction=0.6, noise_px=0.2, rng=4)
    disp = r.disp.copy()
    disp[r.labels == LABEL_GROUND] = fmt.INVALID
    g = fit_ground_line(vdisparity(disp, 96), image_width=640)
    assert not g and "wall" in g.reason


def test_upside_down_view_gives_falsy_result_with_reason():
    r = render_scene(Scene(_calib(), 0.5, 10.0), texture_fraction=0.6, noise_px=0.2, rng=5)
    g = fit_ground_line(vdisparity(r.disp[::-1].copy(), 64), image_width=640)
    assert not g and "wrong way" in g.reason


def test_slope_limits_from_the_camera_exclude_a_floor_outside_them():
    scene = SCENES["robot-0.5m-10deg"]
    r = render_scene(scene, texture_fraction=0.6, noise_px=0.2, rng=6)
    vd = vdisparity(r.disp, 64)
    assert fit_ground_line(vd, GroundParams.from_camera(scene.calibration, height_m=(0.4, 0.6)))
    # Told the camera is 1.5-3 m up, a 0.5 m floor's slope is out of range: no ground.
    g = fit_ground_line(vd, GroundParams.from_camera(scene.calibration, height_m=(1.5, 3.0)))
    assert not g and g.reason


def test_tracking_uses_the_prior_and_drops_it_after_a_loss():
    calib = _calib()
    an = TerrainAnalyzer(DEFAULT_SPEC, calib)
    first = an.analyze(render_scene(Scene(calib, 0.5, 10.0), texture_fraction=0.6, noise_px=0.2, rng=1).disp)
    scene2 = Scene(calib, 0.5, 11.0)
    second = an.analyze(render_scene(scene2, texture_fraction=0.6, noise_px=0.2, rng=2).disp)
    assert first.ground.source == "hough" and second.ground.source == "tracked"
    assert abs(second.ground.slope / scene2.true_line[0] - 1) <= 0.02
    lost = an.analyze(np.full((400, 640), fmt.INVALID, np.int16))
    assert not lost.ground and lost.obstacle_fraction == 1.0
    again = an.analyze(render_scene(scene2, texture_fraction=0.6, noise_px=0.2, rng=3).disp)
    assert again.ground.source == "hough"
    assert set(again.timings_ms) >= {"vdisparity", "ground", "obstacle", "features", "total"}


def test_a_far_off_prior_falls_back_to_the_search():
    scene = SCENES["robot-0.5m-10deg"]
    vd = vdisparity(render_scene(scene, texture_fraction=0.6, noise_px=0.2, rng=8).disp, 64)
    bad_prior = GroundLine(True, 0.05, 5.0, rows=(200, 399))
    g = fit_ground_line(vd, prior=bad_prior, image_width=640)
    assert g.source == "hough" and abs(g.slope / scene.true_line[0] - 1) <= 0.02


# --------------------------------------------------------------------------------------------
# Obstacle image


def _tall_box_scene() -> Scene:
    return Scene(
        _calib(), 0.5, 10.0,
        (Box((-0.9, -0.4), (1.6, 2.0), 0.8), Box((0.3, 0.7), (2.4, 2.8), 1.0), Box((-0.2, 0.1), (3.5, 3.7), 0.9)),
    )


def test_obstacle_mask_separates_boxes_from_floor():
    scene = _tall_box_scene()
    r = render_scene(scene, texture_fraction=0.6, noise_px=0.15, rng=11)
    res = TerrainAnalyzer(FeatureSpec(tolerance_px=1.0), track=False).analyze(r.disp)
    textured = r.labels > 0
    box = r.labels == LABEL_OBSTACLE
    mask = res.obstacle
    assert not mask[~textured].any()
    tp = np.count_nonzero(mask & box)
    precision = tp / np.count_nonzero(mask & textured)
    recall = tp / np.count_nonzero(box)
    assert precision >= 0.95 and recall >= 0.95, (precision, recall)
    # Floor pixels are not obstacles.
    assert np.count_nonzero(mask & (r.labels == LABEL_GROUND)) <= 0.01 * np.count_nonzero(r.labels == LABEL_GROUND)
    # The missed box pixels are only those within the band's height of the floor.
    missed = box & ~mask
    assert np.all(r.height_above_ground[missed] < 0.06)


def test_negative_obstacles_are_kept():
    scene = Scene(_calib(), 0.5, 10.0, pits=(Pit((-0.4, 0.4), (1.2, 1.6), 0.4),))
    r = render_scene(scene, texture_fraction=0.7, noise_px=0.15, rng=12)
    res = TerrainAnalyzer(FeatureSpec(tolerance_px=1.0), track=False).analyze(r.disp)
    labels = label_pixels(r.disp, res.ground, 1.0)
    deep = (r.labels == LABEL_NEGATIVE) & (r.height_above_ground < -0.1)
    assert deep.sum() > 500
    assert np.mean(labels[deep] == LABEL_NEGATIVE) >= 0.98
    assert np.all(res.obstacle[labels == LABEL_NEGATIVE])
    np.testing.assert_array_equal(res.obstacle, labels >= LABEL_OBSTACLE)


def test_metric_roughness_lets_low_steps_through():
    calib = _calib()
    scene = Scene(calib, 0.5, 10.0, (Box((-0.8, -0.2), (1.5, 2.0), 0.05), Box((0.2, 0.8), (1.5, 2.0), 0.4)))
    r = render_scene(scene, texture_fraction=0.8, noise_px=0.05, rng=13)
    ground = fit_ground_line(vdisparity(r.disp, 64, bins_per_px=4), bins_per_px=4)
    x = np.arange(640)[None, :]
    low = (r.labels == LABEL_OBSTACLE) & (x < 320)
    tall = (r.labels == LABEL_OBSTACLE) & (x >= 320) & (r.height_above_ground > 0.15)
    strict = obstacle_mask(r.disp, ground, 0.3)
    rough = obstacle_mask(r.disp, ground, 0.3, roughness_m=0.1, calibration=calib)
    assert strict[low].mean() > 0.5  # a 5 cm step stands out of a 0.3 px band ...
    assert rough[low].mean() < 0.02  # ... but is drivable with 10 cm of roughness
    assert rough[tall].mean() > 0.98
    lo, hi = ground_band(ground, 400, 0.3, roughness_m=0.1, calibration=calib)
    g = ground.disparity_at(np.arange(400))
    # The band widens with disparity (nearer rows): d * H / (h - H) with h = 0.5 m.
    np.testing.assert_allclose((hi - g)[399], max(0.3, g[399] * 0.1 / 0.4), rtol=0.03)
    with pytest.raises(InputError):
        obstacle_mask(r.disp, ground, 0.3, roughness_m=0.1)


def test_no_ground_marks_every_pixel_with_a_disparity():
    disp = np.full((10, 10), fmt.INVALID, np.int16)
    disp[5:, :] = 100
    m = obstacle_mask(disp, GroundLine.none("test"), 2.0)
    np.testing.assert_array_equal(m, disp != fmt.INVALID)


# --------------------------------------------------------------------------------------------
# Features


def test_rows_features_are_the_papers_per_row_sums():
    scene = SCENES["robot-0.5m-10deg"]
    r = render_scene(scene, texture_fraction=0.6, noise_px=0.2, rng=21)
    vd = vdisparity(r.disp, 64)
    ground = fit_ground_line(vd)
    spec = FeatureSpec(form="rows", bins=400, tolerance_px=2.0, normalise="none")
    x = compute_features(vd, ground, spec, 640)
    assert x.shape == (400,) and x.dtype == np.float32
    g = ground.disparity_at(np.arange(400))
    d = np.arange(64)
    expected = np.where(np.abs(d[None, :] - g[:, None]) > 2.0, vd, 0).sum(axis=1)
    np.testing.assert_array_equal(x, expected)
    # Rows above the floor's first row hold nothing but boxes: the feature sees them.
    box_rows = np.flatnonzero((r.labels == LABEL_OBSTACLE).any(axis=1))
    assert x[box_rows].sum() > 0.8 * np.count_nonzero(r.labels == LABEL_OBSTACLE)
    # Without ground every counted pixel is off the line.
    np.testing.assert_array_equal(compute_features(vd, GroundLine.none("x"), spec, 640), vd.sum(axis=1))


def test_binned_features_do_not_depend_on_resolution():
    feats = []
    for w, h in ((640, 400), (320, 200)):
        scene = Scene(_calib(w, h, f=400.0 * w / 640), 0.5, 10.0, default_scene().boxes)
        spec = FeatureSpec(bins=16, disparity_range=64 * w // 640, tolerance_px=2.0 * w / 640)
        r = render_scene(scene, texture_fraction=0.6, noise_px=0.1, rng=22)
        res = TerrainAnalyzer(spec, track=False).analyze(r.disp)
        assert res.ground and res.features.shape == (16,)
        assert np.all((res.features >= 0) & (res.features <= 1))
        feats.append(res.features)
    assert np.abs(feats[0] - feats[1]).max() < 0.03
    assert feats[0].max() > 0.1  # the boxes show


def test_disparity_split_features_sum_to_the_plain_ones():
    r = render_scene(SCENES["robot-0.5m-10deg"], texture_fraction=0.6, noise_px=0.2, rng=23)
    vd = vdisparity(r.disp, 64)
    ground = fit_ground_line(vd)
    plain = compute_features(vd, ground, FeatureSpec(bins=8), 640)
    split = compute_features(vd, ground, FeatureSpec(bins=8, disparity_bins=4), 640)
    assert split.shape == (32,)
    np.testing.assert_allclose(split.reshape(8, 4).sum(axis=1), plain, rtol=1e-5)


def test_features_reject_mismatched_inputs():
    vd = np.zeros((400, 64), np.int32)
    with pytest.raises(InputError, match="rows"):
        compute_features(vd, GroundLine.none("x"), FeatureSpec(form="rows", bins=480, normalise="none"), 640)
    with pytest.raises(InputError, match="bins"):
        compute_features(vd, GroundLine.none("x"), FeatureSpec(disparity_range=96), 640)


# --------------------------------------------------------------------------------------------
# FeatureSpec


def test_feature_spec_round_trip_and_digest():
    spec = FeatureSpec(bins=24, tolerance_px=1.5, disparity_range=96, disparity_bins=3)
    again = FeatureSpec.from_dict(spec.to_dict())
    assert again == spec and again.digest() == spec.digest()
    assert len(spec.digest()) == 12 and int(spec.digest(), 16) >= 0
    assert FeatureSpec(bins=25, tolerance_px=1.5, disparity_range=96, disparity_bins=3).digest() != spec.digest()
    # int vs float tolerance is the same spec.
    assert FeatureSpec(tolerance_px=2).digest() == FeatureSpec(tolerance_px=2.0).digest()
    assert spec.digest() in spec.describe()
    # The shipped spec's digest is pinned: changing it invalidates trained models; the first
    # shipped spec keeps its digest under its name (fields added later drop out at defaults).
    assert DEFAULT_SPEC.digest() == "631d86fd1325"  # GROUND3_SPEC
    from perception.terrain import CORRIDOR_SPEC, GROUND2_SPEC, GROUND_SPEC

    assert GROUND2_SPEC.digest() == "e636d0d0c357"  # the model shipped before keeps loading

    assert GROUND_SPEC.digest() == "7dd68e75a822"

    assert CORRIDOR_SPEC.digest() == "f6402840d8b5"


@pytest.mark.parametrize(
    "bad",
    [
        {"form": "columns"}, {"bins": 0}, {"tolerance_px": -1.0}, {"normalise": "max"},
        {"form": "binned", "normalise": "none"}, {"bins_per_px": 3}, {"disparity_bins": 0},
        {"roughness_m": -0.1},
    ],
)
def test_feature_spec_rejects_bad_values(bad):
    with pytest.raises(InputError, match=next(iter(bad))):
        FeatureSpec(**bad)


def test_feature_spec_from_dict_names_unknown_keys():
    with pytest.raises(InputError, match="colour"):
        FeatureSpec.from_dict({**DEFAULT_SPEC.to_dict(), "colour": 1})
    with pytest.raises(InputError, match="version"):
        FeatureSpec.from_dict({**DEFAULT_SPEC.to_dict(), "version": 2})


# --------------------------------------------------------------------------------------------
# Robustness


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    rows=st.integers(2, 60),
    bins=st.integers(2, 40),
    density=st.floats(0.0, 1.0),
    scale=st.integers(1, 500),
)
def test_fit_never_raises_on_arbitrary_counts(seed, rows, bins, density, scale):
    r = np.random.default_rng(seed)
    vd = (r.random((rows, bins)) < density) * r.integers(0, scale + 1, (rows, bins))
    g = fit_ground_line(vd.astype(np.int32))
    assert isinstance(g, GroundLine)
    assert bool(g) == g.found
    if g:
        assert math.isfinite(g.slope) and math.isfinite(g.intercept) and 0 < g.score <= 1
    else:
        assert g.reason


def test_analyzer_scales_a_calibration_of_another_resolution():
    scene = SCENES["robot-0.5m-10deg"]
    full = StereoCalibration(f=800.0, cx=640.0, cy=400.0, baseline=0.1, width=1280, height=800)
    r = render_scene(scene, texture_fraction=0.6, noise_px=0.2, rng=31)
    res = TerrainAnalyzer(DEFAULT_SPEC, full, track=False).analyze(r.disp)
    assert res.ground and abs(res.ground.slope / scene.true_line[0] - 1) <= 0.02
    h, pitch = res.ground.camera_pose(scene.calibration)
    assert h == pytest.approx(0.5, rel=0.03) and math.degrees(pitch) == pytest.approx(10.0, abs=0.5)
    from perception.errors import CalibrationError

    square = StereoCalibration(f=400.0, cx=200.0, cy=200.0, baseline=0.1, width=400, height=400)
    with pytest.raises(CalibrationError, match="640x400"):
        TerrainAnalyzer(DEFAULT_SPEC, square).analyze(r.disp)


def test_analyzer_rejects_a_float_map():
    with pytest.raises(InputError, match="int16"):
        TerrainAnalyzer().analyze(np.zeros((40, 60), np.float32))


def test_nothing_above_the_horizon_is_ground():
    ground = GroundLine(True, 0.1, -10.0, rows=(100, 399))  # horizon at row 100
    disp = np.full((400, 50), fmt.INVALID, np.int16)
    disp[:100] = 0  # far structure at zero disparity, above the horizon: within 2 px of g(v) near v = 100
    disp[100:] = np.rint((0.1 * np.arange(100, 400) - 10.0) * fmt.DPP).astype(np.int16)[:, None]
    labels = label_pixels(disp, ground, 2.0)
    assert np.all(labels[:101] == LABEL_OBSTACLE)
    assert np.all(labels[101:] == LABEL_GROUND)


def test_camera_pointing_at_the_sky_gives_falsy_result_with_reason():
    r = render_scene(Scene(_calib(), 0.5, -40.0), texture_fraction=0.6, rng=9)
    assert not (r.labels > 0).any()  # the floor is out of view; the sky has no disparity
    from perception.terrain import CORRIDOR_SPEC, GROUND_SPEC

    res = TerrainAnalyzer(CORRIDOR_SPEC, _calib(), track=False).analyze(r.disp)
    assert not res.ground and "empty" in res.ground.reason
    assert not res.obstacle.any() and np.all(res.features == 0)
    # The ground form reads nothing seen as obstructed and blind, never as free space.
    res = TerrainAnalyzer(GROUND_SPEC, _calib(), track=False).analyze(r.disp)
    nb = len(GROUND_SPEC.distance_edges_m) + 1
    assert not res.ground and np.all(res.features[:nb] == 1) and np.all(res.features[-4:] == 1)


def test_corridor_disparity_keeps_exactly_the_pixels_within_the_half_width():
    from perception.calibration import StereoCalibration
    from perception.terrain import corridor_disparity

    calib = StereoCalibration(f=400.0, cx=100.0, cy=50.0, baseline=0.1, width=200, height=100)
    disp = np.full((100, 200), 20 * fmt.DPP, np.int16)   # 20 px: Z = 2 m everywhere
    disp[:, :5] = fmt.INVALID
    out = corridor_disparity(disp, 0.25, calib)
    kept = np.flatnonzero(out[0] != fmt.INVALID)
    # from the rig's centre, B / 2 = 0.05 m right of the left camera's axis (10 px at 2 m):
    # |(u - cx) * B / d - B / 2| <= 0.25  <=>  -40 <= u - 100 <= 60
    assert kept.min() == 60 and kept.max() == 160
    assert (out[:, :5] == fmt.INVALID).all()
    near = np.full((100, 200), 80 * fmt.DPP, np.int16)   # 4x nearer: the corridor spans 4x the pixels
    assert (corridor_disparity(near, 0.25, calib) != fmt.INVALID).all()


def test_corridor_features_ignore_an_obstacle_beside_the_path():
    from perception.calibration import StereoCalibration

    calib = StereoCalibration(f=400.0, cx=100.0, cy=50.0, baseline=0.1, width=200, height=100)
    spec = FeatureSpec(disparity_range=64, bins=8, corridor_m=0.2)
    whole = FeatureSpec(disparity_range=64, bins=8)
    rows = np.arange(100)[:, None]
    ground = np.clip((rows - 40) * 0.6, 0, None) * fmt.DPP  # a floor below row 40
    base = np.repeat(ground, 200, axis=1).astype(np.int16)
    base[rows[:, 0] < 41] = fmt.INVALID
    beside = base.copy()
    beside[50:90, 0:30] = 30 * fmt.DPP                   # a wall far to the left (|u-cx| B/d > 0.2)
    on_path = base.copy()
    on_path[50:90, 90:110] = 30 * fmt.DPP                # the same wall on the path
    f = {k: TerrainAnalyzer(spec, calib, track=False).analyze(m).features
         for k, m in (("base", base), ("beside", beside), ("on", on_path))}
    g = {k: TerrainAnalyzer(whole, calib, track=False).analyze(m).features
         for k, m in (("base", base), ("beside", beside))}
    assert np.allclose(f["beside"], f["base"])           # corridor features: nothing changed
    assert f["on"].sum() > f["base"].sum() + 0.05        # ... but the obstacle on the path shows
    assert g["beside"].sum() > g["base"].sum() + 0.05    # whole-image features cannot tell


def test_corridor_spec_needs_a_calibration():
    spec = FeatureSpec(disparity_range=64, bins=8, corridor_m=0.2)
    disp = np.full((100, 200), 16 * fmt.DPP, np.int16)
    with pytest.raises(CalibrationError, match="corridor"):
        TerrainAnalyzer(spec).analyze(disp)
    with pytest.raises(InputError, match="corridor_m"):
        FeatureSpec(corridor_m=-1.0)
