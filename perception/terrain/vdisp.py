"""The v-disparity image: each row of a fixed-point disparity map histogrammed by disparity.

Also the input checks the other terrain stages share (a map in the :mod:`perception.disparity`
format, a valid binning).
"""

from __future__ import annotations

import numpy as np

from .. import disparity as fmt
from ..errors import InputError

_ALLOWED_BINS_PER_PX = (1, 2, 4, 8, 16)


def _check_disparity(disp: np.ndarray, name: str = "disp") -> np.ndarray:
    disp = np.asarray(disp)
    if disp.dtype != fmt.DTYPE:
        raise InputError(f"{name} must be the int16 fixed-point format (x{fmt.DPP}), got {disp.dtype}")
    if disp.ndim != 2 or disp.shape[0] < 2 or disp.shape[1] < 1:
        raise InputError(f"{name} must be a 2-D (rows, cols) map, got shape {disp.shape}")
    return disp


def _check_binning(disparity_range: int, min_disparity: int, bins_per_px: int) -> None:
    if int(disparity_range) != disparity_range or disparity_range < 2:
        raise InputError(f"disparity_range must be an integer >= 2, got {disparity_range!r}")
    if int(min_disparity) != min_disparity or min_disparity < 0:
        raise InputError(f"min_disparity must be an integer >= 0, got {min_disparity!r}")
    if bins_per_px not in _ALLOWED_BINS_PER_PX:
        raise InputError(f"bins_per_px must be one of {_ALLOWED_BINS_PER_PX}, got {bins_per_px!r}")
    if (min_disparity + disparity_range) > fmt.MAX_DISPARITY_PX:
        raise InputError("min_disparity + disparity_range exceeds what the int16 format holds")


def vdisparity(
    disp_int16: np.ndarray, disparity_range: int, min_disparity: int = 0, bins_per_px: int = 1
) -> np.ndarray:
    """V-disparity image of a fixed-point disparity map.

    Parameters
    ----------
    disp_int16 : (rows, cols) int16
        Disparity in the :mod:`perception.disparity` format (``INVALID`` = none).
    disparity_range : int
        Number of whole-pixel disparities covered: ``min_disparity`` up to
        ``min_disparity + disparity_range`` (exclusive).
    min_disparity : int
        Disparity of the first bin, pixels.
    bins_per_px : int
        Sub-pixel binning: 1 (integer bins), 2, 4, 8 or 16 (the format's full resolution).

    Returns
    -------
    (rows, disparity_range * bins_per_px) int32
        Entry ``(v, b)`` counts the pixels of row ``v`` whose disparity rounds to bin ``b``;
        bin ``b`` is centred on ``min_disparity + b / bins_per_px`` pixels. Pixels without a
        disparity or outside the range are not counted.
    """
    disp = _check_disparity(disp_int16, "disp_int16")
    _check_binning(disparity_range, min_disparity, bins_per_px)
    rows = disp.shape[0]
    nb = int(disparity_range) * bins_per_px
    step = fmt.DPP // bins_per_px
    idx = disp.astype(np.int32)
    # Round to the nearest bin centre; INVALID (-32768) lands far below bin 0.
    idx -= int(min_disparity) * fmt.DPP - step // 2
    idx >>= int(step).bit_length() - 1  # step is a power of two: an arithmetic shift floors
    # Out-of-range values go to one dump column at each end of the row, so one bincount over
    # the whole map does it with no boolean indexing (which costs more than the count).
    np.clip(idx, -1, nb, out=idx)
    idx += (np.arange(rows, dtype=np.int32) * (nb + 2) + 1)[:, None]
    counts = np.bincount(idx.ravel(), minlength=rows * (nb + 2)).reshape(rows, nb + 2)
    return np.ascontiguousarray(counts[:, 1:-1], dtype=np.int32)
