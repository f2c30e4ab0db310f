"""Scene descriptions: plain frozen values that say what a world contains, and seeded generators.

A :class:`SceneSpec` is everything needed to rebuild a world exactly: the ground (texture,
terrain shape, roughness, slope, holes), the obstacles (kind, pose, size, texture or
``pybullet_data`` model), the lighting, and the robot's start pose. It round-trips through
``to_dict``/``from_dict`` (JSON), so a dataset records each scene it rendered.

World frame: x forward from the robot start, y to the left, z up, metres; yaw in radians.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from .errors import SceneError
from .textures import GROUND_INDOOR, GROUND_OUTDOOR, TEXTURES

#: Obstacle kinds: shapes we build, plus models from ``pybullet_data``.
OBSTACLE_KINDS = ("box", "wall", "curb", "cylinder", "object")

#: ``pybullet_data`` models used as "object" obstacles: file -> short name.
PYBULLET_OBJECTS: dict[str, str] = {
    "duck_vhacd.urdf": "duck",
    "teddy_large.urdf": "teddy",
    "table/table.urdf": "table",
    "r2d2.urdf": "r2d2",
    "soccerball.urdf": "ball",
    "objects/mug.urdf": "mug",
    **{f"random_urdfs/{k:03d}/{k:03d}.urdf": f"random{k:03d}" for k in range(0, 60, 3)},
}


@lru_cache(maxsize=None)
def object_aabb(model: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Native axis-aligned bounds ``(lo, hi)`` in metres of a ``pybullet_data`` model.

    Measured once per process in a throw-away private client, so scene drawing knows an
    object's footprint before any world is built (a table is wider than it is tall).
    """
    import pybullet as p
    import pybullet_data

    if model not in PYBULLET_OBJECTS:
        raise SceneError(f"unknown object model {model!r}")
    client = p.connect(p.DIRECT)
    try:
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
        bid = p.loadURDF(model, [0, 0, 0], [0, 0, 0, 1], useFixedBase=True,
                         physicsClientId=client)
        boxes = [p.getAABB(bid, j, physicsClientId=client)
                 for j in range(-1, p.getNumJoints(bid, physicsClientId=client))]
    finally:
        p.disconnect(physicsClientId=client)
    lo = np.min([b[0] for b in boxes], axis=0)
    hi = np.max([b[1] for b in boxes], axis=0)
    return (tuple(float(v) for v in lo), tuple(float(v) for v in hi))  # type: ignore[return-value]


def object_extent(model: str) -> tuple[float, float, float]:
    """Native size ``(x, y, z)`` in metres of a ``pybullet_data`` model."""
    lo, hi = object_aabb(model)
    return tuple(max(h - low, 1e-3) for low, h in zip(lo, hi, strict=True))  # type: ignore[return-value]


@dataclass(frozen=True)
class ObstacleSpec:
    """One obstacle standing on the ground.

    ``size`` is ``(length_x, width_y, height)`` in metres for box-like kinds, ``(d, d, h)``
    for cylinders (``d`` the diameter), and the scaled size of an object model (scaled
    uniformly so that its height matches ``size[2]``). ``x, y`` is the footprint centre, ``yaw`` the
    rotation about z. ``model`` is the ``pybullet_data`` file for kind ``object``.
    """

    kind: str
    x: float
    y: float
    yaw: float
    size: tuple[float, float, float]
    texture: str = "cardboard"
    rgba: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    model: str = ""
    role: str = "distractor"

    def __post_init__(self) -> None:
        if self.kind not in OBSTACLE_KINDS:
            raise SceneError(f"obstacle kind must be one of {OBSTACLE_KINDS}, got {self.kind!r}")
        if len(self.size) != 3 or min(self.size) <= 0:
            raise SceneError(f"obstacle size must be three positive metres, got {self.size!r}")
        if self.kind == "object" and self.model not in PYBULLET_OBJECTS:
            raise SceneError(f"object model {self.model!r} is not one of PYBULLET_OBJECTS")
        if self.texture not in TEXTURES:
            raise SceneError(f"unknown texture {self.texture!r}")

    @property
    def label_kind(self) -> str:
        """Kind as written to labels.csv (objects by model name)."""
        return PYBULLET_OBJECTS[self.model] if self.kind == "object" else self.kind


