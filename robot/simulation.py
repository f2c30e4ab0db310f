"""Closed-loop simulation: the simulated world, its stereo rig and the simulated base on a real
pseudo-terminal, wired so that the base's motor commands move the PyBullet robot.

The base runs in its own thread (as firmware would, on its own clock) and steps the world
through :class:`PyBulletDrivetrain`; the loop renders frames from the same world through
:class:`LockedSimCamera`. One lock serialises the two, because a PyBullet client is not
thread-safe. Nothing here is a mock: the host talks the real protocol over a real pty.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, replace

import numpy as np

from firmware_link.patterns import SearchPattern, waypoints

from .sim.camera import SimCamera
from .sim.rig import RigConfig
from .sim.scene import ObstacleSpec, SceneSpec, random_ground, random_lighting
from .sim.world import SimWorld


class PyBulletDrivetrain:
    """The simulated base's drivetrain: velocity commands move the PyBullet robot.

    ``pose()`` is the wheel odometry (what encoders on a real base would integrate), not the
    ground truth, so the base's pattern executor sees the same drift a real one would.

    ``max_lead_s`` keeps the simulation camera-synchronous: simulated time may run at most
    that far ahead of the last rendered frame, so a host that is slow (a loaded machine, a
    slow renderer) sees the world at the same frame spacing as a fast one instead of the
    robot driving blind between frames. The base's deadman and TTL stay on wall-clock time.
    """

    def __init__(self, world: SimWorld, lock: threading.Lock, max_lead_s: float | None = 0.1) -> None:
        self.world = world
        self.lock = lock
        self.max_lead_s = max_lead_s
        self.frame_time = 0.0
        self._v = 0.0
        self._w = 0.0
        self._pending = 0.0
        self.true_path: list[tuple[float, float, float]] = []

    def set_velocity(self, v_mps: float, w_radps: float) -> None:
        self._v, self._w = float(v_mps), float(w_radps)

    def step(self, dt: float) -> None:
        self._pending += dt
        step = self.world.physics_dt
        if self.max_lead_s is not None:
            room = self.frame_time + self.max_lead_s - self.world.time
            self._pending = min(self._pending, max(room, 0.0))
        if self._pending < step:
            return
        n = int(self._pending / step)
        self._pending -= n * step
        with self.lock:
            self.world.step(n * step, self._v, self._w)
            p = self.world.pose()
        if not self.true_path or math.hypot(p.x - self.true_path[-1][0], p.y - self.true_path[-1][1]) > 0.02:
            self.true_path.append((p.x, p.y, self.world.time))

    def pose(self) -> tuple[float, float, float]:
        with self.lock:
            o = self.world.odometry()
        return (o.x, o.y, o.yaw)


class LockedSimCamera(SimCamera):
    """:class:`SimCamera` that renders under the world lock (the base thread steps it)."""

    def __init__(self, world: SimWorld, lock: threading.Lock,
                 drivetrain: PyBulletDrivetrain | None = None, **kwargs) -> None:
        super().__init__(world, own=False, **kwargs)
        self.lock = lock
        self.drivetrain = drivetrain

    def _read_internal(self, timeout):
        with self.lock:
            frame = super()._read_internal(timeout)
            if frame is not None and self.drivetrain is not None:
                self.drivetrain.frame_time = self.world.time
            return frame


@dataclass(frozen=True)
class MissionWorldSpec:
    seed: int
    obstacles_on_path: int = 2
    distractors: int = 4


def mission_scene(spec: MissionWorldSpec, pattern: SearchPattern) -> SceneSpec:
    """A flat outdoor field with obstacles standing on the pattern's legs (and a few beside).

    Obstacles are placed at random distances along randomly chosen legs, at least 1 m from
    any waypoint, so that the robot must stop for them and go around.
    """
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed & 0xFFFFFFFF, 0x4D15]))
    ground = random_ground(rng, "outdoor")
    ground = replace(ground, terrain="flat", roughness=0.0, slope_deg=0.0,
                     lighting=random_lighting(rng, "outdoor"))
    pts = np.asarray(waypoints(pattern), dtype=float)
    legs = [(pts[i], pts[i + 1]) for i in range(len(pts) - 1)
            if np.linalg.norm(pts[i + 1] - pts[i]) >= 2.4]
    obstacles: list[ObstacleSpec] = []
    kinds = ("box", "cylinder", "box")
    order = rng.permutation(len(legs)) if legs else []
    for i in range(min(spec.obstacles_on_path, len(legs))):
        a, b = legs[int(order[i])]
        seg = np.linalg.norm(b - a)
        t = float(rng.uniform(1.1, seg - 1.1)) / seg
        c = a + t * (b - a)
        kind = kinds[i % len(kinds)]
        h = float(rng.uniform(0.35, 0.8))
        if kind == "cylinder":
            d = float(rng.uniform(0.25, 0.4))
            size = (d, d, h)
        else:
            size = (float(rng.uniform(0.3, 0.45)), float(rng.uniform(0.3, 0.5)), h)
        tex = str(rng.choice(["cardboard", "wood", "metal", "concrete"]))
        obstacles.append(ObstacleSpec(kind, float(c[0]), float(c[1]), float(rng.uniform(-0.4, 0.4)),
                                      size, texture=tex, role="on-path"))
    # A few distractors well away from every leg.
    tries = 0
    while len(obstacles) < spec.obstacles_on_path + spec.distractors and tries < 200:
        tries += 1
        x, y = rng.uniform(pts[:, 0].min() - 3, pts[:, 0].max() + 3), rng.uniform(pts[:, 1].min() - 3, pts[:, 1].max() + 3)
        if _distance_to_polyline(np.array([x, y]), pts) < 1.5:
            continue
        h = float(rng.uniform(0.3, 1.0))
        obstacles.append(ObstacleSpec("box", float(x), float(y), float(rng.uniform(-1, 1)),
                                      (0.4, 0.4, h), texture="cardboard", role="distractor"))
    return replace(ground, obstacles=tuple(obstacles))


def _distance_to_polyline(p: np.ndarray, pts: np.ndarray) -> float:
    best = math.inf
    for a, b in zip(pts[:-1], pts[1:]):
        ab = b - a
        t = float(np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0, 1))
        best = min(best, float(np.linalg.norm(p - (a + t * ab))))
    return best


def obstacle_footprints(scene: SceneSpec) -> list[dict]:
    """Obstacles as plain dicts for the report's map."""
    out = []
    for o in scene.obstacles:
        if o.kind == "cylinder":
            out.append({"x": o.x, "y": o.y, "shape": "cylinder", "radius": o.size[0] / 2,
                        "role": o.role})
        else:
            out.append({"x": o.x, "y": o.y, "shape": "box", "size": o.size[:2], "role": o.role})
    return out


