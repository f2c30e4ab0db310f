"""Stop/go hysteresis, stream health and the detour state machine (pure, clocked by the test)."""

from robot.decision import DecisionParams, Inputs, Mode, StopGoDecider
from robot.health import StreamHealth

#: These tests are of the detour's geometry: no hold-still waits (they have their own tests in
#: test_robot_detour.py: a STOP with nothing measured, a detour step not clear).
_NO_WAITS = {"planned_wait_s": 0.0, "unmeasured_wait_s": 0.0}


def _in(**kw):
    """Inputs with odometry (the loop gives the decider odometry only from a fresh STATUS)."""
    kw.setdefault("odometry_xy", (0.0, 0.0))
    kw.setdefault("odometry_heading", 0.0)
    return Inputs(**kw)


def _go(t, **kw):
    return _in(now=t, healthy=True, traversable=True, **kw)


def test_one_bad_frame_stops_several_good_resume():
    d = StopGoDecider(DecisionParams(resume_frames=3, blocked_timeout_s=100))
    kinds = [d.step(_go(0.1 * i)).kind for i in range(4)]
    assert kinds == ["stop", "stop", "go", "none"]
    assert d.step(_in(now=0.5, healthy=True, traversable=False)).kind == "stop"
    assert d.mode is Mode.STOPPED
    kinds = [d.step(_go(0.6 + 0.1 * i)).kind for i in range(3)]
    assert kinds == ["stop", "stop", "go"]
    assert d.stops == 1


def test_unhealthy_input_always_stops_and_never_detours():
    d = StopGoDecider(DecisionParams(resume_frames=1, blocked_timeout_s=0.2))
    assert d.step(_go(0.0)).kind == "go"
    for i in range(10):
        cmd = d.step(_in(now=0.1 * (i + 1), healthy=False, traversable=False,
                            best_heading_rad=1.0, reason="camera: stale"))
        assert cmd.kind == "stop" and "camera" in cmd.reason
    assert d.detours == 0


def test_blocked_long_enough_turns_then_bypasses_then_rejoins():
    p = DecisionParams(resume_frames=1, **_NO_WAITS, blocked_timeout_s=0.5, turn_rate_radps=1.0,
                       heading_tolerance_rad=0.05, bypass_distance_m=0.5, min_turn_rad=0.4)
    d = StopGoDecider(p)
    d.step(_go(0.0))
    t = 0.0
    for _ in range(5):
        t += 0.1
        cmd = d.step(_in(now=t, healthy=True, traversable=False, best_heading_rad=0.4))
        assert cmd.kind == "stop"
    t += 0.1
    cmd = d.step(_in(now=t, healthy=True, traversable=False, best_heading_rad=0.4))
    assert cmd.kind == "drive" and cmd.w_radps > 0 and cmd.v_mps == 0
    assert d.mode is Mode.TURNING and d.detours == 1
    for i in range(4):  # 0.4 rad at 1 rad/s, as the odometry reports it
        t += 0.1
        cmd = d.step(_in(now=t, healthy=True, traversable=True, best_heading_rad=0.0,
                         odometry_heading=0.1 * (i + 1)))
    assert d.mode is Mode.BYPASSING and cmd.kind == "drive" and cmd.v_mps > 0
    cmd = d.step(_go(t + 0.1, odometry_xy=(0.2, 0.0), odometry_heading=0.4))
    assert cmd.kind == "drive"
    cmd = d.step(_go(t + 0.2, odometry_xy=(0.55, 0.0), odometry_heading=0.4))
    # out far enough: turn back toward the leg's direction
    assert cmd.kind == "drive" and d.mode is Mode.RETURNING and cmd.w_radps < 0


def test_no_odometry_never_moves_and_never_crashes():
    """STATUS late during a detour: no (0, 0), no None heading inside the detour, a STOP."""
    p = DecisionParams(resume_frames=1, **_NO_WAITS, blocked_timeout_s=0.0, min_turn_rad=0.8,
                       heading_tolerance_rad=0.05, bypass_distance_m=0.5, pass_distance_m=0.6)
    for mode in (Mode.TURNING, Mode.BYPASSING, Mode.RETURNING, Mode.PASSING, Mode.MERGING,
                 Mode.STOPPED):
        d = StopGoDecider(p)
        d.step(_go(0.0))
        d.step(_in(now=0.1, healthy=True, traversable=False, best_heading_rad=0.3))
        d.mode, d.path_heading, d.bypass_start = mode, 0.0, (0.0, 0.0)
        for xy, heading in (((1.0, 1.0), None), (None, 0.2), (None, None)):
            cmd = d.step(Inputs(now=0.2, healthy=True, traversable=True, best_heading_rad=0.3,
                                odometry_xy=xy, odometry_heading=heading))
            assert cmd.kind == "stop" and "odometry" in cmd.reason, (mode, cmd)
            assert d.mode is Mode.STOPPED
        d.held_detour = None
    d = StopGoDecider(DecisionParams(resume_frames=1))
    assert d.step(Inputs(now=0.0, healthy=True, traversable=True)).kind == "stop"  # no GO


