"""The pipeline's geometric vetoes on the classifier's go."""

import numpy as np

from perception import disparity as fmt
from perception.calibration import StereoCalibration
from robot.pipeline import corridor_clearance

CAL = StereoCalibration(f=440.0, cx=320.0, cy=200.0, baseline=0.075, width=640, height=400)


def _disp_at(z_m: float) -> int:
    return int(round(CAL.f * CAL.baseline / z_m * fmt.DPP))


def test_corridor_clearance_sees_a_wall_on_the_path_not_beside_it():
    disp = np.full((400, 640), fmt.INVALID, np.int16)
    obstacle = np.zeros((400, 640), bool)
    disp[150:300, 300:340] = _disp_at(0.4)           # 40 px wide patch straight ahead at 0.4 m
    obstacle[150:300, 300:340] = True
    assert abs(corridor_clearance(disp, obstacle, CAL, 0.25) - 0.4) < 0.01
    side = np.zeros_like(obstacle)
    side[150:300, 0:40] = True                        # 0.4 m away but ~0.27 m to the left
    disp2 = np.where(side, _disp_at(0.4), fmt.INVALID).astype(np.int16)
    assert corridor_clearance(disp2, side, CAL, 0.25) == float("inf")


def test_corridor_clearance_ignores_speckle_and_needs_a_calibration():
    disp = np.full((400, 640), fmt.INVALID, np.int16)
    obstacle = np.zeros((400, 640), bool)
    disp[200:205, 318:322] = _disp_at(0.3)            # 20 pixels of noise
    obstacle[200:205, 318:322] = True
    assert corridor_clearance(disp, obstacle, CAL, 0.25) == float("inf")
    assert np.isnan(corridor_clearance(disp, obstacle, None, 0.25))


# -- vetoes in the label's geometry ------------------------------------------------------------

import math  # noqa: E402

import pytest  # noqa: E402

from perception.camera import Frame  # noqa: E402
from perception.terrain import DEFAULT_SPEC, TerrainAnalyzer  # noqa: E402
from perception.tools.scenes import Box, Pit, Scene, render_scene  # noqa: E402
from robot.pipeline import (  # noqa: E402
    VETO_NEGATIVE,
    VETO_OBSTACLE,
    PerceptionPipeline,
    VetoParams,
    frame_vetoes,
)

SIM_CAL = StereoCalibration(f=440.0, cx=320.0, cy=199.0, baseline=0.075, width=640, height=400)
MOUNT = VetoParams(mount_height_m=0.40, mount_pitch_deg=15.0)


def _scene_vetoes(params=VetoParams(), **things):
    sc = Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0, **things)
    r = render_scene(sc, noise_px=0.15, rng=1)
    t = TerrainAnalyzer(DEFAULT_SPEC, SIM_CAL, track=False).analyze(r.disp)
    return r, t, frame_vetoes(r.disp, t, SIM_CAL, params)


@pytest.mark.parametrize("front,stops", [(0.40, True), (0.46, True), (0.49, True),
                                         (0.51, True), (0.53, False), (0.60, False)])
def test_obstacle_veto_measures_along_the_ground_from_below_the_camera(front, stops):
    box = Box(x=(-0.1, 0.1), z=(front, front + 0.3), height=0.3)
    r, t, v = _scene_vetoes(boxes=(box,))
    assert (VETO_OBSTACLE in v.vetoes) == stops
    assert v.obstacle_m == pytest.approx(front, abs=0.015)
    # Depth along the optical axis of a camera pitched 15 degrees down reads the same box
    # farther than the label's distance (the old veto's measure).
    axis = corridor_clearance(r.disp, t.obstacle, SIM_CAL, 0.25)
    assert axis > v.obstacle_m + 0.005


def test_obstacle_beside_the_corridor_and_a_flat_floor_do_not_veto():
    for things in ({}, {"boxes": (Box(x=(0.3, 0.6), z=(0.4, 0.7), height=0.3),)}):
        _, t, v = _scene_vetoes(MOUNT, **things)
        assert t.ground and v.vetoes == ()


@pytest.mark.parametrize("near,stops", [(0.30, True), (0.45, True), (0.55, False), (0.70, False)])
def test_holes_and_drops_in_the_corridor_veto_with_the_mounting(near, stops):
    hole = Pit(x=(-0.3, 0.3), z=(near, near + 0.6), depth=0.4)
    drop = Pit(x=(-1.0, 1.0), z=(near, 6.0), depth=0.5)
    for pit in (hole, drop):
        _, _, v = _scene_vetoes(MOUNT, pits=(pit,))
        assert (VETO_NEGATIVE in v.vetoes) == stops, (pit, v)
        assert VETO_OBSTACLE not in v.vetoes
        # Missing ground is placed where the floor should have been seen: from the bottom
        # row's reach (0.486 m for this rig) or the hole's near edge, whichever is farther.
        assert v.negative_m == pytest.approx(max(near, 0.486), abs=0.02)


