"""Named outdoor mission worlds: slopes, rough ground, curbs, holes, drops and stairs down.

Each world is drawn from a seed around a search pattern (so its hazards lie on or beside the
pattern's legs), and is listed by name in :data:`MISSION_WORLDS` for ``stereotrav run --world
NAME`` and ``sim://?world=NAME``:

``flat``     the quick default: flat field, boxes on the legs (:func:`robot.simulation.mission_scene`)
``hills``    ridges and ditches up to 15 degrees across the legs (some crossed at an angle), a rough patch
``rough``    rough patches on the legs, curbs beside them
``holes``    a hole and a drop (a pit with a ledge) on the legs, flat ground
``terrain``  all of it: slopes, rough ground, a hole and a drop on the legs, curbs beside
``stairs``   a flight of stairs going down across the robot's way, 1.6-2.2 m ahead

The ground is grass, gravel or dirt (real photographs, :mod:`robot.sim.textures`). Hazards are
:class:`~robot.sim.scene.HoleSpec` (``kind`` ``hole``, ``drop`` or ``stairs``: every step of a
staircase is one more nested drop), :class:`~robot.sim.scene.HillSpec` and
:class:`~robot.sim.scene.PatchSpec`; :func:`negative_obstacles_on_path` lists the ones the robot
must detour around (or stop before).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .errors import SceneError
from .scene import HillSpec, HoleSpec, ObstacleSpec, PatchSpec, SceneSpec, random_lighting

MISSION_WORLDS = ("flat", "hills", "rough", "holes", "terrain", "stairs")
#: Slopes on the pattern stay within what the robot climbs (its limit is 30 degrees).
MAX_SLOPE_DEG = 15.0


def _legs(pts: np.ndarray, min_len: float) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(pts[i], pts[i + 1]) for i in range(len(pts) - 1)
            if np.linalg.norm(pts[i + 1] - pts[i]) >= min_len]


def distance_to_polyline(q: np.ndarray, pts: np.ndarray) -> float:
    """Distance (m) of point ``q`` (2,) from the polyline ``pts`` (N, 2)."""
    best = math.inf
    for a, b in zip(pts[:-1], pts[1:]):
        ab = b - a
        t = float(np.clip(np.dot(q - a, ab) / max(np.dot(ab, ab), 1e-12), 0, 1))
        best = min(best, float(np.linalg.norm(q - (a + t * ab))))
    return best


def _rect_across(a: np.ndarray, b: np.ndarray, t: float, along: float, across: float,
                 ) -> tuple[float, float, float, float]:
    """Axis-aligned box centred on the leg ``a -> b`` at distance ``t`` from ``a``: ``along``
    metres along the leg, ``across`` metres across it (legs of these patterns are axis-aligned)."""
    d = (b - a) / np.linalg.norm(b - a)
    c = a + t * d
    hx, hy = (along / 2, across / 2) if abs(d[0]) >= abs(d[1]) else (across / 2, along / 2)
    return float(c[0] - hx), float(c[0] + hx), float(c[1] - hy), float(c[1] + hy)


def _hazard_on_leg(rng: np.random.Generator, leg: tuple[np.ndarray, np.ndarray], kind: str,
                   offset: float = 0.0) -> HoleSpec:
    a, b = leg
    seg = float(np.linalg.norm(b - a))
    if kind == "hole":
        along, across, depth = (float(rng.uniform(0.4, 0.55)), float(rng.uniform(0.45, 0.6)),
                                float(rng.uniform(0.2, 0.3)))
    else:  # a drop: a pit with a ledge across the leg, too deep to climb out of
        along, across, depth = (float(rng.uniform(0.7, 0.9)), float(rng.uniform(0.7, 0.9)),
                                float(rng.uniform(0.3, 0.45)))
    lo = 1.2 + along / 2
    t = float(rng.uniform(lo, max(lo, seg - 1.0 - along / 2)))
    x0, x1, y0, y1 = _rect_across(a, b, t, along, across)
    d = (b - a) / seg
    n = np.array([-d[1], d[0]]) * offset
    return HoleSpec(x0 + n[0], x1 + n[0], y0 + n[1], y1 + n[1], depth, kind=kind)


def _hills(rng: np.random.Generator, legs: list, n: int) -> list[HillSpec]:
    """Ridges and ditches across legs: driven over, a ramp up to 15 degrees and down again
    (the body pitches), crossed at an angle also a side slope (it rolls)."""
    out: list[HillSpec] = []
    for a, b in legs[:n]:
        seg = float(np.linalg.norm(b - a))
        d = (b - a) / seg
        c = a + float(rng.uniform(0.35, 0.65)) * seg * d
        sigma = float(rng.uniform(0.45, 0.7))
        slope = float(rng.uniform(10.0, MAX_SLOPE_DEG))
        h = math.tan(math.radians(slope)) * sigma / math.exp(-0.5)
        # The ridge runs across the leg, turned up to 25 degrees off square (a side slope).
        yaw = math.atan2(d[1], d[0]) + math.pi / 2 + float(rng.uniform(-0.45, 0.45))
        out.append(HillSpec(float(c[0]), float(c[1]), h * (1 if rng.uniform() < 0.7 else -1),
                            sigma, length=float(rng.uniform(3.0, 5.0)), yaw=yaw))
    return out


def _curbs(rng: np.random.Generator, pts: np.ndarray, n: int) -> list[ObstacleSpec]:
    out: list[ObstacleSpec] = []
    lo, hi = pts.min(axis=0) - 2.0, pts.max(axis=0) + 2.0
    tries = 0
    while len(out) < n and tries < 200:
        tries += 1
        c = rng.uniform(lo, hi)
        length = float(rng.uniform(0.8, 1.6))
        if distance_to_polyline(c, pts) < 0.9 + length / 2:
            continue
        out.append(ObstacleSpec("curb", float(c[0]), float(c[1]), float(rng.uniform(-0.3, 0.3)),
                                (0.2, length, float(rng.uniform(0.06, 0.12))),
                                texture="concrete", role="distractor"))
    return out


def _patches(rng: np.random.Generator, legs: list, n: int) -> list[PatchSpec]:
    out = []
    for k in range(min(n, len(legs))):
        a, b = legs[k]
        seg = float(np.linalg.norm(b - a))
        t = float(rng.uniform(0.4, 0.6)) * seg
        x0, x1, y0, y1 = _rect_across(a, b, t, min(seg * 0.6, 2.0), 1.6)
        out.append(PatchSpec(x0, x1, y0, y1, float(rng.uniform(0.012, 0.02))))
    return out


def terrain_scene(name: str, seed: int, pattern_points: np.ndarray) -> SceneSpec:
    """The outdoor world ``name`` (one of :data:`MISSION_WORLDS` except ``flat``) for ``seed``
    around the pattern ``pattern_points`` (N, 2), robot at the origin facing +x."""
    if name not in MISSION_WORLDS or name == "flat":
        raise SceneError(f"terrain world must be one of {', '.join(MISSION_WORLDS[1:])}, got {name!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x7E44, len(name)]))
    pts = np.asarray(pattern_points, float).reshape(-1, 2)
    ground = str(rng.choice(["grass", "gravel", "dirt"]))
    lighting = random_lighting(rng, "outdoor")
    # Shadows cast by the sun into a hole would be a give-away no real hole promises.
    lighting = replace(lighting, shadow=False)
    legs = _legs(pts, 2.4)
    order = [legs[int(i)] for i in rng.permutation(len(legs))] if legs else []
    hills: list[HillSpec] = []
    patches: list[PatchSpec] = []
    holes: list[HoleSpec] = []
    obstacles: list[ObstacleSpec] = []
    if name in ("hills", "terrain"):
        short = _legs(pts, 1.0)
        hills = _hills(rng, [short[int(i)] for i in rng.permutation(len(short))],
                       3 if name == "hills" else 1)
    if name in ("hills", "rough", "terrain"):
        patches = _patches(rng, order[::-1] or _legs(pts, 0.5), 2 if name == "rough" else 1)
    if name in ("rough", "terrain"):
        obstacles += _curbs(rng, pts, 3)
    if name in ("holes", "terrain"):
        if not order:
            raise SceneError("the pattern has no leg of 2.4 m or more to put a hole on")
        holes.append(_hazard_on_leg(rng, order[0], "hole"))
        holes.append(_hazard_on_leg(rng, order[1 % len(order)], "drop"))
        if len(order) == 1:  # both on one leg: move the drop to its far end
            holes[1] = _hazard_on_leg(rng, order[0], "drop")
    if name == "stairs":
        edge = float(rng.uniform(1.6, 2.2))
        n, tread, riser = int(rng.integers(4, 7)), float(rng.uniform(0.26, 0.32)), float(rng.uniform(0.14, 0.18))
        width = float(rng.uniform(6.0, 9.0))
        holes = [HoleSpec(edge + k * tread, edge + 8.0, -width / 2, width / 2, riser, kind="stairs")
                 for k in range(n)]
        obstacles += _curbs(rng, np.array([[0.0, 0.0], [edge - 1.0, 0.0]]), 2)
    lo = np.minimum(pts.min(axis=0), 0.0) - 2.0
    hi = np.maximum(pts.max(axis=0), 0.0) + 3.0
    fine = (float(lo[0]), float(max(hi[0], 7.0)), float(min(lo[1], -4.0)), float(max(hi[1], 4.0)))
    return SceneSpec(setting="outdoor", ground=ground, terrain="rough" if patches else
                     ("sloped" if hills else "flat"), roughness=0.0, slope_deg=0.0,
                     bumps=int(rng.integers(0, 2**31 - 1)), obstacles=tuple(obstacles),
                     holes=tuple(holes), lighting=lighting, hills=tuple(hills),
                     patches=tuple(patches), fine_area=fine)


def negative_obstacles_on_path(scene: SceneSpec, pattern_points: np.ndarray,
                               margin: float = 0.0) -> list[HoleSpec]:
    """Holes, drops and stairs that the pattern's legs cross (within ``margin`` metres)."""
    pts = np.asarray(pattern_points, float).reshape(-1, 2)
    dense = []
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(2, int(np.linalg.norm(b - a) / 0.02))
        dense.append(a + np.linspace(0, 1, n)[:, None] * (b - a))
    q = np.concatenate(dense) if dense else pts
    out = []
    for h in scene.holes:
        inside = ((q[:, 0] > h.x0 - margin) & (q[:, 0] < h.x1 + margin) &
                  (q[:, 1] > h.y0 - margin) & (q[:, 1] < h.y1 + margin))
        if inside.any():
            out.append(h)
    return out


