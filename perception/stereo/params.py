"""The matcher's parameters (:class:`StereoParams`), the named configurations
(:data:`PRESETS`, :func:`preset`) and the integer Gaussians the window can use
(:data:`AGGREGATIONS`)."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .. import disparity as fmt
from ..errors import InputError

#: Cost given to candidates whose match falls outside the right image (never the winner).
BORDER_COST = 255
#: Index read by the left-right check where the match falls outside the right image.
LR_BORDER = 255


@dataclass(frozen=True)
class StereoParams:
    """Parameters of the Kostavelis matcher (frozen; validated on construction).

    Attributes
    ----------
    min_disparity : int
        Smallest disparity searched, pixels (>= 0).
    disparity_range : int
        Number of disparities searched: ``min_disparity .. min_disparity + disparity_range - 1``.
    correlation_window_size : int
        Side of the Gaussian-weighted aggregation window (odd, >= 3), in taps per axis.
    aggregation : str
        Integer Gaussian used for the window: ``"box"`` (three box passes, a quadratic
        B-spline; the default), ``"triangle"`` (two box passes, a linear B-spline: one pass
        fewer, measured 9-14 % less CPU time at 640x400/64 with Motorcycle and KITTI accuracy
        within a few tenths of a point, see ARCHITECTURE.md) or ``"binomial"`` (OpenCV's bit-exact
        binomial 5- and 3-tap passes).
    certainty_threshold : float
        Minimum ``|SAD(d*) - mean SAD| / SAD(d*)`` for a pixel to be kept (paper: 0.30).
    lr_tolerance : int
        Largest left-right disagreement kept, in whole pixels; negative disables the check.
    log_gain : int
        Weight of the LoG response superimposed on the images (0 disables enhancement).
    prefilter_size : int
        Size of the Gaussian (3 or 5) the Laplacian is taken of.
    cost_doublings : int
        ``k``: the absolute difference is multiplied by ``2**k`` with uint8 saturation, which
        truncates it at ``255 >> k`` (bounded cost for occlusions and specular spots) and
        gives the uint8 aggregation ``k`` fractional bits. 0 = plain SAD.
    subpixel : bool
        Parabola refinement into fractional disparity steps; False gives whole pixels.
    speckle_size : int
        Connected regions of at most this many pixels that differ from their surroundings by
        more than ``speckle_range`` are removed (0 disables), as in ROS.
    speckle_range : int
        Largest disparity difference, pixels, inside one speckle region.
    cost : str
        ``"sad"`` (the paper: truncated absolute difference, window-averaged) or ``"census"``
        (Hamming distance of ``(2r+1)^2 - 1``-bit census codes summed over the window:
        insensitive to the gain and offset differences between two real cameras).
    census_radius : int
        ``r`` of the census window (1..3).
    scanline_paths : int
        0 (the paper: window aggregation only), 2 (vertical) or 4 (and horizontal) paths of
        semi-global aggregation over the window costs (Hirschmueller's recursion, integers).
    scanline_p1, scanline_p2 : int
        Penalties of that recursion for a disparity step of one pixel and of more.
    uniqueness_ratio : int
        Percent by which every disparity more than one pixel from the winner must cost more
        than the winner (0 disables). Used with ``cost="census"`` or scanline paths.

    ``cost="sad"`` with ``scanline_paths=0`` is the paper's matcher (the default, unchanged);
    anything else runs the cost-volume path :meth:`StereoMatcher._match_volume`. See
    :func:`preset` for the named configurations.
    """

    min_disparity: int = 0
    disparity_range: int = 64
    correlation_window_size: int = 9
    aggregation: str = "box"
    certainty_threshold: float = 0.30
    lr_tolerance: int = 1
    log_gain: int = 6
    prefilter_size: int = 3
    cost_doublings: int = 2
    subpixel: bool = True
    speckle_size: int = 100
    speckle_range: int = 4
    cost: str = "sad"
    census_radius: int = 2
    scanline_paths: int = 0
    scanline_p1: int = 60
    scanline_p2: int = 600
    uniqueness_ratio: int = 0

    def __post_init__(self) -> None:
        def need(cond: bool, name: str, msg: str) -> None:
            if not cond:
                raise InputError(f"StereoParams.{name}={getattr(self, name)!r}: {msg}")

        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in ("int", int) and not isinstance(value, (int, np.integer)):
                raise InputError(f"StereoParams.{f.name} must be an integer, got {value!r}")
            if isinstance(value, bool) and f.type not in ("bool", bool):
                raise InputError(f"StereoParams.{f.name} must be a number, got {value!r}")
        need(self.min_disparity >= 0, "min_disparity", "must be >= 0")
        need(self.disparity_range >= 2, "disparity_range", "must be >= 2")
        need(
            (self.min_disparity + self.disparity_range) * fmt.DPP <= np.iinfo(np.int16).max,
            "disparity_range", f"disparities above {fmt.MAX_DISPARITY_PX:.0f} px do not fit int16",
        )
        w = self.correlation_window_size
        need(w >= 3, "correlation_window_size", "must be >= 3")
        need(w % 2 == 1, "correlation_window_size", "must be odd")
        need(self.aggregation in AGGREGATIONS, "aggregation", f"must be one of {sorted(AGGREGATIONS)}")
        need(0.0 <= self.certainty_threshold <= 10.0, "certainty_threshold", "must be in [0, 10]")
        need(0 <= self.log_gain <= 8, "log_gain", "must be in 0..8")
        need(self.prefilter_size in (3, 5), "prefilter_size", "must be 3 or 5")
        need(0 <= self.cost_doublings <= 4, "cost_doublings", "must be in 0..4")
        need(self.disparity_range <= 256, "disparity_range", "must be <= 256")
        need(self.speckle_size >= 0, "speckle_size", "must be >= 0")
        need(self.speckle_range >= 0, "speckle_range", "must be >= 0")
        need(self.cost in ("sad", "census"), "cost", "must be 'sad' or 'census'")
        need(1 <= self.census_radius <= 3, "census_radius", "must be in 1..3")
        need(self.scanline_paths in (0, 2, 4), "scanline_paths", "must be 0, 2 or 4")
        need(0 <= self.scanline_p1 <= self.scanline_p2 <= 4000, "scanline_p1",
             "need 0 <= scanline_p1 <= scanline_p2 <= 4000")
        need(0 <= self.uniqueness_ratio <= 100, "uniqueness_ratio", "must be in 0..100")

    @property
    def cost_truncation(self) -> int:
        """Absolute difference (grey levels) above which the cost saturates."""
        return 255 >> self.cost_doublings

    @property
    def max_disparity(self) -> int:
        """Largest disparity searched, pixels."""
        return self.min_disparity + self.disparity_range - 1

    @property
    def uses_volume(self) -> bool:
        """True when the cost-volume path runs (census cost or scanline aggregation)."""
        return self.cost != "sad" or self.scanline_paths > 0

    @property
    def census_bits(self) -> int:
        return (2 * self.census_radius + 1) ** 2 - 1


#: Named configurations (``preset(name)``), for the robot's ``matcher`` key and the benchmarks.
#: ``kostavelis`` is the paper's matcher, the default the shipped classifier was trained on;
#: ``scanline`` is tuned on real KITTI road frames (census cost, four scanline paths,
#: uniqueness), where the paper's window-only SAD leaves the road surface half empty.
PRESETS: dict[str, dict] = {
    "kostavelis": {},
    "scanline": {
        "cost": "census", "census_radius": 2, "correlation_window_size": 5, "log_gain": 0,
        "scanline_paths": 4, "scanline_p1": 60, "scanline_p2": 600, "uniqueness_ratio": 10,
        "certainty_threshold": 0.0, "lr_tolerance": 1, "speckle_size": 100, "speckle_range": 4,
    },
}


def preset(name: str, **overrides) -> StereoParams:
    """The named configuration (see :data:`PRESETS`), with ``overrides`` applied."""
    if name not in PRESETS:
        raise InputError(f"unknown stereo preset {name!r}; expected one of {sorted(PRESETS)}")
    return StereoParams(**{**PRESETS[name], **overrides})


def _binomial_passes(window: int) -> list[int]:
    """OpenCV Gaussian kernel sizes (5 and 3, each exactly binomial) whose convolution is the
    binomial kernel with ``window`` taps: taps add as ``1 + sum(k - 1)``."""
    fives, rest = divmod(window - 1, 4)
    return [5] * fives + ([3] if rest else [])


def _box_passes(window: int, passes: int = 3) -> list[int]:
    """``passes`` (or fewer) odd box sizes, as equal as possible, whose convolution has
    ``window`` taps. Three give a quadratic B-spline, the classic integer approximation of a
    Gaussian (for 9 taps ``[1, 3, 6, 8, 9, 8, 6, 3, 1] / 45``); two a triangle (for 9 taps
    ``[1, 2, 3, 4, 5, 4, 3, 2, 1] / 25``)."""
    half = (window - 1) // 2  # sum of box radii
    count = min(passes, half)
    radii = [half // count + (1 if i < half % count else 0) for i in range(count)]
    return [-(2 * r + 1) for r in radii]  # negative = box pass


def _triangle_passes(window: int) -> list[int]:
    """Two box passes (a linear B-spline): one full-image pass per disparity fewer than ``box``."""
    return _box_passes(window, 2)


AGGREGATIONS = {"box": _box_passes, "triangle": _triangle_passes, "binomial": _binomial_passes}