@dataclass
class SimHarness:
    """A running closed-loop simulation: world, camera, link (to the simulated base on a pty)."""

    world: SimWorld
    camera: LockedSimCamera
    link: object
    drivetrain: PyBulletDrivetrain
    scene: SceneSpec
    lock: threading.Lock

    def contacts(self):
        with self.lock:
            return self.world.contacts()

    def true_pose(self):
        with self.lock:
            return self.world.pose()

    def close(self) -> None:
        try:
            self.link.close()
        finally:
            try:
                self.camera.close()
            finally:
                self.world.close()


def open_sim_harness(pattern: SearchPattern, seed: int, *, link_url: str = "pty://",
                     fps: float = 10.0, rig: RigConfig | None = None,
                     obstacles_on_path: int = 2, distractors: int = 4,
                     deadman_ms: int = 400) -> SimHarness:
    """Build the mission world for ``seed`` and connect the simulated base on a real pty."""
    from firmware_link import open_link

    scene = mission_scene(MissionWorldSpec(seed, obstacles_on_path, distractors), pattern)
    rig = rig or RigConfig()
    from .sim.body import BodyConfig

    body = BodyConfig()
    world = SimWorld(scene, rig.with_(mount_x=body.length / 2), robot=body, rng=seed)
    lock = threading.Lock()
    drivetrain = PyBulletDrivetrain(world, lock)
    camera = LockedSimCamera(world, lock, drivetrain, url=f"sim://?seed={seed}&world=mission", fps=fps)
    q = f"?deadman_ms={deadman_ms}" if link_url == "pty://" else ""
    try:
        link = open_link(link_url + q, drivetrain=drivetrain)
    except BaseException:
        camera.close()
        world.close()
        raise
    return SimHarness(world, camera, link, drivetrain, scene, lock)
