"""One fusion step's output (:class:`FusionResult`) and its picture (:func:`overlay`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from ..errors import InputError
from .colour import GroundColour
from .params import Traversability
from .steering import SteeringSummary

#: BGR of each class in :func:`overlay` (green traversable, red obstacle).
CLASS_BGR = {1: (0, 200, 0), 2: (0, 0, 255)}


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
