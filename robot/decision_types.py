"""The stop/go decider's vocabulary (used by :mod:`robot.decision`, re-exported there): its
modes, what the loop knows at one step (:class:`Inputs`) and what to send (:class:`Command`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

__all__ = ["DETOUR_MODES", "Command", "Inputs", "Mode"]


class Mode(enum.Enum):
    STOPPED = "stopped"      # motors stopped, waiting for good frames (or blocked)
    SEARCHING = "searching"  # the base runs its search pattern (GO sent)
    TURNING = "turning"      # detour: host turns toward the freest heading (DRIVE)
    BYPASSING = "bypassing"  # detour: host drives out, diagonally, beside the obstacle (DRIVE)
    RETURNING = "returning"  # detour: host turns back to the pattern's direction (DRIVE)
    PASSING = "passing"      # detour: host drives on, parallel to the leg, past it (DRIVE)
    MERGING = "merging"      # detour: host angles back onto the leg's line (DRIVE)
    DONE = "done"
    GAVE_UP = "gave up"      # no way on (boxed in, both sides failed, every turn refused): STOP for good


DETOUR_MODES = (Mode.TURNING, Mode.BYPASSING, Mode.RETURNING, Mode.PASSING, Mode.MERGING)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class Inputs:
    """What the loop knows at one decision step."""

    now: float
    # camera (fresh frames perception could judge) and link (fresh STATUS, base not in
    # FAILSAFE) ok; a missing ground line is not a health fault: it makes traversable False
    healthy: bool
    traversable: bool             # classifier (and, when available, fused map) says go
    best_heading_rad: float | None = None   # freest heading, + = left (counter-clockwise)
    free_ahead_m: float | None = None       # free distance straight ahead
    obstacle_m: float | None = None         # nearest obstacle in the corridor, from the camera
    odometry_xy: tuple[float, float] | None = None  # None: no fresh STATUS
    odometry_heading: float | None = None  # rad; None: no fresh STATUS
    pattern_done: bool = False
    reason: str = ""
    # A hole or drop ahead measured this frame (``near_m``, ``far_m``, ``left_m``, ``right_m``:
    # metres from the point below the camera; sides inf when open), or None.
    negative_extent: object | None = None
    leg_remaining_m: float | None = None   # from the base's STATUS: the current leg's rest
    inside_side: float | None = None  # the pattern's next turn: +1 left, -1 right (its legs)
    leg_line: tuple[tuple[float, float], tuple[float, float]] | None = None  # the leg's ends


@dataclass(frozen=True)
class Command:
    """What to send: ``kind`` in stop, go, drive, none; drive carries (v, w)."""

    kind: str
    v_mps: float = 0.0
    w_radps: float = 0.0
    reason: str = ""
