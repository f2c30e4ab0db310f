"""Surface textures for the simulated world, from real photographs shipped with scikit-image.

Ground textures are scikit-image's grass, gravel and brick photographs (no download; they ship
in the wheel), tinted to plausible colours; wood-like planks, concrete, plaster and cardboard are
synthesised deterministically from seeded noise because no wood photograph ships offline.
Each texture has a physical size (metres covered by one repeat) so that the renderer's UV
wrapping gives a real scale; stereo matching needs that texture to be the same surface in both
views, which a mesh with metric UVs guarantees.

PyBullet's ``loadTexture`` wants a file, so textures are written once per process to a private
temporary folder (removed at exit) and loaded per client.
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np


@dataclass(frozen=True)
class TextureInfo:
    """A named texture: ``size_m`` metres per repeat; ``tint`` RGB multipliers in 0..1."""

    name: str
    size_m: float
    tint: tuple[float, float, float]


#: Texture name -> info. Ground: grass, gravel, dirt, brick (pavers), wood, concrete, tiles.
TEXTURES: dict[str, TextureInfo] = {
    "grass": TextureInfo("grass", 2.0, (0.55, 0.85, 0.35)),
    "gravel": TextureInfo("gravel", 1.6, (0.80, 0.76, 0.70)),
    "dirt": TextureInfo("dirt", 2.4, (0.72, 0.55, 0.38)),
    "brick": TextureInfo("brick", 2.8, (0.85, 0.50, 0.38)),
    "pavers": TextureInfo("pavers", 2.8, (0.70, 0.68, 0.66)),
    "wood": TextureInfo("wood", 1.1, (0.80, 0.58, 0.36)),
    "concrete": TextureInfo("concrete", 1.0, (0.70, 0.70, 0.68)),
    "plaster": TextureInfo("plaster", 1.0, (0.92, 0.90, 0.86)),
    "cardboard": TextureInfo("cardboard", 0.6, (0.78, 0.62, 0.42)),
    "metal": TextureInfo("metal", 0.5, (0.55, 0.60, 0.68)),
}

GROUND_INDOOR = ("wood", "concrete", "pavers", "gravel")
GROUND_OUTDOOR = ("grass", "gravel", "dirt", "brick")


def _blur_wrap(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur with periodic borders (FFT), so the texture tiles without seams."""
    fy = np.fft.fftfreq(img.shape[0])[:, None]
    fx = np.fft.rfftfreq(img.shape[1])[None, :]
    g = np.exp(-2.0 * (np.pi * sigma) ** 2 * (fx**2 + fy**2))
    return np.fft.irfft2(np.fft.rfft2(img) * g, s=img.shape).astype(np.float32)


def _noise(shape: tuple[int, int], seed: int, sigmas: tuple[float, ...]) -> np.ndarray:
    """Sum of blurred white-noise octaves, tileable (wrap borders), scaled to 0..1."""
    rng = np.random.default_rng(seed)
    acc = np.zeros(shape, np.float32)
    for k, s in enumerate(sigmas):
        n = rng.standard_normal(shape).astype(np.float32)
        if s > 0:
            n = _blur_wrap(n, s)
        acc += n / (np.std(n) + 1e-6) / (k + 1)
    acc -= acc.min()
    return acc / max(float(acc.max()), 1e-6)


def _wood(size: int = 512) -> np.ndarray:
    """Planks with grain: bands along x, ring-like stripes, seam lines between planks."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    plank_w = size / 6
    plank = np.floor(yy / plank_w)
    rng = np.random.default_rng(7)
    offs = rng.uniform(0, size, 6).astype(np.float32)[plank.astype(int) % 6]
    warp = _noise((size, size), 11, (24.0, 6.0)) * 9.0
    grain = 0.5 + 0.5 * np.sin((yy % plank_w) * 0.55 + warp + 0.02 * np.sin((xx + offs) * 0.05) * 20)
    fine = _noise((size, size), 13, (0.7, 1.5))
    tone = 0.75 + 0.25 * rng.uniform(0, 1, 6).astype(np.float32)[plank.astype(int) % 6]
    img = tone * (0.55 + 0.3 * grain + 0.15 * fine)
    seam = (yy % plank_w) < 2
    butt = np.abs(((xx + offs) % size) - size / 2) < 1.5
    img[seam | butt] *= 0.45
    return np.clip(img * 255, 0, 255).astype(np.uint8)


def _mirror_tile(img: np.ndarray) -> np.ndarray:
    """2x2 mirrored copy: photographs do not tile, their mirror images do (no seams)."""
    top = np.hstack([img, img[:, ::-1]])
    return np.vstack([top, top[::-1]])


def _grey_source(name: str) -> np.ndarray:
    import skimage.data as sd

    if name == "grass":
        return _mirror_tile(sd.grass())
    if name in ("gravel", "dirt"):
        g = sd.gravel()
        return _mirror_tile(g if name == "gravel" else cv2.flip(g, 1))
    if name in ("brick", "pavers"):
        return _mirror_tile(sd.brick())
    if name == "wood":
        return _wood()
    size = 512
    if name == "concrete":
        n = _noise((size, size), 21, (0.6, 2.0, 8.0, 30.0))
    elif name == "plaster":
        n = _noise((size, size), 23, (0.8, 3.0, 20.0))
        n = 0.6 + 0.4 * n
    elif name == "cardboard":
        n = _noise((size, size), 25, (0.7, 4.0, 16.0))
        yy = np.mgrid[0:size, 0:size][0]
        n = 0.7 * n + 0.3 * (0.5 + 0.5 * np.sin(yy * 0.9))
    elif name == "metal":
        n = _noise((size, size), 27, (0.5, 1.0, 40.0))
        n = 0.5 + 0.5 * n
    else:  # pragma: no cover - guarded by TEXTURES
        raise KeyError(name)
    return np.clip(n * 255, 0, 255).astype(np.uint8)


def texture_rgb(name: str) -> np.ndarray:
    """The RGB texture image ``(rows, cols, 3)`` uint8 of ``name`` (deterministic; photographs
    are 1024 x 1024 mirrored tiles of the 512 x 512 originals, synthetic ones 512 x 512)."""
    info = TEXTURES[name]
    grey = _grey_source(name).astype(np.float32)
    # Stretch contrast a little so every surface has matchable detail, then tint.
    lo, hi = np.percentile(grey, (1, 99))
    grey = np.clip((grey - lo) / max(hi - lo, 1.0), 0, 1) * 0.85 + 0.1
    rgb = np.stack([grey * t for t in info.tint], axis=-1)
    return np.clip(rgb * 255, 0, 255).astype(np.uint8)


_DIR: list[Path] = []


def _cache_dir() -> Path:
    if not _DIR:
        d = Path(tempfile.mkdtemp(prefix="stereotrav-tex-"))
        atexit.register(shutil.rmtree, d, True)
        _DIR.append(d)
    return _DIR[0]


@lru_cache(maxsize=None)
def texture_file(name: str) -> str:
    """Path of a PNG holding texture ``name`` (written once per process)."""
    if name not in TEXTURES:
        raise KeyError(f"unknown texture {name!r}; known: {', '.join(sorted(TEXTURES))}")
    path = _cache_dir() / f"{name}.png"
    # Uncompressed: PyBullet decodes it about 3x faster than a deflated PNG, once per world.
    cv2.imwrite(str(path), cv2.cvtColor(texture_rgb(name), cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_PNG_COMPRESSION, 0])
    return str(path)