def path_entered(hole: HoleSpec, path: np.ndarray, margin: float = 0.0) -> bool:
    """Whether any point of ``path`` (N, 2+) lies inside ``hole``'s footprint grown by ``margin``."""
    q = np.asarray(path, float).reshape(-1, np.asarray(path).shape[-1] if np.ndim(path) == 2 else 2)
    if len(q) == 0:
        return False
    return bool(np.any((q[:, 0] > hole.x0 - margin) & (q[:, 0] < hole.x1 + margin) &
                       (q[:, 1] > hole.y0 - margin) & (q[:, 1] < hole.y1 + margin)))


def coverage_bound(scene: SceneSpec, pattern_points: np.ndarray, clearance_m: float,
                   radius_m: float = 0.35, step_m: float = 0.05) -> float:
    """The best strict coverage any path could reach whose centre keeps ``clearance_m`` from
    every hole, drop or stair (their footprints; 0: merely not over them): the share of the
    pattern's samples (every ``step_m``) with such a point within ``radius_m``. A turn in place
    needs the body's half-diagonal (0.26 m for the default body) clear of a hole."""
    pts = np.asarray(pattern_points, float).reshape(-1, 2)
    samples = [pts[0]]
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step_m)))
        samples.extend(a + np.linspace(0, 1, n + 1)[1:, None] * (b - a))
    s = np.asarray(samples)
    r = np.sqrt(np.linspace(0.0, 1.0, 24))[1:] * radius_m
    ang = np.linspace(0.0, 2 * math.pi, 48, endpoint=False)
    disc = np.concatenate([[[0.0, 0.0]], (r[:, None, None] * np.stack(
        [np.cos(ang), np.sin(ang)], axis=1)[None]).reshape(-1, 2)])
    q = s[:, None, :] + disc[None]
    blocked = np.zeros(q.shape[:2], bool)
    for h in scene.holes:
        dx = np.maximum(np.maximum(h.x0 - q[..., 0], q[..., 0] - h.x1), 0.0)
        dy = np.maximum(np.maximum(h.y0 - q[..., 1], q[..., 1] - h.y1), 0.0)
        inside = (q[..., 0] > h.x0) & (q[..., 0] < h.x1) & (q[..., 1] > h.y0) & (q[..., 1] < h.y1)
        blocked |= inside | (np.hypot(dx, dy) < clearance_m)
    return float((~blocked).any(axis=1).mean())
