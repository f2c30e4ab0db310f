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


def local_profiles(r3: np.ndarray, h3: np.ndarray, k3: np.ndarray, p, vp) -> np.ndarray:
    """Ground height (m, above the wheels' plane) at the bin centres ``(i + 0.5) * bin_m``
    of each of ``p.sectors`` sectors (``sectors x bins``), from points at ground range ``r3``,
    height ``h3`` and sector ``k3`` (the module docstring). Long because the walk is one loop
    with its rules side by side."""
    bins = int(math.ceil(p.within_m / p.bin_m))
    g = np.zeros((p.sectors, bins))
    slope = math.tan(math.radians(p.max_slope_deg))
    b3 = np.floor(r3 / p.bin_m).astype(np.int64)
    ok = (k3 >= 0) & (k3 < p.sectors) & (b3 >= 0) & (b3 < bins)
    order = np.lexsort((b3[ok], k3[ok]))
    kk, bb, hh = k3[ok][order], b3[ok][order], h3[ok][order]
    key = kk * bins + bb
    starts = np.searchsorted(key, np.arange(p.sectors * bins))
    ends = np.searchsorted(key, np.arange(p.sectors * bins), side="right")
    for k in range(p.sectors):
        # the wheels' plane holds up to the front caster (``contact_m`` behind the camera's point)
        prev_g, prev_r, contiguous, fitted = 0.0, -p.contact_m, True, False
        for i in range(bins):
            r = (i + 0.5) * p.bin_m
            s, e = starts[k * bins + i], ends[k * bins + i]
            g[k, i] = prev_g
            if e - s < p.fit_pixels:
                contiguous = contiguous and not fitted   # the blind zone before the first
                continue
            h = hh[s:e]
            # rising: a slope from the last ground followed (or from the caster through the
            # blind zone: ground rising unseen stands, it is no missing ground); falling: from
            # ground followed up to the bin before, else ``unseen_fall_m`` at most
            rise = slope * (r - prev_r)
            up = rise if contiguous else 0.0
            down = rise if contiguous and fitted else \
                min(rise, p.unseen_fall_m) if contiguous else 0.0
            cand = h[(h - prev_g <= up + p.fit_tol_m) & (prev_g - h <= down + p.fit_tol_m)]
            if cand.size < max(p.fit_pixels, p.fit_share * (e - s)):
                contiguous = False
                continue
            prev_g = float(np.clip(np.median(cand), prev_g - down, prev_g + up))
            prev_r, contiguous, fitted = r, True, True
            g[k, i] = prev_g
    return g


def _meet(ray_drop: np.ndarray, height: float, prof: np.ndarray, bin_m: float) -> np.ndarray:
    """Ground range where rays (drop per metre ``ray_drop``, from ``height``) first meet the
    profile ``prof`` (heights at the bin centres, 0 at range 0); inf where they never do."""
    nodes = np.r_[0.0, (np.arange(prof.size) + 0.5) * bin_m]
    gp = np.r_[0.0, prof]
    above = height - ray_drop[:, None] * nodes[None, :] - gp[None, :]
    below = above <= 0
    first = np.argmax(below, axis=1)
    hit = below[np.arange(len(first)), first] & (first > 0)
    a0 = above[np.arange(len(first)), np.maximum(first - 1, 0)]
    a1 = above[np.arange(len(first)), first]
    frac = np.where(hit, a0 / np.maximum(a0 - a1, 1e-9), 0.0)
    r = nodes[np.maximum(first - 1, 0)] + frac * bin_m * np.where(first > 1, 1.0, 0.5)
    return np.where(hit, r, np.inf)


def local_pixels(disp: np.ndarray, mount: GroundFrame, edge: np.ndarray, vp, p):
    """:func:`robot.view_floor._pixels`'s six arrays against the per-sector profiles (module
    docstring) instead of a floor plane: ``mount`` the wheels' plane, ``edge`` the drop-edge
    mask (full size). Long because it is one pass over the pixels, measure by measure."""
    s = p.step
    rr, cc = np.mgrid[0:disp.shape[0]:s, 0:disp.shape[1]:s]
    r, cl = rr.ravel(), cc.ravel()
    d = disp[::s, ::s].ravel().astype(np.int32)
    valid = d > 0
    dd = np.where(valid, d, 1).astype(np.float32) / np.float32(fmt.DPP)
    f3, l3, h3 = (a.astype(np.float64) for a in mount.points(r, cl, dd))
    bearing, drop = _rays(mount, r, cl)
    k = np.floor((bearing + p.half_rad) / (2 * p.half_rad) * p.sectors).astype(np.int64)
    r3 = np.hypot(f3, l3)
    use = valid & (f3 > 0)
    prof = local_profiles(r3[use], h3[use], k[use], p, vp)
    # only the pixels that can say something within ``within_m``: a ray that meets its
    # sector's profile there, or a 3-D point near enough to cut it (as a disc of ``spread_m``,
    # the nearest within ``spread_m`` of the ``min_pixels``-th: view_floor's cut)
    inside = (k >= 0) & (k < p.sectors)
    kc = np.clip(k, 0, p.sectors - 1)
    top = np.maximum(prof.max(axis=1), 0.0)[kc]
    keep = np.flatnonzero((inside & (drop * p.within_m >= mount.height_m - top)) |
                          (valid & (r3 <= p.within_m + 2 * p.spread_m)))
    r3, h3, f3, l3, k, drop, bearing, valid, r, cl = (
        a[keep] for a in (r3, h3, f3, l3, k, drop, bearing, valid, r, cl))
    meet = np.full(r.shape, np.inf)
    g3 = np.zeros(r.shape)
    nodes = np.r_[0.0, (np.arange(prof.shape[1]) + 0.5) * p.bin_m]
    order = np.argsort(k, kind="stable")
    bounds = np.searchsorted(k[order], np.arange(p.sectors + 1))
    for j in range(p.sectors):
        m = order[bounds[j]:bounds[j + 1]]
        # a ray that stays above the profile's highest point to ``within_m`` never meets it
        m_meet = m[drop[m] * p.within_m >= mount.height_m - max(0.0, float(prof[j].max()))]
        meet[m_meet] = _meet(drop[m_meet], mount.height_m, prof[j], p.bin_m)
        mv = m[valid[m]]
        g3[mv] = np.interp(r3[mv], nodes, np.r_[0.0, prof[j]])
    rel = h3 - g3
    fin = np.isfinite(meet)
    far = valid & fin & (r3 * (1.0 - vp.floor_tolerance) > meet)
    missing = valid & fin & ((rel < -p.deep_m) | far)
    on_floor = valid & ~missing & (np.abs(rel) <= vp.min_height_m)
    standing = valid & (rel >= vp.min_height_m) & (rel <= vp.max_height_m) & (f3 > 0)
    dropped = valid & edge[r, cl] & (rel < vp.min_height_m) & (f3 > 0)
    mf = np.where(fin, meet, 0.0)
    ray_f, ray_l = mf * np.cos(bearing), -mf * np.sin(bearing)
    haz = standing | dropped
    m = missing & fin
    return (ray_f[fin], ray_l[fin], on_floor[fin], ~valid[fin],
            np.r_[ray_f[m], f3[haz]], np.r_[ray_l[m], l3[haz]])
