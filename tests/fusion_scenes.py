"""Synthetic scenes for the fusion tests: a flat ground plane seen by a level camera, boxes on it.

The ground disparity follows ``d = B (v - cy) / H`` (camera height H, baseline B), the v-disparity
line ``slope = B / H``, ``intercept = -B cy / H``; a box is fronto-parallel at depth Z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perception import disparity as fmt
from perception.calibration import StereoCalibration


@dataclass(frozen=True)
class Line:
    """Stands in for perception.terrain.GroundLine (same attribute contract)."""

    found: bool
    slope: float = 0.0
    intercept: float = 0.0
    reason: str = ""


def scene(rows=400, cols=640, *, height_m=0.5, boxes=(), ground_bgr=(60, 110, 90),
          texture=12.0, rough_px=0.0, seed=0):
    """Return (bgr, disp_int16, line, gt_obstacle_bool, calibration).

    boxes: tuples (u0, u1, depth_m, box_height_m, bgr).
    rough_px: amplitude of smooth bumps added to the ground disparity (pixels).
    """
    rng = np.random.default_rng(seed)
    cal = StereoCalibration(f=450.0, cx=cols / 2, cy=rows / 2 - 20, baseline=0.075,
                            width=cols, height=rows)
    slope = cal.baseline / height_m
    intercept = -cal.baseline * cal.cy / height_m
    v = np.arange(rows, dtype=np.float64)[:, None]
    d = np.broadcast_to(slope * v + intercept, (rows, cols)).copy()
    if rough_px:
        bumps = rng.normal(size=(rows // 20 + 1, cols // 20 + 1))
        import cv2
        bumps = cv2.resize(bumps, (cols, rows), interpolation=cv2.INTER_CUBIC)
        d = d + rough_px * bumps * (d > 0)
    d[d <= 0.5] = np.nan  # sky: no disparity
    img = np.empty((rows, cols, 3), np.float64)
    img[:] = ground_bgr
    img += rng.normal(0, texture, size=(rows, cols, 1))  # luminance texture
    img[np.isnan(d)] = (200, 180, 160)  # sky-ish
    gt = np.zeros((rows, cols), bool)
    for u0, u1, z, h, bgr in boxes:
        dz = cal.f * cal.baseline / z
        v_foot = cal.cy + cal.f * height_m / z
        v_top = cal.cy + cal.f * (height_m - h) / z
        r0, r1 = int(np.ceil(v_top)), int(np.floor(v_foot))
        d[r0:r1, u0:u1] = dz
        img[r0:r1, u0:u1] = bgr
        img[r0:r1, u0:u1] += rng.normal(0, texture, size=(r1 - r0, u1 - u0, 1))
        gt[r0:r1, u0:u1] = True
    bgr_u8 = np.clip(img, 0, 255).astype(np.uint8)
    disp = fmt.from_float(np.where(np.isnan(d), np.nan, d))
    return bgr_u8, disp, Line(True, slope, intercept), gt, cal


def depth_obstacles(disp, line, tolerance_px=1.0):
    """Depth-only obstacle image in the terrain contract's sense (|d - ground| > tolerance)."""
    d = fmt.to_float(disp)
    g = line.slope * np.arange(disp.shape[0])[:, None] + line.intercept
    with np.errstate(invalid="ignore"):
        return np.isfinite(d) & (np.abs(d - g) > tolerance_px)
