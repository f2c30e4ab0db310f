"""Analytic stereo scenes for checking the terrain stages: a flat floor, boxes and pits.

:func:`render_scene` ray-casts a pinhole camera at a known height and pitch over a planar
floor with axis-aligned boxes standing on it and rectangular pits cut into it, and returns the
exact fixed-point disparity map, per-pixel labels (the simulator's codes: 0 none, 1 ground,
2 obstacle, 3 negative obstacle) and the true ground line ``d = slope * v + intercept``. A
texture mask (pixels a matcher would find), Gaussian disparity noise and gross outliers can be
added. Tests and ``stereotrav bench terrain`` use it; it needs no rendering library.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import disparity as fmt
from ..calibration import StereoCalibration
from ..errors import InputError

__all__ = ["Box", "Pit", "Scene", "RenderedScene", "render_scene", "default_scene"]


@dataclass(frozen=True)
class Box:
    """A box standing on the floor: ``x`` (lateral, m, right positive) and ``z`` (forward, m)
    extents ``(lo, hi)`` and its ``height`` (m)."""

    x: tuple[float, float]
    z: tuple[float, float]
    height: float


@dataclass(frozen=True)
class Pit:
    """A rectangular hole in the floor with vertical walls, ``depth`` metres deep."""

    x: tuple[float, float]
    z: tuple[float, float]
    depth: float


@dataclass(frozen=True)
class Scene:
    """Camera pose over the floor plus what stands on it or is cut into it."""

    calibration: StereoCalibration
    height_m: float = 0.5
    pitch_deg: float = 10.0
    boxes: tuple[Box, ...] = ()
    pits: tuple[Pit, ...] = ()
    wall_z: float | None = None  # a fronto-parallel wall this far ahead (m), or none
    roll_deg: float = 0.0  # rotation about the optical axis (positive: the image turns clockwise)

    @property
    def true_line(self) -> tuple[float, float]:
        """``(slope, intercept)`` of the floor in v-disparity, pixels of disparity (with roll:
        the line of the centre column)."""
        c = self.calibration
        p = math.radians(self.pitch_deg)
        cr = math.cos(math.radians(self.roll_deg))
        k = c.baseline / self.height_m
        return (k * math.cos(p) * cr, k * (c.f * math.sin(p) - c.cy * math.cos(p) * cr))


@dataclass(frozen=True)
class RenderedScene:
    disp: np.ndarray  # (rows, cols) int16 fixed point
    labels: np.ndarray  # (rows, cols) uint8: 0 none, 1 ground, 2 obstacle, 3 negative
    true_disp: np.ndarray = field(repr=False)  # (rows, cols) float64, inf-free, NaN = none
    height_above_ground: np.ndarray = field(repr=False)  # (rows, cols) metres (+ up, - down)


def _slab(o: float, dvec: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (lo - o) / dvec
        t1 = (hi - o) / dvec
    tmin, tmax = np.minimum(t0, t1), np.maximum(t0, t1)
    par = dvec == 0
    inside = (o >= lo) & (o <= hi)
    tmin = np.where(par, -np.inf if inside else np.inf, tmin)
    tmax = np.where(par, np.inf if inside else -np.inf, tmax)
    return tmin, tmax


def render_scene(
    scene: Scene,
    *,
    texture_fraction: float = 1.0,
    noise_px: float = 0.0,
    outlier_fraction: float = 0.0,
    rng: int | np.random.Generator | None = 0,
) -> RenderedScene:
    """Ray-cast ``scene`` into a disparity map at the calibration's size.

    Parameters
    ----------
    texture_fraction : float
        Fraction of pixels (chosen at random) that carry a disparity, as a sparse matcher.
    noise_px : float
        Standard deviation of Gaussian noise added to the disparity, pixels.
    outlier_fraction : float
        Fraction of the textured pixels replaced by a uniformly random disparity.
    rng : int or Generator
        Seed or generator for the texture, noise and outliers.

    Returns
    -------
    RenderedScene
        ``labels`` are the truth of each pixel's surface, for the textured pixels (0 elsewhere);
        outliers keep the label of the surface they replace.
    """
    if not 0 <= texture_fraction <= 1 or noise_px < 0 or not 0 <= outlier_fraction <= 1:
        raise InputError("texture_fraction and outlier_fraction in [0, 1], noise_px >= 0")
    rng = np.random.default_rng(rng)
    c = scene.calibration
    rows, cols = c.height, c.width
    dx, dy, dz = _rays(scene)
    hits = _Hits(np.full((rows, cols), np.inf), np.zeros((rows, cols), np.uint8),
                 np.full((rows, cols), np.nan))
    in_pit = _cast_floor(scene, dx, dy, dz, hits)
    _cast_pits(scene, dx, dy, dz, in_pit, hits)
    _cast_boxes(scene, dx, dy, dz, hits)
    _cast_wall(scene, dy, dz, hits)
    # The camera's z axis is the ray's depth because the ray has unit z in camera coordinates.
    with np.errstate(divide="ignore"):
        d_true = np.where(np.isfinite(hits.t), c.f * c.baseline / hits.t, np.nan)
    d, textured = _sample(d_true, rng, texture_fraction, noise_px, outlier_fraction)
    label = hits.label
    label[~textured] = 0
    return RenderedScene(fmt.from_float(d, min_valid=0.0), label, d_true, hits.hag)


@dataclass
class _Hits:
    """The nearest surface so far along each pixel's ray."""

    t: np.ndarray  # ray parameter (camera depth) of the hit, inf = none
    label: np.ndarray  # its surface code
    hag: np.ndarray  # its height above the ground, m


