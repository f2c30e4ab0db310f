"""Closed-loop simulation: the simulated world, its stereo rig and the simulated base on a real
pseudo-terminal, wired so that the base's motor commands move the PyBullet robot.

A simulator process owns the world: the simulated base runs there in its own thread (as
firmware would, on its own chip and clock) and steps the world through
:class:`PyBulletDrivetrain`; frames are rendered there too (:class:`LockedSimCamera`, one lock,
because a PyBullet client is not thread-safe) and sent to the host over a pipe. The host
process runs the real loop and talks the real protocol over the real pty. Nothing is a mock.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, replace

import numpy as np

from firmware_link.patterns import SearchPattern, waypoints

from perception.calibration import StereoCalibration
from perception.camera.base import CameraInfo, Frame, StereoSource, now
from perception.errors import CameraDisconnected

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
        #: every touch of an obstacle seen after a physics step: (sim time, x, y, kind)
        self.collisions: list[tuple[float, float, float, str]] = []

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
            hits = self.world.contacts()
        for c in hits:
            if not self.collisions or self.world.time - self.collisions[-1][0] > 0.5:
                self.collisions.append((self.world.time, p.x, p.y, c.kind))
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


class SimProcessCamera(StereoSource):
    """The simulated rig as a camera, rendered in the simulator process and sent over a pipe."""

    def __init__(self, conn, calibration: StereoCalibration, seed: int, fps: float) -> None:
        super().__init__()
        self._conn = conn
        self._pending = False
        self._info = CameraInfo(url=f"sim://?seed={seed}&world=mission", backend="sim",
                                calibration=calibration, fps=fps, has_color=True)

    @property
    def camera_info(self) -> CameraInfo:
        return self._info

    def _read_internal(self, timeout):
        if not self._pending:
            self._conn.send(("frame",))
            self._pending = True
        if not self._conn.poll(timeout):
            return None  # still rendering: the reply is taken by the next read
        self._pending = False
        kind, payload = self._conn.recv()
        if kind != "frame":
            raise CameraDisconnected(f"simulator: {payload}")
        left, right, color, seq, t, pose = payload
        return Frame(left=left, right=right, seq=seq, device_time=t, host_time=now(),
                     color=color, meta={"pose": pose})


def _serve(conn, scene: SceneSpec, seed: int, deadman_ms: int, max_lead_s: float | None,
           fps: float) -> None:
    """The simulator process: world, PyBullet drivetrain, simulated base on a pty, renderer."""
    from firmware_link.protocol import Param
    from firmware_link.simbase import SimBase

    from .sim.body import BodyConfig

    body = BodyConfig()
    world = SimWorld(scene, RigConfig().with_(mount_x=body.length / 2), robot=body, rng=seed)
    lock = threading.Lock()
    drivetrain = PyBulletDrivetrain(world, lock, max_lead_s)
    camera = LockedSimCamera(world, lock, drivetrain, fps=fps)
    base = SimBase.on_pty(drivetrain=drivetrain)
    base.core.params[Param.DEADMAN_MS] = int(deadman_ms)
    base.start()
    conn.send(("ready", (base.port_path, world.rig.calibration().to_dict())))
    try:
        while True:
            try:
                msg = conn.recv()
            except EOFError:
                break
            if msg[0] == "frame":
                f = camera.read(timeout=None)
                conn.send(("frame", (f.left, f.right, f.color, f.seq, f.device_time,
                                     f.meta.get("pose"))))
            elif msg[0] == "state":
                with lock:
                    pose = world.pose()
                conn.send(("state", {"true_path": list(drivetrain.true_path),
                                     "collisions": list(drivetrain.collisions),
                                     "pose": (pose.x, pose.y, pose.yaw), "time": world.time}))
            elif msg[0] == "close":
                break
    finally:
        base.close()
        world.close()
        conn.close()


@dataclass
class SimHarness:
    """A running closed-loop simulation: the simulator process (world, renderer, simulated
    base on a real pty) and, in this process, its camera and the host link to the base."""

    camera: SimProcessCamera
    link: object
    scene: SceneSpec
    process: object
    conn: object
    port_path: str

    def _state(self) -> dict:
        if self.camera._pending:  # a frame request is in flight: take its reply first
            self.camera._conn.recv()
            self.camera._pending = False
        self.conn.send(("state",))
        kind, payload = self.conn.recv()
        return payload

    def contacts(self) -> list[tuple[float, float, float, str]]:
        """Obstacle touches recorded during the whole run: (sim time, x, y, kind)."""
        return self._state()["collisions"]

    def true_path(self) -> np.ndarray:
        return np.asarray(self._state()["true_path"], dtype=float).reshape(-1, 3)

    def close(self) -> None:
        try:
            self.link.close()
        finally:
            try:
                self.conn.send(("close",))
            except (BrokenPipeError, OSError):
                pass
            self.process.join(10)
            if self.process.is_alive():
                self.process.kill()


def open_sim_harness(pattern: SearchPattern, seed: int, *, fps: float = 10.0,
                     obstacles_on_path: int = 2, distractors: int = 4,
                     deadman_ms: int = 400, max_lead_s: float | None = 0.1) -> SimHarness:
    """Start the simulator process for ``seed`` and connect to its base over the real pty.

    The simulated base runs in its own process, as firmware runs on its own chip: a host
    that stalls (or dies) trips the base's deadman, the simulator's rendering never does.
    """
    import multiprocessing as mp

    from firmware_link import open_link

    scene = mission_scene(MissionWorldSpec(seed, obstacles_on_path, distractors), pattern)
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_serve, args=(child, scene, seed, deadman_ms, max_lead_s, fps),
                       daemon=True, name=f"stereotrav-sim-{seed}")
    proc.start()
    child.close()
    try:
        if not parent.poll(60):
            raise RuntimeError("the simulator process did not start within 60 s")
        kind, (port, calib) = parent.recv()
        camera = SimProcessCamera(parent, StereoCalibration.from_dict(calib, source="sim"), seed, fps)
        link = open_link(f"serial://{port}")
    except BaseException:
        proc.kill()
        raise
    return SimHarness(camera, link, scene, proc, parent, port)
