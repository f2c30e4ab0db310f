"""Image files in and out for perception's command-line tools: read a pair, write a disparity map,
the bundled real OAK-D pair."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import cv2
import numpy as np

from .. import disparity as fmt
from ..errors import InputError


def read_image(path: str | Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """Read an image with OpenCV, raising :class:`~perception.errors.InputError` if it cannot."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"image not found: {p}")
    img = cv2.imread(str(p), flags)
    if img is None:
        raise InputError(f"OpenCV cannot decode image: {p}")
    if img.dtype == np.uint16 and img.ndim == 2:
        img = (img >> 8).astype(np.uint8)
    return img


def write_disparity(disp: np.ndarray, out: str | Path) -> Path:
    """Write a fixed-point map as ``.npy`` (float32, NaN = none) or ``.png`` (KITTI uint16)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".npy":
        np.save(out, fmt.to_float(disp))
    elif out.suffix == ".png":
        cv2.imwrite(str(out), fmt.to_kitti_png16(disp))
    else:
            raise InputError(f"output must end in .npy or .png, got {out.name}")
    return out


def preview_image(disp: np.ndarray, max_disparity: float | None = None) -> np.ndarray:
    """Colour-mapped BGR picture of a fixed-point map (black = no disparity)."""
    d = fmt.to_float(disp)
    ok = np.isfinite(d)
    top = max_disparity or (float(np.nanmax(d)) if ok.any() else 1.0)
    scaled = np.zeros(d.shape, np.uint8)
    scaled[ok] = np.clip(d[ok] / max(top, 1e-6) * 255, 0, 255).astype(np.uint8)
    img = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)
    img[~ok] = 0
    return img


def bundled_pair() -> tuple[np.ndarray, np.ndarray]:
    """The real OAK-D indoor grey pair shipped in ``perception/data`` (``living_room``, 640x480)."""
    base = resources.files("perception") / "data"
    left = cv2.imdecode(np.frombuffer((base / "living_room_left.png").read_bytes(), np.uint8), 0)
    right = cv2.imdecode(np.frombuffer((base / "living_room_right.png").read_bytes(), np.uint8), 0)
    return left, right