def test_a_drop_fills_the_view_with_the_lower_floor_so_only_the_mounting_sees_it():
    drop = Pit(x=(-1.0, 1.0), z=(0.3, 6.0), depth=0.5)
    _, t, v = _scene_vetoes(VetoParams(), pits=(drop,))
    h, _ = t.ground.camera_pose(SIM_CAL)
    assert h > 0.8  # the fitted floor is the lower one
    assert VETO_NEGATIVE not in v.vetoes  # documented limit without the mounting
    _, _, v = _scene_vetoes(MOUNT, pits=(drop,))
    assert VETO_NEGATIVE in v.vetoes


@pytest.mark.parametrize("tilt", [-14.0, -8.0, 8.0, 14.0])
def test_a_floor_tilted_within_the_slope_limit_from_the_robots_is_ground(tilt):
    # The robot at the foot of a slope (the plane meets its floor below the camera): the
    # fitted line differs from the mounting by far more than the pitch slack, and is ground.
    sc = Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0 + tilt)
    r = render_scene(sc, noise_px=0.15, rng=1)
    t = TerrainAnalyzer(DEFAULT_SPEC, SIM_CAL, track=False).analyze(r.disp)
    assert t.ground
    v = frame_vetoes(r.disp, t, SIM_CAL, MOUNT)
    assert v.vetoes == (), (tilt, v)
    # The same slope with a box on it still stops; so does a hole in it.
    box = Box(x=(-0.1, 0.1), z=(0.45, 0.75), height=0.3)
    sc = Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0 + tilt, boxes=(box,))
    r = render_scene(sc, noise_px=0.15, rng=1)
    t = TerrainAnalyzer(DEFAULT_SPEC, SIM_CAL, track=False).analyze(r.disp)
    assert VETO_OBSTACLE in frame_vetoes(r.disp, t, SIM_CAL, MOUNT).vetoes
    pit = Pit(x=(-0.3, 0.3), z=(0.45, 1.05), depth=0.3)
    sc = Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0 + tilt, pits=(pit,))
    r = render_scene(sc, noise_px=0.15, rng=1)
    t = TerrainAnalyzer(DEFAULT_SPEC, SIM_CAL, track=False).analyze(r.disp)
    assert frame_vetoes(r.disp, t, SIM_CAL, MOUNT).vetoes  # stops (how it names it may vary)


@pytest.mark.parametrize("tilt,veto", [(25.0, VETO_OBSTACLE), (-25.0, VETO_NEGATIVE)])
def test_a_floor_steeper_than_the_slope_limit_stops(tilt, veto):
    sc = Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0 + tilt)
    r = render_scene(sc, noise_px=0.15, rng=1)
    t = TerrainAnalyzer(DEFAULT_SPEC, SIM_CAL, track=False).analyze(r.disp)
    assert veto in frame_vetoes(r.disp, t, SIM_CAL, MOUNT).vetoes


class _AlwaysGo:
    def predict(self, features):
        from models.runtime import Prediction

        return Prediction("traversable", True, 1.0)


def test_pipeline_output_names_the_vetoes_and_keeps_its_interface():
    box = Box(x=(-0.1, 0.1), z=(0.45, 0.75), height=0.3)
    r = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0, boxes=(box,)),
                     noise_px=0.15, rng=1)
    pipe = PerceptionPipeline(SIM_CAL, _AlwaysGo(), DEFAULT_SPEC, fuse=False, vetoes=MOUNT)
    img = np.zeros((400, 640), np.uint8)
    out = pipe.process(Frame(img, img, 0, 0.0, 0.0, disparity=r.disp), fuse=False)
    assert out.classifier_traversable and not out.traversable
    assert out.vetoes == (VETO_OBSTACLE,)
    assert out.corridor_clear_m == pytest.approx(0.45, abs=0.015)
    clear = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0), rng=1)
    out = pipe.process(Frame(img, img, 1, 0.0, 0.0, disparity=clear.disp), fuse=False)
    assert out.traversable and out.vetoes == () and math.isinf(out.corridor_clear_m)
    # No calibration: only the vetoes that need no geometry are checked.
    out = PerceptionPipeline(None, _AlwaysGo(), DEFAULT_SPEC.__class__(), fuse=False).process(
        Frame(img, img, 2, 0.0, 0.0, disparity=r.disp), fuse=False)
    assert out.vetoes_checked == ("no-ground", "blind")


