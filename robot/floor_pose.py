"""How a fitted ground line relates to the floor the robot stands on (its camera mounting).

Pure geometry on two :class:`~perception.ground_frame.GroundFrame` planes seen from the same
camera: the fitted one (from the disparity map's ground line) and the mounting's (the robot's
own floor). :mod:`robot.pipeline` chooses the floor its vetoes measure against from these.
"""

from __future__ import annotations

import math

from perception.ground_frame import GroundFrame


def meets_robot_floor(fitted: GroundFrame | None, mount: GroundFrame | None, reach_m: float) -> bool:
    """Whether the fitted floor meets the robot's within ``reach_m`` ahead or behind (a crest's
    far side meets it behind the robot, a climb's foot ahead; a pit's floor far from either)."""
    if fitted is None or mount is None:
        return False
    tilt, height = fitted.tilt_from(mount)
    return abs(height) <= abs(math.tan(tilt)) * reach_m


def convex_break(fitted: GroundFrame | None, mount: GroundFrame | None, params) -> bool:
    """Whether the fitted floor falls away ahead of the robot's own floor (tilted down from it
    by more than ``params.mount_pitch_slack_deg`` and passing above it at the robot): a crest's
    far side -- or a rig pose the robot cannot have on the ground it stands on, as when the
    line is fitted through a low obstacle's top (camera 0.31 m high and pitched 5 degrees over
    that "floor", against a 0.40 m, 15 degree mounting; body pitch on drivable ground turns the
    camera about the wheels and changes its height by about a centimetre, not 9).

    Past a convex break every drivable ground point lies at or below the robot's floor, so an
    obstacle measured against the robot's floor as well as the chosen one never stops the robot
    on a real crest, and catches what the wrong fit hides. The pipeline counts points up to the
    camera's height (plus ``mount_height_slack_m``) there, not only to ``max_height_m``: a tall
    object 0.43 m ahead, whose matches read 0.43-0.46 m high, stood behind the same wrong fit
    (seed 9311 scene 160); the far-wall mismatch ``max_height_m`` guards against is measured
    against the chosen floor as before.
    """
    if fitted is None or mount is None:
        return False
    tilt, height = fitted.tilt_from(mount)
    return math.degrees(tilt) < -params.mount_pitch_slack_deg and height > 0.0
