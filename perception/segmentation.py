"""Over-segmentation of the reference image into compact regions, with plain OpenCV + numpy.

The colour/depth fusion (:mod:`perception.fusion`) needs regions ``A_i`` that follow colour
edges, so that an obstacle's pixels the depth image missed share a region with the ones it
found. The design card allows ``opencv-python-headless`` only (the contrib wheel with
SEEDS/SLIC clashes with it) and keeps scikit-image out of the runtime, so the methods here
are built from core OpenCV calls:

``"watershed"``
    Grid-seeded watershed: one marker per grid cell, placed at the cell's weakest colour
    gradient, flooded with ``cv2.watershed`` over the colour image. Regions are about one
    cell in size and snap to colour edges. The default: cheapest of the edge-following ones.
``"slic"``
    A small SLIC (Achanta et al. 2012): k-means in (L, a, b, x, y) where each pixel only
    competes among the 3x3 nearest grid centres, so one iteration is nine vectorised
    distance images. Smoother, more regular regions; several times the cost of watershed.
``"grid"``
    Square cells that ignore the image: the baseline the others are measured against.

All return ``int32`` labels ``0..n-1`` covering every pixel (no boundary value).
"""

from __future__ import annotations

import cv2
import numpy as np

from .errors import InputError

__all__ = ["METHODS", "segment", "grid_segments", "watershed_segments", "slic_segments"]

#: Segmentation methods :func:`segment` accepts.
METHODS: tuple[str, ...] = ("watershed", "slic", "grid")


