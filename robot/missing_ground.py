"""Where missing ground begins, how far a negative obstacle (hole, drop, stairs down) reaches.

Where it begins (:func:`missing_ground_clearance`, per floor piece :func:`floor_missing_clearance`)
is what the vetoes of :mod:`robot.pipeline` measure (``negative_m``); a detour
that passes a hole along the leg also needs where it ends: :func:`missing_ground_extent` walks
forward from there, in steps of ``params.extent_bin_m``, over the corridor's pixels placed where
they are (their 3-D points, :meth:`~perception.ground_frame.GroundFrame.points`), until the floor
is seen again at its own level (within ``min_height_m``) over two steps in a row. Where they are,
not where their rays meet the floor (the veto's placement): placed on the floor, the top
centimetres of a hole's far wall would end the hole 15 cm early; in 3-D they stand at its edge.
The floor is the robot's own when the mounting is known (the pipeline passes it; a fitted
slope through a staircase's nosings would call its lower steps floor), so ground that rises
or falls away beyond the hole ends it later or not at all: the measure errs long, never short.
A drop whose lower floor runs to the end of the view, or ground the camera does not see, has
no far side in view: ``inf`` (fail safe: no pass can be planned over it).
Also how deep the nearest missing ground lies (:func:`missing_depth_m`): a drop's full depth,
or a crest's rounding just past the veto's tolerance; per lateral strip of the corridor, for
the slope go (:func:`deep_beside`, :func:`rounds_off`).
"""

from __future__ import annotations

import math

import numpy as np

from perception import disparity as fmt
from perception.ground_frame import GroundFrame

from .floor_pose import Floor


