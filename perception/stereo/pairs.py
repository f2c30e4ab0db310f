"""The winner search two disparities at a time (:class:`_PairSearch`, a base class of
:class:`~perception.stereo.StereoMatcher`): for an even range of ``n`` candidates, candidate
``k`` rides in channel 0 and ``k + n/2`` in channel 1 of one 2-channel image, so every OpenCV
call of the per-disparity loop serves two disparities.

Why: the loop's ~17 calls per disparity cost ~1 us each whatever the rows (the fixed cost each
process of a row split pays again), and OpenCV's box passes are cheaper per pixel on 2-channel
images (the 5, 3, 3 chain 0.84x two 1-channel chains at 208 rows, 0.86-0.89x at 408). Each
channel is its own running search over half the range -- the left-referenced minimum, its
index, the neighbours' costs for the sub-pixel step, the right-referenced minimum -- and the
halves are merged at the end with the rule of the one-channel search (ties keep the smaller
disparity), the neighbours across the halves' boundary from two kept cost images. Bit for bit
the one-channel search (tests, and the integer reference).

Channel 1 of the right-referenced state is kept shifted: the view ``C[:, d:]`` that gives
right pixel ``q`` its candidate ``C(q + d, d)`` in channel 0 gives ``C(i + d, d + n/2)`` at
index ``i`` in channel 1, the candidate of right pixel ``i - n/2``; so index ``i`` of channel 1
holds right pixel ``i - n/2`` throughout (the first ``n/2`` are unused), unshifted at the merge.
"""

from __future__ import annotations

import cv2
import numpy as np

from .params import BORDER_COST


