"""The floor one frame saw across its whole view, per bearing sector, for the motion guard.

The vetoes of :mod:`robot.pipeline` measure missing ground and obstacles in the corridor only
(``|lateral| <= corridor_half_width_m``); a turn in place sweeps ground beside it, and the
motion guard (:meth:`robot.motion_guard.MotionGuard.saw_view`) trusts floor a frame saw there.
:func:`view_floor` gives it ``(lo, ranges)``: ``lo`` where the view's floor begins (forward
from the point below the camera: the blind zone's end plus a margin, as the corridor's
``Sighting.clear``), and for each of ``sectors`` bearing sectors across ``half_rad`` either side
of the heading, right to left, how far (m, from that point) the floor is vouched for:

- up to the nearest missing ground (pixels seen farther than the floor piece of their row by
  ``floor_tolerance``, placed where their ray meets it, as the veto places them; measured
  against the robot's own floor as well when the pipeline checks both), drop edge's near side
  or obstacle (``min_height_m`` .. ``max_height_m`` above the floor, at its 3-D point) in the
  sector or within ``spread_m`` of it (once ``min_pixels`` show it, the nearest within
  ``spread_m`` of the ``min_pixels``-th: fewer are speckle); and the nearest pixels
  with no disparity (placed where their ray meets the floor: not seen), the same way but in
  the sector only;
- no farther than the floor was seen: walking out in ``bin_m`` steps, each step of each of
  ``sub`` sub-sectors must show at least ``seen_share`` of the pixels whose rays meet the floor
  there with a disparity at floor level (within ``min_height_m``); no disparity is not seen, nor is
  something standing in front of it. Only image rows a floor piece vouches for count
  (:meth:`robot.floor_pose.Floor.row_disparities`);
- no farther than the whole sector (its edges and middle) lies inside the image, nor than
  ``within_m``; 0 when that leaves nothing of the sector past ``lo``.

The same per-pixel geometry as the vetoes (the :class:`~robot.floor_pose.Floor` they measure
against, chosen by :func:`~robot.floor_pose.choose_floor`). Pixels are taken every ``step``-th
row and column (``min_pixels`` scaled to them). None without a calibration, a ground line or a floor.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from perception import disparity as fmt
from perception.ground_frame import GroundFrame, drop_edges, ground_frame

from .floor_pose import Floor, choose_floor, floor_disparity, mount_frame, nearest_visible_ground_m
from .sector_ground import local_pixels


@dataclass(frozen=True)
class ViewParams:
    """Sectors and thresholds of :func:`view_floor` (metres, radians, pixels at 640x400)."""

    sectors: int = 12
    half_rad: float = math.radians(36.0)   # the guard's ``view_half_rad``; the rig's 72 deg view
    bin_m: float = 0.05
    within_m: float = 1.5                  # as the corridor's ``MemoryParams.clear_within_m``
    margin_m: float = 0.02                 # past the blind zone, as ``clear_margin_m``
    min_pixels: int = 20
    seen_share: float = 0.5
    step: int = 2
    #: a pixel whose 3-D point lies this far below its floor piece is missing ground too (a
    #: hole's far wall seen within ``floor_tolerance`` of the floor's disparity)
    deep_m: float = 0.06
    #: each missing-ground, edge or obstacle pixel stands for a disc this wide: the matcher
    #: carries the floor's disparity some 30 px into a hole's side along the image rows
    #: (about 7 cm at 1 m), and a sector's edge is no wall
    spread_m: float = 0.1
    #: the floor must be seen in each of this many sub-sectors of a sector (2 degrees wide):
    #: an unseen patch at a sector's edge would pass the share over the whole sector
    sub: int = 3
    #: measure against a per-sector local ground fit (robot/sector_ground.py) instead of the
    #: chosen floor plane: the ground followed out from the wheels' plane at most
    #: ``max_slope_deg`` per metre (the worlds' drivable slopes), ``fit_tol_m`` of noise
    local_fit: bool = True
    max_slope_deg: float = 15.0
    fit_tol_m: float = 0.03
    #: a range bin follows the ground with at least this many sampled pixels within the slope,
    #: and this share of the bin's
    fit_pixels: int = 5
    fit_share: float = 0.3
    #: the front caster, behind the camera's point: the wheels' plane holds there
    contact_m: float = 0.05
    #: the most the fit's ground may fall unseen (through the blind zone, to the first range
    #: bin it follows): with ``fit_tol_m`` the plane's ``deep_m``; a deeper fall unseen may be
    #: a drop's edge
    unseen_fall_m: float = 0.03
    #: the blind zone falls linearly from the caster to a sector's first followed ground
    #: below the wheels' plane (off: it holds at the plane up to that bin)
    blind_fill: bool = False


def _sector(fwd: np.ndarray, lat: np.ndarray, p: ViewParams) -> np.ndarray:
    """Sector index (0 = rightmost; -1 or ``sectors`` outside) of points ``(forward, lateral
    + = right)``."""
    bearing = np.arctan2(-lat, fwd)   # + = left, as the guard's
    return np.floor((bearing + p.half_rad) / (2 * p.half_rad) * p.sectors).astype(np.int64)


def _cut(r: np.ndarray, need: int, within: float) -> float:
    """Where ``need`` or more of the distances ``r`` say something begins: the nearest of
    those at most ``within`` short of the ``need``-th nearest (inf: too few). Fewer nearer
    are speckle; the ``need``-th alone would end a patch's sector past its near side."""
    if r.size < need:
        return math.inf
    kth = float(np.partition(r, need - 1)[need - 1])
    return float(r[r >= kth - within].min())


