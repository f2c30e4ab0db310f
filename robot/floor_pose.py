"""How a fitted ground line relates to the floor the robot stands on (its camera mounting).

Pure geometry on two :class:`~perception.ground_frame.GroundFrame` planes seen from the same
camera: the fitted one (from the disparity map's ground line) and the mounting's (the robot's
own floor). :func:`choose_floor` picks the :class:`Floor` the vetoes of :mod:`robot.pipeline`
measure against from these; ``params`` is the pipeline's ``VetoParams`` (read by attribute).
Also the first veto's measure, depth along the optical axis (:func:`corridor_clearance`), for
callers without a ground line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from perception import disparity as fmt
from perception.calibration import StereoCalibration
from perception.ground_frame import GroundFrame

@dataclass(frozen=True)
class Floor:
    """The ground the vetoes measure against: ``near`` up to ``hinge_m`` ahead (forward along
    ``near``), ``far`` beyond it (None: ``near`` throughout). The robot's own floor followed by
    a fitted slope is ``Floor(mount, fitted, hinge)``. ``sure`` is False when no fitted line
    describes the ground ahead (only the robot's own floor is known): missing ground then needs
    a drop edge or the deep tolerance."""

    near: GroundFrame
    far: GroundFrame | None = None
    hinge_m: float = float("inf")
    sure: bool = True

    def pieces(self) -> list[tuple[GroundFrame, float, float]]:
        """``(frame, from_m, to_m)``: each plane and the forward range (along ``near``) it holds."""
        if self.far is None:
            return [(self.near, -math.inf, math.inf)]
        return [(self.near, -math.inf, self.hinge_m), (self.far, self.hinge_m, math.inf)]

    def row_disparities(self, rows: int) -> list[tuple[int, GroundFrame, np.ndarray]]:
        """``(index, frame, g)`` for each piece that holds an image row: ``g`` its floor's
        disparity on the rows whose central ray meets the ground in the piece's range, 0 on
        the others (a row belongs to the piece where ``near``'s plane puts it)."""
        c = self.near.calibration
        reach, _ = self.near.plane_points(np.arange(rows), np.full(rows, int(round(c.cx))))
        out = []
        for i, (frame, lo, hi) in enumerate(self.pieces()):
            g = np.where((reach >= lo) & (reach < hi), floor_disparity(frame, rows), 0.0)
            if np.any(g > 0):
                out.append((i, frame, g))
        return out


def floor_disparity(frame: GroundFrame, rows: int) -> np.ndarray:
    """Disparity (pixels) of the frame's floor plane on each image row."""
    c = frame.calibration
    v = np.arange(rows, dtype=np.float64)
    p = frame.pitch_rad
    return c.baseline / frame.height_m * ((v - c.cy) * math.cos(p) + c.f * math.sin(p)) - c.doffs


def nearest_visible_ground_m(frame: GroundFrame, rows: int) -> float:
    """Forward distance where the bottom image row's central ray meets the ground plane."""
    c = frame.calibration
    f, _ = frame.plane_points(np.array([rows - 1]), np.array([int(round(c.cx))]))
    return float(f[0])


def mount_frame(calibration: StereoCalibration, params, shape: tuple[int, int]
                ) -> GroundFrame | None:
    """The floor the robot stands on, from the camera's mounting (None if not given)."""
    if params.mount_height_m is None or params.mount_pitch_deg is None:
        return None
    rows, cols = shape
    cal = calibration if calibration.size == (cols, rows) else calibration.scaled(cols, rows)
    return GroundFrame(cal, float(params.mount_height_m), math.radians(params.mount_pitch_deg))


def _consistent(fitted: GroundFrame, mount: GroundFrame, params) -> bool:
    return (abs(fitted.height_m - mount.height_m) <= params.mount_height_slack_m
            and abs(math.degrees(fitted.pitch_rad - mount.pitch_rad)) <= params.mount_pitch_slack_deg)


def slope_hinge_m(fitted: GroundFrame, mount: GroundFrame, params) -> float | None:
    """Where a fitted floor that is a drivable slope meets the robot's own floor (forward, m;
    ``-inf`` when it holds from the robot on), or None when it is no drivable slope: tilted
    more than ``max_slope_deg + slope_slack_deg``, or meeting the robot's floor far behind
    while passing well below the robot (a parallel lower floor -- a drop -- never meets it)."""
    tilt, height = fitted.tilt_from(mount)
    if abs(math.degrees(tilt)) > params.max_slope_deg + params.slope_slack_deg:
        return None
    if abs(height) <= params.mount_height_slack_m:
        return -math.inf
    if abs(tilt) < 1e-3:
        return None
    hinge = -height / math.tan(tilt)
    return hinge if -params.hinge_behind_m <= hinge <= params.max_hinge_m else None


def choose_floor(fitted: GroundFrame | None, mount: GroundFrame | None, params
                 ) -> tuple[Floor | None, bool]:
    """The floor to measure against, and whether the mounting's floor is checked as well.

    No mounting: the fitted floor. Fitted and mounting agree: the fitted one (and the
    mounting's too, for missing ground). A fitted drivable slope (:func:`slope_hinge_m`): the
    robot's floor up to where the slope meets it, the slope beyond. Otherwise (no line, a
    line on a lower floor -- a drop's, or the field beyond a crest: in one frame they look
    alike --, anything steeper): the robot's own floor, not ``sure``.
    """
    if mount is None:
        return (Floor(fitted) if fitted is not None else None), False
    if fitted is not None:
        if _consistent(fitted, mount, params):
            return Floor(fitted), True
        hinge = slope_hinge_m(fitted, mount, params)
        if hinge is not None:
            if hinge == -math.inf:
                return Floor(fitted), False
            return Floor(mount, fitted, hinge, sure=False), False
    return Floor(mount, sure=False), False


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


def corridor_clearance(disp: np.ndarray, obstacle: np.ndarray, calib: StereoCalibration | None,
                       half_width_m: float, max_range_m: float = 3.0,
                       min_pixels: int = 150) -> float:
    """Depth (m) along the optical axis to the nearest obstacle inside the driving corridor.

    The first veto's measure, kept for callers without a ground line; the pipeline measures
    along the ground instead (:func:`obstacle_clearance`).

    Obstacle pixels (the terrain stage's mask, with a disparity) are back-projected with the
    calibration; those within ``half_width_m`` of the rig's centre count, and the distance is
    the ``min_pixels``-th nearest, so a few speckles never stop the robot but a real surface
    does. ``inf`` when fewer than ``min_pixels`` pixels are in the corridor within
    ``max_range_m``; ``nan`` without a calibration.
    """
    if calib is None:
        return float("nan")
    if calib.size != (disp.shape[1], disp.shape[0]):
        calib = calib.scaled(disp.shape[1], disp.shape[0])
    rows, cols = np.nonzero(obstacle & (disp > 0))
    if rows.size < min_pixels:
        return float("inf")
    d = disp[rows, cols].astype(np.float32) / fmt.DPP + calib.doffs
    z = calib.f * calib.baseline / d
    # from the rig's centre, half a baseline right of the (left) reference camera's axis
    lateral = np.abs((cols - calib.cx) * z / calib.f - 0.5 * calib.baseline)
    zc = z[(lateral <= half_width_m) & (z <= max_range_m)]
    if zc.size < min_pixels:
        return float("inf")
    return float(np.partition(zc, min_pixels - 1)[min_pixels - 1])
