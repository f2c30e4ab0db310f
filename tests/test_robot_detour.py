"""The planned detour around a measured hole, the leg's end, the turn sweep memory, the hole's
measured extent, and the decider on the outdoor worlds' geometry (kinematic, seconds)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from robot.decision import DecisionParams, Inputs, Mode, StopGoDecider, _wrap
from robot.sim.detour_check import Extent


def _in(t, trav=False, xy=(0.0, 0.0), th=0.0, **kw):
    return Inputs(now=t, healthy=True, traversable=trav, odometry_xy=xy, odometry_heading=th, **kw)


def _blocked_until_planned(d, ext, t=0.0, **kw):
    cmd = None
    for i in range(20):
        cmd = d.step(_in(t + 0.1 * i, negative_extent=ext, best_heading_rad=0.0, **kw))
        if d.mode is Mode.TURNING:
            return cmd, t + 0.1 * i
    raise AssertionError(f"no detour started: {cmd}")


def test_planned_detour_goes_out_on_the_narrower_side_by_the_measured_extent():
    p = DecisionParams(blocked_timeout_s=0.5)
    for left, right, sign in ((0.2, 0.5, 1.0), (0.5, 0.2, -1.0)):
        d = StopGoDecider(p)
        cmd, _ = _blocked_until_planned(d, Extent(0.5, 0.9, left, right))
        assert d.planned and cmd.kind == "drive" and cmd.v_mps == 0 and cmd.w_radps * sign > 0
        offset = min(left, right) + p.side_margin_m + p.hole_sweep_m + p.sweep_clearance_m
        assert d.out_distance * math.sin(abs(d.turn_target)) == pytest.approx(offset)
        # the out angle keeps the body's front off the near edge on the way out
        room = p.camera_ahead_m + 0.5 - p.body_front_m - p.sweep_clearance_m
        assert math.tan(abs(d.turn_target)) >= offset / room - 1e-9
        # the pass ends so far behind the measured far edge that a turn there clears it
        assert d.pass_until == pytest.approx(p.camera_ahead_m + 0.9 + p.extent_margin_m
                                             + p.hole_sweep_m + p.sweep_clearance_m)


def test_about_as_wide_both_ways_it_goes_round_the_outside_of_the_pattern():
    for inside, sign in ((-1.0, 1.0), (1.0, -1.0)):
        d = StopGoDecider(DecisionParams(blocked_timeout_s=0.2))
        cmd, _ = _blocked_until_planned(d, Extent(0.5, 0.9, 0.3, 0.32), inside_side=inside)
        assert cmd.w_radps * sign > 0


def test_too_wide_or_unmeasured_holes_get_no_plan():
    p = DecisionParams(blocked_timeout_s=0.2)
    d = StopGoDecider(p)
    wide = p.max_offset_m  # reach alone already at the limit
    cmd, _ = _blocked_until_planned(d, Extent(0.5, 0.9, wide, wide))
    assert not d.planned  # the old detour toward the freest heading
    d = StopGoDecider(p)
    _blocked_until_planned(d, Extent(0.5, math.nan, 0.2, 0.2))
    assert not d.planned


def _drive_to_merge(d, t, th_leg=0.0):
    """Walk a planned detour on odometry: out, back to the leg's heading, pass; returns the time
    when it turned square toward the leg (MERGING)."""
    side = 1.0 if d.turn_target > 0 else -1.0
    x = y = 0.0
    th = th_leg + d.turn_target
    d.step(_in(t, trav=True, xy=(x, y), th=th))  # facing the way out, clear: drive out
    assert d.mode is Mode.BYPASSING
    a = th
    x, y = d.out_distance * math.cos(a), d.out_distance * math.sin(a)
    t += 0.1
    d.step(_in(t, trav=True, xy=(x, y), th=th))
    assert d.mode is Mode.RETURNING
    t += 0.1
    d.step(_in(t, trav=True, xy=(x, y), th=th_leg))
    assert d.mode is Mode.PASSING
    while d.mode is Mode.PASSING:
        t += 0.1
        x += 0.05
        cmd = d.step(_in(t, trav=True, xy=(x, y), th=th_leg))
        assert cmd.kind == "drive"
    assert d.mode is Mode.MERGING
    return t, x, y, side


def test_the_pass_never_ends_past_the_legs_end_and_never_rejoins_beyond_it():
    p = DecisionParams(blocked_timeout_s=0.2, planned_wait_s=0.0)
    d = StopGoDecider(p)
    # the hole's far edge plus the turn's clearance lies beyond the leg's end (1.3 m on)
    _, t = _blocked_until_planned(d, Extent(0.5, 1.0, 0.2, 0.5), leg_remaining_m=1.3)
    assert d.pass_until == pytest.approx(1.3 - p.leg_end_margin_m)
    t, x, y, side = _drive_to_merge(d, t + 0.1)
    assert x <= 1.3 + 0.05
    # facing the leg at its end and the hole is still in the way: STOP, no pass-on, no GO
    t += 0.1
    cmd = d.step(_in(t, trav=False, xy=(x, y), th=-side * math.pi / 2))
    assert cmd.kind == "stop" and "end" in cmd.reason
    assert d.mode is Mode.STOPPED and d.pass_until <= 1.3


def test_with_nothing_measured_the_detour_passes_on_beyond_the_legs_end():
    """A detour on a STOP with nothing measured (a classifier STOP on gravel) passes on beyond
    the leg's end as on main, and the end bounds no later detour (on s7-detour it STOPped there,
    and every detour from there STOPped at once: seed 22 held 175 s at leg 1's end)."""
    p = DecisionParams(blocked_timeout_s=0.2, pass_step_m=0.25, planned_wait_s=0.0)
    d = StopGoDecider(p)
    d.step(_in(0.0, best_heading_rad=0.5, obstacle_m=0.5, leg_remaining_m=1.2))
    d.step(_in(0.3, best_heading_rad=0.5, obstacle_m=0.5, leg_remaining_m=1.2))
    assert d.mode is Mode.TURNING and not d.planned
    assert d.pass_until <= 1.2 - p.leg_end_margin_m + 1e-9
    d.mode, d.pass_until = Mode.MERGING, 1.1
    d.turn_target, d.turned, d.turn_from = -math.pi / 2, -math.pi / 2, 0.0
    cmd = d.step(_in(0.4, trav=False, xy=(1.1, 0.6), th=-math.pi / 2))
    assert d.mode is Mode.RETURNING and d.pass_until == pytest.approx(1.18)
    d.mode, d.turn_from, d.turned, d.turn_target = Mode.MERGING, 0.0, -math.pi / 2, -math.pi / 2
    cmd = d.step(_in(0.5, trav=False, xy=(1.18, 0.6), th=-math.pi / 2))
    assert cmd.kind == "drive" and d.mode is Mode.RETURNING   # on, not a STOP
    assert d.leg_end is None and d.pass_until == pytest.approx(1.18 + 0.25)


