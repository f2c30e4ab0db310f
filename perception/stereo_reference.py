"""A slow, pure-integer numpy reference of every stage of :mod:`perception.stereo`.

The fast matcher is built from OpenCV calls chosen for speed; this module restates what each of
them must compute in plain ``int64`` numpy, with every rounding rule written out, so tests can
demand that the fast path equals it bit for bit (``tests/test_stereo_reference.py``). Nothing
here touches a float. It stores the whole cost volume and is meant for small images and tests,
never for the robot.

Rounding rules the fast path relies on (each pinned by a test against OpenCV itself):

- box and Gaussian aggregation passes: ``round(sum / weight)``, halves up (box windows have an
  odd number of taps, so no halves occur; the binomial passes are exact dyadic fractions);
- LoG superposition: ``round((norm * I - gain * LoG) / norm)``, halves to even, saturated to
  0..255, with the LoG response first saturated to int16;
- sub-pixel offset: ``round((c- - c+) * DPP / 2 / (c- + c+ - 2 c0))``, halves to even, 0 where
  the curvature is 0.

The speckle filter (a connected-component flood fill on integers) is OpenCV's
``filterSpeckles`` in both paths.
"""

from __future__ import annotations

from fractions import Fraction

import cv2
import numpy as np

from . import disparity as fmt
from .stereo import (
    AGGREGATIONS,
    BORDER_COST,
    LR_BORDER,
    StereoParams,
    prepare_pair,
)

__all__ = [
    "aggregate",
    "census_hamming",
    "certainty_ok",
    "confidence",
    "cost_volume",
    "div_round_half_even",
    "enhance",
    "lr_check",
    "match",
    "match_volume",
    "scanlines",
    "subpixel_offset",
    "window_costs",
    "winners",
]

I64 = np.int64


