"""The Hough vote for the ground line in a v-disparity image (:func:`_hough`): the cells that
vote, the accumulator over the slopes and bottom-row intercepts a forward-looking camera allows
(square-root weights, the far-envelope penalty), and its strongest peaks."""

from __future__ import annotations

import functools
import math

import numpy as np

from .ground import GroundParams


def _row_weights(vd: np.ndarray, min_count: int) -> np.ndarray:
    # sqrt compresses the counts so a large fronto-parallel obstacle (many pixels in few cells)
    # does not outvote a floor spread over many rows: the Hough then favours the longest line.
    w = np.sqrt(vd, dtype=np.float32)
    w[vd < min_count] = 0
    return w



@functools.lru_cache(maxsize=32)
def _hough_grid(
    s_lo: float, s_hi: float, steps: int, nc: int, margin: int, v_bot: float, h_lo: float, h_hi: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slope samples, per-slope offsets into the flat accumulator, and the cells outside the
    horizon window (``v_h = v_bot - c_bot / s`` not in ``[h_lo, h_hi]``); cached per geometry."""
    # Geometric steps: the same relative precision for a steep near floor and a shallow one.
    slopes = np.geomspace(s_lo, s_hi, steps).astype(np.float32)
    row_base = (np.arange(steps, dtype=np.int32) * (nc + 1))[:, None]
    cvals = np.arange(nc, dtype=np.float32) - margin
    vh = v_bot - cvals[None, :] / slopes[:, None]
    outside = (vh < h_lo) | (vh > h_hi) | (cvals[None, :] < 0)
    for a in (slopes, row_base, outside):
        a.setflags(write=False)
    return slopes, row_base, outside


def _hough(
    vd: np.ndarray, params: GroundParams, s_lo: float, s_hi: float, h_lo: float, h_hi: float,
    n_peaks: int = 1, bins_per_px: int = 1,
) -> list[tuple[float, float, float]]:
    """Strongest lines ``(slope, intercept in bins/rows of vd, votes)`` in the allowed window.

    Slope-intercept accumulator with the intercept taken at the bottom row, so its range is
    the disparity range rather than an unbounded one; votes are the square roots of the cell
    counts; cells are grouped ``row_step`` rows at a time. Three steps: the cells that vote,
    the vote, the peaks.
    """
    vv, bb, ww, rs = _voting_cells(vd, params)
    if vv.size < 3:
        return []
    acc, slopes, cvals, v_bot = _vote(vd.shape[0], vd.shape[1], vv, bb, ww, rs, params,
                                      s_lo, s_hi, h_lo, h_hi, bins_per_px)
    return _peaks(acc, slopes, cvals, v_bot, n_peaks)


def _voting_cells(
    vd: np.ndarray, params: GroundParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The cells that vote: rows summed ``row_step`` at a time, the row's clutter level taken
    off, square-root weights, and only the strongest cells of each summed row. Returns their
    summed-row index, bin, weight, and the rows per summed row."""
    rows, nb = vd.shape
    rs = params.row_step
    nr = rows // rs
    if nr < 4:
        rs, nr = 1, rows
    coarse = vd[: nr * rs].reshape(nr, rs, nb).sum(axis=1)
    if params.noise_floor > 0:
        # Mismatches on weak texture scatter over many cells of a row at similar low counts;
        # subtracting the row's typical occupied-cell count leaves the structures that vote.
        occupied = np.count_nonzero(coarse, axis=1)
        level = coarse.sum(axis=1) / np.maximum(occupied, 1)
        coarse = np.maximum(coarse - (params.noise_floor * level)[:, None], 0)
    w = _row_weights(coarse, params.min_cell_count)
    # Only each row group's strongest cells vote: the floor is among them wherever it is
    # visible, and isolated mismatches (most of a noisy map's cells) cost nothing.
    k = min(params.votes_per_row, nb)
    if k < nb:
        top = np.argpartition(w, nb - k, axis=1)[:, nb - k:]
        vv = np.repeat(np.arange(nr), k)
        bb = top.ravel()
        ww = w[vv, bb]
        keep = ww > 0
        vv, bb, ww = vv[keep], bb[keep], ww[keep]
    else:
        vv, bb = np.nonzero(w)
        ww = w[vv, bb]
    return vv, bb, ww, rs


def _vote(
    rows: int, nb: int, vv: np.ndarray, bb: np.ndarray, ww: np.ndarray, rs: int,
    params: GroundParams, s_lo: float, s_hi: float, h_lo: float, h_hi: float, bins_per_px: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The accumulator ``(slopes, bottom-row intercepts)``: the cells' votes, smoothed over
    neighbouring intercepts, less the far-envelope penalty, zero outside the horizon window.
    Returns it with its slope samples, intercept values and the bottom row."""
    # Row of each coarse cell in full-resolution coordinates (centre of its group).
    vfull = vv.astype(np.float32) * rs + (rs - 1) / 2.0
    v_bot = float(rows - 1)
    margin = 2
    # A near floor can leave the disparity range before the bottom row: its line then reaches
    # the bottom row beyond the last bin, so the intercept axis extends to twice the range.
    nc = 2 * nb + 2 * margin
    slopes, row_base, outside = _hough_grid(s_lo, s_hi, params.slope_steps, nc, margin, v_bot, h_lo, h_hi)
    wflat = np.broadcast_to(ww.astype(np.float64), (slopes.size, ww.size)).ravel()
    # c_bot = b + s * (v_bot - v): the line's bin at the bottom row. Votes that fall off the
    # axis go to one spare column per slope (index nc), so no boolean indexing is needed.
    cb = bb.astype(np.float32)[None, :] + slopes[:, None] * (v_bot - vfull)[None, :]
    ci = np.rint(cb).astype(np.int32)
    ci += margin
    np.clip(ci, -1, nc, out=ci)
    ci[ci < 0] = nc
    ci += row_base
    raw = np.bincount(ci.ravel(), weights=wflat, minlength=slopes.size * (nc + 1))
    raw = raw.reshape(slopes.size, nc + 1)[:, :nc]
    # Smooth over neighbouring intercepts so a line between two bins is not split.
    acc = raw.copy()
    acc[:, 1:-1] += 0.5 * (raw[:, :-2] + raw[:, 2:])
    if params.below_penalty > 0:
        # Far-envelope term: a cell lies beyond (farther than) every line whose bottom-row bin
        # exceeds its own by more than the tolerance, so the weight a line sees "through" the
        # floor is a running sum of the same votes along the intercept axis, shifted by the
        # tolerance. Floors are the far envelope of what stands on them; a shallow line
        # threaded through walls and furniture has the real floor beyond it.
        shift = int(math.floor(params.inlier_tolerance_px * bins_per_px + 0.5)) + 1
        if shift < nc:
            beyond = np.cumsum(raw, axis=1)
            acc[:, shift:] -= params.below_penalty * 2.0 * beyond[:, : nc - shift]
    acc[outside] = 0
    cvals = np.arange(nc, dtype=np.float32) - margin
    return acc, slopes, cvals, v_bot


def _peaks(acc: np.ndarray, slopes: np.ndarray, cvals: np.ndarray, v_bot: float,
           n_peaks: int) -> list[tuple[float, float, float]]:
    """The strongest few peaks of ``acc``, each clearing its neighbourhood (in place): the
    largest one is not always the floor (a wall seen by a pitched camera is a line too), the
    caller decides."""
    peaks: list[tuple[float, float, float]] = []
    ds = max(1, slopes.size // 16)
    for _ in range(n_peaks):
        k, j = np.unravel_index(int(np.argmax(acc)), acc.shape)
        votes = float(acc[k, j])
        if votes <= 0 or (peaks and votes < 0.2 * peaks[0][2]):
            break
        s = float(slopes[k])
        peaks.append((s, float(cvals[j]) - s * v_bot, votes))
        acc[max(0, k - ds): k + ds + 1, max(0, j - 3): j + 4] = 0
    return peaks
