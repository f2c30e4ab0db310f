"""The ground model: a line ``d = slope * v + intercept`` in v-disparity (:class:`GroundLine`)
and the limits the fit searches within (:class:`GroundParams`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..calibration import StereoCalibration
from ..errors import InputError


@dataclass(frozen=True)
class GroundLine:
    """The ground's line in v-disparity, ``d = slope * v + intercept`` (pixels of disparity).

    Falsy when no ground was found; ``reason`` then says why. ``score`` is the fraction of
    the counted pixels that lie within the fit's inlier band (0 when not found); ``rows`` the
    range of image rows ``(first, last)`` the inliers span; ``source`` is ``"hough"`` or
    ``"tracked"``.
    """

    found: bool
    slope: float = math.nan
    intercept: float = math.nan
    reason: str = ""
    score: float = 0.0
    rows: tuple[int, int] = (0, -1)
    source: str = ""

    def __bool__(self) -> bool:
        return bool(self.found)

    @classmethod
    def none(cls, reason: str) -> GroundLine:
        """A not-found result carrying ``reason``."""
        return cls(found=False, reason=reason)

    def disparity_at(self, v: float | np.ndarray) -> float | np.ndarray:
        """Ground disparity (pixels) at image row(s) ``v``; NaN when not found."""
        if np.ndim(v):
            va = np.asarray(v, dtype=np.float64)
            return self.slope * va + self.intercept if self.found else np.full(va.shape, np.nan)
        return self.slope * float(v) + self.intercept if self.found else math.nan

    @property
    def horizon_row(self) -> float:
        """Image row where the ground's disparity reaches 0 (the horizon); NaN if not found."""
        if not self.found or self.slope == 0:
            return math.nan
        return -self.intercept / self.slope

    def camera_pose(self, calibration: StereoCalibration) -> tuple[float, float]:
        """Camera height above the ground (m) and pitch (rad, positive = looking down).

        From ``d(v) = (B / h) * ((v - cy) cos(pitch) + f sin(pitch))`` for a plane below a
        camera with baseline ``B``; the calibration must be for the map the line was fitted on.
        """
        if not self.found:
            return (math.nan, math.nan)
        pitch = math.atan2(calibration.cy - self.horizon_row, calibration.f)
        height = calibration.baseline * math.cos(pitch) / self.slope
        return (height, pitch)

    def to_dict(self) -> dict[str, Any]:
        def num(x: float) -> float | None:
            return None if not math.isfinite(x) else float(x)

        return {
            "found": bool(self.found), "slope": num(self.slope), "intercept": num(self.intercept),
            "reason": self.reason, "score": float(self.score), "rows": list(self.rows),
            "source": self.source, "horizon_row": num(self.horizon_row),
        }