def div_round_half_even(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """``num / den`` rounded to the nearest integer, halves to even; 0 where ``den == 0``."""
    num = np.asarray(num, I64)
    den = np.asarray(den, I64)
    sign = np.where(den < 0, -1, 1)
    n, d = num * sign, np.abs(den)
    safe = np.where(d == 0, 1, d)
    a = np.abs(n)
    q, r = a // safe, a % safe
    q = q + ((2 * r > safe) | ((2 * r == safe) & (q % 2 == 1)))
    return np.where(d == 0, 0, np.where(n < 0, -q, q))


def _div_round_half_up(num: np.ndarray, den: int) -> np.ndarray:
    return (np.asarray(num, I64) * 2 + den) // (2 * den)


def _window_sum(a: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Separable integer window sum with replicated borders (weights: 1-D taps)."""
    r = len(weights) // 2
    p = np.pad(a.astype(I64), r, mode="edge")
    h, w = a.shape
    rows = sum(int(wt) * p[:, i: i + w] for i, wt in enumerate(weights))
    return sum(int(wt) * rows[i: i + h, :] for i, wt in enumerate(weights))


def _binomial(k: int) -> np.ndarray:
    b = np.array([1], I64)
    for _ in range(k - 1):
        b = np.convolve(b, [1, 1])
    return b


def _log_kernel_int(size: int) -> tuple[np.ndarray, int]:
    """The 4-neighbour Laplacian of the unnormalised 2-D binomial (integers), and its sum."""
    b = _binomial(size)
    g = np.pad(np.outer(b, b), 2)  # the Laplacian widens the support by one tap each side
    lap = g[:-2, 1:-1] + g[2:, 1:-1] + g[1:-1, :-2] + g[1:-1, 2:] - 4 * g[1:-1, 1:-1]
    return lap, int(b.sum() ** 2)


def enhance(img: np.ndarray, params: StereoParams) -> np.ndarray:
    """``I - gain / norm * LoG(I)``, rounded half to even and saturated to uint8."""
    if params.log_gain == 0:
        return img.copy()
    k, norm = _log_kernel_int(params.prefilter_size)
    r = k.shape[0] // 2
    p = np.pad(img.astype(I64), r, mode="edge")
    h, w = img.shape
    lap = np.zeros((h, w), I64)
    for dy in range(k.shape[0]):
        for dx in range(k.shape[1]):
            if k[dy, dx]:
                lap += int(k[dy, dx]) * p[dy: dy + h, dx: dx + w]
    lap = np.clip(lap, -32768, 32767)
    v = norm * img.astype(I64) - params.log_gain * lap
    return np.clip(div_round_half_even(v, np.full_like(v, norm)), 0, 255).astype(np.uint8)


def _census(img: np.ndarray, radius: int) -> np.ndarray:
    """Census bits of a (2r+1)^2 window, one bit per neighbour (1 where it is darker than the
    centre), as an (h, w, nbits) 0/1 array; borders replicated."""
    p = np.pad(img.astype(I64), radius, mode="edge")
    h, w = img.shape
    bits = []
    for dy in range(2 * radius + 1):
        for dx in range(2 * radius + 1):
            if dy == radius and dx == radius:
                continue
            bits.append((p[dy: dy + h, dx: dx + w] < img).astype(I64))
    return np.stack(bits, axis=-1)


def cost_volume(left_e: np.ndarray, right_e: np.ndarray, params: StereoParams) -> tuple[np.ndarray, np.ndarray]:
    """Per-disparity pixel costs before aggregation: ``(win, mean)``, each (n, h, w) int64.

    ``win`` is the cost the winner search aggregates (``BORDER_COST`` where the match falls
    outside the right image); ``mean`` is the one summed for the mean cost (0 there).
    """
    p = params
    h, w = left_e.shape
    dmax = p.max_disparity
    rpad = np.concatenate([np.repeat(right_e[:, :1], dmax, axis=1), right_e], axis=1).astype(I64)
    win = np.empty((p.disparity_range, h, w), I64)
    for k in range(p.disparity_range):
        d = p.min_disparity + k
        shifted = rpad[:, dmax - d: dmax - d + w]
        ad = np.minimum(np.abs(left_e.astype(I64) - shifted) << p.cost_doublings, 255)
        win[k] = ad
    mean = win.copy()
    for k in range(p.disparity_range):
        d = p.min_disparity + k
        if d > 0:
            mean[k, :, :d] = 0
            win[k, :, :d] = BORDER_COST
    return win, mean


def aggregate(a: np.ndarray, params: StereoParams, top: int) -> np.ndarray:
    """The window passes of the matcher on one 2-D image, each rounded and saturated at ``top``."""
    cur = a.astype(I64)
    for k in AGGREGATIONS[params.aggregation](params.correlation_window_size):
        if k < 0:
            s = _window_sum(cur, np.ones(-k, I64))
            cur = _div_round_half_up(s, k * k)
        else:
            b = _binomial(k)
            cur = _div_round_half_up(_window_sum(cur, b), int(b.sum() ** 2))
        cur = np.minimum(cur, top)
    return cur


def winners(costs: np.ndarray, right: bool = False, min_disparity: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """First index of the smallest cost below ``255`` (else 0) and that cost (else 255), along
    the disparity axis. ``right=True``: right-referenced (right pixel xr sees left xr + d,
    ``d = min_disparity + index``)."""
    n, _, w = costs.shape
    if right:
        c = np.full_like(costs, 255)
        for k in range(n):
            d = min_disparity + k
            if d < w:
                c[k, :, : w - d] = costs[k, :, d:]
        costs = c
    idx = np.argmin(costs, axis=0)
    best = np.take_along_axis(costs, idx[None], axis=0)[0]
    none = best >= 255
    return np.where(none, 0, idx), np.where(none, 255, best)


def certainty_ok(ssum: np.ndarray, best: np.ndarray, params: StereoParams) -> np.ndarray:
    """``(mean - c0) / c0 >= t`` and ``mean > c0`` as integers, with ``mean = S / n_valid``."""
    p = params
    t = Fraction(p.certainty_threshold).limit_denominator(1000)
    q, r = t.denominator, t.numerator
    w = ssum.shape[1]
    n_valid = np.clip(np.arange(w) - p.min_disparity + 1, 0, p.disparity_range)[None, :].astype(I64)
    S, c0 = ssum.astype(I64), best.astype(I64)
    return (S * q >= (q + r) * n_valid * c0) & (S > n_valid * c0) & (n_valid > 0)


def lr_check(idx: np.ndarray, idx_r: np.ndarray, params: StereoParams) -> np.ndarray:
    """Right-referenced winner at ``x - d*`` within ``lr_tolerance`` (``LR_BORDER`` outside)."""
    p = params
    w = idx.shape[1]
    xs = np.arange(w)[None, :] - idx.astype(I64) - p.min_disparity
    inside = xs >= 0
    if p.lr_tolerance < 0:
        return inside
    back = np.take_along_axis(idx_r.astype(I64), np.clip(xs, 0, w - 1), axis=1)
    back = np.where(inside, back, LR_BORDER)
    return np.abs(idx.astype(I64) - back) <= p.lr_tolerance


def subpixel_offset(cm: np.ndarray, c0: np.ndarray, cp: np.ndarray) -> np.ndarray:
    """Parabola vertex through ``(-1, cm), (0, c0), (1, cp)`` in DPP steps, clipped to +-DPP/2."""
    num = (cm.astype(I64) - cp) * (fmt.DPP // 2)
    den = cm.astype(I64) + cp - 2 * c0.astype(I64)
    return np.clip(div_round_half_even(num, den), -(fmt.DPP // 2), fmt.DPP // 2)


def confidence(ssum: np.ndarray, best: np.ndarray, params: StereoParams) -> np.ndarray:
    """Certainty ratio ``(mean - c0) / c0`` as uint8: ``min(255, floor(64 * ratio))`` (so 64 =
    a ratio of 1, the paper's 0.30 is 19), 255 where ``c0 == 0`` and the mean is above it,
    0 where the mean is not above ``c0``."""
    p = params
    w = ssum.shape[1]
    n_valid = np.clip(np.arange(w) - p.min_disparity + 1, 0, p.disparity_range)[None, :].astype(I64)
    S, c0 = ssum.astype(I64), best.astype(I64)
    diff = S - n_valid * c0
    den = n_valid * c0
    ratio = np.where(den > 0, (64 * np.maximum(diff, 0)) // np.maximum(den, 1), 255)
    ratio = np.where(diff > 0, ratio, 0)
    return np.minimum(ratio, 255).astype(np.uint8)


def match(left: np.ndarray, right: np.ndarray, params: StereoParams | None = None,
          *, with_confidence: bool = False):
    """The whole matcher, stage by stage, on the stored cost volume (slow; tests only)."""
    p = params or StereoParams()
    if p.uses_volume:
        return match_volume(left, right, p, with_confidence=with_confidence)
    left, right = prepare_pair(left, right, p)
    le, re = enhance(left, p), enhance(right, p)
    win, mean = cost_volume(le, re, p)
    agg = np.stack([aggregate(c, p, 255) for c in win])
    ssum = aggregate(mean.sum(axis=0), p, 65535)
    idx, best = winners(agg)
    idx_r, _ = winners(agg, right=True, min_disparity=p.min_disparity)
    n = p.disparity_range
    ok = certainty_ok(ssum, best, p) & lr_check(idx, idx_r, p)
    disp = (idx.astype(I64) + p.min_disparity) * fmt.DPP
    if p.subpixel:
        cm = np.take_along_axis(agg, np.clip(idx - 1, 0, n - 1)[None], axis=0)[0]
        cp = np.take_along_axis(agg, np.clip(idx + 1, 0, n - 1)[None], axis=0)[0]
        off = subpixel_offset(cm, best, cp)
        disp = disp + np.where((idx == 0) | (idx == n - 1), 0, off)
    out = np.where(ok, disp, fmt.INVALID).astype(fmt.DTYPE)
    if p.speckle_size > 0:
        cv2.filterSpeckles(out, fmt.INVALID, p.speckle_size, p.speckle_range * fmt.DPP)
    if with_confidence:
        return out, confidence(ssum, best, p)
    return out


# -- the cost-volume path (census cost, scanline aggregation, uniqueness) ----------------------


def census_hamming(left: np.ndarray, right: np.ndarray, params: StereoParams) -> np.ndarray:
    """Per-candidate Hamming distance of census codes, (n, h, w) int64; ``census_bits`` where
    the match falls outside the right image."""
    p = params
    h, w = left.shape
    cl, cr = _census(left, p.census_radius), _census(right, p.census_radius)
    out = np.empty((p.disparity_range, h, w), I64)
    for k in range(p.disparity_range):
        d = p.min_disparity + k
        ham = np.full((h, w), p.census_bits, I64)
        if d < w:
            ham[:, d:] = (cl[:, d:] != cr[:, : w - d]).sum(axis=-1)
        out[k] = ham
    return out


def window_costs(left: np.ndarray, right: np.ndarray, params: StereoParams) -> np.ndarray:
    """Window costs of the cost-volume path, (n, h, w): census Hamming distances summed over
    the window (unnormalised), or the paper's aggregated truncated differences."""
    p = params
    if p.cost == "census":
        ham = census_hamming(left, right, p)
        ones = np.ones(p.correlation_window_size, I64)
        return np.stack([_window_sum(c, ones) for c in ham])
    win, _ = cost_volume(enhance(left, p), enhance(right, p), p)
    return np.stack([aggregate(c, p, 255) for c in win])


def scanlines(vol: np.ndarray, params: StereoParams) -> np.ndarray:
    """Sum of Hirschmueller's recursion along the vertical (and, with 4 paths, horizontal)
    scanlines, each path starting from the plain costs at the image edge."""
    p = params
    p1, p2 = p.scanline_p1, p.scanline_p2

    def path(v: np.ndarray) -> np.ndarray:  # v: (steps, n, m), recursion along axis 0
        out = np.empty_like(v)
        out[0] = v[0]
        for i in range(1, v.shape[0]):
            prev = out[i - 1]
            mn = prev.min(axis=0, keepdims=True)
            up = np.full_like(prev, np.iinfo(I64).max // 4)
            dn = up.copy()
            up[1:] = prev[:-1] + p1
            dn[:-1] = prev[1:] + p1
            out[i] = v[i] + np.minimum(np.minimum(prev, mn + p2), np.minimum(up, dn)) - mn
        return out

    by_rows = vol.transpose(1, 0, 2)  # (h, n, w)
    total = path(by_rows) + path(by_rows[::-1])[::-1]
    total = total.transpose(1, 0, 2)
    if p.scanline_paths == 4:
        by_cols = vol.transpose(2, 0, 1)  # (w, n, h)
        horiz = path(by_cols) + path(by_cols[::-1])[::-1]
        total = total + horiz.transpose(1, 2, 0)
    return total


def match_volume(left: np.ndarray, right: np.ndarray, params: StereoParams,
                 *, with_confidence: bool = False):
    """The cost-volume path, stage by stage (slow; tests only)."""
    p = params
    left, right = prepare_pair(left, right, p)
    n, dmin = p.disparity_range, p.min_disparity
    vol = window_costs(left, right, p)
    if p.scanline_paths:
        vol = scanlines(vol, p)
    assert vol.max() < 32767, "the fast path keeps these costs in int16"
    idx = np.argmin(vol, axis=0)
    best = np.take_along_axis(vol, idx[None], axis=0)[0]
    h, w = idx.shape
    right_ref = np.full_like(vol, np.iinfo(I64).max)
    for k in range(n):
        d = dmin + k
        if d < w:
            right_ref[k, :, : w - d] = vol[k, :, d:]
    idx_r = np.argmin(right_ref, axis=0)
    ok = np.ones((h, w), bool)
    if p.uniqueness_ratio:
        far = np.abs(np.arange(n)[:, None, None] - idx[None]) > 1
        second = np.where(far, vol, 32767).min(axis=0)
        ok &= second * 100 >= best * (100 + p.uniqueness_ratio)
    total = vol.sum(axis=0)
    t = Fraction(p.certainty_threshold).limit_denominator(1000)
    q, r = t.denominator, t.numerator
    ok &= (total * q >= (q + r) * n * best) & (total > n * best)
    ok &= lr_check(idx, idx_r, p)
    disp = (idx + dmin) * fmt.DPP
    if p.subpixel:
        cm = np.take_along_axis(vol, np.clip(idx - 1, 0, n - 1)[None], axis=0)[0]
        cp = np.take_along_axis(vol, np.clip(idx + 1, 0, n - 1)[None], axis=0)[0]
        disp = disp + np.where((idx == 0) | (idx == n - 1), 0, subpixel_offset(cm, best, cp))
    out = np.where(ok, disp, fmt.INVALID).astype(fmt.DTYPE)
    if p.speckle_size > 0:
        cv2.filterSpeckles(out, fmt.INVALID, p.speckle_size, p.speckle_range * fmt.DPP)
    if with_confidence:
        S, c0n = total, best * n
        ratio = np.where(c0n > 0, (64 * np.maximum(S - c0n, 0)) // np.maximum(c0n, 1), 255)
        conf = np.minimum(np.where(S > c0n, ratio, 0), 255).astype(np.uint8)
        return out, conf
    return out
