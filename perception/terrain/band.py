"""The ground band around the line and what it makes of each pixel: ground, obstacle (above
the band) or negative obstacle (below it: holes, drops)."""

from __future__ import annotations

import math

import numpy as np

from .. import disparity as fmt
from ..calibration import StereoCalibration
from ..errors import InputError
from .ground import GroundLine
from .vdisp import _check_disparity

#: Pixel labels of :func:`label_pixels` (the same codes as the simulator's ground-truth masks).
LABEL_NONE, LABEL_GROUND, LABEL_OBSTACLE, LABEL_NEGATIVE = 0, 1, 2, 3

#: The metric band: the largest step up (and optionally down), metres (see :func:`ground_band`).
Roughness = float | tuple[float, float] | None


def ground_band(
    ground: GroundLine,
    rows: int,
    tolerance_px: float,
    *,
    roughness_m: Roughness = None,
    calibration: StereoCalibration | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-row disparity limits ``(lo, hi)`` of the ground band, pixels of disparity.

    ``hi = g + tol_hi`` and ``lo = g - tol_lo`` around the ground disparity ``g(v)``. With only
    ``tolerance_px`` both tolerances equal it. With ``roughness_m`` (the largest step up, and
    optionally down, in metres the robot can drive over) the metric band is added: a point at
    height ``H`` above the plane on row ``v`` has disparity ``g * h / (h - H)`` for a camera
    ``h`` above the plane (height from the line and the calibration), so
    ``tol_hi = max(tolerance_px, g * H / (h - H))`` and ``tol_lo = max(tolerance_px,
    g * H' / (h + H'))``; ``tolerance_px`` stays the floor that covers matching noise.

    Returns
    -------
    lo, hi : (rows,) float64
        Empty band (``lo = +inf``, ``hi = -inf``) on every row when ``ground`` is falsy, and on
        the rows at or above the horizon (``g <= 0``), so every pixel with a disparity there
        counts as off the ground.
    """
    if not (tolerance_px >= 0 and math.isfinite(tolerance_px)):
        raise InputError(f"tolerance_px must be finite and >= 0, got {tolerance_px!r}")
    if not ground:
        return np.full(rows, np.inf), np.full(rows, -np.inf)
    g = ground.slope * np.arange(rows, dtype=np.float64) + ground.intercept
    tol_hi = np.full(rows, float(tolerance_px))
    tol_lo = tol_hi.copy()
    if roughness_m is not None:
        if calibration is None:
            raise InputError("roughness_m needs a calibration to convert metres to disparity")
        up, down = (roughness_m, roughness_m) if np.isscalar(roughness_m) else roughness_m
        if not (up >= 0 and down >= 0):
            raise InputError(f"roughness_m must be >= 0, got {roughness_m!r}")
        h, _ = ground.camera_pose(calibration)
        gpos = np.maximum(g, 0.0)
        if h > up:
            tol_hi = np.maximum(tol_hi, gpos * up / (h - up))
        else:  # anything up to the camera's height is drivable: no upper limit below the horizon
            tol_hi = np.where(g > 0, np.inf, tol_hi)
        tol_lo = np.maximum(tol_lo, gpos * down / (h + down))
    lo, hi = g - tol_lo, g + tol_hi
    # At and above the horizon the plane has no positive disparity: nothing seen there can be
    # floor (it is higher than the camera), so the band is empty and all of it counts off-line.
    above = g <= 0
    lo[above], hi[above] = np.inf, -np.inf
    return lo, hi


def _band_fixed_point(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-row band limits (pixels) as int16 column vectors in DPP units, rounded inwards, so
    the integer disparity map is compared without converting it."""
    lo_fp = np.clip(np.ceil(lo * fmt.DPP), -32767, 32767).astype(np.int16)[:, None]
    hi_fp = np.clip(np.floor(hi * fmt.DPP), -32767, 32767).astype(np.int16)[:, None]
    return lo_fp, hi_fp


def _fixed_band(
    disp_int16: np.ndarray, ground: GroundLine, tolerance_px: float, roughness_m: Roughness,
    calibration: StereoCalibration | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The checked map and the ground band's per-row limits in its fixed-point units: what
    :func:`label_pixels` and :func:`obstacle_mask` compare each pixel with."""
    disp = _check_disparity(disp_int16, "disp_int16")
    lo, hi = ground_band(ground, disp.shape[0], tolerance_px, roughness_m=roughness_m,
                         calibration=calibration)
    lo_fp, hi_fp = _band_fixed_point(lo, hi)
    return disp, lo_fp, hi_fp


def label_pixels(
    disp_int16: np.ndarray,
    ground: GroundLine,
    tolerance_px: float,
    *,
    roughness_m: Roughness = None,
    calibration: StereoCalibration | None = None,
) -> np.ndarray:
    """Per-pixel labels against the ground band.

    Returns
    -------
    (rows, cols) uint8
        ``0`` no disparity, ``1`` ground (inside the band), ``2`` obstacle (nearer than the band:
        stands up from the ground), ``3`` negative obstacle (farther than the band: below the
        ground, e.g. a hole or a drop; above the horizon, far structure). The codes match the
        simulator's ground-truth masks. When ``ground`` is falsy every pixel with a disparity
        is ``2`` (fail safe: nothing is known to be drivable).
    """
    disp, lo_fp, hi_fp = _fixed_band(disp_int16, ground, tolerance_px, roughness_m, calibration)
    valid = disp != fmt.INVALID
    out = np.zeros(disp.shape, np.uint8)
    if not ground:
        out[valid] = LABEL_OBSTACLE
        return out
    above = disp > hi_fp
    # Rows with an empty band (above the horizon) are "above": higher than the camera.
    below = (disp < lo_fp) & valid & ~above
    out[valid] = LABEL_GROUND
    out[above] = LABEL_OBSTACLE
    out[below] = LABEL_NEGATIVE
    return out


def obstacle_mask(
    disp_int16: np.ndarray,
    ground: GroundLine,
    tolerance_px: float,
    *,
    roughness_m: Roughness = None,
    calibration: StereoCalibration | None = None,
) -> np.ndarray:
    """Obstacle image: pixels with a disparity outside the ground band (both sides).

    Parameters
    ----------
    disp_int16 : (rows, cols) int16
        Fixed-point disparity map.
    ground : GroundLine
        Fitted on this map's rows. When falsy, every pixel with a disparity is an obstacle.
    tolerance_px : float
        Half-width of the band in pixels of disparity (see :func:`ground_band` for the metric
        ``roughness_m`` form).

    Returns
    -------
    (rows, cols) bool
        True where the pixel stands above the band (obstacle) or lies below it (negative
        obstacle: hole, drop, stair edge). Pixels without a disparity are False.
    """
    disp, lo_fp, hi_fp = _fixed_band(disp_int16, ground, tolerance_px, roughness_m, calibration)
    if not ground:
        return disp != fmt.INVALID
    # INVALID (-32768) is below every lo_fp, so mask it out once.
    return ((disp > hi_fp) | (disp < lo_fp)) & (disp != fmt.INVALID)
