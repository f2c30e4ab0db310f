"""What a turn in place sweeps, and whether the robot has looked at all of it.

A turn on the spot swings the body's corners through a disc of half its diagonal (0.26 m for
the 0.40 x 0.34 m base) while the camera looks only ahead, and not nearer than its blind zone
(~0.5 m): the ground a corner swings over is never in view during the turn. It may have been
in view *before*: :class:`SweepMemory` keeps, on the odometry frame, the corridors recent frames
saw clear (the camera's pose and how far ahead the nearest standing obstacle was) and the
footprints the body itself stood on. :meth:`SweepMemory.unseen` counts the points of a turn's
sweep (the body outline at each step of the turn, outside its present footprint) that lie in
none of them. Pure: odometry in, counts out (drift moves the memory with the odometry, so it
is no better than the odometry over the few metres it keeps).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SweepParams:
    length_m: float = 0.40         # the body, centred on the odometry point
    width_m: float = 0.34
    camera_ahead_m: float = 0.2
    blind_m: float = 0.49          # nothing nearer than this ahead of the camera is seen
    corridor_half_m: float = 0.25  # what a frame's verdict covers to each side
    range_m: float = 3.0           # a clear corridor counts this far at most
    tolerance_m: float = 0.03      # points this close to a seen area count as seen
    step_rad: float = 0.1
    keep: int = 400                # views and footprints kept (40 s at 10 frames/s)


class SweepMemory:
    """Recent clear corridors and body footprints (see the module docstring)."""

    def __init__(self, params: SweepParams | None = None) -> None:
        self.p = params or SweepParams()
        self.views: deque[tuple[float, float, float, float]] = deque(maxlen=self.p.keep)
        self.poses: deque[tuple[float, float, float]] = deque(maxlen=self.p.keep)
        #: the pose of the latest frame added (None: none yet)
        self.last: tuple[float, float, float] | None = None

    def clear(self) -> None:
        self.views.clear()
        self.poses.clear()
        self.last = None

    def add(self, x: float, y: float, th: float, clear_m: float | None) -> None:
        """One frame at odometry pose ``(x, y, th)``; ``clear_m`` the distance ahead of the
        camera to the nearest obstacle in the corridor (inf: none; None or nan: not known,
        so nothing is added)."""
        self.last = (float(x), float(y), float(th))
        if not self.poses or math.hypot(x - self.poses[-1][0], y - self.poses[-1][1]) > 0.02 \
                or abs(th - self.poses[-1][2]) > 0.05:
            self.poses.append((x, y, th))
        if clear_m is None or math.isnan(clear_m):
            return
        c = min(float(clear_m), self.p.range_m)
        if c > self.p.blind_m:
            a = self.p.camera_ahead_m
            self.views.append((x + a * math.cos(th), y + a * math.sin(th), th, c))

    def _outline(self) -> np.ndarray:
        p = self.p
        hx, hy = p.length_m / 2, p.width_m / 2
        u = np.linspace(-hx, hx, 6)
        v = np.linspace(-hy, hy, 5)
        pts = [(x, s * hy) for x in u for s in (-1, 1)] + [(s * hx, y) for y in v for s in (-1, 1)]
        return np.asarray(pts, float)

    def sweep_points(self, x: float, y: float, th: float, delta: float) -> np.ndarray:
        """World points of the body outline over a turn by ``delta`` from ``th`` (outside the
        footprint it has now)."""
        out = self._outline()
        n = max(1, int(math.ceil(abs(delta) / self.p.step_rad)))
        angles = th + np.linspace(0.0, delta, n + 1)[1:]
        c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
        px = (x + c * out[:, 0] - s * out[:, 1]).ravel()
        py = (y + s * out[:, 0] + c * out[:, 1]).ravel()
        keep = ~self._in_body(px, py, x, y, th, -0.005)
        return np.stack([px[keep], py[keep]], axis=1)

    def _in_body(self, px, py, x, y, th, grow: float) -> np.ndarray:
        c, s = math.cos(th), math.sin(th)
        u, v = c * (px - x) + s * (py - y), -s * (px - x) + c * (py - y)
        return (np.abs(u) <= self.p.length_m / 2 + grow) & (np.abs(v) <= self.p.width_m / 2 + grow)

    def unseen(self, x: float, y: float, th: float, delta: float) -> int:
        """How many sampled points of a turn in place by ``delta`` (rad) from pose
        ``(x, y, th)`` lie neither in a corridor a recent frame saw clear nor under a
        footprint the body stood on."""
        pts = self.sweep_points(x, y, th, delta)
        if not len(pts):
            return 0
        seen = np.zeros(len(pts), bool)
        tol = self.p.tolerance_m
        for bx, by, bth in self.poses:
            seen |= self._in_body(pts[:, 0], pts[:, 1], bx, by, bth, tol)
        if self.views:
            v = np.asarray(self.views, float)
            dx = pts[:, 0:1] - v[None, :, 0]
            dy = pts[:, 1:2] - v[None, :, 1]
            c, s = np.cos(v[:, 2])[None], np.sin(v[:, 2])[None]
            f, lat = c * dx + s * dy, -s * dx + c * dy
            ok = (f >= self.p.blind_m - tol) & (f <= v[None, :, 3]) & \
                (np.abs(lat) <= self.p.corridor_half_m + tol)
            seen |= ok.any(axis=1)
        return int(np.count_nonzero(~seen))
