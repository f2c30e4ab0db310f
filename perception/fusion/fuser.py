"""One fusion step (:func:`fuse`) in named stages, and the stateful :class:`TraversabilityFuser`."""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from .. import disparity as fmt
from ..calibration import StereoCalibration
from ..errors import InputError
from ..segmentation import segment
from .colour import NO_COLOUR, GroundColour, GroundColourTracker, appearance_channels, ground_colour
from .params import FusionParams, GroundLineLike, Traversability
from .result import FusionResult
from .steering import SteeringSummary, steering_summary


def _check_inputs(image: np.ndarray, disp: np.ndarray, obstacle: np.ndarray) -> tuple[int, int]:
    image, disp, obstacle = np.asarray(image), np.asarray(disp), np.asarray(obstacle)
    if image.dtype != np.uint8 or image.ndim not in (2, 3) or (
            image.ndim == 3 and image.shape[2] != 3):
        raise InputError(
            f"reference image must be uint8 (rows, cols) or (rows, cols, 3), got "
            f"{image.dtype} {image.shape}")
    if disp.dtype != fmt.DTYPE or disp.ndim != 2:
        raise InputError(f"disparity must be int16 (rows, cols), got {disp.dtype} {disp.shape}")
    if obstacle.dtype != np.bool_ or obstacle.shape != disp.shape:
        raise InputError(
            f"obstacle mask must be bool {disp.shape}, got {obstacle.dtype} {obstacle.shape}")
    if image.shape[:2] != disp.shape:
        raise InputError(f"image {image.shape[:2]} and disparity {disp.shape} differ in size")
    return disp.shape


def _block_sum(x: np.ndarray, k: int, hs: int, ws: int) -> np.ndarray:
    """Float32 sum over k x k blocks, shape (hs, ws) (the input is cropped to whole blocks).

    ``cv2.resize`` with INTER_AREA at an integer factor is the exact block mean, an order of
    magnitude faster than a numpy reshape-sum here.
    """
    x = x[:hs * k, :ws * k]
    x = x.astype(np.float32) if x.dtype != np.float32 else x
    if k == 1:
        return x.copy()
    return cv2.resize(x, (ws, hs), interpolation=cv2.INTER_AREA) * np.float32(k * k)


def _ground_disparity_rows(ground: GroundLineLike, rows_small: int, k: int) -> np.ndarray:
    """Ground disparity (px) at the centre of each working-resolution row."""
    v = np.arange(rows_small, dtype=np.float64) * k + (k - 1) / 2.0
    return (float(ground.slope) * v + float(ground.intercept)).astype(np.float32)


def _unknown(shape: tuple[int, int], reason: str, colour: GroundColour,
             timings: dict[str, float]) -> FusionResult:
    return FusionResult(
        classes=np.zeros(shape, np.uint8), tau=np.zeros((0, 0), np.float32),
        labels=np.zeros((0, 0), np.int32), ground_colour=colour, steering=None,
        column_free_m=np.zeros(0, np.float32), reason=reason, timings_ms=timings,
    )


@dataclass(frozen=True)
class _Working:
    """The inputs at the working resolution (``1 / downsample``)."""

    img_s: np.ndarray  # area-averaged image
    valid_cnt: np.ndarray  # full-resolution pixels with a disparity per working pixel
    obst_cnt: np.ndarray  # ... of them obstacle pixels
    dsum: np.ndarray  # sum of their disparities, pixels
    disp_px: np.ndarray  # mean disparity, pixels, NaN where none
    appearance: np.ndarray  # appearance channels, Lab units
    channels: str


