"""Closed-loop simulation: the simulated world, its stereo rig and the simulated base on a real
pseudo-terminal, wired so that the base's motor commands move the PyBullet robot.

Three processes, as on a robot: the host (this one: camera client, perception, the loop and the
link), the base (``firmware_link``'s simulated base on a real pty, like firmware on its own
chip) and the world (PyBullet physics and the stereo renderer). The host talks the real
protocol over the real pty. Nothing is a mock.

**Simulated time, in lock-step.** The world advances only when the host asks for the next
frame, by exactly one frame period, and it drives the base's control ticks itself: every
``tick_steps`` physics steps it sends the base the time and the odometry, and the base's
state machine (pattern executor, deadman, TTL, STATUS) runs on that simulated clock and answers
with its wheel command for the next physics steps. The host's loop runs on the same clock (the
time of the last frame, :attr:`SimHarness.clock`) and asks for STATUS with GET_STATUS every
step. So the same seed gives the same decisions on a fast or a loaded machine: a slow host
runs the same mission more slowly, never differently. The wall-clock deadman is proven against
the simulated base and the C firmware on their own ptys (``tests/test_robot_failsafe.py``).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import threading
from dataclasses import dataclass, replace

import numpy as np

from firmware_link.patterns import SearchPattern, waypoints

from perception.calibration import StereoCalibration
from perception.camera.base import CameraInfo, EndOfStream, Frame, StereoSource, now
from perception.errors import CameraDisconnected

from .sim.base_process import answer_world, ignore_host_signals
from .sim.camera import SimCamera
from .sim.missions import distance_to_polyline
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
        if distance_to_polyline(np.array([x, y]), pts) < 1.5:
            continue
        h = float(rng.uniform(0.3, 1.0))
        obstacles.append(ObstacleSpec("box", float(x), float(y), float(rng.uniform(-1, 1)),
                                      (0.4, 0.4, h), texture="cardboard", role="distractor"))
    return replace(ground, obstacles=tuple(obstacles))


def obstacle_footprints(scene: SceneSpec) -> list[dict]:
    """Obstacles, holes/drops/stairs, hills and rough patches as plain dicts for the report's map."""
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