@dataclass(frozen=True)
class HoleSpec:
    """A negative obstacle: the ground inside ``[x0, x1] x [y0, y1]`` lies ``depth`` lower.

    A hole spanning the whole width and running to the far edge is a drop (a step down).
    """

    x0: float
    x1: float
    y0: float
    y1: float
    depth: float
    kind: str = "hole"

    def __post_init__(self) -> None:
        if not (self.x1 > self.x0 and self.y1 > self.y0 and self.depth > 0):
            raise SceneError(f"hole needs x1 > x0, y1 > y0, depth > 0: {self}")


@dataclass(frozen=True)
class HillSpec:
    """A smooth hill (``height`` > 0) or hollow (< 0) around ``(x, y)``: a Gaussian profile
    ``height * exp(-a^2 / (2 sigma^2))`` across its ridge line, which runs ``length`` metres
    in direction ``yaw`` (0 = a round hill) and rounds off the same way at its ends. Its
    steepest slope is ``0.61 * |height| / sigma``; driven across, a long ridge is a ramp up
    and down with little sideways curvature."""

    x: float
    y: float
    height: float
    sigma: float
    length: float = 0.0
    yaw: float = 0.0

    def __post_init__(self) -> None:
        if not (self.sigma > 0):
            raise SceneError(f"hill sigma must be positive, got {self.sigma!r}")

    @property
    def max_slope_deg(self) -> float:
        return math.degrees(math.atan(math.exp(-0.5) * abs(self.height) / self.sigma))


@dataclass(frozen=True)
class PatchSpec:
    """A rough patch: bumps of ``roughness`` metres (standard deviation) inside
    ``[x0, x1] x [y0, y1]``, fading in over ``fade`` metres at the edges."""

    x0: float
    x1: float
    y0: float
    y1: float
    roughness: float
    fade: float = 0.3

    def __post_init__(self) -> None:
        if not (self.x1 > self.x0 and self.y1 > self.y0 and 0 < self.roughness <= 0.1):
            raise SceneError(f"patch needs x1 > x0, y1 > y0 and 0 < roughness <= 0.1: {self}")


@dataclass(frozen=True)
class Lighting:
    """Directional light (PyBullet Tiny renderer) and exposure of the cameras."""

    direction: tuple[float, float, float] = (0.4, 0.3, 1.0)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.45
    specular: float = 0.05
    shadow: bool = True
    exposure: float = 1.0


@dataclass(frozen=True)
class SceneSpec:
    """Everything a :class:`~robot.sim.world.SimWorld` is built from.

    ``terrain`` is ``"flat"``, ``"sloped"`` or ``"rough"``; ``roughness`` the standard deviation
    of the height field in metres; ``slope_deg``/``slope_dir`` the incline and its downhill-to-
    uphill direction; ``bumps`` the seed of the height field. ``room`` (indoor only) is the
    ``(x_min, x_max, y_min, y_max)`` of walls around the floor, or None outdoors. ``hills``
    and ``patches`` add local slopes and rough ground; ``fine_area`` is where the ground mesh
    is fine (default: the 7.5 x 8 m in front of the origin).
    """

    setting: str = "indoor"
    ground: str = "wood"
    terrain: str = "flat"
    roughness: float = 0.0
    slope_deg: float = 0.0
    slope_dir: float = 0.0
    bumps: int = 0
    obstacles: tuple[ObstacleSpec, ...] = ()
    holes: tuple[HoleSpec, ...] = ()
    lighting: Lighting = field(default_factory=Lighting)
    room: tuple[float, float, float, float] | None = None
    wall_texture: str = "plaster"
    hills: tuple[HillSpec, ...] = ()
    patches: tuple[PatchSpec, ...] = ()
    fine_area: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
        if self.setting not in ("indoor", "outdoor"):
            raise SceneError(f"setting must be 'indoor' or 'outdoor', got {self.setting!r}")
        if self.terrain not in ("flat", "sloped", "rough"):
            raise SceneError(f"terrain must be flat, sloped or rough, got {self.terrain!r}")
        if self.ground not in TEXTURES:
            raise SceneError(f"unknown ground texture {self.ground!r}")
        if not (0 <= self.roughness <= 0.2):
            raise SceneError(f"roughness must be 0..0.2 m, got {self.roughness!r}")
        if not (abs(self.slope_deg) <= 20):
            raise SceneError(f"slope must be within +-20 degrees, got {self.slope_deg!r}")

    @property
    def ground_kind(self) -> str:
        """``"<texture>-<terrain>"`` as written to labels.csv."""
        return f"{self.ground}-{self.terrain}"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SceneSpec:
        try:
            d = dict(data)
            d["obstacles"] = tuple(
                ObstacleSpec(**{**o, "size": tuple(o["size"]), "rgba": tuple(o["rgba"])})
                for o in d.get("obstacles", ())
            )
            d["holes"] = tuple(HoleSpec(**h) for h in d.get("holes", ()))
            d["hills"] = tuple(HillSpec(**h) for h in d.get("hills", ()))
            d["patches"] = tuple(PatchSpec(**h) for h in d.get("patches", ()))
            lt = dict(d.get("lighting", {}))
            for k in ("direction", "color"):
                if k in lt:
                    lt[k] = tuple(lt[k])
            d["lighting"] = Lighting(**lt)
            if d.get("room") is not None:
                d["room"] = tuple(d["room"])
            if d.get("fine_area") is not None:
                d["fine_area"] = tuple(d["fine_area"])
            return cls(**d)
        except TypeError as exc:
            raise SceneError(f"bad scene description: {exc}") from None


