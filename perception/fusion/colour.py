"""The ground's colour: appearance channels, the seeds' robust mean, and its tracking over frames."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .params import FusionParams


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


def appearance_channels(image_small: np.ndarray, mode: str, grey_input: bool) -> tuple[np.ndarray, str]:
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