def test_round_a_measured_hole_the_legs_end_stops_once_and_then_bounds_nothing():
    p = DecisionParams(blocked_timeout_s=0.2, planned_wait_s=0.0)
    d = StopGoDecider(p)
    _, t = _blocked_until_planned(d, Extent(0.5, 1.0, 0.2, 0.5), leg_remaining_m=1.3)
    t, x, y, side = _drive_to_merge(d, t + 0.1)
    cmd = d.step(_in(t + 0.1, trav=False, xy=(x, y), th=-side * math.pi / 2))
    assert cmd.kind == "stop" and "end" in cmd.reason and d.leg_end is None
    # blocked on there: a detour again (it is not held at the end for ever)
    for i in range(2, 40):
        cmd = d.step(_in(t + 0.1 * i, trav=False, xy=(x, y), th=-side * math.pi / 2,
                         best_heading_rad=0.5, obstacle_m=0.4))
        if cmd.kind == "drive":
            break
    assert cmd.kind == "drive" and d.mode in (Mode.TURNING, Mode.MERGING)


def test_a_stop_with_nothing_measured_waits_longer_before_a_detour():
    """A classifier STOP alone (no obstacle within out_stop_m, no hole measured) waits
    ``unmeasured_wait_s`` before turning out; something measured waits ``blocked_timeout_s``."""
    p = DecisionParams(blocked_timeout_s=1.5, unmeasured_wait_s=3.0)
    for obstacle, wait in ((math.inf, 3.0), (0.45, 1.5)):
        d = StopGoDecider(p)
        first = None
        for i in range(60):
            d.step(_in(0.1 * i, best_heading_rad=0.5, obstacle_m=obstacle))
            if d.mode is Mode.TURNING:
                first = 0.1 * i
                break
        assert first == pytest.approx(wait, abs=0.11)


def test_a_detour_step_not_clear_holds_still_before_turning_out_again():
    """Blocked while driving out on a detour with nothing measured: hold still first (a STOP
    burst on gravel clears), never turn out at once (that chained detours into a wander)."""
    p = DecisionParams(blocked_timeout_s=0.2, unmeasured_wait_s=0.2, planned_wait_s=2.0)
    d = StopGoDecider(p)
    for i in range(4):
        d.step(_in(0.1 * i, best_heading_rad=0.5, obstacle_m=math.inf))
    assert d.mode is Mode.TURNING and not d.planned
    d.mode, d.bypass_start = Mode.BYPASSING, (0.0, 0.0)
    for i in range(19):
        cmd = d.step(_in(1.0 + 0.1 * i, trav=False, xy=(0.1, 0.1), th=0.8, best_heading_rad=0.5))
        assert cmd.kind == "drive" and cmd.v_mps == 0 and cmd.w_radps == 0
        assert d.mode is Mode.BYPASSING
    cmd = d.step(_in(3.1, trav=False, xy=(0.1, 0.1), th=0.8, best_heading_rad=0.5))
    assert d.mode is Mode.TURNING   # then it acts