# ---------------------------------------------------------------------------------------------
# Seeded generation


def random_lighting(rng: np.random.Generator, setting: str) -> Lighting:
    """Light from a random azimuth, 25..80 degrees up, with ambient/diffuse/exposure spread."""
    az = rng.uniform(-math.pi, math.pi)
    el = math.radians(rng.uniform(25, 80))
    warm = rng.uniform(-0.08, 0.08)
    return Lighting(
        direction=(math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)),
        color=(1.0 + warm, 1.0, 1.0 - warm),
        ambient=float(rng.uniform(0.45, 0.75)),
        diffuse=float(rng.uniform(0.25, 0.6)),
        specular=float(rng.uniform(0.0, 0.15)),
        shadow=bool(rng.uniform() < (0.8 if setting == "outdoor" else 0.5)),
        exposure=float(rng.uniform(0.75, 1.2)),
    )


def _allowed(names: tuple[str, ...], grounds: frozenset[str] | None) -> tuple[str, ...]:
    return names if grounds is None else tuple(n for n in names if n in grounds)


def random_ground(rng: np.random.Generator, setting: str | None = None, *,
                  grounds: frozenset[str] | None = None,
                  exclude_textures: frozenset[str] = frozenset()) -> SceneSpec:
    """A random ground (no obstacles): indoor floors are flat or gently rough; outdoor any.

    ``grounds`` limits the ground texture to those names (the setting follows: grass only
    grows outdoors); ``exclude_textures`` removes textures from every draw, walls included
    (texture hold-outs, see ``robot/sim/DATASET.md``).
    """
    indoor = _allowed(tuple(t for t in GROUND_INDOOR if t not in exclude_textures), grounds)
    outdoor = _allowed(tuple(t for t in GROUND_OUTDOOR if t not in exclude_textures), grounds)
    if setting is None:
        if not indoor or not outdoor:
            setting = "indoor" if indoor else "outdoor"
        else:
            setting = "indoor" if rng.uniform() < 0.5 else "outdoor"
    if not (indoor if setting == "indoor" else outdoor):
        raise SceneError(f"no {setting} ground texture is left after the texture hold-outs")
    if setting == "indoor":
        ground = str(rng.choice(indoor))
        terrain = "flat" if rng.uniform() < 0.8 else "rough"
        rough = float(rng.uniform(0.003, 0.01)) if terrain == "rough" else 0.0
        slope = 0.0
        x1 = float(rng.uniform(4.0, 7.0))
        room = (float(-rng.uniform(1.0, 2.0)), x1, float(-rng.uniform(2.0, 4.0)),
                float(rng.uniform(2.0, 4.0)))
        wall_tex = str(rng.choice(_pick(["plaster", "brick", "concrete", "wood"], exclude_textures)))
    else:
        ground = str(rng.choice(outdoor))
        terrain = str(rng.choice(["flat", "sloped", "rough"], p=[0.25, 0.3, 0.45]))
        rough = float(rng.uniform(0.01, 0.04)) if terrain == "rough" else float(rng.uniform(0, 0.01))
        slope = float(rng.uniform(-10, 10)) if terrain == "sloped" else 0.0
        room = None
        wall_tex = _pick(["brick", "plaster", "concrete"], exclude_textures)[0]
    return SceneSpec(
        setting=setting, ground=ground, terrain=terrain, roughness=rough, slope_deg=slope,
        slope_dir=float(rng.uniform(-0.5, 0.5)), bumps=int(rng.integers(0, 2**31 - 1)),
        lighting=random_lighting(rng, setting), room=room, wall_texture=wall_tex,
    )