def test_detour_turns_back_to_the_leg_and_passes_before_rejoining():
    """No obstacle distance measured: the pass is ``pass_distance_m`` long, then the host
    turns square toward the leg, drives onto its line and hands over."""
    p = DecisionParams(resume_frames=1, **_NO_WAITS, blocked_timeout_s=0.0, min_turn_rad=0.8,
                       heading_tolerance_rad=0.05, bypass_distance_m=0.5, pass_distance_m=0.6)
    d = StopGoDecider(p)
    d.step(_go(0.0, odometry_heading=0.0))
    d.step(_in(now=0.1, healthy=True, traversable=False, best_heading_rad=0.3,
                  odometry_heading=0.0))
    assert d.mode is Mode.TURNING and d.turn_target == 0.8 and d.pass_until is None
    d.step(_go(0.2, odometry_heading=0.8))                        # faced out: bypass
    assert d.mode is Mode.BYPASSING
    cmd = d.step(_go(0.3, odometry_heading=0.8, odometry_xy=(0.35, 0.36)))
    assert d.mode is Mode.RETURNING and cmd.w_radps < 0           # turning back, to the right
    cmd = d.step(_go(0.4, odometry_heading=0.4, odometry_xy=(0.35, 0.36)))
    assert d.mode is Mode.RETURNING
    cmd = d.step(_go(0.5, odometry_heading=0.01, odometry_xy=(0.35, 0.36)))
    assert d.mode is Mode.PASSING and cmd.v_mps > 0 and cmd.w_radps == 0
    cmd = d.step(_go(0.6, odometry_heading=0.0, odometry_xy=(0.7, 0.36)))
    assert cmd.kind == "drive" and d.mode is Mode.PASSING
    cmd = d.step(_go(0.7, odometry_heading=0.0, odometry_xy=(1.0, 0.36)))
    assert d.mode is Mode.MERGING and cmd.w_radps < 0             # square toward the line
    assert abs(d.turn_target + 1.5708) < 1e-3
    cmd = d.step(_go(0.8, odometry_heading=-1.0, odometry_xy=(1.0, 0.36)))
    assert d.mode is Mode.MERGING                                 # not square yet
    cmd = d.step(_go(0.9, odometry_heading=-1.56, odometry_xy=(1.0, 0.36)))
    assert d.mode is Mode.BYPASSING and cmd.v_mps > 0 and cmd.w_radps == 0
    cmd = d.step(_go(1.0, odometry_heading=-1.57, odometry_xy=(1.0, 0.10)))
    assert cmd.kind == "drive" and d.mode is Mode.BYPASSING       # not on the line yet
    cmd = d.step(_go(1.1, odometry_heading=-1.57, odometry_xy=(1.0, 0.01)))
    assert cmd.kind == "go" and d.mode is Mode.SEARCHING and d.path_heading is None


def _detour_to_the_pass(d, obstacle_m, heading=0.0):
    """Blocked with ``obstacle_m`` measured, out to the left, back to the leg's direction."""
    import math

    c, s = math.cos(heading), math.sin(heading)
    d.step(_go(0.0, odometry_heading=heading))
    d.step(_in(now=0.1, healthy=True, traversable=False, best_heading_rad=0.3,
               odometry_heading=heading, obstacle_m=obstacle_m))
    d.step(_go(0.2, odometry_heading=heading + 0.8))
    out = (0.5 * c - 0.5 * s, 0.5 * s + 0.5 * c)                # 0.5 along, 0.5 to the left
    d.step(_go(0.3, odometry_heading=heading + 0.8, odometry_xy=out))
    d.step(_go(0.4, odometry_heading=heading, odometry_xy=out))
    assert d.mode is Mode.PASSING
    return lambda along, left: (along * c - left * s, along * s + left * c)


def test_the_pass_ends_behind_the_measured_obstacle_whatever_the_leg_direction():
    import math

    p = DecisionParams(resume_frames=1, **_NO_WAITS, blocked_timeout_s=0.0, min_turn_rad=0.8,
                       heading_tolerance_rad=0.05, bypass_distance_m=0.5)
    for heading in (0.0, math.pi / 2, -2.5):
        for obstacle_m in (0.5, 1.0):
            d = StopGoDecider(p)
            at = _detour_to_the_pass(d, obstacle_m, heading)
            end = (p.camera_ahead_m + obstacle_m + p.assumed_depth_m + p.body_rear_m
                   + p.pass_clearance_m)
            assert d.pass_until == end
            d.step(_go(0.5, odometry_heading=heading, odometry_xy=at(end - 0.05, 0.5)))
            assert d.mode is Mode.PASSING, (heading, obstacle_m)
            cmd = d.step(_go(0.6, odometry_heading=heading, odometry_xy=at(end + 0.01, 0.5)))
            assert d.mode is Mode.MERGING and cmd.w_radps < 0, (heading, obstacle_m)


