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


def test_moving_time_path_and_turns_forget_and_standing_still_does_not():
    def seen_once():
        mem = HazardMemory()
        mem.advance((0.0, 0.0, 0.0), 0.0)
        mem.observe((0.0, 0.0, 0.0), 0.0, Sighting((0.5, 0.8), None))
        return mem

    # time ages a cell while the robot moves: creeping 1 cm back and forth every 0.1 s (0.1
    # m/s, 3 m in keep_s: its bound grows 3 cm only), it is forgotten after keep_s
    mem = seen_once()
    for i in range(1, round(P.keep_s * 10) + 2):
        mem.advance((-0.01 * (i % 2), 0.0, 0.0), 0.1 * i)
        if i == round(P.keep_s * 10) - 1:
            assert mem.blocks((0.0, 0.0, 0.0), 0.1 * i)
    assert not mem.blocks((0.0, 0.0, 0.0), 0.1 * i) and len(mem) == 0
    # and turning in place counts as moving (0.01 rad per 0.1 s, back and forth)
    mem = seen_once()
    for i in range(1, round(P.keep_s * 10) + 2):
        mem.advance((0.0, 0.0, 0.01 * (i % 2)), 0.1 * i)
    assert len(mem) == 0 and mem.moving_s > P.keep_s
    # standing still (a FAILSAFE held for the operator, a link cut, a stale camera) does not
    # age it: ten minutes later it still vetoes
    mem = seen_once()
    for i in range(1, 6001):
        mem.advance((0.0, 0.0, 0.0), 0.1 * i)
    assert mem.blocks((0.0, 0.0, 0.0), 600.0) and mem.moving_s == 0.0
    mem.advance((0.0, 0.0, 0.0), 1200.0)                 # nor a STATUS gap standing there
    assert mem.blocks((0.0, 0.0, 0.0), 1200.0)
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


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def _stopped_before_the_drop(boot=None):
    """Driven at the drop along +x until its edge is 0.40 m ahead of the camera (under the
    blind zone, where no frame shows it): ``(memory, pose, t)``."""
    mem = HazardMemory()
    x = EDGE_X - P.camera_ahead_m - 0.40
    t, x_end = 0.0, 0.0
    while x_end <= x + 1e-9:
        pose = (x_end, 0.0, 0.0)
        mem.advance(pose, t, boot)
        mem.observe(pose, t, _frame_at(x_end))
        x_end += 0.03
        t += 0.1
    pose = (x_end - 0.03, 0.0, 0.0)
    mem.advance(pose, t, boot)                          # and stopped there
    assert mem.blocks(pose, t) and 0.3 < mem.nearest_ahead(pose, t) < 0.45
    return mem, pose, t


#: how much nearer a re-anchored drop may come: its bound's growth (the coast allowance, the
#: heading allowance at up to 1 m; stopped, so nothing for the speed) and one cell of re-binning
GROWN = P.reanchor_m + P.reanchor_rad * 1.0 + P.cell_m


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


def test_missing_ground_with_no_floor_seen_before_it_reaches_back_to_the_blind_zone():
    # Seed 21's hole met at its corner: the frame's nearest visible ground (on a floor fitted
    # on the hole's inside) is 0.82 m, its missing ground starts there, while the robot's own
    # floor is seen from 0.49 m (``blind_m``): nothing between was seen as floor, so it is laid
    # from 0.49 m on, corridor-wide, and blocks; the hole's far part alone did not.
    import numpy as np

    def veto(neg, visible, blind=BLIND):
        pts = np.array([[neg + 0.01, 0.1]] * 20, np.float32)
        return SimpleNamespace(negative_m=neg, edge_m=math.inf, ambiguous=False,
                               negative_far_m=math.inf, visible_m=visible, obstacle_m=math.inf,
                               negative_points=pts, blind_m=blind)

    pose = (0.0, 0.0, 0.0)
    s = sighting_of(veto(0.82, 0.82), True)
    assert s.hazard[0] == BLIND and s.clear is None
    assert s.points[:, 0].min() < BLIND + P.cell_m and s.points[:, 1].min() < -0.2
    mem = HazardMemory()
    mem.advance(pose, 0.0)
    mem.observe(pose, 0.0, s)
    assert mem.blocks(pose, 0.0) and mem.nearest_ahead(pose, 0.0) < 0.5
    # floor seen before it (from 0.49 m), or missing ground 6+ cm past the nearest visible
    # ground, or no mounting known: where it was seen only
    for v in (veto(0.82, BLIND), veto(0.86, 0.80), veto(0.82, 0.82, blind=math.nan)):
        s = sighting_of(v, True)
        assert s.hazard[0] == v.negative_m and s.points[:, 0].min() > 0.8, v
        mem = HazardMemory()
        mem.advance(pose, 0.0)
        mem.observe(pose, 0.0, s)
        assert not mem.blocks(pose, 0.0) and mem.holds_slope_go(pose, 0.0), v
    # without the pixels (corridor-wide from the hazard's near side): from the blind zone too
    v = veto(0.82, 0.82)
    v.negative_points = None
    assert sighting_of(v, True).hazard[0] == BLIND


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


