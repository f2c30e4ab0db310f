"""The slip recovery (robot/slip_recovery.py): the heading from the gyro, sent only on fresh data
from a stopped base, then the decider's usual path; bounded, and refused near remembered holes.

The loop-level tests drive into a spot where a post beside the front corner blocks the turn in
place (tests/test_slip_check.py's harness: the real loop, the real simulated base on a pty,
lock-step): the turn slips, the loop STOPs, sets the gyro's heading, and resumes only after
fresh clear frames; without the nudge the retried turn slips again and the mission ends; with
it the robot turns back, backs off along its track, and the turn then goes through.
"""

from __future__ import annotations

import math
from collections import deque
from types import SimpleNamespace

import numpy as np
import pytest

from robot.slip_recovery import RecoveryParams, SlipRecovery


class _Check:
    def __init__(self, heading=None) -> None:
        from robot.slip_check import SlipParams

        self.heading, self.restarted, self.params = heading, 0, SlipParams()

    def heading_at(self, t):
        return self.heading

    def restart(self) -> None:
        self.restarted += 1


class _Link:
    def __init__(self, refuse: Exception | None = None) -> None:
        self.sent: list[float] = []
        self.refuse = refuse

    def set_heading(self, h: float):
        if self.refuse is not None:
            raise self.refuse
        self.sent.append(h)
        return SimpleNamespace(value=round(h * 1000), ok=True)


def _status(state=4, v=0, w=0, heading=-0.25):
    return SimpleNamespace(state=state, v_mm_s=v, w_mrad_s=w, heading_mrad=round(heading * 1000),
                           x_mm=0, y_mm=0)


def test_the_heading_goes_out_only_from_a_stopped_base_on_a_newer_status_and_covered_gyro():
    chk, link = _Check(None), _Link()
    guard = SimpleNamespace(floor=deque([1, 2]), view=deque([3]),   # (no track: no nudge)
                            back_refused=lambda pose, dist: "no known track behind")
    rec = SlipRecovery(chk)
    assert rec.update("slip: x", False, 10.0, (1.0, 2.0, -0.25), None, None, link) == (
        None, "slip: recovering the heading")
    # the STATUS the slip was judged on (not newer), a moving base, a gyro not there yet
    for status, t in ((_status(), 10.0), (_status(state=2), 10.1), (_status(w=-600), 10.1),
                      (_status(), 10.1)):
        assert rec.update(None, False, 10.1, None, status, t, link, None, guard) == (
            None, "slip: recovering the heading")
    assert link.sent == [] and chk.restarted == 0
    chk.heading = -0.13
    assert rec.update(None, False, 10.2, None, _status(), 10.15, link, None, guard) == (None, None)
    assert link.sent == [-0.13] and chk.restarted == 1
    assert not guard.floor and not guard.view          # floor seen with the wrong heading: gone
    assert rec.done[0]["delta_rad"] == pytest.approx(0.12) and rec.done[0]["xy"] == (1.0, 2.0)
    assert rec.update(None, False, 10.3, None, _status(), 10.25, link) == (None, None)
    assert link.sent == [-0.13]                         # once


def test_a_slip_again_near_the_last_or_too_many_ends_the_mission():
    rec = SlipRecovery(_Check(0.0), RecoveryParams(retry_m=0.5, max_recoveries=2))
    rec.done = [{"xy": (1.0, 1.0)}]
    end = rec.on_slip("slip: y", (1.3, 1.2, 0.0), 5.0)
    assert end == "slip: y; again 0.36 m from the last slip (a recovery needs 0.5 m between)"
    assert rec.on_slip("slip: y", (1.6, 1.0, 0.0), 5.0) is None and rec.pending
    rec.pending, rec.done = None, [{"xy": (0.0, 0.0)}, {"xy": (5.0, 0.0)}]
    assert rec.on_slip("slip: z", (9.0, 0.0, 0.0), 6.0) == (
        "slip: z; 2 recoveries already (at most 2)")