@pytest.mark.slow
def test_vetoes_on_rendered_sim_scenes():
    """A box at 0.46 m and a drop at 0.40 m in PyBullet, through our matcher: both stop; the
    same box at 0.62 m does not. A hole's far side is measured."""
    from robot.sim.rig import RigConfig
    from robot.sim.scene import HoleSpec, ObstacleSpec, SceneSpec
    from robot.sim.world import SimWorld

    rig = RigConfig(noise_sigma=1.0)
    cal = rig.calibration()
    pipe = PerceptionPipeline(cal, _AlwaysGo(), DEFAULT_SPEC, fuse=False,
                              vetoes=VetoParams(mount_height_m=rig.mount_height,
                                                mount_pitch_deg=rig.pitch_deg))

    def verdict(scene):
        with SimWorld(scene, rig, rng=np.random.default_rng(3)) as w:
            r = w.render_stereo(rng=np.random.default_rng(3))
        pipe.reset()
        return pipe.process(Frame(r.left, r.right, 0, 0.0, 0.0), fuse=False)

    def box(front):
        return SceneSpec(setting="outdoor", ground="gravel", obstacles=(
            ObstacleSpec("box", front + 0.15, 0.0, 0.0, (0.3, 0.4, 0.3), role="target"),))

    near = verdict(box(0.46))
    assert VETO_OBSTACLE in near.vetoes and near.corridor_clear_m == pytest.approx(0.46, abs=0.03)
    far = verdict(box(0.62))
    assert far.vetoes == () and far.corridor_clear_m == pytest.approx(0.62, abs=0.03)
    drop = verdict(SceneSpec(setting="outdoor", ground="grass",
                             holes=(HoleSpec(0.40, 60.0, -60.0, 60.0, 0.5, "drop"),)))
    assert VETO_NEGATIVE in drop.vetoes and math.isinf(drop.negative_far_m)
    # a hole 0.5 m long (the terrain worlds': 0.40-0.55 m): its far side where it is
    hole = verdict(SceneSpec(setting="outdoor", ground="dirt",
                             holes=(HoleSpec(0.45, 0.95, -0.3, 0.3, 0.25, "hole"),)))
    assert VETO_NEGATIVE in hole.vetoes and 0.945 <= hole.negative_far_m <= 1.1, hole
    # stairs down 1 m ahead (nested drops, as the stairs world builds them): no far side
    # (a fitted floor through the nosings must not make the lower steps floor again)
    stairs = verdict(SceneSpec(setting="outdoor", ground="dirt", holes=tuple(
        HoleSpec(1.0 + k * 0.3, 9.0, -3.5, 3.5, 0.15, "stairs") for k in range(5))))
    assert stairs.negative_clear_m < 1.0 and math.isinf(stairs.negative_far_m), stairs


class _AlwaysStop:
    def predict(self, features):
        from models.runtime import Prediction

        return Prediction("obstacle", False, -1.0)


def _through(pipe, disp):
    img = np.zeros((400, 640), np.uint8)
    return pipe.process(Frame(img, img, 0, 0.0, 0.0, disparity=disp), fuse=False)


@pytest.mark.parametrize("tilt", [-14.0, -8.0, 8.0, 14.0])
def test_on_a_slope_the_geometry_go_stands_in_for_a_classifier_stop_but_not_near_a_hazard(tilt):
    # The classifier never saw the ground tilted from the robot's floor (a climb's foot, a
    # crest): there the slope-aware vetoes' go stands in for its stop -- not on the first
    # frame of a fresh pipeline (latched), and never with a box or a hole on the slope.
    def disp_of(**things):
        sc = Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0 + tilt, **things)
        return render_scene(sc, noise_px=0.15, rng=1).disp

    pipe = PerceptionPipeline(SIM_CAL, _AlwaysStop(), DEFAULT_SPEC, fuse=False, vetoes=MOUNT)
    clear = disp_of()
    first = _through(pipe, clear)
    assert not first.traversable and not first.slope_go  # fresh: the drop latch is set
    out = _through(pipe, clear)
    assert out.traversable and out.slope_go and not out.classifier_traversable, tilt
    assert out.why_not == "classifier slope-go"
    box = Box(x=(-0.1, 0.1), z=(0.45, 0.75), height=0.3)
    out = _through(pipe, disp_of(boxes=(box,)))
    assert not out.traversable and not out.slope_go and VETO_OBSTACLE in out.vetoes
    _through(pipe, clear)
    out = _through(pipe, disp_of(pits=(Pit(x=(-0.3, 0.3), z=(0.45, 1.05), depth=0.3),)))
    assert not out.traversable and not out.slope_go and out.vetoes


