"""Terrain analysis in v-disparity: ground line, obstacle image and traversability features.

The v-disparity image (Labayrade et al.; used by Kostavelis et al. 2011 and De Cubber &
Doroftei) histograms each image row of a disparity map by disparity. A planar floor seen by a
forward-looking camera draws a straight line ``d = slope * v + intercept`` in it; anything that
stands up from the floor draws a near-vertical segment, a hole or drop lies to the left of the
line. This module

* builds the v-disparity image from the fixed-point map in one :func:`numpy.bincount`
  (:func:`vdisparity`),
* fits the ground line with a count-weighted Hough transform restricted to the slopes a
  forward-looking camera can see, refined by weighted least squares on the inliers, and returns a
  falsy :class:`GroundLine` with a reason when there is no ground (:func:`fit_ground_line`),
* marks pixels outside the tolerance band around the line as obstacles, below-ground pixels
  (negative obstacles) included (:func:`obstacle_mask`, :func:`label_pixels`), the band given in
  disparity pixels and optionally as a metric roughness converted with the calibration,
* and sums, per row, the v-disparity counts outside the band: the paper's feature vector, or a
  resolution-independent binned form (:class:`FeatureSpec`, :func:`compute_features`).

:class:`TerrainAnalyzer` chains the stages for a stream of frames and keeps the previous
frame's ground line as a tracking prior. All lines are in pixels of disparity and image rows of
the map they were fitted on; the fixed-point format is :mod:`perception.disparity`'s.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from . import disparity as fmt
from .calibration import StereoCalibration
from .errors import CalibrationError, InputError

__all__ = [
    "CORRIDOR_SPEC",
    "DEFAULT_SPEC",
    "GROUND_SPEC",
    "PAPER_SPEC",
    "blind_features",
    "ground_features",
    "paper_spec",
    "FeatureSpec",
    "GroundLine",
    "GroundParams",
    "TerrainAnalyzer",
    "TerrainResult",
    "compute_features",
    "fit_ground_line",
    "ground_band",
    "label_pixels",
    "obstacle_mask",
    "offline_mask",
    "remove_lateral_slope",
    "vdisparity",
]

#: Pixel labels of :func:`label_pixels` (the same codes as the simulator's ground-truth masks).
LABEL_NONE, LABEL_GROUND, LABEL_OBSTACLE, LABEL_NEGATIVE = 0, 1, 2, 3

_ALLOWED_BINS_PER_PX = (1, 2, 4, 8, 16)


# ---------------------------------------------------------------------------------------------
# v-disparity
# ---------------------------------------------------------------------------------------------


def _check_disparity(disp: np.ndarray, name: str = "disp") -> np.ndarray:
    disp = np.asarray(disp)
    if disp.dtype != fmt.DTYPE:
        raise InputError(f"{name} must be the int16 fixed-point format (x{fmt.DPP}), got {disp.dtype}")
    if disp.ndim != 2 or disp.shape[0] < 2 or disp.shape[1] < 1:
        raise InputError(f"{name} must be a 2-D (rows, cols) map, got shape {disp.shape}")
    return disp


def _check_binning(disparity_range: int, min_disparity: int, bins_per_px: int) -> None:
    if int(disparity_range) != disparity_range or disparity_range < 2:
        raise InputError(f"disparity_range must be an integer >= 2, got {disparity_range!r}")
    if int(min_disparity) != min_disparity or min_disparity < 0:
        raise InputError(f"min_disparity must be an integer >= 0, got {min_disparity!r}")
    if bins_per_px not in _ALLOWED_BINS_PER_PX:
        raise InputError(f"bins_per_px must be one of {_ALLOWED_BINS_PER_PX}, got {bins_per_px!r}")
    if (min_disparity + disparity_range) > fmt.MAX_DISPARITY_PX:
        raise InputError("min_disparity + disparity_range exceeds what the int16 format holds")


def vdisparity(
    disp_int16: np.ndarray, disparity_range: int, min_disparity: int = 0, bins_per_px: int = 1
) -> np.ndarray:
    """V-disparity image of a fixed-point disparity map.

    Parameters
    ----------
    disp_int16 : (rows, cols) int16
        Disparity in the :mod:`perception.disparity` format (``INVALID`` = none).
    disparity_range : int
        Number of whole-pixel disparities covered: ``min_disparity`` up to
        ``min_disparity + disparity_range`` (exclusive).
    min_disparity : int
        Disparity of the first bin, pixels.
    bins_per_px : int
        Sub-pixel binning: 1 (integer bins), 2, 4, 8 or 16 (the format's full resolution).

    Returns
    -------
    (rows, disparity_range * bins_per_px) int32
        Entry ``(v, b)`` counts the pixels of row ``v`` whose disparity rounds to bin ``b``;
        bin ``b`` is centred on ``min_disparity + b / bins_per_px`` pixels. Pixels without a
        disparity or outside the range are not counted.
    """
    disp = _check_disparity(disp_int16, "disp_int16")
    _check_binning(disparity_range, min_disparity, bins_per_px)
    rows = disp.shape[0]
    nb = int(disparity_range) * bins_per_px
    step = fmt.DPP // bins_per_px
    idx = disp.astype(np.int32)
    # Round to the nearest bin centre; INVALID (-32768) lands far below bin 0.
    idx -= int(min_disparity) * fmt.DPP - step // 2
    idx >>= int(step).bit_length() - 1  # step is a power of two: an arithmetic shift floors
    # Out-of-range values go to one dump column at each end of the row, so one bincount over
    # the whole map does it with no boolean indexing (which costs more than the count).
    np.clip(idx, -1, nb, out=idx)
    idx += (np.arange(rows, dtype=np.int32) * (nb + 2) + 1)[:, None]
    counts = np.bincount(idx.ravel(), minlength=rows * (nb + 2)).reshape(rows, nb + 2)
    return np.ascontiguousarray(counts[:, 1:-1], dtype=np.int32)


# ---------------------------------------------------------------------------------------------
# Ground line
# ---------------------------------------------------------------------------------------------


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


def _row_weights(vd: np.ndarray, min_count: int) -> np.ndarray:
    # sqrt compresses the counts so a large fronto-parallel obstacle (many pixels in few cells)
    # does not outvote a floor spread over many rows: the Hough then favours the longest line.
    w = np.sqrt(vd, dtype=np.float32)
    w[vd < min_count] = 0
    return w


def _wls(v: np.ndarray, b: np.ndarray, w: np.ndarray) -> tuple[float, float] | None:
    sw = w.sum()
    if sw <= 0:
        return None
    mv, mb = (w * v).sum() / sw, (w * b).sum() / sw
    svv = (w * (v - mv) ** 2).sum()
    if svv <= 1e-9 * sw:
        return None
    s = (w * (v - mv) * (b - mb)).sum() / svv
    return float(s), float(mb - s * mv)


def _strip_vertical(vd: np.ndarray, slope_b: float, bins_per_px: int = 1) -> np.ndarray:
    """``vd`` minus each cell's vertical run level: the minimum over the cell and the rows above.

    A fronto-parallel surface (wall, box face) keeps one disparity over many rows; the floor
    moves by a bin every ``1 / slope`` rows. Over a window of ``2.5 / slope`` rows the floor's
    minimum is ~0, a wall's is its own level, so the wall's cells next to where it meets the
    floor stop pulling the fit toward it.
    """
    import cv2

    win = int(min(max(math.ceil(2.5 / max(slope_b, 1e-3)), 8), vd.shape[0]))
    f = vd.astype(np.float32)
    kernel = np.ones((win, 1), np.uint8)
    # With sub-pixel bins the noise spreads a wall over neighbouring bins and its per-bin
    # counts flicker; the run level is taken on a one-pixel-wide average so it stays level.
    src = cv2.blur(f, (2 * (bins_per_px // 2) + 1, 1)) if bins_per_px > 1 else f
    low = cv2.erode(src, kernel, anchor=(0, win - 1), borderType=cv2.BORDER_REPLICATE)
    return np.maximum(f - low, 0.0)


def _refine(
    vd: np.ndarray, s: float, c: float, tol_b: float, rounds: int = 4, bins_per_px: int = 1
) -> tuple[float, float, np.ndarray] | None:
    """Weighted least squares on per-row band means; returns slope, intercept (bins), row mask.

    One point per row (the count-weighted mean bin of the row's cells inside the band,
    weighted by the square root of its count) so a vertical obstacle that crosses the band over
    a few rows cannot pull the line much; vertical runs are stripped first
    (:func:`_strip_vertical`), the band shrinks from 2x to 1x the tolerance, and the last rounds
    down-weight rows by their residual (Tukey biweight at the tolerance).
    """
    rows, nb = vd.shape
    vs = np.arange(rows, dtype=np.float64)
    ri = np.arange(rows)[:, None]
    vdf = _strip_vertical(vd, s, bins_per_px)
    # Only the cells near the line matter: gather a (rows, 2W+1) window around it.
    offsets = np.arange(-int(math.ceil(2 * tol_b)) - 1, int(math.ceil(2 * tol_b)) + 2)
    ok = np.zeros(rows, bool)
    for k in range(rounds):
        tol = tol_b * (2.0 if k == 0 else 1.0)
        centre = s * vs + c
        cols = np.rint(centre).astype(np.int64)[:, None] + offsets[None, :]
        inside = (cols >= 0) & (cols < nb)
        vals = vdf[ri, np.clip(cols, 0, nb - 1)]
        near = inside & (np.abs(cols - centre[:, None]) <= tol)
        cnt = np.where(near, vals, 0.0)
        n = cnt.sum(axis=1)
        ok = n > 0
        if ok.sum() < 3:
            return None
        mean_b = (cnt[ok] * cols[ok]).sum(axis=1) / n[ok]
        w = np.sqrt(n[ok])
        if k >= 2:
            r = (mean_b - centre[ok]) / tol
            w = w * np.clip(1 - r * r, 0, None) ** 2
        fit = _wls(vs[ok], mean_b, w)
        if fit is None:
            return None
        s, c = fit
    return s, c, ok


@functools.lru_cache(maxsize=32)
def _hough_grid(
    s_lo: float, s_hi: float, steps: int, nc: int, margin: int, v_bot: float, h_lo: float, h_hi: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slope samples, per-slope offsets into the flat accumulator, and the cells outside the
    horizon window (``v_h = v_bot - c_bot / s`` not in ``[h_lo, h_hi]``); cached per geometry."""
    # Geometric steps: the same relative precision for a steep near floor and a shallow one.
    slopes = np.geomspace(s_lo, s_hi, steps).astype(np.float32)
    row_base = (np.arange(steps, dtype=np.int32) * (nc + 1))[:, None]
    cvals = np.arange(nc, dtype=np.float32) - margin
    vh = v_bot - cvals[None, :] / slopes[:, None]
    outside = (vh < h_lo) | (vh > h_hi) | (cvals[None, :] < 0)
    for a in (slopes, row_base, outside):
        a.setflags(write=False)
    return slopes, row_base, outside


def _hough(
    vd: np.ndarray, params: GroundParams, s_lo: float, s_hi: float, h_lo: float, h_hi: float,
    n_peaks: int = 1, bins_per_px: int = 1,
) -> list[tuple[float, float, float]]:
    """Strongest lines ``(slope, intercept in bins/rows of vd, votes)`` in the allowed window.

    Slope-intercept accumulator with the intercept taken at the bottom row, so its range is
    the disparity range rather than an unbounded one; votes are the square roots of the cell
    counts; cells are grouped ``row_step`` rows at a time.
    """
    rows, nb = vd.shape
    rs = params.row_step
    nr = rows // rs
    if nr < 4:
        rs, nr = 1, rows
    coarse = vd[: nr * rs].reshape(nr, rs, nb).sum(axis=1)
    if params.noise_floor > 0:
        # Mismatches on weak texture scatter over many cells of a row at similar low counts;
        # subtracting the row's typical occupied-cell count leaves the structures that vote.
        occupied = np.count_nonzero(coarse, axis=1)
        level = coarse.sum(axis=1) / np.maximum(occupied, 1)
        coarse = np.maximum(coarse - (params.noise_floor * level)[:, None], 0)
    w = _row_weights(coarse, params.min_cell_count)
    # Only each row group's strongest cells vote: the floor is among them wherever it is
    # visible, and isolated mismatches (most of a noisy map's cells) cost nothing.
    k = min(params.votes_per_row, nb)
    if k < nb:
        top = np.argpartition(w, nb - k, axis=1)[:, nb - k:]
        vv = np.repeat(np.arange(nr), k)
        bb = top.ravel()
        ww = w[vv, bb]
        keep = ww > 0
        vv, bb, ww = vv[keep], bb[keep], ww[keep]
    else:
        vv, bb = np.nonzero(w)
        ww = w[vv, bb]
    if vv.size < 3:
        return []
    # Row of each coarse cell in full-resolution coordinates (centre of its group).
    vfull = vv.astype(np.float32) * rs + (rs - 1) / 2.0
    v_bot = float(rows - 1)
    margin = 2
    # A near floor can leave the disparity range before the bottom row: its line then reaches
    # the bottom row beyond the last bin, so the intercept axis extends to twice the range.
    nc = 2 * nb + 2 * margin
    slopes, row_base, outside = _hough_grid(s_lo, s_hi, params.slope_steps, nc, margin, v_bot, h_lo, h_hi)
    wflat = np.broadcast_to(ww.astype(np.float64), (slopes.size, ww.size)).ravel()
    # c_bot = b + s * (v_bot - v): the line's bin at the bottom row. Votes that fall off the
    # axis go to one spare column per slope (index nc), so no boolean indexing is needed.
    cb = bb.astype(np.float32)[None, :] + slopes[:, None] * (v_bot - vfull)[None, :]
    ci = np.rint(cb).astype(np.int32)
    ci += margin
    np.clip(ci, -1, nc, out=ci)
    ci[ci < 0] = nc
    ci += row_base
    raw = np.bincount(ci.ravel(), weights=wflat, minlength=slopes.size * (nc + 1))
    raw = raw.reshape(slopes.size, nc + 1)[:, :nc]
    # Smooth over neighbouring intercepts so a line between two bins is not split.
    acc = raw.copy()
    acc[:, 1:-1] += 0.5 * (raw[:, :-2] + raw[:, 2:])
    if params.below_penalty > 0:
        # Far-envelope term: a cell lies beyond (farther than) every line whose bottom-row bin
        # exceeds its own by more than the tolerance, so the weight a line sees "through" the
        # floor is a running sum of the same votes along the intercept axis, shifted by the
        # tolerance. Floors are the far envelope of what stands on them; a shallow line
        # threaded through walls and furniture has the real floor beyond it.
        shift = int(math.floor(params.inlier_tolerance_px * bins_per_px + 0.5)) + 1
        if shift < nc:
            beyond = np.cumsum(raw, axis=1)
            acc[:, shift:] -= params.below_penalty * 2.0 * beyond[:, : nc - shift]
    acc[outside] = 0
    cvals = np.arange(nc, dtype=np.float32) - margin
    # The strongest few peaks, each suppressing its neighbourhood: the largest one is not
    # always the floor (a wall seen by a pitched camera is a line too), the caller decides.
    peaks: list[tuple[float, float, float]] = []
    ds = max(1, slopes.size // 16)
    for _ in range(n_peaks):
        k, j = np.unravel_index(int(np.argmax(acc)), acc.shape)
        votes = float(acc[k, j])
        if votes <= 0 or (peaks and votes < 0.2 * peaks[0][2]):
            break
        s = float(slopes[k])
        peaks.append((s, float(cvals[j]) - s * v_bot, votes))
        acc[max(0, k - ds): k + ds + 1, max(0, j - 3): j + 4] = 0
    return peaks


def _vertical_share(vd: np.ndarray) -> tuple[float, int]:
    """Largest share of counts in any 3-bin-wide column, and that column's bin."""
    col = vd.sum(axis=0).astype(np.float64)
    tot = col.sum()
    if tot <= 0:
        return 0.0, 0
    win = np.convolve(col, np.ones(3), mode="same")
    j = int(np.argmax(win))
    return float(win[j] / tot), j


def _cumulative(vd: np.ndarray) -> np.ndarray:
    """(rows, bins + 1) running sums along the bins, with a leading zero column."""
    cum = np.zeros((vd.shape[0], vd.shape[1] + 1), np.int64)
    np.cumsum(vd, axis=1, out=cum[:, 1:])
    return cum


def _check_line(
    cum: np.ndarray, s: float, c: float, tol_b: float, params: GroundParams,
    bins_per_px: int, total: float, s_lo: float, s_hi: float, h_lo: float, h_hi: float,
) -> tuple[str, float, tuple[int, int], float]:
    """Reason the refined line is not ground ('' when it is), support, row span, below share.

    The below share is the fraction of the pixels lying farther than the band on rows where
    the line is below the horizon: seen "through" the floor. A real floor has little there
    (holes, mismatches); a wall's line taken for the floor has the actual floor beyond it.
    """
    rows, nb = cum.shape[0], cum.shape[1] - 1
    ri = np.arange(rows)
    centre = s * ri + c
    # cum[v, k] = counts of row v in bins < k: band and beyond sums are two lookups per row.
    lo = np.clip(np.ceil(centre - tol_b).astype(np.int64), 0, nb)
    hi = np.clip(np.floor(centre + tol_b).astype(np.int64) + 1, 0, nb)
    per_row = np.where(hi > lo, cum[ri, hi] - cum[ri, lo], 0)
    support = float(per_row.sum()) / total if total > 0 else 0.0
    below = float(cum[ri, lo].sum()) / total if total > 0 else 0.0
    # The ground's rows: those with in-band counts; span from the first to the last.
    on = np.flatnonzero(per_row >= params.min_cell_count)
    span = (int(on[0]), int(on[-1])) if on.size else (0, -1)
    n_rows = span[1] - span[0] + 1
    d_span = abs(s * (n_rows - 1)) / bins_per_px
    slope_px = s / bins_per_px
    vh = -c / s if s != 0 else math.inf
    if not (s_lo * 0.97 <= s <= s_hi * 1.03):
        return (f"refined slope {slope_px:.4f} px/row leaves the allowed range", support, span, below)
    if not (h_lo - 0.05 * rows <= vh <= h_hi + 0.05 * rows):
        return (f"refined horizon at row {vh:.0f} leaves the allowed range", support, span, below)
    if support < params.min_support:
        return (
            f"best ground line holds only {support:.1%} of the pixels "
            f"(< {params.min_support:.0%})", support, span, below,
        )
    if n_rows < params.min_rows_fraction * rows:
        return (f"best ground line spans only {n_rows} of {rows} rows", support, span, below)
    if d_span < params.min_disparity_span:
        return (f"best ground line spans only {d_span:.1f} px of disparity", support, span, below)
    return ("", support, span, below)


def _near_share(cum: np.ndarray, s: float, c: float, tol_b: float, span: tuple[int, int],
                fraction: float = 0.3) -> float:
    """Share of the counts on the bottom ``fraction`` of a line's rows that lie in its band:
    how well the line explains the ground nearest the camera."""
    r0, r1 = span
    if r1 < r0:
        return 0.0
    rows, nb = cum.shape[0], cum.shape[1] - 1
    lo_row = max(r0, int(round(r1 - fraction * (r1 - r0 + 1))))
    ri = np.arange(lo_row, min(r1, rows - 1) + 1)
    centre = s * ri + c
    lo = np.clip(np.ceil(centre - tol_b).astype(np.int64), 0, nb)
    hi = np.clip(np.floor(centre + tol_b).astype(np.int64) + 1, 0, nb)
    band = np.where(hi > lo, cum[ri, hi] - cum[ri, lo], 0).sum()
    allc = cum[ri, nb].sum()
    return float(band / allc) if allc > 0 else 0.0


def _near_ground(vd: np.ndarray, cum: np.ndarray, params: GroundParams, s_lo: float, s_hi: float,
                 h_lo: float, h_hi: float, tol_b: float, bpp: int, total: float,
                 far: GroundLine) -> tuple[float, float, float, tuple[int, int], float] | None:
    """The ground under the robot when the best whole-image line does not explain it.

    On a crest, at the foot of a slope or after the body pitched on a bump the image holds two
    planes; the far one can win the whole-image vote while the robot stands on the near one.
    Search again on the rows below the far line's nearest rows; accept a line that explains
    the near rows (``params.near_support``) with enough rows and disparity span of its own.
    """
    rows = vd.shape[0]
    start = int(max(0, min(far.rows[1] - 0.3 * (far.rows[1] - far.rows[0] + 1), rows * 0.5)))
    sub = vd[start:]
    if sub.shape[0] < 8:
        return None
    peaks = _hough(sub, params, s_lo, s_hi, h_lo - start, h_hi - start, n_peaks=params.candidates,
                   bins_per_px=bpp)
    best = None
    for s, c, _ in peaks:
        ref = _refine(sub, s, c, tol_b, bins_per_px=bpp)
        if ref is None:
            continue
        s1, c1 = ref[0], ref[1] - ref[0] * start  # back to full-image rows
        reason, support, span, _ = _check_line(
            cum, s1, c1, tol_b, replace(params, min_support=0.0,
                                         min_rows_fraction=params.min_rows_fraction / 2),
            bpp, total, s_lo, s_hi, h_lo, h_hi)
        if reason or span[1] < span[0]:
            continue
        share = _near_share(cum, s1, c1, tol_b, span)
        if share >= params.near_support and (best is None or share > best[4]):
            best = (s1, c1, support, span, share)
    return best


def fit_ground_line(
    vdisp: np.ndarray,
    params: GroundParams | None = None,
    prior: GroundLine | None = None,
    *,
    bins_per_px: int = 1,
    min_disparity: int = 0,
    image_width: int | None = None,
) -> GroundLine:
    """Fit the ground's line in a v-disparity image.

    A count-weighted Hough vote over the slopes and horizons that ``params`` allow finds the
    strongest (longest) line; weighted least squares on the rows' in-band means refines it.
    With a ``prior`` (the previous frame's line) the refinement starts from the prior and the
    Hough search is skipped when the result stays close to it.

    Parameters
    ----------
    vdisp : (rows, bins) integer array
        From :func:`vdisparity`.
    params : GroundParams, optional
        Search limits and acceptance thresholds (defaults: :class:`GroundParams`).
    prior : GroundLine, optional
        Tracking prior; ignored when falsy.
    bins_per_px, min_disparity : int
        The binning ``vdisp`` was built with (to return the line in pixels of disparity).
    image_width : int, optional
        Columns of the disparity map, for the "empty map" test (``params.min_valid_fraction``
        of the pixels); a 4:3 image is assumed when not given.

    Returns
    -------
    GroundLine
        Truthy with ``slope``/``intercept`` in pixels of disparity per image row; falsy with a
        ``reason`` for an empty map, a wall filling the view, a view without a floor (sky,
        ceiling), or a line too weak to trust. Never raises for such scenes.
    """
    params = params or GroundParams()
    vd = np.asarray(vdisp)
    if vd.ndim != 2 or vd.shape[0] < 2 or vd.shape[1] < 2:
        raise InputError(f"vdisp must be a 2-D (rows, bins) array, got shape {vd.shape}")
    if not np.issubdtype(vd.dtype, np.integer):
        raise InputError(f"vdisp must hold integer counts, got {vd.dtype}")
    if bins_per_px not in _ALLOWED_BINS_PER_PX:
        raise InputError(f"bins_per_px must be one of {_ALLOWED_BINS_PER_PX}, got {bins_per_px!r}")
    rows, nb = vd.shape
    first = int(math.ceil((params.min_ground_disparity_px - min_disparity) * bins_per_px - 0.5))
    if first > 0:
        vd = vd.copy()
        vd[:, : min(first, nb)] = 0
    total = float(vd.sum())
    cols = image_width if image_width is not None else (4 * rows) // 3
    need = max(params.min_valid_fraction * rows * cols, 3.0 * params.min_cell_count)
    if total < need:
        return GroundLine.none(
            f"empty v-disparity: only {int(total)} pixels carry a disparity in range (< {int(need)}:"
            " untextured view, sky, covered lens or everything out of the disparity range)"
        )
    bpp = bins_per_px

    def to_px(s: float, c: float) -> tuple[float, float]:
        return s / bpp, c / bpp + min_disparity

    def to_bins(s: float, c: float) -> tuple[float, float]:
        return s * bpp, (c - min_disparity) * bpp

    s_lo, s_hi = params.slope_range[0] * bpp, params.slope_range[1] * bpp
    h_lo, h_hi = params.horizon_range[0] * (rows - 1), params.horizon_range[1] * (rows - 1)
    tol_b = params.inlier_tolerance_px * bpp

    cum = _cumulative(vd)

    def evaluate(s: float, c: float, source: str) -> tuple[GroundLine, float]:
        reason, support, span, below = _check_line(
            cum, s, c, tol_b, params, bpp, total, s_lo, s_hi, h_lo, h_hi
        )
        if reason:
            return GroundLine(found=False, reason=reason, source=source), -math.inf
        sp, cp = to_px(s, c)
        return GroundLine(True, sp, cp, "", support, span, source), support - params.below_penalty * below

    if prior is not None and prior.found:
        s0, c0 = to_bins(prior.slope, prior.intercept)
        ref = _refine(vd, s0, c0, tol_b, bins_per_px=bpp)
        if ref is not None:
            s1, c1, _ = ref
            r0, r1 = prior.rows if prior.rows[1] >= prior.rows[0] else (0, rows - 1)
            shift = max(abs((s1 - s0) * v + (c1 - c0)) for v in (r0, r1)) / bpp
            if abs(s1 - s0) <= params.track_slope_tolerance * abs(s0) and shift <= params.track_shift_px:
                line, _ = evaluate(s1, c1, "tracked")
                # The prior must still describe the ground nearest the robot: after a pitch
                # or roll change (a bump, the foot of a slope) the refit can stay close to the
                # old line on the far ground while the near ground has moved off it. Then a
                # search of the near rows that explains them clearly better takes over.
                share = _near_share(cum, s1, c1, tol_b, line.rows) if line else 0.0
                if line and share >= params.near_support:
                    if share < 0.8 and params.near_support > 0:
                        near = _near_ground(vd, cum, params, s_lo, s_hi, h_lo, h_hi, tol_b, bpp,
                                            total, line)
                        if near is not None and near[4] >= share + 0.15:
                            sp, cp = to_px(near[0], near[1])
                            return GroundLine(True, sp, cp, "", near[2], near[3], "near")
                    return line

    peaks = _hough(vd, params, s_lo, s_hi, h_lo, h_hi, n_peaks=params.candidates, bins_per_px=bpp)
    why = ""
    for s, c, _ in peaks:
        ref = _refine(vd, s, c, tol_b, bins_per_px=bpp)
        if ref is None:
            why = why or "no ground line: the best Hough candidate has too few in-band rows to refine"
            continue
        # Peaks come strongest first on the far-envelope score; the first that survives
        # refinement and the checks is the ground.
        line, _ = evaluate(ref[0], ref[1], "hough")
        if line:
            if params.near_support > 0 and _near_share(cum, ref[0], ref[1], tol_b, line.rows) < params.near_support:
                near = _near_ground(vd, cum, params, s_lo, s_hi, h_lo, h_hi, tol_b, bpp, total, line)
                if near is not None and near[4] > _near_share(cum, ref[0], ref[1], tol_b, line.rows):
                    sp, cp = to_px(near[0], near[1])
                    return GroundLine(True, sp, cp, "", near[2], near[3], "near")
            return line
        why = why or line.reason
    if not peaks:
        why = "no v-disparity cells vote for a line in the allowed slope/horizon range"
    share, col = _vertical_share(vd)
    if share >= 0.3:
        return GroundLine.none(
            f"no ground: a vertical structure at {col / bpp + min_disparity:.1f} px of disparity "
            f"holds {share:.0%} of the pixels (a wall or obstacle fills the view); {why}"
        )
    # A line of the opposite sign (disparity shrinking toward the image bottom) is a ceiling
    # or an upside-down camera.
    neg = _hough(vd[::-1], replace(params, below_penalty=0.0), s_lo, s_hi, h_lo, h_hi, bins_per_px=bpp)
    if neg:
        ref = _refine(vd[::-1], neg[0][0], neg[0][1], tol_b, bins_per_px=bpp)
        if ref is not None:
            reason, support, _, _ = _check_line(
                _cumulative(vd[::-1]), ref[0], ref[1], tol_b, params, bpp, total,
                s_lo, s_hi, h_lo, h_hi,
            )
            # Only a strong, clean reversed plane earns that diagnosis.
            if not reason and support >= max(0.25, 2 * params.min_support):
                return GroundLine.none(
                    f"no ground: the strongest plane slopes the wrong way ({support:.0%} of the "
                    "pixels; a ceiling, or the camera is upside down or pointing up); " + why
                )
    return GroundLine.none(why)


# ---------------------------------------------------------------------------------------------
# Band and obstacle image
# ---------------------------------------------------------------------------------------------


def ground_band(
    ground: GroundLine,
    rows: int,
    tolerance_px: float,
    *,
    roughness_m: float | tuple[float, float] | None = None,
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


def label_pixels(
    disp_int16: np.ndarray,
    ground: GroundLine,
    tolerance_px: float,
    *,
    roughness_m: float | tuple[float, float] | None = None,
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
    disp = _check_disparity(disp_int16, "disp_int16")
    rows = disp.shape[0]
    lo, hi = ground_band(ground, rows, tolerance_px, roughness_m=roughness_m, calibration=calibration)
    valid = disp != fmt.INVALID
    out = np.zeros(disp.shape, np.uint8)
    if not ground:
        out[valid] = LABEL_OBSTACLE
        return out
    lo_fp, hi_fp = _band_fixed_point(lo, hi)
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
    roughness_m: float | tuple[float, float] | None = None,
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
    disp = _check_disparity(disp_int16, "disp_int16")
    rows = disp.shape[0]
    if not ground:
        if not (tolerance_px >= 0 and math.isfinite(tolerance_px)):
            raise InputError(f"tolerance_px must be finite and >= 0, got {tolerance_px!r}")
        return disp != fmt.INVALID
    lo, hi = ground_band(ground, rows, tolerance_px, roughness_m=roughness_m, calibration=calibration)
    lo_fp, hi_fp = _band_fixed_point(lo, hi)
    # INVALID (-32768) is below every lo_fp, so mask it out once.
    return ((disp > hi_fp) | (disp < lo_fp)) & (disp != fmt.INVALID)


# ---------------------------------------------------------------------------------------------
# Features
# ---------------------------------------------------------------------------------------------

_FORMS = ("rows", "binned", "ground")
_TUPLE_FIELDS = ("distance_edges_m", "height_m")
#: Fields added after models were shipped: left out of the digest at their defaults.
_LATER_FIELDS: dict[str, Any] = {"distance_edges_m": [], "height_m": [0.04, 0.45],
                                 "floor_tolerance": 0.15, "blind_strips": 0}
_NORMALISE = ("none", "width", "area")


@dataclass(frozen=True)
class FeatureSpec:
    """What a traversability feature vector is: stored with a model and checked on load.

    Attributes
    ----------
    form : str
        ``"rows"``: the paper's ``x = [x1 .. xM]``, one value per image row (``M`` = ``bins``
        must equal the map's rows). ``"binned"``: ``bins`` horizontal strips of equal height,
        independent of the resolution.
    bins : int
        Number of features per disparity band (rows for ``"rows"``, strips for ``"binned"``).
    tolerance_px : float
        Half-width of the ground band, pixels of disparity.
    disparity_range, min_disparity : int
        The v-disparity the features are computed on (whole pixels).
    normalise : str
        ``"none"`` raw counts (the paper), ``"width"`` counts divided by the image width,
        ``"area"`` counts divided by the pixels of the strip (width x its rows): the fraction of
        the strip off the ground. ``"binned"`` needs ``"area"`` or ``"width"``.
    bins_per_px : int
        Sub-pixel binning of the v-disparity.
    disparity_bins : int
        Split the off-band counts of each strip into this many equal disparity ranges (near vs
        far obstacles); 1 = the paper's per-row sums. Features are strip-major.
    roughness_m : float or None
        Metric band (see :func:`ground_band`); needs a calibration at run time.
    distance_edges_m : tuple of float
        ``"ground"`` form: edges of the forward-distance bins (metres along the ground from
        below the camera, see :mod:`perception.ground_frame`), dense around the label's 0.5 m.
    height_m : (float, float)
        ``"ground"`` form: points between these heights above the fitted floor are obstacles.
    floor_tolerance : float
        ``"ground"`` form: a pixel seen this much (relative disparity) farther than the floor is
        missing ground; within it on either side, floor.
    blind_strips : int
        ``"ground"`` form: horizontal strips of the image's central half whose share of pixels
        without a disparity is reported (a surface nearer than the search range is blind).
    corridor_m : float or None
        Count only pixels inside a driving corridor of this half-width (metres) around the
        optical axis: a pixel at column ``u`` with disparity ``d`` is ``|u - cx| * B / d``
        metres to the side. Whole-image sums cannot tell an obstacle beside the robot's path
        from one on it; the paper's label is about the path. Needs a calibration at run time.
    """

    form: str = "binned"
    bins: int = 32
    tolerance_px: float = 2.0
    disparity_range: int = 64
    min_disparity: int = 0
    normalise: str = "area"
    bins_per_px: int = 1
    disparity_bins: int = 1
    roughness_m: float | None = None
    corridor_m: float | None = None
    distance_edges_m: tuple[float, ...] = ()
    height_m: tuple[float, float] = (0.04, 0.45)
    floor_tolerance: float = 0.15
    blind_strips: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "distance_edges_m", tuple(float(e) for e in self.distance_edges_m))
        object.__setattr__(self, "height_m", tuple(float(e) for e in self.height_m))
        if self.form == "ground":
            e = self.distance_edges_m
            if len(e) < 1 or any(b <= a for a, b in zip(e, e[1:])) or e[0] <= 0:
                raise InputError(f"FeatureSpec.distance_edges_m must increase from > 0, got {e!r}")
            if self.corridor_m is None:
                raise InputError("FeatureSpec: the ground form needs corridor_m")
            if len(self.height_m) != 2 or not 0 <= self.height_m[0] < self.height_m[1]:
                raise InputError(f"FeatureSpec.height_m must be (lo, hi), 0 <= lo < hi, got {self.height_m!r}")
            if not 0 < self.floor_tolerance < 1:
                raise InputError(f"FeatureSpec.floor_tolerance must be in (0, 1), got {self.floor_tolerance!r}")
        if int(self.blind_strips) != self.blind_strips or self.blind_strips < 0:
            raise InputError(f"FeatureSpec.blind_strips must be an integer >= 0, got {self.blind_strips!r}")
        if self.form not in _FORMS:
            raise InputError(f"FeatureSpec.form must be one of {_FORMS}, got {self.form!r}")
        if self.normalise not in _NORMALISE:
            raise InputError(f"FeatureSpec.normalise must be one of {_NORMALISE}, got {self.normalise!r}")
        if int(self.bins) != self.bins or self.bins < 1:
            raise InputError(f"FeatureSpec.bins must be a positive integer, got {self.bins!r}")
        if not (self.tolerance_px >= 0 and math.isfinite(self.tolerance_px)):
            raise InputError(f"FeatureSpec.tolerance_px must be >= 0, got {self.tolerance_px!r}")
        if int(self.disparity_bins) != self.disparity_bins or not 1 <= self.disparity_bins <= self.disparity_range:
            raise InputError(f"FeatureSpec.disparity_bins must be in 1..disparity_range, got {self.disparity_bins!r}")
        if self.roughness_m is not None and not self.roughness_m >= 0:
            raise InputError(f"FeatureSpec.roughness_m must be >= 0 or None, got {self.roughness_m!r}")
        if self.corridor_m is not None and not (self.corridor_m > 0 and math.isfinite(self.corridor_m)):
            raise InputError(f"FeatureSpec.corridor_m must be > 0 or None, got {self.corridor_m!r}")
        if self.form == "binned" and self.normalise == "none":
            raise InputError("FeatureSpec: the binned form must be normalised ('area' or 'width')")
        _check_binning(self.disparity_range, self.min_disparity, self.bins_per_px)

    @property
    def n_features(self) -> int:
        """Length of the feature vector."""
        if self.form == "ground":
            return 3 * (len(self.distance_edges_m) + 1) + 3 + int(self.blind_strips)
        return int(self.bins) * int(self.disparity_bins) + int(self.blind_strips)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k in _TUPLE_FIELDS:
            d[k] = list(d[k])
        return {"version": 1, **d}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FeatureSpec:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`InputError` naming them."""
        if not isinstance(data, dict):
            raise InputError(f"FeatureSpec.from_dict needs a mapping, got {type(data).__name__}")
        d = dict(data)
        version = d.pop("version", 1)
        if version != 1:
            raise InputError(f"FeatureSpec version {version!r} is not supported (expected 1)")
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InputError(f"FeatureSpec.from_dict: unknown keys {unknown}")
        return cls(**d)

    def digest(self) -> str:
        """Short stable hash of the spec (12 hex digits), equal for equal specs."""
        canon = self.to_dict()
        canon["tolerance_px"] = float(canon["tolerance_px"])
        for key in ("roughness_m", "corridor_m"):
            if canon[key] is not None:
                canon[key] = float(canon[key])
        if canon["corridor_m"] is None:
            del canon["corridor_m"]  # specs from before the option keep their digest
        for key, default in _LATER_FIELDS.items():
            if canon.get(key) == default:
                del canon[key]
        blob = json.dumps(canon, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:12]

    def describe(self) -> str:
        """One line for logs and error messages."""
        band = f"+-{self.tolerance_px:g} px" + (
            f" (or {self.roughness_m:g} m)" if self.roughness_m is not None else ""
        )
        if self.form == "ground":
            return (
                f"ground features: obstacle / floor / missing-floor shares in "
                f"{len(self.distance_edges_m) + 1} forward-distance bins (edges "
                f"{', '.join(f'{e:g}' for e in self.distance_edges_m)} m), heights "
                f"{self.height_m[0]:g}-{self.height_m[1]:g} m, corridor +-{self.corridor_m:g} m, floor "
                f"+-{self.floor_tolerance:.0%}, {self.blind_strips} blind strips, disparities "
                f"{self.min_disparity}..{self.min_disparity + self.disparity_range} [{self.digest()}]"
            )
        split = f" x {self.disparity_bins} disparity bins" if self.disparity_bins > 1 else ""
        if self.corridor_m is not None:
            split += f", corridor +-{self.corridor_m:g} m"
        return (
            f"{self.form} features: {self.bins} {'rows' if self.form == 'rows' else 'row strips'}"
            f"{split}, band {band}, disparities {self.min_disparity}..{self.min_disparity + self.disparity_range}"
            f" ({self.bins_per_px}/px), normalise={self.normalise} [{self.digest()}]"
        )


#: The first shipped model's spec (kept by name): 8 row strips x 3 disparity ranges (0-31, 32-63,
#: 64-95 px), area-normalised, +-2 px band, 96 disparities, counted inside a +-0.25 m driving
#: corridor. 96, not 64: on an OAK-D-like rig at 640x400 (f ~ 441 px, B = 75 mm) the paper's
#: 0.5 m threshold is a disparity of 66 px, and an obstacle nearer than 0.52 m would fall outside
#: a 64-disparity search and vanish from the v-disparity instead of standing out in it.
CORRIDOR_SPEC = FeatureSpec(disparity_range=96, bins=8, disparity_bins=3, corridor_m=0.25)


def paper_spec(rows: int = 400, disparity_range: int = 96) -> FeatureSpec:
    """Kostavelis et al.'s own features: per image row, the raw count of v-disparity pixels
    outside the +-2 px band, ``rows`` values (one per row of the map: resolution-bound)."""
    return FeatureSpec(form="rows", bins=int(rows), tolerance_px=2.0,
                       disparity_range=disparity_range, normalise="none")


#: The paper's per-row form at the robot's 640x400 and 96 disparities (Table 1 reproduction).
PAPER_SPEC = paper_spec(400, 96)

#: Features in the label's geometry (:func:`ground_features`): obstacle / floor / missing-floor
#: shares of the +-0.25 m corridor in 11 forward-distance bins, dense around 0.5 m, the fitted
#: floor's pose and support, and the blind share of 4 image strips: 40 values.
GROUND_SPEC = FeatureSpec(form="ground", bins=1, disparity_range=96, corridor_m=0.25,
                          distance_edges_m=(0.3, 0.4, 0.45, 0.5, 0.55, 0.6, 0.7, 0.85, 1.0, 1.5),
                          blind_strips=4)

#: The spec the shipped model uses: GROUND_SPEC, chosen by 10-fold validation on the training
#: sets (models/MODEL_CARD.md: 94.0 % vs the corridor form's and the paper's per-row form's).
DEFAULT_SPEC = GROUND_SPEC


def offline_mask(
    vdisp_shape: tuple[int, int],
    ground: GroundLine,
    spec: FeatureSpec,
    calibration: StereoCalibration | None = None,
) -> np.ndarray:
    """(rows, bins) bool: v-disparity cells outside the ground band (all cells if no ground)."""
    rows, nb = vdisp_shape
    lo, hi = ground_band(
        ground, rows, spec.tolerance_px, roughness_m=spec.roughness_m, calibration=calibration
    )
    centres = spec.min_disparity + np.arange(nb, dtype=np.float64) / spec.bins_per_px
    return (centres[None, :] < lo[:, None]) | (centres[None, :] > hi[:, None])


def corridor_disparity(disp: np.ndarray, half_width_m: float,
                       calibration: StereoCalibration) -> np.ndarray:
    """``disp`` with every pixel outside the driving corridor set to INVALID.

    A pixel at column ``u`` with disparity ``d`` lies ``|u - cx| * B / (d + doffs)`` metres to the
    side of the optical axis; it is kept when that is at most ``half_width_m``.
    """
    disp = _check_disparity(disp, "disp")
    rows, cols = disp.shape
    calib = calibration if calibration.size == (cols, rows) else calibration.scaled(cols, rows)
    # |u - cx| * B * DPP <= half_width * (d16 + doffs * DPP), per column in fixed-point units
    need = (np.abs(np.arange(cols, dtype=np.float32) - np.float32(calib.cx))
            * np.float32(calib.baseline * fmt.DPP / half_width_m)
            - np.float32(calib.doffs * fmt.DPP))
    keep = (disp.astype(np.float32) >= need[None, :]) & (disp != fmt.INVALID)
    return np.where(keep, disp, np.int16(fmt.INVALID)).astype(fmt.DTYPE)


def compute_features(
    vdisp: np.ndarray,
    ground: GroundLine,
    spec: FeatureSpec,
    image_width: int,
    *,
    calibration: StereoCalibration | None = None,
) -> np.ndarray:
    """Traversability features: per row (or strip) the v-disparity counts outside the band.

    Parameters
    ----------
    vdisp : (rows, bins) integer
        Built with the spec's ``disparity_range``, ``min_disparity`` and ``bins_per_px``.
    ground : GroundLine
        When falsy the band is empty, so every counted pixel is off the ground: the features
        are then the rows' total counts (the scene looks maximally obstructed, which is the
        fail-safe reading of "no floor visible"). An empty map has zero features, which a
        classifier may read as free space: callers must also require ``bool(ground)`` before
        driving (the robot loop does).
    spec : FeatureSpec
    image_width : int
        Columns of the disparity map (normalisation).
    calibration : StereoCalibration, optional
        Needed when ``spec.roughness_m`` is set.

    Returns
    -------
    (spec.n_features,) float32
        Strip-major (then disparity bin) values; see :class:`FeatureSpec` for the scaling.
    """
    if spec.form == "ground":
        raise InputError("the 'ground' feature form needs the disparity map: use "
                         "TerrainAnalyzer.analyze or ground_features")
    vd = np.asarray(vdisp)
    if vd.ndim != 2:
        raise InputError(f"vdisp must be 2-D (rows, bins), got shape {vd.shape}")
    rows, nb = vd.shape
    if nb != spec.disparity_range * spec.bins_per_px:
        raise InputError(
            f"vdisp has {nb} bins but the spec wants {spec.disparity_range} x {spec.bins_per_px}"
        )
    if int(image_width) != image_width or image_width < 1:
        raise InputError(f"image_width must be a positive integer, got {image_width!r}")
    if spec.form == "rows" and rows != spec.bins:
        raise InputError(
            f"the 'rows' feature form was specified for {spec.bins} rows, the map has {rows} "
            "(use the 'binned' form to mix resolutions)"
        )
    if spec.form == "binned" and rows < spec.bins:
        raise InputError(f"cannot make {spec.bins} strips from {rows} rows")
    off = offline_mask(vd.shape, ground, spec, calibration)
    counts = np.where(off, vd, 0).astype(np.float64)
    # Disparity split: sum the bins of each of the spec's disparity ranges.
    if spec.disparity_bins > 1:
        edges = (np.arange(spec.disparity_bins + 1) * nb) // spec.disparity_bins
        per = np.add.reduceat(counts, edges[:-1], axis=1)
    else:
        per = counts.sum(axis=1, keepdims=True)
    if spec.form == "rows":
        strips, strip_rows = per, np.ones(rows)
    else:
        # Row r goes to strip floor(r * bins / rows): equal strips whatever the resolution.
        edges = (np.arange(spec.bins + 1) * rows) // spec.bins
        strips = np.add.reduceat(per, edges[:-1], axis=0)
        strip_rows = np.diff(edges).astype(np.float64)
    if spec.normalise == "width":
        strips = strips / float(image_width)
    elif spec.normalise == "area":
        strips = strips / (float(image_width) * strip_rows[:, None])
    return strips.ravel().astype(np.float32)


def blind_features(disp: np.ndarray, strips: int) -> np.ndarray:
    """Share of pixels without a disparity in ``strips`` horizontal strips (top first) of the
    image's central half of columns: what a surface nearer than the search range, a covered
    lens or a textureless view looks like -- "nothing seen", never "free space"."""
    rows, cols = disp.shape
    c0, c1 = cols // 4, cols - cols // 4
    invalid = (disp[:, c0:c1] == fmt.INVALID).sum(axis=1).astype(np.float64)
    edges = (np.arange(strips + 1) * rows) // strips
    per = np.add.reduceat(invalid, edges[:-1])
    return (per / (np.diff(edges) * float(c1 - c0))).astype(np.float32)


def ground_features(disp: np.ndarray, ground: GroundLine, spec: FeatureSpec,
                    calibration: StereoCalibration) -> np.ndarray:
    """The ``"ground"`` feature form: what the label asks, in the label's geometry.

    The label is "an obstacle standing in the robot's corridor, or missing ground there,
    nearer than 0.5 m along the ground". With the camera pose from the ground line, every
    pixel with a disparity inside the corridor (``spec.corridor_m``) is placed on the ground
    (:mod:`perception.ground_frame`) and counted, per forward-distance bin, as

    * obstacle: its 3-D point is ``spec.height_m`` above the floor (binned by its forward
      distance);
    * floor: within ``spec.floor_tolerance`` of the floor's disparity;
    * missing floor: farther than that (a hole, drop or stairs down), binned where its ray
      meets the floor -- where the floor should have been.

    Each count is a share of the image's pixels, square-rooted (a few pixels of a near object
    count, a wall does not drown everything). Three more values describe the fitted floor:
    the camera height (m) and pitch (rad) it implies and its support -- in front of a drop the
    line fits the lower floor, which reads as a camera mounted too high. Without a ground
    line the obstacle bins are 1 (the fail-safe reading: nothing is known to be floor) and the
    others 0.
    """
    from .ground_frame import ground_frame

    nb = len(spec.distance_edges_m) + 1
    out = np.zeros((3, nb), np.float64)
    frame = ground_frame(ground, calibration, disp.shape)
    if frame is None:
        out[0] = 1.0
        return np.concatenate([out.ravel(), [0.0, 0.0, 0.0]]).astype(np.float32)
    area = float(disp.size)
    edges = np.asarray(spec.distance_edges_m, np.float32)
    far = np.float32(max(3.0, 2 * float(edges[-1])))
    hw = np.float32(spec.corridor_m)
    # Only pixels that can fall in the corridor: their 3-D point (obstacles, floor) or the
    # point where their ray meets the floor (missing floor) within the half-width. Both tests
    # are per column / per row bounds, so the rest of the map is never converted.
    c = frame.calibration
    rows_n, cols_n = disp.shape
    du = np.abs(np.arange(cols_n, dtype=np.float32) - np.float32(c.cx))
    need = du * np.float32(c.baseline * fmt.DPP / float(hw)) - np.float32(c.doffs * fmt.DPP)
    cp, sp = math.cos(frame.pitch_rad), math.sin(frame.pitch_rad)
    down = sp + (np.arange(rows_n, dtype=np.float64) - c.cy) / c.f * cp
    half = np.where(down > 1e-6, float(hw) * c.f * down / frame.height_m, 0.0).astype(np.float32)
    sel = (disp > 0) & ((disp.astype(np.float32) >= need[None, :]) | (du[None, :] <= half[:, None]))
    rows, cols = np.nonzero(sel)
    d = disp[rows, cols].astype(np.float32) / np.float32(fmt.DPP)
    fwd, lat, hgt = frame.points(rows, cols, d)
    lo, hi = spec.height_m
    obst = (np.abs(lat) <= hw) & (hgt >= lo) & (hgt <= hi) & (fwd > 0) & (fwd < far)
    out[0] = np.bincount(np.searchsorted(edges, fwd[obst]), minlength=nb)[:nb]
    # Floor / missing floor against the plane's disparity on each pixel's row.
    p = frame.pitch_rad
    g = (c.baseline / frame.height_m * ((rows - c.cy) * math.cos(p) + c.f * math.sin(p))
         - c.doffs).astype(np.float32)
    ok = g > 0
    pf, pl = frame.plane_points(rows, cols)
    in_corr = ok & (np.abs(pl) <= hw) & (pf < far)
    tol = np.float32(spec.floor_tolerance)
    floor = in_corr & (np.abs(d - g) <= tol * g)
    missing = in_corr & (d < (1 - tol) * g)
    out[1] = np.bincount(np.searchsorted(edges, pf[floor]), minlength=nb)[:nb]
    out[2] = np.bincount(np.searchsorted(edges, pf[missing]), minlength=nb)[:nb]
    pose = [min(frame.height_m, 5.0), frame.pitch_rad, float(ground.score)]
    return np.concatenate([np.sqrt(out / area).ravel(), pose]).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Analyzer
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TerrainResult:
    """Everything :meth:`TerrainAnalyzer.analyze` computed for one disparity map."""

    vdisp: np.ndarray
    ground: GroundLine
    obstacle: np.ndarray
    features: np.ndarray
    timings_ms: dict[str, float]
    spec: FeatureSpec
    valid_fraction: float
    band: tuple[np.ndarray, np.ndarray] = field(repr=False, default=(np.empty(0), np.empty(0)))
    #: Ground disparity change per image column (pixels of disparity per pixel) that the
    #: analysis took out before the v-disparity: the camera's roll over the ground. The ground
    #: at pixel ``(u, v)`` is ``ground.disparity_at(v) + lateral_slope * (u - u0)``, ``u0`` the
    #: image centre column; ``remove_lateral_slope(disp, lateral_slope)`` is the map the line
    #: and the obstacle image were computed on (what ground-geometry checks should compare).
    lateral_slope: float = 0.0

    @property
    def obstacle_fraction(self) -> float:
        """Share of the pixels with a disparity that are obstacles (1.0 without ground)."""
        valid = self.valid_fraction * self.obstacle.size
        return float(self.obstacle.sum() / valid) if valid > 0 else 1.0


#: Lateral slopes below this (pixels of disparity per column) are left alone.
_MIN_LATERAL = 1e-4


def remove_lateral_slope(disp: np.ndarray, g_u: float) -> np.ndarray:
    """``disp`` with ``g_u * (u - centre)`` pixels of disparity taken off each column (fixed
    point, rounded; invalid pixels stay invalid, results at or below 0 become invalid)."""
    if abs(g_u) < _MIN_LATERAL:
        return disp
    cols = disp.shape[1]
    off = np.rint(g_u * fmt.DPP * (np.arange(cols) - (cols - 1) / 2.0)).astype(np.int32)
    out = disp.astype(np.int32) - off[None, :]
    bad = (disp == fmt.INVALID) | (out <= 0)
    out = np.clip(out, 0, np.iinfo(np.int16).max).astype(np.int16)
    out[bad] = fmt.INVALID
    return out


def _lateral_slope(disp: np.ndarray, ground: GroundLine, window_px: float, step: int = 4) -> float:
    """Least-squares slope (pixels of disparity per column) of the ground pixels' residual
    from the line across the image, on every ``step``-th row and column of the line's rows."""
    r0, r1 = ground.rows
    if r1 - r0 < 4:
        return 0.0
    sub = disp[r0: r1 + 1: step, ::step]
    vv = np.arange(r0, r1 + 1, step, dtype=np.float64)[:, None]
    uu = np.arange(0, disp.shape[1], step, dtype=np.float64)[None, :] - (disp.shape[1] - 1) / 2.0
    ok = sub != fmt.INVALID
    res = np.where(ok, sub / fmt.DPP, np.nan) - (ground.slope * vv + ground.intercept)
    sel = ok & (np.abs(res) <= window_px)
    if np.count_nonzero(sel) < 50:
        return 0.0
    u = np.broadcast_to(uu, sel.shape)[sel]
    r = res[sel]
    # Each row's own offset is the line's business: regress within rows (demeaned per row).
    rowid = np.broadcast_to(np.arange(sel.shape[0])[:, None], sel.shape)[sel]
    cnt = np.bincount(rowid, minlength=sel.shape[0]).astype(np.float64)
    mu_u = np.bincount(rowid, u, sel.shape[0]) / np.maximum(cnt, 1)
    mu_r = np.bincount(rowid, r, sel.shape[0]) / np.maximum(cnt, 1)
    du, dr = u - mu_u[rowid], r - mu_r[rowid]
    den = float(np.sum(du * du))
    return float(np.sum(du * dr) / den) if den > 0 else 0.0


class TerrainAnalyzer:
    """V-disparity, ground line, obstacle image and features for a stream of disparity maps.

    Parameters
    ----------
    spec : FeatureSpec
        The features to produce (also fixes the disparity range and band).
    calibration : StereoCalibration, optional
        When given, the ground search is limited to the slopes/horizons of a camera between
        ``height_m`` and pitched within ``pitch_deg`` (see :meth:`GroundParams.from_camera`),
        and ``spec.roughness_m`` can be used. Scaled to the map's size when that differs by a
        pure scale.
    ground_params : GroundParams, optional
        Overrides the search entirely.
    track : bool
        Use the previous frame's ground line as a prior (reset with :meth:`reset`).
    roll : bool
        Estimate and take out the ground's lateral slope (camera roll) before the fit (see
        :meth:`analyze`). Off by default: on the real OAK-D ``living_room`` pair the estimate is
        pulled by furniture near the floor and the refit labels a hand-marked obstacle 47 %
        obstacle instead of 82 %; the analytic roll sequences need it on.
    """

    def __init__(
        self,
        spec: FeatureSpec = DEFAULT_SPEC,
        calibration: StereoCalibration | None = None,
        ground_params: GroundParams | None = None,
        *,
        track: bool = True,
        roll: bool = False,
        height_m: tuple[float, float] = (0.05, 2.0),
        pitch_deg: tuple[float, float] = (-15.0, 40.0),
    ) -> None:
        self.spec = spec
        self.calibration = calibration
        self._explicit_params = ground_params
        self._height_m, self._pitch_deg = height_m, pitch_deg
        self.track = track
        self.roll = roll
        self._prior: GroundLine | None = None
        self._lateral = 0.0
        self._calib_for: tuple[tuple[int, int], StereoCalibration | None, GroundParams] | None = None

    def reset(self) -> None:
        """Forget the tracking prior (ground line and lateral slope)."""
        self._prior = None
        self._lateral = 0.0

    def _setup(self, shape: tuple[int, int]) -> tuple[StereoCalibration | None, GroundParams]:
        if self._calib_for is not None and self._calib_for[0] == shape:
            return self._calib_for[1], self._calib_for[2]
        rows, cols = shape
        calib = self.calibration
        if calib is not None and calib.size != (cols, rows):
            try:
                calib = calib.scaled(cols, rows)
            except CalibrationError as exc:
                raise CalibrationError(f"disparity map {cols}x{rows} does not fit: {exc}") from None
        if self._explicit_params is not None:
            params = self._explicit_params
        elif calib is not None:
            params = GroundParams.from_camera(calib, self._height_m, self._pitch_deg)
        else:
            params = GroundParams()
        self._calib_for = (shape, calib, params)
        return calib, params

    def analyze(self, disp_int16: np.ndarray) -> TerrainResult:
        """Run every stage on one fixed-point map ``(rows, cols)`` int16.

        When the camera rolls over the ground (a wheel on a bump, a side slope) the ground's
        disparity changes along each row and a v-disparity line cannot hold it. The analyzer
        keeps an estimate of that lateral slope (from the previous frame when tracking, else 0),
        takes it out of the map before the v-disparity (integer column offsets), re-estimates
        it from the ground pixels and, when it changed by more than half a pixel of disparity at
        the image edge, runs the fit once more: the estimate follows a real roll change within
        the frame instead of holding on to the old one.
        """
        disp = _check_disparity(disp_int16, "disp_int16")
        spec = self.spec
        calib, params = self._setup(disp.shape)
        t = {}
        t0 = time.perf_counter()
        g_u = self._lateral if (self.track and self.roll) else 0.0
        half = disp.shape[1] / 2.0
        found = None  # the last (ground, work, vd, g_u) whose fit found ground
        for attempt in range(3 if self.roll else 1):
            work = remove_lateral_slope(disp, g_u)
            vd = vdisparity(work, spec.disparity_range, spec.min_disparity, spec.bins_per_px)
            t1 = time.perf_counter()
            ground = fit_ground_line(
                vd, params, self._prior if self.track else None,
                bins_per_px=spec.bins_per_px, min_disparity=spec.min_disparity,
                image_width=disp.shape[1],
            )
            t2 = time.perf_counter()
            # A refit on the de-rolled map that loses the ground keeps the fit that had it.
            if found is not None and not ground:
                ground, work, vd, g_u = found
                break
            if not ground:
                break
            found = (ground, work, vd, g_u)
            if attempt == 2 or not self.roll:
                break
            dg = _lateral_slope(work, ground, 2.0 * max(spec.tolerance_px, params.inlier_tolerance_px))
            if abs(dg) * half < 0.5:
                break
            g_u += dg
        if not ground:
            g_u = 0.0
        disp = work
        rows = disp.shape[0]
        band = ground_band(ground, rows, spec.tolerance_px, roughness_m=spec.roughness_m, calibration=calib)
        obstacle = obstacle_mask(
            disp, ground, spec.tolerance_px, roughness_m=spec.roughness_m, calibration=calib
        )
        t3 = time.perf_counter()
        if spec.corridor_m is not None and calib is None:
            raise CalibrationError(f"{spec.describe()} needs a calibration (corridor in metres)")
        if spec.form == "ground":
            feats = ground_features(disp, ground, spec, calib)
        else:
            vd_feat = vd
            if spec.corridor_m is not None:
                vd_feat = vdisparity(corridor_disparity(disp, spec.corridor_m, calib),
                                     spec.disparity_range, spec.min_disparity, spec.bins_per_px)
            feats = compute_features(vd_feat, ground, spec, disp.shape[1], calibration=calib)
        if spec.blind_strips:
            feats = np.concatenate([feats, blind_features(disp, spec.blind_strips)])
        t4 = time.perf_counter()
        t.update(
            vdisparity=(t1 - t0) * 1e3, ground=(t2 - t1) * 1e3, obstacle=(t3 - t2) * 1e3,
            features=(t4 - t3) * 1e3, total=(t4 - t0) * 1e3,
        )
        self._prior = ground if ground else None
        self._lateral = g_u
        valid_fraction = float(np.count_nonzero(disp != fmt.INVALID)) / disp.size
        return TerrainResult(vd, ground, obstacle, feats, t, spec, valid_fraction, band, g_u)

    def with_spec(self, spec: FeatureSpec) -> TerrainAnalyzer:
        """A fresh analyzer with another spec and the same calibration and search."""
        return TerrainAnalyzer(
            spec, self.calibration, self._explicit_params, track=self.track, roll=self.roll,
            height_m=self._height_m, pitch_deg=self._pitch_deg,
        )
