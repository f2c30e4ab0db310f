"""Seed 21's stall behind the motion guard (robot/motion_guard.py), from that run's state.

Seed 21's closed loop on main 6eec817 stood STOPPED 140 s beside the real drop: from 27.8 s every
turn the decider asked was refused ("ground not known to hold"), it backed off 3 cm at 36.9 s,
its odometry's heading slid 0.1-0.17 rad off the bypass it had driven in on (the body on the
ridge's flank), and from then on the back-off too was refused ("off the track it drove"), until
168 s. The state (memory cells, the decider's track, the floor and view the frames saw) is
reconstructed in ``tests/data/seed21-stall/state.json`` (how: its ``reconstruct.py``), then the
run's own odometry from 28.0 to 37.5 s as the decider's track had it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from robot.decision import DecisionParams, Mode, StopGoDecider
from robot.hazard_memory import HazardMemory, MemoryParams
from robot.motion_guard import GuardParams, MotionGuard
from robot.pipeline import VetoParams
from robot.sweep import SweepMemory
from test_motion_guard import _unicycle

STATE = json.loads((Path(__file__).parent / "data" / "seed21-stall" / "state.json").read_text())
BACKED_FROM = (0.421, -0.169)
#: world_scene_for("terrain", 21, pattern): HoleSpec(kind="drop") x0..x1, y0..y1
DROP = (-0.8035, 0.0, -1.6498, -0.7502)   # where the 36.9 s back-off began (the run's odometry)


def _guard(track: SweepMemory, params: GuardParams | None = None) -> MotionGuard:
    """The guard (and memory) of seed 21 at 37.5 s: the reconstructed 27.9 s state, then the
    run's odometry to 37.5 s (standing, drifting, then the 3-cm back-off)."""
    m = STATE["memory"]
    vp = VetoParams()
    mem = HazardMemory(MemoryParams(corridor_half_width_m=vp.corridor_half_width_m,
                                    reach_m=vp.stop_distance_m))
    mem.advance(tuple(m["pose"]), m["t"])
    mem.moving_s, mem.path_m, mem.turned_rad = m["moving_s"], m["path_m"], m["turned_rad"]
    for ix, iy, k in STATE["cells"]:
        mem._cells[(ix, iy)] = tuple(STATE["stamps"][k])
    for pose in STATE["track"]:
        track.add(*pose, None)
    guard = MotionGuard(mem, track, params)
    guard.floor.extend(tuple(f) for f in STATE["floor"])
    for v in STATE["view"]:
        guard.view.append((*v[:4], np.asarray(v[4], np.float64)))
    for t, x, y, th in STATE["stand"]:
        mem.advance((x, y, th), t)
        track.add(x, y, th, None)
        guard.update((x, y, th))
    guard._back_from = BACKED_FROM
    return guard


def _decider_at_37_5(params: GuardParams | None = None):
    dec = StopGoDecider(DecisionParams())
    guard = _guard(dec.sweep, params)
    dec.motion_guard = guard
    x, y, th = guard.pose
    dec.mode, dec._last_t = Mode.TURNING, 37.5
    dec.turn_started, dec.turn_from, dec.turned, dec.turn_target = 37.5, th, 0.0, -0.8
    dec.path_heading, dec.detour_origin = -1.33, (1.18, 0.0)
    return dec, guard


def _min_gap(guard: MotionGuard, poses) -> float:
    xy, reach = guard.memory.cells_near(poses[0], 2.0)
    pts = np.vstack([guard._contacts(p[0], p[1], np.array([p[2]])) for p in poses])
    return guard._gap(pts, xy, reach)


def test_seed_21_at_37_5_s_the_state_refuses_every_turn_and_the_straight_back_off():
    # The premise, as the run had it: the turn asked (right, away from the ridge), the other
    # way round and the straight back-off are all refused (main then answered STOP for good).
    guard = _guard(SweepMemory())
    pose = guard.pose
    assert pose == (0.454, -0.163, -3.049)
    assert len(guard.memory) == len(STATE["cells"]) > 100
    assert guard.turn_refused(pose, -0.8, 0.03) is not None
    assert guard.turn_refused(pose, -0.8 + 2 * math.pi, 0.03) is not None
    assert guard.back_refused(pose, 0.06) == "off the track it drove"
    # the bypass it drove in on is 0.17 rad off the heading odometry has now
    head = guard._track_heading(pose)
    assert head is not None and 0.1 < abs(math.remainder(head - pose[2], 2 * math.pi)) < 0.2


def test_seed_21_at_37_5_s_the_decider_turns_back_onto_its_bypass_and_backs_off_along_it():
    dec, guard = _decider_at_37_5()
    poses, reasons = _unicycle(dec, guard, True, guard.pose, 37.5, 57.5,
                               best_heading_rad=-0.8, obstacle_m=math.inf)
    assert any("back onto its track's heading" in r for r in reasons), reasons[:5]
    assert any("backing off along the track" in r for r in reasons), reasons[:5]
    assert not [r for r in reasons if "no turn clear" in r], "STOPPED as main was"
    backed = max(math.hypot(p[0] - BACKED_FROM[0], p[1] - BACKED_FROM[1]) for p in poses)
    # further along the bypass than main got (3.3 cm, then STOP for 130 s), within max_back_m
    assert 0.04 <= backed <= GuardParams().max_back_m + 0.01, backed
    # ... and then it gets its turn: the ground it sweeps is now far enough from the cells
    assert max(abs(math.remainder(p[2] - poses[0][2], 2 * math.pi)) for p in poses) > 0.5
    # never a contact within the guard's margin of a remembered cell, nor (in truth: odometry
    # was ~2 cm south of the true pose there) within 0.3 m of the world's drop
    assert _min_gap(guard, poses) >= GuardParams().contact_margin_m
    pts = np.vstack([guard._contacts(p[0], p[1] + 0.02, np.array([p[2]])) for p in poses])
    x0, x1, y0, y1 = DROP
    out = np.maximum.reduce([x0 - pts[:, 0], pts[:, 0] - x1, y0 - pts[:, 1], pts[:, 1] - y1])
    assert out.min() > 0.3, out.min()