def test_a_drops_lower_floor_is_no_slope_the_classifier_stop_stands():
    # A drop beyond the blind zone fills the view with a floor parallel to the robot's (and
    # a level floor is what the classifier was trained on): no geometry go stands in there.
    pipe = PerceptionPipeline(SIM_CAL, _AlwaysStop(), DEFAULT_SPEC, fuse=False, vetoes=MOUNT)
    flat = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0), rng=1).disp
    drop = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0,
                              pits=(Pit(x=(-1.0, 1.0), z=(0.6, 6.0), depth=0.5),)), rng=1).disp
    for disp in (flat, flat, drop, drop):
        out = _through(pipe, disp)
        assert not out.traversable and not out.slope_go
    # Nor is a floor tilted like a slope but far below the robot's (a pit's floor seen from
    # its rim, 0.8 m down: it would meet the robot's floor 2.6 m ahead).
    pit = render_scene(Scene(calibration=SIM_CAL, height_m=1.2, pitch_deg=32.0), rng=1).disp
    for disp in (flat, pit, pit):
        out = _through(pipe, disp)
    assert abs(frame_vetoes(pit, pipe.terrain.analyze(pit), SIM_CAL, MOUNT).tilt_deg - 17) < 1
    assert not out.slope_go and not out.traversable


def test_a_hole_seen_ahead_keeps_the_latch_when_the_line_jumps_to_its_floor():
    # Missing ground seen against the fitted floor nearer than the stop distance (a negative
    # veto) sets the drop latch (no edge needed: a hole's near side need not show a disparity
    # jump); when the robot is then at the hole and the fitted line fits its floor (parallel,
    # below), the missing ground is measured against the robot's floor alone ("ambiguous") and still vetoes.
    # No drop edge is ever seen here (as on seed 21's hole, approached on the ridge's flank).
    from dataclasses import replace

    params = replace(MOUNT, edge_jump=0.99)
    pipe = PerceptionPipeline(SIM_CAL, _AlwaysGo(), DEFAULT_SPEC, fuse=False, vetoes=params)

    def scene(near, far):
        return render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0,
                                  pits=(Pit(x=(-1.0, 1.0), z=(near, far), depth=0.3),)), rng=1).disp

    flat = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0), rng=1).disp
    at = scene(0.2, 6.0)
    _through(pipe, flat)
    assert not pipe.drop_latched
    probe = frame_vetoes(at, TerrainAnalyzer(DEFAULT_SPEC, SIM_CAL, track=False).analyze(at),
                         SIM_CAL, params, drop_latched=False)
    assert probe.ambiguous and probe.vetoes == ()  # unlatched, this frame alone would go
    ahead = _through(pipe, scene(0.75, 1.3))  # beyond the stop distance: no veto, no latch
    assert ahead.traversable and ahead.negative_clear_m == pytest.approx(0.75, abs=0.03)
    assert not pipe.drop_latched
    ahead = _through(pipe, scene(0.45, 1.0))  # a hole ahead, the line still on the floor
    assert not ahead.traversable and VETO_NEGATIVE in ahead.vetoes and pipe.drop_latched
    pipe.terrain.reset()
    out = _through(pipe, at)
    assert not out.traversable and VETO_NEGATIVE in out.vetoes


