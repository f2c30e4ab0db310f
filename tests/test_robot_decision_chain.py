"""Chained detour turns keep to the side of the leg the detour went out on (seed 22's closed
loop on main, 118-246 s in front of the drop on leg 4: a classifier STOP, out left, blocked,
then chained turns toward the freest heading that went back across the leg's line, out right,
and left again, to stop 130 s later where it began)."""

from __future__ import annotations

import math

import pytest

from robot.decision import DecisionParams, Inputs, Mode, StopGoDecider, _wrap

LEG = ((0.0, 0.0), (2.4, 0.0))   # the leg along +x: left of it is +y


def _in(t, trav=False, xy=(0.0, 0.0), th=0.0, **kw):
    kw.setdefault("leg_line", LEG)
    return Inputs(now=t, healthy=True, traversable=trav, odometry_xy=xy, odometry_heading=th, **kw)


def _out_left(p: DecisionParams) -> StopGoDecider:
    """A detour begun on the leg's line by a classifier STOP (nothing measured), out to the left."""
    d = StopGoDecider(p)
    t = 0.0
    while d.mode is not Mode.TURNING:
        d.step(_in(t, best_heading_rad=0.5, obstacle_m=None, leg_remaining_m=2.4))
        t += 0.1
        assert t < 10.0
    assert d.turn_target > 0
    return d


def _chained_turn(d, t, xy, th, best, mode=Mode.BYPASSING, **kw):
    """The detour at ``mode`` on (xy, th), blocked with the freest heading ``best``: step until
    a new turn begins; returns the heading it aims at."""
    d.mode, d.bypass_start, d.turn_started = mode, xy, t
    started = d.turn_started
    for i in range(100):
        cmd = d.step(_in(t + 0.1 * i, xy=xy, th=th, best_heading_rad=best, **kw))
        assert cmd.v_mps == 0    # never drives on a veto
        if d.mode is Mode.TURNING and d.turn_started != started:
            return _wrap(th + d.turn_target)
    raise AssertionError("no chained turn")


def test_blocked_out_left_a_chained_turn_never_aims_back_across_the_legs_line():
    # 145.6-148.6 s: 0.64 m left of leg 4 and 0.38 m short of where the detour began, driving
    # diagonally toward the line (rel -0.8 rad), the remembered drop blocks it; the freest
    # heading is to the right. On main the turn went to -1.6 rad (square at the line) and the
    # robot drove back across it.
    p = DecisionParams()
    d = _out_left(p)
    aim = _chained_turn(d, 5.0, (-0.38, 0.64), -0.8, best=-0.5)
    assert aim >= -p.heading_tolerance_rad, aim     # on the left half: along the leg or out
    assert aim == pytest.approx(0.0, abs=1e-9)      # the same turn the other way: the leg's heading


@pytest.mark.parametrize("best", [0.5, -0.5])
def test_facing_the_line_square_a_chained_turn_goes_round_to_the_legs_heading(best):
    # 153.6-156.6 s: 0.1 m left of the line, facing it square (rel -pi/2); either 0.8 rad turn
    # still aims at the line (on main: +0.8 to rel -0.77, and it drove 0.25 m across it).
    p = DecisionParams()
    d = _out_left(p)
    aim = _chained_turn(d, 5.0, (-0.38, 0.1), -math.pi / 2, best=best)
    assert aim == pytest.approx(0.0, abs=1e-9)


def test_blocked_facing_the_legs_heading_a_chained_turn_goes_out_not_across():
    # 128.9-131.9 s and 195.4-198.4 s: turned back to the leg's heading beside the drop, blocked
    # (classifier): the freest heading to the right would cross the line.
    p = DecisionParams()
    d = _out_left(p)
    aim = _chained_turn(d, 5.0, (-0.34, 0.58), 0.0, best=-0.5, mode=Mode.RETURNING)
    assert aim == pytest.approx(p.min_turn_rad)


