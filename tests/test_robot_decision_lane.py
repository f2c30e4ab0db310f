"""A detour stopped by remembered cells alone steps out to the lane the memory leaves clear,
not blindly further (seed 23 on main, leg 3 west along y = -1.2: at 64.0-67.5 s the robot stood
0.79 m out, facing west, classifier GO, stopped by one remembered cell of the drop's NE corner
whose error bound put it 2-4 cm inside the widened corridor; the freest heading then took it
out to 1.1 m, where leg 4's hole blocks the way west, and it gave up boxed in at 123 s).
Kinematic: the decider, a base that turns and drives as told, a real
:class:`~robot.hazard_memory.HazardMemory` laid with the drop as the run's frames saw it, and
the world's drop and hole standing in for the live frames' vetoes."""

from __future__ import annotations

import math

import numpy as np

from robot.decision import DecisionParams, Inputs, Mode, StopGoDecider, _wrap
from robot.detour_plan import lane_offset
from robot.hazard_memory import HazardMemory, Sighting

LEG = ((1.2, -1.2), (-1.2, -1.2))          # seed 23's leg 3, heading pi: right of it is +y
DROP = (-0.87, 0.0, -1.58, -0.82)          # the world's drop (x0, x1, y0, y1)
HOLE = (-1.44, -0.96, 0.0, 0.46)           # leg 4's hole: its south edge at y = 0


def _in_box(px, py, box, grow=0.0):
    x0, x1, y0, y1 = box
    return x0 - grow <= px <= x1 + grow and y0 - grow <= py <= y1 + grow


def _ahead_blocked(x, y, th, boxes):
    """The live frames' stand-in: a 0.4 m wide corridor from 0.5 to 0.9 m ahead (the camera's
    view past its blind zone) meets a box."""
    c, s = math.cos(th), math.sin(th)
    return any(_in_box(x + a * c - w * s, y + a * s + w * c, b)
               for a in (0.5, 0.6, 0.7, 0.8, 0.9) for w in (-0.2, -0.1, 0.0, 0.1, 0.2)
               for b in boxes)


def _contact_in(x, y, th, boxes):
    """A ground contact over a box: the wheels' outer edges (0.17 m out on the axle) or the
    casters (0.175 m fore and aft). The body's corners may overhang a drop in a turn in place
    (``DecisionParams.hole_sweep_m``); the base's own turn to the leg after the rejoin swings
    one 2 cm over the drop's corner here, where the loop's motion guard judges it."""
    c, s = math.cos(th), math.sin(th)
    pts = [(0.0, 0.17), (0.0, -0.17), (0.175, 0.0), (-0.175, 0.0)]
    return any(_in_box(x + u * c - v * s, y + u * s + v * c, b) for u, v in pts for b in boxes)


def _memory_of_the_drop():
    """The memory as the run's had it by 50 s: the drop seen from the stop on the leg
    ((0.69, -1.22), facing west), its ground missing 0.5-1.0 m ahead of the camera across
    y -1.58..-0.80 (the run's cells lay to y -0.775)."""
    mem = HazardMemory()
    pose = (0.69, -1.22, math.pi)
    mem.advance(pose, 0.0)
    fwd = np.arange(0.5, 1.01, 0.05)
    lat = np.arange(-0.35, 0.43, 0.05)   # + = right of west: north; -1.22 + 0.42 = -0.80
    pts = np.array([(f, w) for f in fwd for w in lat])
    mem.observe(pose, 0.0, Sighting(hazard=(0.5, 1.0), points=pts))
    return mem


def _mission(mem, use_memory: bool, t_end=200.0, dt=0.1):
    """From the run's stop at 50 s: blocked by the remembered drop ahead; the freest heading
    the run's frames gave was north (right). Returns the decider and the log
    (t, x, y, th, mode, reason)."""
    d = StopGoDecider(DecisionParams())
    d.memory = mem if use_memory else None
    x, y, th, t, base = 0.69, -1.22, math.pi, 0.0, False
    log = []
    while t < t_end and d.mode is not Mode.GAVE_UP:
        mem.advance((x, y, th), t)
        trav = not mem.blocks((x, y, th), t) and not _ahead_blocked(x, y, th, (DROP, HOLE))
        cmd = d.step(Inputs(now=t, healthy=True, traversable=trav, odometry_xy=(x, y),
                            odometry_heading=th, best_heading_rad=None if trav else -1.57,
                            leg_line=LEG, inside_side=-1.0, leg_remaining_m=x + 1.2))
        log.append((t, x, y, th, d.mode, cmd.reason))
        if cmd.kind == "go":
            base = True
        elif cmd.kind in ("stop", "drive"):
            base = False
        v, w = (cmd.v_mps, cmd.w_radps) if cmd.kind == "drive" else (0.0, 0.0)
        if base:   # the base's follower: the leg's heading, along it, stopped by the frames
            err = _wrap(math.pi - th)
            v, w = (0.3, 0.0) if abs(err) < 0.05 else (0.0, math.copysign(0.6, err))
            v = 0.0 if not trav else v
        th = _wrap(th + w * dt)
        x, y = x + v * dt * math.cos(th), y + v * dt * math.sin(th)
        t = round(t + dt, 6)
        if x < HOLE[0] - 0.3:
            break
    return d, log


