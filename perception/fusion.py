"""Colour + depth fusion into a per-pixel traversability map (De Cubber & Doroftei).

Depth alone (the v-disparity obstacle image of :mod:`perception.terrain`) confuses rough
ground with obstacles and misses low or flat-topped ones. Following De Cubber & Doroftei,
the ground's colour separates them:

1. **Ground colour** ``c``: the robust (trimmed) mean Lab ``(a, b)`` of pixels with a high
   probability of being ground -- a valid disparity within ``seed_tolerance_px`` of the
   ground line and not marked as obstacle. Tracked over frames (exponential average), and
   kept for ``colour_max_age`` frames when the ground is hidden.
2. **Regions** ``A_i`` from :mod:`perception.segmentation` (grid-seeded watershed by
   default), and per region the obstacle density ``delta_i`` = obstacle pixels / pixels with
   a disparity.
3. **Score** per pixel ``tau_i = delta_i * ||c_i - c||``, with the colour distance in Lab
   units divided by a scale and clipped to 1, so ``tau`` is in ``[0, 1]`` and comparable
   with a plain density. The scale is ``colour_scale`` or ``spread_k`` times the ground
   seeds' own spread, whichever is larger: a textured ground (parquet, gravel) varies more
   than a painted floor, and its own variation must not read as "not ground". ``colour_floor`` > 0 keeps a little of the depth
   evidence for obstacles painted like the ground (0 is the paper's product).
4. **Classification** with a threshold that grows with distance,
   ``threshold_m(z) = threshold + threshold_per_m * z`` (clipped at ``threshold_max``):
   disparity error grows with range, so the tolerance does too. Classes:
   :attr:`Traversability.TRAVERSABLE`, :attr:`Traversability.OBSTACLE`, and
   :attr:`Traversability.UNKNOWN` where a region has too few disparities, or everywhere when
   no ground line was found (that is a normal outcome, not an error).
5. **Steering summary**: per image column the free distance ahead in metres (to the nearest
   obstacle, and never beyond the farthest ground seen traversable), reduced to angular
   sectors, and the best heading in radians (positive = to the left, REP-103).

The work is done at ``1 / downsample`` resolution (2 by default: about 4x cheaper) and the
class map is returned at full resolution.

Two departures from the paper, both chosen on a development set of simulated scenes
(``stereotrav fusion-eval``; the held-out figures are in ARCHITECTURE.md) and both
switchable back: the default appearance is the full Lab colour (``appearance="auto"``:
``"Lab"`` for colour input) rather than ``(a, b)`` alone, which scored better even with the
simulator's shadows, and ``colour_floor=0.3`` keeps part of the depth evidence where the
colour matches the ground, because the pure product ``delta * ||c_i - c||`` erases every
obstacle that looks like the ground (a concrete wall on concrete, a grey box on a grey
floor) -- the unsafe failure for a robot. Grey images (the OAK-D mono pair) have no chroma:
there the appearance is the lightness ``L``, which is not invariant to shadows.

The ground line is read through the contract of :mod:`perception.terrain`: an object with
``found``, ``slope`` and ``intercept`` (``d = slope * v + intercept``, disparity in pixels,
``v`` the full-resolution image row).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, fields
from enum import IntEnum
from typing import Any, Protocol

import cv2
import numpy as np

from . import disparity as fmt
from .calibration import StereoCalibration
from .errors import InputError
from .segmentation import METHODS, segment

__all__ = [
    "Traversability", "FusionParams", "GroundColour", "GroundColourTracker", "SteeringSummary",
    "FusionResult", "TraversabilityFuser", "fuse", "ground_colour", "steering_summary",
    "overlay", "APPEARANCES",
]

#: Appearance channels the fuser compares.
APPEARANCES: tuple[str, ...] = ("auto", "ab", "Lab", "L")

#: BGR of each class in :func:`overlay` (green traversable, red obstacle).
CLASS_BGR = {1: (0, 200, 0), 2: (0, 0, 255)}


class Traversability(IntEnum):
    """Per-pixel classes of the fused map (stored as uint8)."""

    UNKNOWN = 0
    TRAVERSABLE = 1
    OBSTACLE = 2


class GroundLineLike(Protocol):
    """What the fuser reads of :class:`perception.terrain.GroundLine`."""

    found: bool
    slope: float
    intercept: float


@dataclass(frozen=True)
class FusionParams:
    """Parameters of the fusion (frozen; validated on construction).

    Attributes
    ----------
    downsample : int
        Working resolution is ``1 / downsample`` of the input (1, 2 or 4).
    segmentation : str
        One of :data:`perception.segmentation.METHODS`.
    cell_px : int
        Region size at the working resolution, pixels.
    seed_tolerance_px : float
        Largest ``|d - d_ground(v)|`` (disparity pixels) for a pixel to seed the ground colour.
    seed_trim : float
        Fraction trimmed from each end of every channel before averaging the seeds (0 .. 0.45).
    min_seed_pixels : int
        Fewest seeds (at working resolution) for a measured ground colour.
    colour_alpha : float
        Weight of the new measurement in the tracked colour (1 = no smoothing).
    colour_max_age : int
        Frames a tracked colour survives without a measurement.
    appearance : str
        ``"ab"`` (the paper), ``"Lab"``, ``"L"``, or ``"auto"`` (``"Lab"`` for colour input,
        ``"L"`` for grey input).
    colour_scale : float
        Lab distance at which the colour term saturates at 1 (its floor; see ``spread_k``).
    spread_k : float
        The saturation distance is at least ``spread_k`` times the seeds' robust spread
        (half the 16-84 % range, summed over channels in quadrature); 0 disables.
    colour_floor : float
        Colour term for a pixel of exactly the ground colour (0 = the paper's product).
    pixel_colour : bool
        ``c_i`` is the (slightly smoothed) pixel's colour as in the paper; False uses the
        region's mean colour.
    threshold, threshold_per_m, threshold_max : float
        Obstacle where ``tau > min(threshold + threshold_per_m * z, threshold_max)``, z in m
        (disparity pixels/16 stand in for metres when there is no calibration).
    min_valid_fraction : float
        Regions with a smaller fraction of pixels carrying a disparity are UNKNOWN.
    n_sectors : int
        Angular sectors of the steering summary.
    max_range_m : float
        Free distance reported when nothing blocks a sector (and the cap on ground depths).
    """

    downsample: int = 2
    segmentation: str = "watershed"
    cell_px: int = 20
    seed_tolerance_px: float = 1.0
    seed_trim: float = 0.2
    min_seed_pixels: int = 150
    colour_alpha: float = 0.5
    colour_max_age: int = 15
    appearance: str = "auto"
    colour_scale: float = 12.0
    spread_k: float = 0.0
    colour_floor: float = 0.3
    pixel_colour: bool = True
    threshold: float = 0.2
    threshold_per_m: float = 0.02
    threshold_max: float = 0.6
    min_valid_fraction: float = 0.05
    n_sectors: int = 9
    max_range_m: float = 10.0

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> InputError:
            return InputError(f"FusionParams.{name}={getattr(self, name)!r}: {why}")

        if self.downsample not in (1, 2, 4):
            raise bad("downsample", "must be 1, 2 or 4")
        if self.segmentation not in METHODS:
            raise bad("segmentation", f"must be one of {', '.join(METHODS)}")
        if int(self.cell_px) < 2:
            raise bad("cell_px", "must be >= 2")
        if not self.seed_tolerance_px > 0:
            raise bad("seed_tolerance_px", "must be positive")
        if not 0 <= self.seed_trim < 0.5:
            raise bad("seed_trim", "must be in [0, 0.5)")
        if int(self.min_seed_pixels) < 1:
            raise bad("min_seed_pixels", "must be >= 1")
        if not 0 < self.colour_alpha <= 1:
            raise bad("colour_alpha", "must be in (0, 1]")
        if int(self.colour_max_age) < 0:
            raise bad("colour_max_age", "must be >= 0")
        if self.appearance not in APPEARANCES:
            raise bad("appearance", f"must be one of {', '.join(APPEARANCES)}")
        if not self.colour_scale > 0:
            raise bad("colour_scale", "must be positive")
        if not self.spread_k >= 0:
            raise bad("spread_k", "must be >= 0")
        if not 0 <= self.colour_floor <= 1:
            raise bad("colour_floor", "must be in [0, 1]")
        if not (0 <= self.threshold <= self.threshold_max) or self.threshold_per_m < 0:
            raise bad("threshold", "need 0 <= threshold <= threshold_max and threshold_per_m >= 0")
        if not 0 <= self.min_valid_fraction <= 1:
            raise bad("min_valid_fraction", "must be in [0, 1]")
        if int(self.n_sectors) < 1:
            raise bad("n_sectors", "must be >= 1")
        if not self.max_range_m > 0:
            raise bad("max_range_m", "must be positive")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FusionParams:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(f"unknown FusionParams keys: {', '.join(unknown)}")
        return cls(**data)


@dataclass(frozen=True)
class GroundColour:
    """The reference ground appearance.

    Attributes
    ----------
    value : tuple of float
        Mean of the appearance channels (Lab units; ``a``/``b`` centred on 0).
    channels : str
        ``"ab"``, ``"Lab"`` or ``"L"``.
    n_seeds : int
        Seed pixels of the last measurement (0 when carried over).
    source : str
        ``"measured"`` this frame, ``"tracked"`` (carried over from an earlier frame) or
        ``"none"``.
    age : int
        Frames since the last measurement.
    spread : float
        Robust spread of the seeds (Lab units): half the 16-84 % range per channel, combined
        in quadrature.
    """

    value: tuple[float, ...]
    channels: str
    n_seeds: int
    source: str
    age: int = 0
    spread: float = 0.0

    def __bool__(self) -> bool:
        return self.source != "none"


NO_COLOUR = GroundColour(value=(), channels="", n_seeds=0, source="none", age=0)


class GroundColourTracker:
    """Exponentially averaged ground colour that survives frames where the ground is hidden."""

    def __init__(self, alpha: float = 0.5, max_age: int = 15) -> None:
        self.alpha = float(alpha)
        self.max_age = int(max_age)
        self.reset()

    def reset(self) -> None:
        self._value: np.ndarray | None = None
        self._spread = 0.0
        self._channels = ""
        self._age = 0

    def update(self, measured: GroundColour) -> GroundColour:
        """Fold in this frame's measurement (``source == "none"`` when there is none)."""
        if measured.source == "measured":
            new = np.asarray(measured.value, np.float64)
            if self._value is None or self._channels != measured.channels:
                self._value, self._spread = new, measured.spread
            else:
                self._value = (1 - self.alpha) * self._value + self.alpha * new
                self._spread = (1 - self.alpha) * self._spread + self.alpha * measured.spread
            self._channels = measured.channels
            self._age = 0
            return GroundColour(tuple(float(x) for x in self._value), self._channels,
                                measured.n_seeds, "measured", 0, float(self._spread))
        if self._value is None:
            return NO_COLOUR
        self._age += 1
        if self._age > self.max_age:
            self.reset()
            return NO_COLOUR
        return GroundColour(tuple(float(x) for x in self._value), self._channels, 0,
                            "tracked", self._age, float(self._spread))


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


@dataclass(frozen=True)
class FusionResult:
    """Output of one fusion step.

    Attributes
    ----------
    classes : ndarray, uint8, shape (rows, cols)
        :class:`Traversability` per input pixel.
    tau : ndarray, float32, shape (rows / downsample, cols / downsample)
        Fused score at the working resolution (NaN where UNKNOWN).
    labels : ndarray, int32, shape (rows / downsample, cols / downsample)
        The regions used (empty when no ground).
    ground_colour : GroundColour
    steering : SteeringSummary or None
        None without a calibration or a ground line.
    column_free_m : ndarray, float32, shape (cols / downsample,) or (0,)
        Free distance per working-resolution column.
    reason : str
        Why the map is all UNKNOWN (empty otherwise).
    timings_ms : dict
        Stage name -> milliseconds.
    """

    classes: np.ndarray
    tau: np.ndarray
    labels: np.ndarray
    ground_colour: GroundColour
    steering: SteeringSummary | None
    column_free_m: np.ndarray
    reason: str = ""
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def obstacle(self) -> np.ndarray:
        """Boolean (rows, cols): the fused obstacle image."""
        return self.classes == Traversability.OBSTACLE

    @property
    def traversable(self) -> np.ndarray:
        return self.classes == Traversability.TRAVERSABLE

    def fractions(self) -> dict[str, float]:
        counts = np.bincount(self.classes.ravel(), minlength=3)
        total = max(int(counts.sum()), 1)
        return {t.name.lower(): float(counts[t.value]) / total for t in Traversability}

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (no per-pixel arrays)."""
        gc = self.ground_colour
        return {
            "fractions": {k: round(v, 4) for k, v in self.fractions().items()},
            "ground_colour": {
                "channels": gc.channels, "value": [round(x, 2) for x in gc.value],
                "source": gc.source, "n_seeds": gc.n_seeds, "age": gc.age,
                "spread": round(gc.spread, 2),
            },
            "n_regions": int(self.labels.max()) + 1 if self.labels.size else 0,
            "steering": self.steering.to_dict() if self.steering else None,
            "reason": self.reason,
            "timings_ms": {k: round(v, 3) for k, v in self.timings_ms.items()},
        }


# --------------------------------------------------------------------------- helpers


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


def _appearance(image_small: np.ndarray, mode: str, grey_input: bool) -> tuple[np.ndarray, str]:
    """Float32 (rows, cols, C) appearance channels in Lab units, and the channels used."""
    bgr = image_small if image_small.ndim == 3 else cv2.cvtColor(image_small, cv2.COLOR_GRAY2BGR)
    lab = cv2.cvtColor(bgr, cv2.COLOR_BGR2Lab)  # uint8: L * 255/100, a + 128, b + 128
    if mode == "auto":
        mode = "L" if grey_input else "Lab"
    # One affine cv2.transform per pixel maps the uint8 encoding to Lab units (strided numpy
    # updates of single channels cost several times more).
    rows = {"L": [[100 / 255, 0, 0, 0]], "ab": [[0, 1, 0, -128], [0, 0, 1, -128]],
            "Lab": [[100 / 255, 0, 0, 0], [0, 1, 0, -128], [0, 0, 1, -128]]}[mode]
    out = cv2.transform(lab.astype(np.float32), np.asarray(rows, np.float32))
    return (out[..., None] if out.ndim == 2 else out), mode


def _trimmed_mean(values: np.ndarray, trim: float) -> tuple[np.ndarray, float]:
    """Per-column mean of ``values`` (N, C) after dropping ``trim`` of each tail, and spread."""
    if trim <= 0 or len(values) < 5:
        q16, q84 = np.quantile(values, [0.16, 0.84], axis=0)
        return values.mean(axis=0), float(np.sqrt((((q84 - q16) / 2) ** 2).sum()))
    lo, q16, q84, hi = np.quantile(values, [trim, 0.16, 0.84, 1 - trim], axis=0)
    spread = float(np.sqrt((((q84 - q16) / 2) ** 2).sum()))
    out = np.empty(values.shape[1])
    for ch in range(values.shape[1]):
        v = values[:, ch]
        sel = v[(v >= lo[ch]) & (v <= hi[ch])]
        out[ch] = sel.mean() if sel.size else np.median(v)
    return out, spread


_MAX_SEEDS = 4000


def _ground_disparity_rows(ground: GroundLineLike, rows_small: int, k: int) -> np.ndarray:
    """Ground disparity (px) at the centre of each working-resolution row."""
    v = np.arange(rows_small, dtype=np.float64) * k + (k - 1) / 2.0
    return (float(ground.slope) * v + float(ground.intercept)).astype(np.float32)


def ground_colour(appearance: np.ndarray, disp_px: np.ndarray, obstacle_small: np.ndarray,
                  ground_rows_px: np.ndarray, params: FusionParams,
                  channels: str) -> GroundColour:
    """Measure the ground colour from high-confidence ground pixels.

    Parameters
    ----------
    appearance : ndarray, float32, shape (rows, cols, C)
        Appearance channels at the working resolution.
    disp_px : ndarray, float32, shape (rows, cols)
        Disparity in pixels, NaN where none.
    obstacle_small : ndarray, bool, shape (rows, cols)
        Working-resolution pixels that contain any obstacle pixel.
    ground_rows_px : ndarray, float32, shape (rows,)
        Ground-line disparity per row.
    params : FusionParams
    channels : str
        Name of the appearance channels.

    Returns
    -------
    GroundColour
        ``source == "measured"``, or :data:`NO_COLOUR` with fewer than
        ``params.min_seed_pixels`` seeds.
    """
    g = ground_rows_px[:, None]
    with np.errstate(invalid="ignore"):
        seeds = (np.abs(disp_px - g) <= params.seed_tolerance_px) & (g > 0) & ~obstacle_small
    idx = np.flatnonzero(seeds)
    n = int(idx.size)
    if n < params.min_seed_pixels:
        return NO_COLOUR
    # A regular subsample of at most _MAX_SEEDS keeps the quantiles cheap; a few thousand
    # pixels pin a trimmed mean far below the colour differences that matter.
    if n > _MAX_SEEDS:
        idx = idx[:: -(-n // _MAX_SEEDS)]
    values = appearance.reshape(-1, appearance.shape[2])[idx].astype(np.float64)
    value, spread = _trimmed_mean(values, params.seed_trim)
    return GroundColour(tuple(float(x) for x in value), channels, n, "measured", 0, spread)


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


def overlay(image: np.ndarray, classes: np.ndarray, alpha: float = 0.45) -> np.ndarray:
    """The paper's picture: green traversable, red obstacle, unknown left as the image.

    Parameters
    ----------
    image : ndarray, uint8, shape (rows, cols, 3) or (rows, cols)
    classes : ndarray, uint8, shape (rows, cols)
    alpha : float
        Opacity of the class colours.

    Returns
    -------
    ndarray, uint8, shape (rows, cols, 3), BGR
    """
    img = np.asarray(image)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.shape[:2] != classes.shape:
        raise InputError(f"image {img.shape[:2]} and class map {classes.shape} differ in size")
    paint = img.copy()
    for cls, bgr in CLASS_BGR.items():
        paint[classes == cls] = bgr
    out = cv2.addWeighted(img, 1 - alpha, paint, alpha, 0)
    # Unknown is dimmed so it does not read as either class.
    unk = classes == Traversability.UNKNOWN
    out[unk] = (img[unk] * 0.6).astype(np.uint8)
    return out


# --------------------------------------------------------------------------- the fuser


def _unknown(shape: tuple[int, int], reason: str, colour: GroundColour,
             timings: dict[str, float]) -> FusionResult:
    return FusionResult(
        classes=np.zeros(shape, np.uint8), tau=np.zeros((0, 0), np.float32),
        labels=np.zeros((0, 0), np.int32), ground_colour=colour, steering=None,
        column_free_m=np.zeros(0, np.float32), reason=reason, timings_ms=timings,
    )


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

    # -- working resolution: area-averaged image, block counts of valid/obstacle pixels.
    t = time.perf_counter()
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
    appearance, channels = _appearance(img_s, p.appearance, grey_input)
    timings["prepare"] = (time.perf_counter() - t) * 1e3

    # -- ground colour c, tracked.
    t = time.perf_counter()
    g_rows = _ground_disparity_rows(ground, hs, k)
    measured = ground_colour(appearance, disp_px, obst_cnt > 0, g_rows, p, channels)
    colour = tracker.update(measured) if tracker is not None else measured
    timings["ground_colour"] = (time.perf_counter() - t) * 1e3

    # -- regions and their obstacle density.
    t = time.perf_counter()
    labels = segment(img_s, p.segmentation, p.cell_px)
    timings["segment"] = (time.perf_counter() - t) * 1e3
    t = time.perf_counter()
    flat = labels.ravel()
    n = int(flat.max()) + 1
    npx = np.bincount(flat, minlength=n).astype(np.float32) * (k * k)
    nvalid = np.bincount(flat, weights=valid_cnt.ravel(), minlength=n)
    nobst = np.bincount(flat, weights=obst_cnt.ravel(), minlength=n)
    sdisp = np.bincount(flat, weights=dsum.ravel(), minlength=n)
    known = nvalid >= np.maximum(p.min_valid_fraction * npx, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        delta = np.where(known, nobst / np.maximum(nvalid, 1), 0.0).astype(np.float32)
        seg_disp = np.where(known, sdisp / np.maximum(nvalid, 1), np.nan).astype(np.float32)

    # -- colour term ||c_i - c|| / scale, clipped; the paper's product with delta.
    if colour:
        ref = np.asarray(colour.value, np.float32)
        if p.pixel_colour:
            nch = appearance.shape[2]
            app = cv2.blur(appearance if nch > 1 else appearance[..., 0], (3, 3))
            diff = cv2.subtract(app, tuple(float(x) for x in ref) + (0.0,) * (4 - nch))
            sq = cv2.multiply(diff, diff)
            dist = cv2.sqrt(cv2.transform(sq, np.ones((1, nch), np.float32)) if nch > 1 else sq)
        else:
            means = np.stack([np.bincount(flat, weights=appearance[..., ch].ravel(), minlength=n)
                              for ch in range(appearance.shape[2])], axis=1)
            means /= np.maximum(npx / (k * k), 1)[:, None]
            dist = np.take(np.sqrt(((means - ref) ** 2).sum(axis=1)), labels)
        scale = max(p.colour_scale, p.spread_k * colour.spread)
        term = np.minimum(dist / np.float32(scale), 1.0)
        term = np.float32(p.colour_floor) + np.float32(1 - p.colour_floor) * term
    else:
        term = np.ones((hs, ws), np.float32)  # no colour known: depth density alone
    tau = np.take(delta, labels) * term

    # -- distance-dependent threshold.
    pix_disp = np.where(np.isfinite(disp_px), disp_px, np.take(seg_disp, labels))
    if cal is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(pix_disp > 0, cal.f * cal.baseline / (pix_disp + cal.doffs), np.inf)
        depth = depth.astype(np.float32)
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(pix_disp > 0, 16.0 / pix_disp, np.inf).astype(np.float32)
    thr = np.minimum(p.threshold + p.threshold_per_m * np.minimum(depth, 1e6), p.threshold_max)
    known_px = np.take(known, labels)
    cls = np.where(tau > thr, np.uint8(Traversability.OBSTACLE),
                   np.uint8(Traversability.TRAVERSABLE))
    cls[~known_px] = Traversability.UNKNOWN
    # A pixel without a disparity above the horizon cannot be shown to be ground: it may
    # inherit its region's OBSTACLE, never TRAVERSABLE (sky, far walls across a region edge).
    no_data_sky = (~np.isfinite(disp_px)) & (g_rows <= 0)[:, None]
    cls[no_data_sky & (cls == Traversability.TRAVERSABLE)] = Traversability.UNKNOWN
    tau = np.where(known_px, tau, np.nan).astype(np.float32)
    timings["classify"] = (time.perf_counter() - t) * 1e3

    # -- steering and full-resolution map.
    t = time.perf_counter()
    steering, column_free = None, np.zeros(0, np.float32)
    if cal is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            gdepth = np.where(g_rows > 0, cal.f * cal.baseline / (g_rows + cal.doffs), np.inf)
        steering, column_free = steering_summary(
            cls, np.where(known_px, depth, np.nan), gdepth.astype(np.float32), cal, k, p)
    classes = cls if k == 1 else cv2.resize(cls, (ws * k, hs * k),
                                            interpolation=cv2.INTER_NEAREST)
    if classes.shape != (rows, cols):  # odd sizes: extend the last row/column
        classes = np.pad(classes, ((0, rows - classes.shape[0]), (0, cols - classes.shape[1])),
                         mode="edge")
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