def test_a_turn_on_past_max_turn_s_keeps_to_the_side_then_sweeps_the_other_way():
    # 136.8-144.2 s: a right turn faced the leg's heading, looked, and turned on 0.8 rad to the
    # right (toward the line), then drove that way. Blocked all round on its side at one
    # place, the turns sweep its half edge to edge, then go on past the line as before (a
    # corner is escaped by rotating).
    p = DecisionParams()
    d = _out_left(p)
    xy, th, t = (-0.34, 0.58), 0.0, 5.0
    # the right turn from rel +0.8 has faced its target, the leg's heading
    d.mode, d.turn_started, d.turn_from, d.turned, d.turn_target = Mode.TURNING, t, 0.8, -0.8, -0.8
    d._faced = d._faced_at = t
    aims = [(t, 0.0)]
    for i in range(int(60 / 0.1)):
        cmd = d.step(_in(t + 0.1 * i, xy=xy, th=th, best_heading_rad=-0.5))
        assert cmd.kind == "drive" and cmd.v_mps == 0
        th = _wrap(th + cmd.w_radps * 0.1)
        if d.turn_from is not None and (not aims or aims[-1][0] != d.turn_started):
            aims.append((d.turn_started, _wrap(d.turn_from + d.turn_target)))
    headings = [a for _, a in aims[1:]]
    assert headings[0] == pytest.approx(p.min_turn_rad, abs=0.15)   # never on to -0.8: the other way
    first_cross = next(i for i, a in enumerate(headings) if a < -p.heading_tolerance_rad)
    on_side = headings[:first_cross]
    assert max(on_side) > math.pi / 2   # its whole half looked at first (out and back along)
    assert len(on_side) >= 4


def test_something_standing_in_the_way_out_frees_the_side():
    # Facing out left (rel +0.8) with something standing 0.4 m ahead: the way out is measured
    # blocked; the freest heading (right, a quarter turn) is followed as before.
    p = DecisionParams()
    aims = {}
    for ob in (None, 0.4):
        d = _out_left(p)
        aims[ob] = _chained_turn(d, 5.0, (0.0, 0.4), 0.8, best=-math.pi / 2, obstacle_m=ob)
    assert aims[None] == pytest.approx(0.8 + math.pi / 2)   # the other way: out, not across
    assert aims[0.4] == pytest.approx(0.8 - math.pi / 2)


def test_the_side_is_forgotten_when_the_detour_rejoins():
    p = DecisionParams(planned_wait_s=0.0)
    d = _out_left(p)
    d._forget_leg()
    assert d.side is None
    # the next detour, begun from the line, may go right
    d.mode = Mode.STOPPED
    t = 20.0
    while d.mode is not Mode.TURNING:
        d.step(_in(t, xy=(1.5, 0.0), best_heading_rad=-0.5, obstacle_m=None, leg_remaining_m=0.9))
        t += 0.1
    assert d.turn_target < 0 and d.side == -1.0


def _look(p, clear_after=None, lag_steps=4, t_end=20.0):
    """An unplanned detour turn (classifier STOP, nothing measured, no leg known) blocked on
    every heading, unless ``clear_after`` s after it first faced its target; the base turns as
    told ``lag_steps`` steps late. Returns (time it first faced, time of the next turn on or
    None, the first drive's heading or None)."""
    d = StopGoDecider(p)
    th, dt, queue, faced_t, first_target = 0.0, 0.1, [0.0] * lag_steps, None, None
    for i in range(int(t_end / dt)):
        t = dt * i
        trav = faced_t is not None and clear_after is not None and t - faced_t >= clear_after
        cmd = d.step(Inputs(now=t, healthy=True, traversable=trav, odometry_xy=(0.0, 0.0),
                            odometry_heading=th, best_heading_rad=-1.0, obstacle_m=math.inf))
        if d.mode is Mode.TURNING and first_target is None:
            first_target, started = d.turn_target, d.turn_started
        if first_target is not None and faced_t is None and \
                abs(first_target - th) <= p.heading_tolerance_rad:
            faced_t = t
        if cmd.v_mps > 0:
            return faced_t, None, th
        if first_target is not None and d.turn_started != started:
            return faced_t, t, None
        queue.append(cmd.w_radps if cmd.kind == "drive" else 0.0)
        th += queue.pop(0) * dt
    raise AssertionError("neither a turn on nor a drive")


def test_a_turn_blocked_after_facing_looks_look_s_then_turns_on_not_until_max_turn_s():
    # Seed 22 on main: each 0.8 rad step was 1.3 s turning and 4.8 s looking (max_turn_s 6 s
    # from the turn's start); seeds 21/22: every view that cleared while looking did so within
    # 0.5 s of facing.
    p = DecisionParams()
    assert p.look_s < p.max_turn_s - 2.0
    faced, turned_on, _ = _look(p)
    assert faced is not None and turned_on is not None
    assert p.look_s - 0.05 <= turned_on - faced <= p.look_s + 0.25, (faced, turned_on)


def test_a_view_that_clears_while_looking_is_taken_on_the_heading_faced():
    p = DecisionParams()
    faced, turned_on, heading = _look(p, clear_after=p.look_s - 0.5)
    assert turned_on is None and heading is not None
    assert abs(heading - (-1.0)) <= p.heading_tolerance_rad + 4 * 0.1 * p.turn_rate_radps