def test_still_in_the_way_beside_the_hole_goes_out_further_but_never_past_the_max_offset():
    p = DecisionParams(blocked_timeout_s=0.2, planned_wait_s=0.0)
    d = StopGoDecider(p)
    _, t = _blocked_until_planned(d, Extent(0.5, 0.9, 0.2, 0.6))
    side = 1.0
    y = d.out_distance * math.sin(d.turn_target)
    # facing the leg's direction beside it, blocked (the hole is wider than measured)
    d.mode, d.turn_from, d.turned = Mode.RETURNING, 0.0, 0.0
    d.turn_target = 0.0
    cmd = d.step(_in(t + 0.1, trav=False, xy=(0.3, y), th=0.0))
    assert d.mode is Mode.TURNING and cmd.w_radps > 0 and d.out_distance == p.out_step_m
    # at the widest offset it stops instead
    d.mode, d.turn_from, d.turned, d.turn_target = Mode.RETURNING, 0.0, 0.0, 0.0
    cmd = d.step(_in(t + 0.2, trav=False, xy=(0.3, side * (p.max_offset_m - 0.1)), th=0.0))
    assert cmd.kind == "stop" and "widest" in cmd.reason
    # something standing beside it: no way round there either
    d = StopGoDecider(p)
    _, t = _blocked_until_planned(d, Extent(0.5, 0.9, 0.2, 0.6))
    d.mode, d.turn_from, d.turned, d.turn_target = Mode.RETURNING, 0.0, 0.0, 0.0
    cmd = d.step(_in(t + 0.1, trav=False, xy=(0.3, 0.6), th=0.0, obstacle_m=0.5))
    assert cmd.kind == "stop" and d.mode is Mode.STOPPED


def test_a_planned_step_not_clear_holds_still_first_then_acts():
    p = DecisionParams(blocked_timeout_s=0.2, planned_wait_s=1.0)
    d = StopGoDecider(p)
    _, t = _blocked_until_planned(d, Extent(0.5, 0.9, 0.2, 0.6))
    d.mode, d.turn_from, d.turned, d.turn_target = Mode.RETURNING, 0.0, 0.0, 0.0
    for i in range(9):  # the classifier says stop beside the hole for 0.9 s: hold still
        cmd = d.step(_in(t + 0.1 * (i + 1), trav=False, xy=(0.3, 0.6), th=0.0))
        assert cmd.kind == "drive" and cmd.v_mps == 0 and cmd.w_radps == 0, cmd
    cmd = d.step(_in(t + 1.0, trav=True, xy=(0.3, 0.6), th=0.0))  # clear again: pass
    assert d.mode is Mode.PASSING and cmd.v_mps > 0
    for i in range(12):  # blocked for good: after the wait it goes out further
        cmd = d.step(_in(t + 1.1 + 0.1 * i, trav=False, xy=(0.35, 0.6), th=0.0))
    assert d.mode is Mode.TURNING and cmd.w_radps > 0


def test_a_planned_detour_never_moves_without_odometry_or_on_a_bad_frame():
    d = StopGoDecider(DecisionParams(blocked_timeout_s=0.2))
    _, t = _blocked_until_planned(d, Extent(0.5, 0.9, 0.2, 0.6))
    cmd = d.step(Inputs(now=t + 0.1, healthy=True, traversable=True, odometry_xy=None,
                        odometry_heading=None))
    assert cmd.kind == "stop" and d.held_detour is Mode.TURNING
    cmd = d.step(Inputs(now=t + 0.2, healthy=False, traversable=True, odometry_xy=(0, 0),
                        odometry_heading=0.0, reason="camera: stale"))
    assert cmd.kind == "stop"
    # the planned heading not clear: it waits (no motion), then gives up, never turns past it
    d = StopGoDecider(DecisionParams(blocked_timeout_s=0.2, max_turn_s=1.0))
    _, t = _blocked_until_planned(d, Extent(0.5, 0.9, 0.2, 0.6))
    th = d.turn_target
    cmd = d.step(_in(t + 0.1, trav=False, th=th))
    assert cmd.kind == "drive" and cmd.v_mps == 0 and cmd.w_radps == 0
    cmd = d.step(_in(t + 1.5, trav=False, th=th))
    assert cmd.kind == "stop" and d.mode is Mode.STOPPED


# -- leg context from STATUS ---------------------------------------------------------------

def test_leg_rest_and_inside_side_from_the_status():
    from robot.config import RobotConfig
    from robot.mission import inside_side, leg_remaining_m, pattern_from_config

    pat = pattern_from_config(RobotConfig(spacing=1.2, legs=4, speed=0.3))
    st = SimpleNamespace(leg=2, along_mm=1000)  # the 2.4 m leg
    assert leg_remaining_m(st, pat) == pytest.approx(1.4)
    assert inside_side(st, pat) == -1.0  # this expanding square turns right
    assert inside_side(SimpleNamespace(leg=3, along_mm=0), pat) is None  # the last leg
    assert leg_remaining_m(None, pat) is None and leg_remaining_m(st, None) is None
    assert leg_remaining_m(SimpleNamespace(leg=9, along_mm=0), pat) is None


# -- what a turn in place sweeps ------------------------------------------------------------