def test_missing_ground_seen_near_the_robot_in_the_slips_window_refuses_the_heading_jump():
    from robot.hazard_memory import HazardMemory

    def memory(cell, seen_ago_s):
        mem = HazardMemory()
        mem.advance((0.0, 0.0, 0.0), 0.0)
        mem.moving_s = 10.0
        mem._cells[cell] = (10.0 - seen_ago_s, 0.0, 0.0, 0.0)
        return mem

    rec = SlipRecovery(_Check(0.0))
    # a cell ~0.45 m ahead seen 1.2 s ago (the 1-s window + 0.5 s): placed maybe with the slip
    end = rec.on_slip("slip: w", (0.0, 0.0, 0.0), 1.0, memory((4, 0), 1.2))
    assert end is not None and end.startswith("slip: w; not recovered: 1 remembered")
    # the same cell seen 3 s ago, when the odometry agreed with the gyro: back in place after it
    assert SlipRecovery(_Check(0.0)).on_slip("slip: w", (0.0, 0.0, 0.0), 1.0,
                                             memory((4, 0), 3.0)) is None
    # ~5.7 m away: the camera sees it again first
    assert SlipRecovery(_Check(0.0)).on_slip("slip: w", (0.0, 0.0, 0.0), 1.0,
                                             memory((40, 40), 0.0)) is None


def test_missing_ground_seen_while_the_base_stops_refuses_the_jump_before_it_is_sent():
    from robot.hazard_memory import HazardMemory

    mem = HazardMemory()
    mem.advance((0.0, 0.0, 0.0), 0.0)
    mem.moving_s = 10.0
    rec, link = SlipRecovery(_Check(0.1)), _Link()
    assert rec.on_slip("slip: v", (0.0, 0.0, 0.0), 1.0, mem) is None
    mem._cells[(4, 0)] = (10.0, 0.0, 0.0, 0.0)    # seen after the slip fired
    end, why = rec.update(None, False, 1.3, (0.0, 0.0, 0.0), _status(), 1.2, link, mem)
    assert end is not None and end.startswith("slip: v; not recovered: 1 remembered")
    assert link.sent == [] and why is None


def test_a_base_that_refuses_the_heading_or_a_recovery_that_cannot_finish_ends_it():
    rec = SlipRecovery(_Check(0.1))
    rec.on_slip("slip: r", (0.0, 0.0, 0.0), 1.0)
    end, why = rec.update(None, False, 1.2, None, _status(), 1.1, _Link(RuntimeError("NOT_STOPPED")))
    assert end == "slip: r; the base did not take the heading (NOT_STOPPED)" and why is None
    rec = SlipRecovery(_Check(None), RecoveryParams(timeout_s=2.0))
    rec.on_slip("slip: s", (0.0, 0.0, 0.0), 1.0)
    assert rec.update(None, False, 2.9, None, _status(), 2.8, _Link()) == (
        None, "slip: recovering the heading")
    assert rec.update(None, False, 3.1, None, _status(), 3.0, _Link())[0] == (
        "slip: s; not recovered within 2 s")


def test_the_check_gives_the_window_start_plus_the_gyro_integral_and_restarts():
    from robot.slip_check import SlipCheck

    chk = SlipCheck([0, 0, 1])
    dt = 1 / 240
    h, why = 0.0, None
    for k in range(30):                       # the odometry turns -0.6 rad/s, the gyro -0.1
        t0, t1 = k / 10, (k + 1) / 10
        t = np.arange(t0 + dt, t1 + 1e-9, dt)
        g = np.column_stack([t, 0 * t, 0 * t, np.full_like(t, -0.1)])
        h += -0.6 * 0.1
        why = chk.update(t1, (0.0, 0.0, round(h, 3)), g) or why
        if why:
            break
    assert why is not None
    t0, h0 = chk._hist[0][0], chk._hist[0][1]
    assert chk.heading_at(t1) == pytest.approx(h0 - 0.1 * (t1 - t0), abs=2e-3)
    assert chk.heading_at(t1 + 0.5) is None   # the gyro has not covered it yet
    chk.restart()
    assert chk.fired is None and not chk._hist and chk.restarts == 1


