"""Fitting the ground line in a v-disparity image (:func:`fit_ground_line`).

The candidates of the Hough vote (:mod:`.hough`) are refined by weighted least squares on
per-row band means and checked; the previous frame's line is followed when it still holds,
and the near rows get a search of their own when one line does not explain them. No ground
gives a falsy :class:`GroundLine` with a reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..errors import InputError
from .ground import GroundLine, GroundParams
from .hough import _hough
from .vdisp import _ALLOWED_BINS_PER_PX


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

    Steps: check the input and clear the cells nearer zero disparity than
    ``params.min_ground_disparity_px``, refuse an empty map, follow the prior
    (:func:`_track`), search the Hough candidates (:func:`_hough_ground`), and without ground
    say why (:func:`_no_ground_reason`).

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
    vd = _checked_vdisp(vdisp, bins_per_px)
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
    search = _Search.of(vd, total, params, bins_per_px, min_disparity)
    if prior is not None and prior.found:
        line = _track(search, prior)
        if line is not None:
            return line
    line, why = _hough_ground(search)
    if line is not None:
        return line
    return GroundLine.none(_no_ground_reason(search, why))


def _checked_vdisp(vdisp: np.ndarray, bins_per_px: int) -> np.ndarray:
    vd = np.asarray(vdisp)
    if vd.ndim != 2 or vd.shape[0] < 2 or vd.shape[1] < 2:
        raise InputError(f"vdisp must be a 2-D (rows, bins) array, got shape {vd.shape}")
    if not np.issubdtype(vd.dtype, np.integer):
        raise InputError(f"vdisp must hold integer counts, got {vd.dtype}")
    if bins_per_px not in _ALLOWED_BINS_PER_PX:
        raise InputError(f"bins_per_px must be one of {_ALLOWED_BINS_PER_PX}, got {bins_per_px!r}")
    return vd


@dataclass(frozen=True)
class _Search:
    """What every step of :func:`fit_ground_line` reads: the v-disparity (cells below
    ``min_ground_disparity_px`` cleared), its running sums along the bins, the counted total,
    and the search window and tolerance in bins and rows of ``vd``."""

    vd: np.ndarray
    cum: np.ndarray
    params: GroundParams
    bpp: int
    min_disparity: int
    total: float
    s_lo: float
    s_hi: float
    h_lo: float
    h_hi: float
    tol_b: float

    @classmethod
    def of(cls, vd: np.ndarray, total: float, params: GroundParams, bpp: int,
           min_disparity: int) -> _Search:
        rows = vd.shape[0]
        s_lo, s_hi = params.slope_range[0] * bpp, params.slope_range[1] * bpp
        h_lo, h_hi = params.horizon_range[0] * (rows - 1), params.horizon_range[1] * (rows - 1)
        tol_b = params.inlier_tolerance_px * bpp
        return cls(vd, _cumulative(vd), params, bpp, min_disparity, total, s_lo, s_hi, h_lo, h_hi,
                   tol_b)

    def to_px(self, s: float, c: float) -> tuple[float, float]:
        return s / self.bpp, c / self.bpp + self.min_disparity

    def to_bins(self, s: float, c: float) -> tuple[float, float]:
        return s * self.bpp, (c - self.min_disparity) * self.bpp

    def evaluate(self, s: float, c: float, source: str) -> GroundLine:
        """The line ``(s, c)`` (bins) as a :class:`GroundLine`: found, or not with the reason."""
        reason, support, span, _ = _check_line(
            self.cum, s, c, self.tol_b, self.params, self.bpp, self.total,
            self.s_lo, self.s_hi, self.h_lo, self.h_hi,
        )
        if reason:
            return GroundLine(found=False, reason=reason, source=source)
        sp, cp = self.to_px(s, c)
        return GroundLine(True, sp, cp, "", support, span, source)

    def near_share(self, s: float, c: float, line: GroundLine) -> float:
        return _near_share(self.cum, s, c, self.tol_b, line.rows)

    def near(self, far: GroundLine) -> tuple[float, float, float, tuple[int, int], float] | None:
        """:func:`_near_ground` below the rows of ``far``."""
        return _near_ground(self.vd, self.cum, self.params, self.s_lo, self.s_hi, self.h_lo,
                            self.h_hi, self.tol_b, self.bpp, self.total, far)

    def near_line(self, near: tuple[float, float, float, tuple[int, int], float]) -> GroundLine:
        sp, cp = self.to_px(near[0], near[1])
        return GroundLine(True, sp, cp, "", near[2], near[3], "near")


def _track(f: _Search, prior: GroundLine) -> GroundLine | None:
    """The prior refined, when it moved little and still explains the near rows (or the near
    rows' own line when that explains them clearly better); None: search afresh."""
    params = f.params
    s0, c0 = f.to_bins(prior.slope, prior.intercept)
    ref = _refine(f.vd, s0, c0, f.tol_b, bins_per_px=f.bpp)
    if ref is None:
        return None
    s1, c1, _ = ref
    rows = f.vd.shape[0]
    r0, r1 = prior.rows if prior.rows[1] >= prior.rows[0] else (0, rows - 1)
    shift = max(abs((s1 - s0) * v + (c1 - c0)) for v in (r0, r1)) / f.bpp
    if not (abs(s1 - s0) <= params.track_slope_tolerance * abs(s0) and shift <= params.track_shift_px):
        return None
    line = f.evaluate(s1, c1, "tracked")
    # The prior must still describe the ground nearest the robot: after a pitch or roll change
    # (a bump, the foot of a slope) the refit can stay close to the old line on the far ground
    # while the near ground has moved off it. Then a search of the near rows that explains
    # them clearly better takes over.
    share = f.near_share(s1, c1, line) if line else 0.0
    if not (line and share >= params.near_support):
        return None
    if share < 0.8 and params.near_support > 0:
        near = f.near(line)
        if near is not None and near[4] >= share + 0.15:
            return f.near_line(near)
    return line


def _hough_ground(f: _Search) -> tuple[GroundLine | None, str]:
    """The first Hough candidate that survives refinement and the checks (or the near rows'
    line when it explains them better), else None and why the candidates failed."""
    params = f.params
    peaks = _hough(f.vd, params, f.s_lo, f.s_hi, f.h_lo, f.h_hi, n_peaks=params.candidates,
                   bins_per_px=f.bpp)
    why = ""
    for s, c, _ in peaks:
        ref = _refine(f.vd, s, c, f.tol_b, bins_per_px=f.bpp)
        if ref is None:
            why = why or "no ground line: the best Hough candidate has too few in-band rows to refine"
            continue
        # Peaks come strongest first on the far-envelope score; the first that survives
        # refinement and the checks is the ground.
        line = f.evaluate(ref[0], ref[1], "hough")
        if line:
            if params.near_support > 0 and f.near_share(ref[0], ref[1], line) < params.near_support:
                near = f.near(line)
                if near is not None and near[4] > f.near_share(ref[0], ref[1], line):
                    return f.near_line(near), why
            return line, why
        why = why or line.reason
    if not peaks:
        why = "no v-disparity cells vote for a line in the allowed slope/horizon range"
    return None, why


def _no_ground_reason(f: _Search, why: str) -> str:
    """Why there is no ground, with the diagnosis when one fits: a vertical structure filling
    the view, or a strong plane sloping the wrong way."""
    vd, bpp, params = f.vd, f.bpp, f.params
    share, col = _vertical_share(vd)
    if share >= 0.3:
        return (
            f"no ground: a vertical structure at {col / bpp + f.min_disparity:.1f} px of disparity "
            f"holds {share:.0%} of the pixels (a wall or obstacle fills the view); {why}"
        )
    # A line of the opposite sign (disparity shrinking toward the image bottom) is a ceiling
    # or an upside-down camera.
    neg = _hough(vd[::-1], replace(params, below_penalty=0.0), f.s_lo, f.s_hi, f.h_lo, f.h_hi,
                 bins_per_px=bpp)
    if neg:
        ref = _refine(vd[::-1], neg[0][0], neg[0][1], f.tol_b, bins_per_px=bpp)
        if ref is not None:
            reason, support, _, _ = _check_line(
                _cumulative(vd[::-1]), ref[0], ref[1], f.tol_b, params, bpp, f.total,
                f.s_lo, f.s_hi, f.h_lo, f.h_hi,
            )
            # Only a strong, clean reversed plane earns that diagnosis.
            if not reason and support >= max(0.25, 2 * params.min_support):
                return (
                    f"no ground: the strongest plane slopes the wrong way ({support:.0%} of the "
                    "pixels; a ceiling, or the camera is upside down or pointing up); " + why
                )
    return why