def test_a_turn_after_a_long_straight_run_sweeps_only_looked_at_ground():
    from robot.sweep import SweepMemory

    m = SweepMemory()
    for i in range(40):  # 2 m straight along +x, every frame's corridor clear to 3 m
        m.add(0.05 * i, 0.0, 0.0, math.inf)
    assert m.unseen(2.0, 0.0, 0.0, math.pi / 2) == 0
    fresh = SweepMemory()
    fresh.add(0.0, 0.0, 0.0, math.inf)  # just arrived, nothing seen around it
    assert fresh.unseen(0.0, 0.0, 0.0, math.pi / 2) > 0
    # an obstacle seen 0.6 m ahead: the corridor beyond it is not clear
    near = SweepMemory()
    for i in range(40):
        near.add(0.05 * i - 2.0, 0.0, 0.0, 0.6)
    assert near.unseen(0.0, 0.0, 0.0, math.pi / 2) == 0  # the sweep stays short of it
    m2 = SweepMemory()
    for i in range(40):
        m2.add(0.05 * i - 2.0, 0.0, 0.0, math.nan)  # unmeasurable frames add no view
    assert m2.unseen(0.0, 0.0, 0.0, math.pi / 2) > 0


# -- the measured extent of a hole ----------------------------------------------------------

def _pit_extent(pit):
    from perception.calibration import StereoCalibration
    from perception.terrain import DEFAULT_SPEC, TerrainAnalyzer
    from perception.tools.scenes import Scene, render_scene
    from robot.negative_extent import negative_extent
    from robot.pipeline import VETO_NEGATIVE, VetoParams, frame_vetoes

    cal = StereoCalibration(f=440.0, cx=320.0, cy=199.0, baseline=0.075, width=640, height=400)
    params = VetoParams(mount_height_m=0.40, mount_pitch_deg=15.0)
    r = render_scene(Scene(calibration=cal, height_m=0.40, pitch_deg=15.0, pits=(pit,)),
                     noise_px=0.15, rng=1)
    t = TerrainAnalyzer(DEFAULT_SPEC, cal, track=False).analyze(r.disp)
    v = frame_vetoes(r.disp, t, cal, params)
    assert VETO_NEGATIVE in v.vetoes
    return negative_extent(r.disp, t, cal, params, v.negative_m)


@pytest.mark.parametrize("x,z", [((-0.3, 0.3), (0.45, 1.05)), ((-0.45, 0.2), (0.5, 1.3)),
                                 ((-0.2, 0.35), (0.48, 0.9))])
def test_a_holes_far_edge_and_sides_are_measured_a_little_short(x, z):
    from perception.tools.scenes import Pit

    e = _pit_extent(Pit(x=x, z=z, depth=0.3))
    p = DecisionParams()
    # never long (the detour's margins are on top), never short by more than the margins
    assert z[1] - p.extent_margin_m - 0.02 <= e.far_m <= z[1] + 0.02, e
    # scene x is to the right; left_m / right_m are how far it reaches to each side
    assert -x[0] - p.side_margin_m <= e.left_m <= -x[0] + 0.02, e
    assert x[1] - p.side_margin_m <= e.right_m <= x[1] + 0.02, e
    assert e.closed and not e.open_left and not e.open_right


def test_a_hole_wider_than_the_view_is_open_on_both_sides():
    from perception.tools.scenes import Pit

    e = _pit_extent(Pit(x=(-3.0, 3.0), z=(0.5, 1.2), depth=0.4))
    assert e.open_left and e.open_right


# -- the decider on the outdoor worlds' geometry ------------------------------------------

@pytest.mark.parametrize("seed", [21, 22, 23])
def test_with_ideal_perception_every_hole_is_planned_round_and_the_mission_completes(seed):
    """The planning half alone, on the terrain worlds' holes and curbs (geometric eyes, a
    unicycle, the base's own pattern follower): it completes, never enters or touches a hole
    or a curb, plans round both negatives, and loses no more of the pattern than the holes'
    own length along it plus the 0.35 m in front of each that the out diagonal cannot hold."""
    from robot.config import RobotConfig
    from robot.mission import pattern_from_config, pattern_polyline
    from robot.sim.detour_check import run_kinematic
    from robot.sim.missions import negative_obstacles_on_path
    from robot.simulation import world_scene_for

    pattern = pattern_from_config(RobotConfig(spacing=1.2, legs=4, speed=0.3))
    scene = world_scene_for("terrain", seed, pattern)
    r = run_kinematic(scene, pattern)
    assert r.result == "completed" and r.entered == 0 and r.falls == 0 and r.collisions == 0
    assert r.planned_detours == 2 and r.detours == 2
    pts = pattern_polyline(pattern)
    on = negative_obstacles_on_path(scene, pts)
    lost = 0.0
    for h in on:  # the legs are axis-aligned: the stretch of the leg inside the hole
        lost += _along(h, pts)
    total = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    assert r.coverage_strict >= 1.0 - (lost + 0.35 * len(on)) / total, (r.coverage_strict, lost)


def _along(h, pts) -> float:
    """Length of the pattern inside hole ``h``'s footprint."""
    from robot.mission import _resample

    q = _resample(np.asarray(pts, float), 0.01)
    inside = (q[:, 0] > h.x0) & (q[:, 0] < h.x1) & (q[:, 1] > h.y0) & (q[:, 1] < h.y1)
    return 0.01 * int(np.count_nonzero(inside))