def test_a_pose_jump_re_anchors_the_drop_and_keeps_it_where_odometry_had_it_too():
    mem, pose, t = _stopped_before_the_drop()
    ahead = mem.nearest_ahead(pose, t)
    jumped = (pose[0] + 3.0, pose[1] + 1.0, 0.4)       # odometry jumps: the robot did not move
    mem.advance(jumped, t + 0.1)
    assert mem.restarts == 1
    # the drop is still ahead of the robot, nearer by its grown bound, and vetoes
    assert mem.blocks(jumped, t + 0.1)
    assert ahead - GROWN < mem.nearest_ahead(jumped, t + 0.1) < ahead
    # and where the odometry had it (the jump may have been real motion in a STATUS gap) it
    # vetoes too: from the pose before the jump, facing it
    assert mem.blocks(pose, t + 0.1)
    # a frame from the new pose seeing its corridor clear beyond the blind zone leaves it
    mem.observe(jumped, t + 0.2, Sighting(None, (BLIND + P.clear_margin_m, P.clear_within_m)))
    assert mem.blocks(jumped, t + 0.2)
    # turning in place away from it frees the way, as before the jump (a longer turn: the
    # grown bound widens the corridor)
    away = (jumped[0], jumped[1], jumped[2] + 1.5)
    mem.advance((jumped[0], jumped[1], jumped[2] + 0.75), t + 0.3)
    mem.advance(away, t + 0.4)
    assert not mem.blocks(away, t + 0.4)


def test_a_base_reboot_re_anchors_the_drop_on_the_restarted_odometry():
    mem, pose, t = _stopped_before_the_drop(boot=7)
    ahead = mem.nearest_ahead(pose, t)
    assert pose[0] > 1.0                               # far from where the new boot starts
    # the base reboots: its odometry restarts at (0, 0, 0), the robot has not moved
    mem.advance((0.0, 0.0, 0.0), t + 1.0, boot=8)
    assert mem.restarts == 1 and len(mem) > 0
    assert mem.blocks((0.0, 0.0, 0.0), t + 1.0)
    assert ahead - GROWN < mem.nearest_ahead((0.0, 0.0, 0.0), t + 1.0) < ahead
    # the old frame's placement is gone: 0.2 m on from where the robot stood in the old
    # frame, the drop's old cells would lie 0.22 m ahead (the carried ones are 1 m behind)
    assert not mem.blocks((pose[0] + 0.2, 0.0, 0.0), t + 1.0)
    # the same boot id again is no reboot: a normal step
    mem.advance((0.01, 0.0, 0.0), t + 1.1, boot=8)
    assert mem.restarts == 1 and mem.blocks((0.01, 0.0, 0.0), t + 1.1)
    # a reboot at an odd heading: the drop is carried with the robot's frame, not the pose's
    mem, pose, t = _stopped_before_the_drop(boot=1)
    new = (0.3, -0.2, 2.0)
    mem.advance(new, t + 1.0, boot=2)
    assert mem.blocks(new, t + 1.0)
    assert not mem.blocks((new[0], new[1], new[2] + 1.5), t + 1.0)


def test_a_reboot_while_driving_grows_the_bound_by_what_the_robot_may_have_driven():
    # driving at the drop at 0.3 m/s, edge 0.6 m ahead (seen, not yet vetoing)
    def driving(boot):
        mem = HazardMemory()
        for i in range(41):
            pose = (0.03 * i, 0.0, 0.0)
            mem.advance(pose, 0.1 * i, boot)
            mem.observe(pose, 0.1 * i, _frame_at(pose[0]))
        assert len(mem) > 0 and not mem.blocks(pose, 4.0)
        return mem, pose, 4.0

    mem, pose, t = driving(1)
    ahead = mem.nearest_ahead(pose, t)
    # the base reboots right after its last STATUS: the 0.1 s since allow 0.03 m more
    mem.advance((0.0, 0.0, 0.0), t + 0.1, boot=2)
    assert len(mem) > 0
    got = mem.nearest_ahead((0.0, 0.0, 0.0), t + 0.1)
    assert ahead - GROWN - 0.03 < got < ahead - 0.03 - P.reanchor_m + P.cell_m / 2
    # a whole second of silence before the new boot: 0.3 m more, it cannot be placed
    mem, pose, t = driving(1)
    mem.advance((0.0, 0.0, 0.0), t + 1.0, boot=2)
    assert len(mem) == 0 and mem.restarts == 1


