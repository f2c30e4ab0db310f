"""The hazard memory's floor-seen record and the rule's fall it gates
(robot/hazard_memory.py ``HazardMemory.floor_seen``, ``VetoParams.rule_seen_fall_m``).

In one frame a crest's fall and a hole under the blind zone look the same (seed 21, p21 frames
333 and 334); what earlier frames saw tells them apart: the crest's blind zone was driven
towards and seen as floor, a hole's never was (its pixels read as missing ground, or its near
rim hid them). Rendered synthetic disparities (perception/tools/scenes.py), the shipped model:
the same last frame (ground falling 7 degrees from the wheels' plane, as past a crest) goes
after an approach over level floor and stops after an approach that saw a hole there, and
stops with no history at all."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from models.rule import RULE_CAP
from models.runtime import TraversabilityClassifier
from perception.calibration import StereoCalibration
from perception.camera import Frame
from perception.terrain import DEFAULT_SPEC
from perception.tools.scenes import Pit, Scene, render_scene
from robot.config import shipped_model_path
from robot.hazard_memory import VETO_REMEMBERED, HazardMemory, Sighting
from robot.pipeline import PerceptionPipeline, VetoParams

SIM_CAL = StereoCalibration(f=440.0, cx=320.0, cy=199.0, baseline=0.075, width=640, height=400)
#: the fall measured on the probe sets (tests/test_model_input.py's OPT_IN_FALL_M)
FALL_M = 0.06
#: where the approach ends (odometry x) and the hole lies (odometry x of the camera's point's
#: ground: the memory's camera_ahead_m is 0.2): 0.15-0.45 m ahead of the camera at the end,
#: under the blind zone
END_X = 0.7
HOLE_X = (1.05, 1.35)


@pytest.fixture(scope="module")
def clf():
    return TraversabilityClassifier.load(shipped_model_path(), expected_spec=DEFAULT_SPEC)


def _frame(disp, i):
    return Frame(disp, disp, i, 0.0, 0.0, disparity=disp)


def _approach(clf, hole: bool, fall: float | None = None, steps: int = 15,
              keep_s: float | None = None):
    """Drive along +x in 0.05 m steps to ``END_X`` over level floor (with ``hole``: a hole
    0.25 m deep at ``HOLE_X``, seen as it comes nearer), then judge the crest's frame there.
    ``fall``: ``VetoParams.rule_seen_fall_m`` (None: the default, the robot's); ``keep_s``: the
    memory's ``keep_s`` for missing ground (tiny: it forgets the hole)."""
    # the slope go off (it stands in for the classifier on a 7-degree fall seen from off it,
    # whatever the memory says of the blind zone): what goes here is the classifier's go
    vp = VetoParams(mount_height_m=0.40, mount_pitch_deg=15.0, slope_go_min_deg=90.0)
    pipe = PerceptionPipeline(SIM_CAL, clf, DEFAULT_SPEC, fuse=False, vetoes=vp if fall is None
                              else replace(vp, rule_seen_fall_m=fall))
    if keep_s is not None:
        pipe.memory = HazardMemory(replace(pipe.memory.params, keep_s=keep_s))
    xs = [END_X - 0.05 * (steps - k) for k in range(steps)]
    for i, x in enumerate(xs):
        cam = x + 0.2
        pits = (Pit((-0.5, 0.5), (HOLE_X[0] - cam, HOLE_X[1] - cam), 0.25),) if hole else ()
        disp = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0, pits=pits),
                            noise_px=0.15, rng=i).disp
        pipe.remember(pipe.process(_frame(disp, i), fuse=False), (x, 0.0, 0.0), 0.1 * i)
    crest = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=8.0), noise_px=0.15,
                         rng=99).disp
    out = pipe.process(_frame(crest, steps), fuse=False)
    return pipe, pipe.remember(out, (END_X, 0.0, 0.0), 0.1 * steps)


def test_a_crest_approached_over_floor_seen_goes(clf):
    assert VetoParams().rule_seen_fall_m == FALL_M   # on: the robot's default
    pipe, out = _approach(clf, hole=False)
    assert out.decision == RULE_CAP                 # the premise: the plane's rule stops it
    assert out.fall_go and out.floor_seen_go and out.traversable and not out.vetoes
    # the classifier's own verdict is kept: the go is the memory's, and says so
    assert not out.classifier_traversable
    assert out.why_not.split() == ["classifier", "floor-seen-go"]


def test_the_same_frame_after_seeing_a_hole_there_stops(clf):
    pipe, out = _approach(clf, hole=True)
    assert out.decision == RULE_CAP
    assert not out.floor_seen_go and not out.classifier_traversable and not out.traversable
    # not only because the hole is remembered: with missing ground forgotten at once, its
    # cells were still never seen as floor, so the rule keeps the plane
    pipe, out = _approach(clf, hole=True, keep_s=1e-6)
    assert len(pipe.memory) == 0 and VETO_REMEMBERED not in out.vetoes
    assert out.fall_go and not out.floor_seen_go and not out.classifier_traversable


