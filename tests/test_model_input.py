"""The model's missing-floor distances (its rule's input, ``models/rule.py``) measured against
the per-sector ground (robot/model_input.py, ``VetoParams.rule_blind_fall_m``): past a crest
(ground falling 7 degrees from the wheels' plane) the shipped model's rule no longer stops on
the first rows; a pit under the blind zone, on level ground or on that fall, and a drop still
stop it. Rendered synthetic disparities (perception/tools/scenes.py), the shipped model.

The measure is opt-in (the default ``rule_blind_fall_m`` is 0, the wheels' plane): at the 6 cm
measured on the probe sets it let a go through beside seed 21's drop (tests/test_robot_terrain.py,
``test_beside_seed_21s_drop_on_a_ridge_flank_the_slope_go_does_not_stand_in``); these tests
pin what the opt-in does at that figure."""

from __future__ import annotations

import numpy as np
import pytest

from models.rule import RULE_CAP
from models.runtime import TraversabilityClassifier
from perception.calibration import StereoCalibration
from perception.camera import Frame
from perception.terrain import DEFAULT_SPEC
from perception.tools.scenes import Pit, Scene, render_scene
from robot.config import shipped_model_path
from robot.floor_pose import mount_frame
from robot.pipeline import PerceptionPipeline, VetoParams
from robot.sector_ground import corridor_missing
from robot.view_floor import ViewParams

#: the fall measured on the 18 probe sets (the deepest that kept their safety count)
OPT_IN_FALL_M = 0.06

SIM_CAL = StereoCalibration(f=440.0, cx=320.0, cy=199.0, baseline=0.075, width=640, height=400)
MISSING = slice(DEFAULT_SPEC.blocks()["mount_nearest"][1] - len(DEFAULT_SPEC.nearest_px),
                DEFAULT_SPEC.blocks()["mount_nearest"][1])


@pytest.fixture(scope="module")
def clf():
    return TraversabilityClassifier.load(shipped_model_path(), expected_spec=DEFAULT_SPEC)


def _run(clf, disp, fall):
    """The pipeline's output on ``disp`` with ``rule_blind_fall_m = fall``, and the features
    its classifier was given."""
    pipe = PerceptionPipeline(SIM_CAL, clf, DEFAULT_SPEC, fuse=False, vetoes=VetoParams(
        mount_height_m=0.40, mount_pitch_deg=15.0, rule_blind_fall_m=fall))
    seen = []
    predict = pipe.classifier.predict
    pipe.classifier = type("Spy", (), {"predict": lambda self, f: (seen.append(np.array(f)),
                                                                   predict(f))[1]})()
    return pipe.process(Frame(disp, disp, 0, 0.0, 0.0, disparity=disp), fuse=False), seen[0]


def _rule_min(_clf):
    from models.rule import missing_floor_column
    return missing_floor_column(DEFAULT_SPEC, 0.5)


def test_past_a_crest_the_rule_reads_the_fall_as_ground_and_the_model_goes(clf):
    # camera 8 degrees over the ground it sees against a 15-degree mounting: the ground falls
    # 7 degrees from the wheels' plane, as past a ridge's crest; its first rows lie ~6 cm below
    disp = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=8.0), noise_px=0.15,
                        rng=1).disp
    col, need = _rule_min(clf)
    plane, f0 = _run(clf, disp, 0.0)
    assert plane.decision == RULE_CAP and f0[col] < need      # the premise: the rule stops it
    assert np.array_equal(f0, plane.terrain.features)         # 0: the wheels' plane, as before
    local, f1 = _run(clf, disp, OPT_IN_FALL_M)
    assert f1[col] >= need and local.decision > clf.info.decision_threshold and local.traversable
    # only the missing-floor distances changed, and they are the per-sector ground's measure
    keep = np.ones(f1.size, bool)
    keep[MISSING] = False
    assert np.array_equal(f1[keep], f0[keep])
    view = ViewParams(unseen_fall_m=OPT_IN_FALL_M, blind_fill=True)
    mount = mount_frame(SIM_CAL, VetoParams(mount_height_m=0.40, mount_pitch_deg=15.0), disp.shape)
    assert np.array_equal(f1[MISSING], corridor_missing(disp, mount, DEFAULT_SPEC, view))


@pytest.mark.parametrize("pitch, pit", [
    (15.0, Pit((-0.5, 0.5), (0.25, 0.9), 0.25)),    # level ground, a hole under the blind zone
    (15.0, Pit((-0.5, 0.5), (0.35, 0.9), 0.12)),    # a shallow one, just as far
    (8.0, Pit((-0.5, 0.5), (0.25, 0.9), 0.25)),     # on the crest's fall (seed 21 p21 334)
    (15.0, Pit((-2.0, 2.0), (0.3, 6.0), 0.3)),      # a drop 0.3 m ahead
])
def test_a_hole_or_a_drop_under_the_blind_zone_still_stops_the_rule(clf, pitch, pit):
    disp = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=pitch, pits=(pit,)),
                        noise_px=0.15, rng=1).disp
    col, need = _rule_min(clf)
    out, f1 = _run(clf, disp, OPT_IN_FALL_M)
    assert f1[col] < need and out.decision <= RULE_CAP and not out.traversable


def test_on_level_ground_the_measure_is_the_planes(clf):
    disp = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0), noise_px=0.15,
                        rng=2).disp
    _, f0 = _run(clf, disp, 0.0)
    out, f1 = _run(clf, disp, OPT_IN_FALL_M)
    assert np.allclose(f1[MISSING], f0[MISSING], atol=0.05)   # within 1 cm of the plane's
    assert out.traversable
