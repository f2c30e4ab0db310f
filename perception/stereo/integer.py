"""Integer helpers both matching paths share: the certainty ratio as an image and a division
rounded half to even."""

from __future__ import annotations

import numpy as np


def _div_round_half_even(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """Integer ``num / den`` rounded half to even, 0 where ``den == 0`` (int32 arrays)."""
    num = np.asarray(num, np.int32)
    den = np.asarray(den, np.int32)
    neg = (num < 0) != (den < 0)
    a, d = np.abs(num), np.abs(den)
    safe = np.where(d == 0, 1, d)
    q, r = np.divmod(a, safe)
    q += (2 * r > safe) | ((2 * r == safe) & (q & 1 == 1))
    q = np.where(neg, -q, q)
    q[d == 0] = 0
    return q


def _confidence(total: np.ndarray, best: np.ndarray, n_valid: np.ndarray) -> np.ndarray:
    """Certainty ratio as uint8: ``min(255, floor(64 * (S - n c0) / (n c0)))``, 255 where
    ``c0 = 0`` and ``S > 0``, 0 where ``S <= n c0`` (S = summed cost over the candidates)."""
    S = total.astype(np.int64)
    c0n = best.astype(np.int64) * n_valid
    diff = S - c0n
    ratio = np.where(c0n > 0, (64 * np.maximum(diff, 0)) // np.maximum(c0n, 1), 255)
    ratio[diff <= 0] = 0
    return np.minimum(ratio, 255).astype(np.uint8)