def test_a_reboot_while_turning_grows_the_bound_by_what_the_robot_may_have_turned():
    # stopped with the edge 0.40 m ahead, turning in place at 0.6 rad/s (0.06 rad a frame)
    def turning(boot):
        mem, pose, t = _stopped_before_the_drop(boot)
        for i in range(1, 4):
            t += 0.1
            mem.advance((pose[0], 0.0, 0.06 * i), t, boot)
        return mem, (pose[0], 0.0, 0.18), t

    mem, pose, t = turning(1)
    assert mem.blocks(pose, t)
    # 0.1 s of silence: 0.06 rad more (x ~0.7 m: 4 cm) on top of the coast allowance; placed
    mem.advance((0.0, 0.0, 0.0), t + 0.1, boot=2)
    assert len(mem) > 0 and mem.blocks((0.0, 0.0, 0.0), t + 0.1)
    # a whole second: 0.6 rad more (x ~0.7 m: 0.4 m), it cannot be placed
    mem, pose, t = turning(1)
    mem.advance((0.0, 0.0, 0.0), t + 1.0, boot=2)
    assert len(mem) == 0


def test_a_reboot_forgets_only_the_cells_it_cannot_place():
    # two stretches seen from (0, 0, 0), one ahead (0.6 m from the odometry point) and one 1 m
    # to the left of it; then 7.6 m driven back and forth (bound 0.03 + 0.076 m). Carried
    # across a reboot a cell's bound grows by 0.05 + 0.05 x its distance: the near one's to
    # ~0.19 m (still placed), the far one's past max_margin_m 0.2 m (no longer placed).
    mem = HazardMemory()
    mem.advance((0.0, 0.0, 0.0), 0.0, boot=1)
    mem.observe((0.0, 0.0, 0.0), 0.0, Sighting((0.40, 0.45), None))
    far = (0.0, 1.0, 0.0)
    mem.observe(far, 0.0, Sighting((0.40, 0.45), None))
    cells = len(mem)
    for i in range(1, 77):                             # 0 -> -3.8 -> 0 m, backwards and back
        mem.advance((-0.1 * (i if i <= 38 else 76 - i), 0.0, 0.0), 0.1 * i, boot=1)
    here = (0.0, 0.0, 0.0)
    mem.advance(here, 7.7, boot=1)                     # and stopped there (no coasting)
    assert mem.path_m == pytest.approx(7.6) and len(mem) == cells
    assert mem.blocks(here, 7.7) and mem.blocks(far, 7.7)
    mem.advance((0.0, 0.0, 0.0), 7.8, boot=2)
    assert mem.blocks(here, 7.8)                       # the near stretch is still placed
    assert not mem.blocks(far, 7.8)                    # the far one is forgotten
    assert 0 < len(mem) < cells


