"""How far a hole or drop in the way reaches: its far edge and its sides, for the detour.

The pipeline's negative veto gives the *near* edge of missing ground in the corridor
(``PerceptionOutput.negative_clear_m``). A detour around it also needs to know where the ground
comes back and how wide the gap is. Every pixel that sees below the floor is placed where its
ray meets the floor (:func:`robot.pipeline.missing_ground_clearance`'s rule): for a hole seen
from its near side those points fill the hole's footprint, from the near rim to the top of its
far wall. This module measures that footprint on the same floor the vetoes chose
(:func:`robot.pipeline.choose_floor`), without touching the pipeline: the loop calls it only
on frames whose negative veto fired, so it costs nothing while the way is clear.

What it measures, in the ground frame below the camera (forward, lateral, + = right), metres:
``far_m`` where the run of missing ground that begins at the near edge ends (a gap of
``gap_m`` without missing ground ends it), and ``left_m`` / ``right_m`` how far it was seen to
reach to each side over that run. A side whose points touch the image's edge is *open*
(``open_left`` / ``open_right``): the gap may go on beyond the view. Ground must be seen again beyond ``far_m`` (``closed``), or the
far edge is only where the view stops seeing it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from perception import disparity as fmt
from perception.ground_frame import ground_frame

from .pipeline import VetoParams, choose_floor, mount_frame


@dataclass(frozen=True)
class NegativeExtent:
    """A hole's footprint ahead (metres, below-the-camera frame; see the module docstring)."""

    near_m: float
    far_m: float
    left_m: float    # how far it was seen to reach to the left (positive number)
    right_m: float   # how far it was seen to reach to the right (positive number)
    closed: bool     # ground seen again beyond far_m
    open_left: bool = False   # it reaches the image's edge on that side: may go on beyond
    open_right: bool = False
    #: the pipeline's own far edge (:attr:`PerceptionOutput.negative_far_m`, which errs long,
    #: never short; nan when it has none): the pass goes at least that far
    far_long_m: float = math.nan


def _missing_points(disp: np.ndarray, terrain, calibration, params: VetoParams
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(forward, lateral, cols)`` of every pixel seen below the floor the vetoes use, and
    of the pixels seen on it (``cols`` is -1 for floor pixels, so the caller can tell)."""
    rows_n = disp.shape[0]
    fitted = ground_frame(terrain.ground, calibration, disp.shape)
    mount = mount_frame(calibration, params, disp.shape)
    floor, _ = choose_floor(fitted, mount, params)
    if floor is None:
        return np.empty(0), np.empty(0), np.empty(0, int)
    tol = params.floor_tolerance
    fw, la, co = [], [], []
    for _, frame, g in floor.row_disparities(rows_n):
        lim = np.where(g > 0, g * (1.0 - tol), -np.inf)
        lim_fp = np.clip(np.floor(lim * fmt.DPP), -32768, 32767).astype(np.int32)[:, None]
        hi_fp = np.clip(np.ceil(np.where(g > 0, g * (1.0 + tol), -np.inf) * fmt.DPP),
                        -32768, 32767).astype(np.int32)[:, None]
        d32 = disp.astype(np.int32)
        on_floor = (disp > 0) & (d32 >= lim_fp) & (d32 <= hi_fp)
        for mask, tag in (((disp > 0) & (d32 < lim_fp), 0), (on_floor, 1)):
            r, cc = np.nonzero(mask)
            pf, pl = frame.plane_points(r, cc)
            keep = np.isfinite(pf) & np.isfinite(pl)
            fw.append(pf[keep])
            la.append(pl[keep])
            co.append(np.where(tag == 0, cc[keep], -1))
    if not fw:
        return np.empty(0), np.empty(0), np.empty(0, int)
    return np.concatenate(fw), np.concatenate(la), np.concatenate(co)


def negative_extent(disp: np.ndarray, terrain, calibration, params: VetoParams, near_m: float,
                    *, half_width_m: float = 1.2, bin_m: float = 0.05, gap_m: float = 0.15,
                    max_m: float = 3.0) -> NegativeExtent | None:
    """The footprint of the missing ground that begins ``near_m`` ahead (None when there is
    none to measure: no calibration, no floor, ``near_m`` not finite, or too few points).

    The run is followed in the corridor (``params.corridor_half_width_m``) in ``bin_m`` steps
    of forward distance, each holding at least a tenth of the veto's ``min_pixels`` (scaled to
    the map): a gap of ``gap_m`` ends it. Its sides are the 2nd and 98th percentile of the
    lateral offsets of all missing points (within ``half_width_m``) over the run's length."""
    if calibration is None or not math.isfinite(near_m):
        return None
    fwd, lat, cols = _missing_points(disp, terrain, calibration, params)
    miss = cols >= 0
    k = max(3, params.pixels_for(disp.shape) // 30)
    in_corr = miss & (np.abs(lat) <= params.corridor_half_width_m) & (fwd >= near_m - bin_m) \
        & (fwd <= near_m + max_m)
    if int(in_corr.sum()) < k:
        return None
    n_bins = int(math.ceil((max_m + bin_m) / bin_m))
    idx = np.clip(((fwd[in_corr] - (near_m - bin_m)) / bin_m).astype(int), 0, n_bins - 1)
    counts = np.bincount(idx, minlength=n_bins)
    gap_bins = max(1, int(round(gap_m / bin_m)))
    last, empty = 0, 0
    for b in range(1, n_bins):
        if counts[b] >= k:
            last, empty = b, 0
        else:
            empty += 1
            if empty >= gap_bins:
                break
    far = near_m - bin_m + (last + 1) * bin_m
    run = miss & (fwd >= near_m - bin_m) & (fwd <= far) & (np.abs(lat) <= half_width_m)
    lats = lat[run]
    if lats.size < k:
        return None
    right = float(np.percentile(lats, 99.5))
    left = float(-np.percentile(lats, 0.5))
    width = disp.shape[1]
    edge = max(2, width // 100)
    c_run = cols[run]
    beyond = (~miss) & (np.abs(lat) <= params.corridor_half_width_m) & (fwd > far) \
        & (fwd <= far + 3 * bin_m)
    return NegativeExtent(float(near_m), float(far), left, right,
                          closed=bool(np.count_nonzero(beyond) >= k),
                          open_left=bool(np.count_nonzero(c_run < edge) >= k),
                          open_right=bool(np.count_nonzero(c_run >= width - edge) >= k))


def extent_for_decision(out, pipeline, blocked: bool) -> NegativeExtent | None:
    """The footprint for the decider: measured only on a frame whose negative veto fired while
    the decider could plan a detour (``blocked``), else None (nothing is computed)."""
    from .pipeline import VETO_NEGATIVE

    params = getattr(pipeline, "veto_params", None)
    if not blocked or out is None or params is None or \
            VETO_NEGATIVE not in getattr(out, "vetoes", ()):
        return None
    ext = negative_extent(out.disparity, out.terrain, getattr(pipeline, "calibration", None),
                          params, float(getattr(out, "negative_clear_m", math.nan)))
    far = float(getattr(out, "negative_far_m", math.nan))
    if ext is None or not math.isfinite(far) or far <= ext.near_m:
        return ext
    return dataclasses.replace(ext, far_long_m=far)