def test_a_blocked_turn_recovers_the_heading_and_resumes_only_on_fresh_clear_frames():
    from test_slip_check import _spot_run

    # (no track driven here, so no nudge: the retried turn meets the post again)
    recs, summary, true_yaw = _spot_run(True, 80)
    err = {r.t: math.remainder(r.odom[2] - true_yaw[round(r.t, 3)], 2 * math.pi)
           for r in recs if r.odom is not None}
    slip = next(r for r in recs if r.reason == "slip: recovering the heading")
    assert slip.command == "stop" and slip.mode == "stopped"
    assert abs(err[slip.t]) > 0.05                              # the odometry had lost the body
    done = summary["slip_recovery"]["recoveries"]
    assert len(done) == 1 and done[0]["reason"].startswith("slip: the odometry turned -")
    assert done[0]["nudge"] == "refused: off the track it drove"   # (it drove none here)
    after = [r for r in recs if r.t > done[0]["set_at"]]
    assert abs(err[after[0].t]) <= 0.03                        # the gyro's heading, to 3 cm/m
    # no GO from the slip until the decider's resume streak on fresh frames after the heading
    i = recs.index(slip)
    go = next(r for r in recs[i:] if r.command == "go")
    assert go.t > done[0]["set_at"] and go.reason == "clear"
    between = recs[i:recs.index(go)]
    assert all(r.command == "stop" for r in between)
    assert [r.reason for r in between[-2:]] == ["clear 1/3", "clear 2/3"]
    # the retried turn slips again on the spot: the honest end, the odometry still with the body
    assert recs[-1].mode == "gave up" and "again 0.00 m from the last slip" in recs[-1].reason
    assert abs(err[recs[-1].t]) <= 0.15
    assert summary["slip_check"]["restarts"] == 1


# -- the nudge: back along the track driven before the retried turn --------------------------------

class _Guard:
    """A motion guard's two calls: ``back`` what back_refused says, ``stop_after`` reverse
    commands let through before check refuses."""

    def __init__(self, back=None, stop_after=99) -> None:
        self.back, self.left, self.asked = back, stop_after, []
        self.floor, self.view = deque(), deque()

    def back_refused(self, pose, dist):
        self.asked.append((pose, dist))
        return self.back

    def check(self, cmd, ttl_s=0.3, leg=None):
        self.left -= 1
        return cmd if self.left >= 0 else type(cmd)("stop", reason="motion guard: off the track")


def _recovered(guard, params=None):
    """A recovery that has just set the heading -0.25 rad at (0, 0) with ``guard``."""
    from robot.decision_types import Command

    rec = SlipRecovery(_Check(-0.25), params)
    rec.update("slip: x", False, 10.0, (0.0, 0.0, -0.4), None, None, _Link())
    assert rec.update(None, False, 10.1, None, _status(heading=-0.4), 10.1, _Link(), None,
                      guard) == (None, rec.why_not())
    return rec, Command


def test_the_nudge_is_planned_only_on_a_track_the_guard_lets_it_follow():
    rec, _ = _recovered(_Guard(back="off the track it drove"))
    assert rec.nudging is None and rec.why_not() is None
    assert rec.done[-1]["nudge"] == "refused: off the track it drove"
    guard = _Guard()
    rec, _ = _recovered(guard)
    assert guard.asked == [((0.0, 0.0, -0.25), 0.10)]      # the heading just set, the whole way
    assert rec.why_not() == "slip: backing off 0.1 m along the track before the retry"
    rec, _ = _recovered(_Guard(), RecoveryParams(nudge_m=0.0))
    assert rec.nudging is None and "nudge" not in rec.done[-1]