def test_coverage_bound_loses_the_hole_less_what_its_ends_can_reach():
    from robot.sim.missions import coverage_bound
    from robot.sim.scene import HoleSpec

    scene = SimpleNamespace(holes=(HoleSpec(1.5, 2.5, -1.0, 1.0, 0.3, kind="hole"),))
    pts = np.array([[0.0, 0.0], [4.0, 0.0]])
    for clear in (0.0, 0.2, 0.3):
        expect = 1 - (1.0 - 2 * (0.35 - clear)) / 4  # 1 m of hole, 0.35 m radius at each end
        assert coverage_bound(scene, pts, clear) == pytest.approx(expect, abs=0.015)
    assert coverage_bound(SimpleNamespace(holes=()), pts, 0.3) == 1.0


def test_the_detour_frame_is_the_legs_own_line_when_the_base_drives_along_it():
    d = StopGoDecider(DecisionParams(blocked_timeout_s=0.2))
    leg = ((0.0, 0.0), (2.4, 0.0))
    # 5 cm beside the line and 0.2 rad off its heading (the base steering back onto it)
    for i in range(4):
        d.step(_in(0.1 * i, xy=(1.0, 0.05), th=0.2, leg_line=leg, obstacle_m=0.5,
                   best_heading_rad=0.5, leg_remaining_m=1.4))
    assert d.mode is Mode.TURNING
    assert d.path_heading == pytest.approx(0.0) and d.detour_origin == pytest.approx((1.0, 0.0))
    assert d.leg_end == pytest.approx(1.4)


def test_false_stops_on_clear_ground_cost_no_coverage_and_hit_nothing():
    """Classifier-like STOP bursts (0.3-2 s, 0.1 and 0.3 per second) on the terrain worlds: the
    mission completes, nothing is entered or hit, both holes are still planned round, and the
    strict coverage is within 2 % of the run without them (on s7-detour, which turned out again
    at once: 46-64 % at 0.3 per second, one time limit, one run hitting a curb)."""
    from robot.config import RobotConfig
    from robot.mission import pattern_from_config
    from robot.sim.detour_check import GeometricEyes, run_kinematic
    from robot.simulation import world_scene_for

    pattern = pattern_from_config(RobotConfig(spacing=1.2, legs=4, speed=0.3))
    for seed in (21, 22, 23):
        scene = world_scene_for("terrain", seed, pattern)
        clean = run_kinematic(scene, pattern).coverage_strict
        for rate, k in ((0.1, 2), (0.3, 0)):
            r = run_kinematic(scene, pattern, eyes=GeometricEyes(scene, false_stops_per_s=rate,
                                                                 seed=k))
            assert r.result == "completed" and r.entered == r.falls == r.collisions == 0
            assert r.planned_detours == 2, (seed, rate, k)
            assert r.coverage_strict >= clean - 0.02, (seed, rate, k, r.coverage_strict, clean)


def test_a_chain_of_detour_turns_never_drives_on_past_the_legs_end():
    """Blocked again and again while going round (classifier stops on rough ground): at the
    leg's end the next move is back toward the leg's line, not out toward the freest heading."""
    d = StopGoDecider(DecisionParams(blocked_timeout_s=0.2, bypass_distance_m=0.8,
                                     unmeasured_wait_s=0.2, planned_wait_s=0.0))
    for i in range(4):
        d.step(_in(0.1 * i, xy=(0.9, 0.0), best_heading_rad=0.3, leg_remaining_m=0.3,
                   leg_line=((0.0, 0.0), (1.2, 0.0))))
    assert d.mode is Mode.TURNING and d.leg_end == pytest.approx(0.3)
    d.mode, d.bypass_start = Mode.BYPASSING, (0.9, 0.0)
    cmd = d.step(_in(1.0, trav=True, xy=(1.2, 0.2), th=0.6))  # at the leg's end: no further out
    assert d.mode is Mode.RETURNING and cmd.v_mps == 0
    d.mode, d.bypass_start = Mode.BYPASSING, (1.0, 0.1)
    cmd = d.step(_in(1.1, trav=False, xy=(1.25, 0.3), th=0.3, best_heading_rad=0.2))
    assert d.mode is Mode.MERGING and cmd.w_radps < 0   # square back toward the line (right)


