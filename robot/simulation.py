"""Closed-loop simulation: the simulated world, its stereo rig and the simulated base on a real
pseudo-terminal, wired so that the base's motor commands move the PyBullet robot.

Three processes, as on a robot: the host (this one: camera client, perception, the loop and the
link), the base (``firmware_link``'s simulated base on a real pty, like firmware on its own
chip) and the world (PyBullet physics and the stereo renderer). The base sends its velocity
commands to the world and gets odometry back over a pipe (:class:`ProxyDrivetrain`); the host
asks the world for frames over another. Keeping the renderer out of the base's process means a
slow render can never delay an ACK or trip the deadman; the host talks the real protocol over
the real pty. Nothing is a mock.
"""

from __future__ import annotations

import math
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
    """Obstacles, holes/drops/stairs and hills as plain dicts for the report's map."""
    out: list[dict] = []
    for h in scene.holes:
        out.append({"x": (h.x0 + h.x1) / 2, "y": (h.y0 + h.y1) / 2, "shape": "hole",
                    "size": (h.x1 - h.x0, h.y1 - h.y0), "depth": h.depth, "role": h.kind})
    for h in scene.hills:
        out.append({"x": h.x, "y": h.y, "shape": "hill", "radius": 1.5 * h.sigma,
                    "height": h.height, "role": "hill"})
    for pt in scene.patches:
        out.append({"x": (pt.x0 + pt.x1) / 2, "y": (pt.y0 + pt.y1) / 2, "shape": "patch",
                    "size": (pt.x1 - pt.x0, pt.y1 - pt.y0), "role": "rough"})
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


class ProxyDrivetrain:
    """The simulated base's drivetrain when the world lives in another process: velocity
    commands go out over a pipe, odometry comes back after every physics step."""

    def __init__(self, conn) -> None:
        self.conn = conn
        self._pose = (0.0, 0.0, 0.0)
        self._sent: tuple[float, float] | None = None

    def set_velocity(self, v_mps: float, w_radps: float) -> None:
        cmd = (round(float(v_mps), 4), round(float(w_radps), 4))
        if cmd != self._sent:
            self.conn.send(cmd)
            self._sent = cmd

    def step(self, dt: float) -> None:  # noqa: ARG002 - the world steps itself
        while self.conn.poll():
            self._pose = self.conn.recv()

    def pose(self) -> tuple[float, float, float]:
        return self._pose


def _serve_base(conn_world, conn_ready, deadman_ms: int) -> None:
    """The base process: the simulated base on a real pty, like firmware on its own chip."""
    from firmware_link.protocol import Param
    from firmware_link.simbase import SimBase

    base = SimBase.on_pty(drivetrain=ProxyDrivetrain(conn_world))
    base.core.params[Param.DEADMAN_MS] = int(deadman_ms)
    base.start()
    conn_ready.send(base.port_path)
    try:
        conn_ready.recv()  # blocks until the host closes the harness (or dies: EOFError)
    except EOFError:
        pass
    finally:
        base.close()


def _serve_world(conn_host, conn_base, scene: SceneSpec, seed: int, max_lead_s: float | None,
                 fps: float) -> None:
    """The world process: PyBullet physics on wall-clock time (at most ``max_lead_s`` ahead of
    the last rendered frame), the stereo renderer, and the record of collisions."""
    import time
    from multiprocessing.connection import wait

    from .sim.body import BodyConfig

    body = BodyConfig()
    world = SimWorld(scene, RigConfig().with_(mount_x=body.length / 2), robot=body, rng=seed)
    camera = SimCamera(world, own=False, fps=fps)
    # Collisions and falls are checked by the world after every physics step (world.safety).
    true_path: list[tuple[float, float, float]] = []
    v = w = 0.0
    frame_time = 0.0
    pending = 0.0
    step = world.physics_dt
    conn_host.send(("ready", world.rig.calibration().to_dict()))
    last = time.monotonic()
    try:
        while True:
            for c in wait([conn_host, conn_base], timeout=step):
                if c is conn_base:
                    while conn_base.poll():
                        v, w = conn_base.recv()
                    continue
                msg = conn_host.recv()
                if msg[0] == "frame":
                    f = camera.read(timeout=None)
                    frame_time = world.time
                    conn_host.send(("frame", (f.left, f.right, f.color, f.seq, f.device_time,
                                              f.meta.get("pose"))))
                elif msg[0] == "state":
                    pose = world.pose()
                    conn_host.send(("state", {"true_path": list(true_path),
                                              "collisions": [(t, x, y, k) for e, t, x, y, k in
                                                             world.safety.events if e == "collision"],
                                              "falls": [(t, x, y, k) for e, t, x, y, k in
                                                        world.safety.events if e == "fall"],
                                              "physics_steps": world.safety.steps,
                                              "max_tilt_deg": world.safety.max_tilt_deg,
                                              "pose": (pose.x, pose.y, pose.yaw),
                                              "time": world.time}))
                elif msg[0] == "close":
                    return
            now = time.monotonic()
            pending += now - last
            last = now
            if max_lead_s is not None:
                pending = min(pending, max(frame_time + max_lead_s - world.time, 0.0))
            n = int(pending / step)
            if n <= 0:
                continue
            pending -= n * step
            world.step(n * step, v, w)
            p = world.pose()
            o = world.odometry()
            conn_base.send((o.x, o.y, o.yaw))
            if not true_path or math.hypot(p.x - true_path[-1][0], p.y - true_path[-1][1]) > 0.02:
                true_path.append((p.x, p.y, world.time))
    except (EOFError, BrokenPipeError):
        pass
    finally:
        world.close()