def test_the_same_frame_with_no_history_stops(clf):
    _, out = _approach(clf, hole=False, steps=1)    # one frame 0.05 m back: its floor starts
    assert out.fall_go                               # ~0.5 m ahead: the blind zone unseen
    assert not out.floor_seen_go and not out.classifier_traversable and not out.traversable


def test_off_the_plane_rule_stops_it_whatever_was_seen(clf):
    _, out = _approach(clf, hole=False, fall=0.0)
    assert not out.fall_go and not out.floor_seen_go and not out.traversable


# -- the record itself -------------------------------------------------------------------------

def _seen_floor(mem: HazardMemory, upto_x: float = 0.6) -> None:
    """Frames every 0.05 m along +x up to ``upto_x``, each vouching 0.5-1.2 m ahead."""
    x = 0.0
    while x <= upto_x + 1e-9:
        mem.advance((x, 0.0, 0.0), x)
        mem.observe((x, 0.0, 0.0), x, Sighting(clear=(0.5, 1.2)))
        x += 0.05


def test_floor_seen_needs_every_cell_of_the_blind_zone():
    mem = HazardMemory()
    _seen_floor(mem)
    assert mem.floor_seen((0.6, 0.0, 0.0), 0.0, 0.55)
    # a pose whose blind zone reaches past what was seen (1.2 m ahead of x = 0.6 is 2.0)
    assert not mem.floor_seen((1.3, 0.0, 0.0), 0.0, 0.55)
    # turned to face ground beside the track: never seen from farther away
    assert not mem.floor_seen((0.6, 0.0, math.pi / 2), 0.0, 0.55)


def test_the_floor_share_is_what_floor_seen_counts_and_asking_it_changes_nothing():
    mem = HazardMemory()
    _seen_floor(mem)
    assert mem.floor_share((0.6, 0.0, 0.0), 0.0, 0.55) == 1.0
    # the stretch's end past what was seen (ground from x = 1.5 to 2.05; seen to 2.0)
    part = mem.floor_share((1.3, 0.0, 0.0), 0.0, 0.55)
    assert 0.6 < part < 1.0
    # turned in place to face ground beside the track: only its nearest row of cells lies
    # inside the old corridor's width (0.25 m; the camera's point is 0.2 m out)
    assert 0.0 < mem.floor_share((0.6, 0.0, math.pi / 2), 0.0, 0.55) < 0.1
    # a stretch with no cell in it
    assert mem.floor_share((0.6, 0.0, 0.0), 0.3, 0.2) == 0.0
    # turned back and forth for floor_keep_s: stale, so share 0, but only floor_seen forgets
    t = 1.0
    for k in range(int(mem.params.floor_keep_s / 0.5) + 2):
        t += 0.5
        mem.advance((0.6, 0.0, 0.01 * (k % 2)), t)
    held = len(mem._floor)
    assert mem.floor_share((0.6, 0.0, 0.0), 0.0, 0.55) == 0.0
    assert len(mem._floor) == held > 0
    assert not mem.floor_seen((0.6, 0.0, 0.0), 0.0, 0.55)
    assert len(mem._floor) < held


def test_missing_ground_seen_later_takes_its_cells_out():
    mem = HazardMemory()
    _seen_floor(mem)
    mem.observe((0.6, 0.0, 0.0), 0.6, Sighting(hazard=(0.3, 0.4)))
    assert not mem.floor_seen((0.6, 0.0, 0.0), 0.0, 0.55)


def test_a_restart_or_a_heading_set_forgets_the_floor():
    mem = HazardMemory()
    _seen_floor(mem)
    mem.advance((0.6, 0.0, 1.5), 0.7)              # a heading jump (> jump_rad)
    mem.advance((0.6, 0.0, 0.0), 0.8)
    assert not mem.floor_seen((0.6, 0.0, 0.0), 0.0, 0.55)
    mem = HazardMemory()
    _seen_floor(mem)
    mem.forget_floor()                             # robot/slip_recovery.py after SET_HEADING
    assert not mem.floor_seen((0.6, 0.0, 0.0), 0.0, 0.55)


def test_old_or_far_travelled_floor_expires():
    mem = HazardMemory()
    _seen_floor(mem)
    p = mem.params
    # standing still does not age it; moving for floor_keep_s does
    mem.advance((0.6, 0.0, 0.0), 100.0)
    assert mem.floor_seen((0.6, 0.0, 0.0), 0.0, 0.55)
    t = 100.0
    for k in range(int(p.floor_keep_s / 0.5) + 2):  # turning back and forth in place
        t += 0.5
        mem.advance((0.6, 0.0, 0.01 * (k % 2)), t)
    assert not mem.floor_seen((0.6, 0.0, 0.0), 0.0, 0.55)


