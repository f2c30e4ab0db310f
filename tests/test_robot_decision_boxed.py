"""A detour boxed in at one place remembers it past a rejoin (seed 23's closed loop on main
6eec817: stopped on leg 3 by its remembered drop at (0.74, -1.22), out to the widest offset on
-y, boxed in there, back onto the leg, rejoined, stopped by the same drop and out the same way
again; rejoins at 48.6, 89.5, 138.1, 179.8 s, 45 s a round, the boxed-in clock restarted by each
rejoin: it neither got on nor gave up). Kinematic: the decider and a base that turns and drives
as told, the views from a map of what the run's frames said blocked."""

from __future__ import annotations

import math

from robot.boxed_in import GIVE_UP, HOLD, BoxedIn
from robot.decision import DecisionParams, Inputs, Mode, StopGoDecider, _wrap

LEG = ((1.2, -1.2), (-1.2, -1.2))          # seed 23's leg 3, heading pi: left of it is -y
DROP = (-0.87, 0.0, -1.58, -0.82)          # seed 23's drop (x0, x1, y0, y1)
# At the widest offset on -y (y -2.3) the run's frames facing the leg's heading said stop
# (classifier and remembered-negative) every time: that side is blocked too.
LEFT_BLOCK = (-0.87, 0.55, -2.7, -2.0)
RIGHT_BLOCK = (-0.87, 0.55, -0.4, 0.3)     # for the boxed-on-both-sides case


def _blocked(x, y, th, boxes):
    """Something in a 0.4 m wide corridor from 0.2 to 0.8 m ahead lies in a box."""
    c, s = math.cos(th), math.sin(th)
    for ahead in (0.2, 0.35, 0.5, 0.65, 0.8):
        for side in (-0.2, 0.0, 0.2):
            px, py = x + ahead * c - side * s, y + ahead * s + side * c
            if any(x0 <= px <= x1 and y0 <= py <= y1 for x0, x1, y0, y1 in boxes):
                return True
    return False


def _mission(boxes, t_end=400.0, dt=0.1):
    """From the run's stop at 50.0 s (odometry (0.74, -1.22) heading -3.06): the decider, and a
    base that on GO turns to the leg's heading and follows it. Returns the decider, the
    commands (t, cmd, mode, x, y) and the rejoins' times."""
    d = StopGoDecider(DecisionParams())
    x, y, th, t, base = 0.74, -1.22, -3.06, 0.0, False
    log, rejoins = [], []
    while t < t_end and d.mode is not Mode.GAVE_UP:
        trav = not _blocked(x, y, th, boxes)
        cmd = d.step(Inputs(now=t, healthy=True, traversable=trav, odometry_xy=(x, y),
                            odometry_heading=th, best_heading_rad=None if trav else 0.8,
                            reason="" if trav else "remembered-negative", leg_line=LEG,
                            inside_side=-1.0, leg_remaining_m=x + 1.2))
        log.append((t, cmd, d.mode, x, y))
        if cmd.kind == "go":
            base = True
            rejoins += [t] if cmd.reason == "rejoin pattern" else []
        elif cmd.kind in ("stop", "drive"):
            base = False
        v, w = (cmd.v_mps, cmd.w_radps) if cmd.kind == "drive" else (0.0, 0.0)
        if base:   # the base's follower: to the leg's heading, then along it
            err = _wrap(math.pi - th)
            v, w = (0.3, 0.0) if abs(err) < 0.05 else (0.0, math.copysign(0.6, err))
        th = _wrap(th + w * dt)
        x, y = x + v * dt * math.cos(th), y + v * dt * math.sin(th)
        if base and x < DROP[0] - 0.2:
            break   # the base drives the leg on past the drop
        t += dt
    return d, log, rejoins


def _outs(log):
    """The sides (by odometry y: -1 for -y, +1 for +y) the robot drove out to, in turn."""
    sides = []
    for _, _, _, _, y in log:
        s = -1 if y < LEG[0][1] - 0.5 else (1 if y > LEG[0][1] + 0.5 else 0)
        if s and (not sides or sides[-1] != s):
            sides.append(s)
    return sides


def _into(log, box):
    x0, x1, y0, y1 = box
    return [(t, x, y) for t, _, _, x, y in log if x0 < x < x1 and y0 < y < y1]


def test_boxed_in_on_one_side_the_detour_from_that_place_again_goes_round_the_other():
    d, log, rejoins = _mission([DROP, LEFT_BLOCK])
    sides = _outs(log)
    # out on -y once (as the run), boxed in, back; then round the +y side, not -y again
    assert sides[:2] == [-1, 1], sides
    assert sides.count(-1) == 1, sides
    assert d.mode is not Mode.GAVE_UP
    assert log[-1][3] < DROP[0], log[-1]          # got past the drop along the leg
    assert not _into(log, DROP)                    # never over the drop
    assert len(rejoins) >= 2