@dataclass
class SimHarness:
    """A running closed-loop simulation. Three processes, as on a robot: this one (the host:
    loop, perception, link), the base (simulated firmware on a real pty) and the world
    (PyBullet physics and the stereo renderer)."""

    camera: SimProcessCamera
    link: object
    scene: SceneSpec
    processes: tuple
    conn: object
    base_conn: object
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

    def falls(self) -> list[tuple[float, float, float, str]]:
        """Falls recorded during the whole run (a wheel > 5 cm below the ground it started
        on, or roll/pitch beyond the body's limit): (sim time, x, y, what)."""
        return self._state()["falls"]

    def safety(self) -> dict:
        """The world's whole safety record: collisions, falls, physics steps, max tilt."""
        return self._state()

    def true_path(self) -> np.ndarray:
        return np.asarray(self._state()["true_path"], dtype=float).reshape(-1, 3)

    def close(self) -> None:
        try:
            self.link.close()
        finally:
            for conn, msg in ((self.conn, ("close",)), (self.base_conn, "close")):
                try:
                    conn.send(msg)
                except (BrokenPipeError, OSError):
                    pass
            for proc in self.processes:
                proc.join(10)
                if proc.is_alive():
                    proc.kill()


def world_scene_for(world: str, seed: int, pattern: SearchPattern, obstacles_on_path: int = 2,
                    distractors: int = 4) -> SceneSpec:
    """The mission world ``world`` (a name of :data:`robot.sim.missions.MISSION_WORLDS`)."""
    from .sim.missions import terrain_scene

    if world == "flat":
        return mission_scene(MissionWorldSpec(seed, obstacles_on_path, distractors), pattern)
    return terrain_scene(world, seed, np.asarray(waypoints(pattern), float))


def open_sim_harness(pattern: SearchPattern, seed: int, *, fps: float = 10.0,
                     obstacles_on_path: int = 2, distractors: int = 4,
                     deadman_ms: int = 400, max_lead_s: float | None = 0.2,
                     world: str = "flat", base: str = "sim") -> SimHarness:
    """Start the world and base processes for ``seed``; connect to the base over the pty.
    ``world`` names the mission world (:data:`robot.sim.missions.MISSION_WORLDS`)."""
    import multiprocessing as mp

    from firmware_link import open_link

    scene = world_scene_for(world, seed, pattern, obstacles_on_path, distractors)
    ctx = mp.get_context("spawn")
    host_world, world_host = ctx.Pipe()
    base_world, world_base = ctx.Pipe()
    host_base, base_host = ctx.Pipe()
    world = ctx.Process(target=_serve_world, daemon=True, name=f"stereotrav-world-{seed}",
                        args=(world_host, world_base, scene, seed, max_lead_s, fps))
    base = ctx.Process(target=_serve_base, daemon=True, name="stereotrav-base",
                       args=(base_world, base_host, deadman_ms))
    world.start()
    base.start()
    for c in (world_host, world_base, base_world, base_host):
        c.close()
    try:
        if not host_world.poll(90) or not host_base.poll(90):
            raise RuntimeError("the simulator processes did not start within 90 s")
        _, calib = host_world.recv()
        port = host_base.recv()
        camera = SimProcessCamera(host_world, StereoCalibration.from_dict(calib, source="sim"),
                                  seed, fps)
        link = open_link(f"serial://{port}")
    except BaseException:
        world.kill()
        base.kill()
        raise
    return SimHarness(camera, link, scene, (world, base), host_world, host_base, port)
