"""The cost-volume path of :class:`~perception.stereo.StereoMatcher`: census or SAD window
costs for every candidate stored as one volume, Hirschmueller's scanline aggregation over it,
and the winner, uniqueness, certainty, left-right and sub-pixel stages on the volume.

Runs for ``cost="census"`` or ``scanline_paths > 0`` (:attr:`StereoParams.uses_volume`); the
paper's matcher (SAD, window only) never stores a volume (:mod:`.matcher`). The methods are a
base class of the matcher so they share its enhancement, aggregation and thread pool.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from fractions import Fraction

import cv2
import numpy as np

from .. import disparity as fmt
from .integer import _confidence, _div_round_half_even
from .params import BORDER_COST, LR_BORDER


class _VolumePath:
    """The cost-volume stages, mixed into :class:`~perception.stereo.StereoMatcher` (which
    provides ``params``, ``threads``, ``_pool``, ``enhance`` and ``_aggregate``)."""

    def _census(self, img: np.ndarray) -> np.ndarray:
        """Census codes (bit j = neighbour j darker than the centre; borders replicated):
        uint32, or uint64 for the 48 bits of radius 3."""
        r = self.params.census_radius
        pad = cv2.copyMakeBorder(img, r, r, r, r, cv2.BORDER_REPLICATE)
        rows, cols = img.shape
        dt = np.uint32 if self.params.census_bits <= 32 else np.uint64
        code = np.zeros((rows, cols), dt)
        bit = 0
        lt = np.empty((rows, cols), np.uint8)
        for dy in range(2 * r + 1):
            for dx in range(2 * r + 1):
                if dy == r and dx == r:
                    continue
                cv2.compare(pad[dy: dy + rows, dx: dx + cols], img, cv2.CMP_LT, dst=lt)
                code |= (lt & 1).astype(dt) << dt(bit)
                bit += 1
        return code

    def _window_costs(self, left: np.ndarray, right: np.ndarray,
                      transposed: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Window costs C[y, k, x] (int16) of every candidate ``d = min_disparity + k``, and
        with ``transposed`` the same costs as C[x, k, y] (for the horizontal scanlines)."""
        p = self.params
        rows, cols = left.shape
        dmin, n = p.min_disparity, p.disparity_range
        dmax = dmin + n - 1
        vol = np.empty((rows, n, cols), np.int16)
        volt = np.empty((cols, n, rows), np.int16) if transposed else None
        w = p.correlation_window_size
        if p.cost == "census":
            cl = self._census(left)
            cr = np.pad(self._census(right), ((0, 0), (dmax, 0)), mode="edge")
            nbits = p.census_bits
            x = np.empty((rows, cols), cl.dtype)
            ham = np.empty((rows, cols), np.uint8)
            box = np.empty((rows, cols), np.int16)
            for k in range(n):
                d = dmin + k
                np.bitwise_xor(cl, cr[:, dmax - d: dmax - d + cols], out=x)
                np.bitwise_count(x, out=ham)
                if d > 0:
                    ham[:, :d] = nbits  # no partner in the right image: as unlike as can be
                # unnormalised integer window sum (no rounding): <= 48 * 49 < 32768
                cv2.boxFilter(ham, cv2.CV_16S, (w, w), dst=box, normalize=False,
                              borderType=cv2.BORDER_REPLICATE)
                vol[:, k, :] = box
                if volt is not None:
                    volt[:, k, :] = cv2.transpose(box)
        else:
            le, re = self.enhance(left), self.enhance(right)
            rpad = cv2.copyMakeBorder(re, 0, 0, dmax, 0, cv2.BORDER_REPLICATE)
            ad = np.empty((rows, cols), np.uint8)
            agg, tmp = np.empty_like(ad), np.empty_like(ad)
            for k in range(n):
                d = dmin + k
                cv2.absdiff(le, rpad[:, dmax - d: dmax - d + cols], dst=ad)
                for _ in range(p.cost_doublings):
                    cv2.add(ad, ad, dst=ad)
                if d > 0:
                    ad[:, :d] = BORDER_COST
                c = self._aggregate(ad, agg, tmp)
                vol[:, k, :] = c
                if volt is not None:
                    volt[:, k, :] = cv2.transpose(c)
        return vol, volt

    def _sweep(self, v: np.ndarray, reverse: bool, out: np.ndarray, cols: slice = slice(None)) -> None:
        """One direction of Hirschmueller's recursion along axis 0 of ``v`` (steps, n, m), for
        the lines ``cols`` of axis 2, added into ``out``:
        ``L(p, d) = C(p, d) + min(q(d), q(d+-1) + P1, P2)`` with ``q = L(p-r) - min_d L(p-r)``
        (the usual form with the minimum subtracted first; int16: every L stays below
        C_max + P2, the sum of four paths below 32768)."""
        p = self.params
        p1, p2 = int(p.scanline_p1), int(p.scanline_p2)
        steps, n, _ = v.shape
        m = len(range(*cols.indices(v.shape[2])))
        q = np.empty((n, m), np.int16)
        a = np.empty((n, m), np.int16)
        t = np.empty((n, m), np.int16)
        bufs = [np.empty((n, m), np.int16), np.empty((n, m), np.int16)]
        mn = np.empty((1, m), np.int16)
        order = range(steps - 1, -1, -1) if reverse else range(steps)
        prev = None
        for j, i in enumerate(order):
            c = v[i][:, cols]
            cur = bufs[j & 1]
            if prev is None:
                cur[...] = c
            else:
                np.minimum.reduce(prev, axis=0, out=mn[0])
                np.subtract(prev, mn, out=q)
                cv2.min(q, p2, dst=a)
                cv2.add(q, p1, dst=t)
                cv2.min(a[1:], t[:-1], dst=a[1:])
                cv2.min(a[:-1], t[1:], dst=a[:-1])
                cv2.add(a, c, dst=cur)
            o = out[i][:, cols]
            cv2.add(o, cur, dst=o)
            prev = cur

    def _scanlines(self, vol: np.ndarray, volt: np.ndarray | None) -> np.ndarray:
        """Sum over the scanline paths: vertical ones on ``vol[y]`` = (n, cols), horizontal ones
        on the transposed volume. With ``threads`` > 1 the lines are split between two workers
        (disjoint columns of the sums: no extra memory, equal work)."""
        sv = np.zeros(vol.shape, np.int16)
        sh = None if volt is None else np.zeros(volt.shape, np.int16)

        def part(k: int, parts: int) -> None:
            for v, o in ((vol, sv), (volt, sh)):
                if v is None:
                    continue
                m = v.shape[2]
                lines = slice(m * k // parts, m * (k + 1) // parts)
                for reverse in (False, True):
                    self._sweep(v, reverse, o, lines)

        if self.threads > 1:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="stereo-band")
            f = self._pool.submit(part, 1, 2)
            part(0, 2)
            f.result()
        else:
            part(0, 1)
        if volt is not None:
            for k in range(vol.shape[1]):
                cv2.add(sv[:, k, :], cv2.transpose(sh[:, k, :]), dst=sv[:, k, :])
        return sv

    def _match_volume(self, left: np.ndarray, right: np.ndarray, want_conf: bool):
        """Window costs (scanline-aggregated when asked), winners, the checks and the sub-pixel
        disparity on the stored volume; ``(disparity, confidence or None)``."""
        p = self.params
        cols = left.shape[1]
        n = p.disparity_range
        vol, volt = self._window_costs(left, right, p.scanline_paths == 4)
        if p.scanline_paths:
            vol = self._scanlines(vol, volt)
            volt = None
        # winners along k (first of the smallest: ties keep the smaller disparity)
        idx = np.argmin(vol, axis=1).astype(np.uint8 if n <= 256 else np.int16)
        idx_i = idx.astype(np.intp)[:, None, :]
        best = np.take_along_axis(vol, idx_i, axis=1)[:, 0, :]
        idx_r = self._right_winners(vol)
        ok, total = self._volume_checks(vol, idx, best, idx_r)
        disp = self._volume_disparity(vol, idx, best)
        out = np.where(ok, disp, fmt.INVALID).astype(fmt.DTYPE)
        if p.speckle_size > 0:
            cv2.filterSpeckles(out, fmt.INVALID, p.speckle_size, p.speckle_range * fmt.DPP)
        conf = None
        if want_conf:
            conf = _confidence(total, best, np.full((1, cols), n, np.int64))
        return out, conf

    def _right_winners(self, vol: np.ndarray) -> np.ndarray:
        """Right-referenced winners (candidate index, uint8): right pixel xr sees left pixel
        xr + d, so they are the volume's slices shifted by d (no second cost computation)."""
        p = self.params
        rows, n, cols = vol.shape
        dmin = p.min_disparity
        big = np.iinfo(np.int16).max
        best_r = np.full((rows, cols), big, np.int16)
        idx_r = np.zeros((rows, cols), np.uint8)
        zeros = np.zeros((rows, cols), np.uint8)
        mask = np.empty((rows, cols), np.uint8)
        for k in range(n):
            d = dmin + k
            w = cols - d
            if w <= 0:
                break
            cs, br, mr = vol[:, k, d:], best_r[:, :w], mask[:, :w]
            cv2.compare(cs, br, cv2.CMP_LT, dst=mr)
            cv2.min(cs, br, dst=br)
            cv2.add(zeros[:, :w], k, dst=idx_r[:, :w], mask=mr)
        return idx_r

    def _volume_checks(self, vol: np.ndarray, idx: np.ndarray, best: np.ndarray,
                       idx_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pixels that pass uniqueness, certainty and the left-right check (bool), and the
        summed cost over the candidates (int64, the confidence's numerator)."""
        p = self.params
        rows, cols = idx.shape
        n, dmin = p.disparity_range, p.min_disparity
        big = np.iinfo(np.int16).max
        ok = np.ones((rows, cols), bool)
        # uniqueness: every candidate more than one step from the winner costs u % more
        if p.uniqueness_ratio:
            second = np.full((rows, cols), big, np.int16)
            tmp = np.empty((rows, cols), np.int16)
            far = np.empty((rows, cols), np.uint8)
            for k in range(n):
                cv2.absdiff(idx, k, dst=far)
                cv2.compare(far, 1, cv2.CMP_GT, dst=far)
                cv2.min(second, vol[:, k, :], dst=tmp)
                cv2.copyTo(tmp, far, second)
            ok &= second.astype(np.int64) * 100 >= best.astype(np.int64) * (100 + p.uniqueness_ratio)
        # certainty against the mean over all candidates
        total = vol.sum(axis=1, dtype=np.int64)
        t = Fraction(p.certainty_threshold).limit_denominator(1000)
        q, r = t.denominator, t.numerator
        c0n = best.astype(np.int64) * n
        ok &= (total * q >= (q + r) * c0n) & (total > c0n)
        # left-right check (integer gather)
        xs = np.arange(cols)[None, :] - idx.astype(np.int64) - dmin
        inside = xs >= 0
        if p.lr_tolerance >= 0:
            back = np.take_along_axis(idx_r, np.clip(xs, 0, cols - 1), axis=1).astype(np.int64)
            back[~inside] = LR_BORDER
            ok &= np.abs(idx.astype(np.int64) - back) <= p.lr_tolerance
        else:
            ok &= inside
        return ok, total

    def _volume_disparity(self, vol: np.ndarray, idx: np.ndarray, best: np.ndarray) -> np.ndarray:
        """The winners as fixed-point disparity (int32), refined by the parabola through the
        neighbouring costs when ``subpixel`` (integer division rounded half to even)."""
        p = self.params
        n, dmin = p.disparity_range, p.min_disparity
        disp = (idx.astype(np.int32) + dmin) * fmt.DPP
        if p.subpixel:
            k_i = idx.astype(np.intp)
            cm = np.take_along_axis(vol, np.clip(k_i - 1, 0, n - 1)[:, None, :], axis=1)[:, 0, :]
            cp = np.take_along_axis(vol, np.clip(k_i + 1, 0, n - 1)[:, None, :], axis=1)[:, 0, :]
            off = _div_round_half_even((cm.astype(np.int32) - cp) * (fmt.DPP // 2),
                                       cm.astype(np.int32) + cp - 2 * best.astype(np.int32))
            np.clip(off, -(fmt.DPP // 2), fmt.DPP // 2, out=off)
            off[(idx == 0) | (idx == n - 1)] = 0
            disp += off
        return disp
