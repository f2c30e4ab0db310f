"""The ground feature form (GROUND_SPEC) on ray-cast scenes, and the operating point choice."""

from __future__ import annotations

import numpy as np
import pytest

from perception import disparity as fmt
from perception.calibration import StereoCalibration
from perception.errors import InputError
from perception.terrain import (
    GROUND_SPEC,
    PAPER_SPEC,
    FeatureSpec,
    TerrainAnalyzer,
    blind_features,
    compute_features,
)
from perception.tools.scenes import Box, Pit, Scene, render_scene

CAL = StereoCalibration(f=440.0, cx=320.0, cy=199.0, baseline=0.075, width=640, height=400)
NB = len(GROUND_SPEC.distance_edges_m) + 1


def _feats(**things):
    r = render_scene(Scene(calibration=CAL, height_m=0.40, pitch_deg=15.0, **things),
                     noise_px=0.15, rng=2)
    return TerrainAnalyzer(GROUND_SPEC, CAL, track=False).analyze(r.disp).features


def _bin(d_m: float) -> int:
    return int(np.searchsorted(GROUND_SPEC.distance_edges_m, d_m))


def test_layout_and_a_box_lands_in_its_distance_bin():
    f = _feats()
    assert f.shape == (GROUND_SPEC.n_features,) == (3 * NB + 3 + 4,)
    assert f[:NB].sum() == 0 and f[2 * NB:3 * NB].sum() == 0  # flat floor: no obstacle, none missing
    assert f[NB:2 * NB].sum() > 0.5
    h, pitch, score = f[3 * NB:3 * NB + 3]
    assert h == pytest.approx(0.40, abs=0.01) and np.degrees(pitch) == pytest.approx(15, abs=0.3)
    for front in (0.42, 0.47, 0.53):
        f = _feats(boxes=(Box(x=(-0.1, 0.1), z=(front, front + 0.3), height=0.3),))
        obst = f[:NB]
        assert int(np.argmax(obst)) == _bin(front + 0.005), (front, obst)
    beside = _feats(boxes=(Box(x=(0.35, 0.6), z=(0.45, 0.75), height=0.3),))
    assert beside[:NB].sum() == 0


def test_a_hole_reads_as_missing_floor_where_the_floor_should_be():
    f = _feats(pits=(Pit(x=(-0.3, 0.3), z=(0.7, 1.3), depth=0.4),))
    missing = f[2 * NB:3 * NB]
    assert missing[_bin(0.75)] > 0 and missing[: _bin(0.65)].sum() == 0
    # A drop filling the view: the line fits the lower floor, which reads as a camera too high.
    drop = _feats(pits=(Pit(x=(-2, 2), z=(0.3, 6.0), depth=0.5),))
    assert drop[3 * NB] > 0.8


def test_blind_share_and_errors():
    disp = np.full((400, 640), fmt.INVALID, np.int16)
    disp[:200] = 16 * 10
    assert blind_features(disp, 4).tolist() == [0.0, 0.0, 1.0, 1.0]
    with pytest.raises(InputError, match="ground"):
        compute_features(np.zeros((400, 96), np.int32), None, GROUND_SPEC, 640)
    with pytest.raises(InputError, match="corridor_m"):
        FeatureSpec(form="ground", distance_edges_m=(0.5,))
    assert FeatureSpec.from_dict(GROUND_SPEC.to_dict()) == GROUND_SPEC
    assert PAPER_SPEC.form == "rows" and PAPER_SPEC.n_features == 400


def test_operating_point_meets_the_false_go_target_on_its_data():
    from models.operating import choose_threshold, rates

    rng = np.random.default_rng(0)
    y = np.r_[np.zeros(200, int), np.ones(200, int)]
    dec = np.r_[rng.normal(-1, 1, 200), rng.normal(1, 1, 200)]
    fg0, _ = rates(dec, y, 0.0)
    op = choose_threshold(dec, y, 0.02)
    assert fg0 > 0.1 and op.false_go_rate <= 0.02 and op.threshold > 0
    assert rates(dec, y, op.threshold) == (op.false_go_rate, op.false_stop_rate)
    # The next blocked scene above the threshold would break the target.
    assert (dec[y == 0] > op.threshold).sum() == int(0.02 * 200)


