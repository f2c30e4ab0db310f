"""Terrain analysis in v-disparity: ground line, obstacle image and traversability features.

The v-disparity image (Labayrade et al.; used by Kostavelis et al. 2011 and De Cubber &
Doroftei) histograms each image row of a disparity map by disparity. A planar floor seen by a
forward-looking camera draws a straight line ``d = slope * v + intercept`` in it; anything that
stands up from the floor draws a near-vertical segment, a hole or drop lies to the left of the
line. This package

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

Where each stage lives: :mod:`.vdisp` (the v-disparity image), :mod:`.ground` (the ground
line and the fit's search limits), :mod:`.hough` (the vote for candidate lines),
:mod:`.ground_fit` (their refinement and checks, the tracking, the near-row search),
:mod:`.band` (the band, the obstacle image and the pixel labels), :mod:`.features` (the feature
specs and their computation) and :mod:`.analyzer` (the stages chained, with tracking and roll).
"""

from __future__ import annotations

from .analyzer import TerrainAnalyzer, TerrainResult, remove_lateral_slope
from .band import (
    LABEL_GROUND,
    LABEL_NEGATIVE,
    LABEL_NONE,
    LABEL_OBSTACLE,
    ground_band,
    label_pixels,
    obstacle_mask,
)
from .features import (
    CORRIDOR_SPEC,
    DEFAULT_SPEC,
    GROUND2_SPEC,
    GROUND3_SPEC,
    GROUND_SPEC,
    PAPER_SPEC,
    FeatureSpec,
    blind_features,
    compute_features,
    corridor_disparity,
    ground_features,
    offline_mask,
    paper_spec,
)
from .ground import GroundLine, GroundParams
from .ground_fit import fit_ground_line
from .vdisp import vdisparity

__all__ = [
    "CORRIDOR_SPEC",
    "DEFAULT_SPEC",
    "GROUND2_SPEC",
    "GROUND3_SPEC",
    "GROUND_SPEC",
    "LABEL_GROUND",
    "LABEL_NEGATIVE",
    "LABEL_NONE",
    "LABEL_OBSTACLE",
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
    "corridor_disparity",
    "fit_ground_line",
    "ground_band",
    "label_pixels",
    "obstacle_mask",
    "offline_mask",
    "remove_lateral_slope",
    "vdisparity",
]
