"""The planned detour's geometry round a measured hole or drop, and the leg's frame a detour
is planned in (used by :mod:`robot.decision`).

Pure: from what the loop measured of a negative obstacle ahead (its near and far edge, how far
it reaches to each side) and the decider's parameters, the side to go round, how far out, at
what angle and where the pass along the leg ends; and, stopped beside it by remembered cells
alone, the offset of the lane the hazard memory leaves clear (:func:`memory_lane`). The state
machine that drives it, and every check that the way is clear, stay in the decider.
"""

from __future__ import annotations

import math

import numpy as np


def plan_round(ext, p, inside_side: float | None,
               side: float | None = None) -> tuple[float, float, float, float] | None:
    """``(side, offset, angle, pass_until)`` of a planned detour around the measured hole
    (leg frame from here: along, + = left), or None when nothing usable was measured (no
    extent, both sides open, or wider than ``max_offset_m`` allows). ``ext``: the measured
    extent (``near_m``, ``far_m``, ``left_m``, ``right_m``, ``open_left``/``open_right``,
    ``far_long_m``); ``p``: the decider's :class:`~robot.decision.DecisionParams`;
    ``inside_side``: the pattern's next turn, +1 left, -1 right; ``side``: go round this side
    (+1 left, -1 right) whatever the measure says (the other was tried here and failed)."""
    if ext is None or not all(math.isfinite(getattr(ext, k, math.nan)) for k in ("near_m", "far_m")):
        return None
    # A side the view cut off reaches at least as far as seen: assume ``open_extra_m``
    # more; the pass looks along the leg and goes out further if that was too little.
    left = float(ext.left_m) + (p.open_extra_m if getattr(ext, "open_left", False) else 0.0)
    right = float(ext.right_m) + (p.open_extra_m if getattr(ext, "open_right", False) else 0.0)
    # The narrower side; about as wide both ways, the outside of the pattern (its other
    # legs, and what lies on them, are inside).
    if side is not None:
        side = 1.0 if side > 0 else -1.0
    elif abs(left - right) < p.side_tie_m and inside_side:
        side = -1.0 if inside_side > 0 else 1.0
    else:
        side = 1.0 if left <= right else -1.0
    reach = left if side > 0 else right
    offset = reach + p.side_margin_m + p.hole_sweep_m + p.sweep_clearance_m
    if not math.isfinite(offset) or offset > p.max_offset_m + 1e-9:
        return None
    near_x = p.camera_ahead_m + float(ext.near_m)
    room = near_x - p.body_front_m - p.sweep_clearance_m
    angle = math.pi / 2 if room <= 0 else min(max(math.atan2(offset, room), p.min_turn_rad),
                                              math.pi / 2)
    far_x = p.camera_ahead_m + float(ext.far_m) + p.extent_margin_m
    long_m = float(getattr(ext, "far_long_m", math.nan))  # a far edge that errs long
    if math.isfinite(long_m):
        far_x = max(far_x, p.camera_ahead_m + long_m)
    return side, offset, angle, far_x + p.hole_sweep_m + p.sweep_clearance_m


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def aligned(leg_line, heading: float, align_rad: float) -> bool:
    """Heading along the leg ``((ax, ay), (bx, by))`` within ``align_rad`` (or the leg unknown:
    None): a plan made in the camera's frame then holds in the leg's."""
    if leg_line is None:
        return True
    (ax, ay), (bx, by) = leg_line
    return abs(_wrap(heading - math.atan2(by - ay, bx - ax))) <= align_rad


def leg_origin(leg_line, heading: float,
               xy: tuple[float, float]) -> tuple[float, tuple[float, float], bool]:
    """A detour's leg frame (heading, origin, and whether it is the leg's own line): the leg's
    line whenever the leg is known, so the way back is onto the pattern whatever the robot's
    heading when it stopped (stopped while the base turned to its next leg, a detour in the
    half-turned heading's frame wandered 2.2 m off the pattern on seed 22); else the odometry
    heading and position ``xy``. The origin is ``xy``'s foot on the leg's line."""
    if leg_line is None:
        return heading, xy, False
    (ax, ay), (bx, by) = leg_line
    n = math.hypot(bx - ax, by - ay)
    if n < 1e-6:
        return heading, xy, False
    lh = math.atan2(by - ay, bx - ax)
    t = ((xy[0] - ax) * (bx - ax) + (xy[1] - ay) * (by - ay)) / n
    return lh, (ax + t * (bx - ax) / n, ay + t * (by - ay) / n), True