def _corridor_bins(disp: np.ndarray, floor: Floor, params, near_m: float, bins: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``(all, floor)`` pixel counts per forward bin from ``near_m``: corridor pixels with a
    disparity, binned by where they are (their 3-D point's forward distance), and those of
    them within ``min_height_m`` of the floor piece of their row. By height, not by the veto's
    relative disparity: a stair's lower steps seen far off in rows whose floor is farther
    still would pass that test as floor; and mismatches floating above count against."""
    total = np.zeros(bins, np.int64)
    on_floor = np.zeros(bins, np.int64)
    step = params.extent_bin_m
    for _, frame, g in floor.row_disparities(disp.shape[0]):
        ok_rows = np.flatnonzero(g > 0)
        sub = disp[ok_rows]
        r, cols = np.nonzero(sub > 0)
        rr = ok_rows[r]
        d = sub[r, cols].astype(np.float32) / np.float32(fmt.DPP)
        fwd, lat, hgt = frame.points(rr, cols, d)
        idx = np.floor((fwd - near_m) / step)
        keep = (np.abs(lat) <= params.corridor_half_width_m) & (idx >= 0) & (idx < bins)
        flat = np.abs(hgt[keep]) <= params.min_height_m
        k = idx[keep].astype(np.int64)
        total += np.bincount(k, minlength=bins)
        on_floor += np.bincount(k[flat], minlength=bins)
    return total, on_floor


def _floor_pixels(shape: tuple[int, int], floor: Floor, params, near_m: float, bins: int
                  ) -> np.ndarray:
    """Pixels per forward bin a whole floor would show in the corridor (every 4th row and
    column counted, times 16): where each pixel's ray meets the near floor plane."""
    r, c = np.mgrid[0:shape[0]:4, 0:shape[1]:4]
    pf, pl = floor.near.plane_points(r.ravel(), c.ravel())
    idx = np.floor((pf - near_m) / params.extent_bin_m)
    keep = (np.isfinite(pf) & (np.abs(pl) <= params.corridor_half_width_m)
            & (idx >= 0) & (idx < bins))
    return 16 * np.bincount(idx[keep].astype(np.int64), minlength=bins)


def missing_ground_extent(disp: np.ndarray, floor: Floor | None, params, near_m: float) -> float:
    """Forward distance (m, along the ground from below the camera, as ``near_m``) where the
    missing ground that begins at ``near_m`` ends: the start of the first two consecutive
    ``extent_bin_m`` steps in the corridor that hold at least ``extent_min_pixels`` pixels
    within ``min_height_m`` of the floor (at 640x400, scaled with the map's area), at least
    ``extent_seen_share`` of the pixels a floor there would show, and at most a share
    ``extent_low_share`` of pixels off it (below: the hole goes on; above: mismatches, or
    something standing there).
    ``inf`` when no such far side is seen within ``extent_range_m`` of ``near_m``; ``nan``
    when there is no missing ground (``near_m`` not finite) or no floor to measure against."""
    if floor is None or not math.isfinite(near_m):
        return float("nan")
    bins = max(2, int(round(params.extent_range_m / params.extent_bin_m)))
    total, on_floor = _corridor_bins(disp, floor, params, near_m, bins)
    min_px = max(4, int(round(params.extent_min_pixels * disp.shape[0] * disp.shape[1]
                              / (640 * 400))))
    # as many floor pixels as a floor there would show, nearly: the region just past a hole's
    # rim that the rim hides holds only a few stray matches, which must not end the hole
    expected = _floor_pixels(disp.shape, floor, params, near_m, bins)
    clear = ((on_floor >= min_px) & (on_floor >= params.extent_seen_share * expected)
             & (total - on_floor <= params.extent_low_share * total))
    # the bin holding near_m itself is the missing ground's own start: the walk begins past it
    run = 0
    for i in range(1, bins):
        run = run + 1 if clear[i] else 0
        if run == 2:
            return near_m + (i - 1) * params.extent_bin_m
    return float("inf")


def _missing_points(disp: np.ndarray, floor: Floor, others: tuple, params
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(placed, lateral, depth)`` of the corridor's missing-ground pixels (see
    :func:`missing_depth_m`)."""
    placed, lateral, depth = [], [], []
    for _, frame, g in floor.row_disparities(disp.shape[0]):
        lim = np.where(g > 0, g * (1.0 - params.floor_tolerance), -np.inf)
        lim_fp = np.clip(np.floor(lim * fmt.DPP), -32768, 32767).astype(np.int32)[:, None]
        r, cols = np.nonzero((disp > 0) & (disp.astype(np.int32) < lim_fp))
        pf, pl = frame.plane_points(r, cols)
        sel = (np.abs(pl) <= params.negative_half_width_m) & np.isfinite(pf)
        r, cols = r[sel], cols[sel]
        d = disp[r, cols].astype(np.float32) / np.float32(fmt.DPP)
        deepest = -frame.points(r, cols, d)[2]
        for other in others:
            deepest = np.maximum(deepest, -other.points(r, cols, d)[2])
        placed.append(pf[sel])
        lateral.append(pl[sel])
        depth.append(deepest)
    if not placed:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    return np.concatenate(placed), np.concatenate(lateral), np.concatenate(depth)


def missing_depth_m(disp: np.ndarray, floor: Floor, others: tuple, params) -> float:
    """How deep the nearest missing ground lies (m, + = below): the ``min_pixels`` nearest
    corridor pixels seen more than ``floor_tolerance`` farther than the floor piece of their
    row (nearest where their ray meets it, as the veto places them), the median of their 3-D
    points' depth below that piece or below any of the planes ``others`` (the robot's own floor),
    whichever is deeper; ``nan`` when there are too few. A drop's lower floor lies its full
    depth down (the mission worlds' shallowest, a stair's riser, 14 cm), while ground that
    rounds off past a crest is missing from just past the tolerance on (8-10 cm, seed 21)."""
    placed_all, _, depth_all = _missing_points(disp, floor, others, params)
    k = params.pixels_for(disp.shape)
    if placed_all.size < k:
        return float("nan")
    return float(np.median(depth_all[np.argpartition(placed_all, k - 1)[:k]]))


def _shallow_strips(disp: np.ndarray, floor: Floor, mount, params, strips: int
                    ) -> tuple[bool, float]:
    """Whether the nearest missing ground is shallow in each of ``strips`` lateral strips of
    the corridor and in its two side margins (``negative_side_margin_m``): the median depth of
    a strip's nearest missing pixels, a ``strips``-th of ``min_pixels``, :func:`missing_depth_m`'s
    depth, below ``crest_depth_m`` (a strip with fewer pixels counts as shallow); and that
    median over the ``min_pixels`` nearest of all (``nan``: too few, and ``False``)."""
    placed, lateral, depth = _missing_points(disp, floor, (mount,), params)
    k = params.pixels_for(disp.shape)
    if placed.size < k:
        return False, float("nan")
    overall = float(np.median(depth[np.argpartition(placed, k - 1)[:k]]))
    # the corridor's strips, and one more each side for the side margin: a hole overlapping
    # the corridor by less than its walls' erosion shows pixels only there
    hw = params.corridor_half_width_m
    inner = np.linspace(-hw, hw, strips + 1)[1:-1]
    strip = np.where(lateral < -hw, -1,
                     np.where(lateral > hw, strips, np.searchsorted(inner, lateral)))
    ks = max(4, k // strips)
    for i in range(-1, strips + 1):
        mine = strip == i
        if np.count_nonzero(mine) >= ks:
            p, dd = placed[mine], depth[mine]
            if not np.median(dd[np.argpartition(p, ks - 1)[:ks]]) < params.crest_depth_m:
                return False, overall
    return overall < params.crest_depth_m, overall


def deep_beside(disp: np.ndarray, floor: Floor, mount, near_m: float, params,
                strips: int = 5) -> bool:
    """Whether the missing ground ``near_m`` ahead, within the drop latch's reach
    (``stop_distance_m + edge_latch_m``), may be a drop's: deep in some lateral strip of the
    corridor (:func:`_shallow_strips`), or not measurable (no mounting). The slope go's tilt
    case is refused then: seed 21's robot, driving down a ridge's flank (fitted floor tilted
    -7 to -11 degrees) along the west edge of its 0.45 m drop, had the drop's corner at one
    side of the corridor under the blind zone (12-30 cm deep in the nearest strips, 7-8 cm
    in the others: the ground rounding off) and fell in on slope-go frames."""
    if not near_m < params.stop_distance_m + params.edge_latch_m:
        return False
    return mount is None or not _shallow_strips(disp, floor, mount, params, strips)[0]


def rounds_off(disp: np.ndarray, floor: Floor, fitted, mount, near_m: float, params,
               strips: int = 5) -> bool:
    """Whether the nearest missing ground (``near_m`` ahead) is the ground rounding off past
    a crest: shallow -- in each of ``strips`` lateral strips of the corridor
    (:func:`_shallow_strips`: a drop's corner in one side of the corridor, beside a crest's
    shallow ground, shows there; seed 21's fall, see :func:`deep_beside`) and over it -- and,
    over the corridor, not lying on the fitted floor: the
    fitted floor there is the robot's own (a ridge seen along its top or from its flank) or
    lies at least ``crest_margin_m`` deeper (the field beyond the crest: the ground goes on
    falling). A drop filling the view fits its lower floor, and its nearest missing ground
    lies on it at the drop's depth, whatever that depth."""
    if fitted is None or mount is None or not math.isfinite(near_m):
        return False
    shallow, overall = _shallow_strips(disp, floor, mount, params, strips)
    if not shallow:
        return False
    tilt, height = fitted.tilt_from(mount)
    fitted_below = -(height + math.tan(tilt) * near_m)
    return abs(fitted_below - overall) >= params.crest_margin_m


def kth_nearest(values: np.ndarray, k: int) -> float:
    """The ``k``-th smallest of ``values`` (``inf`` if fewer): a distance speckle cannot set."""
    if values.size < k:
        return float("inf")
    return float(np.partition(values, k - 1)[k - 1])


def missing_ground_clearance(disp: np.ndarray, floor_disparity: np.ndarray, frame: GroundFrame,
                             params, tolerance: float | None = None,
                             points: list | None = None) -> float:
    """Forward distance to the nearest missing ground in the corridor.

    ``floor_disparity`` is the floor's disparity per image row (pixels; <= 0 above the
    horizon or where the row is not checked). Pixels seen more than ``tolerance`` (relative;
    default ``floor_tolerance``) farther than that floor -- into a hole, over a drop, down
    stairs -- are placed where their ray meets the floor, i.e. where the floor should have been;
    the ``min_pixels``-th nearest of those inside the corridor widened by
    ``negative_side_margin_m`` each side (``inf`` if too few; their
    ``(forward, lateral)`` are appended to ``points`` if given). Relative,
    not the band's +-2 px: near the camera a floor fitted on rough ground is a few pixels off,
    while a hole's bottom is tens of percent farther.
    """
    tol = params.floor_tolerance if tolerance is None else tolerance
    g = np.asarray(floor_disparity, np.float64)
    lim = np.where(g > 0, g * (1.0 - tol), -np.inf)
    lim_fp = np.clip(np.floor(lim * fmt.DPP), -32768, 32767).astype(np.int32)[:, None]
    low = (disp > 0) & (disp.astype(np.int32) < lim_fp)
    rows, cols = np.nonzero(low)
    pf, pl = frame.plane_points(rows, cols)
    sel = (np.abs(pl) <= params.negative_half_width_m) & np.isfinite(pf)
    if points is not None:
        points.append((pf[sel], pl[sel]))
    return kth_nearest(pf[sel], params.pixels_for(disp.shape))


def floor_missing_clearance(disp: np.ndarray, floor: Floor, params,
                            points: list | None = None) -> tuple[float, float]:
    """:func:`missing_ground_clearance` over each piece of ``floor`` on the image rows whose
    central ray meets it: ``(sure_m, ambiguous_m)``, the nearest on a fitted piece and on the
    robot's own floor (the ``near`` piece of a floor that is not ``sure``)."""
    best = [float("inf"), float("inf")]
    for i, frame, g in floor.row_disparities(disp.shape[0]):
        k = 1 if (i == 0 and not floor.sure) else 0
        best[k] = min(best[k], missing_ground_clearance(disp, g, frame, params, points=points))
    return best[0], best[1]
