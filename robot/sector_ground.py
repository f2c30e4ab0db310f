"""A per-sector local ground fit for :mod:`robot.view_floor`: the ground as it rises or falls
along each bearing sector, not one plane for the whole view.

On a ridge neither the robot's own floor nor the fitted ground line follows the ground: the
flank rising ahead stands above the robot's plane (it reads as an obstacle 0.4 m out in every
sector) and the fitted line lies on the field beyond the crest. :func:`local_profiles` walks
out along each sector in ``bin_m`` range bins from the wheels' plane (the mounting's floor,
height 0 up to the blind zone) and follows the median height of the 3-D points in each bin,
rising or falling at most ``max_slope_deg`` per metre walked (a drivable slope); only points
within that slope (plus ``fit_tol_m``) of the ground so far take part, so an obstacle's face
or a drop's lower floor is never followed; ground rising unseen through the blind zone may
be followed from the front caster on, ground falling only from ground seen, but for
``unseen_fall_m`` through the blind zone (a fall there may be a drop's edge). Past a bin with no such points (a gap: a hole, or
ground hidden behind a crest) the ground is followed again only at the height it had
(``fit_tol_m``): the far side of a hole, not a lower floor. :func:`local_pixels` then measures
each pixel against its sector's profile as :func:`robot.view_floor._pixels` measures it
against a plane: where its ray meets the profile, floor if its point lies within
``min_height_m`` of the profile there, standing if it lies ``min_height_m`` .. ``max_height_m``
above it, missing ground if it lies ``deep_m`` below it or was seen farther than its ray
meets the profile by ``floor_tolerance`` (placed where the ray meets it, as the veto places
missing ground). On flat ground the profiles are 0 and the measures are the plane's.
"""

from __future__ import annotations

import math

import numpy as np

from perception import disparity as fmt
from perception.ground_frame import GroundFrame


def _rays(frame: GroundFrame, rows: np.ndarray, cols: np.ndarray):
    """Per pixel: bearing (+ = left), and the ray's drop per metre of ground range in
    ``frame`` (negative: rising above the horizon)."""
    c = frame.calibration
    ry = (rows.astype(np.float64) - c.cy) / c.f
    rx = (cols.astype(np.float64) - c.cx) / c.f
    cp, sp = math.cos(frame.pitch_rad), math.sin(frame.pitch_rad)
    fwd, down = cp - ry * sp, sp + ry * cp
    horiz = np.hypot(fwd, rx)
    return np.arctan2(-rx, fwd), down / horiz


#: the sampled pixels' rays of the last few mountings (they do not change from frame to frame)
_RAYS: dict = {}


def _sampled_rays(mount: GroundFrame, shape: tuple[int, int], p):
    """``(rows, cols, bearing, drop, sector)`` of every ``p.step``-th pixel of an image of
    ``shape`` seen from ``mount`` (:func:`_rays`; sector -1 or ``p.sectors`` outside the
    view), read-only, kept per mounting: the same for every frame."""
    c = mount.calibration

    def make():
        rr, cc = np.mgrid[0:shape[0]:p.step, 0:shape[1]:p.step]
        r, cl = rr.ravel(), cc.ravel()
        bearing, drop = _rays(mount, r, cl)
        k = np.floor((bearing + p.half_rad) / (2 * p.half_rad) * p.sectors).astype(np.int64)
        return (r, cl, bearing, drop, k)

    return _kept(_RAYS, 4, (c.f, c.cx, c.cy, mount.pitch_rad, tuple(shape), p.step, p.sectors,
                            p.half_rad), make)


def _kept(store: dict, most: int, key, make):
    """``store[key]``, made by ``make()`` (a tuple of arrays, then read-only) when missing; the
    store is emptied when it holds ``most`` entries (a few mountings at a time)."""
    got = store.get(key)
    if got is None:
        got = make()
        for a in got:
            a.setflags(write=False)
        if len(store) >= most:
            store.clear()
        store[key] = got
    return got


