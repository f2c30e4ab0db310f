"""The matcher's last per-band stage (:class:`_FinishStage`, a base class of
:class:`~perception.stereo.StereoMatcher`): the certainty test, the left-right check and the
sub-pixel refinement of a band's winners, in integer arithmetic, and their scratch images
(:class:`_FinishBuffers`)."""

from __future__ import annotations

from fractions import Fraction

import cv2
import numpy as np

from .. import disparity as fmt
from .params import LR_BORDER


class _FinishBuffers:
    """Whole-image scratch of the certainty, left-right and sub-pixel stage, and its tables."""

    def __init__(self, shape: tuple[int, int], lut: np.ndarray, n_valid: np.ndarray,
                 threshold: float) -> None:
        t = Fraction(threshold).limit_denominator(1000)
        self.q, self.r = t.denominator, t.numerator
        self.lut, self.n_valid = lut, n_valid.astype(np.int64)
        self.need = np.empty(shape, np.uint16)
        self.ok, self.back, self.lr_ok, self.inner = (np.empty(shape, np.uint8) for _ in range(4))
        self.disp, self.num, self.den, self.c2, self.off = (np.empty(shape, np.int16) for _ in range(5))

    def rows(self, a: int, b: int) -> _FinishBuffers:
        """The same tables with every image cut to rows ``a:b`` (one band's share)."""
        view = object.__new__(_FinishBuffers)
        for k, v in self.__dict__.items():
            view.__dict__[k] = v[a:b] if isinstance(v, np.ndarray) and v.ndim == 2 and k != "n_valid" else v
        return view


class _FinishStage:
    """Certainty, left-right and sub-pixel of a band, mixed into the matcher (which provides
    ``params``, ``_fin`` and the winner images ``_idx``, ``_idx_r``, ``_best``, ``_cm``, ``_cp``,
    ``_sum``, ``_mapxy``, ``_colsi``)."""

    def _certainty_table(self) -> np.ndarray:
        """Smallest passing S per winning cost c0 (uint16 LUT), for columns with all candidates.

        Certainty: (mean - c0) / c0 >= t  <=>  S * q >= (q + r) * n * c0 with t = r / q in
        lowest terms and S = sum_d SAD(d) over the candidates inside the right image. Both
        conditions are thresholds on S that depend only on c0 (uint8): ceil((q + r) * n * c0 / q)
        and n * c0 + 1 (cert > 0 -- a blank wall, where every candidate costs the same, is
        never certain)."""
        p = self.params
        t = Fraction(p.certainty_threshold).limit_denominator(1000)
        q, r = t.denominator, t.numerator
        n = p.disparity_range
        c0s = np.arange(256, dtype=np.int64)
        need = np.maximum(-((-(q + r) * n * c0s) // q), n * c0s + 1)
        return np.minimum(need, 65535).astype(np.uint16)  # S <= 256 * 252 < 65535: never passes

    def _finish(self, a: int, b: int, out: np.ndarray) -> None:
        """Certainty test, left-right check and sub-pixel refinement of rows ``a:b`` into
        ``out`` (those rows), in integer arithmetic; the speckle filter runs afterwards.

        OpenCV calls into the matcher's own buffers: numpy expressions here (temporaries,
        int16 casts, boolean indexing) cost as much as a tenth of the match."""
        p = self.params
        n, dmin = p.disparity_range, p.min_disparity
        cols = out.shape[1]
        fin = self._fin.rows(a, b)
        idx, idx_r, best = self._idx[a:b], self._idx_r, self._best[a:b]
        cm, cp, ssum = self._cm[a:b], self._cp[a:b], self._sum[a:b]
        mapxy, colsi = self._mapxy[a:b], self._colsi[a:b]
        q, r = fin.q, fin.r
        ok = cv2.compare(ssum, cv2.LUT(best, fin.lut, dst=fin.need), cv2.CMP_GE, dst=fin.ok)
        # Columns left of the full range see fewer candidates: redo them with their own count.
        edge = min(cols, dmin + n - 1)
        if edge > 0:
            n_valid = fin.n_valid[:, :edge]
            c0e = best[:, :edge].astype(np.int32) * n_valid
            se = ssum[:, :edge].astype(np.int32)
            ok[:, :edge] = np.where(
                (se * q >= (q + r) * c0e) & (se > c0e) & (n_valid > 0), 255, 0,
            )
        # Left-right check: the right-referenced winner at x - d* must agree. Pixels whose
        # match falls outside the right image read the border value and fail.
        # Integer coordinates throughout: a CV_16SC2 table with INTER_NEAREST is a plain gather.
        xs = mapxy[..., 0]
        np.subtract(colsi, idx, out=xs, casting="unsafe")
        if dmin:
            xs -= dmin
        if p.lr_tolerance >= 0:
            back = cv2.remap(idx_r, mapxy, None, cv2.INTER_NEAREST, dst=fin.back,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=LR_BORDER)
            cv2.absdiff(idx, back, dst=back)
            cv2.compare(back, p.lr_tolerance, cv2.CMP_LE, dst=fin.lr_ok)
            cv2.bitwise_and(ok, fin.lr_ok, dst=ok)
        else:
            cv2.bitwise_and(ok, cv2.compare(xs, 0, cv2.CMP_GE, dst=fin.lr_ok), dst=ok)
        disp = fin.disp
        np.left_shift(idx, fmt.DPP.bit_length() - 1, out=disp, dtype=np.int16)  # * DPP
        if dmin:
            disp += dmin * fmt.DPP
        if p.subpixel:
            # Parabola through (d*-1, d*, d*+1): offset = (cm - cp) / (2 (cm + cp - 2 c0)), in
            # DPP steps; cv2.divide rounds to nearest (halves to even) and gives 0 where the
            # curvature is 0. It divides in floating point, but every quotient it can see here
            # (|num| <= 255 * DPP / 2, |den| <= 510) is checked against the integer rule in
            # tests/test_stereo_reference.py, exhaustively. The other calls are exact int16.
            num = cv2.subtract(cm, cp, dst=fin.num, dtype=cv2.CV_16S)
            np.left_shift(num, fmt.DPP.bit_length() - 2, out=num)  # * DPP / 2
            den = cv2.add(cm, cp, dst=fin.den, dtype=cv2.CV_16S)
            cv2.subtract(den, cv2.add(best, best, dst=fin.c2, dtype=cv2.CV_16S), dst=den)
            off = cv2.divide(num, den, dst=fin.off)
            np.clip(off, -(fmt.DPP // 2), fmt.DPP // 2, out=off)
            # No neighbour on one side at the ends of the range: keep the whole pixel.
            inner = cv2.inRange(idx, 1, n - 2, dst=fin.inner)
            cv2.add(disp, off, dst=disp, mask=inner)
        out.fill(fmt.INVALID)
        cv2.copyTo(disp, ok, out)