def _rays(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each pixel's ray in the world (x right, y up, z forward; camera at (0, h, 0)), with
    unit z in camera coordinates so that the ray parameter is the camera depth."""
    c = scene.calibration
    rows, cols = c.height, c.width
    u, v = np.meshgrid(np.arange(cols, dtype=np.float64), np.arange(rows, dtype=np.float64))
    rx, ry = (u - c.cx) / c.f, (v - c.cy) / c.f
    if scene.roll_deg:
        a = math.radians(scene.roll_deg)
        rx, ry = math.cos(a) * rx - math.sin(a) * ry, math.sin(a) * rx + math.cos(a) * ry
    p = math.radians(scene.pitch_deg)
    dx = rx
    dy = -ry * math.cos(p) - math.sin(p)
    dz = -ry * math.sin(p) + math.cos(p)
    return dx, dy, dz


def _cast_floor(scene: Scene, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray,
                hits: _Hits) -> np.ndarray:
    """The floor outside the pits; returns the rays that fall into a pit's opening."""
    h = scene.height_m
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(dy < 0, -h / dy, np.inf)
    with np.errstate(invalid="ignore"):
        xf, zf = dx * t_floor, dz * t_floor
    in_pit = np.zeros(dx.shape, bool)
    for pit in scene.pits:
        in_pit |= (xf >= pit.x[0]) & (xf <= pit.x[1]) & (zf >= pit.z[0]) & (zf <= pit.z[1])
    floor_ok = np.isfinite(t_floor) & ~in_pit
    hits.t = np.where(floor_ok, t_floor, hits.t)
    hits.label[floor_ok] = 1
    hits.hag[floor_ok] = 0.0
    return in_pit


def _cast_pits(scene: Scene, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray,
               in_pit: np.ndarray, hits: _Hits) -> None:
    h = scene.height_m
    for pit in scene.pits:
        # Inside the pit: a box from -depth to 0 seen from inside (nearest exit is the hit).
        tx0, tx1 = _slab(0.0, dx, pit.x[0], pit.x[1])
        ty0, ty1 = _slab(h, dy, -pit.depth, 0.0)
        tz0, tz1 = _slab(0.0, dz, pit.z[0], pit.z[1])
        t_exit = np.minimum(np.minimum(tx1, ty1), tz1)
        t_enter = np.maximum(np.maximum(tx0, ty0), tz0)
        hit = in_pit & (t_exit >= t_enter) & (t_exit > 0) & (t_exit < hits.t)
        hits.t = np.where(hit, t_exit, hits.t)
        hits.label[hit] = 3
        hits.hag[hit] = h + dy[hit] * t_exit[hit]


def _cast_boxes(scene: Scene, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray,
                hits: _Hits) -> None:
    h = scene.height_m
    for box in scene.boxes:
        tx0, tx1 = _slab(0.0, dx, box.x[0], box.x[1])
        ty0, ty1 = _slab(h, dy, 0.0, box.height)
        tz0, tz1 = _slab(0.0, dz, box.z[0], box.z[1])
        t_in = np.maximum(np.maximum(tx0, ty0), tz0)
        t_out = np.minimum(np.minimum(tx1, ty1), tz1)
        hit = (t_in <= t_out) & (t_in > 0) & (t_in < hits.t)
        hits.t = np.where(hit, t_in, hits.t)
        hits.label[hit] = 2
        hits.hag[hit] = h + dy[hit] * t_in[hit]


def _cast_wall(scene: Scene, dy: np.ndarray, dz: np.ndarray, hits: _Hits) -> None:
    if scene.wall_z is None:
        return
    with np.errstate(divide="ignore", invalid="ignore"):
        t_wall = np.where(dz > 0, scene.wall_z / dz, np.inf)
    hit = (t_wall > 0) & (t_wall < hits.t)
    hits.t = np.where(hit, t_wall, hits.t)
    hits.label[hit] = 2
    hits.hag[hit] = scene.height_m + dy[hit] * t_wall[hit]


def _sample(d_true: np.ndarray, rng: np.random.Generator, texture_fraction: float,
            noise_px: float, outlier_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """What a sparse, noisy matcher would report: the disparity (NaN where none) and the
    textured pixels. The draws are, in order: texture, noise, outlier choice, outlier values."""
    rows, cols = d_true.shape
    d = d_true.copy()
    textured = rng.random((rows, cols)) < texture_fraction
    textured &= np.isfinite(d)
    if noise_px > 0:
        d = d + rng.normal(0.0, noise_px, d.shape)
    if outlier_fraction > 0:
        out = textured & (rng.random((rows, cols)) < outlier_fraction)
        finite = d_true[np.isfinite(d_true)]
        top = float(finite.max()) if finite.size else 1.0
        d[out] = rng.uniform(0.0, top, int(out.sum()))
    d[~textured] = np.nan
    return d, textured


def default_scene(width: int = 640, height: int = 400) -> Scene:
    """A small robot's view: camera 0.5 m up, pitched 10 degrees down, two boxes and a pit."""
    s = width / 640.0
    calib = StereoCalibration(
        f=400.0 * s, cx=width / 2.0, cy=height / 2.0, baseline=0.1, width=width, height=height
    )
    return Scene(
        calibration=calib, height_m=0.5, pitch_deg=10.0,
        boxes=(Box(x=(-0.9, -0.4), z=(1.6, 2.0), height=0.45), Box(x=(0.3, 0.7), z=(2.4, 2.8), height=0.6)),
        pits=(Pit(x=(-0.2, 0.3), z=(1.1, 1.4), depth=0.3),),
    )