_BOX_TEXTURES = ("cardboard", "wood", "metal", "plaster", "concrete")
_ANY_SURFACE = ("cardboard", "metal", "plaster", "concrete", "wood", "brick", "pavers")


def _pick(names: list[str] | tuple[str, ...], exclude: frozenset[str]) -> list[str]:
    """``names`` without the excluded textures; when none is left, any surface texture that is
    not excluded (a hold-out must never fall back to a held-out texture)."""
    kept = [n for n in names if n not in exclude]
    if not kept:
        kept = [n for n in _ANY_SURFACE if n not in exclude]
    if not kept:
        raise SceneError("every obstacle texture is held out")
    return kept


def random_obstacle(
    rng: np.random.Generator, x: float, y: float, *, kind: str | None = None,
    min_height: float = 0.05, max_height: float = 1.5, role: str = "distractor",
    exclude_textures: frozenset[str] = frozenset(),
) -> ObstacleSpec:
    """An obstacle of a random kind whose footprint starts at forward coordinate ``x``.

    ``x`` is where its near face should be when ``yaw`` is near zero; the centre is placed
    half a length further. Heights are drawn from ``[min_height, max_height]`` (log-uniform,
    so curb-high and wall-high are both common).
    """
    kind = kind or str(rng.choice(OBSTACLE_KINDS, p=[0.3, 0.15, 0.1, 0.2, 0.25]))
    lo, hi = max(min_height, 0.03), max(max_height, min_height + 0.01)

    def height(a: float, b: float) -> float:
        a, b = max(a, lo), min(b, hi)
        if b <= a:
            b = a + 0.01
        return float(math.exp(rng.uniform(math.log(a), math.log(b))))

    yaw = float(rng.uniform(-0.5, 0.5))
    tex = str(rng.choice(_pick(_BOX_TEXTURES, exclude_textures)))
    tint = tuple(float(v) for v in rng.uniform(0.6, 1.0, 3)) + (1.0,)
    model = ""
    if kind == "box":
        size = (float(rng.uniform(0.15, 0.6)), float(rng.uniform(0.15, 0.8)), height(0.08, 0.9))
    elif kind == "wall":
        size = (float(rng.uniform(0.08, 0.2)), float(rng.uniform(1.0, 3.0)), height(0.3, 1.5))
        yaw = float(rng.uniform(-0.3, 0.3))
        tex = str(rng.choice(_pick(["brick", "plaster", "concrete"], exclude_textures)))
    elif kind == "curb":
        size = (float(rng.uniform(0.12, 0.3)), float(rng.uniform(1.0, 3.0)), height(0.04, 0.15))
        yaw = float(rng.uniform(-0.2, 0.2))
        tex = str(rng.choice(_pick(["concrete", "pavers"], exclude_textures)))
    elif kind == "cylinder":
        d = float(rng.uniform(0.08, 0.5))
        size = (d, d, height(0.1, 1.2))
        tex = str(rng.choice(_pick(["metal", "concrete", "cardboard", "plaster"], exclude_textures)))
    else:
        model = str(rng.choice(list(PYBULLET_OBJECTS)))
        h = height(0.12, 0.8)
        ex = object_extent(model)
        size = (ex[0] * h / ex[2], ex[1] * h / ex[2], h)
        tint = (1.0, 1.0, 1.0, 1.0)
    # For a yawed box the nearest footprint corner reaches forward of the centre by this much.
    reach = 0.5 * (abs(size[0] * math.cos(yaw)) + abs(size[1] * math.sin(yaw)))
    return ObstacleSpec(kind=kind, x=float(x + reach), y=float(y), yaw=yaw, size=size,
                        texture=tex, rgba=tint, model=model, role=role)