def test_a_fit_implying_a_pose_the_rig_cannot_have_is_judged_against_the_robots_floor():
    # Seed 9311 scene 160: on rough ground the line was fitted through the wrong surface, so
    # the camera reads 0.31 m high and pitched 5 degrees over its "floor" (the mounting: 0.40 m,
    # 15 degrees) -- a convex break 0.48 m ahead -- and a tall object 0.45 m ahead kept matches
    # only on its upper part, 0.35-0.46 m above the robot's floor. Rendered here: that floor, the
    # object on it, and its matches lower than 0.35 m above the robot's floor erased.
    from perception.ground_frame import GroundFrame

    box = Box(x=(-0.15, 0.15), z=(0.45, 0.75), height=0.6)
    sc = Scene(calibration=SIM_CAL, height_m=0.31, pitch_deg=5.0, boxes=(box,))
    r = render_scene(sc, noise_px=0.15, rng=1)
    t = TerrainAnalyzer(DEFAULT_SPEC, SIM_CAL, track=False).analyze(r.disp)
    robot = GroundFrame(SIM_CAL, 0.40, math.radians(15.0))
    rows, cols, fwd, lat, hgt = robot.of_map(r.disp, r.labels == 2)
    disp = r.disp.copy()
    disp[rows[hgt < 0.35], cols[hgt < 0.35]] = fmt.INVALID
    assert t.ground and (disp[r.labels == 2] > 0).sum() > 2000
    h, p = t.ground.camera_pose(SIM_CAL)
    assert h == pytest.approx(0.31, abs=0.02) and math.degrees(p) == pytest.approx(5.0, abs=1.0)
    # Against the fitted floor the points stand higher than max_height_m (a far wall's
    # mismatch, by that rule); against the robot's they are an object 0.45 m ahead.
    v = frame_vetoes(disp, t, SIM_CAL, MOUNT)
    assert VETO_OBSTACLE in v.vetoes and v.obstacle_m == pytest.approx(0.45, abs=0.04), v
    # The same convex break with nothing on it -- the view of a crest 0.48 m ahead -- passes.
    sc = Scene(calibration=SIM_CAL, height_m=0.31, pitch_deg=5.0)
    r = render_scene(sc, noise_px=0.15, rng=1)
    t = TerrainAnalyzer(DEFAULT_SPEC, SIM_CAL, track=False).analyze(r.disp)
    assert frame_vetoes(r.disp, t, SIM_CAL, MOUNT).vetoes == ()


@pytest.mark.parametrize("near,far,depth", [(0.45, 0.95, 0.25), (0.6, 1.1, 0.25),
                                            (0.5, 1.4, 0.4), (0.9, 1.5, 0.3)])
def test_the_far_side_of_a_hole_in_the_corridor_is_measured(near, far, depth):
    # For a detour that passes a hole along the leg: where the floor is seen again beyond it.
    # Measured from below the camera like negative_m; never short of the far edge (a pass
    # planned on it would end over the hole), at most one 5 cm step and a bit beyond it.
    _, _, v = _scene_vetoes(MOUNT, pits=(Pit(x=(-0.3, 0.3), z=(near, far), depth=depth),))
    assert v.negative_m == pytest.approx(max(near, 0.486), abs=0.035)  # 0.871 for 0.9
    assert far - 0.005 <= v.negative_far_m <= far + 0.08, v


def test_a_drop_has_no_far_side_and_clear_ground_no_extent():
    _, _, v = _scene_vetoes(MOUNT, pits=(Pit(x=(-1.0, 1.0), z=(0.4, 6.0), depth=0.5),))
    assert VETO_NEGATIVE in v.vetoes and math.isinf(v.negative_far_m)
    # a pit wider than the corridor but 4 m long: its far side is beyond what is looked for
    _, _, v = _scene_vetoes(MOUNT, pits=(Pit(x=(-1.0, 1.0), z=(0.6, 4.6), depth=0.3),))
    assert math.isinf(v.negative_far_m)
    _, _, v = _scene_vetoes(MOUNT)
    assert math.isinf(v.negative_m) and math.isnan(v.negative_far_m)
    # a hole beside the corridor is no missing ground in it
    _, _, v = _scene_vetoes(MOUNT, pits=(Pit(x=(0.4, 0.9), z=(0.5, 1.0), depth=0.3),))
    assert math.isinf(v.negative_m) and math.isnan(v.negative_far_m)


def test_pipeline_output_carries_the_far_side_of_the_missing_ground():
    pipe = PerceptionPipeline(SIM_CAL, _AlwaysGo(), DEFAULT_SPEC, fuse=False, vetoes=MOUNT)
    hole = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0,
                              pits=(Pit(x=(-0.3, 0.3), z=(0.6, 1.1), depth=0.25),)), rng=1).disp
    out = _through(pipe, hole)
    assert out.negative_clear_m == pytest.approx(0.6, abs=0.03)
    assert 1.095 <= out.negative_far_m <= 1.18
    flat = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0), rng=1).disp
    assert math.isnan(_through(pipe, flat).negative_far_m)