# -- a bounded give-up: refused in one place, the mission ends (the decider's _end_mission) ----
def test_every_turn_refused_in_one_place_the_decider_gives_up_after_the_bounded_time():
    from test_motion_guard import _turn_beside

    # Missing ground in front-left and behind: no turn clear, the track cut (main: STOP, a
    # new turn asked after each blocked timeout, refused again, for as long as it runs).
    p = GuardParams()
    poses, reasons, guard = _turn_beside((-1.2, 0.5, -0.5, 0.5), 1.2, True, seconds=p.stuck_s + 20)
    assert all(abs(ph[2]) < 1e-9 and abs(ph[0]) < 1e-9 for ph in poses)   # never moved
    refused = [i for i, r in enumerate(reasons) if "no turn clear, no track back" in r]
    gave = [i for i, r in enumerate(reasons) if r.startswith("gave up: every turn refused")]
    assert refused and gave, reasons[-3:]
    t_refused, t_gave = 0.1 * (refused[0] + 1), 0.1 * (gave[0] + 1)
    # not before stuck_s and stuck_stops refusals, and not much after (the blocked timeout)
    assert p.stuck_s <= t_gave - t_refused <= p.stuck_s + 2 * DecisionParams().blocked_timeout_s
    assert len([i for i in refused if i < gave[0]]) >= p.stuck_stops - 1
    assert all(r.startswith("gave up") for r in reasons[gave[0]:])   # STOP for good
    assert guard.gave_up is not None and guard.gave_up in reasons[gave[0]]   # the run's result


def test_refusals_in_different_places_or_far_apart_in_time_do_not_add_up():
    guard = MotionGuard(None, None)
    p = guard.p
    for i in range(p.stuck_stops):   # each refusal 1.5 m from the last: new places
        guard._note_stuck((1.5 * i, 0.0, 0.0), 10.0 * i)
    assert guard.stuck(10.0 * p.stuck_stops) is None
    guard = MotionGuard(None, None)
    for i in range(p.stuck_stops):   # one place, but with longer quiet spells than stuck_quiet_s
        guard._note_stuck((0.0, 0.0, 0.0), (p.stuck_quiet_s + 1.0) * i)
    assert guard.stuck((p.stuck_quiet_s + 1.0) * (p.stuck_stops - 1)) is None
    guard = MotionGuard(None, None)
    for i in range(p.stuck_stops):   # one place, every 5 s: gives up once stuck_s has run
        guard._note_stuck((0.01 * i, 0.0, 0.0), 5.0 * i)
    t = 5.0 * (p.stuck_stops - 1)
    assert (guard.stuck(t) is None) == (t < p.stuck_s)
    assert guard.stuck(max(t, p.stuck_s)) is not None


def test_seed_21_at_37_5_s_what_the_turns_lack_no_frame_saw_it_lies_between_its_own_tracks():
    # Why no measure of the view's floor (the plane's or robot/sector_ground.py's fit) frees
    # the refused turn: the contacts' sweep toward the cells that is not known to hold (the
    # rear caster's arc over the bypass's first half metre, driven just after a turn in place
    # at the corner) lay in no frame's view past its blind zone; all of it lies under the
    # body's own footprints, 3-6.5 cm off its contacts' tracks (track_tol_m: 3 cm)
    guard = _guard(SweepMemory())
    x, y, th = pose = guard.pose
    p = guard.p
    xy, reach = guard._hazards(pose, p.near_hazard_m)
    pts = guard._contacts(x, y, th + np.linspace(0.0, -0.8, 17))
    d = np.hypot(pts[:, None, 0] - xy[None, :, 0], pts[:, None, 1] - xy[None, :, 1]) - reach
    centre = (np.hypot(xy[:, 0] - x, xy[:, 1] - y) - reach).min()
    bad = pts[(d.min(axis=1) < centre) & ~guard._known(pts, xy, reach)]
    assert len(bad) >= 3
    for cx, cy, vth, lo, ranges in guard.view:
        f, left = np.cos(vth) * (bad[:, 0] - cx) + np.sin(vth) * (bad[:, 1] - cy), \
            -np.sin(vth) * (bad[:, 0] - cx) + np.cos(vth) * (bad[:, 1] - cy)
        fan = (np.abs(np.arctan2(left, f)) <= p.view_half_rad) & (f >= lo) & \
            (np.hypot(f, left) <= 1.5)
        assert not fan.any(), (cx, cy, vth, lo)
    past = np.vstack([guard._contacts(q[0], q[1], np.array([q[2]])) for q in guard.track.poses])
    off = np.hypot(bad[:, None, 0] - past[None, :, 0], bad[:, None, 1] - past[None, :, 1]).min(1)
    assert (off > p.track_tol_m).all() and (off <= 0.065).all(), off
    under = np.zeros(len(bad), bool)
    for q in guard.track.poses:
        under |= guard.track._in_body(bad[:, 0], bad[:, 1], *q, 0.0)
    assert under.all()