def test_the_nudge_waits_for_the_new_heading_reverses_straight_and_stops_at_its_length():
    guard = _Guard()
    rec, Command = _recovered(guard)
    decided = Command("stop", reason=rec.why_not())
    # a STATUS still with the old heading: STOP, nothing judged yet
    assert rec.command(decided, (0.0, 0.0, -0.4), 10.2, guard, 0.3).kind == "stop"
    assert guard.left == 99
    cmds = [rec.command(decided, (-0.03 * k * math.cos(-0.25), -0.03 * k * math.sin(-0.25), -0.25),
                        10.3 + 0.1 * k, guard, 0.3) for k in range(5)]
    assert [(c.kind, c.v_mps, c.w_radps) for c in cmds[:4]] == [("drive", -0.08, 0.0)] * 4
    assert cmds[4].kind == "stop" and rec.nudging is None and rec.why_not() is None
    assert rec.done[-1]["nudge"] == "done, 0.120 m"
    # not nudging: the decider's command as it is
    assert rec.command(Command("go"), (0.0, 0.0, -0.25), 11.0, guard, 0.3).kind == "go"


def test_after_a_turn_that_slipped_the_nudge_first_turns_back_to_the_arrival_heading():
    from robot.motion_guard import GuardParams

    # the track: east along y = 0 to (0, 0), then footprints of the turn there (odometry
    # headings that ran ahead of the body)
    guard = _Guard()
    guard.p = GuardParams()
    guard.track = SimpleNamespace(poses=[(-0.3, 0.0, 0.0), (-0.1, 0.0, 0.0), (0.0, 0.0, 0.0),
                                         (0.0, 0.0, -0.2), (0.0, 0.0, -0.4)])
    rec, Command = _recovered(guard)
    assert rec.done[-1]["turn_back_rad"] == 0.25
    assert guard.asked == [((0.0, 0.0, 0.0), 0.10)]    # the reverse judged from east
    assert rec.why_not().startswith("slip: turning back")
    decided = Command("stop", reason=rec.why_not())
    cmds = [rec.command(decided, (0.0, 0.0, th), 10.2 + 0.1 * k, guard, 0.3)
            for k, th in enumerate((-0.25, -0.15, -0.05, -0.01))]
    assert [(c.kind, c.v_mps, c.w_radps) for c in cmds] == [("drive", 0.0, 0.3)] * 3 + [
        ("drive", -0.08, 0.0)]                          # then straight back, from where it is
    assert rec.why_not().startswith("slip: backing off")
    # a body that turned further than align_max_rad before it stopped: no turn back; a turn
    # back the guard refuses ends the nudge with STOP
    guard.asked.clear()
    guard.track.poses[3:] = [(0.0, 0.0, -0.5), (0.0, 0.0, -0.7)]
    rec, _ = _recovered(guard, RecoveryParams(align_max_rad=0.2))
    assert "turn_back_rad" not in rec.done[-1] and guard.asked == [((0.0, 0.0, -0.25), 0.10)]
    guard.left = 0
    rec, Command = _recovered(guard)
    assert rec.command(Command("stop"), (0.0, 0.0, -0.25), 10.2, guard, 0.3).kind == "stop"
    assert rec.nudging is None and rec.done[-1]["nudge"] == "refused: motion guard: off the track"


@pytest.mark.parametrize("case", ["refused", "no odometry", "timeout", "ended", "doubt"])
def test_the_nudge_ends_with_stop_when_refused_or_in_doubt(case):
    guard = _Guard(stop_after=1 if case == "refused" else 99)
    rec, Command = _recovered(guard)
    decided = Command("stop")
    assert rec.command(decided, (0.0, 0.0, -0.25), 10.2, guard, 0.3).kind == "drive"
    odom, now, ended = (-0.01, 0.0, -0.25), 10.3, False
    if case == "no odometry":
        odom = None
    elif case == "timeout":
        now = 10.1 + RecoveryParams().nudge_timeout_s + 0.01
    elif case == "ended":
        ended = True
    doubt = "camera: stale" if case == "doubt" else None
    cmd = rec.command(decided, odom, now, guard, 0.3, ended=ended, doubt=doubt)
    assert cmd.kind == "stop" and rec.nudging is None
    want = {"refused": "refused: motion guard: off the track", "no odometry": "no odometry",
            "timeout": f"not done within {RecoveryParams().nudge_timeout_s:g} s",
            "ended": "mission ended",
            "doubt": "stopped: camera: stale"}[case]
    assert rec.done[-1]["nudge"] == want