def test_boxed_in_on_both_sides_of_one_place_the_mission_is_given_up_not_cycled():
    d, log, rejoins = _mission([DROP, LEFT_BLOCK, RIGHT_BLOCK], t_end=600.0)
    assert d.mode is Mode.GAVE_UP, (d.mode, _outs(log))
    gave = next(t for t, _, m, _, _ in log if m is Mode.GAVE_UP)
    sides = _outs(log)
    assert sides.count(-1) == 1 and sides.count(1) == 1, sides
    assert len(rejoins) <= 2, rejoins
    # one round a side (each ~45 s in the run), not the run's four rounds and on
    assert gave < 3 * (DecisionParams().boxed_give_up_s + 45.0), gave
    assert not _into(log, DROP)
    assert all(c.kind == "stop" for t, c, _, _, _ in log if t >= gave)


def test_boxed_in_clock_and_sides_survive_a_rejoin_on_a_known_leg_not_without_one():
    p = DecisionParams()
    frame = (0.3, -p.max_offset_m)        # at the widest offset on the right (-1)
    for leg, kept in ((LEG, True), (None, False)):
        b = BoxedIn(p)
        assert b.check(frame, 0.35, leg, 10.0) is None            # the clock starts
        assert b.check(frame, 0.35, leg, 12.0) == HOLD
        b.rejoined()
        later = 10.0 + p.boxed_give_up_s + 1.0
        # stopped again a little further on (within boxed_progress_m): the same place
        assert b.expired(0.35 + 0.6 * p.boxed_progress_m, leg, later) is kept
        assert (b.since is not None) is kept
    b = BoxedIn(p)
    b.check(frame, 0.35, LEG, 10.0)
    b.rejoined()
    assert b.side_here(0.4, LEG, -1.0, 20.0) == 1.0    # the other side, clock restarted
    assert b.since == 20.0
    assert b.side_here(0.4, LEG, 1.0, 21.0) == 1.0      # not failed there yet
    b.check((0.3, p.max_offset_m), 0.4, LEG, 30.0)     # boxed in on the left too
    assert b.side_here(0.4, LEG, -1.0, 40.0) is None    # both: give up
    # further on along the leg, or on another leg: a new place
    assert b.side_here(0.35 + p.boxed_progress_m + 0.01, LEG, -1.0, 41.0) == -1.0
    assert b.since is None and not b.failed
    b.check(frame, 0.35, LEG, 50.0)
    assert b.check(frame, 0.35, LEG, 50.0 + p.boxed_give_up_s) == GIVE_UP


def test_a_planned_detour_from_a_place_boxed_in_on_its_side_goes_round_the_other():
    from robot.sim.detour_check import Extent
    p = DecisionParams(blocked_timeout_s=0.5)
    ext = Extent(0.5, 0.9, 0.3, 0.5)     # narrower on the left (-y here): the plan's side
    for boxed, want in (((), 1.0), ((1.0,), -1.0), ((1.0, -1.0), None)):
        d = StopGoDecider(p)
        for i, side in enumerate(boxed):   # boxed in at the widest offset there before
            d.boxed.check((0.4, side * p.max_offset_m), 0.46, LEG, 10.0 * i)
        d.boxed.rejoined()
        cmd = None
        for i in range(20):
            cmd = d.step(Inputs(now=30.0 + 0.1 * i, healthy=True, traversable=False,
                                odometry_xy=(0.74, -1.2), odometry_heading=math.pi,
                                best_heading_rad=0.0, negative_extent=ext, leg_line=LEG,
                                inside_side=-1.0, leg_remaining_m=1.94))
            if d.mode is not Mode.STOPPED:
                break
        if want is None:
            assert d.mode is Mode.GAVE_UP and cmd.kind == "stop", (d.mode, cmd)
        else:
            assert d.planned and cmd.w_radps * want > 0, (boxed, d.mode, cmd)