def test_the_way_back_is_toward_the_side_odometry_puts_the_robot_on():
    """A chained turn to the right while the robot stands left of the leg: merging still turns
    right (toward the line) and the detour does not count itself back on the leg there."""
    p = DecisionParams(blocked_timeout_s=0.2, unmeasured_wait_s=0.2, planned_wait_s=0.0)
    d = StopGoDecider(p)
    leg = ((0.0, 0.0), (2.4, 0.0))
    for i in range(4):
        d.step(_in(0.1 * i, best_heading_rad=0.5, obstacle_m=math.inf, leg_line=leg,
                   leg_remaining_m=2.4))
    assert d.mode is Mode.TURNING
    d.out_angle = -0.8                      # the last chained turn went right ...
    d.mode, d.pass_until = Mode.PASSING, 0.5
    cmd = d.step(_in(1.0, trav=True, xy=(0.6, 0.3), th=0.0))   # ... but it is 0.3 m left
    assert d.mode is Mode.MERGING and cmd.w_radps < 0          # square back: to the right
    assert abs(d.turn_target + math.pi / 2) < 1e-6
    d.turn_from, d.turned = 0.0, d.turn_target
    d.step(_in(1.1, trav=True, xy=(0.6, 0.3), th=-math.pi / 2))
    cmd = d.step(_in(1.2, trav=True, xy=(0.6, 0.25), th=-math.pi / 2))
    assert d.mode is Mode.BYPASSING and cmd.reason == "rejoin the leg"   # not "rejoined"


def test_a_detour_begun_mid_turn_takes_the_legs_line_as_its_frame():
    """Stopped while the base turns onto its next leg (heading 1 rad off it): the detour's
    frame is still that leg's line, so the pass and the way back are along the pattern."""
    d = StopGoDecider(DecisionParams(blocked_timeout_s=0.2, unmeasured_wait_s=0.2))
    leg = ((1.2, 0.0), (1.2, -1.2))
    for i in range(4):
        d.step(_in(0.1 * i, xy=(1.25, 0.02), th=-0.6, leg_line=leg, best_heading_rad=0.5,
                   leg_remaining_m=1.2, obstacle_m=math.inf))
    assert d.mode is Mode.TURNING
    assert d.path_heading == pytest.approx(-math.pi / 2)
    assert d.detour_origin == pytest.approx((1.2, 0.02))


def _boxed_in(d, p, t_end, clear=lambda t, th: False):
    """A robot at the widest offset right of a leg along +x (the detour's frame set up as a
    chained detour leaves it), every heading blocked unless ``clear``; the base turns as told.
    Returns the commands and the times the turn's direction flipped."""
    d.path_heading, d.detour_origin, d.out_angle = 0.0, (0.0, 0.0), -1.0
    x, y, th, t, dt = 0.5, -p.max_offset_m, 0.0, 0.0, 0.1
    cmds, flips, last_w = [], [], 0.0
    while t < t_end:
        cmd = d.step(_in(t, trav=clear(t, th), xy=(x, y), th=th, best_heading_rad=-0.5))
        cmds.append((t, cmd, d.mode))
        if cmd.kind == "drive":
            th += cmd.w_radps * dt
            x, y = x + cmd.v_mps * dt * math.cos(th), y + cmd.v_mps * dt * math.sin(th)
            if cmd.w_radps and last_w and (cmd.w_radps > 0) != (last_w > 0):
                flips.append(t)
            last_w = cmd.w_radps or last_w
        t += dt
    return cmds, flips


def test_boxed_in_at_the_widest_offset_holds_then_gives_the_mission_up_never_oscillating():
    # Seed 23 (closed loop with the remembered-negative veto): 1.1 m off leg 3, the way back
    # and the leg's heading both blocked, it turned +-90 degrees every 5.5 s for 98 s.
    p = DecisionParams(blocked_timeout_s=0.5)
    d = StopGoDecider(p)
    cmds, flips = _boxed_in(d, p, 100.0)
    # held still between looks: in its first 45 s boxed in, at most 4 turns change direction
    # (it turned about 8 times before; the hold and the give-up time are the defaults)
    assert len([f for f in flips if f < 45.0]) <= 4, flips
    assert all(c.v_mps == 0 for _, c, _ in cmds if c.kind == "drive")  # never drove on a veto
    assert d.mode is Mode.GAVE_UP and cmds[-1][1].kind == "stop"
    gave = next(t for t, _, m in cmds if m is Mode.GAVE_UP)
    assert p.boxed_give_up_s <= gave <= p.boxed_give_up_s + 10
    assert all(c.kind == "stop" for t, c, _ in cmds if t >= gave)


def test_boxed_in_goes_on_when_the_heading_it_faces_clears():
    p = DecisionParams(blocked_timeout_s=0.5)
    d = StopGoDecider(p)
    # the leg's heading (+x) clears after 30 s; the way back never does
    cmds, _ = _boxed_in(d, p, 40.0, clear=lambda t, th: t > 30.0 and abs(_wrap(th)) < 0.15)
    assert not any("gave up" in c.reason for _, c, _ in cmds)
    moving = [(t, c) for t, c, _ in cmds if c.kind == "drive" and c.v_mps > 0]
    assert moving and moving[0][0] > 30.0


