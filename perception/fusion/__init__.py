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

The package, by concern: :mod:`.params` (:class:`FusionParams`, :class:`Traversability`, the
ground-line contract), :mod:`.colour` (the ground colour and its tracker), :mod:`.steering`
(the steering summary), :mod:`.result` (:class:`FusionResult`, :func:`overlay`) and
:mod:`.fuser` (:func:`fuse` and :class:`TraversabilityFuser`).
"""

from __future__ import annotations

from .colour import GroundColour, GroundColourTracker, ground_colour
from .fuser import TraversabilityFuser, fuse
from .params import APPEARANCES, FusionParams, Traversability
from .result import FusionResult, overlay
from .steering import SteeringSummary, steering_summary

__all__ = [
    "Traversability", "FusionParams", "GroundColour", "GroundColourTracker", "SteeringSummary",
    "FusionResult", "TraversabilityFuser", "fuse", "ground_colour", "steering_summary",
    "overlay", "APPEARANCES",
]