# -- a detour that came back to its place without getting round is a failed way, widest or not --
def test_a_detour_that_came_back_short_of_progress_fails_its_side_there():
    p = DecisionParams()
    b = BoxedIn(p)
    # rejoined further on than boxed_progress_m: it got round, nothing counted
    assert not b.came_back(0.4 + p.boxed_progress_m, LEG, 0.4, 1.0) and b.at is None
    assert not b.came_back(0.45, None, 0.4, 1.0)        # no known leg: no place to tell
    assert b.came_back(0.45, LEG, 0.4, 1.0)              # back 5 cm on: +1 failed here
    assert b.since is None                                # a place with no clock running
    assert b.side_here(0.5, LEG, 1.0, 10.0) == -1.0      # the other side ...
    assert b.since is None                                # ... and no clock started by it
    assert b.side_here(0.4 + p.boxed_progress_m + 0.01, LEG, 1.0, 11.0) == 1.0   # further on
    assert b.at is None and not b.failed                  # ... a new place
    b.came_back(0.45, LEG, 0.4, 1.0)
    b.came_back(0.3, LEG, 0.4, -1.0)                      # round the other side, back again
    assert b.side_here(0.42, LEG, 1.0, 20.0) is None      # both: give up
    assert b.side_here(0.42, ((0.0, 0.0), (1.0, 0.0)), 1.0, 20.0) == 1.0   # another leg
    # boxed in at the widest offset after coming back there: the same place, both sides
    b = BoxedIn(p)
    b.came_back(0.45, LEG, 0.4, 1.0)
    assert b.check((0.1, -p.max_offset_m), 0.35, LEG, 30.0) is None and b.failed == {1.0, -1.0}
    assert b.at == 0.4 and b.since == 30.0
    # begun behind the place it was boxed in at: back short of that place is short too
    b = BoxedIn(p)
    b.check((0.1, -p.max_offset_m), 0.5, LEG, 10.0)          # boxed in on -1 at 0.5
    assert b.came_back(0.3 + p.boxed_progress_m + 0.1, LEG, 0.3, 1.0)   # began 0.3, back 0.65
    assert b.failed == {1.0, -1.0}


LEG1 = ((0.0, 0.0), (1.2, 0.0))     # a leg heading +x, its end 1.2 m on
AHEAD = (1.6, 1.9, -0.3, 0.3)       # classifier STOPs beyond its end, facing the leg's way


def test_a_detour_back_at_its_place_short_of_the_widest_offset_goes_round_the_other_side_next():
    # Stopped 0.2 m before LEG1's end: the leg's end bounds the pass, so the detour (out on +y,
    # the freest heading) turns back toward the line there, 0.8 m out, and rejoins 0.24 m on
    # (no widest offset). A base that keeps the leg and turns to its heading is stopped again
    # there. cd4edc2: out on +y again (nothing counted); now round -y.
    d = StopGoDecider(DecisionParams())
    x, y, th, t, base, log = 1.0, 0.0, 0.0, 0.0, False, []
    while t < 120.0:
        trav = not _blocked(x, y, th, [AHEAD])
        cmd = d.step(Inputs(now=t, healthy=True, traversable=trav, odometry_xy=(x, y),
                            odometry_heading=th, best_heading_rad=None if trav else 1.5,
                            reason="" if trav else "classifier", leg_line=LEG1,
                            inside_side=-1.0, leg_remaining_m=1.2 - x))
        log.append((t, cmd, d.mode, x, y))
        base = cmd.kind == "go" or (base and cmd.kind == "none")
        v, w = (cmd.v_mps, cmd.w_radps) if cmd.kind == "drive" else (0.0, 0.0)
        if base:
            v, w = (0.3, 0.0) if abs(th) < 0.05 else (0.0, math.copysign(0.6, -th))
        th = _wrap(th + w * 0.1)
        x, y, t = x + v * 0.1 * math.cos(th), y + v * 0.1 * math.sin(th), t + 0.1
    rejoins = [i for i, (_, c, _, _, _) in enumerate(log) if c.reason == "rejoin pattern"]
    assert len(rejoins) >= 2, rejoins
    first, second = log[:rejoins[0]], log[rejoins[0]:rejoins[1]]
    p = DecisionParams()
    assert 0.3 < max(y for *_, y in first) < p.max_offset_m - p.rejoin_tolerance_m
    assert log[rejoins[0]][3] < 1.0 + p.boxed_progress_m      # back at its place
    assert max(y for *_, y in second) < 0.05 < -min(y for *_, y in second)   # round -y
    assert not _into(log, AHEAD)


def test_the_other_side_gets_its_own_clock_also_when_the_freest_heading_chose_it():
    # cd4edc2: the clock restarted only when side_here turned the detour round; seed 21's
    # corner (test below) chose the east by its freest heading after the west was boxed in
    # at 38.4 s, and the east had 32 s of the 45 before the give-up.
    p = DecisionParams()
    b = BoxedIn(p)
    b.check((0.1, -p.max_offset_m), 0.35, LEG, 10.0)   # boxed in on -1: the clock from 10 s
    b.rejoined()
    assert b.side_here(0.36, LEG, 1.0, 30.0) == 1.0
    assert b.since == 30.0
    assert not b.expired(0.36, LEG, 30.0 + p.boxed_give_up_s - 1.0)
    # its time out on the other side, not at its widest offset (s11-cycle2's seed 21 at
    # 107.2 s, 0.8 m out on +1): the reason says one side was boxed in, not "at the widest"
    assert b.expired(0.36, LEG, 30.0 + p.boxed_give_up_s) and "(one side)" in b.why()
    assert b.check((0.1, p.max_offset_m), 0.36, LEG, 70.0) is None   # then its widest too
    assert "(both sides)" in b.why()