def test_the_drop_latch_is_set_by_an_edge_about_to_go_under_the_blind_zone_not_a_far_one():
    # An edge 0.9 m ahead is what the occlusion behind a crest looks like from its upslope
    # (it stays there as the robot climbs): it does not latch. A ledge's edge comes nearer:
    # seen within 0.65 m it latches, and the lower floor then filling the view (the edge under
    # the blind zone, the fitted line on the lower floor: "ambiguous") still stops.
    pipe = PerceptionPipeline(SIM_CAL, _AlwaysGo(), DEFAULT_SPEC, fuse=False, vetoes=MOUNT)

    def ledge(near):
        return render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0,
                                  pits=(Pit(x=(-1.0, 1.0), z=(near, 6.0), depth=0.3),)), rng=1).disp

    flat = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0), rng=1).disp
    _through(pipe, flat)
    assert not pipe.drop_latched
    far = _through(pipe, ledge(0.9))
    assert far.traversable and 0.85 < far.negative_clear_m < 0.95 and not pipe.drop_latched
    pipe.terrain.reset()
    under = _through(pipe, ledge(0.2))
    assert under.traversable  # unlatched, the ambiguous missing ground alone does not stop
    for near in (0.9, 0.75, 0.6):
        pipe.terrain.reset()
        out = _through(pipe, ledge(near))
    assert pipe.drop_latched and out.traversable  # 0.6 m: latched, not yet a veto
    for near in (0.45, 0.3, 0.2):
        pipe.terrain.reset()
        out = _through(pipe, ledge(near))
        assert not out.traversable and VETO_NEGATIVE in out.vetoes, near


def test_a_drop_remembered_on_odometry_vetoes_facing_it_and_not_turned_away():
    # The seed-23 fall's rule: a drop seen ahead, the robot nearer (its edge under the blind
    # zone) and turned away and back. Whatever the frames then say -- here a level floor, as
    # a cleared latch and a slope go did -- the drop remembered on odometry vetoes while the
    # corridor points at it, and not once the corridor points away.
    from robot.pipeline import VETO_REMEMBERED

    pipe = PerceptionPipeline(SIM_CAL, _AlwaysGo(), DEFAULT_SPEC, fuse=False, vetoes=MOUNT)
    flat = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0), rng=1).disp
    drop = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0,
                              pits=(Pit(x=(-1.0, 1.0), z=(0.55, 6.0), depth=0.5),)), rng=1).disp
    poses = ([(flat, (0.0, 0.0, 0.0)), (drop, (0.0, 0.0, 0.0)), (flat, (0.12, 0.0, 0.0))]
             + [(flat, (0.12, 0.0, 0.1 * k)) for k in range(1, 16)]      # turn away, 1.5 rad
             + [(flat, (0.12, 0.0, 0.1 * k)) for k in range(14, -1, -1)])  # and back
    seen = []
    for t, (disp, pose) in enumerate(poses):
        out = pipe.remember(_through(pipe, disp), pose, 0.1 * t)
        seen.append((pose[2], out.traversable, out.vetoes))
    assert seen[0][1] and seen[0][2] == ()                 # nothing seen, nothing remembered
    assert seen[1][1] and seen[1][2] == (), seen  # seen at 0.55 m: neither vetoes yet
    assert VETO_NEGATIVE not in seen[2][2] and seen[2][2] == (VETO_REMEMBERED,), seen
    turned = [(h, go) for h, go, _ in seen[3:18]]
    assert all(go for h, go in turned if h >= 1.0), turned     # turned away: free to drive
    back = [(h, go, v) for h, go, v in seen[18:]]
    assert all(not go and v == (VETO_REMEMBERED,) for h, go, v in back if h <= 0.3), back
    assert out.why_not == "remembered-negative"
    pipe.reset()
    assert len(pipe.memory) == 0


def test_a_remembered_drop_holds_the_slope_go():
    # The slope go (a classifier stop overruled on a slope) never fires while a drop is
    # remembered within the blind zone's reach; the classifier's stop then stands.
    pipe = PerceptionPipeline(SIM_CAL, _AlwaysStop(), DEFAULT_SPEC, fuse=False, vetoes=MOUNT)
    slope = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0 - 8.0),
                         noise_px=0.15, rng=1).disp
    for t in range(2):
        out = pipe.remember(_through(pipe, slope), (0.0, 0.0, 0.0), 0.1 * t)
    assert out.traversable and out.slope_go and math.isinf(out.remembered_m)
    from robot.hazard_memory import Sighting

    # laid 0.62 m to the side: beside the corridor, within the blind zone's reach of the band
    pipe.memory.observe((0.0, -0.62, 0.0), 0.2, Sighting((0.45, 0.9), None))
    out = pipe.remember(_through(pipe, slope), (0.0, 0.0, 0.0), 0.3)
    assert not out.traversable and not out.slope_go and out.slope_go_held and out.vetoes == ()
    assert out.why_not == "classifier slope-go-held"