def test_boxed_in_a_short_clear_step_is_no_way_on_the_give_up_still_comes():
    # Seed 23's closed loop (s8-detour + memory): boxed in 1.1 m off the leg, a frame or a few
    # said clear now and then; each one passed on a few centimetres, restarted the boxed-in
    # clock, and the robot went back and forth from 39 s to the run's end at 281 s. Here: 0.3 s
    # clear every 20 s, whatever the heading (the old code never gave up in 200 s).
    p = DecisionParams(blocked_timeout_s=0.5)
    d = StopGoDecider(p)
    cmds, _ = _boxed_in(d, p, 200.0, clear=lambda t, th: (t % 20.0) > 19.7)
    driven = sum(c.v_mps * 0.1 for _, c, _ in cmds if c.kind == "drive")
    assert driven < p.boxed_progress_m          # it never got anywhere ...
    assert d.mode is Mode.GAVE_UP               # ... so it gave up
    gave = next(t for t, _, m in cmds if m is Mode.GAVE_UP)
    assert gave <= p.boxed_give_up_s + 15.0, gave
    assert all(c.kind == "stop" for t, c, _ in cmds if t >= gave)


def test_boxed_in_driving_on_a_pass_step_is_progress_and_restarts_the_clock():
    # The way on clears for 2.5 s every 25 s: each time it drives on ~0.3 m along the leg, a
    # real way on, so it is not boxed in at one place and does not give up.
    p = DecisionParams(blocked_timeout_s=0.5)
    d = StopGoDecider(p)
    cmds, _ = _boxed_in(d, p, 120.0,
                        clear=lambda t, th: (t % 25.0) > 22.5 and abs(_wrap(th)) < 0.15)
    assert not any(m is Mode.GAVE_UP for _, _, m in cmds)
    driven = sum(c.v_mps * 0.1 for _, c, _ in cmds if c.kind == "drive")
    assert driven > 2 * p.boxed_progress_m, driven


def test_boxed_in_at_an_offset_a_little_short_of_the_widest_never_turns_further_out():
    # Odometry puts the robot a centimetre inside the widest offset (a turn in place drifts
    # it): still boxed in, it must turn back toward the leg, not out toward the freest heading.
    p = DecisionParams(blocked_timeout_s=0.5)
    d = StopGoDecider(p)
    d.path_heading, d.detour_origin, d.out_angle = 0.0, (0.0, 0.0), -1.0
    y = -(p.max_offset_m - p.rejoin_tolerance_m / 3)
    cmd = None
    for i in range(40):
        cmd = d.step(_in(0.1 * i, xy=(0.5, y), th=0.0, best_heading_rad=-0.5))
        if cmd.kind == "drive" and cmd.w_radps:
            break
    assert d.mode is Mode.MERGING and cmd.w_radps > 0, (d.mode, cmd)   # left, toward the line


def test_boxed_in_a_way_back_toward_the_line_that_gets_nowhere_along_the_leg_still_gives_up():
    # Boxed in, the way back toward the leg's line clears for 2.5 s: it drives 0.3 m toward the
    # line and is blocked again (no way on along the leg). It got nowhere along the leg, so the
    # clock runs on whatever it does next (the parent restarted nothing here, but turned in
    # place from 16 s to the end, 200 s, and never gave up).
    p = DecisionParams(blocked_timeout_s=0.5)
    d = StopGoDecider(p)
    cmds, _ = _boxed_in(d, p, 200.0,
                        clear=lambda t, th: 5.0 < t < 7.5 and abs(_wrap(th - math.pi / 2)) < 0.15)
    assert any(c.v_mps > 0 for _, c, _ in cmds if c.kind == "drive")   # it did drive back
    assert d.mode is Mode.GAVE_UP
    gave = next(t for t, _, m in cmds if m is Mode.GAVE_UP)
    assert gave <= p.boxed_give_up_s + 15.0, gave
    assert all(c.kind == "stop" for t, c, _ in cmds if t >= gave)


def test_boxed_in_clock_stops_when_the_base_is_on_another_leg():
    p = DecisionParams(blocked_timeout_s=0.5)
    leg, late = ((0.0, 0.0), (2.4, 0.0)), p.unmeasured_wait_s + p.boxed_give_up_s + 1.0
    here = dict(xy=(0.5, -p.max_offset_m), best_heading_rad=-0.5)
    for other, expired in ((leg, True), (((2.4, 0.0), (2.4, -2.4)), False)):
        d = StopGoDecider(p)
        d.path_heading, d.detour_origin, d.out_angle = 0.0, (0.0, 0.0), -1.0
        for t in (0.0, p.unmeasured_wait_s + 0.1):   # blocked, nothing measured: then boxed
            d.step(_in(t, leg_line=leg, **here))
        assert d.boxed.since is not None
        assert d._boxed_expired(_in(late, leg_line=other, **here)) is expired
        assert (d.boxed.since is None) is not expired


def _turn_blocked(d, p, t_end, lag_steps=4, best=-1.0):
    """An unplanned detour turn (a classifier STOP, nothing measured) that stays blocked on
    every heading; the base turns as told ``lag_steps`` steps late (a lagging base overshoots
    the heading tolerance). Returns the turn's first target and (t, w, facing) for each of its
    steps, and the heading at the end."""
    th, dt, queue, out, target0 = 0.0, 0.1, [0.0] * lag_steps, [], None
    for i in range(int(t_end / dt)):
        t = dt * i
        cmd = d.step(_in(t, best_heading_rad=best, obstacle_m=math.inf, th=th))
        if d.mode is Mode.TURNING and target0 is None:
            target0 = d.turn_target
        if target0 is not None and d.mode is Mode.TURNING and d.turn_target == target0:
            out.append((t, cmd.w_radps, abs(target0 - _wrap(th)) <= p.heading_tolerance_rad))
        queue.append(cmd.w_radps if cmd.kind == "drive" else 0.0)
        th += queue.pop(0) * dt
        assert cmd.kind in ("stop", "drive") and cmd.v_mps == 0   # never drives on a veto
    return target0, out, th


