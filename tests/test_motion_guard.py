"""The motion guard (robot/motion_guard.py): a turn in place or a reverse that would sweep a
wheel, a caster or the body into remembered missing ground is refused -- by the decider, which
turns the other way round, backs off along its own track or stops, and as the loop's last line
before any command goes out. Seed 21's fall (a turn toward the freest heading on a hole's edge
after a detour's bypass) is reconstructed from that run's pose and memory."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from robot.decision import Command, DecisionParams, Inputs, Mode, StopGoDecider
from robot.hazard_memory import HazardMemory, Sighting
from robot.motion_guard import GuardParams, MotionGuard
from robot.sweep import SweepMemory

G = GuardParams()


def _lay(mem: HazardMemory, pose, region, now: float = 0.0) -> None:
    """Remember missing ground over ``region`` = (fwd0, fwd1, left0, left1), metres from the
    odometry point of ``pose`` along and left of its heading (cells of the memory's size)."""
    c = mem.params.cell_m
    f, l = np.meshgrid(np.arange(region[0] + c / 2, region[1], c / 2),
                       np.arange(region[2] + c / 2, region[3], c / 2), indexing="ij")
    pts = np.stack([f.ravel() - mem.params.camera_ahead_m, -l.ravel()], axis=1)
    mem.observe(pose, now, Sighting((0.0, math.inf), None, points=pts))


def _in_region(pose, region, x, y, th, contacts=G.contacts) -> bool:
    """Whether a ground contact of the robot at (x, y, th) lies in ``region`` of ``pose``."""
    c, s = math.cos(th), math.sin(th)
    c0, s0 = math.cos(pose[2]), math.sin(pose[2])
    for u, v in contacts:
        px, py = x + c * u - s * v - pose[0], y + s * u + c * v - pose[1]
        fwd, left = c0 * px + s0 * py, -s0 * px + c0 * py
        if region[0] <= fwd <= region[1] and region[2] <= left <= region[3]:
            return True
    return False


def _driven_in(track: SweepMemory, pose, length: float = 1.0) -> None:
    """The body drove in straight along ``pose``'s heading over ``length`` to ``pose``."""
    x, y, th = pose
    for s in np.arange(length, -1e-9, -0.02):
        track.add(x - s * math.cos(th), y - s * math.sin(th), th, None)


def _saw_floor(guard: MotionGuard, pose, length: float = 2.0) -> None:
    """The frames of that drive saw floor in their corridor from 0.51 to 1.5 m ahead of the
    camera (their missing ground, laid later, cuts each stretch short)."""
    x, y, th = pose
    for s in np.arange(length, -1e-9, -0.02):
        cx, cy = x + (0.2 - s) * math.cos(th), y + (0.2 - s) * math.sin(th)
        guard.floor.append((cx, cy, th, 0.51, 1.5))


# -- the guard alone ---------------------------------------------------------------------------
def test_a_turn_sweeping_a_contact_or_the_body_into_missing_ground_is_refused_and_a_clear_one_not():
    mem, track = HazardMemory(), SweepMemory()
    pose = (1.0, 2.0, 0.7)
    _driven_in(track, pose)
    guard = MotionGuard(mem, track)
    _saw_floor(guard, pose)
    guard.update(pose)
    assert guard.turn_refused(pose, 1.2) is None and guard.turn_refused(pose, -1.2) is None
    # missing ground to the front left, 0.1 m off the present contacts' circle
    _lay(mem, pose, (0.03, 0.5, 0.08, 0.5))
    why = guard.turn_refused(pose, 1.2)
    assert why is not None and "wheel or caster" in why
    # the same hole 0.27 m to the left: no contact reaches it, but the frames' floor stopped
    # short of it in their corridor, so the ground the contacts would sweep is not known
    mem.reset()
    _lay(mem, pose, (-0.3, 0.3, 0.27, 0.6))
    assert guard.turn_refused(pose, 0.8) == \
        "a wheel or caster would sweep ground not known to hold, toward missing ground"
    # the body's corner would sweep it (judged only when asked: by default a corner may
    # overhang a hole, as in the planned detour)
    body = MotionGuard(mem, track, GuardParams(body_margin_m=0.0, near_hazard_m=0.0))
    _saw_floor(body, pose)
    assert body.turn_refused(pose, 0.8) == "the body would sweep over missing ground"
    # ... and so would it turning right (the rear left corner swings toward the left)
    assert body.turn_refused(pose, -0.8) is not None
    # 0.4 m off to the left: every turn is clear
    mem.reset()
    _lay(mem, pose, (-0.3, 0.3, 0.4, 0.8))
    assert guard.turn_refused(pose, 3.0) is None and guard.turn_refused(pose, -3.0) is None


def test_the_cells_bound_widens_what_a_turn_must_keep_off():
    mem, track = HazardMemory(), SweepMemory()
    pose = (0.0, 0.0, 0.0)
    _driven_in(track, pose)
    guard = MotionGuard(mem, track, GuardParams(near_hazard_m=0.0))   # the margins alone
    _lay(mem, pose, (-0.3, 0.3, 0.27, 0.6))
    assert guard.turn_refused(pose, 3.0) is None
    # driven 8 m since (odometry error: the cells' bound grows by 8 cm)
    mem.path_m += 8.0
    assert guard.turn_refused(pose, 3.0) is not None


def test_reverse_is_allowed_only_back_along_the_track_and_clear_of_missing_ground():
    mem, track = HazardMemory(), SweepMemory()
    pose = (0.5, -0.2, -1.0)
    guard = MotionGuard(mem, track)
    guard.update(pose)
    assert guard.back_refused(pose, 0.06) == "no known track behind"
    _driven_in(track, pose, 0.5)
    assert guard.back_refused(pose, 0.06) is None
    assert guard.back_refused(pose, 0.6) == "off the track it drove"
    other = (pose[0], pose[1], pose[2] + 0.5)   # turned since: behind is not the track
    assert guard.back_refused(other, 0.06) == "off the track it drove"
    # missing ground just behind the track (a drop it drove along the edge of)
    _lay(mem, pose, (-0.3, -0.1, 0.08, 0.3))
    assert guard.back_refused(pose, 0.06) is not None


def test_the_last_line_stops_a_refused_turn_or_reverse_and_passes_everything_else():
    mem, track = HazardMemory(), SweepMemory()
    pose = (0.0, 0.0, 0.0)
    _driven_in(track, pose)
    guard = MotionGuard(mem, track)
    guard.update(pose)
    _lay(mem, pose, (0.03, 0.5, 0.08, 0.5))
    turn_left, turn_right = Command("drive", 0.0, 0.6), Command("drive", 0.0, -0.6)
    assert guard.check(turn_left).kind == "stop"
    assert "motion guard" in guard.check(turn_left).reason
    assert guard.check(turn_right).kind == "stop"   # its caster is within the margin now
    for cmd in (Command("go"), Command("stop"), Command("none"), Command("drive", 0.15, 0.0),
                Command("drive", 0.0, 0.0)):
        assert guard.check(cmd) == cmd
    assert guard.check(Command("drive", -0.08, 0.0)).kind == "drive"
    assert guard.check(Command("drive", -0.08, 0.3)).kind == "stop"   # reverse while turning
    # a GO: the base's pattern follower turns on the spot toward its leg's end first
    assert guard.check(Command("go"), leg=((-1.0, 0.0), (3.0, 0.1))).kind == "go"
    go = guard.check(Command("go"), leg=((-1.0, 0.0), (0.0, 3.0)))
    assert go.kind == "stop" and "GO refused" in go.reason
    guard.update(None)   # no odometry: no turn, no reverse
    assert guard.check(Command("drive", 0.0, 0.6)).kind == "stop"
    assert guard.check(Command("drive", -0.08, 0.0)).kind == "stop"
    # nothing remembered: a turn goes out as it is
    mem.reset()
    guard.update(pose)
    assert guard.check(turn_left) == turn_left


# -- the decider with the guard: a turn in place next to a hole, kinematic -----------------------
def _turn_beside(region, target: float, guard_on: bool, seconds: float = 12.0):
    """A decider that drove 1 m along +x to (0, 0) and is sent into a detour turn by
    ``target`` (rad) with missing ground over ``region``; a unicycle follows its commands at
    10 Hz. Returns ``(poses, reasons, guard)``."""
    mem = HazardMemory()
    dec = StopGoDecider(DecisionParams())
    guard = MotionGuard(mem, dec.sweep)
    _saw_floor(guard, (0.0, 0.0, 0.0))
    if guard_on:
        dec.motion_guard = guard
    x, y, th = 0.0, 0.0, 0.0
    for i, s in enumerate(np.arange(1.0, -1e-9, -0.02)):
        dec.sweep.add(-s, 0.0, 0.0, 2.0)
    _lay(mem, (0.0, 0.0, 0.0), region)
    dec.mode, dec._last_t = Mode.TURNING, 0.0
    dec.turn_started, dec.turn_from, dec.turned, dec.turn_target = 0.0, 0.0, 0.0, target
    dec.path_heading, dec.detour_origin = 0.0, (0.0, 0.0)
    poses, reasons = _unicycle(dec, guard, guard_on, (x, y, th), 0.0, seconds,
                               best_heading_rad=target, obstacle_m=math.inf)
    return poses, reasons, guard


def _unicycle(dec, guard, guard_on: bool, pose, t: float, t_end: float, **inputs):
    """The decider (its commands through ``guard.check`` when ``guard_on``) at 10 Hz on a
    unicycle that follows them in 0.02 s steps, from ``pose`` at ``t`` until ``t_end``, blocked
    ahead (``inputs``: the rest of each step's :class:`Inputs`). Returns ``(poses, reasons)``."""
    x, y, th = pose
    poses, reasons = [(x, y, th)], []
    while t < t_end:
        t += 0.1
        guard.update((x, y, th))
        inp = Inputs(now=t, healthy=True, traversable=False, odometry_xy=(x, y),
                     odometry_heading=th, **inputs)
        cmd = guard.check(dec.step(inp)) if guard_on else dec.step(inp)
        reasons.append(cmd.reason)
        v, w = (cmd.v_mps, cmd.w_radps) if cmd.kind == "drive" else (0.0, 0.0)
        for _ in range(5):
            x += v * math.cos(th) * 0.02
            y += v * math.sin(th) * 0.02
            th = math.remainder(th + w * 0.02, 2 * math.pi)
            poses.append((x, y, th))
    return poses, reasons


REGION = (0.03, 0.5, 0.08, 0.5)   # missing ground to the front left of (0, 0)


@pytest.mark.parametrize("guard_on", [False, True])
def test_a_detour_turn_toward_missing_ground_backs_off_its_track_then_turns_clear_of_it(guard_on):
    poses, reasons, guard = _turn_beside(REGION, 1.2, guard_on)
    entered = [p for p in poses if _in_region((0.0, 0.0, 0.0), REGION, *p)]
    if not guard_on:
        # the decider alone (main): the turn swings the front caster into it
        assert entered, "without the guard the turn should sweep the hole (the test's premise)"
        return
    assert not entered, entered[:3]
    assert any("backing off along the track" in r for r in reasons)
    back = min(p[0] for p in poses)
    assert -0.5 - 1e-6 <= back <= -0.15, back          # it backed off, along its track, bounded
    assert max(abs(p[1]) for p in poses if p[0] < -0.01 and abs(p[2]) < 1e-6) < 1e-6
    assert max(p[2] for p in poses) > 1.0   # then the turn it wanted, clear of the hole


def test_boxed_in_on_every_side_the_decider_stops_instead_of_turning():
    # Missing ground in front-left and behind: no turn clear, and the track is cut.
    poses, reasons, guard = _turn_beside((-1.2, 0.5, -0.5, 0.5), 1.2, True, seconds=4.0)
    assert all(abs(p[2]) < 1e-9 and abs(p[0]) < 1e-9 for p in poses)
    assert any("no turn clear, no track back" in r for r in reasons), reasons[:5]


# -- the loop over a pty: the simulated base, real perception and the shipped model -------------
def test_the_loop_never_lets_the_base_turn_a_wheel_into_remembered_missing_ground(approach, classifier):
    # The base runs the pattern a while (the track behind it), missing ground is remembered to
    # its front left and the decider is set on a detour turn toward it (as seed 21's was, on a
    # hole's edge). The base's own pose, each step: no wheel or caster ever inside the hole;
    # the loop backs off along the track and then makes the turn it wanted, clear of it.
    # Without the guard (main) the base turns at once and its front caster sweeps into it.
    import time

    from firmware_link import open_link
    from firmware_link.protocol import State
    from robot.config import RobotConfig
    from robot.mission import pattern_from_config
    from test_robot_failsafe import ClearView, _loop, _step_until

    def base_pose():
        with base.lock:
            return base.core.drivetrain.pose()

    link = open_link("pty://")
    base, camera = link.sim_base, ClearView(approach)
    try:
        loop = _loop(camera, link, classifier)
        loop.start(pattern_from_config(RobotConfig(spacing=3.0, legs=2, speed=0.3)))
        assert _step_until(loop, lambda: base.core.state == State.SEARCHING, 10.0)
        # 1.6 m of the first leg: its frames saw the floor round where it will stand
        assert _step_until(loop, lambda: base_pose()[0] > 1.6, 40.0)
        link.stop()   # standing, as the detour's bypass was when its turn began
        time.sleep(0.3)
        pose, t = base_pose(), loop.clock()
        _lay(loop.pipeline.memory, pose, REGION, t)
        dec = loop.decider
        dec.mode, dec.turn_started, dec.turn_from, dec.turned = Mode.TURNING, t, pose[2], 0.0
        dec.turn_target, dec.path_heading, dec.detour_origin = 1.2, pose[2], pose[:2]
        seen, end = [], time.monotonic() + 40.0
        while time.monotonic() < end and dec.mode is Mode.TURNING:
            loop.step()
            seen.append((base_pose(), loop.records[-1].reason))
        entered = [p for p, _ in seen if _in_region(pose, REGION, *p)]
        assert not entered, entered[:3]
        assert any("backing off along the track" in r for _, r in seen), [r for _, r in seen]
        turned = max(math.remainder(p[2] - pose[2], 2 * math.pi) for p, _ in seen)
        assert turned > 1.0, (turned, pose, loop.motion_guard.refusals[:3], seen[-3:])
    finally:
        link.close()
        camera.close()


# -- seed 21 at 250.4 s, from a replay of that run on main (the terrain world, lock-step) --------
# The odometry the loop had and the memory's cells at 249.9 s (standing still since 247.5 s,
# nothing new remembered until the turn began at 250.4 s), the decider's track (its footprints
# from 240 s: standing, the detour's turn, the bypass), the floor the frames from 240 s saw
# (odometry pose, Sighting.clear), and the true pose then (robot/sim). The hole:
# world_scene_for("terrain", 21, pattern) -> HoleSpec(x0=-1.4572, x1=-0.9428, y0=0.0,
# y1=0.4846); the true centre already stood 4 cm inside its edge (the bypass drove it there
# blind: the hole was seen from 0.41 m only), so a margin round the cells alone lets the turn go.
S21_ODOM = (-1.31, 0.183, 0.745)
S21_TRUE = (-1.3022, 0.0384, 0.8042)
S21_HOLE = (-1.4572, -0.9428, 0.0, 0.4846)
S21_CELLS = [(-21, 11), (-20, 11), (-22, 10), (-21, 10), (-20, 10), (-19, 10), (-21, 9), (-20, 9),
             (-19, 9), (-20, 8), (-22, 11)]
S21_SEEN = (155.7, 14.8595, 37.9836)          # the cells' stamp: moving s, path m, turned rad
S21_MEMORY = (155.7, 14.8615, 37.98856)        # the memory's clocks at 249.9 s
S21_TRACK = [
    (-1.694, -0.151, 1.502), (-1.694, -0.152, 1.425), (-1.694, -0.152, 1.365), (-1.694, -0.152, 1.305),
    (-1.694, -0.153, 1.245), (-1.694, -0.153, 1.185), (-1.694, -0.153, 1.125), (-1.694, -0.153, 1.065),
    (-1.694, -0.153, 1.005), (-1.694, -0.153, 0.944), (-1.694, -0.153, 0.884), (-1.695, -0.153, 0.824),
    (-1.695, -0.153, 0.764), (-1.67, -0.131, 0.72), (-1.647, -0.112, 0.72), (-1.625, -0.092, 0.72),
    (-1.603, -0.073, 0.719), (-1.58, -0.053, 0.719), (-1.558, -0.034, 0.719), (-1.536, -0.014, 0.719),
    (-1.513, 0.005, 0.719), (-1.491, 0.025, 0.718), (-1.469, 0.045, 0.718), (-1.446, 0.064, 0.718),
    (-1.424, 0.084, 0.717), (-1.401, 0.104, 0.717), (-1.378, 0.123, 0.717), (-1.356, 0.143, 0.717),
    (-1.333, 0.163, 0.716), (-1.315, 0.179, 0.716)]
S21_FLOOR = [
    ((-1.695, -0.153, 0.764), (0.922, 1.085)), ((-1.691, -0.15, 0.725), (0.915, 1.191)),
    ((-1.681, -0.141, 0.72), (0.906, 1.149)), ((-1.67, -0.131, 0.72), (0.899, 1.142)),
    ((-1.659, -0.122, 0.72), (0.899, 1.105)), ((-1.647, -0.112, 0.72), (0.894, 1.096)),
    ((-1.636, -0.102, 0.72), (0.891, 1.05)), ((-1.625, -0.092, 0.72), (0.885, 1.033)),
    ((-1.614, -0.083, 0.72), (0.876, 1.012)), ((-1.603, -0.073, 0.719), (0.878, 0.976)),
    ((-1.592, -0.063, 0.719), (0.872, 0.959)), ((-1.58, -0.053, 0.719), (0.861, 0.92)),
    ((-1.569, -0.043, 0.719), (0.856, 0.875)), ((-1.525, -0.004, 0.719), (0.813, 0.871)),
    ((-1.502, 0.015, 0.718), (0.792, 0.798)), ((-1.491, 0.025, 0.718), (0.78, 0.782)),
    ((-1.435, 0.074, 0.717), (0.706, 0.745)), ((-1.412, 0.094, 0.717), (0.684, 0.705)),
    ((-1.401, 0.104, 0.717), (0.668, 0.682)), ((-1.39, 0.113, 0.717), (0.66, 0.671)),
    ((-1.378, 0.123, 0.717), (0.65, 0.666)), ((-1.367, 0.133, 0.717), (0.639, 0.651)),
    ((-1.356, 0.143, 0.717), (0.626, 0.673))]


def _seed21_guard(track: SweepMemory | None = None) -> MotionGuard:
    from robot.hazard_memory import MemoryParams

    from robot.pipeline import VetoParams

    mem = HazardMemory(MemoryParams(corridor_half_width_m=VetoParams().corridor_half_width_m,
                                    reach_m=VetoParams().stop_distance_m))
    mem.advance(S21_ODOM, 249.9)
    mem.moving_s, mem.path_m, mem.turned_rad = S21_MEMORY
    for k in S21_CELLS:
        mem._cells[k] = (*S21_SEEN, 0.0)
    track = track if track is not None else SweepMemory()
    for x, y, th in S21_TRACK:
        track.add(x, y, th, None)
    guard = MotionGuard(mem, track)
    for (x, y, th), clear in S21_FLOOR:
        guard.update((x, y, th), SimpleNamespace(negative_clear_m=math.inf,
                                                 sighting=Sighting(None, clear)))
    guard.update(S21_ODOM)
    return guard


def _wheel_in(hole, x, y, th, depth: float = 0.07) -> bool:
    """A wheel's contact more than ``depth`` inside the hole's footprint (the 0.07 m wheel has
    nothing left under it; the sim's fall is a wheel 5 cm down). The front caster rides 4 mm
    off the ground (robot/sim/body.py): at 250.4 s it already hung over the hole."""
    c, s = math.cos(th), math.sin(th)
    for u, v in G.contacts[:2]:
        px, py = x + c * u - s * v, y + s * u + c * v
        if min(px - hole[0], hole[1] - px, py - hole[2], hole[3] - py) > depth:
            return True
    return False


def _to_true(p):
    """Odometry -> true pose by the rigid offset the replay had at 249.9 s."""
    d = S21_TRUE[2] - S21_ODOM[2]
    dx, dy = p[0] - S21_ODOM[0], p[1] - S21_ODOM[1]
    return (S21_TRUE[0] + math.cos(d) * dx - math.sin(d) * dy,
            S21_TRUE[1] + math.sin(d) * dx + math.cos(d) * dy, p[2] + d)


def test_seed_21_the_turn_toward_the_freest_heading_on_the_holes_edge_is_refused():
    from robot.hazard_memory import MemoryParams

    guard = _seed21_guard()
    assert len(guard.memory) == len(S21_CELLS)
    # the decider's turn at 250.4 s: toward the freest heading (-0.77 rad), at least 0.8 rad
    assert guard.turn_refused(S21_ODOM, -0.8) is not None
    assert guard.turn_refused(S21_ODOM, -0.8 + 2 * math.pi) is not None   # the long way round
    # nearest cell 0.41 m ahead: the margin alone would have let it go (what happened)
    margins_only = MotionGuard(guard.memory, guard.track, GuardParams(near_hazard_m=0.0))
    margins_only.update(S21_ODOM)
    assert margins_only.turn_refused(S21_ODOM, -0.8) is None
    # ... and in truth that turn takes the left wheel into the hole (its contact 0.06 m inside
    # the edge, on the rim, before the turn)
    assert not _wheel_in(S21_HOLE, *S21_TRUE)
    assert _wheel_in(S21_HOLE, *S21_TRUE[:2], S21_TRUE[2] - 0.8)
    # what the decider gets instead: back off along the bypass it drove in on
    cmd = guard.for_turn(Command("drive", 0.0, -0.6, reason="turn toward freest heading"), -0.8)
    assert cmd.kind == "drive" and cmd.v_mps < 0 and cmd.w_radps == 0.0, cmd
    assert guard.check(cmd).kind == "drive"
    assert guard.check(Command("drive", 0.0, -0.6)).kind == "stop"
    assert MemoryParams().reach_m == 0.5   # (the memory's own forward rule is not what refuses)


@pytest.mark.parametrize("guard_on", [False, True])
def test_seed_21_the_decider_with_the_guard_backs_out_and_never_puts_a_wheel_in_the_hole(guard_on):
    # From the 250.4 s state: the decider's detour turn toward the freest heading (-0.8 rad),
    # a unicycle on the odometry, each pose mapped onto the world by the replay's offset.
    dec = StopGoDecider(DecisionParams())
    guard = _seed21_guard(dec.sweep)
    if guard_on:
        dec.motion_guard = guard
    x, y, th = S21_ODOM
    dec.mode, dec._last_t = Mode.TURNING, 250.4
    dec.turn_started, dec.turn_from, dec.turned, dec.turn_target = 250.4, th, 0.0, -0.8
    dec.path_heading, dec.detour_origin = 1.5, (-1.694, -0.151)
    poses, reasons = _unicycle(dec, guard, guard_on, (x, y, th), 250.4, 262.0,
                               best_heading_rad=-0.77, obstacle_m=0.3)
    fell = [p for p in poses if _wheel_in(S21_HOLE, *_to_true(p))]
    if not guard_on:
        assert fell, "the decider alone (main) should turn a wheel into the hole (the premise)"
        return
    assert not fell, fell[:3]
    assert any("backing off along the track" in r for r in reasons)
    back = math.hypot(poses[-1][0] - S21_ODOM[0], poses[-1][1] - S21_ODOM[1])
    assert 0.05 < back <= GuardParams().max_back_m + 0.01, back


def test_a_go_the_guard_refuses_is_a_blocked_way_so_the_loop_detours_instead_of_sitting(
        approach, classifier):
    # The base stands off its leg's heading (turned 0.6 rad left) with a clear view: the GO
    # would make its pattern follower turn right on the spot, and that turn is refused (missing
    # ground to the right, stood for by a guard refusing every right turn in place). On the
    # branch before this test the loop held STOP (GO asked, refused, asked again...) for good;
    # a refused GO is a blocked way: after the decider's blocked timeout it turns to detour
    # (left, clear), and the record says why it stood.
    import time

    from firmware_link import open_link
    from firmware_link.protocol import State
    from robot.config import RobotConfig
    from robot.mission import pattern_from_config
    from test_robot_failsafe import ClearView, _loop, _step_until

    link = open_link("pty://")
    base, camera = link.sim_base, ClearView(approach)
    try:
        loop = _loop(camera, link, classifier, blocked_timeout=1.5)
        loop.start(pattern_from_config(RobotConfig(spacing=3.0, legs=2, speed=0.3)))
        assert _step_until(loop, lambda: base.core.state == State.SEARCHING, 10.0)
        assert _step_until(loop, lambda: loop.records[-1].odom is not None
                           and loop.records[-1].odom[0] > 0.6, 40.0)
        link.stop()
        for _ in range(10):   # turn the base 0.6 rad left, off its leg's heading
            link.drive(0.0, 0.6, 0.3)
            time.sleep(0.1)
        link.stop()
        time.sleep(0.3)
        guard, dec = loop.motion_guard, loop.decider
        turn_refused = guard.turn_refused
        guard.turn_refused = lambda pose, delta, slack=0.0: (
            "missing ground to the right" if delta < 0 else turn_refused(pose, delta, slack))
        dec.mode, dec.good_streak = Mode.STOPPED, 0
        recs, end = [], time.monotonic() + 40.0
        while time.monotonic() < end and dec.mode not in (Mode.TURNING, Mode.GAVE_UP):
            loop.step()
            recs.append(loop.records[-1])
        assert dec.mode in (Mode.TURNING, Mode.GAVE_UP), [(r.t, r.command, r.reason)
                                                          for r in recs[-5:]]
        refused = [r for r in recs if "GO refused" in r.reason]
        assert refused, [r.reason for r in recs[:5]]
        waited = recs[-1].t - refused[0].t
        p = dec.params
        assert waited <= max(p.blocked_timeout_s, p.unmeasured_wait_s) + 1.0, waited
        assert not [r for r in recs if r.command == "go"], "a refused GO was sent"
        assert recs[-1].command == "drive" and recs[-1].w > 0   # the detour turn, left
    finally:
        link.close()
        camera.close()


# -- the kinematic world with every hole known: the guard's cost in coverage -------------------
def _kinematic(seed: int, guard_on: bool, view: bool, monkeypatch):
    """``run_kinematic`` on the terrain world of ``seed``; with ``guard_on`` the decider asks a
    guard whose memory holds every hole's cells from the start and whose frames' floor is the
    corridor's (the eyes' corridor up to its first hole) and, with ``view``, the eyes' whole
    72-degree view in 12 sectors, each up to its first hole."""
    from robot.config import RobotConfig
    from robot.hazard_memory import MemoryParams
    from robot.mission import pattern_from_config
    from robot.sim import detour_check as dc
    from robot.simulation import world_scene_for

    pattern = pattern_from_config(RobotConfig(spacing=1.2, legs=4, speed=0.3))
    scene = world_scene_for("terrain", seed, pattern)
    half, k = math.radians(36.0), 12

    class Eyes(dc.GeometricEyes):
        guard = None

        def see(self, x, y, th):
            seen = super().see(x, y, th)
            if self.guard is None:
                return seen
            f, lat = self._f, self._l
            wx, wy = self._world(x, y, th, f, lat)
            hole = np.zeros(f.shape, bool)
            for rect in self.holes:
                hole |= dc._inside(rect, wx, wy)
            vis = (f >= self.blind_m) & (np.abs(lat) <= f * math.tan(half))
            r, sector = np.hypot(f, lat), np.floor((np.arctan2(lat, f) + half) / (2 * half) * k)
            corr = vis & hole & (np.abs(lat) <= 0.25)
            lo, hi = self.blind_m + 0.02, min(1.5, float(f[corr].min()) if corr.any() else 1.5)
            self.guard.update((x, y, th))
            if hi > lo:
                self.guard.floor.append((x + 0.2 * math.cos(th), y + 0.2 * math.sin(th), th, lo, hi))
            if view:
                ranges = [min(2.0, float(r[vis & hole & (sector == j)].min(initial=2.0)))
                          for j in range(k)]
                self.guard.saw_view((x, y, th), lo, np.asarray(ranges))
            return seen

    eyes = Eyes(scene)

    class Guarded(StopGoDecider):
        def __post_init__(self):
            super().__post_init__()
            mem = HazardMemory(MemoryParams(keep_s=1e9, max_margin_m=10))
            c = mem.params.cell_m
            for h in scene.holes:
                for ix in range(int(math.floor(h.x0 / c)), int(math.ceil(h.x1 / c))):
                    for iy in range(int(math.floor(h.y0 / c)), int(math.ceil(h.y1 / c))):
                        mem._cells[(ix, iy)] = (0.0, 0.0, 0.0, 0.0)
            mem._pose, mem._t = (0.0, 0.0, 0.0), 0.0
            self.motion_guard = eyes.guard = MotionGuard(mem, self.sweep)

        def step(self, inp):
            return self.motion_guard.check(super().step(inp))

    if guard_on:
        monkeypatch.setattr(dc, "StopGoDecider", Guarded)
    return dc.run_kinematic(scene, pattern, max_s=400, eyes=eyes)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [21, 23])
def test_with_the_views_floor_the_guard_costs_no_coverage_in_the_kinematic_world(seed, monkeypatch):
    # Seeds 21 and 23 stalled beside a hole's corner with the corridor's floor only (66.2 and
    # 46.9 % strict at the 400 s limit; without the guard 76.6 and 77.9 %): their turns swept
    # ground beside the corridor that the frames had seen as floor all the same.
    free = _kinematic(seed, False, False, monkeypatch)
    narrow = _kinematic(seed, True, False, monkeypatch)
    wide = _kinematic(seed, True, True, monkeypatch)
    # the premise: stuck beside a hole (since the guard's bounded give-up it ends there,
    # "gave up", instead of standing to the time limit; same coverage, 66.2 and 46.9 %)
    assert narrow.result in ("time limit", "gave up"), (narrow.result, narrow.coverage_strict)
    assert narrow.coverage_strict < free.coverage_strict - 0.05
    assert wide.result == "completed", (wide.result, wide.coverage_strict)
    assert wide.entered == wide.falls == wide.collisions == 0
    assert wide.coverage_strict >= free.coverage_strict - 0.005, (wide.coverage_strict,
                                                                  free.coverage_strict)