@dataclass(frozen=True)
class GroundParams:
    """How :func:`fit_ground_line` searches for the ground (frozen; validated).

    Attributes
    ----------
    slope_range : (float, float)
        Allowed slopes, disparity pixels per image row (positive: a floor ahead gets nearer
        towards the image bottom). For a camera at height ``h`` with baseline ``B`` and pitch
        ``p`` the slope is ``B cos(p) / h``; :meth:`from_camera` derives the range. The default
        covers baselines/heights from 0.02 to 2 (e.g. 7.5 cm at 3.7 m up to 20 cm at 10 cm).
    horizon_range : (float, float)
        Allowed horizon rows as fractions of the image height (0 = top row, 1 = bottom row;
        negative = above the image, a camera pitched down). The upper end says how much of the
        image bottom the ground must at least be able to fill.
    min_valid_fraction : float
        Fewer pixels with a disparity than this fraction of the map: "empty" result.
    min_support : float
        The ground's inliers must hold at least this fraction of the pixels with a disparity.
    min_rows_fraction : float
        The inliers must span at least this fraction of the image rows.
    min_disparity_span : float
        ... and at least this many pixels of disparity (rules out walls: a vertical segment).
    inlier_tolerance_px : float
        Half-width of the band, pixels of disparity, whose cells refine the line.
    slope_steps : int
        Slope samples in the Hough accumulator (the refinement does the precision).
    min_cell_count : int
        V-disparity cells with fewer counts do not vote (suppresses isolated mismatches).
    row_step : int
        Rows summed into one accumulator row for the vote (speed; refinement is at full rows).
    votes_per_row : int
        Only the strongest cells of each summed row vote.
    track_slope_tolerance, track_shift_px : float
        With a prior, the refit must stay within this relative slope change and this shift of
        the line (pixels of disparity, anywhere on the inlier rows) to count as tracked;
        otherwise the full search runs.
    near_support : float
        The line must hold at least this share of the counts on its nearest (bottom) 30 % of
        rows: a tracked line that no longer does is dropped (the ground moved: pitch, roll, a
        slope), and a whole-image line that does not gives way to a search of the near rows
        (source ``"near"``). 0 disables both.
    min_ground_disparity_px : float
        Cells below this disparity are left out of the fit: failed matches pile up at zero
        disparity, and ground that far away says little about the plane.
    candidates : int
        Hough peaks refined and compared.
    noise_floor : float
        Before voting, each summed row loses this many times its mean occupied-cell count
        (0 disables): the uniform clutter of mismatches on weak texture does not vote.
    below_penalty : float
        A candidate's score is its support minus this times the share of pixels beyond it
        (farther than the floor would be): the floor is the far envelope of what stands on it.
    """

    slope_range: tuple[float, float] = (0.02, 2.0)
    horizon_range: tuple[float, float] = (-1.0, 0.85)
    min_valid_fraction: float = 0.01
    min_support: float = 0.10
    min_rows_fraction: float = 0.12
    min_disparity_span: float = 2.0
    inlier_tolerance_px: float = 1.5
    slope_steps: int = 96
    min_cell_count: int = 2
    row_step: int = 4
    votes_per_row: int = 12
    track_slope_tolerance: float = 0.15
    track_shift_px: float = 3.0
    near_support: float = 0.35
    min_ground_disparity_px: float = 1.0
    candidates: int = 8
    below_penalty: float = 1.0
    noise_floor: float = 1.0

    def __post_init__(self) -> None:
        lo, hi = self.slope_range
        if not (0 < lo < hi and math.isfinite(hi)):
            raise InputError(f"slope_range must be 0 < lo < hi, got {self.slope_range!r}")
        hlo, hhi = self.horizon_range
        if not (hlo < hhi and math.isfinite(hlo) and math.isfinite(hhi)):
            raise InputError(f"horizon_range must be lo < hi, got {self.horizon_range!r}")
        for name in ("min_valid_fraction", "min_support", "min_rows_fraction"):
            val = getattr(self, name)
            if not 0 <= val < 1:
                raise InputError(f"{name} must be in [0, 1), got {val!r}")
        if self.inlier_tolerance_px <= 0:
            raise InputError(f"inlier_tolerance_px must be positive, got {self.inlier_tolerance_px!r}")
        if self.slope_steps < 8 or self.row_step < 1 or self.min_cell_count < 1 or self.votes_per_row < 1:
            raise InputError(
                "slope_steps >= 8, row_step >= 1, min_cell_count >= 1 and votes_per_row >= 1 are required"
            )

    @classmethod
    def from_camera(
        cls,
        calibration: StereoCalibration,
        height_m: tuple[float, float] = (0.05, 2.0),
        pitch_deg: tuple[float, float] = (-15.0, 40.0),
        **overrides: Any,
    ) -> GroundParams:
        """Slope and horizon limits for a camera of known geometry.

        Parameters
        ----------
        calibration : StereoCalibration
            Of the disparity map the line will be fitted on (``f``, ``cy``, ``baseline``, height).
        height_m : (float, float)
            Range of camera heights above the ground, metres.
        pitch_deg : (float, float)
            Range of downward pitch, degrees (0 = optical axis horizontal).
        """
        h0, h1 = height_m
        p0, p1 = pitch_deg
        if not (0 < h0 < h1):
            raise InputError(f"height_m must be 0 < lo < hi, got {height_m!r}")
        if not (-89 < p0 < p1 < 89):
            raise InputError(f"pitch_deg must be -89 < lo < hi < 89, got {pitch_deg!r}")
        pitches = np.radians([p0, p1, 0.0 if p0 < 0 < p1 else p0])
        cos_max, cos_min = float(np.cos(pitches).max()), float(np.cos(pitches).min())
        b = calibration.baseline
        rows = float(calibration.height)
        # Horizon row v_h = cy - f tan(pitch): looking further down moves it up.
        vh_top = calibration.cy - calibration.f * math.tan(math.radians(p1))
        vh_bot = calibration.cy - calibration.f * math.tan(math.radians(p0))
        kw: dict[str, Any] = {
            "slope_range": (b * cos_min / h1, b * cos_max / h0),
            "horizon_range": (vh_top / (rows - 1), min(vh_bot / (rows - 1), 0.95)),
        }
        kw.update(overrides)
        return cls(**kw)
