"""Pixels in the ground's frame: forward distance along the ground, lateral offset, height.

The traversability label (Kostavelis et al.'s 0.5 m rule, ``robot/sim/DATASET.md``) measures
the distance forward *along the ground from the point below the camera*, not the depth along
the optical axis: for a camera pitched 15 degrees down the two differ by several centimetres
at 0.5 m, which is the whole margin of the threshold. This module turns a pixel with a
disparity into that frame, with the camera's height and pitch taken from the fitted ground line
(:meth:`perception.terrain.GroundLine.camera_pose`) and the calibration, so the vetoes and the
features measure what the label measures. Roll is ignored (the ground line has none).

Frame: ``forward`` along the ground ahead of the point below the camera, ``lateral`` to the
right of the rig's centre, ``height`` above the ground plane (negative below it), metres.

The rig's centre is midway between the two cameras. The disparity map is the left camera's
(left-referenced matcher, the OAK's ``RECTIFIED_LEFT`` alignment, the simulator's left eye), so a
column's ray starts at the left camera, half a baseline left of the centre; a rig mounted centred
(the simulator's, an OAK-D on the robot's centre line) puts that centre on the robot's centre
line, which every consumer (the corridor, the hazard memory's cells, the motion guard) takes as
lateral 0. Measured from the left camera's axis instead, every lateral figure sat half a baseline
(3.75 cm at 7.5 cm) to the right of the truth. The inverse projections (a lateral back to a
column) add :attr:`GroundFrame.camera_lateral_m` back the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import disparity as fmt
from .calibration import StereoCalibration

__all__ = ["GroundFrame", "drop_edges", "ground_frame"]


@dataclass(frozen=True)
class GroundFrame:
    """A camera's pose over the ground plane, and the pixel conversions it allows.

    ``calibration`` is the one of the disparity map (same size); ``height_m`` the optical
    centre's height above the plane; ``pitch_rad`` the downward pitch of the optical axis.
    """

    calibration: StereoCalibration
    height_m: float
    pitch_rad: float

    @property
    def camera_lateral_m(self) -> float:
        """Lateral (m, + = right) of the reference (left) camera's optical axis from the rig's
        centre: ``-baseline / 2``. A column's lateral is its offset from that axis plus this;
        a lateral minus this is the offset a column projects from."""
        return -0.5 * float(self.calibration.baseline)

    def points(self, rows: np.ndarray, cols: np.ndarray, disp_px: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(forward, lateral, height)`` in metres of pixels ``(rows, cols)`` with disparity
        ``disp_px`` (pixels, float; must be > 0 after ``doffs``); lateral from the rig's centre."""
        c = self.calibration
        z = c.f * c.baseline / (np.asarray(disp_px, np.float32) + np.float32(c.doffs))
        y_down = (rows.astype(np.float32) - np.float32(c.cy)) * z / np.float32(c.f)
        lateral = ((cols.astype(np.float32) - np.float32(c.cx)) * z / np.float32(c.f)
                   + np.float32(self.camera_lateral_m))
        cp, sp = np.float32(math.cos(self.pitch_rad)), np.float32(math.sin(self.pitch_rad))
        forward = z * cp - y_down * sp
        down = z * sp + y_down * cp
        return forward, lateral, np.float32(self.height_m) - down

    def plane_points(self, rows: np.ndarray, cols: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
        """``(forward, lateral)`` where each pixel's ray meets the ground plane; ``inf``
        for rays at or above the horizon. This is where the ground *should* be seen: a pixel
        that sees something below the band there marks missing ground at that distance."""
        c = self.calibration
        ry = (rows.astype(np.float32) - np.float32(c.cy)) / np.float32(c.f)
        rx = (cols.astype(np.float32) - np.float32(c.cx)) / np.float32(c.f)
        cp, sp = np.float32(math.cos(self.pitch_rad)), np.float32(math.sin(self.pitch_rad))
        down = sp + ry * cp  # per unit of camera depth
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(down > 1e-6, np.float32(self.height_m) / down, np.inf)
            forward = np.where(np.isfinite(t), t * (cp - ry * sp), np.inf)
            lateral = np.where(np.isfinite(t), t * rx + np.float32(self.camera_lateral_m), np.inf)
        return forward.astype(np.float32), lateral.astype(np.float32)

    def tilt_from(self, other: GroundFrame) -> tuple[float, float]:
        """This plane seen from ``other``'s frame (same camera): ``(tilt_rad, height_m)`` --
        how much it rises ahead relative to ``other``'s plane (positive: an up-slope), and its
        height above ``other``'s plane at ``other``'s origin (the point below the camera)."""
        tilt = self.pitch_rad - other.pitch_rad
        return tilt, other.height_m - self.height_m / math.cos(tilt)

    def of_map(self, disp_int16: np.ndarray, select: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(rows, cols, forward, lateral, height)`` of the pixels of ``select`` (bool mask)
        that carry a positive disparity in the fixed-point map."""
        rows, cols = np.nonzero(select & (disp_int16 > 0))
        d = disp_int16[rows, cols].astype(np.float32) / np.float32(fmt.DPP)
        fwd, lat, hgt = self.points(rows, cols, d)
        return rows, cols, fwd, lat, hgt


def ground_frame(ground, calibration: StereoCalibration | None, shape: tuple[int, int]
                 ) -> GroundFrame | None:
    """The :class:`GroundFrame` of a fitted ground line on a map of ``shape`` (rows, cols);
    None without a calibration or a ground line, or for an implausible pose."""
    if calibration is None or not ground:
        return None
    rows, cols = shape
    if calibration.size != (cols, rows):
        calibration = calibration.scaled(cols, rows)
    h, pitch = ground.camera_pose(calibration)
    if not (math.isfinite(h) and h > 0 and math.isfinite(pitch)):
        return None
    return GroundFrame(calibration, float(h), float(pitch))


def drop_edges(disp_int16: np.ndarray, jump: float, rows: int, select: np.ndarray | None = None
               ) -> np.ndarray:
    """Pixels on the near side of a drop edge: up the image column, within ``rows`` rows
    above, a valid disparity at least ``jump`` (relative) smaller. Behind an edge the ground
    is hidden by the edge itself, so the next surface seen up the column is farther by the
    drop's share of the camera height; ground that bends away (a crest, a slope) is seen
    continuously and changes by a few percent over a few rows near the camera.
    ``select`` (bool, same shape) limits the near-side pixels looked at."""
    out = np.zeros(disp_int16.shape, bool)
    near_all = disp_int16 > 0
    if select is not None:
        near_all &= select
    hit = np.flatnonzero(near_all.any(axis=1))
    if hit.size == 0:
        return out
    k_max = max(1, int(rows))
    r0 = max(0, int(hit[0]) - k_max)  # only the rows holding near pixels, and those above them
    d = disp_int16[r0:].astype(np.int32)
    near = near_all[r0:]
    limit = (d * (1.0 - jump)).astype(np.int32)
    band = out[r0:]
    for k in range(1, k_max + 1):
        above = d[:-k]
        band[k:] |= near[k:] & (above > 0) & (above <= limit[k:])
    return out
