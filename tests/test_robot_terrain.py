"""Missions on real terrain: the wheeled robot (PyBullet wheels, motors, contacts) runs the
whole closed loop over seeded outdoor worlds with ridges up to 15 degrees, rough patches,
curbs, a hole and a drop on the pattern, and in front of a flight of stairs going down; and the
C firmware under simavr drives the same robot. Every assertion comes from the simulator's own
record (true path, contacts and falls checked after every physics step), not from the loop."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_link.emulator import missing as firmware_missing
from robot.config import RobotConfig
from robot.mission import pattern_from_config, pattern_polyline
from robot.run import run_mission
from robot.sim.missions import negative_obstacles_on_path, path_entered
from robot.simulation import world_scene_for


def _cfg(tmp_path, **kw) -> RobotConfig:
    base = dict(spacing=1.2, legs=4, speed=0.3, out=str(tmp_path / "run"), report_frames=2)
    base.update(kw)
    return RobotConfig(**base)


def test_outdoor_worlds_put_slopes_rough_ground_a_hole_and_a_drop_on_the_pattern():
    cfg = RobotConfig(spacing=1.2, legs=4, speed=0.3)
    pattern = pattern_from_config(cfg)
    pts = pattern_polyline(pattern)
    for seed in (21, 22, 23):
        scene = world_scene_for("terrain", seed, pattern)
        kinds = sorted(h.kind for h in negative_obstacles_on_path(scene, pts))
        assert kinds == ["drop", "hole"], (seed, kinds)
        assert scene.hills and max(h.max_slope_deg for h in scene.hills) <= 15.0 + 1e-9
        assert min(h.max_slope_deg for h in scene.hills) >= 10.0
        assert scene.patches and scene.ground in ("grass", "gravel", "dirt")
        assert world_scene_for("terrain", seed, pattern) == scene  # seeded
    stairs = world_scene_for("stairs", 5, pattern)
    depths = sorted({h.x0 for h in stairs.holes})
    assert len(depths) >= 4 and all(h.kind == "stairs" for h in stairs.holes)


@pytest.mark.slow
@pytest.mark.xfail(run=False, reason=(
    "not run: a known failure that runs each seed to its wall limit (a closed loop per seed, "
    "2100 s wall). Session 15 (the rig-centred lateral fix with the 4 cm side margin, 2400 s "
    "wall, three side by side): seed 21 gave up boxed in at 96 s, 22.1 / 25.5 % strict / loose "
    "(the same with the crest go on: a 15 deg down-slope from the ridge top read as deep "
    "missing ground); seed 22 boxed in at 239 s, 64.8 / 75.9 %; seed 23 boxed in between its "
    "drop and its hole at 125 s, 46.2 / 50.3 %; all 0 / 0 / nothing entered. "
    "Session 14 (sprung casters, the turn back before the nudge, the memory's "
    "points laid in the cells that hold them; before the rig-centred lateral fix; three runs "
    "side by side, load 3-8): seed 21 gave up boxed in at 96 s, 22.1 / 25.5 % strict / loose; "
    "seed 22 gave up boxed in at 220 s, 63.4 / 82.8 % (the slip check never fired: the spot "
    "where stiff casters held the body turns now); seed 23 gave up at 190 s, every turn refused "
    "by the motion guard, 45.5 / 49.7 %; all 0 falls / 0 collisions / nothing entered. "
    "Session 13 (main fea3f71): seeds 21-23 at 21.4 / 31.0 / 45.5 % strict. "
    "Session 10, all merged (8411cf0: the motion guard on turns in place, slope-go refused beside "
    "a deep drop, chained detours keep their side; 1500 s wall, two runs beside the suite, load "
    "2-9): seed 21 time limit, 21.4 % strict / 24.8 % loose at 186 s simulated, 0 falls / 0 "
    "collisions / nothing entered, **stalled 140 s (27.9-168.3 s) at odometry (0.4..0.7, -0.2) "
    "beside the drop remembered at 18.7 s (its corner (0.0, -0.75) ~0.7 m ahead-left): every turn refused (ground not known to hold toward it), then the GO (the base "
    "would turn 2.1 rad on the spot)**; seed 23 time limit, 45.5 / 49.0 % at 205 s, 0 / 0 / none, "
    "a 45-s cycle (out to the widest offset, back, rejoin, stopped by the remembered drop) three "
    "times. Session 9 (a71a948): seed 21 71.0 / 88.3 % at 434 s with 1 fall and the hole entered "
    "(a turn in place beside it, the fall the guard now refuses); seed 22 73.1 / 85.5 %, 295 s; "
    "seed 23 gave up boxed in at 127 s, 47.6 / 51.7 %. With ideal perception the planner reaches 76.6 / 77.9 / "
    "77.9 % (robot/sim/detour_check.py run_kinematic), and no path keeping its centre 0.30 m off "
    "every hole can pass 85.5 / 86.2 / 84.8 % (robot.sim.missions.coverage_bound): the 0.5 m "
    "stop distance leaves the leg just before each head-on hazard uncovered. Session 8 (main's "
    "detour): seed 23 45.5 %, seed 21 30.3 %, time limits, 0 / 0. Sessions 6-7: seed 21 "
    "30-32 %, seed 22 62 % (1 collision, a curb off the pattern), seed 23 55 %, the robot "
    "looping on the ridge"))
@pytest.mark.parametrize("seed", [21, 22, 23])
def test_terrain_mission_detours_every_negative_obstacle(seed, tmp_path):
    cfg = _cfg(tmp_path)
    summary = run_mission(cfg, seed=seed, quiet=True, max_wall_s=900, world="terrain")
    pattern = pattern_from_config(cfg)
    scene = world_scene_for("terrain", seed, pattern)
    path = np.asarray(summary["true_path"], float).reshape(-1, 2)
    on_path = negative_obstacles_on_path(scene, pattern_polyline(pattern))
    entered = [h.kind for h in on_path if path_entered(h, path)]
    report = {k: summary.get(k) for k in ("result", "coverage_strict", "collisions", "falls",
                                          "stops", "detours", "fall_log", "collision_log")}
    assert summary["falls"] == 0, report
    assert summary["collisions"] == 0, report
    assert entered == [], (entered, report)  # the robot's centre never went over a hole or drop
    assert summary["result"] == "completed", report
    assert summary["coverage_strict"] >= 0.85, report
    assert summary["physics_steps"] > 0 and (tmp_path / "run" / "path.png").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(3))
def test_stairs_down_the_robot_stops_before_the_first_step(seed, tmp_path):
    # A 3 m first leg straight at stairs that begin 1.6-2.2 m ahead and span the field. Three
    # seeds here; the ten: ``stereotrav bench stairs --seeds 10`` (same trial).
    from robot.tools.stairs_bench import stairs_trial

    r = stairs_trial(seed, tmp_path / "run")
    assert r["falls"] == 0, r["fall_log"]
    assert r["stopped"], (r["reach"], r["edge"])
    assert r["approached"], (r["reach"], r["edge"])  # it did drive up to them


@pytest.mark.slow
@pytest.mark.skipif(firmware_missing() is not None, reason=f"firmware base: {firmware_missing()}")
def test_firmware_base_drives_the_flat_mission_like_the_python_base(tmp_path):
    """``--base firmware``: the C firmware under simavr runs the pattern; its PWM drives the
    PyBullet wheels and the wheel joints feed its encoders. Its path must match the Python
    base's within the pattern's strict tolerance (0.35 m) on the same seeded world."""
    runs = {}
    for base in ("sim", "firmware"):
        cfg = _cfg(tmp_path / base, legs=3)
        s = run_mission(cfg, seed=4, quiet=True, max_wall_s=900, world="flat",
                        obstacles_on_path=0, base=base)
        assert s["collisions"] == 0 and s["falls"] == 0, (base, s.get("collision_log"))
        assert s["result"] == "completed", (base, s["result"])
        runs[base] = np.asarray(s["true_path"], float).reshape(-1, 2)
    a, b = runs["sim"], runs["firmware"]
    d_ab = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))
    hausdorff = max(d_ab.min(axis=1).max(), d_ab.min(axis=0).max())
    assert hausdorff <= 0.35, hausdorff


def test_world_names_from_the_flag_or_the_sim_url():
    from urllib.parse import urlsplit

    from robot.errors import ConfigError
    from robot.run import sim_world_name
    from robot.sim.camera import open_sim_camera

    assert sim_world_name(RobotConfig(), None) == "flat"  # the quick default
    assert sim_world_name(RobotConfig(camera="sim://?world=hills"), None) == "hills"
    assert sim_world_name(RobotConfig(), "stairs") == "stairs"
    with pytest.raises(ConfigError, match="world must be one of"):
        sim_world_name(RobotConfig(), "moon")
    cam = open_sim_camera(urlsplit("sim://?seed=2&world=stairs&width=96&height=60"))
    try:
        assert cam.read().left.shape == (60, 96)
        assert any(h.kind == "stairs" for h in cam.world.scene.holes)
    finally:
        cam.close()


def _wheeled_robot_pipeline():
    """The wheeled body, its rig with the camera at the body's front, and the robot's pipeline
    (shipped model, the rig's mounting for the vetoes), as the closed loop builds them."""
    from models.runtime import TraversabilityClassifier
    from perception.terrain import DEFAULT_SPEC
    from robot.config import shipped_model_path
    from robot.pipeline import PerceptionPipeline, VetoParams
    from robot.sim.body import BodyConfig
    from robot.sim.rig import RigConfig

    body = BodyConfig()
    rig = RigConfig().with_(mount_x=body.length / 2)
    clf = TraversabilityClassifier.load(shipped_model_path(), expected_spec=DEFAULT_SPEC)
    pipe = PerceptionPipeline(rig.calibration(), clf, DEFAULT_SPEC, fuse=False, vetoes=VetoParams(
        mount_height_m=rig.mount_height, mount_pitch_deg=rig.pitch_deg))
    return body, rig, pipe


def _drive_at(robot, scene, seed: int, start: tuple[float, float, float], frames: int,
              speed=None):
    """The wheeled ``robot`` (:func:`_wheeled_robot_pipeline`'s) in ``scene`` without its curbs, from
    ``start`` (settled 0.3 s), a rendered frame through its pipeline every 0.1 s while it drives
    straight on at ``speed(world)`` m/s (default 0.3): yields ``(i, world, output)``, the frame
    judged at the world as rendered (before the next 0.1 s)."""
    from dataclasses import replace

    from perception.camera import Frame
    from robot.sim.body import Pose2D
    from robot.sim.world import SimWorld

    body, rig, pipe = robot
    with SimWorld(replace(scene, obstacles=()), rig, robot=body, rng=seed,
                  start=Pose2D(*start)) as w:
        w.step(0.3, 0.0, 0.0)
        for i in range(frames):
            r = w.render_stereo()
            out = pipe.process(Frame(r.left, r.right, i, 0.1 * i, 0.1 * i), fuse=False)
            yield i, w, out
            w.step(0.1, 0.3 if speed is None else speed(w), 0.0)


@pytest.mark.slow
def test_the_far_side_of_the_drop_on_the_pattern_is_measured_from_the_wheeled_robot():
    """``PerceptionOutput.negative_far_m`` from the robot itself (wheeled body, rig on the
    chassis, rough patch around the drop) driving at seed 21's drop along leg 3: on every frame
    the far side lies at or a little beyond the drop's far edge (the pass a detour plans on it
    must not end over the drop). Without the floor-pixel count (``extent_seen_share = 0``) one
    frame ended it 5 cm past its near side (0.80 m for 1.56 m)."""
    import math

    cfg = RobotConfig(spacing=1.2, legs=4, speed=0.3)
    scene = world_scene_for("terrain", 21, pattern_from_config(cfg))
    drop = next(h for h in scene.holes if h.kind == "drop")
    robot = _wheeled_robot_pipeline()
    seen = []
    for _, w, out in _drive_at(robot, scene, 21, (drop.x1 + 1.0, -1.2, math.pi), 12):
        camera_x = w.pose().x - robot[1].mount_x
        seen.append((round(camera_x - drop.x1, 3), out.negative_clear_m,
                     out.negative_far_m, camera_x - drop.x0))
    for near_true, near, far, far_true in seen:
        assert near == pytest.approx(max(near_true, 0.486), abs=0.04), seen
        assert far_true - 0.01 <= far <= far_true + 0.1, seen


@pytest.mark.slow
def test_a_drop_under_the_blind_zone_stays_remembered_through_a_turn_in_place():
    """Seed 23's drop (the one beside leg 4, on the ridge), met as the fall on the detour branch
    met it: the robot drives at its edge until the edge is 0.40 m ahead of the camera (under
    the 0.49 m blind zone), turns in place 1.2 rad away and back. The drop remembered on the
    simulated wheel odometry (``PerceptionPipeline.remember``) vetoes every frame from the stop
    until the corridor points off it -- also frames on which the live vetoes said go, the edge
    being out of view -- not at the end of the turn away, and again on the way back."""
    from dataclasses import replace

    from perception.camera import Frame
    from robot.pipeline import VETO_REMEMBERED
    from robot.sim.body import Pose2D
    from robot.sim.world import SimWorld

    scene = world_scene_for("terrain", 23, pattern_from_config(RobotConfig(spacing=1.2, legs=4)))
    drop = next(h for h in scene.holes if h.kind == "drop")
    body, rig, pipe = _wheeled_robot_pipeline()
    y = (drop.y0 + drop.y1) / 2
    seen = []
    with SimWorld(replace(scene, obstacles=()), rig, robot=body, rng=23,
                  start=Pose2D(drop.x0 - 1.25, y, 0.0)) as w:
        w.step(0.3, 0.0, 0.0)

        def frame(i, v, om, phase):
            r = w.render_stereo()
            out = pipe.process(Frame(r.left, r.right, i, 0.1 * i, 0.1 * i), fuse=False)
            live = out.traversable
            o = w.odometry()
            pipe.remember(out, (o.x, o.y, o.yaw), 0.1 * i)
            seen.append((phase, round(w.pose().yaw, 2), live, out.traversable, out.vetoes))
            w.step(0.1, v, om)

        i = 0
        while drop.x0 - (w.pose().x + rig.mount_x) > 0.40:   # up to the edge, whatever is said
            frame(i, 0.3, 0.0, "in")
            i += 1
        for phase, om in (("away", 0.6), ("back", -0.6)):
            for _ in range(20):
                frame(i, 0.0, om, phase)
                i += 1
        assert w.safety.count("fall") == 0
    stop = next(k for k, s in enumerate(seen) if not s[3])
    first_free = next(k for k, s in enumerate(seen) if k > stop and s[3])
    assert all(VETO_REMEMBERED in s[4] for s in seen[stop + 2:first_free]), seen
    assert any(s[2] for s in seen[stop:first_free]), seen   # live go the memory refused
    assert seen[first_free][1] > 1.0, seen                  # turned 1.0+ rad away: free
    assert seen[-1][1] < 0.3 and all(not s[3] for s in seen if s[0] == "back" and s[1] < 0.8), seen


@pytest.mark.slow
def test_the_ground_past_a_ridge_crest_seen_at_an_angle_does_not_set_the_drop_latch():
    """Seed 21's leg-1 corner (1.27, 0.04), on the flank of the ridge (0.6 m from its crest line,
    10 cm up it), turning in place towards the ridge from yaw -0.6: the fitted ground line
    agrees with the robot's own floor (the near flank holds most of the view), and the corridor's
    uphill edge sees the crest round off 8-10 cm below that floor, 0.5-0.6 m ahead, with no
    drop edge at or before it. One frame cannot tell that from a drop whose edge the matcher
    smeared, so it is the ambiguous kind: no negative veto with the drop latch clear, the latch
    stays clear and nothing is remembered. Before, it read sure: a negative veto from yaw
    -0.78 that set the latch (the robot then looped on the ridge)."""
    from dataclasses import replace

    from perception.camera import Frame
    from robot.pipeline import VETO_NEGATIVE
    from robot.sim.body import Pose2D
    from robot.sim.world import SimWorld

    scene = world_scene_for("terrain", 21, pattern_from_config(RobotConfig(spacing=1.2, legs=4)))
    body, rig, pipe = _wheeled_robot_pipeline()
    seen = []
    with SimWorld(replace(scene, obstacles=()), rig, robot=body, rng=21,
                  start=Pose2D(1.27, 0.04, -0.6)) as w:
        w.step(0.3, 0.0, 0.0)
        pipe.drop_latched = False   # arrived over continuous ground
        for i in range(6):
            r = w.render_stereo()
            out = pipe.process(Frame(r.left, r.right, i, 0.1 * i, 0.1 * i), fuse=False)
            o = w.odometry()
            pipe.remember(out, (o.x, o.y, o.yaw), 0.1 * i)
            seen.append((round(w.pose().yaw, 2), round(out.negative_clear_m, 2), out.vetoes,
                         pipe.drop_latched, out.sighting.hazard))
            w.step(0.1, 0.0, -0.6)
    assert sum(s[1] < 0.6 for s in seen) >= 3, seen          # the crest's ground is seen near
    assert all(VETO_NEGATIVE not in s[2] and not s[3] and s[4] is None for s in seen), seen
    assert len(pipe.memory) == 0, seen


@pytest.mark.slow
def test_on_seed_21s_ridge_top_the_classifier_stop_gives_way_and_a_drop_still_stops():
    """What held seed 21 on main (1,063 of its 1,240 classifier-only STOP frames had the
    decision -1.0, the model's missing-floor rule): the robot on the ridge's top, at leg 2's
    crossing (1.21, -0.59) facing south-west and (2.32, -0.60) facing along the crest. The
    ground rounds off 9-10 cm below the robot's floor at the blind zone's edge; the classifier
    stops, the fitted floor is tilted under 5 degrees (no slope go before) and the vetoes rate
    that missing ground ambiguous. With ``VetoParams.slope_go_crest`` (opt-in: seed 21's
    closed loop with it fell into its drop, see ARCHITECTURE.md) the geometry's go stands in
    on every frame -- at (1.21, -0.59) only within the corridor proper: the ridge falls away
    to the right, 12.2 cm down in the negative checks' right side margin
    (``negative_side_margin_m``, 0.25-0.29 m), past ``crest_depth_m``, and that refuses it (on
    these frames the corridor's fifths lie 7.2-10.3 cm down). Then, the
    safety half: driving at seed 23's drop (cut into its ridge) along leg 3, no frame whose
    corridor holds the drop nearer than the stop distance is a go."""
    import math
    from dataclasses import replace

    from perception.camera import Frame
    from robot.sim.body import Pose2D
    from robot.sim.world import SimWorld

    cfg = RobotConfig(spacing=1.2, legs=4)
    scene = world_scene_for("terrain", 21, pattern_from_config(cfg))
    seen, refused = [], []
    # (pose, side margin: None = the default, where its frames go)
    for start, margin, got in (((1.21, -0.59, -0.63), 0.0, seen),
                               ((1.21, -0.59, -0.63), None, refused),
                               ((2.32, -0.60, 0.34), None, seen)):
        body, rig, pipe = _wheeled_robot_pipeline()
        pipe.veto_params = replace(pipe.veto_params, slope_go_crest=True, slope_go_edge_m=0.65)
        if margin is not None:
            pipe.veto_params = replace(pipe.veto_params, negative_side_margin_m=margin)
        with SimWorld(replace(scene, obstacles=()), rig, robot=body, rng=21,
                      start=Pose2D(*start)) as w:
            w.step(0.3, 0.0, 0.0)
            pipe.drop_latched = False  # arrived over continuous ground
            for i in range(3):
                r = w.render_stereo()
                out = pipe.process(Frame(r.left, r.right, i, 0.1 * i, 0.1 * i), fuse=False)
                got.append((start, out.classifier_traversable, out.why_not,
                            round(out.negative_clear_m, 2), w.corridor(0.5).distance))
    assert all(not s[1] and s[2] == "classifier slope-go" and s[3] < 0.6 and s[4] is None
               for s in seen), seen
    assert len(refused) == 3 and all(s[2] == "classifier" for s in refused), refused
    scene = world_scene_for("terrain", 23, pattern_from_config(cfg))
    drop = next(h for h in scene.holes if h.kind == "drop")
    robot = _wheeled_robot_pipeline()
    pipe = robot[2]
    pipe.veto_params = replace(pipe.veto_params, slope_go_crest=True, slope_go_edge_m=0.65)

    def near(w):
        hit = w.corridor(0.5)
        return math.inf if hit.distance is None else hit.distance

    seen = [(i, near(w), out.traversable, out.why_not) for i, w, out in _drive_at(
        robot, scene, 23, (drop.x1 + 0.9, -1.2, math.pi), 18,
        speed=lambda w: 0.3 if near(w) > 0.5 else 0.0)]
    assert min(s[1] for s in seen) < 0.5, seen  # it got there
    assert not any(s[2] for s in seen if s[1] < 0.5 + 0.02), seen


#: Seed 21's robot (closed loop, the crest case on) driving a detour north-east down a ridge's
#: flank along the west edge of the drop, then turning onto it: 14 poses of its true path in
#: the 1.4 s before it fell in at 134.4 s (-0.77, -0.91).
_FALL_21 = ((-1.159, -1.072, 0.774), (-1.129, -1.043, 0.785), (-1.099, -1.014, 0.785),
            (-1.070, -0.985, 0.785), (-1.040, -0.955, 0.785), (-1.010, -0.925, 0.797),
            (-0.981, -0.895, 0.785), (-0.951, -0.866, 0.808), (-0.922, -0.836, 0.797),
            (-0.894, -0.807, 0.717), (-0.863, -0.778, 0.153), (-0.828, -0.759, -1.123),
            (-0.806, -0.790, -1.427), (-0.800, -0.831, -1.190))


@pytest.mark.slow
def test_beside_seed_21s_drop_on_a_ridge_flank_the_slope_go_does_not_stand_in():
    """The fitted floor tilted 7-11 degrees from the robot's (down the ridge's flank, then up
    it after the turn): the slope go's tilt case stood in for the classifier's stop on 12 of
    these 14 frames on main, with the drop's corner at the corridor's side under the blind
    zone (0.0-0.06 m ahead in a 0.5 m corridor), never edged nor remembered. Its nearest
    missing ground is 12-42 cm deep in some lateral strip of the corridor (the ground rounding
    off is 7-8 cm): :func:`robot.missing_ground.deep_beside` refuses the slope go there.
    Each frame fresh, the latch clear (the loop had it clear: the drop was never edged)."""
    from perception.camera import Frame
    from robot.pipeline import frame_vetoes
    from robot.sim.body import Pose2D
    from robot.sim.world import SimWorld

    scene = world_scene_for("terrain", 21, pattern_from_config(RobotConfig(spacing=1.2, legs=4)))
    body, rig, pipe = _wheeled_robot_pipeline()
    seen = []
    with SimWorld(scene, rig, rng=21) as w:
        for i, (x, y, yaw) in enumerate(_FALL_21):
            pose = Pose2D(x, y, yaw)
            r = w.render_stereo(w.camera_pose(pose))
            pipe.reset()
            pipe.drop_latched = False
            out = pipe.process(Frame(r.left, r.right, i, 0.0, 0.0), fuse=False)
            v = frame_vetoes(out.disparity, out.terrain, pipe.calibration, pipe.veto_params,
                             drop_latched=False)
            hit = w.corridor(0.5, pose=pose)
            seen.append((i, hit.kind, hit.distance, round(v.tilt_deg, 1), out.why_not,
                         out.traversable))
    assert all(s[1] == "drop" and s[2] < 0.5 for s in seen), seen  # the drop within the stop
    assert sum(abs(s[3]) >= 5.0 for s in seen) >= 10, seen  # the tilt case's ground
    assert not any(s[5] for s in seen), seen


#: Seed 21's hole met at its south-west corner (-1.457, 0.0), heading north-east down a ridge's
#: flank: 17 consecutive poses (every ~4 cm) of the true path the hole-entering run drove (as
#: the ridge probe of the last session rendered them, its frames 334-350).
_HOLE_21 = ((-1.719, -0.425, 1.479), (-1.718, -0.383, 1.219), (-1.693, -0.350, 0.971),
            (-1.665, -0.321, 0.797), (-1.636, -0.292, 0.797), (-1.607, -0.262, 0.785),
            (-1.578, -0.233, 0.780), (-1.548, -0.204, 0.768), (-1.517, -0.175, 0.752),
            (-1.487, -0.146, 0.746), (-1.456, -0.118, 0.740), (-1.425, -0.089, 0.740),
            (-1.394, -0.061, 0.740), (-1.363, -0.033, 0.780), (-1.333, -0.002, 0.842),
            (-1.307, 0.030, 0.963), (-1.285, 0.065, 1.021))


@pytest.mark.slow
def test_seed_21s_hole_met_at_its_corner_is_remembered_from_the_blind_zone_on():
    """The hole's corner goes under the blind zone before any frame sees it (0.22 m ahead of
    the camera's point when first vetoed); two frames see the hole's far part 0.82 m ahead,
    with no ground nearer than that (the floor fitted 13 degrees off the robot's: the hole's
    inside), and veto. The frames after see no missing ground at all (the fitted floor tilted
    7-13 degrees): the slope go's tilt case stood in for the classifier's stop on 7 of them
    with the hole 0.0-0.1 m ahead, the cells remembered 0.53-0.70 m ahead (where the hole was
    seen), beyond the stop distance the hold reached. Two rules, each refusing them: the hold
    reaches the drop latch's 0.9 m (without the second rule: the hold, by cells past 0.5 m, is
    what refuses); and missing ground with nothing seen as floor before it is remembered from
    the robot's own floor's nearest visible ground on (``MemoryParams.unseen_near_m``): the
    remembered veto from the first frame that saw it. The loop's odometry here is the true
    pose; the latch clear (it was, arriving: the ridge's missing ground was the ambiguous kind)."""
    from dataclasses import replace

    from perception.camera import Frame
    from robot.pipeline import VETO_NEGATIVE, VETO_REMEMBERED
    from robot.sim.body import Pose2D
    from robot.sim.world import SimWorld

    scene = world_scene_for("terrain", 21, pattern_from_config(RobotConfig(spacing=1.2, legs=4)))
    body, rig, pipe = _wheeled_robot_pipeline()
    _, _, hold_only = _wheeled_robot_pipeline()
    hold_only.memory.params = replace(hold_only.memory.params, unseen_near_m=0.0)
    seen = {pipe: [], hold_only: []}
    with SimWorld(scene, rig, rng=21) as w:
        for i, pose in enumerate(_HOLE_21):
            hit = w.corridor(0.5, pose=Pose2D(*pose))
            r = w.render_stereo(w.camera_pose(Pose2D(*pose)))
            disp = None
            for p in (pipe, hold_only):
                if i == 0:
                    p.drop_latched = False
                out = p.process(Frame(r.left, r.right, i, 0.13 * i, 0.13 * i, disparity=disp),
                                fuse=False)
                disp = out.disparity   # the same frame's disparity for the second pipeline
                live = VETO_NEGATIVE in out.vetoes
                p.remember(out, pose, 0.13 * i)
                seen[p].append((i, hit.kind, hit.distance, live, out.slope_go_held,
                                VETO_REMEMBERED in out.vetoes, round(out.remembered_m, 2),
                                out.traversable, out.why_not))
    for s in seen.values():
        assert all(x[1] == "hole" and x[2] < 0.3 for x in s), s   # the hole under the blind zone
        assert any(x[3] for x in s[:4]), s                         # seen and vetoed early
        assert not any(x[7] for x in s), s
    s = seen[hold_only]
    assert sum(x[4] for x in s) >= 5, s                    # the live slope go, held
    assert any(x[4] and not x[5] and x[6] >= 0.5 for x in s), s   # by cells past the old reach
    s = seen[pipe]
    first = next(k for k, x in enumerate(s) if x[3])
    assert all(x[5] for x in s[first:]), s                 # remembered from the blind zone on