def _drive_in(nudge_m: float):
    """The blocked spot driven into as a mission does (a pass east along a leg, then the turn
    in place to the next leg, south, with a post 2 cm off the right side beside the front
    corner), through the real loop and simulated base."""
    from firmware_link.patterns import PatternKind, SearchPattern
    from test_slip_check import _spot_run

    cams: list = []
    # the pattern's second leg (0.3 m east) ends at (0.8, -0.5); its third leg (1 m south)
    # needs the turn in place there
    recs, summary, true_yaw = _spot_run(
        True, 160, post=(0.95, -0.72),
        pattern=SearchPattern(PatternKind.PARALLEL_TRACK, 1.0, legs=3, speed_mps=0.3,
                              start_heading_rad=0.0, area_m=(1.3, 2.0)),
        params=RecoveryParams(nudge_m=nudge_m), camera_out=cams)
    return recs, summary, true_yaw, {round(t, 3): (x, y) for t, x, y in cams[0].true_xy}, cams[0]


def test_a_blocked_turn_driven_into_without_the_nudge_slips_again_and_ends():
    recs, summary, _, _, _ = _drive_in(0.0)
    done = summary["slip_recovery"]["recoveries"]
    assert len(done) == 1 and "nudge" not in done[0]
    assert recs[-1].mode == "gave up" and "from the last slip" in recs[-1].reason


def test_a_blocked_turn_driven_into_turns_back_nudges_along_its_track_and_then_goes_through():
    recs, summary, true_yaw, true_xy, cam = _drive_in(0.10)
    done = summary["slip_recovery"]["recoveries"]
    assert len(done) == 1 and done[0]["nudge"].startswith("done, 0.1")
    # the turn back: in place, toward the heading it arrived with (east), by the gyro's measure
    back = [r for r in recs if r.reason.startswith("slip: turning back")]
    turning = [r for r in back if r.command == "drive"]
    assert turning and all((r.v, r.w) == (0.0, 0.3) for r in turning)
    assert 0.05 <= done[0]["turn_back_rad"] <= 0.2, done[0]
    nudge = [r for r in recs if r.reason.startswith("slip: backing off")]
    moving = [r for r in nudge if r.command == "drive"]
    # then only straight reverse at the guard's speed, and only after the heading was set
    assert moving and all((r.v, r.w) == (-0.08, 0.0) for r in moving)
    assert all(r.command in ("drive", "stop") for r in nudge)
    assert turning[0].t > done[0]["set_at"] and moving[0].t > turning[-1].t
    assert abs(true_yaw[round(moving[0].t, 3)]) <= 0.03      # east again, by the true pose
    # the body went back along the track it drove in on (east): west, by the true pose, about
    # the nudge's length
    a, b = true_xy[round(moving[0].t, 3)], true_xy[round(nudge[-1].t, 3)]
    assert 0.07 <= a[0] - b[0] <= 0.13 and abs(a[1] - b[1]) <= 0.02, (a, b)
    # no GO, no turn while nudging; after it, the decider's streak, then the turn goes through
    i = recs.index(nudge[-1])
    go = next(r for r in recs[i:] if r.command == "go")
    assert [r.reason for r in recs[i + 1:recs.index(go)]][-2:] == ["clear 1/3", "clear 2/3"]
    assert recs[-1].mode == "done", recs[-1].reason
    turned = math.remainder(true_yaw[round(recs[-1].t, 3)] - true_yaw[round(go.t, 3)], 2 * math.pi)
    assert turned < -1.0, turned
    assert summary["slip_check"]["fired"] is None
    # one collision: the chassis meeting the post, the slip's cause (none after the nudge)
    hits = [e for e in cam.world.safety.events if e[0] == "collision"]
    assert len(hits) == 1 and hits[0][1] < done[0]["set_at"]
