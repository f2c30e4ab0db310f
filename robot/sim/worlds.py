"""Ready-made drivable worlds from a seed: ``indoor`` room, ``outdoor`` field, walled ``arena``,
``obstacle-course`` (a 16 m walled square for search patterns, with one obstacle straight
ahead of the start so that a robot driving off meets it within seconds), and the outdoor
terrain worlds of :mod:`robot.sim.missions` (``hills``, ``rough``, ``holes``, ``terrain``,
``stairs``).

The robot starts at the origin facing +x with a clear disc around it; obstacles are scattered
beyond. These are what ``sim://`` and the closed-loop robot run use.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .body import BodyConfig
from .errors import SceneError
from .rig import RigConfig
from .scene import ObstacleSpec, SceneSpec, random_ground, random_obstacle
from .world import SimWorld

from .missions import MISSION_WORLDS, terrain_scene

#: The outdoor terrain worlds of :mod:`robot.sim.missions` are drivable worlds too (laid out
#: around the default expanding-square search: 2 m spacing, 6 legs).
TERRAIN_KINDS = tuple(n for n in MISSION_WORLDS if n != "flat")
WORLD_KINDS = ("indoor", "outdoor", "arena", "obstacle-course") + TERRAIN_KINDS


def default_pattern_points() -> np.ndarray:
    """Corner points of the main job's default search (expanding square, 2 m, 6 legs)."""
    from firmware_link.patterns import PatternKind, SearchPattern, waypoints

    return np.asarray(waypoints(SearchPattern(PatternKind.EXPANDING_SQUARE, 2.0, 6, 0.3, 0.0)), float)


def world_scene(seed: int, kind: str = "indoor", clear_radius: float = 1.0) -> SceneSpec:
    """The scene of world ``kind`` for ``seed`` (flat ground, so the body drives cleanly)."""
    if kind not in WORLD_KINDS:
        raise SceneError(f"world must be one of {', '.join(WORLD_KINDS)}, got {kind!r}")
    if kind in TERRAIN_KINDS:
        return terrain_scene(kind, seed, default_pattern_points())
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x5157]))
    base = random_ground(rng, "outdoor" if kind == "outdoor" else "indoor")
    base = replace(base, terrain="flat", roughness=0.0, slope_deg=0.0)
    obstacles: list[ObstacleSpec] = []
    if kind in ("arena", "obstacle-course"):
        half = 6.0 if kind == "arena" else 8.0
        base = replace(base, room=(-half, half, -half, half))
        extent, n = half - 0.5, (14 if kind == "arena" else 18)
        if kind == "obstacle-course":
            obstacles.append(random_obstacle(rng, 1.6, float(rng.uniform(-0.1, 0.1)),
                                             kind="box", min_height=0.3, role="target"))
    elif kind == "indoor":
        x0, x1, y0, y1 = base.room or (-2, 6, -3, 3)
        base = replace(base, room=(min(x0, -2.0), max(x1, 6.0), min(y0, -3.0), max(y1, 3.0)))
        extent, n = 5.0, 8
    else:
        extent, n = 12.0, 20
    room = base.room
    while len(obstacles) < n:
        x, y = (float(v) for v in rng.uniform(-extent, extent, 2))
        if room is not None and not (room[0] + 0.6 < x < room[1] - 0.6 and
                                     room[2] + 0.6 < y < room[3] - 0.6):
            continue
        o = random_obstacle(rng, x, y, max_height=1.2)
        if math.hypot(o.x, o.y) - 0.5 * math.hypot(o.size[0], o.size[1]) < clear_radius:
            continue
        obstacles.append(o)
    return replace(base, obstacles=tuple(obstacles))


def build_world(seed: int, kind: str = "indoor", *, rig: RigConfig | None = None,
                robot: BodyConfig | bool = True) -> SimWorld:
    """A :class:`SimWorld` of ``kind`` for ``seed`` with the robot at the origin."""
    rig = rig or RigConfig()
    body = robot if isinstance(robot, BodyConfig) else BodyConfig()
    if robot is not False:
        rig = rig.with_(mount_x=body.length / 2)
    return SimWorld(world_scene(seed, kind), rig, robot=robot, rng=seed)