def test_still_blocked_toward_the_leg_passes_on_instead_of_cutting_in():
    p = DecisionParams(resume_frames=1, **_NO_WAITS, blocked_timeout_s=0.0, min_turn_rad=0.8,
                       heading_tolerance_rad=0.05, bypass_distance_m=0.5)
    d = StopGoDecider(p)
    _detour_to_the_pass(d, 0.5)
    end = d.pass_until
    d.step(_go(0.5, odometry_heading=0.0, odometry_xy=(end + 0.01, 0.5)))
    assert d.mode is Mode.MERGING
    # square toward the leg, but the obstacle is still there: back to the leg's direction
    cmd = d.step(_in(now=0.6, healthy=True, traversable=False, best_heading_rad=0.5,
                     odometry_heading=-1.57, odometry_xy=(end + 0.01, 0.5)))
    assert d.mode is Mode.RETURNING and cmd.w_radps > 0 and cmd.v_mps == 0
    assert abs(d.pass_until - (end + 0.01 + p.pass_step_m)) < 1e-9
    d.step(_go(0.7, odometry_heading=0.0, odometry_xy=(end + 0.01, 0.5)))
    assert d.mode is Mode.PASSING
    # blocked while driving onto the line: the same, never a GO beside the obstacle
    d.step(_go(0.8, odometry_heading=0.0, odometry_xy=(d.pass_until + 0.01, 0.5)))
    d.step(_go(0.9, odometry_heading=-1.57, odometry_xy=(d.pass_until + 0.01, 0.5)))
    assert d.mode is Mode.BYPASSING and d._merging
    cmd = d.step(_in(now=1.0, healthy=True, traversable=False, best_heading_rad=0.5,
                     odometry_heading=-1.57, odometry_xy=(d.pass_until + 0.01, 0.3)))
    assert cmd.kind == "drive" and d.mode is Mode.RETURNING and d.detours == 1


def test_detour_turn_uses_odometry_heading_and_a_minimum_angle():
    d = StopGoDecider(DecisionParams(resume_frames=1, **_NO_WAITS, blocked_timeout_s=0.0, min_turn_rad=0.8,
                                     heading_tolerance_rad=0.05))
    d.step(_go(0.0, odometry_heading=0.0))
    cmd = d.step(_in(now=0.1, healthy=True, traversable=False, best_heading_rad=-0.1,
                        odometry_heading=0.0))
    assert cmd.kind == "drive" and cmd.w_radps < 0   # turns right, toward the free side
    assert d.turn_target == -0.8                      # but at least the minimum angle
    # a slow loop: odometry, not elapsed time, says when the turn is done
    cmd = d.step(_in(now=5.0, healthy=True, traversable=True, odometry_heading=-0.3))
    assert d.mode is Mode.TURNING
    cmd = d.step(_in(now=5.1, healthy=True, traversable=True, odometry_heading=-0.79))
    assert d.mode is Mode.BYPASSING and cmd.v_mps > 0


def test_pattern_done_stops():
    d = StopGoDecider()
    assert d.step(_in(now=0, healthy=True, traversable=True, pattern_done=True)).kind == "stop"
    assert d.mode is Mode.DONE


def test_stream_health_alive_rate_valid():
    h = StreamHealth("camera", timeout_s=0.2, expected_hz=10)
    assert not h.ok(0.0) and "nothing valid" in h.why_not(0.0)
    for i in range(5):
        h.update(0.1 * i)
    assert h.ok(0.45)
    assert not h.ok(0.7) and "stale" in h.why_not(0.7)
    h.update(0.5)
    h.update(0.55, valid=False)
    assert not h.ok(0.56) and "invalid" in h.why_not(0.56)
    slow = StreamHealth("ground", timeout_s=5, expected_hz=10)
    for i in range(5):
        slow.update(1.0 * i)
    assert not slow.freq_ok(4.0) and "rate" in slow.why_not(4.0)


def test_a_detour_interrupted_by_bad_inputs_resumes_instead_of_rejoining():
    """A late STATUS beside the obstacle: STOP, then go on around it (a GO from there would
    send the base diagonally back to its leg, into the obstacle)."""
    p = DecisionParams(resume_frames=1, **_NO_WAITS, blocked_timeout_s=0.0, min_turn_rad=0.8,
                       heading_tolerance_rad=0.05, bypass_distance_m=0.5, pass_distance_m=0.6)
    d = StopGoDecider(p)
    d.step(_go(0.0))
    d.step(_in(now=0.1, healthy=True, traversable=False, best_heading_rad=0.3))
    d.step(_go(0.2, odometry_heading=0.8))
    assert d.mode is Mode.BYPASSING
    cmd = d.step(_in(now=0.3, healthy=False, traversable=True, reason="link: no fresh STATUS"))
    assert cmd.kind == "stop" and d.mode is Mode.STOPPED
    cmd = d.step(Inputs(now=0.4, healthy=True, traversable=True))  # no odometry yet
    assert cmd.kind == "stop"
    cmd = d.step(_go(0.5, odometry_heading=0.8, odometry_xy=(0.1, 0.1)))
    assert cmd.kind == "drive" and cmd.v_mps > 0 and d.mode is Mode.BYPASSING  # not "go"
