"""The planned detour's geometry round a measured hole or drop (used by :mod:`robot.decision`).

Pure: from what the loop measured of a negative obstacle ahead (its near and far edge, how far
it reaches to each side) and the decider's parameters, the side to go round, how far out, at
what angle and where the pass along the leg ends. The state machine that drives it, and every
check that the way is clear, stay in the decider.
"""

from __future__ import annotations

import math


def plan_round(ext, p, inside_side: float | None) -> tuple[float, float, float, float] | None:
    """``(side, offset, angle, pass_until)`` of a planned detour around the measured hole
    (leg frame from here: along, + = left), or None when nothing usable was measured (no
    extent, both sides open, or wider than ``max_offset_m`` allows). ``ext``: the measured
    extent (``near_m``, ``far_m``, ``left_m``, ``right_m``, ``open_left``/``open_right``,
    ``far_long_m``); ``p``: the decider's :class:`~robot.decision.DecisionParams`;
    ``inside_side``: the pattern's next turn, +1 left, -1 right."""
    if ext is None or not all(math.isfinite(getattr(ext, k, math.nan)) for k in ("near_m", "far_m")):
        return None
    # A side the view cut off reaches at least as far as seen: assume ``open_extra_m``
    # more; the pass looks along the leg and goes out further if that was too little.
    left = float(ext.left_m) + (p.open_extra_m if getattr(ext, "open_left", False) else 0.0)
    right = float(ext.right_m) + (p.open_extra_m if getattr(ext, "open_right", False) else 0.0)
    # The narrower side; about as wide both ways, the outside of the pattern (its other
    # legs, and what lies on them, are inside).
    if abs(left - right) < p.side_tie_m and inside_side:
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