@contextlib.contextmanager
def _pipe_transaction():
    """SIGINT and SIGTERM wait (main thread only) until a request and its flag, or a reply, have
    gone through the world's pipe whole. Raised in the middle (a Ctrl-C between a request and
    the flag that it is pending, or between a reply's header and its body), the pipe's requests
    and replies no longer pair up: the report's world state got a frame (seen under load)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    held = {s: signal.signal(s, lambda signum, frame: caught.append(signum))
            for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in held.items():
            signal.signal(s, h)
        for s in caught:
            signal.raise_signal(s)  # now, to the handler the caller had


class SimProcessCamera(StereoSource):
    """The simulated rig as a camera, rendered in the simulator process and sent over a pipe.

    :attr:`sim_time` is the simulated time of the last frame (the host loop's clock)."""

    #: A world that has not answered a frame request for this long (wall s) has hung.
    HUNG_S = 60.0

    def __init__(self, conn, calibration: StereoCalibration, seed: int, fps: float,
                 mount: tuple[float, float] | None = None) -> None:
        super().__init__()
        self._conn = conn
        self._pending = False
        self._asked_wall = 0.0
        self.sim_time = 0.0
        # The rig's mounting (height above the wheels' floor, pitch) as sim:// reports it.
        self._info = CameraInfo(url=f"sim://?seed={seed}&world=mission", backend="sim",
                                calibration=calibration, fps=fps, has_color=True,
                                extra=({"mount": list(mount)} if mount else {}) | {"gyro_up": [0.0, 0.0, 1.0]})

    @property
    def camera_info(self) -> CameraInfo:
        return self._info

    def _read_internal(self, timeout):
        import time

        try:
            if not self._pending:
                with _pipe_transaction():
                    self._conn.send(("frame",))
                    self._pending = True
                self._asked_wall = time.monotonic()
            end = None if timeout is None else time.monotonic() + timeout
            while True:
                # (the waits stay interruptible: only a send or a recv is one transaction)
                if not self._conn.poll(None if end is None else max(0.0, end - time.monotonic())):
                    if time.monotonic() - self._asked_wall > self.HUNG_S:
                        raise EndOfStream(f"the simulator sent no frame for {self.HUNG_S:.0f} s")
                    return None  # still rendering: the reply is taken by the next read
                with _pipe_transaction():
                    kind, payload = self._conn.recv()
                    if kind != "state":
                        self._pending = False
                if kind != "state":  # a world record whose query a Ctrl-C cut short: dropped
                    break
        except (EOFError, BrokenPipeError, OSError) as exc:
            raise EndOfStream(f"the simulator process is gone ({type(exc).__name__})") from None
        if kind != "frame":
            raise CameraDisconnected(f"simulator: {payload}")
        left, right, color, seq, t, pose, *gyro = payload   # (a world without a gyro: 6)
        self.sim_time = float(t)
        return Frame(left=left, right=right, seq=seq, device_time=t, host_time=now(),
                     color=color, meta={"pose": pose}, gyro=gyro[0] if gyro else None)


class LockstepDrivetrain:
    """The simulated base's drivetrain when the world lives in another process and drives the
    base's ticks: the world hands in the odometry, the base's command is read back."""

    def __init__(self) -> None:
        self._pose = (0.0, 0.0, 0.0)
        self.cmd = (0.0, 0.0)

    def set_velocity(self, v_mps: float, w_radps: float) -> None:
        self.cmd = (float(v_mps), float(w_radps))

    def step(self, dt: float) -> None:  # noqa: ARG002 - the world integrates
        pass

    def pose(self) -> tuple[float, float, float]:
        return self._pose


def _lockstep_base_class():
    from firmware_link.simbase import SimBase

    class LockstepBase(SimBase):
        """A :class:`SimBase` whose clock is the simulated time and whose control ticks come
        from the world (:meth:`tick_to`); its thread only serves the pty."""

        def __init__(self, fd: int, **kwargs) -> None:
            self.sim_now = 0.0
            super().__init__(fd, clock=lambda: self.sim_now, **kwargs)

        def _run(self) -> None:
            import errno
            import select
            import time

            while not self._stop.is_set():
                try:
                    r, _, _ = select.select([self.fd], [], [], 0.05)
                except (OSError, ValueError):
                    return
                if not r:
                    continue
                try:
                    data = os.read(self.fd, 4096)
                except BlockingIOError:
                    continue
                except OSError as exc:
                    if exc.errno != errno.EIO:
                        return
                    time.sleep(0.01)  # no host on the pty yet (or it closed it)
                    continue
                if data:
                    with self.lock:
                        self._write(self.core.receive(data, self.sim_now))

        def tick_to(self, t: float) -> None:
            with self.lock:
                self.sim_now = t
                self._write(self.core.tick(t))

        def set_time(self, t: float) -> None:
            with self.lock:
                self.sim_now = t

    return LockstepBase


def _serve_base(conn_world, conn_host, deadman_ms: int) -> None:
    """The base process: the simulated base on a real pty, like firmware on its own chip, its
    clock and control ticks driven by the world (simulated time)."""
    from firmware_link.protocol import Param

    ignore_host_signals()
    drive = LockstepDrivetrain()
    base = _lockstep_base_class().on_pty(drivetrain=drive)
    base.core.params[Param.DEADMAN_MS] = int(deadman_ms)
    base.start()
    conn_host.send(base.port_path)

    def answer(msg):
        kind, t, pose = msg[:3]
        drive._pose = pose
        if kind == "tick":
            base.tick_to(t)
        else:
            base.set_time(t)
        return drive.cmd

    try:
        answer_world(conn_world, conn_host, answer)
    finally:
        base.close()


def _serve_world(conn_host, conn_base, scene: SceneSpec, seed: int, fps: float,
                 tick_steps: int) -> None:
    """The world process: PyBullet physics and the stereo renderer in lock-step with the host
    (one frame period per frame request), the base's control ticks, the record of collisions."""
    from .sim.body import BodyConfig

    ignore_host_signals()
    body = BodyConfig()
    world = SimWorld(scene, RigConfig().with_(mount_x=body.length / 2), robot=body, rng=seed)
    camera = SimCamera(world, own=False, fps=fps)
    # Collisions and falls are checked by the world after every physics step (world.safety).
    true_path: list[tuple[float, float, float]] = []
    # How far the base's wheel odometry is off the true pose (it slips, or a wheel spins in the
    # air): its worst (metres, radians, sim time of each) and one sample per simulated second.
    odom_err = {"max_m": 0.0, "max_m_t": 0.0, "max_rad": 0.0, "max_rad_t": 0.0, "samples": []}
    step = world.physics_dt
    frame_steps = max(1, round(1.0 / (fps * step)))
    tick_steps = max(1, min(int(tick_steps), frame_steps))
    n = 0  # physics steps so far: simulated time is n * step, exactly
    conn_host.send(("ready", world.rig.calibration().to_dict(),
                    (world.rig.mount_height, world.rig.pitch_deg)))

    def odom() -> tuple[float, float, float]:
        o = world.odometry()
        return (o.x, o.y, o.yaw)

    try:
        while True:
            msg = conn_host.recv()
            if msg[0] == "frame":
                k = 0
                while k < frame_steps:
                    # (the wheels' travel is for a firmware base, whose encoders count it)
                    conn_base.send(("tick", (n + k) * step, odom(), _wheel_travel(world)))
                    cmd = conn_base.recv()
                    m = min(tick_steps, frame_steps - k)
                    if len(cmd) == 3:  # ("wheels", v_left, v_right): PWM from the firmware
                        world.step_wheels(m * step, cmd[1], cmd[2])
                    else:
                        world.step(m * step, *cmd)
                    k += m
                    p = world.pose()
                    if not true_path or math.hypot(p.x - true_path[-1][0], p.y - true_path[-1][1]) > 0.02:
                        true_path.append((p.x, p.y, world.time))
                    _odometry_error(odom_err, p, world.odometry(), world.time)
                n += frame_steps
                conn_base.send(("time", n * step, odom(), _wheel_travel(world)))  # commands now land at frame time
                conn_base.recv()
                f = camera.read(timeout=None)
                conn_host.send(("frame", (f.left, f.right, f.color, f.seq, n * step,
                                          f.meta.get("pose"), f.gyro)))
            elif msg[0] == "state":
                pose = world.pose()
                ev = world.safety.events
                conn_host.send(("state", {"true_path": list(true_path),
                                          "collisions": [e[1:] for e in ev if e[0] == "collision"],
                                          "falls": [e[1:] for e in ev if e[0] == "fall"],
                                          "physics_steps": world.safety.steps,
                                          "max_tilt_deg": world.safety.max_tilt_deg,
                                          "odometry_error": odom_err,
                                          "pose": (pose.x, pose.y, pose.yaw),
                                          "time": n * step}))
            elif msg[0] == "close":
                return
    except (EOFError, BrokenPipeError, OSError):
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

    def clock(self) -> float:
        """Simulated seconds: the time of the last frame (the host loop's clock here)."""
        return self.camera.sim_time

    def _state(self) -> dict:
        """The world's record. The replies come in order; a frame's (a read still waiting for
        it, or one a Ctrl-C cut short) is dropped here, and the read then asks again."""
        with _pipe_transaction():
            self.conn.send(("state",))
        while True:
            if not self.conn.poll(self.camera.HUNG_S):
                raise EndOfStream(f"the simulator sent no record for {self.camera.HUNG_S:.0f} s")
            with _pipe_transaction():
                kind, payload = self.conn.recv()
                if kind == "frame":
                    self.camera._pending = False
            if kind == "state":
                return payload

    def contacts(self) -> list[tuple[float, float, float, str]]:
        """Obstacle touches recorded during the whole run: (sim time, x, y, kind)."""
        return self._state()["collisions"]

    def falls(self) -> list[tuple[float, float, float, str]]:
        """Falls recorded during the whole run (a wheel > 5 cm below the ground it started
        on, or roll/pitch beyond the body's limit): (sim time, x, y, what)."""
        return self._state()["falls"]

    def safety(self) -> dict:
        """The world's whole record: collisions, falls, physics steps checked, max tilt."""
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


def _odometry_error(rec: dict, true, odom, t: float) -> None:
    """Note how far ``odom`` is off ``true`` at sim time ``t`` in ``rec`` (see the caller)."""
    dist = math.hypot(odom.x - true.x, odom.y - true.y)
    yaw = abs(math.remainder(odom.yaw - true.yaw, 2 * math.pi))
    if dist > rec["max_m"]:
        rec["max_m"], rec["max_m_t"] = dist, t
    if yaw > rec["max_rad"]:
        rec["max_rad"], rec["max_rad_t"] = yaw, t
    if not rec["samples"] or t - rec["samples"][-1][0] >= 1.0:
        rec["samples"].append((round(t, 3), round(dist, 4), round(yaw, 4)))


def _wheel_travel(world: SimWorld) -> tuple[float, float]:
    body = world.body
    return tuple(getattr(body, "wheel_travel", (0.0, 0.0)))  # type: ignore[return-value]


def world_scene_for(world: str, seed: int, pattern: SearchPattern, obstacles_on_path: int = 2,
                    distractors: int = 4) -> SceneSpec:
    """The mission world ``world`` (a name of :data:`robot.sim.missions.MISSION_WORLDS`)."""
    from .sim.missions import terrain_scene

    if world == "flat":
        return mission_scene(MissionWorldSpec(seed, obstacles_on_path, distractors), pattern)
    return terrain_scene(world, seed, np.asarray(waypoints(pattern), float))


def open_sim_harness(pattern: SearchPattern, seed: int, *, fps: float = 10.0,
                     obstacles_on_path: int = 2, distractors: int = 4,
                     deadman_ms: int = 400, tick_steps: int = 2, world: str = "flat",
                     base: str = "sim") -> SimHarness:
    """Start the world and base processes for ``seed``; connect to the base over the pty.
    ``world`` names the mission world (:data:`robot.sim.missions.MISSION_WORLDS`); ``base``
    is ``sim`` (the Python simulated base) or ``firmware`` (the C firmware under simavr)."""
    import multiprocessing as mp

    from firmware_link import open_link

    scene = world_scene_for(world, seed, pattern, obstacles_on_path, distractors)
    ctx = mp.get_context("spawn")
    host_world, world_host = ctx.Pipe()
    base_world, world_base = ctx.Pipe()
    host_base, base_host = ctx.Pipe()
    world = ctx.Process(target=_serve_world, daemon=True, name=f"stereotrav-world-{seed}",
                        args=(world_host, world_base, scene, seed, fps, tick_steps))
    if base == "firmware":
        from firmware_link.emulator import missing

        from .errors import RobotError
        from .sim.firmware_base import serve_firmware_base

        why = missing()
        if why:
            raise RobotError(f"--base firmware needs the AVR toolchain and simavr: {why}")
        serve = serve_firmware_base
    else:
        serve = _serve_base
    base_proc = ctx.Process(target=serve, daemon=True, name=f"stereotrav-base-{base}",
                            args=(base_world, base_host, deadman_ms))
    # The children ignore SIGINT and SIGTERM from birth (a Ctrl-C reaches the whole process
    # group): the host stops the base and closes them; if the host dies, their pipes close.
    import signal

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)} if _main_thread() else {}
    try:
        for s in saved:
            signal.signal(s, signal.SIG_IGN)
        world.start()
        base_proc.start()
    finally:
        for s, h in saved.items():
            signal.signal(s, h)
    for c in (world_host, world_base, base_world, base_host):
        c.close()
    try:
        if not host_world.poll(90) or not host_base.poll(180):
            raise RuntimeError("the simulator processes did not start within 90 s")
        _, calib, mount = host_world.recv()
        port = host_base.recv()
        if isinstance(port, tuple):  # ("error", why) from the firmware base
            from .errors import RobotError

            raise RobotError(port[1])
        camera = SimProcessCamera(host_world, StereoCalibration.from_dict(calib, source="sim"),
                                  seed, fps, mount=mount)
        # The loop owns liveness (no auto heartbeat). ACK waits are generous: in lock-step an
        # acknowledged command is one the base executed at this frame's simulated time, and a
        # loaded host must not give up on an ACK that is merely late.
        link = open_link(f"serial://{port}", auto_heartbeat_s=None, ack_timeout_s=0.5,
                         stop_retry_s=0.05, stop_deadline_s=3.0)
        if base == "firmware":
            # The firmware's odometry divides by its wheel base: tell it the body's track,
            # and give it the host's deadman (the Python base gets it at start-up).
            from firmware_link.protocol import Param

            from .sim.body import BodyConfig

            link.set_param(Param.WHEEL_BASE_MM, round(BodyConfig().track * 1000))
            link.set_param(Param.DEADMAN_MS, int(deadman_ms))
    except BaseException:
        world.kill()
        base_proc.kill()
        raise
    return SimHarness(camera, link, scene, (world, base_proc), host_world, host_base, port)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()
