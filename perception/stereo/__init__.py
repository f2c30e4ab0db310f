"""The fixed-point local stereo matcher of Kostavelis et al. (TAROS 2011).

Pipeline, all in integer arithmetic with OpenCV's integer filters:

1. **Enhancement** -- each image has its Laplacian-of-Gaussian response superimposed
   (``I - gain * LoG(I)``, computed in int16 with 4 fractional bits, saturated to uint8), which
   strengthens texture before matching.
2. **Cost** -- per disparity ``d`` the absolute difference ``|L(x) - R(x - d)|`` truncated at
   ``255 >> cost_doublings`` and stretched by ``2**cost_doublings`` (uint8, so the averaging keeps
   fractional bits), **aggregated** with a Gaussian-weighted window: a binomial kernel built from
   OpenCV's bit-exact integer 3- and 5-tap Gaussian passes (weights sum to a power of two).
3. **Winner-takes-all** kept as a running minimum over disparity slices, so memory stays at a
   handful of images whatever the disparity range (no cost volume is stored).
4. **Certainty** -- ``cert = |SAD(d*) - mean_d SAD(d)|``, valid where ``cert / SAD(d*) >=
   certainty_threshold`` (0.30 in the paper), tested with integers.
5. **Left-right consistency** -- the right-referenced winners come from the same slices shifted
   by ``d`` (no second cost computation).
6. **Sub-pixel** -- parabola through the costs at ``d* - 1, d*, d* + 1``, rounded into the
   :mod:`perception.disparity` fixed-point format (int16, ``DPP`` = 16 per pixel).

The parameters use ROS ``stereo_image_proc`` names where one applies.

Where each part lives: :mod:`.params` (parameters, presets, the window's Gaussians),
:mod:`.matcher` (the matcher and the paper's banded SAD path), :mod:`.finish` (its certainty,
left-right and sub-pixel stage), :mod:`.procs` (worker processes), :mod:`.volume` (the census /
scanline cost-volume path) and :mod:`.integer` (integer helpers both paths share).
"""

from __future__ import annotations

from .matcher import StereoMatcher, compute_disparity, prepare_pair
from .params import AGGREGATIONS, BORDER_COST, LR_BORDER, PRESETS, StereoParams, preset

__all__ = [
    "AGGREGATIONS",
    "BORDER_COST",
    "LR_BORDER",
    "PRESETS",
    "StereoMatcher",
    "StereoParams",
    "compute_disparity",
    "prepare_pair",
    "preset",
]
