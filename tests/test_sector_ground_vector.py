"""robot/sector_ground.py's walk and pixel measures, computed for all sectors at once, give
bit for bit what the per-sector loops they replaced gave (kept here as the reference: one
sector at a time, ``np.median`` of each bin's candidates, ``np.interp`` per sector) on ray-cast
terrain (flat, slopes, a box, a drop, a hole) and on random point clouds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception import disparity as fmt
from perception.ground_frame import drop_edges
from robot import sector_ground as sg
from robot.view_floor import ViewParams

from test_sector_ground import _cast, _slope


def _walk_reference(r3, h3, k3, p):
    """The per-sector walk as it was written first (one sector, one bin at a time)."""
    bins = int(math.ceil(p.within_m / p.bin_m))
    g = np.zeros((p.sectors, bins))
    slope = math.tan(math.radians(p.max_slope_deg))
    b3 = np.floor(r3 / p.bin_m).astype(np.int64)
    for k in range(p.sectors):
        prev_g, prev_r, contiguous, fitted = 0.0, -p.contact_m, True, False
        for i in range(bins):
            r = (i + 0.5) * p.bin_m
            h = h3[(k3 == k) & (b3 == i)]
            g[k, i] = prev_g
            if h.size < p.fit_pixels:
                contiguous = contiguous and not fitted
                continue
            rise = slope * (r - prev_r)
            up = rise if contiguous else 0.0
            down = rise if contiguous and fitted else \
                min(rise, p.unseen_fall_m) if contiguous else 0.0
            cand = h[(h - prev_g <= up + p.fit_tol_m) & (prev_g - h <= down + p.fit_tol_m)]
            if cand.size < max(p.fit_pixels, p.fit_share * h.size):
                contiguous = False
                continue
            prev_g = float(np.clip(np.median(cand), prev_g - down, prev_g + up))
            prev_r, contiguous, fitted = r, True, True
            g[k, i] = prev_g
    return g


def _meet_reference(ray_drop, height, prof, bin_m):
    nodes = np.r_[0.0, (np.arange(prof.size) + 0.5) * bin_m]
    above = height - ray_drop[:, None] * nodes[None, :] - np.r_[0.0, prof][None, :]
    below = above <= 0
    first = np.argmax(below, axis=1)
    rows = np.arange(len(first))
    hit = below[rows, first] & (first > 0)
    a0, a1 = above[rows, np.maximum(first - 1, 0)], above[rows, first]
    frac = np.where(hit, a0 / np.maximum(a0 - a1, 1e-9), 0.0)
    r = nodes[np.maximum(first - 1, 0)] + frac * bin_m * np.where(first > 1, 1.0, 0.5)
    return np.where(hit, r, np.inf)


def _pixels_reference(disp, mount, edge, vp, p):
    """:func:`robot.sector_ground.local_pixels` as it was written first (a loop over sectors)."""
    s = p.step
    rr, cc = np.mgrid[0:disp.shape[0]:s, 0:disp.shape[1]:s]
    r, cl = rr.ravel(), cc.ravel()
    d = disp[::s, ::s].ravel().astype(np.int32)
    valid = d > 0
    dd = np.where(valid, d, 1).astype(np.float32) / np.float32(fmt.DPP)
    f3, l3, h3 = (a.astype(np.float64) for a in mount.points(r, cl, dd))
    bearing, drop = sg._rays(mount, r, cl)
    k = np.floor((bearing + p.half_rad) / (2 * p.half_rad) * p.sectors).astype(np.int64)
    cam = mount.camera_lateral_m   # the sectors about the left camera, the points rig-centred
    r3 = np.hypot(f3, l3 - cam)
    use = valid & (f3 > 0)
    prof = _walk_reference(r3[use], h3[use], k[use], p)
    inside = (k >= -1) & (k <= p.sectors)   # one sector beyond the outer ones: their profile
    top = np.maximum(prof.max(axis=1), 0.0)[np.clip(k, 0, p.sectors - 1)]
    k = np.where(inside, np.clip(k, 0, p.sectors - 1), -9)
    keep = np.flatnonzero((inside & (drop * p.within_m >= mount.height_m - top)) |
                          (valid & (r3 <= p.within_m + 2 * p.spread_m)))
    r3, h3, f3, l3, k, drop, bearing, valid, r, cl = (
        a[keep] for a in (r3, h3, f3, l3, k, drop, bearing, valid, r, cl))
    meet, g3 = np.full(r.shape, np.inf), np.zeros(r.shape)
    nodes = np.r_[0.0, (np.arange(prof.shape[1]) + 0.5) * p.bin_m]
    for j in range(p.sectors):
        m = np.flatnonzero(k == j)
        m_meet = m[drop[m] * p.within_m >= mount.height_m - max(0.0, float(prof[j].max()))]
        meet[m_meet] = _meet_reference(drop[m_meet], mount.height_m, prof[j], p.bin_m)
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
    ray_f, ray_l = mf * np.cos(bearing), cam - mf * np.sin(bearing)
    haz, m = standing | dropped, missing & fin
    return (ray_f[fin], ray_l[fin], on_floor[fin], ~valid[fin],
            np.r_[ray_f[m], f3[haz]], np.r_[ray_l[m], l3[haz]])


def _box_on_slope(f, lat):
    return _slope(8.0, 0.45)(f, lat) + np.where(
        (f > 0.9) & (f < 1.1) & (lat > 0.05) & (lat < 0.25), 0.2, 0.0)


def _drop_and_hole(f, lat):
    g = _slope(8.0, 0.45)(f, lat)
    g = np.where((f > 0.85) & (lat < -0.05), g - 0.3 - 0.2 * (f - 0.85), g)
    return np.where((f > 0.9) & (f < 1.2) & (lat > 0.15) & (lat < 0.6), g - 0.25, g)


TERRAIN = {
    "flat": lambda f, lat: np.zeros_like(f),
    "rise 12 deg": _slope(12.0, 0.45),
    "rise 30 deg": _slope(30.0, 0.7),
    "fall 10 deg": lambda f, lat: -_slope(10.0, 0.6)(f, lat),
    "box on a slope": _box_on_slope,
    "drop and hole": _drop_and_hole,
    "drop in the blind zone": lambda f, lat: np.where(f > 0.3, -0.12, 0.0),
    "ridge crest": lambda f, lat: 0.12 - 0.25 * np.abs(f - 0.4),
}


@pytest.mark.parametrize("name", sorted(TERRAIN))
def test_pixel_measures_equal_the_per_sector_loops_on_cast_terrain(name):
    from robot.floor_pose import mount_frame
    cal, vp, disp, _ = _cast(TERRAIN[name])
    p = ViewParams()
    mount = mount_frame(cal, vp, disp.shape)
    edge = drop_edges(disp, vp.edge_jump, vp.edge_rows, disp > 0)
    got = sg.local_pixels(disp, mount, edge, vp, p)
    ref = _pixels_reference(disp, mount, edge, vp, p)
    assert len(got) == len(ref)
    for a, b in zip(got, ref):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert np.array_equal(a, b)
    # the premise: the terrain gives the walk something to follow, or refuse, off the plane
    if name != "flat":
        assert ref[2].size > 0


@pytest.mark.parametrize("seed", range(6))
def test_the_walk_equals_the_per_sector_loop_on_random_points(seed):
    rng = np.random.default_rng(seed)
    p = ViewParams(sectors=int(rng.integers(3, 16)), fit_pixels=int(rng.integers(1, 8)))
    n = int(rng.integers(5000, 30000))
    r3 = rng.uniform(-0.1, p.within_m + 0.3, n)
    k3 = rng.integers(-1, p.sectors + 1, n)
    # ground rising and falling by sector, noise, a share of outliers (obstacles, holes)
    h3 = (rng.uniform(-0.2, 0.2, p.sectors + 2)[k3 + 1] * np.maximum(r3 - 0.5, 0)
          + rng.normal(0, rng.uniform(0.002, 0.03), n))
    out = rng.random(n) < rng.uniform(0, 0.4)
    h3[out] += rng.uniform(-0.4, 0.4, out.sum())
    # some bins left empty (a gap: a hole, ground hidden behind a crest)
    gap = rng.uniform(0.5, 1.2)
    keep = ~((r3 > gap) & (r3 < gap + 0.15) & (k3 % 2 == 0))
    r3, h3, k3 = r3[keep], h3[keep], k3[keep]
    got = sg.local_profiles(r3, h3, k3, p, None)
    ref = _walk_reference(r3, h3, k3, p)
    assert np.array_equal(got, ref)
    assert np.abs(ref).max() > 0   # the premise: something was followed off the plane


def test_blind_fill_ramps_only_the_unseen_bins_before_ground_followed_below_the_plane():
    rng = np.random.default_rng(7)
    p = ViewParams(unseen_fall_m=0.06)
    n = 20000
    r3 = rng.uniform(0.5, p.within_m, n)            # nothing seen in the blind zone
    k3 = rng.integers(0, p.sectors, n)
    falls = k3 < p.sectors // 2                      # half the sectors fall away, half rise
    h3 = np.where(falls, -0.05 - 0.1 * (r3 - 0.5), 0.1 * (r3 - 0.5)) + rng.normal(0, 0.003, n)
    plain = sg.local_profiles(r3, h3, k3, p, None)
    from dataclasses import replace
    filled = sg.local_profiles(r3, h3, k3, replace(p, blind_fill=True), None)
    first = int(0.5 / p.bin_m)                       # the first bin with points
    assert np.array_equal(filled[:, first:], plain[:, first:])
    assert np.array_equal(filled[p.sectors // 2:], plain[p.sectors // 2:])   # rising: as before
    assert (plain[:p.sectors // 2, :first] == 0).all()
    centres = (np.arange(first) + 0.5) * p.bin_m
    for k in range(p.sectors // 2):
        g0 = plain[k, first]
        assert g0 < -0.04                            # the premise: the walk followed the fall
        want = g0 * (centres + p.contact_m) / ((first + 0.5) * p.bin_m + p.contact_m)
        assert np.allclose(filled[k, :first], want, rtol=0, atol=1e-12)
