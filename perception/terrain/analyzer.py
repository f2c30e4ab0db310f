"""The terrain stages chained for a stream of frames (:class:`TerrainAnalyzer`), with the
ground line tracked between frames and the camera's roll (the ground's lateral slope) taken out."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .. import disparity as fmt
from ..calibration import StereoCalibration
from ..errors import CalibrationError
from .band import ground_band, obstacle_mask
from .features import (
    DEFAULT_SPEC,
    FeatureSpec,
    blind_features,
    compute_features,
    corridor_disparity,
    ground_features,
)
from .ground import GroundLine, GroundParams
from .ground_fit import fit_ground_line
from .vdisp import _check_disparity, vdisparity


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