def test_a_drop_remembered_past_the_stop_distance_holds_the_slope_go_to_the_latchs_reach():
    # What a frame saw of a hole met at its corner lies past the stop distance while the corner
    # is under the blind zone (seed 21: cells 0.53-0.70 m ahead, the hole 0.0-0.1 m): no
    # remembered veto, but no slope go either, out to the drop latch's reach (0.5 + 0.4 m).
    from robot.hazard_memory import Sighting

    slope = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0 - 8.0),
                         noise_px=0.15, rng=1).disp
    seen = []
    for near in (0.70, 0.84, 0.95, 1.3):
        pipe = PerceptionPipeline(SIM_CAL, _AlwaysStop(), DEFAULT_SPEC, fuse=False, vetoes=MOUNT)
        assert pipe.memory.params.hold_reach_m == pytest.approx(
            MOUNT.stop_distance_m + MOUNT.edge_latch_m)
        for t in range(2):   # a fresh pipeline starts latched: the second frame's slope go
            out = pipe.remember(_through(pipe, slope), (0.0, 0.0, 0.0), 0.1 * t)
        assert out.slope_go and out.traversable
        # laid 0.62 m to the side (within the band, out of the corridor the floor seen clears)
        pipe.memory.observe((0.0, -0.62, 0.0), 0.2, Sighting((near, near + 0.1), None))
        out = pipe.remember(_through(pipe, slope), (0.0, 0.0, 0.0), 0.3)
        seen.append((near, out.remembered_m, out.vetoes, out.slope_go_held, out.traversable))
    assert all(s[2] == () for s in seen), seen
    assert [s[3] for s in seen] == [True, True, False, False], seen
    assert [s[4] for s in seen] == [False, False, True, True], seen


def _ridge_disp(past_m: float, height_m: float = 0.2, sigma_m: float = 0.52) -> np.ndarray:
    """The robot ``past_m`` beyond a ridge's crest line (< 0: before it, on its flank), seen
    straight across it: the ground ``height_m * (exp(-(x + past)^2 / 2 s^2) - exp(-past^2 /
    2 s^2))`` above the robot's floor at ``x`` ahead (the mission worlds' ridges: 0.2 m high,
    sigma 0.52-0.60 m), each image row's ray cast onto it, 0.15 px noise; no roll."""
    c, p, h = SIM_CAL, math.radians(15.0), 0.40
    t = np.tan(p + np.arctan((np.arange(400) - c.cy) / c.f))
    xs = np.linspace(0.01, 30.0, 30000)
    g = height_m * (np.exp(-(xs + past_m) ** 2 / (2 * sigma_m ** 2))
                    - math.exp(-past_m ** 2 / (2 * sigma_m ** 2)))
    d = np.full(400, np.nan)
    for i in np.flatnonzero(t > 0):
        under = -xs * t[i] <= g - h
        if under.any():
            x = xs[np.argmax(under)]
            d[i] = c.f * c.baseline / (x * (math.cos(p) + t[i] * math.sin(p)))
    dd = d[:, None] + np.random.default_rng(1).normal(0.0, 0.15, (400, 640))
    return np.where(np.isfinite(dd) & (dd > 0), np.round(dd * fmt.DPP), fmt.INVALID).astype(fmt.DTYPE)


@pytest.mark.parametrize("past", [-0.3, -0.15, 0.0])
def test_on_a_ridge_top_the_ground_rounding_off_is_no_drop_and_the_geometry_go_stands_in(past):
    from dataclasses import replace

    # Near a ridge's crest the ground falls away from the robot's floor 9-15 cm at the blind
    # zone's edge (0.49 m) and on: the classifier (its missing-floor rule: mount-frame missing
    # floor nearer than 0.5 m) stops there, on every ridge of seed 21, and the fitted floor is
    # tilted under 5 degrees, so the slope go did not stand in. The vetoes call that missing
    # ground ambiguous; shallow and off the fitted floor (the field beyond lies deeper), it
    # is a crest's and the geometry's go stands in -- unless latched, or a box stands there.
    crest = replace(MOUNT, slope_go_crest=True)  # opt-in (VetoParams.slope_go_crest)
    ridge = _ridge_disp(past)
    plain = PerceptionPipeline(SIM_CAL, _AlwaysStop(), DEFAULT_SPEC, fuse=False, vetoes=MOUNT)
    plain.drop_latched = False
    assert not [_through(plain, ridge) for _ in range(2)][-1].traversable  # the default
    pipe = PerceptionPipeline(SIM_CAL, _AlwaysStop(), DEFAULT_SPEC, fuse=False, vetoes=crest)
    assert not _through(pipe, ridge).traversable  # fresh: latched
    pipe.drop_latched = False  # arrived over continuous ground
    out = _through(pipe, ridge)
    assert out.negative_clear_m < 0.9  # the ground past the crest is missing, near
    assert out.traversable and out.slope_go and out.why_not == "classifier slope-go", past
    v = frame_vetoes(ridge, pipe.terrain.analyze(ridge), SIM_CAL, crest, drop_latched=False)
    assert v.ambiguous and abs(v.tilt_deg) < 5.0 and v.slope_go
    pipe.drop_latched = True
    assert not _through(pipe, ridge).traversable


