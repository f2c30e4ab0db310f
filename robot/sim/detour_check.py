"""A fast kinematic check of the stop/go/detour decider on a mission world's geometry.

The closed loop (:mod:`robot.simulation`) takes about ten minutes of CPU per terrain mission.
This runs the same :class:`~robot.decision.StopGoDecider` and the base's own pattern follower
(:class:`firmware_link.simbase.PatternExecutor`) on a unicycle in a second, with *geometric
eyes* in place of the camera: what the perception stack would report if it were right about
the world's holes and curbs, and blind where it is blind. It checks the planning half alone:
a detour that cannot complete, stay out of the holes, miss the curbs and cover the pattern with
ideal perception will not do it in the closed loop either. It proves nothing about perception.

The eyes (see :class:`GeometricEyes`): a corridor 0.5 m wide from the point below the camera;
nothing nearer than ``blind_m`` is seen; a hole in the corridor nearer than ``reach_m`` vetoes
(the drop latch keeps the veto once its near edge is in the blind zone); a curb seen in the
corridor nearer than the stop distance vetoes, an unseen one does not. The steering's freest
heading ignores holes (the fused map cannot see them: ARCHITECTURE.md). The measured extent of
a hole is its true footprint shortened as the real measure shortens it
(:mod:`robot.negative_extent` on analytic pits: far edge 0.1-0.16 m short, sides 0.05-0.08 m),
open on a side the field of view cuts; the pipeline's far edge (``negative_far_m``) errs long.

Safety from the geometry, every step: ``entered`` (the centre over a hole), ``falls`` (a wheel
contact over a hole), ``collisions`` (the body's rectangle overlapping a curb).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from firmware_link.patterns import SearchPattern, waypoints
from firmware_link.simbase import PatternExecutor

from ..decision import DecisionParams, Inputs, Mode, StopGoDecider
from ..mission import coverage
from .scene import SceneSpec


@dataclass(frozen=True)
class Extent:
    near_m: float
    far_m: float
    left_m: float
    right_m: float
    open_left: bool = False
    open_right: bool = False
    far_long_m: float = math.nan


def _rect(o) -> tuple[float, float, float, float, float]:
    """``(cx, cy, half_x, half_y, yaw)`` of a hole (axis-aligned) or an obstacle."""
    if hasattr(o, "x0"):
        return ((o.x0 + o.x1) / 2, (o.y0 + o.y1) / 2, (o.x1 - o.x0) / 2, (o.y1 - o.y0) / 2, 0.0)
    return (o.x, o.y, o.size[0] / 2, o.size[1] / 2, o.yaw)


def _inside(rect, px: np.ndarray, py: np.ndarray, grow: float = 0.0) -> np.ndarray:
    cx, cy, hx, hy, yaw = rect
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = px - cx, py - cy
    u, v = c * dx + s * dy, -s * dx + c * dy
    return (np.abs(u) < hx + grow) & (np.abs(v) < hy + grow)


@dataclass
class GeometricEyes:
    """What an ideal perception stack would report from a pose (see the module docstring)."""

    scene: SceneSpec
    camera_ahead_m: float = 0.2
    corridor_half_m: float = 0.25
    blind_m: float = 0.49
    reach_m: float = 0.5
    stop_m: float = 0.52
    range_m: float = 3.0
    hfov_deg: float = 72.0
    far_short_m: float = 0.12
    far_long_by_m: float = 0.03   # the pipeline's negative_far_m: +0.03..0.07 on analytic pits
    side_short_m: float = 0.06
    #: False STOPs as the classifier gives them on rough ground: bursts (0.3-2 s) starting at
    #: this rate per second of frames (0: none), from ``seed``.
    false_stops_per_s: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        self.holes = [_rect(h) for h in self.scene.holes]
        self.curbs = [_rect(o) for o in self.scene.obstacles]
        f = np.arange(0.0, self.range_m, 0.02)
        lat = np.arange(-1.5, 1.5001, 0.02)
        self._f, self._l = np.meshgrid(f, lat, indexing="ij")
        self._rng = np.random.default_rng(self.seed)
        self._false_left = 0

    def _world(self, x, y, th, f, lat):
        cx, cy = x + self.camera_ahead_m * math.cos(th), y + self.camera_ahead_m * math.sin(th)
        c, s = math.cos(th), math.sin(th)
        return cx + c * f - s * lat, cy + s * f + c * lat

    def see(self, x: float, y: float, th: float) -> dict:
        f, lat = self._f, self._l
        wx, wy = self._world(x, y, th, f, lat)
        corr = np.abs(lat) <= self.corridor_half_m
        visible = (f >= self.blind_m) & (np.abs(lat) <= f * math.tan(math.radians(self.hfov_deg / 2)))
        traversable, extent, negative_m, obstacle_m = True, None, math.inf, math.inf
        best = None
        for rect in self.holes:
            hit = _inside(rect, wx, wy) & corr
            if not hit.any():
                continue
            if float(f[hit].min()) >= self.reach_m:
                continue   # seen, but not vetoed: the loop measures a hole's extent only then
            traversable = False
            seen_hit = hit & (f >= self.blind_m)
            # the nearest missing ground *seen*: an edge under the blind zone reads at its limit
            near = float(f[seen_hit].min()) if seen_hit.any() else math.inf
            if near < negative_m:
                negative_m = near
                inside = _inside(rect, wx, wy)
                far = float(f[inside & corr].max()) - self.far_short_m
                lats = lat[inside & visible & (f <= far)]
                if lats.size == 0:
                    continue
                left = float(lats.max()) - self.side_short_m
                right = float(-lats.min()) - self.side_short_m
                open_l = bool((inside & ~visible & (lat > 0) & (f >= near) & (f <= far)).any())
                open_r = bool((inside & ~visible & (lat < 0) & (f >= near) & (f <= far)).any())
                best = Extent(near, max(far, near + 0.05), left, right, open_l, open_r,
                              far + self.far_short_m + self.far_long_by_m)
        for rect in self.curbs:
            hit = _inside(rect, wx, wy) & corr & visible
            if hit.any():
                obstacle_m = min(obstacle_m, float(f[hit].min()))
        if obstacle_m < self.stop_m:
            traversable = False
        if self._false_left > 0:
            self._false_left -= 1
            traversable = False
        elif self.false_stops_per_s and self._rng.uniform() < self.false_stops_per_s / 10.0:
            self._false_left = int(self._rng.integers(3, 20))
        return {"traversable": traversable, "negative_extent": best if not traversable else None,
                "obstacle_m": obstacle_m, "best_heading_rad": self._steer(wx, wy, visible)}

    def _steer(self, wx, wy, visible) -> float:
        """The freest of 9 sectors across the view (curbs only: holes look like ground)."""
        half = math.radians(self.hfov_deg / 2)
        blocked = np.zeros_like(visible)
        for rect in self.curbs:
            blocked |= _inside(rect, wx, wy)
        bearing = np.arctan2(self._l, np.maximum(self._f, 1e-6))
        edges = np.linspace(-half, half, 10)
        heads, frees = [], []
        for a, b in zip(edges[:-1], edges[1:]):
            sel = visible & (bearing >= a) & (bearing < b)
            hit = sel & blocked
            frees.append(float(np.hypot(self._f[hit], self._l[hit]).min()) if hit.any()
                         else self.range_m)
            heads.append((a + b) / 2)
        top = max(frees)
        close = [i for i, v in enumerate(frees) if v >= top - max(0.1, 0.05 * top)]
        return heads[min(close, key=lambda i: abs(heads[i]))]


@dataclass
class KinematicResult:
    result: str
    path: np.ndarray
    coverage_strict: float
    entered: int
    falls: int
    collisions: int
    detours: int
    planned_detours: int
    sim_s: float
    modes: list[str] = field(default_factory=list)


def _body_hits(x, y, th, rects, length=0.40, width=0.34) -> bool:
    u = np.linspace(-length / 2, length / 2, 9)
    v = np.linspace(-width / 2, width / 2, 8)
    uu, vv = np.meshgrid(u, v)
    c, s = math.cos(th), math.sin(th)
    px, py = x + c * uu - s * vv, y + s * uu + c * vv
    return any(_inside(r, px, py).any() for r in rects)


def run_kinematic(scene: SceneSpec, pattern: SearchPattern, *, fps: float = 10.0,
                  max_s: float = 400.0, params: DecisionParams | None = None,
                  eyes: GeometricEyes | None = None) -> KinematicResult:
    """The decider and the base's pattern follower on a unicycle through ``scene``.

    Long because it is the whole loop in one place: eyes, inputs, decision, base, safety."""
    eyes = eyes or GeometricEyes(scene)
    dec = StopGoDecider(params or DecisionParams(resume_frames=3, blocked_timeout_s=1.5))
    ex = PatternExecutor(pattern, (0.0, 0.0))
    pts = np.asarray(waypoints(pattern), float)
    x = y = th = 0.0
    v = w = 0.0
    going = False
    path, modes = [(x, y)], []
    entered = falls = collisions = 0
    dt, sub = 1.0 / fps, 5
    t = 0.0
    result = "time limit"
    while t < max_s:
        seen = eyes.see(x, y, th)
        seg = inside = line = None
        if not ex.done:
            line = (tuple(pts[ex.leg]), tuple(pts[ex.leg + 1]))
            a, b = pts[ex.leg], pts[ex.leg + 1]
            seg = float(np.hypot(*(b - a))) - ex.along(x, y)
            if ex.leg + 2 < len(pts):
                u, w2 = b - a, pts[ex.leg + 2] - b
                inside = 1.0 if float(u[0] * w2[1] - u[1] * w2[0]) > 0 else -1.0
        inp = Inputs(now=t, healthy=True, traversable=seen["traversable"],
                     best_heading_rad=seen["best_heading_rad"], obstacle_m=seen["obstacle_m"],
                     odometry_xy=(x, y), odometry_heading=th, pattern_done=ex.done,
                     negative_extent=seen["negative_extent"] if dec.mode is Mode.STOPPED else None,
                     leg_remaining_m=seg, inside_side=inside, leg_line=line)
        cmd = dec.step(inp)
        modes.append(dec.mode.value)
        if dec.mode is Mode.DONE:
            result = "completed"
            break
        if dec.mode is Mode.GAVE_UP:
            result = "gave up"
            break
        if cmd.kind == "stop":
            going, v, w = False, 0.0, 0.0
        elif cmd.kind == "go":
            going = True
        elif cmd.kind == "drive":
            going, v, w = False, cmd.v_mps, cmd.w_radps
        for _ in range(sub):
            if going:
                v, w = ex.command((x, y, th), 1.0, 2.5)
            h = dt / sub
            x += v * math.cos(th) * h
            y += v * math.sin(th) * h
            th = (th + w * h + math.pi) % (2 * math.pi) - math.pi
            path.append((x, y))
            c, s = math.cos(th), math.sin(th)
            wheels = (np.array([x - s * 0.13, x + s * 0.13]), np.array([y + c * 0.13, y - c * 0.13]))
            if any(_inside(r, np.array([x]), np.array([y])).any() for r in eyes.holes):
                entered += 1
            if any(_inside(r, *wheels).any() for r in eyes.holes):
                falls += 1
            if _body_hits(x, y, th, eyes.curbs):
                collisions += 1
        t += dt
    arr = np.asarray(path)
    return KinematicResult(result, arr, coverage(pts, arr, radius_m=0.35).share, entered, falls,
                           collisions, dec.detours, getattr(dec, "planned_detours", 0), t, modes)