def leg_along(leg_line, xy: tuple[float, float]) -> float:
    """How far along the leg ``((ax, ay), (bx, by))`` the foot of ``xy`` lies, from its start."""
    (ax, ay), (bx, by) = leg_line
    n = math.hypot(bx - ax, by - ay)
    if n < 1e-6:
        return 0.0
    return ((xy[0] - ax) * (bx - ax) + (xy[1] - ay) * (by - ay)) / n


def lane_offset(cells, reach, leg, side: float, at: float, along: tuple[float, float],
                half_width: float, max_offset: float, grow_per_m: float = 0.0,
                cap: float = math.inf, step: float = 0.01) -> float | None:
    """The least offset off the leg's line (m, on ``side``: +1 left, -1 right) from ``at`` on
    whose lane clears every remembered cell by its bound: the corridor the memory judges
    (``half_width`` to each side of the lane) along the leg from ``along[0]`` to ``along[1]``
    (from the detour's origin) holds no cell centre within its ``reach`` (error bound + half
    size) grown by ``grow_per_m`` x the ``d`` m out to it, at most ``cap``. ``cells``: M x 2
    centres in the odometry frame; ``leg``: ``(origin, heading)`` of the leg's frame. None
    when none at most ``max_offset`` does (then the lane is unknown: nothing is chosen). A
    choice only of where to look and go: every motion there is still judged as always."""
    (ox, oy), h = leg
    if not len(cells):
        return None
    c, s = math.cos(h), math.sin(h)
    dx, dy = cells[:, 0] - ox, cells[:, 1] - oy
    a, left = c * dx + s * dy, -s * dx + c * dy
    near = (a + reach >= along[0]) & (a - reach <= along[1])
    if not near.any():
        return None
    a, left, reach = a[near], left[near], reach[near]
    o = at
    while o <= max_offset + 1e-9:
        r = np.minimum(reach + grow_per_m * (o - at), cap)
        if not (abs(left - side * o) <= half_width + r).any():
            return o
        o += step
    return None


def memory_lane(mem, pose, frame: tuple[float, float], leg, side: float, end: float,
                p) -> float | None:
    """The offset (m off the leg's line, on ``side``) of the lane a detour standing at
    ``frame`` (``(along, left)`` in the leg's frame ``leg`` = ``(origin, heading)``), facing
    the leg's heading, steps out to at ``p.min_turn_rad`` to the leg and back: the least
    beyond where it is whose lane, from here to ``end`` along the leg plus the memory's reach
    ahead (its ``camera_ahead_m`` + ``reach_m``), clears every cell of
    ``mem`` (:class:`robot.hazard_memory.HazardMemory`) by its bound as the memory will have
    it there: grown by its heading error over the step's two turns x the cell's distance
    (that distance grown by the step's drive) and its drift over that drive (the bound the
    memory's own veto will judge the lane with), at most the largest it keeps a cell with
    (``max_margin_m``: past it the memory drops the cell; the lane still keeps clear of it,
    where it was). None: no such lane within ``p.max_offset_m``."""
    mp = mem.params
    ahead = mp.camera_ahead_m + mp.reach_m
    xy, reach = mem.cells_near(pose, end - frame[0] + ahead + p.max_offset_m)
    if not len(xy):
        return None
    turn = getattr(mp, "heading_error_per_rad", 0.0) * 2 * p.min_turn_rad
    r = np.hypot(xy[:, 0] - pose[0], xy[:, 1] - pose[1])
    per_m = (turn + getattr(mp, "drift_per_m", 0.0)) / math.sin(p.min_turn_rad)
    cap = getattr(mp, "max_margin_m", math.inf) + mp.cell_m * math.sqrt(0.5)
    return lane_offset(xy, np.minimum(reach + turn * r, cap), leg, side, side * frame[1],
                       (frame[0], end + ahead), mp.corridor_half_width_m, p.max_offset_m,
                       per_m, cap)