def _in_image_m(frame: GroundFrame, shape: tuple[int, int], lo: float, p: ViewParams
                ) -> np.ndarray:
    """Per sector, the radial distance up to which the sector (7 bearings across it) stays in
    the image, on ``frame``'s plane (forward >= ``lo`` only)."""
    c = frame.calibration
    rows, cols = shape
    edges = np.linspace(-p.half_rad, p.half_rad, p.sectors + 1)
    r = np.arange(p.bin_m, p.within_m + p.bin_m / 2, p.bin_m)
    cp, sp = math.cos(frame.pitch_rad), math.sin(frame.pitch_rad)
    out = np.full(p.sectors, p.within_m)
    for k in range(p.sectors):
        b = np.linspace(edges[k], edges[k + 1], 7)
        fwd, lat = r[:, None] * np.cos(b)[None, :], -r[:, None] * np.sin(b)[None, :]
        z = fwd * cp + frame.height_m * sp
        y = -fwd * sp + frame.height_m * cp
        with np.errstate(divide="ignore", invalid="ignore"):
            # lat is rig-centred: the column is the left camera's, half a baseline left of it
            u, v = c.cx + c.f * (lat - frame.camera_lateral_m) / z, c.cy + c.f * y / z
        inside = (z > 0) & (u >= 0) & (u <= cols - 1) & (v >= 0) & (v <= rows - 1)
        bad = ~(inside | (fwd < lo)).all(axis=1)
        if bad.any():
            out[k] = r[int(np.argmax(bad))] - p.bin_m
    return out