def local_profiles(r3: np.ndarray, h3: np.ndarray, k3: np.ndarray, p, vp) -> np.ndarray:
    """Ground height (m, above the wheels' plane) at the bin centres ``(i + 0.5) * bin_m``
    of each of ``p.sectors`` sectors (``sectors x bins``), from points at ground range ``r3``,
    height ``h3`` and sector ``k3`` (the module docstring): one step outwards per range bin,
    all sectors at once. Long because the walk's rules stand side by side."""
    n, bins = p.sectors, int(math.ceil(p.within_m / p.bin_m))
    g = np.zeros((n, bins))
    slope = math.tan(math.radians(p.max_slope_deg))
    b3 = np.floor(r3 / p.bin_m).astype(np.int64)
    ok = (k3 >= 0) & (k3 < n) & (b3 >= 0) & (b3 < bins)
    # by bin, then sector, then height: a bin's points of one sector in a row, lowest first
    # (by height, then a stable radix sort by bin and sector: ~4x quicker than a lexsort)
    kk, bb, hh = k3[ok], b3[ok], h3[ok]
    order = np.argsort(hh)
    key = (bb * n + kk).astype(np.int16 if n * bins < 2 ** 15 else np.int64)
    order = order[np.argsort(key[order], kind="stable")]
    kk, bb, hh = kk[order], bb[order], hh[order]
    bounds = np.searchsorted(bb, np.arange(bins + 1))
    # the wheels' plane holds up to the front caster (``contact_m`` behind the camera's point)
    prev_g, prev_r = np.zeros(n), np.full(n, -p.contact_m)
    contiguous, fitted = np.ones(n, bool), np.zeros(n, bool)
    for i in range(bins):
        r = (i + 0.5) * p.bin_m
        k, h = kk[bounds[i]:bounds[i + 1]], hh[bounds[i]:bounds[i + 1]]
        g[:, i] = prev_g
        count = np.bincount(k, minlength=n)
        sparse = count < p.fit_pixels
        contiguous &= ~(sparse & fitted)   # the blind zone before the first
        # rising: a slope from the last ground followed (or from the caster through the
        # blind zone: ground rising unseen stands, it is no missing ground); falling: from
        # ground followed up to the bin before, else ``unseen_fall_m`` at most
        rise = slope * (r - prev_r)
        up = np.where(contiguous, rise, 0.0)
        down = np.where(contiguous & fitted, rise,
                        np.where(contiguous, np.minimum(rise, p.unseen_fall_m), 0.0))
        pg = prev_g[k]
        inside = (h - pg <= up[k] + p.fit_tol_m) & (pg - h <= down[k] + p.fit_tol_m)
        cand = np.flatnonzero(inside)   # each sector's candidates in a row, lowest first
        got = np.bincount(k[cand], minlength=n)
        follow = ~sparse & (got >= np.maximum(p.fit_pixels, p.fit_share * count))
        contiguous &= sparse | follow
        if not follow.any():
            continue
        first = np.searchsorted(k[cand], np.arange(n))
        lo = h[cand[np.minimum(first + (got - 1) // 2, cand.size - 1)]]
        hi = h[cand[np.minimum(first + got // 2, cand.size - 1)]]
        med = (lo + hi) / 2.0   # np.median's: the middle one, or the mean of the middle two
        prev_g = np.where(follow, np.clip(med, prev_g - down, prev_g + up), prev_g)
        if getattr(p, "blind_fill", False):
            # the unseen bins before a sector's first followed ground fall to it linearly
            # from the caster (not left at the wheels' plane: a step there reads as an edge)
            fill = follow & ~fitted & (prev_g < 0)
            ramp = (np.arange(i) + 0.5) * p.bin_m + p.contact_m
            g[fill, :i] = prev_g[fill, None] * ramp[None, :] / (r + p.contact_m)
        prev_r = np.where(follow, r, prev_r)
        fitted |= follow
        contiguous |= follow
        g[:, i] = prev_g
    return g


#: rays per block in :func:`_meet`: its (rays x range nodes) tables stay in the cache (one
#: table for every ray of a frame is ~3x slower)
_BLOCK = 4096


def _meet(ray_drop: np.ndarray, k: np.ndarray, height: float, nodes: np.ndarray, gp: np.ndarray,
          bin_m: float) -> np.ndarray:
    """Ground range where rays (drop per metre ``ray_drop``, from ``height``) first meet their
    sectors' profiles (ray ``i``: ``gp[k[i]]``, the heights at ``nodes``, ``bin_m`` apart from
    the second on, the first 0 at range 0); inf where they never do."""
    out = np.empty(ray_drop.shape)
    for s in range(0, ray_drop.size, _BLOCK):
        drop, g = ray_drop[s:s + _BLOCK], gp[k[s:s + _BLOCK]]
        above = height - drop[:, None] * nodes[None, :] - g
        below = above <= 0
        first = np.argmax(below, axis=1)
        rows = np.arange(len(first))
        hit = below[rows, first] & (first > 0)
        a0 = above[rows, np.maximum(first - 1, 0)]
        a1 = above[rows, first]
        frac = np.where(hit, a0 / np.maximum(a0 - a1, 1e-9), 0.0)
        r = nodes[np.maximum(first - 1, 0)] + frac * bin_m * np.where(first > 1, 1.0, 0.5)
        out[s:s + _BLOCK] = np.where(hit, r, np.inf)
    return out


def _interp(x: np.ndarray, nodes: np.ndarray, gp: np.ndarray, k: np.ndarray) -> np.ndarray:
    """``np.interp(x[i], nodes, gp[k[i]])`` for every ``i`` at once (``x`` >= ``nodes[0]``;
    the last node's value past it), with np.interp's arithmetic."""
    j = np.minimum(np.searchsorted(nodes, x, side="right") - 1, nodes.size - 2)
    y0, y1 = gp[k, j], gp[k, j + 1]
    y = (y1 - y0) / (nodes[j + 1] - nodes[j]) * (x - nodes[j]) + y0
    return np.where(x >= nodes[-1], gp[k, -1], np.where(x == nodes[j], y0, y))


def local_pixels(disp: np.ndarray, mount: GroundFrame, edge: np.ndarray, vp, p):
    """:func:`robot.view_floor._pixels`'s six arrays against the per-sector profiles (module
    docstring) instead of a floor plane: ``mount`` the wheels' plane, ``edge`` the drop-edge
    mask (full size). Long because it is one pass over the pixels, measure by measure."""
    s = p.step
    r, cl, bearing, drop, k = _sampled_rays(mount, disp.shape, p)
    d = disp[::s, ::s].ravel().astype(np.int32)
    valid = d > 0
    dd = np.where(valid, d, 1).astype(np.float32) / np.float32(fmt.DPP)
    f3, l3, h3 = (a.astype(np.float64) for a in mount.points(r, cl, dd))
    # the sectors are the left camera's (the rays' bearings start there), the points rig-centred
    cam = mount.camera_lateral_m
    r3 = np.hypot(f3, l3 - cam)
    use = valid & (f3 > 0)
    prof = local_profiles(r3[use], h3[use], k[use], p, vp)
    # only the pixels that can say something within ``within_m``: a ray that meets its
    # sector's profile there, or a 3-D point near enough to cut it (as a disc of ``spread_m``,
    # the nearest within ``spread_m`` of the ``min_pixels``-th: view_floor's cut)
    # the rays one sector beyond the outer ones meet the outer sector's profile: the view's
    # sectors are about the rig's centre, 3.75 cm right of this camera, so its right-hand
    # sector's near part is seen by rays beyond the camera's own right-hand sector
    inside = (k >= -1) & (k <= p.sectors)
    kc = np.clip(k, 0, p.sectors - 1)
    # a ray that stays above its sector's profile's highest point to ``within_m`` never meets it
    reach = inside & (drop * p.within_m >= mount.height_m - np.maximum(prof.max(axis=1), 0.0)[kc])
    keep = np.flatnonzero(reach | (valid & (r3 <= p.within_m + 2 * p.spread_m)))
    r3, h3, f3, l3, kc, inside, reach, drop, bearing, valid, r, cl = (
        a[keep] for a in (r3, h3, f3, l3, kc, inside, reach, drop, bearing, valid, r, cl))
    # each ray against its own sector's profile, each point at its own sector's height
    meets = np.flatnonzero(reach)
    nodes = np.r_[0.0, (np.arange(prof.shape[1]) + 0.5) * p.bin_m]
    gp = np.c_[np.zeros(p.sectors), prof]
    meet = np.full(r.shape, np.inf)
    meet[meets] = _meet(drop[meets], kc[meets], mount.height_m, nodes, gp, p.bin_m)
    g3 = np.zeros(r.shape)
    mv = np.flatnonzero(inside & valid)
    g3[mv] = _interp(r3[mv], nodes, gp, kc[mv])
    rel = h3 - g3
    fin = np.isfinite(meet)
    far = valid & fin & (r3 * (1.0 - vp.floor_tolerance) > meet)
    missing = valid & fin & ((rel < -p.deep_m) | far)
    on_floor = valid & ~missing & (np.abs(rel) <= vp.min_height_m)
    standing = valid & (rel >= vp.min_height_m) & (rel <= vp.max_height_m) & (f3 > 0)
    dropped = valid & edge[r, cl] & (rel < vp.min_height_m) & (f3 > 0)
    mf = np.where(fin, meet, 0.0)
    ray_f, ray_l = mf * np.cos(bearing), cam - mf * np.sin(bearing)
    haz = standing | dropped
    m = missing & fin
    return (ray_f[fin], ray_l[fin], on_floor[fin], ~valid[fin],
            np.r_[ray_f[m], f3[haz]], np.r_[ray_l[m], l3[haz]])


#: the full-resolution rays of the last few mountings, as ``_RAYS``
_FULL: dict = {}


def _full_rays(mount: GroundFrame, shape: tuple[int, int]):
    """``(bearing, drop, range per metre of camera depth)`` of every pixel seen from
    ``mount`` (row-major), read-only, kept per mounting."""
    c = mount.calibration

    def make():
        rr, cc = np.mgrid[0:shape[0], 0:shape[1]]
        r, cl = rr.ravel(), cc.ravel()
        bearing, drop = _rays(mount, r, cl)
        ry, rx = (r - c.cy) / c.f, (cl - c.cx) / c.f
        cp, sp = math.cos(mount.pitch_rad), math.sin(mount.pitch_rad)
        return (bearing, drop, np.hypot(cp - ry * sp, rx))

    return _kept(_FULL, 2, (c.f, c.cx, c.cy, mount.pitch_rad, tuple(shape)), make)


def corridor_missing(disp: np.ndarray, mount: GroundFrame, spec, p) -> np.ndarray:
    """The model's mount-frame missing-floor distances (``spec.nearest_px`` pixels, scaled
    over ``spec.nearest_range_m`` as :mod:`perception.terrain.features` scales them) measured
    against the sectors' profiles (:func:`local_profiles` with ``p``) instead of the wheels'
    plane: a corridor pixel is missing floor where its disparity lies ``floor_tolerance``
    below the disparity of the point where its ray meets its sector's profile, at that
    point's forward distance. With every profile 0 it is the plane's measure."""
    s = p.step
    r, cl, bearing, drop, k = _sampled_rays(mount, disp.shape, p)
    d = disp[::s, ::s].ravel().astype(np.int32)
    valid = d > 0
    dd = np.where(valid, d, 1).astype(np.float32) / np.float32(fmt.DPP)
    f3, l3, h3 = (a.astype(np.float64) for a in mount.points(r, cl, dd))
    use = valid & (f3 > 0)
    cam = mount.camera_lateral_m    # as in local_pixels: sectors about the left camera
    prof = local_profiles(np.hypot(f3, l3 - cam)[use], h3[use], k[use], p, None)
    bearing, drop, horiz = _full_rays(mount, disp.shape)
    k = np.floor((bearing + p.half_rad) / (2 * p.half_rad) * p.sectors).astype(np.int64)
    kc = np.clip(k, 0, p.sectors - 1)
    lo, hi = spec.nearest_range_m
    # only rays that reach their profile's highest point before the farthest distance measured
    top = np.maximum(prof.max(axis=1), 0.0)[kc]
    dv = disp.ravel()
    sel = np.flatnonzero((k == kc) & (dv > 0) & (drop * (hi + 2 * p.bin_m) >= mount.height_m - top))
    nodes = np.r_[0.0, (np.arange(prof.shape[1]) + 0.5) * p.bin_m]
    meet = _meet(drop[sel], kc[sel], mount.height_m, nodes, np.c_[np.zeros(p.sectors), prof],
                 p.bin_m)
    fin = np.isfinite(meet)
    sel, meet = sel[fin], meet[fin]
    c = mount.calibration
    g = c.f * c.baseline / (meet / horiz[sel]) - c.doffs    # the profile's disparity there
    seen = dv[sel].astype(np.float64) / fmt.DPP
    missing = ((np.abs(cam - meet * np.sin(bearing[sel])) <= spec.corridor_m)
               & (seen < (1 - spec.floor_tolerance) * g))
    fwd = meet[missing] * np.cos(bearing[sel][missing])
    near = [min(float(np.partition(fwd, n - 1)[n - 1]), hi) if fwd.size >= n else hi
            for n in spec.nearest_px]
    return np.clip((np.array(near) - lo) / (hi - lo), 0, 1).astype(np.float32)