# -- seed 21 with the stall fix (s11-stall, /tmp run): the corner at leg 1's end ----------------
# Turning into leg 2 (heading -pi/2) at (1.19, 0.0) the classifier stopped it facing the ridge's
# crest (5.2, 59.1, 102.1, 189.0 s, headings -0.73..-0.83); every detour went out west (the
# freest heading, right of leg 2), was stopped by the crest facing south, out to the widest
# offset (x 0.08-0.09), back east onto leg 2's line at its start and rejoined (58.5, 101.5,
# 188.4 s): the same corner, the same turn, the same STOP. The crest read as blocked from every
# pose south of y -0.6 (CREST); the drop is the world's.
CREST21 = (-1.5, 2.6, -0.9, -0.6)
DROP21 = (-0.8, 0.0, -1.65, -0.75)


def _corner21(t_end=400.0):
    from firmware_link.patterns import PatternKind, SearchPattern, waypoints
    from firmware_link.simbase import PatternExecutor

    pat = SearchPattern(kind=PatternKind.EXPANDING_SQUARE, spacing_m=1.2, legs=4,
                        speed_mps=0.3, start_heading_rad=0.0)
    pts = waypoints(pat)
    d, ex = StopGoDecider(DecisionParams()), PatternExecutor(pat, (0.0, 0.0))
    ex.leg = 1
    x, y, th, t, going, v, w = 1.183, 0.0, -0.832, 5.2, False, 0.0, 0.0   # the run at 5.2 s
    log = []
    while t < t_end and d.mode is not Mode.GAVE_UP and not ex.done:
        trav = not _blocked(x, y, th, [CREST21, DROP21])
        (ax, ay), (bx, by) = pts[ex.leg], pts[ex.leg + 1]
        cmd = d.step(Inputs(now=t, healthy=True, traversable=trav, odometry_xy=(x, y),
                            odometry_heading=th, best_heading_rad=None if trav else -0.8,
                            reason="" if trav else "classifier", leg_line=(pts[ex.leg],
                            pts[ex.leg + 1]), inside_side=-1.0,
                            leg_remaining_m=math.hypot(bx - ax, by - ay) - ex.along(x, y)))
        log.append((t, cmd, d.mode, x, y))
        going = cmd.kind == "go" or (going and cmd.kind == "none")
        v, w = (cmd.v_mps, cmd.w_radps) if cmd.kind == "drive" else (0.0, 0.0)
        for _ in range(5):
            v, w = ex.command((x, y, th), 1.0, 2.5) if going else (v, w)
            x, y, th = x + v * 0.02 * math.cos(th), y + v * 0.02 * math.sin(th), _wrap(th + w * 0.02)
        t += 0.1
    return d, log


def test_seed_21s_corner_west_once_then_east_then_an_honest_give_up_not_the_same_way_again():
    d, log = _corner21()
    rejoin = next(i for i, (_, c, _, _, _) in enumerate(log) if c.reason == "rejoin pattern")
    xs = [x for _, _, _, x, _ in log]
    assert min(xs[:rejoin]) < 0.15          # out west to the widest offset first, as the run
    assert min(xs[rejoin:]) > 0.3           # never out west that far again (the run: 3 times)
    assert max(xs[rejoin:]) > 2.0           # round the east side instead
    assert d.mode is Mode.GAVE_UP
    gave = next(i for i, (_, _, m, _, _) in enumerate(log) if m is Mode.GAVE_UP)
    assert log[gave][0] < 5.2 + 3 * DecisionParams().boxed_give_up_s, log[gave][0]
    assert not _into(log, DROP21)
    assert all(c.kind == "stop" and c.reason == d.gave_up_why for _, c, _, _, _ in log[gave:])


def test_after_the_guards_give_up_later_steps_name_the_guard_not_boxed_in():
    # cd4edc2: the give-up's own step said "gave up: every turn refused ...", every step after
    # it "gave up: boxed in at the widest offset" (step()), though it never was.
    from robot.motion_guard import GuardParams
    from test_motion_guard import _turn_beside

    _, reasons, guard = _turn_beside((-1.2, 0.5, -0.5, 0.5), 1.2, True,
                                     seconds=GuardParams().stuck_s + 25)
    gave = [i for i, r in enumerate(reasons) if r.startswith("gave up")]
    assert gave and len(reasons) - gave[0] > 10, len(reasons)
    assert guard.gave_up and all(guard.gave_up in r for r in reasons[gave[0]:])
    assert not any("boxed in" in r for r in reasons)