def _pixels(disp: np.ndarray, floor: Floor, also: GroundFrame | None, vp, p: ViewParams):
    """Sampled pixels of the vouched rows: ``(ray_fwd, ray_lat, seen_floor, no_disparity,
    hazard_fwd, hazard_lat)`` -- where every pixel's ray meets its floor piece, whether it sees
    floor there or has no disparity, and the missing-ground, drop-edge and obstacle points."""
    rows = disp.shape[0]
    s = p.step
    sub = disp[::s, ::s]
    rr, cc = np.mgrid[0:disp.shape[0]:s, 0:disp.shape[1]:s]
    c = floor.near.calibration
    near_fp = int(c.f * c.baseline / (2.0 * p.within_m + 0.5) * fmt.DPP)
    edge = drop_edges(disp, vp.edge_jump, vp.edge_rows, disp > near_fp)[::s, ::s]
    g_also = floor_disparity(also, rows) if also is not None else None
    ray_f, ray_l, seen, blind, haz_f, haz_l = [], [], [], [], [], []
    for i, frame, g in floor.row_disparities(rows):
        gs = g[::s]
        if g_also is not None and i == 0:
            gs = np.maximum(gs, np.where(gs > 0, g_also[::s], 0.0))
        ok = np.flatnonzero(gs > 0)
        r, cl = rr[ok], cc[ok]
        d = sub[ok].astype(np.int32)
        lim = np.floor(gs[ok] * (1.0 - vp.floor_tolerance) * fmt.DPP)[:, None]
        pf, pl = frame.plane_points(r.ravel(), cl.ravel())
        valid = (d > 0).ravel()
        dd = np.where(valid, d.ravel(), 1).astype(np.float32) / np.float32(fmt.DPP)
        f3, l3, h3 = frame.points(r.ravel(), cl.ravel(), dd)
        missing = valid & ((d < lim).ravel() | (h3 < -p.deep_m))
        on_floor = valid & ~missing & (np.abs(h3) <= vp.min_height_m)
        standing = valid & (h3 >= vp.min_height_m) & (h3 <= vp.max_height_m) & (f3 > 0)
        drop = valid & edge[ok].ravel() & (h3 < vp.min_height_m) & (f3 > 0)
        fin = np.isfinite(pf)
        ray_f.append(pf[fin])
        ray_l.append(pl[fin])
        seen.append(on_floor[fin])
        blind.append(~valid[fin])
        m = missing & fin
        haz_f += [pf[m], f3[standing | drop]]
        haz_l += [pl[m], l3[standing | drop]]
    cat = np.concatenate
    if not ray_f:
        return (np.zeros(0),) * 2 + (np.zeros(0, bool),) * 2 + (np.zeros(0),) * 2
    return cat(ray_f), cat(ray_l), cat(seen), cat(blind), cat(haz_f), cat(haz_l)


