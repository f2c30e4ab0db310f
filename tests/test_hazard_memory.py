"""The remembered negative obstacle (robot/hazard_memory.py) on synthetic sequences: a drop seen
while driving at it, its edge gone under the blind zone, turns in place, forgetting."""

import math
from types import SimpleNamespace

import pytest

from robot.hazard_memory import HazardMemory, MemoryParams, Sighting, sighting_of

P = MemoryParams()
BLIND = 0.49   # the sim rig's nearest visible ground, from the camera's point
EDGE_X = 2.0   # a drop's near edge across the odometry x axis (odometry point's metres)


def _frame_at(x: float, heading: float = 0.0, y: float = 0.0) -> Sighting:
    """What a frame from pose (x, y, heading) reports of a drop that fills x >= EDGE_X: seen
    from beyond the blind zone, missing ground at its edge (remembered within 0.65 m: a sure
    edge); under the blind zone, nothing sure -- the ambiguous kind, with no floor vouched for
    (the frame's nearest missing ground is its first visible row)."""
    cam = x + P.camera_ahead_m * math.cos(heading)
    if abs(heading) > 0.3:            # looking along the edge or away: floor in its corridor
        return Sighting(None, (BLIND + P.clear_margin_m, P.clear_within_m))
    edge = EDGE_X - cam
    if edge < BLIND:
        return Sighting(None, None)
    hazard = (edge, math.inf) if edge < P.record_within_m else None
    return Sighting(hazard, (BLIND + P.clear_margin_m, edge) if edge > 0.52 else None)


def _drive_to(mem: HazardMemory, x_end: float, t0: float = 0.0, step: float = 0.03):
    """Drive along +x from 0 to ``x_end`` at 0.3 m/s, a frame every 0.1 s; returns
    ``(t, [(camera-to-edge, blocks)])``."""
    t, x, seen = t0, 0.0, []
    while x <= x_end + 1e-9:
        pose = (x, 0.0, 0.0)
        mem.advance(pose, t)
        mem.observe(pose, t, _frame_at(x))
        seen.append((EDGE_X - x - P.camera_ahead_m, mem.blocks(pose, t)))
        x += step
        t += 0.1
    return t, seen


def test_a_drop_seen_while_driving_at_it_vetoes_from_the_stop_distance_on():
    mem = HazardMemory()
    _, seen = _drive_to(mem, EDGE_X - P.camera_ahead_m - 0.30)   # edge 0.30 m: under the blind zone
    for edge, blocks in seen:
        if edge > 0.66:
            assert not blocks, seen   # not seen yet (or not near): nothing remembered blocks
        if edge <= P.reach_m:
            assert blocks, seen       # and on under the blind zone, where no frame shows it
    assert any(e < BLIND for e, _ in seen)


def test_a_turn_in_place_away_from_the_drop_is_not_blocked_and_turning_back_is():
    mem = HazardMemory()
    x = EDGE_X - P.camera_ahead_m - 0.45            # stopped with the edge at 0.45 m (blind)
    t, _ = _drive_to(mem, x)
    facing = []
    for i in range(1, 27):                          # 0.6 rad/s, a frame every 0.1 s: 0 -> 1.56 rad
        h = 0.06 * i
        mem.advance((x, 0.0, h), t)
        mem.observe((x, 0.0, h), t, _frame_at(x, h))
        facing.append((round(h, 2), mem.blocks((x, 0.0, h), t)))
        t += 0.1
    assert facing[0][1]                                # still facing it: blocked
    assert not any(b for h, b in facing if h >= 0.9), facing   # turned away: free to drive
    back = []
    for i in range(26, -1, -1):                     # turn back to face it
        h = 0.06 * i
        mem.advance((x, 0.0, h), t)
        mem.observe((x, 0.0, h), t, _frame_at(x, h))
        back.append((round(h, 2), mem.blocks((x, 0.0, h), t)))
        t += 0.1
    assert all(b for h, b in back if h <= 0.3), back   # facing the drop again: vetoed
    assert mem.holds_slope_go((x, 0.0, 0.0), t)


def test_floor_seen_where_a_cell_lies_erases_it_but_not_what_is_under_the_blind_zone():
    mem = HazardMemory()
    pose = (0.0, 0.0, 0.0)
    mem.advance(pose, 0.0)
    mem.observe(pose, 0.0, Sighting((0.60, 0.90), None))    # a false alarm, seen once
    assert mem.nearest_ahead(pose, 0.0) == pytest.approx(0.60 - P.cell_m / 2, abs=0.03)
    mem.observe(pose, 0.1, Sighting(None, (0.51, 1.5)))      # the next frame sees floor there
    assert len(mem) == 0 and not mem.blocks(pose, 0.1)
    mem.observe(pose, 0.2, Sighting((0.40, 0.70), None))    # near side under the blind zone
    mem.observe(pose, 0.3, Sighting(None, (0.51, 1.5)))
    assert mem.blocks(pose, 0.3)                             # 0.40-0.51 m was never seen again
    assert mem.nearest_ahead(pose, 0.3) < 0.45