def _feats2(disp=None, **things):
    from perception.terrain import GROUND2_SPEC

    if disp is None:
        disp = render_scene(Scene(calibration=CAL, height_m=0.40, pitch_deg=15.0, **things),
                            noise_px=0.15, rng=2).disp
    return TerrainAnalyzer(GROUND2_SPEC, CAL, track=False).analyze(disp).features


def test_ground2_nearest_distances_and_a_floating_mismatch_is_dropped():
    from perception.terrain import GROUND2_SPEC

    assert GROUND2_SPEC.n_features == 3 * NB + 3 + 6 + 4
    assert GROUND2_SPEC.digest() != GROUND_SPEC.digest()
    assert FeatureSpec.from_dict(GROUND2_SPEC.to_dict()) == GROUND2_SPEC
    near = slice(3 * NB + 3, 3 * NB + 9)
    lo, hi = GROUND2_SPEC.nearest_range_m
    assert _feats2()[near].tolist() == [1.0] * 6  # flat floor: nothing near (hi or beyond)
    for front in (0.42, 0.47, 0.53):  # a standing box: its nearest pixels are where it stands
        f = _feats2(boxes=(Box(x=(-0.1, 0.1), z=(front, front + 0.3), height=0.3),))
        assert lo + (hi - lo) * f[near][:3] == pytest.approx([front] * 3, abs=0.015), (front, f[near])
    pit = _feats2(pits=(Pit(x=(-0.3, 0.3), z=(0.57, 1.3), depth=0.4),))[near]
    assert pit[:3].tolist() == [1.0] * 3
    assert lo + (hi - lo) * pit[3] == pytest.approx(0.57, abs=0.01)
    # A far wall's patch matched at a near disparity (repeating texture): it floats above the
    # floor seen below it, so it is no obstacle; the same patch continued down to the image's
    # bottom edge is a surface standing there and stays one.
    disp = render_scene(Scene(calibration=CAL, height_m=0.40, pitch_deg=15.0), noise_px=0.15, rng=2).disp
    patch = disp.copy()
    patch[30:110, 250:400] = 16 * 80
    f = _feats2(patch)
    assert f[:NB].sum() == 0 and f[near][0] == 1.0
    standing = disp.copy()
    standing[30:, 250:400] = 16 * 80
    assert lo + (hi - lo) * _feats2(standing)[near][0] < 0.45


def test_ground3_measures_the_nearest_distances_against_the_mounting_too():
    from perception.terrain import GROUND2_SPEC, GROUND3_SPEC

    assert GROUND3_SPEC.n_features == GROUND2_SPEC.n_features + 6
    assert GROUND3_SPEC.digest() != GROUND2_SPEC.digest()
    assert FeatureSpec.from_dict(GROUND3_SPEC.to_dict()) == GROUND3_SPEC
    with pytest.raises(InputError, match="mount_pose"):
        FeatureSpec(form="ground", corridor_m=0.25, distance_edges_m=(0.5,), mount_pose=(0.4,),
                    nearest_px=(20,))

    def feats(**things):
        disp = render_scene(Scene(calibration=CAL, height_m=0.40, pitch_deg=15.0, **things),
                            noise_px=0.15, rng=2).disp
        f3 = TerrainAnalyzer(GROUND3_SPEC, CAL, track=False).analyze(disp).features
        f2 = TerrainAnalyzer(GROUND2_SPEC, CAL, track=False).analyze(disp).features
        return f2, f3

    fitted, mounted = slice(3 * NB + 3, 3 * NB + 9), slice(3 * NB + 9, 3 * NB + 15)
    lo, hi = GROUND3_SPEC.nearest_range_m
    f2, f3 = feats()
    # GROUND2's values are a prefix of GROUND3's (then the mounting's six, then blind).
    assert np.array_equal(f3[:3 * NB + 9], f2[:3 * NB + 9]) and np.array_equal(f3[-4:], f2[-4:])
    assert f3[mounted].tolist() == [1.0] * 6  # rendered at the nominal mounting: flat, clear
    f2, f3 = feats(boxes=(Box(x=(-0.1, 0.1), z=(0.47, 0.77), height=0.3),))
    assert lo + (hi - lo) * f3[mounted][:3] == pytest.approx([0.47] * 3, abs=0.015)
    # A drop filling the view: the line fits the lower floor, on which nothing is missing; the
    # mounting's floor says the ground is missing from the nearest visible row on.
    _, f3 = feats(pits=(Pit(x=(-2, 2), z=(0.3, 6.0), depth=0.5),))
    assert f3[fitted][3:].tolist() == [1.0] * 3
    assert lo + (hi - lo) * f3[mounted][3] < 0.56


