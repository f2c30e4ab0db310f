"""The one fixed-point disparity format every stage of stereotrav speaks.

A disparity map is an ``int16`` array of shape ``(rows, cols)`` holding disparity in pixels
times :data:`DPP` (16 sub-pixel steps per pixel, 4 fractional bits: the convention of OpenCV's
StereoBM/SGBM, ROS ``stereo_msgs`` and the OAK-D subpixel output). Pixels without a disparity
hold :data:`INVALID`. Convert in exactly one place: :func:`to_float` for users, and
:func:`from_float` for data that arrives as floats (ground truth, other matchers).
"""

from __future__ import annotations

import numpy as np

#: Disparity steps per pixel: a stored value ``v`` means ``v / DPP`` pixels.
DPP: int = 16
#: log2(DPP): the number of fractional bits.
FRACTION_BITS: int = 4
#: Sentinel stored where no disparity was found (smaller than any valid value).
INVALID: int = -32768
#: dtype of every fixed-point disparity map.
DTYPE = np.int16
#: Largest disparity (in pixels) the format can hold.
MAX_DISPARITY_PX: float = (np.iinfo(np.int16).max) / DPP


def valid_mask(disp: np.ndarray) -> np.ndarray:
    """Boolean mask of pixels that carry a disparity."""
    return disp != INVALID


def to_float(disp: np.ndarray) -> np.ndarray:
    """Fixed-point disparity (int16, x DPP) to float32 pixels, NaN where there is none."""
    disp = np.asarray(disp)
    if disp.dtype != DTYPE:
        raise TypeError(f"fixed-point disparity must be int16, got {disp.dtype}")
    out = disp.astype(np.float32) / DPP
    out[disp == INVALID] = np.nan
    return out


def from_float(disp: np.ndarray, *, min_valid: float = 0.0) -> np.ndarray:
    """Float disparity in pixels (NaN/inf/below ``min_valid`` = none) to the fixed-point format."""
    disp = np.asarray(disp, dtype=np.float64)
    ok = np.isfinite(disp) & (disp >= min_valid) & (disp <= MAX_DISPARITY_PX)
    out = np.full(disp.shape, INVALID, dtype=DTYPE)
    out[ok] = np.rint(disp[ok] * DPP).astype(DTYPE)
    return out


def to_kitti_png16(disp: np.ndarray) -> np.ndarray:
    """Fixed-point disparity to the KITTI PNG convention: uint16, disparity x 256, 0 = none."""
    disp = np.asarray(disp)
    if disp.dtype != DTYPE:
        raise TypeError(f"fixed-point disparity must be int16, got {disp.dtype}")
    ok = (disp != INVALID) & (disp > 0)
    out = np.zeros(disp.shape, dtype=np.uint16)
    out[ok] = disp[ok].astype(np.uint16) * (256 // DPP)
    return out


def from_kitti_png16(png: np.ndarray) -> np.ndarray:
    """KITTI uint16 PNG disparity (x 256, 0 = none) to the fixed-point format (rounded)."""
    png = np.asarray(png)
    if png.dtype != np.uint16:
        raise TypeError(f"KITTI disparity PNG must be uint16, got {png.dtype}")
    out = np.full(png.shape, INVALID, dtype=DTYPE)
    ok = png > 0
    out[ok] = ((png[ok].astype(np.int32) + 8) // (256 // DPP)).astype(DTYPE)
    return out


def depth_to_disparity(depth_m: np.ndarray, f_px: float, baseline_m: float) -> np.ndarray:
    """Metric depth (m, 0/NaN/inf = none) to fixed-point disparity with ``d = f * B / Z``."""
    depth = np.asarray(depth_m, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(depth > 0, f_px * baseline_m / depth, np.nan)
    return from_float(d, min_valid=0.0)


def disparity_to_depth(disp: np.ndarray, f_px: float, baseline_m: float) -> np.ndarray:
    """Fixed-point disparity to metric depth in metres (float32, NaN where none or zero)."""
    d = to_float(disp)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (f_px * baseline_m) / d
    z[~np.isfinite(z) | (d <= 0)] = np.nan
    return z.astype(np.float32)