def test_time_path_and_turns_forget_and_a_pose_jump_restarts():
    def seen_once():
        mem = HazardMemory()
        mem.advance((0.0, 0.0, 0.0), 0.0)
        mem.observe((0.0, 0.0, 0.0), 0.0, Sighting((0.5, 0.8), None))
        return mem

    mem = seen_once()
    assert mem.blocks((0.0, 0.0, 0.0), P.keep_s - 0.1)
    assert not mem.blocks((0.0, 0.0, 0.0), P.keep_s + 0.1) and len(mem) == 0
    # driven away and back (odometry drift grows with the path): forgotten after ~17 m
    mem = seen_once()
    for i in range(1, 81):
        mem.advance((-0.1 * (i if i <= 40 else 80 - i), 0.0, 0.0), 0.1 * i)
    assert mem.blocks((0.0, 0.0, 0.0), 8.0)                  # 8 m driven: still placed
    mem = seen_once()
    for i in range(1, 221):
        mem.advance((-0.1 * (i % 40 if (i // 40) % 2 == 0 else 40 - i % 40), 0.0, 0.0),
                    0.05 * i)
    assert len(mem) == 0                                     # 22 m: no longer placed
    # turning in place many times (heading error grows): forgotten
    mem = seen_once()
    h = 0.0
    for i in range(1, 200):
        h = _wrap(h + 0.5)
        mem.advance((0.0, 0.0, h), 0.05 * i)
        if len(mem) == 0:
            break
    assert len(mem) == 0 and 3.0 < mem.turned_rad < 2 * 2 * math.pi, mem.turned_rad
    # odometry restarted (a reboot): the old cells are in another frame
    mem = seen_once()
    mem.advance((3.0, 1.0, 0.0), 0.1)
    assert len(mem) == 0 and mem.restarts == 1


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def test_which_frames_are_remembered_and_which_floor_they_vouch_for():
    def veto(neg, edge=math.inf, ambiguous=False, far=math.nan, visible=0.49, obstacle=math.inf):
        return SimpleNamespace(negative_m=neg, edge_m=edge, ambiguous=ambiguous,
                               negative_far_m=far, visible_m=visible, obstacle_m=obstacle)

    # a vetoing frame, whatever the kind
    assert sighting_of(veto(0.50, ambiguous=True), True).hazard[0] == 0.50
    # ambiguous missing ground alone (the ground past a crest looks so): not remembered
    s = sighting_of(veto(0.55, ambiguous=True), False)
    assert s.hazard is None and s.clear == pytest.approx((0.51, 0.55))
    # a sure one (an edge, or against a fitted floor) within 0.65 m: remembered; farther not
    assert sighting_of(veto(0.60, edge=0.60), False).hazard[0] == 0.60
    assert sighting_of(veto(0.60, far=0.95), False).hazard == (0.60, 0.95)
    assert sighting_of(veto(0.90, edge=0.90), False).hazard is None
    # floor vouched for beyond the blind zone up to missing ground or an obstacle, <= 1.5 m
    assert sighting_of(veto(math.inf), False).clear == pytest.approx((0.51, 1.5))
    assert sighting_of(veto(math.inf, obstacle=0.8), False).clear == pytest.approx((0.51, 0.8))
    assert sighting_of(veto(0.50), False).clear is None
    # not measurable (no ground line): nothing either way
    assert sighting_of(veto(math.nan), False) == Sighting()


def test_the_loop_stops_the_base_for_a_drop_remembered_on_its_odometry(approach, classifier):
    # robot/loop.py hands the pipeline each step's odometry (from the base's STATUS) after the
    # frame: a drop remembered ahead of the pose the base reports stops the running pattern,
    # the veto's name is the step's why_not, and with the memory cleared it goes again.
    from firmware_link.protocol import State
    from test_robot_failsafe import _searching_loop, _step_until

    with _searching_loop(approach, classifier) as (loop, link, base, camera):
        rec = loop.records[-1]
        assert rec.odom is not None and loop.decider.mode.value == "searching"
        loop.pipeline.memory.observe(rec.odom, rec.t, Sighting((0.25, 0.6), None))
        assert _step_until(loop, lambda: loop.records[-1].command == "stop", 5.0)
        stop = loop.records[-1]
        assert "remembered-negative" in stop.why_not and stop.mode == "stopped", stop
        assert _step_until(loop, lambda: base.core.state != State.SEARCHING, 5.0)
        loop.pipeline.memory.reset()
        assert _step_until(loop, lambda: base.core.state == State.SEARCHING, 10.0)