def test_floor_nearest_one_piece_is_the_mount_block_and_pieces_hold_their_ranges():
    """``floor_nearest`` (the robot's tracked floor for the model's mount-frame block): one
    plane over the whole range gives exactly the block ``ground_features`` gives for that
    plane; with two planes each pixel is judged against the piece its distance falls in."""
    import math

    from perception.ground_frame import GroundFrame
    from perception.terrain import GROUND3_SPEC
    from perception.terrain.features import floor_nearest

    lo, hi = GROUND3_SPEC.nearest_range_m
    mount = GroundFrame(CAL, 0.40, math.radians(15.0))
    pit = render_scene(Scene(calibration=CAL, height_m=0.40, pitch_deg=15.0,
                             pits=(Pit(x=(-0.3, 0.3), z=(0.47, 1.0), depth=0.3),)),
                       noise_px=0.15, rng=2).disp
    f3 = TerrainAnalyzer(GROUND3_SPEC, CAL, track=False).analyze(pit).features
    block = slice(*GROUND3_SPEC.blocks()["mount_nearest"])
    one = floor_nearest(pit, [(mount, -math.inf, math.inf)], GROUND3_SPEC)
    assert np.array_equal(one, f3[block])
    assert lo + (hi - lo) * one[5] < 0.5  # the pit, against the floor it is cut into
    # A crest seen from the robot's flank: its wheels on a plane tilted 15 degrees up from the
    # ground ahead, which it meets 0.3 m out (forward on the ground's plane). Against the
    # wheels' plane alone the ground beyond reads as missing from ~0.41 m (the model's rule
    # stops below 0.5 m); against the floor tracked as the wheels' plane up to the hinge and
    # the ground's own plane beyond, nothing is missing.
    t = math.radians(15.0)
    wheels = GroundFrame(CAL, (0.40 + 0.3 * math.tan(t)) * math.cos(t), math.radians(15.0) + t)
    ground_reach = mount.plane_points(np.arange(400), np.full(400, 320))[0]
    hinge_row = int(np.argmin(np.abs(ground_reach - 0.3)))
    hinge = float(wheels.plane_points(np.array([hinge_row]), np.array([320]))[0][0])
    flat = render_scene(Scene(calibration=CAL, height_m=0.40, pitch_deg=15.0), noise_px=0.15,
                        rng=2).disp
    alone = floor_nearest(flat, [(wheels, -math.inf, math.inf)], GROUND3_SPEC)
    assert lo + (hi - lo) * alone[5] < 0.45
    tracked = floor_nearest(flat, [(wheels, -math.inf, hinge), (mount, hinge, math.inf)],
                            GROUND3_SPEC)
    assert tracked.tolist() == [1.0] * 6
    # A pit nearer than the hinge is judged against the robot's own plane: missing as before
    # (the floor beyond: falling away 10 degrees from 0.6 m).
    down = GroundFrame(CAL, (0.40 - 0.6 * math.tan(math.radians(10))) * math.cos(math.radians(10)),
                       math.radians(5.0))
    pit2 = floor_nearest(pit, [(mount, -math.inf, 0.6), (down, 0.6, math.inf)], GROUND3_SPEC)
    assert pit2[3:].tolist() == pytest.approx(one[3:].tolist(), abs=0.05)