def _working_resolution(image: np.ndarray, disp: np.ndarray, obstacle: np.ndarray, k: int,
                        hs: int, ws: int, appearance_mode: str) -> _Working:
    """Area-averaged image and its appearance channels, block counts of valid and
    obstacle pixels, block mean disparity."""
    grey_input = np.asarray(image).ndim == 2
    img_s = cv2.resize(image[:hs * k, :ws * k], (ws, hs), interpolation=cv2.INTER_AREA) \
        if k > 1 else np.ascontiguousarray(image)
    valid = fmt.valid_mask(disp)
    valid_cnt = _block_sum(valid, k, hs, ws)
    obst_cnt = _block_sum(obstacle & valid, k, hs, ws)
    dfloat = disp.astype(np.float32)
    dfloat[~valid] = 0.0
    dsum = _block_sum(dfloat, k, hs, ws) * np.float32(1 / fmt.DPP)
    with np.errstate(invalid="ignore", divide="ignore"):
        disp_px = np.where(valid_cnt > 0, dsum / valid_cnt, np.nan).astype(np.float32)
    appearance, channels = appearance_channels(img_s, appearance_mode, grey_input)
    return _Working(img_s, valid_cnt, obst_cnt, dsum, disp_px, appearance, channels)


@dataclass(frozen=True)
class _Regions:
    """Per-region sums of the working pixels (index = region label)."""

    flat: np.ndarray  # the labels, flattened
    n: int  # number of regions
    npx: np.ndarray  # full-resolution pixels per region
    known: np.ndarray  # enough disparities to judge the region
    delta: np.ndarray  # obstacle density: obstacle pixels / pixels with a disparity
    seg_disp: np.ndarray  # mean disparity, pixels (NaN where not known)