class _PairBuffers:
    """2-channel scratch of one band (one set per thread), and its merge's 1-channel images."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.shape = shape
        two = (*shape, 2)
        u8 = np.uint8
        self.le, self.ad, self.tmp, self.kfill, self.mask_r = (np.empty(two, u8) for _ in range(5))
        self.agg = [np.empty(two, u8) for _ in range(2)]
        self.mask = [np.empty(two, u8) for _ in range(2)]
        self.ssum = np.empty(two, np.uint16)
        self.best, self.idx, self.cm, self.cp, self.best_r, self.idx_r = (np.empty(two, u8) for _ in range(6))
        self.one = [np.empty(shape, u8) for _ in range(10)]  # the merge's channel images
        self.first1, self.last0 = np.empty(shape, u8), np.empty(shape, u8)


class _PairSearch:
    """The paired winner search, mixed into the matcher (which provides ``params``,
    ``_halo``, ``_chain``, ``_pass_rows``, ``_aggregate``, ``_border_sum``, ``_local`` and the
    winner images ``_best``, ``_idx``, ``_cm``, ``_cp``, ``_idx_r``, ``_sum``)."""

    def _pair_buffers(self, rows: int, cols: int) -> _PairBuffers:
        buf = getattr(self._local, "pairs", None)
        if buf is None or buf.shape[0] < rows or buf.shape[1] != cols:
            rows = max(rows, self._shape[0] if self._shape and self._shape[1] == cols else 0)
            buf = self._local.pairs = _PairBuffers((rows, cols))
        return buf

    def _match_band_pairs(self, lpad: np.ndarray, rpad: np.ndarray, a: int, b: int) -> None:
        """:meth:`_match_band` for an even range, two disparities a call (module docstring).
        Long because the loop is inlined: a call of a helper per disparity is what it saves."""
        p = self.params
        halo, rows, cols = self._halo, lpad.shape[0], lpad.shape[1]
        top, bottom = max(0, a - halo), min(rows, b + halo)
        hb, hin, h = b - a, bottom - top, p.disparity_range // 2
        dmin, dmax = p.min_disparity, p.min_disparity + p.disparity_range - 1
        inner = slice(a - top, a - top + hb)
        buf = self._pair_buffers(hin, cols)
        le2, ad, tmp, ssum = buf.le[:hin], buf.ad[:hin], buf.tmp[:hin], buf.ssum[:hin]
        agg = [x[:hin] for x in buf.agg]
        mask, mask_r, kfill = [x[:hb] for x in buf.mask], buf.mask_r[:hb], buf.kfill[:hb]
        best, idx, cm, cp = buf.best[:hb], buf.idx[:hb], buf.cm[:hb], buf.cp[:hb]
        best_r, idx_r = buf.best_r[:hb], buf.idx_r[:hb]
        cv2.merge([lpad[top:bottom], lpad[top:bottom]], le2)
        # channel 0 R(x - d), channel 1 R(x - d - h): rpad's column j + h beside column j
        re = rpad[top:bottom]
        rp2 = self._scratch("pairs_rp2", (hin, re.shape[1] - h, 2), np.uint8)
        cv2.merge([re[:, h:], re[:, :-h]], rp2)
        for x in (best, cm, cp, best_r):
            x.fill(255)
        idx.fill(0)
        idx_r.fill(0)
        ssum.fill(0)
        kfill[..., 0].fill(0)
        kfill[..., 1].fill(h)
        spans = self._pass_rows(hin, inner, top == 0, bottom == rows)
        absdiff, add, blur, gauss, compare, vmin, copy_to, npadd = (
            cv2.absdiff, cv2.add, cv2.blur, cv2.GaussianBlur, cv2.compare, cv2.min, cv2.copyTo, np.add)
        anchor, repl, lt, one = (-1, -1), cv2.BORDER_REPLICATE, cv2.CMP_LT, np.uint8(1)
        chain, doublings, last_xb = self._chain, p.cost_doublings, [0, 0]
        # The winner stages are elementwise: on the 2-channel images seen as 1-channel ones
        # twice as wide (copyTo with a 2-channel mask measured 1.6x slower in the loop).
        def flat(x):
            return x.reshape(x.shape[0], -1)
        aggf = [flat(x[inner]) for x in agg]
        maskf, mask_rf, kfillf = [flat(x) for x in mask], flat(mask_r), flat(kfill)
        bestf, idxf, cmf, cpf, best_rf, idx_rf = (flat(x) for x in (best, idx, cm, cp, best_r, idx_r))
        for i in range(h):
            d, cur = dmin + i, i % 2
            agg_cur = agg[cur]
            absdiff(le2, rp2[:, dmax - d - h: dmax - d - h + cols], ad)
            if d > 0:  # no partner left of d (channel 0) and of d + h (channel 1)
                ad[:, :d].fill(BORDER_COST)
            ad[:, d: d + h, 1].fill(BORDER_COST)
            for _ in range(doublings):
                add(ad, ad, ad)
            npadd(ssum, ad, out=ssum)
            xb = max(0, d - 1 - halo) & ~31  # (as in _slices: from the smaller disparity)
            if xb > last_xb[cur]:
                agg_cur[:, last_xb[cur]:xb].fill(BORDER_COST)
                last_xb[cur] = xb
            src, outs = ad, (agg_cur, tmp)
            for (ks, box, which), (s0, s1) in zip(chain, spans):
                if box:
                    blur(src[s0:s1, xb:], ks, outs[which][s0:s1, xb:], anchor, repl)
                else:
                    gauss(src[s0:s1, xb:], ks, 0, outs[which][s0:s1, xb:], 0, repl)
                src = outs[which]
            c, mcur, mprev = aggf[cur], maskf[cur], maskf[1 - cur]
            if i:
                npadd(kfill, one, out=kfill)
            compare(c, bestf, lt, mcur)
            vmin(c, bestf, bestf)
            copy_to(kfillf, mcur, idxf)
            if i:
                copy_to(aggf[1 - cur], mcur, cmf)  # cost at d*-1 for new winners
                copy_to(c, mprev, cpf)             # cost at d*+1 for last slice's winners
            else:
                cv2.split(agg_cur[inner], [buf.one[0][:hb], buf.first1[:hb]])  # C(h): d*+1 of k = h - 1
            w = 2 * (cols - d)
            cs = c[:, 2 * d:]
            compare(cs, best_rf[:, :w], lt, mask_rf[:, :w])
            vmin(cs, best_rf[:, :w], best_rf[:, :w])
            copy_to(kfillf[:, :w], mask_rf[:, :w], idx_rf[:, :w])
        cv2.split(agg_cur[inner], [buf.last0[:hb], buf.one[0][:hb]])  # C(h - 1): d*-1 of k = h
        self._merge_pairs(buf, a, b, h)
        # sum_d SAD(d): both channels' raw sums, then as the one-channel search
        s1 = self._scratch("pairs_sum", (hin, cols), np.uint16)
        np.add(ssum[..., 0], ssum[..., 1], out=s1)
        edge = min(cols, dmax)
        if edge > 0:
            np.subtract(s1[:, :edge], self._border_sum[:, :edge], out=s1[:, :edge])
        t0 = self._scratch("pairs_t0", (hin, cols), np.uint16)
        t1 = self._scratch("pairs_t1", (hin, cols), np.uint16)
        self._sum[a:b] = self._aggregate(s1, t0, t1)[inner]

    def _merge_pairs(self, buf: _PairBuffers, a: int, b: int, h: int) -> None:
        """The two channels' searches into the matcher's winner images of rows ``a:b``: the
        smaller cost wins, ties the smaller disparity (channel 0); the neighbours' costs across
        the halves' boundary from the kept images; channel 1's right state unshifted by ``h``."""
        hb, cols = b - a, buf.shape[1]
        b0, b1, i0, i1, m0, m1, p0, p1, r0, r1 = (x[:hb] for x in buf.one)
        cv2.split(buf.best[:hb], [b0, b1])
        cv2.split(buf.idx[:hb], [i0, i1])
        cv2.split(buf.cm[:hb], [m0, m1])
        cv2.split(buf.cp[:hb], [p0, p1])
        sel = self._scratch("pairs_sel", (hb, cols), np.uint8)
        # channel 0's winners at k = h - 1 get C(h) as d*+1, channel 1's at k = h C(h - 1) as d*-1
        cv2.copyTo(buf.first1[:hb], cv2.compare(i0, h - 1, cv2.CMP_EQ, sel), p0)
        cv2.copyTo(buf.last0[:hb], cv2.compare(i1, h, cv2.CMP_EQ, sel), m1)
        cv2.compare(b1, b0, cv2.CMP_LT, sel)
        cv2.min(b0, b1, self._best[a:b])
        for src0, src1, dst in ((i0, i1, self._idx), (m0, m1, self._cm), (p0, p1, self._cp)):
            np.copyto(dst[a:b], src0)
            cv2.copyTo(src1, sel, dst[a:b])
        cv2.split(buf.best_r[:hb], [r0, r1])
        cv2.split(buf.idx_r[:hb], [b0, b1])  # (b0, b1 are free again)
        w = cols - h
        cv2.compare(r1[:, h:], r0[:, :w], cv2.CMP_LT, sel[:, :w])
        np.copyto(self._idx_r[a:b], b0)
        cv2.copyTo(b1[:, h:], sel[:, :w], self._idx_r[a:b, :w])