def _check_bgr(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise InputError(f"segmentation needs a uint8 image, got {image.dtype}")
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.ndim != 3 or image.shape[2] != 3:
        raise InputError(f"segmentation needs (rows, cols) or (rows, cols, 3), got {image.shape}")
    if image.shape[0] < 2 or image.shape[1] < 2:
        raise InputError(f"image too small to segment: {image.shape}")
    return image


def _check_cell(cell_px: int) -> int:
    cell = int(cell_px)
    if cell < 2:
        raise InputError(f"cell_px must be >= 2, got {cell_px!r}")
    return cell


def grid_segments(shape: tuple[int, ...], cell_px: int) -> np.ndarray:
    """Square cells of side ``cell_px``.

    Parameters
    ----------
    shape : tuple
        ``(rows, cols, ...)`` of the image.
    cell_px : int
        Cell side in pixels (>= 2).

    Returns
    -------
    labels : ndarray, int32, shape (rows, cols)
    """
    cell = _check_cell(cell_px)
    rows, cols = int(shape[0]), int(shape[1])
    ncx = -(-cols // cell)
    r = (np.arange(rows, dtype=np.int32) // cell)[:, None]
    c = (np.arange(cols, dtype=np.int32) // cell)[None, :]
    return (r * ncx + c).astype(np.int32)


def _fill_boundaries(labels: np.ndarray) -> np.ndarray:
    """Give watershed's boundary pixels (-1) the label of a neighbour."""
    lab = labels
    for _ in range(4):
        bad = lab < 0
        if not bad.any():
            break
        for axis, shift in ((1, 1), (0, 1), (1, -1), (0, -1)):
            rolled = np.roll(lab, shift, axis=axis)
            take = bad & (rolled >= 0)
            lab[take] = rolled[take]
            bad &= ~take
    lab[lab < 0] = 0
    return lab


def _relabel(labels: np.ndarray) -> np.ndarray:
    """Compact labels to ``0..n-1``."""
    _, inv = np.unique(labels, return_inverse=True)
    return inv.reshape(labels.shape).astype(np.int32)


def watershed_segments(image: np.ndarray, cell_px: int) -> np.ndarray:
    """Grid-seeded colour watershed.

    One marker per ``cell_px`` cell, at the pixel of lowest colour gradient inside the central
    half of the cell (seeds on an edge would split regions along it).

    Parameters
    ----------
    image : ndarray, uint8, shape (rows, cols, 3) or (rows, cols)
        BGR or grey image.
    cell_px : int
        Seed spacing in pixels (>= 2).

    Returns
    -------
    labels : ndarray, int32, shape (rows, cols), values ``0..n-1``
    """
    img = _check_bgr(image)
    cell = _check_cell(cell_px)
    rows, cols = img.shape[:2]
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    gx = cv2.Sobel(grey, cv2.CV_16S, 1, 0, ksize=3)
    gy = cv2.Sobel(grey, cv2.CV_16S, 0, 1, ksize=3)
    grad = (np.abs(gx.astype(np.int32)) + np.abs(gy)).astype(np.int32)
    ny, nx = -(-rows // cell), -(-cols // cell)
    # Pad to whole cells with a large gradient so padded pixels never win.
    pad = np.full((ny * cell, nx * cell), np.iinfo(np.int32).max, np.int32)
    q = max(cell // 4, 0)
    pad[:rows, :cols] = grad
    blocks = pad.reshape(ny, cell, nx, cell).transpose(0, 2, 1, 3)
    inner = blocks[:, :, q:cell - q, q:cell - q].reshape(ny, nx, -1)
    arg = inner.argmin(axis=2)
    side = cell - 2 * q
    sy = (np.arange(ny)[:, None] * cell + q + arg // side).ravel()
    sx = (np.arange(nx)[None, :] * cell + q + arg % side).ravel()
    keep = (sy < rows) & (sx < cols)
    markers = np.zeros((rows, cols), np.int32)
    markers[sy[keep], sx[keep]] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
    cv2.watershed(img, markers)
    markers -= 1  # markers 1..n -> 0..n-1; boundaries -1 -> -2
    markers[markers < 0] = -1
    # Every seed keeps its own label, so 0..n-1 are all present: no relabelling needed.
    return _fill_boundaries(markers)


def slic_segments(image: np.ndarray, cell_px: int, *, compactness: float = 10.0,
                  iterations: int = 4) -> np.ndarray:
    """SLIC superpixels restricted to the 3x3 nearest grid centres.

    Parameters
    ----------
    image : ndarray, uint8, shape (rows, cols, 3) or (rows, cols)
        BGR or grey image.
    cell_px : int
        Grid step ``S`` of the initial centres, pixels (>= 2).
    compactness : float
        SLIC's ``m``: weight of the spatial term against the Lab colour term (Lab units per
        ``S`` pixels). Larger gives squarer regions.
    iterations : int
        k-means iterations (>= 1).

    Returns
    -------
    labels : ndarray, int32, shape (rows, cols), values ``0..n-1``
    """
    img = _check_bgr(image)
    cell = _check_cell(cell_px)
    if iterations < 1:
        raise InputError(f"iterations must be >= 1, got {iterations!r}")
    if not compactness > 0:
        raise InputError(f"compactness must be positive, got {compactness!r}")
    rows, cols = img.shape[:2]
    lab = cv2.cvtColor(img.astype(np.float32) * np.float32(1 / 255), cv2.COLOR_BGR2Lab)
    L, A, B = lab[..., 0], lab[..., 1], lab[..., 2]
    ny, nx = -(-rows // cell), -(-cols // cell)
    n = ny * nx
    gy, gx = np.mgrid[0:ny, 0:nx]
    cy = np.minimum(gy * cell + cell / 2, rows - 1).ravel().astype(np.float32)
    cx = np.minimum(gx * cell + cell / 2, cols - 1).ravel().astype(np.float32)
    iy = np.clip(cy.astype(np.int32), 0, rows - 1)
    ix = np.clip(cx.astype(np.int32), 0, cols - 1)
    cL, cA, cB = L[iy, ix].copy(), A[iy, ix].copy(), B[iy, ix].copy()
    yy = np.arange(rows, dtype=np.float32)[:, None]
    xx = np.arange(cols, dtype=np.float32)[None, :]
    cell_r = (np.arange(rows) // cell)[:, None]
    cell_c = (np.arange(cols) // cell)[None, :]
    wspace = np.float32((compactness / cell) ** 2)
    labels = np.zeros((rows, cols), np.int32)
    for _ in range(iterations):
        best = np.full((rows, cols), np.inf, np.float32)
        for dy in (-1, 0, 1):
            r = np.clip(cell_r + dy, 0, ny - 1)
            for dx in (-1, 0, 1):
                k = r * nx + np.clip(cell_c + dx, 0, nx - 1)  # (rows, cols) centre index
                d = (L - cL[k]) ** 2 + (A - cA[k]) ** 2 + (B - cB[k]) ** 2
                d += wspace * ((yy - cy[k]) ** 2 + (xx - cx[k]) ** 2)
                take = d < best
                best[take] = d[take]
                labels[take] = k[take]
        flat = labels.ravel()
        cnt = np.bincount(flat, minlength=n).astype(np.float32)
        ok = cnt > 0
        for arr, cen in ((L, cL), (A, cA), (B, cB)):
            s = np.bincount(flat, weights=arr.ravel(), minlength=n)
            cen[ok] = s[ok] / cnt[ok]
        sy = np.bincount(flat, weights=np.broadcast_to(yy, (rows, cols)).ravel(), minlength=n)
        sx = np.bincount(flat, weights=np.broadcast_to(xx, (rows, cols)).ravel(), minlength=n)
        cy[ok] = sy[ok] / cnt[ok]
        cx[ok] = sx[ok] / cnt[ok]
    return _relabel(labels)


def segment(image: np.ndarray, method: str = "watershed", cell_px: int = 12) -> np.ndarray:
    """Over-segment ``image`` with one of :data:`METHODS`.

    Parameters
    ----------
    image : ndarray, uint8, shape (rows, cols, 3) or (rows, cols)
    method : str
        ``"watershed"``, ``"slic"`` or ``"grid"``.
    cell_px : int
        Nominal region side in pixels.

    Returns
    -------
    labels : ndarray, int32, shape (rows, cols), values ``0..n-1``
    """
    if method == "watershed":
        return watershed_segments(image, cell_px)
    if method == "slic":
        return slic_segments(image, cell_px)
    if method == "grid":
        return grid_segments(np.asarray(image).shape, cell_px)
    raise InputError(f"unknown segmentation method {method!r}; use one of {', '.join(METHODS)}")