def _region_density(labels: np.ndarray, w: _Working, k: int, p: FusionParams) -> _Regions:
    """Each region's obstacle density ``delta_i`` and mean disparity."""
    flat = labels.ravel()
    n = int(flat.max()) + 1
    npx = np.bincount(flat, minlength=n).astype(np.float32) * (k * k)
    nvalid = np.bincount(flat, weights=w.valid_cnt.ravel(), minlength=n)
    nobst = np.bincount(flat, weights=w.obst_cnt.ravel(), minlength=n)
    sdisp = np.bincount(flat, weights=w.dsum.ravel(), minlength=n)
    known = nvalid >= np.maximum(p.min_valid_fraction * npx, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        delta = np.where(known, nobst / np.maximum(nvalid, 1), 0.0).astype(np.float32)
        seg_disp = np.where(known, sdisp / np.maximum(nvalid, 1), np.nan).astype(np.float32)
    return _Regions(flat, n, npx, known, delta, seg_disp)


def _colour_term(appearance: np.ndarray, colour: GroundColour, labels: np.ndarray,
                 reg: _Regions, k: int, hs: int, ws: int, p: FusionParams) -> np.ndarray:
    """The colour term ``||c_i - c|| / scale``, clipped to 1 and lifted by ``colour_floor``
    (the factor the paper multiplies ``delta_i`` by); all ones when no ground colour is known."""
    if not colour:
        return np.ones((hs, ws), np.float32)  # no colour known: depth density alone
    ref = np.asarray(colour.value, np.float32)
    if p.pixel_colour:
        nch = appearance.shape[2]
        app = cv2.blur(appearance if nch > 1 else appearance[..., 0], (3, 3))
        diff = cv2.subtract(app, tuple(float(x) for x in ref) + (0.0,) * (4 - nch))
        sq = cv2.multiply(diff, diff)
        dist = cv2.sqrt(cv2.transform(sq, np.ones((1, nch), np.float32)) if nch > 1 else sq)
    else:
        means = np.stack([np.bincount(reg.flat, weights=appearance[..., ch].ravel(), minlength=reg.n)
                          for ch in range(appearance.shape[2])], axis=1)
        means /= np.maximum(reg.npx / (k * k), 1)[:, None]
        dist = np.take(np.sqrt(((means - ref) ** 2).sum(axis=1)), labels)
    scale = max(p.colour_scale, p.spread_k * colour.spread)
    term = np.minimum(dist / np.float32(scale), 1.0)
    return np.float32(p.colour_floor) + np.float32(1 - p.colour_floor) * term


def _classify(tau: np.ndarray, disp_px: np.ndarray, labels: np.ndarray, reg: _Regions,
              g_rows: np.ndarray, cal: StereoCalibration | None, p: FusionParams,
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Classes at the working resolution with the distance-dependent threshold.

    Returns ``(classes, tau with NaN where UNKNOWN, depth of each working pixel, known)``.
    """
    pix_disp = np.where(np.isfinite(disp_px), disp_px, np.take(reg.seg_disp, labels))
    if cal is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(pix_disp > 0, cal.f * cal.baseline / (pix_disp + cal.doffs), np.inf)
        depth = depth.astype(np.float32)
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(pix_disp > 0, 16.0 / pix_disp, np.inf).astype(np.float32)
    thr = np.minimum(p.threshold + p.threshold_per_m * np.minimum(depth, 1e6), p.threshold_max)
    known_px = np.take(reg.known, labels)
    cls = np.where(tau > thr, np.uint8(Traversability.OBSTACLE),
                   np.uint8(Traversability.TRAVERSABLE))
    cls[~known_px] = Traversability.UNKNOWN
    # A pixel without a disparity above the horizon cannot be shown to be ground: it may
    # inherit its region's OBSTACLE, never TRAVERSABLE (sky, far walls across a region edge).
    no_data_sky = (~np.isfinite(disp_px)) & (g_rows <= 0)[:, None]
    cls[no_data_sky & (cls == Traversability.TRAVERSABLE)] = Traversability.UNKNOWN
    tau = np.where(known_px, tau, np.nan).astype(np.float32)
    return cls, tau, depth, known_px


def _steer(cls: np.ndarray, depth: np.ndarray, known_px: np.ndarray, g_rows: np.ndarray,
           cal: StereoCalibration, k: int, p: FusionParams) -> tuple[SteeringSummary, np.ndarray]:
    """The steering summary from the working-resolution classes and depths."""
    # a ground disparity of ~1e-39 px is a row at the horizon: infinitely far, not an error
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        gdepth = np.where(g_rows > 0, cal.f * cal.baseline / (g_rows + cal.doffs), np.inf)
    return steering_summary(
        cls, np.where(known_px, depth, np.nan), gdepth.astype(np.float32), cal, k, p)


def _full_resolution(cls: np.ndarray, k: int, hs: int, ws: int, rows: int, cols: int) -> np.ndarray:
    """The class map at the input's size (nearest neighbour)."""
    classes = cls if k == 1 else cv2.resize(cls, (ws * k, hs * k),
                                            interpolation=cv2.INTER_NEAREST)
    if classes.shape != (rows, cols):  # odd sizes: extend the last row/column
        classes = np.pad(classes, ((0, rows - classes.shape[0]), (0, cols - classes.shape[1])),
                         mode="edge")
    return classes


def fuse(image: np.ndarray, disp: np.ndarray, ground: GroundLineLike, obstacle: np.ndarray,
         calibration: StereoCalibration | None = None, params: FusionParams | None = None,
         tracker: GroundColourTracker | None = None) -> FusionResult:
    """One fusion step: reference image + disparity + ground line + obstacle image -> map.

    Parameters
    ----------
    image : ndarray, uint8, shape (rows, cols, 3) BGR or (rows, cols) grey
        The reference (left) image the disparity is registered to.
    disp : ndarray, int16, shape (rows, cols)
        Fixed-point disparity (:mod:`perception.disparity`).
    ground : GroundLine
        ``found``, ``slope``, ``intercept`` (``d = slope * v + intercept``).
    obstacle : ndarray, bool, shape (rows, cols)
        Depth-only obstacle image (``perception.terrain.obstacle_mask``).
    calibration : StereoCalibration, optional
        For metric distances (threshold growth, steering). Scaled to the image if the
        calibration is for another resolution of the same aspect ratio.
    params : FusionParams, optional
    tracker : GroundColourTracker, optional
        Carries the ground colour between frames; without one every frame stands alone.

    Returns
    -------
    FusionResult
        All UNKNOWN (with ``reason``) when no ground line was found.

    The steps, each timed into ``timings_ms``: the inputs at the working resolution
    (``prepare``), the ground colour (``ground_colour``), the regions (``segment``), their
    obstacle density, the colour term and the classes (``classify``), then the steering summary
    and the full-resolution map (``steer_upsample``).
    """
    p = params or FusionParams()
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    rows, cols = _check_inputs(image, disp, obstacle)
    cal = calibration
    if cal is not None and cal.size != (cols, rows):
        cal = cal.scaled(cols, rows)
    if not bool(getattr(ground, "found", False)):
        colour = tracker.update(NO_COLOUR) if tracker is not None else NO_COLOUR
        why = getattr(ground, "reason", "") or "no ground line"
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return _unknown((rows, cols), f"no ground: {why}", colour, timings)
    k = p.downsample
    hs, ws = rows // k, cols // k
    if hs < 2 or ws < 2:
        raise InputError(f"image {cols}x{rows} too small for downsample={k}")

    t = time.perf_counter()
    w = _working_resolution(image, disp, obstacle, k, hs, ws, p.appearance)
    timings["prepare"] = (time.perf_counter() - t) * 1e3

    t = time.perf_counter()
    g_rows = _ground_disparity_rows(ground, hs, k)
    measured = ground_colour(w.appearance, w.disp_px, w.obst_cnt > 0, g_rows, p, w.channels)
    colour = tracker.update(measured) if tracker is not None else measured
    timings["ground_colour"] = (time.perf_counter() - t) * 1e3

    t = time.perf_counter()
    labels = segment(w.img_s, p.segmentation, p.cell_px)
    timings["segment"] = (time.perf_counter() - t) * 1e3
    t = time.perf_counter()
    reg = _region_density(labels, w, k, p)
    term = _colour_term(w.appearance, colour, labels, reg, k, hs, ws, p)
    tau = np.take(reg.delta, labels) * term
    cls, tau, depth, known_px = _classify(tau, w.disp_px, labels, reg, g_rows, cal, p)
    timings["classify"] = (time.perf_counter() - t) * 1e3

    t = time.perf_counter()
    steering, column_free = None, np.zeros(0, np.float32)
    if cal is not None:
        steering, column_free = _steer(cls, depth, known_px, g_rows, cal, k, p)
    classes = _full_resolution(cls, k, hs, ws, rows, cols)
    timings["steer_upsample"] = (time.perf_counter() - t) * 1e3
    timings["total"] = (time.perf_counter() - t0) * 1e3
    return FusionResult(classes=classes, tau=tau, labels=labels, ground_colour=colour,
                        steering=steering, column_free_m=column_free, timings_ms=timings)


class TraversabilityFuser:
    """Stateful fuser for a frame stream: keeps the ground colour between frames.

    Parameters
    ----------
    params : FusionParams, optional
    calibration : StereoCalibration, optional
    """

    def __init__(self, params: FusionParams | None = None,
                 calibration: StereoCalibration | None = None) -> None:
        self.params = params or FusionParams()
        self.calibration = calibration
        self.tracker = GroundColourTracker(self.params.colour_alpha, self.params.colour_max_age)
        # OpenCV builds its 8-bit Lab tables on the first conversion (about 70 ms here): pay
        # that now rather than on the robot's first frame.
        cv2.cvtColor(np.zeros((1, 1, 3), np.uint8), cv2.COLOR_BGR2Lab)

    def reset(self) -> None:
        self.tracker.reset()

    def fuse(self, image: np.ndarray, disp: np.ndarray, ground: GroundLineLike,
             obstacle: np.ndarray) -> FusionResult:
        """See :func:`fuse`; the ground colour is tracked across calls."""
        return fuse(image, disp, ground, obstacle, self.calibration, self.params, self.tracker)
