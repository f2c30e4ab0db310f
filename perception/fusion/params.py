"""What the fusion is asked and answers in: its parameters, its classes, the ground line it reads."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from enum import IntEnum
from typing import Any, Protocol

from ..errors import InputError
from ..segmentation import METHODS

#: Appearance channels the fuser compares.
APPEARANCES: tuple[str, ...] = ("auto", "ab", "Lab", "L")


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
