"""A simulated world in its own PyBullet client: ground, obstacles, lights, robot and stereo rig.

:class:`SimWorld` builds a :class:`~robot.sim.scene.SceneSpec` into a private ``p.DIRECT``
client (never PyBullet's global default, so several worlds and processes coexist), renders the
stereo rig with the Tiny renderer, and optionally carries a differential-drive
:class:`~robot.sim.body.DiffDriveBody` driven by ``step(dt, v, w)``.

Ground truth per render: metric depth of the left view, disparity in the fixed-point format of
:mod:`perception.disparity`, and a class mask from the segmentation buffer
(:data:`MASK_NONE`, :data:`MASK_GROUND`, :data:`MASK_OBSTACLE`, :data:`MASK_NEGATIVE`).
The ground's height field it meshes is :mod:`robot.sim.heightfield`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet as p

from perception import disparity as fmt
from perception.calibration import StereoCalibration

from . import rig as rigmod
from .body import BodyConfig, DiffDriveBody, Pose2D, WheeledBody
from .errors import SceneError, WorldClosedError
from .gyro import GyroSpec, SimGyro
from .heightfield import Terrain, grid_axis
from .meshes import box_mesh, cylinder_mesh, grid_mesh
from .rig import CameraPose, RigConfig
from .scene import HoleSpec, ObstacleSpec, SceneSpec, object_aabb
from .textures import TEXTURES, texture_file

MASK_NONE, MASK_GROUND, MASK_OBSTACLE, MASK_NEGATIVE = 0, 1, 2, 3
#: Ground seen this far below the nominal surface is a negative obstacle (hole, drop).
NEGATIVE_DEPTH_M = 0.05
#: Collision groups: rays for the corridor test see obstacles only.
_GROUP_OBSTACLE, _GROUP_GROUND = 1, 2


@dataclass(frozen=True)
class StereoRender:
    """One rendered stereo frame and its ground truth (all arrays ``(rows, cols)``).

    ``left``/``right`` uint8 grey rectified pair; ``color`` uint8 BGR ``(rows, cols, 3)`` of
    the left view; ``depth`` float32 metres along the optical axis of the left camera (NaN =
    none/sky); ``disparity`` int16 fixed point (:mod:`perception.disparity`); ``mask`` uint8
    classes; ``seg`` int32 PyBullet body ids of the left view (-1 = sky).
    """

    left: np.ndarray
    right: np.ndarray
    color: np.ndarray
    depth: np.ndarray
    disparity: np.ndarray
    mask: np.ndarray
    seg: np.ndarray
    calibration: StereoCalibration
    time: float = 0.0


#: A wheel this far below the nominal ground under it has gone into a hole or off a drop.
FALL_DEPTH_M = 0.05


@dataclass
class SafetyRecord:
    """Falls and collisions seen by :meth:`SimWorld.step`, checked after every physics step.

    ``events`` holds ``(kind, time, x, y, what)`` with ``kind`` ``"collision"`` or ``"fall"``;
    a new event of the same kind is logged once the previous one is more than 0.5 s old (one
    long scrape is one collision). ``steps`` counts the physics steps checked.
    """

    events: list[tuple[str, float, float, float, str]] = field(default_factory=list)
    steps: int = 0
    max_tilt_deg: float = 0.0
    min_wheel_margin: float = math.inf
    _last: dict[str, float] = field(default_factory=dict)

    def note(self, kind: str, t: float, pose: Pose2D, what: str) -> None:
        if t - self._last.get(kind, -math.inf) > 0.5:
            self.events.append((kind, float(t), float(pose.x), float(pose.y), what))
        self._last[kind] = t

    def count(self, kind: str) -> int:
        return sum(1 for e in self.events if e[0] == kind)


@dataclass(frozen=True)
class Contact:
    """The robot touching something: PyBullet body id, its kind, point (world) and force (N)."""

    body: int
    kind: str
    position: tuple[float, float, float]
    normal_force: float


@dataclass(frozen=True)
class CorridorHit:
    """Nearest obstacle in the driving corridor: forward ``distance`` in metres (None = clear
    within the look-ahead), its ``kind`` and ``index`` (into scene obstacles or holes)."""

    distance: float | None
    kind: str = ""
    index: int = -1
    negative: bool = False
    body: int = -1


class SimWorld:
    """A scene built in a private PyBullet client, with a stereo rig and optionally a robot.

    Parameters
    ----------
    scene : SceneSpec
        What to build.
    rig : RigConfig, optional
        The stereo rig (default: OAK-D-like 640x400).
    robot : bool or BodyConfig
        Add the drivable differential-drive body (True = default :class:`BodyConfig`).
    start : Pose2D
        Where the robot (or, without one, the rig) stands.
    ground_collision : bool, optional
        Build a collision shape for the ground (default: only when there is a robot).
    rng : int or numpy Generator, optional
        Randomness for sensor noise and odometry noise.
    physics_dt : float
        Physics time step in seconds.
    """

    def __init__(self, scene: SceneSpec, rig: RigConfig | None = None, *,
                 robot: bool | BodyConfig = False, start: Pose2D = Pose2D(),
                 ground_collision: bool | None = None, rng: int | np.random.Generator | None = 0,
                 physics_dt: float = 1.0 / 240.0) -> None:
        self.scene = scene
        self.rig = rig or RigConfig()
        self.start = start
        self.physics_dt = float(physics_dt)
        self.time = 0.0
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self.terrain = Terrain(scene)
        self.client = p.connect(p.DIRECT)
        if self.client < 0:  # pragma: no cover - PyBullet out of clients
            raise SceneError("PyBullet could not open a DIRECT client")
        self._closed = False
        try:
            import pybullet_data

            p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
            p.setGravity(0, 0, -9.81, physicsClientId=self.client)
            p.setTimeStep(self.physics_dt, physicsClientId=self.client)
            self._tex: dict[str, int] = {}
            self.kinds: dict[int, str] = {}
            with_body = robot is not False
            self.ground_id = self._build_ground(with_body if ground_collision is None
                                                else ground_collision)
            self.obstacle_ids = [self._build_obstacle(o) for o in scene.obstacles]
            for bid, o in zip(self.obstacle_ids, scene.obstacles, strict=True):
                self.kinds[bid] = o.label_kind
            self.room_ids = self._build_room()
            # Bullet puts static bodies in its "static" group; the corridor rays look for ours.
            for bid in self.obstacle_ids + self.room_ids:
                for link in range(-1, p.getNumJoints(bid, physicsClientId=self.client)):
                    p.setCollisionFilterGroupMask(bid, link, _GROUP_OBSTACLE, 0xFFFF,
                                                  physicsClientId=self.client)
            self.body: DiffDriveBody | WheeledBody | None = None
            self.safety = SafetyRecord()
            if with_body:
                cfg = robot if isinstance(robot, BodyConfig) else BodyConfig()
                gz = float(self.terrain.height(start.x, start.y))
                if cfg.model == "wheeled":
                    self.body = WheeledBody(self.client, cfg, start, gz, self.rng,
                                            frame=self.terrain.frame(start))
                else:
                    self.body = DiffDriveBody(self.client, cfg, start, gz, self.rng)
                self.kinds[self.body.body] = "robot"
            # The rig's gyro (robot/sim/gyro.py), its own seeded stream: the others' draws stay.
            seed = int(rng) if isinstance(rng, (int, np.integer)) else 0
            self.gyro = (SimGyro(GyroSpec(), np.random.default_rng([seed, 0x67]), self.physics_dt)
                         if with_body else None)
        except BaseException:
            self.close()
            raise

    # -- construction -------------------------------------------------------------------------

    def _texture(self, name: str) -> int:
        if name not in self._tex:
            self._tex[name] = p.loadTexture(texture_file(name), physicsClientId=self.client)
        return self._tex[name]

    def _mesh_body(self, mesh: Any, texture: str, rgba: tuple[float, ...], collision: int,
                   pos: list[float], orn: list[float]) -> int:
        verts, idx, uvs, norms = mesh
        vis = p.createVisualShape(p.GEOM_MESH, vertices=verts.tolist(), indices=idx.tolist(),
                                  uvs=uvs.tolist(), normals=norms.tolist(),
                                  physicsClientId=self.client)
        bid = p.createMultiBody(0, collision, vis, basePosition=pos, baseOrientation=orn,
                                physicsClientId=self.client)
        p.changeVisualShape(bid, -1, textureUniqueId=self._texture(texture), rgbaColor=list(rgba),
                            physicsClientId=self.client)
        return bid

    def _build_ground(self, collision: bool) -> int:
        sc = self.scene
        if sc.room is not None:
            x0, x1, y0, y1 = sc.room
            lo_x, hi_x, lo_y, hi_y = x0 - 0.2, x1 + 0.2, y0 - 0.2, y1 + 0.2
            fine = (max(lo_x, -0.5), min(hi_x, 7.0), max(lo_y, -4.0), min(hi_y, 4.0))
        else:
            lo_x, hi_x, lo_y, hi_y = -20.0, 45.0, -40.0, 40.0
            fine = (-0.5, 7.0, -4.0, 4.0)
            if sc.fine_area is not None:
                fine = sc.fine_area
        eps = 0.002
        ex, ey = [], []
        for h in sc.holes:
            ex += [h.x0, h.x0 + eps, h.x1 - eps, h.x1]
            ey += [h.y0, h.y0 + eps, h.y1 - eps, h.y1]
        # The Tiny renderer's cost grows with the triangle count: fine only where bumps need it.
        step = 0.05 if sc.roughness > 0.004 else (0.07 if sc.patches else (0.1 if sc.hills else 0.12))
        xs = grid_axis(lo_x, hi_x, fine[0], fine[1], step, ex, self.start.x, 0.04)
        ys = grid_axis(lo_y, hi_y, fine[2], fine[3], 1.6 * step, ey, self.start.y, 0.04)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        Z = self.terrain.surface(X, Y)
        mesh = grid_mesh(xs, ys, Z, TEXTURES[sc.ground].size_m)
        col = -1
        if collision:
            if (sc.terrain == "flat" and sc.roughness == 0 and not sc.holes and not sc.hills
                    and not sc.patches):
                col = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=self.client)
            else:
                col = p.createCollisionShape(
                    p.GEOM_MESH, vertices=mesh[0].tolist(), indices=mesh[1].tolist(),
                    flags=p.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=self.client)
        gid = self._mesh_body(mesh, sc.ground, (1, 1, 1, 1), col, [0, 0, 0], [0, 0, 0, 1])
        p.setCollisionFilterGroupMask(gid, -1, _GROUP_GROUND, 0xFFFF, physicsClientId=self.client)
        # Bullet multiplies the two bodies' coefficients: 1 here leaves the wheels' own.
        p.changeDynamics(gid, -1, lateralFriction=1.0, physicsClientId=self.client)
        self.kinds[gid] = "ground"
        return gid

    def _footprint_base(self, o: ObstacleSpec) -> float:
        """Lowest ground height under the footprint (the obstacle sinks in, never floats)."""
        c, s = math.cos(o.yaw), math.sin(o.yaw)
        pts = [(0.0, 0.0)] + [(sx * o.size[0] / 2, sy * o.size[1] / 2)
                              for sx in (-1, 1) for sy in (-1, 1)]
        xs = np.array([o.x + c * a - s * b for a, b in pts])
        ys = np.array([o.y + s * a + c * b for a, b in pts])
        return float(np.min(self.terrain.surface(xs, ys))) - 0.005

    def _build_obstacle(self, o: ObstacleSpec) -> int:
        z0 = self._footprint_base(o)
        orn = p.getQuaternionFromEuler([0, 0, o.yaw])
        tex_m = TEXTURES[o.texture].size_m
        if o.kind in ("box", "wall", "curb"):
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[s / 2 for s in o.size],
                                         physicsClientId=self.client)
            return self._mesh_body(box_mesh(o.size, tex_m), o.texture, o.rgba, col,
                                   [o.x, o.y, z0 + o.size[2] / 2], orn)
        if o.kind == "cylinder":
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=o.size[0] / 2, height=o.size[2],
                                         physicsClientId=self.client)
            return self._mesh_body(cylinder_mesh(o.size[0], o.size[2], tex_m), o.texture, o.rgba,
                                   col, [o.x, o.y, z0 + o.size[2] / 2], orn)
        lo, hi = (np.asarray(v) for v in object_aabb(o.model))
        scale = o.size[2] / max(float(hi[2] - lo[2]), 1e-6)
        centre = (lo + hi) / 2 * scale
        c, s = math.cos(o.yaw), math.sin(o.yaw)
        off = np.array([c * centre[0] - s * centre[1], s * centre[0] + c * centre[1]])
        pos = [o.x - off[0], o.y - off[1], z0 - lo[2] * scale]
        return p.loadURDF(o.model, pos, orn, globalScaling=scale, useFixedBase=True,
                          physicsClientId=self.client)

    def _build_room(self) -> list[int]:
        if self.scene.room is None:
            return []
        x0, x1, y0, y1 = self.scene.room
        t, h = 0.1, 2.5
        tex = self.scene.wall_texture
        walls = [((x1 + t / 2, (y0 + y1) / 2), (t, y1 - y0 + 2 * t)),
                 ((x0 - t / 2, (y0 + y1) / 2), (t, y1 - y0 + 2 * t)),
                 (((x0 + x1) / 2, y1 + t / 2), (x1 - x0, t)),
                 (((x0 + x1) / 2, y0 - t / 2), (x1 - x0, t))]
        ids = []
        for (cx, cy), (sx, sy) in walls:
            z0 = float(np.min(self.terrain.surface(np.array([cx]), np.array([cy])))) - 0.05
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[sx / 2, sy / 2, h / 2],
                                         physicsClientId=self.client)
            bid = self._mesh_body(box_mesh((sx, sy, h), TEXTURES[tex].size_m), tex,
                                  (1, 1, 1, 1), col, [cx, cy, z0 + h / 2], [0, 0, 0, 1])
            self.kinds[bid] = "room-wall"
            ids.append(bid)
        return ids

    # -- robot API ---------------------------------------------------------------------------

    def _check(self) -> None:
        if self._closed:
            raise WorldClosedError("this SimWorld is closed")

    def _need_body(self) -> DiffDriveBody | WheeledBody:
        self._check()
        if self.body is None:
            raise SceneError("this world has no robot (build it with robot=True)")
        return self.body

    def step(self, dt: float, v: float, w: float) -> None:
        """Advance the world by ``dt`` seconds with the robot commanded to ``(v, w)``
        (m/s, rad/s; clipped to the body's limits and ramped by its acceleration limits)."""
        body = self._need_body()
        if not (dt > 0 and math.isfinite(dt)):
            raise SceneError(f"dt must be a positive number of seconds, got {dt!r}")
        if not (math.isfinite(v) and math.isfinite(w)):
            raise SceneError(f"command must be finite, got v={v!r} w={w!r}")
        body.command(v, w)
        self._advance(body, dt)

    def step_wheels(self, dt: float, v_left: float, v_right: float) -> None:
        """Advance ``dt`` seconds with the two wheels driven at these surface speeds (m/s):
        what a motor driver's PWM does (wheeled body only)."""
        body = self._need_body()
        if not isinstance(body, WheeledBody):
            raise SceneError("step_wheels needs the wheeled body")
        if not (dt > 0 and math.isfinite(dt) and math.isfinite(v_left) and math.isfinite(v_right)):
            raise SceneError(f"bad wheel step dt={dt!r} v_left={v_left!r} v_right={v_right!r}")
        body.command_wheels(v_left, v_right)
        self._advance(body, dt)

    def _advance(self, body: DiffDriveBody | WheeledBody, dt: float) -> None:
        n = max(1, int(round(dt / self.physics_dt)))
        for _ in range(n):
            body.substep(self.physics_dt)
            p.stepSimulation(physicsClientId=self.client)
            if isinstance(body, WheeledBody):
                body.after_step()
            else:
                body.settle()
            self.time += self.physics_dt
            self._check_safety(body)
            if self.gyro is not None:
                _, orn = p.getBasePositionAndOrientation(body.body, physicsClientId=self.client)
                R = np.asarray(p.getMatrixFromQuaternion(orn), float).reshape(3, 3)
                omega = p.getBaseVelocity(body.body, physicsClientId=self.client)[1]
                self.gyro.sample(self.time, R, omega)

    def take_gyro(self) -> np.ndarray | None:
        """The rig's gyro samples since the last call (:meth:`SimGyro.take`); None without a robot."""
        self._check()
        return self.gyro.take() if self.gyro is not None else None

    def _check_safety(self, body: DiffDriveBody | WheeledBody) -> None:
        """Falls and collisions after every physics step, from the simulator's own state."""
        rec = self.safety
        rec.steps += 1
        pose = body.pose()
        for c in p.getContactPoints(bodyA=body.body, physicsClientId=self.client):
            other = c[2]
            if other != self.ground_id:
                rec.note("collision", self.time, pose, self.kinds.get(other, "unknown"))
        if not isinstance(body, WheeledBody):
            return
        pts = body.wheel_points()
        nominal = self.terrain.height(pts[:, 0], pts[:, 1])
        sunk = float(np.max(nominal - pts[:, 2]))
        rec.min_wheel_margin = min(rec.min_wheel_margin, -sunk)
        if sunk > FALL_DEPTH_M:
            rec.note("fall", self.time, pose, f"wheel {sunk * 100:.0f} cm below the ground")
        roll, pitch = body.roll_pitch()
        tilt = math.degrees(max(abs(roll), abs(pitch)))
        rec.max_tilt_deg = max(rec.max_tilt_deg, tilt)
        if tilt > body.cfg.max_tilt_deg:
            rec.note("fall", self.time, pose, f"tilted {tilt:.0f} deg")

    def pose(self) -> Pose2D:
        """True planar pose of the robot (or the fixed rig pose without a robot)."""
        self._check()
        return self.body.pose() if self.body is not None else self.start

    def odometry(self) -> Pose2D:
        """Pose integrated from the wheel speeds (drifts when the robot is blocked)."""
        return self._need_body().odometry()

    def velocity(self) -> tuple[float, float]:
        """Achieved ``(v, w)`` of the drive after the acceleration limits."""
        return self._need_body().vel

    def contacts(self) -> list[Contact]:
        """Everything the robot touches except the ground."""
        body = self._need_body()
        out = []
        for c in p.getContactPoints(bodyA=body.body, physicsClientId=self.client):
            other = c[2]
            if other == self.ground_id:
                continue
            out.append(Contact(body=other, kind=self.kinds.get(other, "unknown"),
                               position=tuple(float(v) for v in c[5]), normal_force=float(c[9])))
        return out

    # -- rendering ----------------------------------------------------------------------------

    def camera_pose(self, pose: Pose2D | None = None) -> CameraPose:
        """The rig's pose when the robot stands at ``pose`` (default: where it is; on the
        wheeled body the rig is fixed to the chassis, so it pitches and rolls with it)."""
        if pose is None and isinstance(self.body, WheeledBody):
            R = self.body.rotation()
            off = np.array([self.rig.mount_x, 0.0, self.rig.mount_height - self.body.z_rest])
            return CameraPose(position=self.body.position() + R @ off, rotation=R)
        pose = pose or self.pose()
        R = self.terrain.frame(pose)
        ground = np.array([pose.x, pose.y, float(self.terrain.height(pose.x, pose.y))])
        pos = ground + R @ np.array([self.rig.mount_x, 0.0, self.rig.mount_height])
        return CameraPose(position=pos, rotation=R)

    def _light(self) -> dict[str, Any]:
        lt = self.scene.lighting
        return dict(lightDirection=list(lt.direction), lightColor=list(lt.color),
                    lightAmbientCoeff=lt.ambient, lightDiffuseCoeff=lt.diffuse,
                    lightSpecularCoeff=lt.specular, shadow=int(lt.shadow))

    def render_stereo(self, camera: CameraPose | None = None,
                      rng: np.random.Generator | None = None) -> StereoRender:
        """Render the rig (at the robot, or at ``camera``) with ground truth for the left view."""
        self._check()
        cfg = self.rig
        cam = camera or self.camera_pose()
        eye_l, eye_r = rigmod.eyes(cfg, cam)
        light = self._light()
        lv = rigmod.render_view(self.client, cfg, eye_l, cam, light)
        rv = rigmod.render_view(self.client, cfg, eye_r, cam, light, segmentation=False)
        sky = _sky(cfg.height, cfg.width)
        for v in (lv, rv):
            v.rgb[v.seg < 0] = sky[v.seg < 0]
        left, right, color = rigmod.sensor_images(cfg, lv.rgb, rv.rgb, self.scene.lighting.exposure,
                                                  rng if rng is not None else self.rng)
        depth = lv.depth.copy()
        depth[~np.isfinite(depth)] = np.nan
        cal = cfg.calibration()
        disp = fmt.depth_to_disparity(depth, cal.f, cal.baseline)
        mask = self._classify(lv)
        return StereoRender(left=left, right=right, color=color, depth=depth, disparity=disp,
                            mask=mask, seg=lv.seg, calibration=cal, time=self.time)

    def _classify(self, view: rigmod.RawView) -> np.ndarray:
        seg = view.seg
        mask = np.zeros(seg.shape, np.uint8)
        ground = seg == self.ground_id
        mask[ground] = MASK_GROUND
        obstacle_ids = np.array(self.obstacle_ids + self.room_ids, np.int32)
        mask[np.isin(seg, obstacle_ids)] = MASK_OBSTACLE
        if self.scene.holes and ground.any():
            pts = rigmod.backproject(self.rig, view, ground)
            low = pts[:, 2] < self.terrain.height(pts[:, 0], pts[:, 1]) - NEGATIVE_DEPTH_M
            idx = np.flatnonzero(ground.ravel())[low]
            mask.ravel()[idx] = MASK_NEGATIVE
        return mask

    # -- ground truth for labels --------------------------------------------------------------

    def corridor(self, width: float, lookahead: float = 3.0, max_height: float = 0.45,
                 pose: Pose2D | None = None) -> CorridorHit:
        """Nearest obstacle or hole in the corridor ``width`` wide straight ahead of the rig.

        Distance is measured forward (along the robot's heading, parallel to the ground under
        it) from the point below the rig's optical centres, the paper's "distance of the
        closest object to the camera". Obstacles are found by a fan of horizontal rays at
        heights 2 cm to ``max_height`` above that ground (anything lower the robot drives over,
        anything higher it passes under); holes by their footprint.
        """
        self._check()
        pose = pose or self.pose()
        R = self.terrain.frame(pose)
        ground = np.array([pose.x, pose.y, float(self.terrain.height(pose.x, pose.y))])
        origin = ground + R[:, 0] * self.rig.mount_x
        ys = np.linspace(-width / 2, width / 2, max(3, int(math.ceil(width / 0.02)) + 1))
        hs = np.array([h for h in (0.02, 0.035, 0.05, 0.08, 0.12, 0.18, 0.25, 0.33, 0.42, 0.55,
                                   0.7, 0.9, 1.2) if h <= max_height] or [0.02])
        Yg, Hg = np.meshgrid(ys, hs, indexing="ij")
        starts = origin + Yg.reshape(-1, 1) * R[:, 1] + Hg.reshape(-1, 1) * R[:, 2]
        ends = starts + lookahead * R[:, 0]
        best = CorridorHit(None)
        # Static bodies enter the broadphase only at a collision pass.
        p.performCollisionDetection(physicsClientId=self.client)
        hits = p.rayTestBatch(starts.tolist(), ends.tolist(), collisionFilterMask=_GROUP_OBSTACLE,
                              physicsClientId=self.client)
        for hit in hits:
            bid, frac = hit[0], hit[2]
            if bid < 0 or bid == self.ground_id or (self.body and bid == self.body.body):
                continue
            d = frac * lookahead
            if best.distance is None or d < best.distance:
                idx = self.obstacle_ids.index(bid) if bid in self.obstacle_ids else -1
                best = CorridorHit(float(d), self.kinds.get(bid, "unknown"), idx, body=bid)
        for k, h in enumerate(self.scene.holes):
            d = _hole_distance(h, origin, R, width, lookahead)
            if d is not None and (best.distance is None or d < best.distance):
                best = CorridorHit(d, h.kind, k, negative=True)
        return best

    def close(self) -> None:
        """Disconnect the private client (safe to call twice)."""
        if getattr(self, "_closed", True):
            return
        self._closed = True
        try:
            p.disconnect(physicsClientId=self.client)
        except p.error:  # pragma: no cover - already gone
            pass

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass


def _hole_distance(h: HoleSpec, origin: np.ndarray, R: np.ndarray, width: float,
                   lookahead: float) -> float | None:
    """Forward distance to the near edge of a hole inside the corridor (sampled every 1 cm)."""
    x1 = min(h.x1, origin[0] + lookahead + width + 1)
    xs = np.arange(h.x0 + 0.003, x1, 0.01)
    y0, y1 = max(h.y0, origin[1] - lookahead - width), min(h.y1, origin[1] + lookahead + width)
    ys = np.arange(y0 + 0.003, y1, 0.01)
    if xs.size == 0 or ys.size == 0:
        return None
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    rel = np.stack([X - origin[0], Y - origin[1]], -1)
    fwd = rel @ R[:2, 0] / max(np.linalg.norm(R[:2, 0]), 1e-9)
    left = rel @ R[:2, 1] / max(np.linalg.norm(R[:2, 1]), 1e-9)
    ok = (np.abs(left) <= width / 2) & (fwd > 0) & (fwd <= lookahead)
    return float(fwd[ok].min()) if ok.any() else None


def _sky(rows: int, cols: int) -> np.ndarray:
    """A sky gradient (RGB) that depends on the row only, so it is identical in both views."""
    t = np.linspace(0.0, 1.0, rows, dtype=np.float32)[:, None, None]
    top, horizon = np.array([150, 185, 230], np.float32), np.array([225, 232, 240], np.float32)
    img = top * (1 - t) + horizon * t
    return np.broadcast_to(img, (rows, cols, 3)).astype(np.uint8)


