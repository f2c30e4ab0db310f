"""Where the robot can go: free distance per column and sector of the fused map, best heading."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..calibration import StereoCalibration
from .params import FusionParams, Traversability


@dataclass(frozen=True)
class SteeringSummary:
    """Where the robot can go, from the fused map.

    Attributes
    ----------
    sector_headings_rad : tuple of float
        Centre heading of each sector, left to right in the image; positive = left of the
        optical axis (counter-clockwise, REP-103).
    sector_free_m : tuple of float
        Free distance ahead in each sector (the worst column of the sector), metres.
    best_heading_rad : float
        Heading of the sector with the most free distance (ties go to the straightest).
    best_free_m : float
        Free distance along ``best_heading_rad``.
    free_ahead_m : float
        Free distance in the sector containing heading 0.
    """

    sector_headings_rad: tuple[float, ...]
    sector_free_m: tuple[float, ...]
    best_heading_rad: float
    best_free_m: float
    free_ahead_m: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "sector_headings_rad": [round(x, 4) for x in self.sector_headings_rad],
            "sector_free_m": [round(x, 3) for x in self.sector_free_m],
            "best_heading_rad": round(self.best_heading_rad, 4),
            "best_free_m": round(self.best_free_m, 3),
            "free_ahead_m": round(self.free_ahead_m, 3),
        }


def steering_summary(classes_small: np.ndarray, depth_m: np.ndarray, ground_depth_rows: np.ndarray,
                     calibration: StereoCalibration, k: int,
                     params: FusionParams) -> tuple[SteeringSummary, np.ndarray]:
    """Free distance per column and per angular sector, and the best heading.

    Parameters
    ----------
    classes_small : ndarray, uint8, shape (rows, cols)
        Classes at the working resolution.
    depth_m : ndarray, float32, shape (rows, cols)
        Depth of each working pixel (region depth where the pixel has none; NaN unknown).
    ground_depth_rows : ndarray, float32, shape (rows,)
        Depth of the ground line at each row (inf above the horizon).
    calibration : StereoCalibration
        Of the full-resolution images.
    k : int
        Downsampling factor.
    params : FusionParams

    Returns
    -------
    summary : SteeringSummary
    column_free_m : ndarray, float32, shape (cols,)
        Per column: ``min(nearest obstacle, farthest traversable ground seen)``, capped at
        ``params.max_range_m``; 0 where the column shows no traversable ground (unknown is
        not free).
    """
    rows, cols = classes_small.shape
    cap = np.float32(params.max_range_m)
    obst = classes_small == Traversability.OBSTACLE
    trav = classes_small == Traversability.TRAVERSABLE
    gd = np.minimum(np.nan_to_num(ground_depth_rows, nan=np.inf, posinf=np.inf), cap)
    # An obstacle's distance is its own depth, or the ground depth at its foot (lowest row)
    # when that is nearer: the wheels meet it there.
    od = np.where(obst, np.nan_to_num(depth_m, nan=np.inf), np.inf)
    near_obst = od.min(axis=0)
    any_obst = obst.any(axis=0)
    foot_row = rows - 1 - np.argmax(obst[::-1], axis=0)
    foot = np.where(any_obst, gd[foot_row], np.inf)
    obst_dist = np.minimum(near_obst, foot)
    # Only rows below the horizon can show ground: "traversable" above it proves nothing.
    below_horizon = np.isfinite(ground_depth_rows)[:, None]
    trav_depth = np.where(trav & below_horizon, gd[:, None], 0.0)
    seen = trav_depth.max(axis=0)
    free = np.minimum(np.minimum(obst_dist, seen), cap).astype(np.float32)
    n = min(int(params.n_sectors), cols)
    edges = np.linspace(0, cols, n + 1).round().astype(int)
    sector_free = [float(free[a:b].min()) for a, b in zip(edges[:-1], edges[1:])]
    u_full = (edges[:-1] + edges[1:]) / 2.0 * k
    headings = [float(-np.arctan2(u - calibration.cx, calibration.f)) for u in u_full]
    best_free = max(sector_free)
    # Ties (within 5 % or 0.1 m) go to the sector closest to straight ahead.
    close = [i for i, f in enumerate(sector_free) if f >= best_free - max(0.1, 0.05 * best_free)]
    best = min(close, key=lambda i: abs(headings[i]))
    u0 = calibration.cx / k
    ahead = int(np.clip(np.searchsorted(edges, u0, side="right") - 1, 0, n - 1))
    summary = SteeringSummary(tuple(headings), tuple(sector_free), headings[best],
                              sector_free[best], sector_free[ahead])
    return summary, free