def test_an_unplanned_turn_facing_its_target_and_blocked_holds_still_never_dithering():
    # Seed 23 (closed loop): an unplanned TURNING facing its target while not clear flipped w
    # every 0.4 s round the target until max_turn_s ran out (61.3-65.7 s and 67.3-71.7 s).
    p, lag = DecisionParams(), 4
    d = StopGoDecider(p)
    target0, steps, th = _turn_blocked(d, p, 12.0, lag_steps=lag)
    first = next(i for i, (_, _, facing) in enumerate(steps) if facing)
    after = steps[first:]
    # it faced its target, blocked, and looked as long as it looks (s10: look_s, not on to
    # max_turn_s)
    assert after[-1][0] - after[0][0] >= p.look_s - 0.15
    flips = [t for (t, w, _), (_, w0, _) in zip(after[1:], after) if w and w0 and (w > 0) != (w0 > 0)]
    assert flips == [], flips
    # once facing it holds still (the lag carries it on past the tolerance: no turn back), so
    # it turns no more than it takes to face the target once
    assert all(w == 0 for _, w, _ in after), after
    to_face = math.ceil((abs(target0) - p.heading_tolerance_rad) / (p.turn_rate_radps * 0.1))
    assert sum(1 for _, w, _ in steps if w) <= to_face + lag
    # max_turn_s out, still blocked: it turns on the same way, as before (a corner is escaped
    # by rotating)
    assert d.mode is Mode.TURNING and d.turn_target < 0 and th < target0 - 0.5

def test_a_planned_turn_facing_its_target_and_blocked_holds_still_through_an_overshoot():
    p = DecisionParams(blocked_timeout_s=0.2)
    d = StopGoDecider(p)
    _blocked_until_planned(d, Extent(0.5, 0.9, 0.2, 0.6))
    assert d.planned and d.mode is Mode.TURNING
    # the base turns as told 4 steps late: it overshoots the heading tolerance
    th, target, lag, ws, t0 = 0.0, d.turn_target, [0.0] * 4, [], d.turn_started
    for i in range(int((p.max_turn_s + 1.0) / 0.1)):
        cmd = d.step(_in(t0 + 0.1 * (i + 1), th=th))
        ws.append((cmd.w_radps, abs(target - th) <= p.heading_tolerance_rad))
        lag.append(cmd.w_radps if cmd.kind == "drive" else 0.0)
        th += lag.pop(0) * 0.1
        if cmd.kind == "stop":
            break
    first = next(i for i, (_, f) in enumerate(ws) if f)
    assert all(w == 0 for w, _ in ws[first:]), ws   # looking, never turning back nor on
    # max_turn_s out (overshot, not within the tolerance): it gives the plan up, never turns on
    assert abs(target - th) > p.heading_tolerance_rad
    assert cmd.kind == "stop" and "not clear" in cmd.reason and d.mode is Mode.STOPPED


def test_an_unplanned_turn_blocked_all_round_turns_on_in_steps_and_takes_a_clear_heading():
    # Seed 22 (closed loop): each turn on past max_turn_s aimed 0.8 rad beyond the turn so far,
    # which wraps at pi: the target past -pi was never faced, so it spun 3.6 rad in one go and
    # turned on past headings seen clear for 2-3 s (86.0-87.9 s, 110.0-113.0 s).
    # (s10: a chained turn keeps to the detour's side of the leg's line, here its right: the
    # robot faces -y, so the right half reaches past -pi; each step turns 0.72 rad, within the
    # tolerance of 0.8.)
    p = DecisionParams()
    th0 = -math.pi / 2
    clear_at = _wrap(th0 - 1.0 - 2 * 0.72)   # reached on the 2nd turn on, past -pi
    assert clear_at > 0
    for clear in (False, True):
        d = StopGoDecider(p)
        th, run, longest, bypass = th0, 0, 0, None
        for i in range(600):
            trav = clear and abs(_wrap(th - clear_at)) < 0.2
            cmd = d.step(_in(0.1 * i, trav=trav, best_heading_rad=-1.0, obstacle_m=math.inf, th=th))
            if cmd.kind == "drive" and cmd.v_mps > 0:
                bypass = th
                break
            run = run + 1 if cmd.w_radps else 0
            longest = max(longest, run)
            th = _wrap(th + cmd.w_radps * 0.1)
        # it turns on 0.8 rad at a time (as far as the first turn, 1.0 rad, at most), then looks
        assert longest <= math.ceil(1.0 / (p.turn_rate_radps * 0.1)) + 1, longest
        if clear:
            assert bypass is not None and abs(_wrap(bypass - clear_at)) < 0.2 + p.heading_tolerance_rad