def test_lane_offset_is_the_least_clearing_every_cell_by_its_bound():
    # Leg heading pi from (0.7, -1.2); right of it (+y) is side -1. The drop's edge cells at
    # y -0.825, the hole's at y 0.025 (centres), 1 m west.
    drop = np.array([(x, -0.825) for x in np.arange(0.0, -0.9, -0.05)])
    hole = np.array([(x, 0.025) for x in np.arange(-0.95, -1.45, -0.05)])
    cells = np.vstack([drop, hole])
    frame = ((0.7, -1.2), math.pi)
    fresh = np.full(len(cells), 0.065)   # margin 0.03 + the cell's half diagonal
    # 0.25 m each side of the lane + 0.065: clear of the drop beyond y -0.51 (0.69 m out),
    # of the hole short of y -0.29 (0.91 m out); from 0.5 m out the least is 0.70.
    o = lane_offset(cells, fresh, frame, -1.0, 0.5, (0.0, 2.5), 0.25, 1.1)
    assert o is not None and 0.69 < o <= 0.70 + 1e-6
    # already in a clear lane: that one
    assert lane_offset(cells, fresh, frame, -1.0, 0.8, (0.0, 2.5), 0.25, 1.1) == 0.8
    # the drop's cells aged to a 0.2 m bound (+ half diagonal): the lane narrows to 0.87-0.91
    aged = np.where(cells[:, 1] < -0.5, 0.235, 0.065)
    o = lane_offset(cells, aged, frame, -1.0, 0.79, (0.0, 2.5), 0.25, 1.1)
    assert o is not None and 0.86 < o <= 0.87 + 1e-6
    # ... and a bound that grows 0.2 m a metre out closes it: no lane is chosen
    assert lane_offset(cells, aged, frame, -1.0, 0.79, (0.0, 2.5), 0.25, 1.1,
                       grow_per_m=2.0) is None
    # the hole beyond the stretch the lane is judged over does not count
    o = lane_offset(cells, aged, frame, -1.0, 0.79, (0.0, 1.2), 0.25, 1.1)
    assert o is not None and 0.86 < o <= 0.87 + 1e-6
    o = lane_offset(cells, aged, frame, -1.0, 0.95, (0.0, 1.2), 0.25, 1.1)
    assert o == 0.95
    # nothing on the lane's stretch: nothing to choose from
    assert lane_offset(cells, fresh, frame, -1.0, 0.5, (3.0, 4.0), 0.25, 1.1) is None


def test_seed_23s_detour_stopped_by_remembered_cells_steps_to_the_lane_between_drop_and_hole():
    mem = _memory_of_the_drop()
    d, log = _mission(mem, use_memory=True)
    steps = [r for r in log if r[5].startswith("out to the lane the memory leaves clear")]
    assert steps, "no lane step taken"
    assert d.lane_steps >= 1
    # no wheel or caster ever over the drop or the hole
    assert not any(_contact_in(x, y, th, (DROP, HOLE)) for _, x, y, th, _, _ in log)
    # it got west past the drop and beside the hole, in the lane between them (0.7-0.92 m
    # off the leg's line: the world's truth leaves 0.70-0.90 clear for a 0.5 m corridor)
    past = [(x, y) for _, x, y, _, _, _ in log if x < DROP[0] - 0.1]
    assert past, f"never got past the drop: ended {log[-1]}"
    offs = [y + 1.2 for x, y in past if x > HOLE[0]]
    assert offs and all(0.0 <= o <= 0.95 for o in offs), (min(offs), max(offs))
    assert d.mode is not Mode.GAVE_UP


def test_without_the_memorys_lane_the_same_stop_goes_out_blind_to_the_dead_end():
    # The same stop with the decider not given the memory (main's behaviour): the step out is
    # the freest heading's, past the lane, out toward the hole's side (>= 1.0 m off the leg)
    mem = _memory_of_the_drop()
    d, log = _mission(mem, use_memory=False)
    assert d.lane_steps == 0
    assert max(y + 1.2 for _, x, y, _, _, _ in log) >= 1.0