@pytest.mark.parametrize("along", [0.3, 0.6])
def test_a_base_reboot_does_not_make_the_loop_forget_a_drop_ahead(along, approach, classifier):
    # The robot runs its pattern ``along`` m of leg 1, a drop is remembered ahead under its
    # blind zone (the clear frames erase what they see beyond it), the loop stops; then the
    # base power-cycles (new boot id, odometry restarts at (0, 0)). The loop re-arms and
    # re-sends the pattern, whose first leg points straight at the drop: the memory,
    # re-anchored on the new odometry, still vetoes, so the new boot never runs. Main's
    # memory: after 0.6 m the restart was a jump (> 0.5 m) that cleared it; after 0.3 m it was
    # taken for motion, the drop 0.3 m farther away than it is; the base drove on both times.
    from firmware_link.protocol import MsgType, State
    from firmware_link.simbase import BaseCore
    from test_robot_failsafe import _searching_loop, _step_until

    with _searching_loop(approach, classifier, rearm="healthy",
                         rearm_after_s=0.5) as (loop, link, base, camera):
        assert _step_until(loop, lambda: loop.records[-1].odom is not None
                           and loop.records[-1].odom[0] > along, 30.0)
        rec = loop.records[-1]
        loop.pipeline.memory.observe(rec.odom, rec.t, Sighting((0.25, 0.6), None))
        assert _step_until(loop, lambda: base.core.state == State.PAUSED, 5.0)
        assert "remembered-negative" in loop.records[-1].why_not
        with base.lock:  # power cycle: a new core, new boot id, no pattern, odometry at 0
            base.core = BaseCore(now=base.clock())
            base._write(base.core.boot_frames())
            fresh = base.core
        assert _step_until(loop, lambda: loop.failsafe_recoveries == 1, 10.0)
        assert "rebooted" in loop.failsafe_events[-1].cause
        assert _step_until(loop, lambda: fresh.executor is not None, 5.0)  # pattern re-sent
        _step_until(loop, lambda: False, 4.0)   # the loop would GO after 2 good frames
        after = [r for r in loop.records if r.t > loop.failsafe_events[-1].rearmed_t]
        with base.lock:
            x, y, _ = fresh.drivetrain.pose()
            ran = any(t == MsgType.GO for _, t, _ in fresh.journal)
        assert fresh.state != State.SEARCHING and not ran and math.hypot(x, y) < 0.01, (x, y)
        assert after and all(r.command != "go" for r in after)
        assert all("remembered-negative" in r.why_not for r in after if r.seq is not None)
        assert loop.pipeline.memory.restarts == 1
        # the memory is what holds it: forgotten, the new boot runs its pattern
        loop.pipeline.memory.reset()
        assert _step_until(loop, lambda: fresh.state == State.SEARCHING, 10.0)


def test_a_failsafe_held_longer_than_keep_s_does_not_forget_a_drop_ahead(approach, classifier):
    # Stopped for a remembered drop, the host hangs past the deadman: the base latches
    # FAILSAFE (odometry kept) and the loop re-arms it after rearm_after_s of healthy inputs,
    # then would GO. The hold is made longer than the memory's keep_s (1.5 s here for the
    # test's sake; 30 s in use: an operator's re-arm, a long link cut): time standing still
    # does not age the drop, so nothing goes. (Aged on the loop's clock, it was forgotten and
    # the base drove on.)
    import dataclasses
    import time

    from firmware_link.protocol import MsgType, State
    from test_robot_failsafe import _searching_loop, _step_until

    deadman = 1000   # test_robot_failsafe.DEADMAN_MS: a live loop keeps it fed under load
    with _searching_loop(approach, classifier, deadman_ms=deadman, rearm="healthy",
                         rearm_after_s=2.0) as (loop, link, base, camera):
        mem = loop.pipeline.memory
        mem.params = dataclasses.replace(mem.params, keep_s=1.5)
        rec = loop.records[-1]
        mem.observe(rec.odom, rec.t, Sighting((0.25, 0.6), None))
        assert _step_until(loop, lambda: base.core.state == State.PAUSED, 5.0)
        real = loop.pipeline.process
        loop.pipeline.process = lambda *a, **k: (time.sleep((deadman + 300) / 1000),
                                                 real(*a, **k))[1]
        loop.step()  # hangs past the deadman
        loop.pipeline.process = real
        assert _step_until(loop, lambda: loop.failsafe_events and
                           loop.failsafe_events[-1].rearmed_t is not None, 10.0)
        ev = loop.failsafe_events[-1]
        assert "deadman" in ev.cause
        with base.lock:
            x0, y0, _ = base.core.drivetrain.pose()
            sent = len(base.core.journal)
        _step_until(loop, lambda: False, 3.0)   # the loop would GO after 2 good frames
        with base.lock:
            x, y, _ = base.core.drivetrain.pose()
            ran = any(t == MsgType.GO for _, t, _ in list(base.core.journal)[sent:])
        assert loop.records[-1].t - ev.t > 2 * mem.params.keep_s   # held longer than keep_s
        assert base.core.state != State.SEARCHING and not ran
        assert math.hypot(x - x0, y - y0) < 0.01 and len(mem) > 0
        after = [r for r in loop.records if r.t > ev.rearmed_t and r.seq is not None]
        assert after and all("remembered-negative" in r.why_not for r in after)
        mem.reset()   # the memory is what holds it: forgotten, the base runs its pattern
        assert _step_until(loop, lambda: base.core.state == State.SEARCHING, 10.0)