def view_floor(disp: np.ndarray, ground, calibration, vp, params: ViewParams = ViewParams()
               ) -> tuple[float, np.ndarray] | None:
    """``(lo, ranges)`` of one frame (module docstring): ``disp`` the fixed-point disparity,
    ``ground`` the terrain stage's ground line, ``vp`` the pipeline's ``VetoParams``."""
    p = params
    if calibration is None or not ground:
        return None   # no ground line: no floor this frame vouches for
    fitted = ground_frame(ground, calibration, disp.shape)
    mount = mount_frame(calibration, vp, disp.shape)
    floor, also_mount = choose_floor(fitted, mount, vp)
    if floor is None:
        return None
    lo = nearest_visible_ground_m(floor.near, disp.shape[0]) + p.margin_m
    if p.local_fit and mount is not None:
        c = mount.calibration
        near_fp = int(c.f * c.baseline / (2.0 * p.within_m + 0.5) * fmt.DPP)
        edge = drop_edges(disp, vp.edge_jump, vp.edge_rows, disp > near_fp)
        rf, rl, seen, blind, hf, hl = local_pixels(disp, mount, edge, vp, p)
    else:
        rf, rl, seen, blind, hf, hl = _pixels(disp, floor, mount if also_mount else None, vp, p)
    k, bins = p.sectors, int(math.ceil(p.within_m / p.bin_m))
    ranges = np.minimum(_in_image_m(floor.near, disp.shape, lo, p), p.within_m)
    # nearest hazards per sector (the min_pixels-th, counted at full resolution)
    need = max(2, int(round(p.min_pixels * disp.size / (640 * 400) / p.step ** 2)))
    # each hazard pixel as a disc of ``spread_m``: it cuts every sector the disc reaches
    hr = np.hypot(hf, hl)
    hb, ha = np.arctan2(-hl, hf), np.arcsin(np.clip(p.spread_m / np.maximum(hr, 1e-6), 0, 1))
    edges = np.linspace(-p.half_rad, p.half_rad, k + 1)
    for j in range(k):
        rj = (hr - p.spread_m)[(hb + ha >= edges[j]) & (hb - ha <= edges[j + 1])]
        ranges[j] = min(ranges[j], _cut(rj, need, p.spread_m))
    # no disparity is not seen: the nearest such pixels past lo end a sector as missing ground
    unseen = blind & (rf >= lo)
    us, ur = _sector(rf[unseen], rl[unseen], p), np.hypot(rf[unseen], rl[unseen])
    for j in range(k):
        ranges[j] = min(ranges[j], _cut(ur[us == j], need, p.spread_m))
    # how far the floor was seen: every step of every sub-sector from lo on
    n = k * p.sub
    fine = np.floor((np.arctan2(-rl, rf) + p.half_rad) / (2 * p.half_rad) * n).astype(np.int64)
    b = np.floor(np.hypot(rf, rl) / p.bin_m).astype(np.int64)
    keep = (fine >= 0) & (fine < n) & (b >= 0) & (b < bins) & (rf >= lo)
    idx = fine[keep] * bins + b[keep]
    expected = np.bincount(idx, minlength=n * bins).reshape(n, bins)
    got = np.bincount(idx[seen[keep]], minlength=n * bins).reshape(n, bins)
    cuts = np.linspace(-p.half_rad, p.half_rad, n + 1)
    for j in range(n):
        past = lo / math.cos(max(abs(cuts[j]), abs(cuts[j + 1])))   # all of it past lo
        for i in range(bins):
            if expected[j, i] == 0 and i * p.bin_m < past:
                continue   # this step of the sub-sector lies in the blind zone (or partly)
            if expected[j, i] == 0 or got[j, i] < p.seen_share * expected[j, i]:
                ranges[j // p.sub] = min(ranges[j // p.sub], i * p.bin_m)
                break
    # a range that leaves nothing of its sector past ``lo``: 0, nothing trusted there
    narrow = np.where(edges[:-1] * edges[1:] < 0, 0.0,
                      np.minimum(np.abs(edges[:-1]), np.abs(edges[1:])))
    ranges[ranges * np.cos(narrow) < lo] = 0.0
    return lo, ranges


def with_view_floor(out, pipeline, params: ViewParams = ViewParams()):
    """``out`` (a :class:`robot.pipeline.PerceptionOutput`, or None) with ``view_floor`` set
    from its own disparity and ground line and ``pipeline``'s calibration and veto parameters
    (None: not measurable; left unset when the pipeline has no calibration or veto parameters),
    its cost in ``timings_ms["view_floor"]``. Returns ``out``."""
    if out is None:
        return out
    timings = getattr(out, "timings_ms", None)
    if isinstance(timings, dict) and "view_floor" in timings:
        return out   # already measured for this output (the memory's floor-seen record)
    t0 = time.perf_counter()
    cal, vp = getattr(pipeline, "calibration", None), getattr(pipeline, "veto_params", None)
    terrain = getattr(out, "terrain", None)
    disp = getattr(out, "disparity", None)
    if cal is None or vp is None or terrain is None or disp is None:
        return out   # a pipeline or output without the geometry: the corridor's floor only
    seen = view_floor(disp, terrain.ground, cal, vp, params)
    try:
        out.view_floor = seen
    except AttributeError:   # an output that takes no new field (frozen): as above
        return out
    if isinstance(timings, dict):
        timings["view_floor"] = (time.perf_counter() - t0) * 1e3
    return out