@pytest.mark.parametrize("depth", [0.08, 0.10, 0.14, 0.30])
@pytest.mark.parametrize("near", [0.30, 0.45])
def test_a_drop_under_the_blind_zone_is_no_crest_whatever_its_depth(depth, near):
    # A drop whose edge is already under the blind zone (0.49 m) with the latch clear (a turn
    # in place that faced it): its nearest missing ground lies on the lower floor the line
    # fits, so it never reads as a crest rounding off -- shallow or deep, the classifier's
    # stop stands (and the latch, the memory and the edge catch it when driven at).
    drop = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=15.0, pits=(
        Pit(x=(-1.0, 1.0), z=(near, 6.0), depth=depth),)), noise_px=0.15, rng=1).disp
    from dataclasses import replace

    crest = replace(MOUNT, slope_go_crest=True, slope_go_edge_m=0.65)
    pipe = PerceptionPipeline(SIM_CAL, _AlwaysStop(), DEFAULT_SPEC, fuse=False, vetoes=crest)
    pipe.drop_latched = False
    for _ in range(3):
        out = _through(pipe, drop)
        assert not out.traversable and not out.slope_go, (depth, near, out.why_not)


def test_tracked_features_measure_the_models_mount_block_against_the_tracked_floor():
    """``VetoParams.tracked_features`` (opt-in): where the vetoes track a fitted slope (here
    ground falling away 7 degrees from the wheels' plane, as past a crest: camera 8 degrees over
    it against a 15 degree mounting), the model's mount-frame block is measured against that
    floor instead of the wheels' plane. Off (the default), the shipped model's rule stops on
    it (decision -1: the ground below the wheels' plane reads as missing from the first rows;
    measured against the wheels' plane, ``rule_blind_fall_m`` 0, tests/test_model_input.py
    has the default); on, the same frame goes. The classifier's input is the terrain stage's
    features otherwise."""
    from models.rule import RULE_CAP
    from models.runtime import TraversabilityClassifier
    from perception.terrain.features import floor_nearest
    from robot.config import shipped_model_path

    clf = TraversabilityClassifier.load(shipped_model_path(), expected_spec=DEFAULT_SPEC)
    disp = render_scene(Scene(calibration=SIM_CAL, height_m=0.40, pitch_deg=8.0), noise_px=0.15,
                        rng=1).disp
    outs, seen = {}, {}
    for on in (False, True):
        pipe = PerceptionPipeline(SIM_CAL, clf, DEFAULT_SPEC, fuse=False, vetoes=VetoParams(
            mount_height_m=0.40, mount_pitch_deg=15.0, tracked_features=on, rule_blind_fall_m=0.0))
        predict = pipe.classifier.predict
        pipe.classifier = type("Spy", (), {"predict": lambda self, f, p=predict, on=on: (
            seen.__setitem__(on, np.array(f)), p(f))[1]})()
        outs[on] = pipe.process(Frame(disp, disp, 0, 0.0, 0.0, disparity=disp), fuse=False)
    off, on = outs[False], outs[True]
    assert off.decision == RULE_CAP and not off.traversable and off.why_not == "classifier"
    assert on.traversable and on.decision > clf.info.decision_threshold and on.vetoes == ()
    assert np.array_equal(seen[False], off.terrain.features)
    veto = frame_vetoes(disp, on.terrain, SIM_CAL, VetoParams(mount_height_m=0.40,
                                                              mount_pitch_deg=15.0))
    assert veto.tracked is not None and veto.tilt_deg == pytest.approx(-7.0, abs=0.5)
    block = slice(*DEFAULT_SPEC.blocks()["mount_nearest"])
    assert np.array_equal(seen[True][block], floor_nearest(disp, veto.tracked.pieces(), DEFAULT_SPEC))
    keep = np.ones(DEFAULT_SPEC.n_features, bool)
    keep[block] = False
    assert np.array_equal(seen[True][keep], off.terrain.features[keep])
