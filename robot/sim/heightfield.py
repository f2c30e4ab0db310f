"""The simulated ground's shape, analytic and without PyBullet: :class:`Terrain`, the height
field a :class:`~robot.sim.scene.SceneSpec` describes (bumps, rough patches, slope, hills,
holes), which :class:`~robot.sim.world.SimWorld` meshes and stands the robot on, and
:func:`grid_axis`, the mesh's grid (fine near the robot's path, coarser far away)."""

from __future__ import annotations

import math

import numpy as np

from .body import Pose2D
from .scene import SceneSpec


class Terrain:
    """The ground's height field: smooth random bumps (everywhere, or in rough patches), a
    slope, hills and hollows, and holes cut into it."""

    def __init__(self, scene: SceneSpec) -> None:
        self.scene = scene
        rng = np.random.default_rng(scene.bumps)
        k = 24
        lam = np.exp(rng.uniform(math.log(0.25), math.log(4.0), k))
        ang = rng.uniform(0, 2 * math.pi, k)
        self._kx, self._ky = 2 * math.pi / lam * np.cos(ang), 2 * math.pi / lam * np.sin(ang)
        self._ph = rng.uniform(0, 2 * math.pi, k)
        amp = lam / np.sqrt(np.sum(lam**2) / 2.0)  # unit standard deviation overall
        self._unit_amp = amp
        s = math.tan(math.radians(scene.slope_deg))
        self._sx, self._sy = s * math.cos(scene.slope_dir), s * math.sin(scene.slope_dir)

    def height(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Nominal ground height (without holes) at world ``x, y`` (any matching shapes)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        z = self._sx * x + self._sy * y
        if self.scene.roughness > 0 or self.scene.patches:
            arg = x[..., None] * self._kx + y[..., None] * self._ky + self._ph
            field = np.sin(arg) @ self._unit_amp
            rough = np.full(np.broadcast(x, y).shape, float(self.scene.roughness))
            for pt in self.scene.patches:
                wx = np.clip(np.minimum(x - pt.x0, pt.x1 - x) / pt.fade, 0, 1)
                wy = np.clip(np.minimum(y - pt.y0, pt.y1 - y) / pt.fade, 0, 1)
                rough = rough + pt.roughness * wx * wy
            z = z + field * rough
        for h in self.scene.hills:
            c, s = math.cos(h.yaw), math.sin(h.yaw)
            along = (x - h.x) * c + (y - h.y) * s
            across = -(x - h.x) * s + (y - h.y) * c
            along = np.maximum(np.abs(along) - h.length / 2, 0.0)
            z = z + h.height * np.exp(-(along ** 2 + across ** 2) / (2 * h.sigma ** 2))
        return z

    def surface(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height including holes."""
        z = self.height(x, y)
        for h in self.scene.holes:
            z = np.where((x > h.x0) & (x < h.x1) & (y > h.y0) & (y < h.y1), z - h.depth, z)
        return z

    def frame(self, pose: Pose2D, footprint: float = 0.25) -> np.ndarray:
        """Rotation (3, 3) with columns forward, left, up of a robot standing at ``pose``."""
        h = footprint
        dzdx = float(self.height(pose.x + h, pose.y) - self.height(pose.x - h, pose.y)) / (2 * h)
        dzdy = float(self.height(pose.x, pose.y + h) - self.height(pose.x, pose.y - h)) / (2 * h)
        up = np.array([-dzdx, -dzdy, 1.0])
        up /= np.linalg.norm(up)
        heading = np.array([math.cos(pose.yaw), math.sin(pose.yaw), 0.0])
        fwd = heading - up * (heading @ up)
        fwd /= np.linalg.norm(fwd)
        return np.stack([fwd, np.cross(up, fwd), up], axis=1)


def grid_axis(lo: float, hi: float, fine_lo: float, fine_hi: float, step: float,
               extra: list[float], origin: float = 0.0, growth: float = 0.0) -> np.ndarray:
    """Grid coordinates: about ``step`` apart inside the fine band (widening by ``growth`` per
    metre from ``origin``, since far cells cover fewer pixels), geometric growth outside."""
    pts, x = [fine_lo], fine_lo
    while x < fine_hi:
        x = x + step + growth * abs(x - origin)
        pts.append(min(x, fine_hi))
    out = [np.array(pts)]
    for a, b, sign in ((fine_hi, hi, 1), (fine_lo, lo, -1)):
        d, x, more = step + growth * abs(a - origin), a, []
        while sign * (b - x) > 1e-9:
            d *= 1.35
            x = x + sign * d
            more.append(min(x, b) if sign > 0 else max(x, b))
        out.append(np.array(more))
    xs = np.unique(np.concatenate(out + [np.array(extra, float)]))
    return xs[(xs >= lo - 1e-9) & (xs <= hi + 1e-9)]