def _drive(mem: HazardMemory, pose, steps: int = 13) -> None:
    """From (0, 0, 0) to ``pose`` in ``steps`` steps of 0.1 s (a jump would forget it all)."""
    for k in range(1, steps + 1):
        mem.advance(tuple(v * k / steps for v in pose), 0.1 * k)


def test_the_whole_views_floor_vouches_beside_the_track_but_not_past_missing_ground():
    half = math.radians(36.0)
    mem = HazardMemory()
    # at x = 0 looking along +x; 12 sectors all seen to 1.2 m from 0.5 m ahead
    mem.advance((0.0, 0.0, 0.0), 0.0)
    mem.observe_view((0.0, 0.0, 0.0), 0.5, [1.2] * 12, half)
    # driven 0.65 m on and turned 0.2 rad left: the blind zone ahead then reaches 0.36 m
    # left of the old track, beside the old corridor (0.25 m), inside the old view
    pose = (0.65, 0.0, 0.2)
    _drive(mem, pose)
    assert mem.floor_seen(pose, 0.0, 0.4)
    corridor = HazardMemory()                      # the corridor's clear stretch alone: not
    corridor.advance((0.0, 0.0, 0.0), 0.0)
    corridor.observe((0.0, 0.0, 0.0), 0.0, Sighting(clear=(0.5, 1.2)))
    _drive(corridor, pose)
    assert not corridor.floor_seen(pose, 0.0, 0.4)
    # the same, the left sectors cut at 0.6 m (missing ground seen there): not vouched
    mem = HazardMemory()
    mem.advance((0.0, 0.0, 0.0), 0.0)
    mem.observe_view((0.0, 0.0, 0.0), 0.5, [1.2] * 6 + [0.6] * 6, half)
    _drive(mem, pose)
    assert not mem.floor_seen(pose, 0.0, 0.4)


@pytest.mark.slow
def test_terrain_seed_21s_flank_drop_driven_at_in_sequence_the_floor_seen_fall_never_goes():
    """Seed 21's 14 poses before its old fall into the drop (tests/test_robot_terrain.py
    ``_FALL_21``: down a ridge's flank, the drop's corner at the corridor's side under the blind
    zone, 0.0-0.06 m ahead), now in sequence through the memory (true poses as odometry) after
    1 m of approach straight back along the first heading: the fall measured per sector freed
    the classifier on frame 0 judged alone (why ``rule_blind_fall_m`` is off); the approach
    saw the drop's corner as missing ground or not at all, never as floor, so no frame with
    the drop within the stop distance goes."""
    import math

    from test_robot_terrain import _FALL_21, _wheeled_robot_pipeline

    from robot.mission import pattern_from_config
    from robot.config import RobotConfig
    from robot.sim.body import Pose2D
    from robot.sim.world import SimWorld
    from robot.simulation import world_scene_for

    scene = world_scene_for("terrain", 21, pattern_from_config(RobotConfig(spacing=1.2, legs=4)))
    body, rig, pipe = _wheeled_robot_pipeline()
    assert pipe.veto_params.rule_seen_fall_m == FALL_M     # the robot's default
    x0, y0, h0 = _FALL_21[0]
    back = [(x0 - d * math.cos(h0), y0 - d * math.sin(h0), h0) for d in np.arange(1.0, 0, -0.04)]
    seen = []
    with SimWorld(scene, rig, rng=21) as w:
        pipe.drop_latched = False   # the loop had it clear: the drop was never edged
        for i, (x, y, yaw) in enumerate(back + list(_FALL_21)):
            pose = Pose2D(x, y, yaw)
            r = w.render_stereo(w.camera_pose(pose))
            out = pipe.process(Frame(r.left, r.right, i, 0.1 * i, 0.1 * i), fuse=False)
            pipe.remember(out, (x, y, yaw), 0.1 * i)
            hit = w.corridor(0.5, pose=pose)
            seen.append((i, hit.kind, hit.distance, out.fall_go, out.floor_seen_go,
                         out.traversable, out.why_not))
    near = [s for s in seen if s[2] is not None and s[2] < 0.5 + 0.02]
    assert len(near) >= len(_FALL_21), seen                 # the drop within the stop distance
    assert not any(s[4] for s in near), near                # the fall never taken near it
    # (a go with it 0.504 m ahead, frame 14, is the plane's classifier's: the gate's off the same)
    assert not any(s[5] for s in near if s[2] < 0.5), near  # no go with it nearer than 0.5 m
