"""Robot bodies for the simulated world: a wheeled differential-drive robot, and a kinematic box.

:class:`WheeledBody` (the default, ``BodyConfig.model = "wheeled"``) is a PyBullet multibody: a
chassis, two driven wheels on revolute joints with velocity motors under a torque limit, and two
frictionless ball casters. Gravity, wheel-ground friction and contacts decide how it moves, so
it pitches and rolls over bumps and slopes, slips when the wheels cannot grip, and falls into
holes. Odometry integrates the wheel joints' angles (what encoders measure), so it drifts from
the true pose exactly when the wheels slip or are blocked.

:class:`DiffDriveBody` (``model = "box"``) is the older kinematic stand-in: a rigid box (PyBullet dynamics: gravity, friction-free sliding, contacts with the
obstacles) whose planar velocity a motor controller sets every physics step to the commanded
``(v, w)`` after acceleration and speed limits, the way a velocity-controlled base tracks a
setpoint. Wheels are not simulated: odometry integrates the achieved wheel speeds (what
encoders report), so it drifts from the true pose when the body is blocked by a wall, exactly
the failure a real robot shows; optional multiplicative noise models wheel slip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p


@dataclass(frozen=True)
class BodyConfig:
    """Size and drive limits of the simulated base (defaults: a small 0.40 x 0.34 m robot).

    ``model`` is ``"wheeled"`` (:class:`WheeledBody`) or ``"box"`` (:class:`DiffDriveBody`).
    For the wheeled body: ``clearance`` is the chassis' height above flat ground, ``track`` the
    distance between the wheels' contact patches, ``wheel_torque`` each motor's limit (N m),
    ``friction`` the wheel-ground friction coefficient, ``max_tilt_deg`` the roll/pitch beyond
    which the robot counts as fallen.
    """

    length: float = 0.40
    width: float = 0.34
    height: float = 0.16
    mass: float = 8.0
    clearance: float = 0.02
    max_v: float = 1.0
    max_w: float = 2.5
    max_accel: float = 1.0
    max_alpha: float = 4.0
    odom_noise: float = 0.0
    model: str = "wheeled"
    wheel_radius: float = 0.07
    wheel_width: float = 0.04
    track: float = 0.26
    wheel_torque: float = 2.5
    friction: float = 1.0
    max_tilt_deg: float = 30.0

    def __post_init__(self) -> None:
        if self.model not in ("wheeled", "box"):
            from .errors import SceneError

            raise SceneError(f"body model must be 'wheeled' or 'box', got {self.model!r}")


@dataclass(frozen=True)
class Pose2D:
    """Planar pose: ``x``, ``y`` metres, ``yaw`` radians (counter-clockwise from +x)."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class DiffDriveBody:
    """The box robot in a PyBullet client; the world calls :meth:`substep` each physics step."""

    def __init__(self, client: int, cfg: BodyConfig, start: Pose2D, ground_z: float,
                 rng: np.random.Generator | None = None) -> None:
        self.client = client
        self.cfg = cfg
        half = [cfg.length / 2, cfg.width / 2, cfg.height / 2]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.2, 0.25, 0.3, 1],
                                  physicsClientId=client)
        self.z0 = ground_z + cfg.clearance + cfg.height / 2
        self.body = p.createMultiBody(
            cfg.mass, col, vis, basePosition=[start.x, start.y, self.z0],
            baseOrientation=p.getQuaternionFromEuler([0, 0, start.yaw]), physicsClientId=client,
        )
        # No friction: the motor controller, not ground contact, sets the planar motion.
        p.changeDynamics(self.body, -1, lateralFriction=0.0, spinningFriction=0.0,
                         rollingFriction=0.0, physicsClientId=client)
        self.cmd = (0.0, 0.0)
        self.vel = (0.0, 0.0)
        self._odom = [start.x, start.y, start.yaw]
        self._rng = rng or np.random.default_rng(0)

    def command(self, v: float, w: float) -> None:
        c = self.cfg
        self.cmd = (float(np.clip(v, -c.max_v, c.max_v)), float(np.clip(w, -c.max_w, c.max_w)))

    def substep(self, dt: float) -> None:
        """Ramp towards the command within the acceleration limits and drive the box."""
        c = self.cfg
        v, w = self.vel
        v += float(np.clip(self.cmd[0] - v, -c.max_accel * dt, c.max_accel * dt))
        w += float(np.clip(self.cmd[1] - w, -c.max_alpha * dt, c.max_alpha * dt))
        self.vel = (v, w)
        _, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        yaw = p.getEulerFromQuaternion(orn)[2]
        lin, _ = p.getBaseVelocity(self.body, physicsClientId=self.client)
        p.resetBaseVelocity(self.body, [v * math.cos(yaw), v * math.sin(yaw), lin[2]], [0, 0, w],
                            physicsClientId=self.client)
        # Encoders see the wheel speeds, blocked or not.
        if c.odom_noise > 0:
            v *= 1.0 + self._rng.normal(0, c.odom_noise)
            w *= 1.0 + self._rng.normal(0, c.odom_noise)
        th = self._odom[2] + 0.5 * w * dt
        self._odom[0] += v * math.cos(th) * dt
        self._odom[1] += v * math.sin(th) * dt
        self._odom[2] = wrap_angle(self._odom[2] + w * dt)

    def settle(self) -> None:
        """Keep the box upright (a real base does not tip over from the controller's push)."""
        pos, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        roll, pitch, yaw = p.getEulerFromQuaternion(orn)
        if abs(roll) > 1e-3 or abs(pitch) > 1e-3:
            p.resetBasePositionAndOrientation(self.body, pos, p.getQuaternionFromEuler([0, 0, yaw]),
                                              physicsClientId=self.client)

    def pose(self) -> Pose2D:
        pos, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        return Pose2D(float(pos[0]), float(pos[1]), float(p.getEulerFromQuaternion(orn)[2]))

    def odometry(self) -> Pose2D:
        return Pose2D(*self._odom)


def _quaternion(R: np.ndarray) -> list[float]:
    """(x, y, z, w) of a rotation matrix (columns: the body's axes in the world)."""
    m = np.asarray(R, float)
    w = math.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2, m[2, 1] - m[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2, m[0, 2] - m[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2, m[1, 0] - m[0, 1])
    return [x, y, z, w]


def _rotation(orn) -> np.ndarray:
    return np.asarray(p.getMatrixFromQuaternion(orn), float).reshape(3, 3)


class WheeledBody:
    """A two-wheeled differential-drive robot with ball casters, driven through its motors.

    The world calls :meth:`substep` before each physics step: the commanded ``(v, w)`` is
    ramped within the acceleration limits, split into wheel speeds ``(v -+ w track / 2) / r``
    and handed to the joints' velocity motors (torque-limited); after the step
    :meth:`after_step` integrates odometry from the joint angles.
    """

    LEFT, RIGHT = 0, 1
    #: Centre of mass in the chassis frame (PyBullet reports the base's pose there): 1.5 cm behind
    #: the axle, so most of the weight stays on the wheels up and down a 15 degree slope.
    _COM = (-0.015, 0.0, 0.0)
    #: Caster suspension: a preloaded spring on a 4 cm stroke, with a damper and seal friction.
    #: The preload (more than the rear caster's static share on flat ground: at most 78 N x
    #: 0.015 / 0.15 = 7.8 N, 3.0 N measured, the wheels' links moving the whole robot's centre
    #: of mass nearer the axle) keeps it on its stop at rest and under full acceleration, so the
    #: robot stands level on its wheels; the rate gives 1 cm (a quarter of the stroke) under the
    #: largest static load on the design grade (15 deg, rear caster uphill, 18.8 N). Past the
    #: preload a caster on a crest gives way (1.7 mm per N) instead of carrying the robot.
    CASTER_PRELOAD_N = 13.0
    CASTER_RATE_N_PER_M = 600.0
    #: About 0.75 of critical for half the robot's mass on one caster (2 sqrt(600 x 4) = 98).
    CASTER_DAMPING_NS_PER_M = 73.0
    CASTER_FRICTION_N = 2.0
    CASTER_STROKE_M = 0.04
    CASTERS = (2, 3)

    def __init__(self, client: int, cfg: BodyConfig, start: Pose2D, ground_z: float,
                 rng: np.random.Generator | None = None,
                 frame: np.ndarray | None = None) -> None:
        self.client = client
        self.cfg = cfg
        c = cfg
        ch = max(c.height - 0.04, 0.06)  # chassis box height (the wheels stand under it)
        self.chassis_half = (c.length / 2, c.width / 2, ch / 2)
        # Chassis centre above flat ground (the wheels and casters set it; at least 4 cm of
        # clearance so bumps and hole edges meet the wheels first).
        self.z_rest = max(c.clearance, 0.04) + ch / 2
        self.body = self._create_body(start, ground_z, frame)
        self._set_up_joints()
        # Wheel spin that moves the robot forward: local +z of the turned wheel is robot -y,
        # so a positive joint velocity rolls the wheel backwards.
        self._sign = -1.0
        self.cmd = (0.0, 0.0)
        self.vel = (0.0, 0.0)
        self._odom = [start.x, start.y, start.yaw]
        self._angles = self._joint_angles()
        self.wheel_travel = [0.0, 0.0]  # metres rolled by each wheel (encoder count x step)
        self._wheel_targets: tuple[float, float] | None = None
        self._rng = rng or np.random.default_rng(0)

    def _create_body(self, start: Pose2D, ground_z: float, frame: np.ndarray | None) -> int:
        """The chassis with its wheels and casters, standing on the ground at ``start``."""
        c, client = self.cfg, self.client
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(self.chassis_half),
                                     physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(self.chassis_half),
                                  rgbaColor=[0.2, 0.25, 0.3, 1], physicsClientId=client)
        links = self._wheel_and_caster_links()
        self.z0 = ground_z + self.z_rest
        # Standing on the ground under it (``frame``: columns forward, left, up), not level
        # and half inside a slope.
        R = np.eye(3) if frame is None else np.asarray(frame, float)
        orn = _quaternion(R) if frame is not None else p.getQuaternionFromEuler([0, 0, start.yaw])
        # (basePosition is the link frame's origin; PyBullet reports the centre of mass later)
        origin = np.array([start.x, start.y, ground_z]) + R[:, 2] * self.z_rest
        return p.createMultiBody(
            max(c.mass - 0.9, 1.0), col, vis, basePosition=origin.tolist(),
            baseOrientation=orn,
            baseInertialFramePosition=list(self._COM), physicsClientId=client, **links)

    def _wheel_and_caster_links(self) -> dict:
        """``createMultiBody``'s link arguments: two wheels on revolute joints beside the axle,
        two ball casters on sprung prismatic joints fore and aft."""
        c, client = self.cfg, self.client
        r = c.wheel_radius
        axle_dz = r - self.z_rest  # axle below the chassis centre
        caster_r = 0.025
        # The front caster 4 mm short of the ground with the centre of mass behind the
        # axle: the robot stands level on its wheels and the rear caster (most of the weight on
        # the wheels, for traction) and rocks onto the front caster only when braking or going
        # downhill (four rigid contacts would share the weight arbitrarily).
        caster_dz = caster_r - self.z_rest
        caster_x = c.length / 2 - 0.05
        # A sphere collides like a tyre's contact patch: one point under the axle. A Bullet
        # cylinder touches a plane at its rim edges, which scrubs in every turn.
        wcol = p.createCollisionShape(p.GEOM_SPHERE, radius=r, physicsClientId=client)
        wvis = p.createVisualShape(p.GEOM_CYLINDER, radius=r, length=c.wheel_width,
                                   rgbaColor=[0.05, 0.05, 0.05, 1], physicsClientId=client)
        ccol = p.createCollisionShape(p.GEOM_SPHERE, radius=caster_r, physicsClientId=client)
        # The cylinder's axis is its local z: turn it onto the robot's y axis.
        wheel_orn = p.getQuaternionFromEuler([math.pi / 2, 0, 0])
        half_track = c.track / 2
        return dict(
            linkMasses=[0.4, 0.4, 0.05, 0.05],
            linkCollisionShapeIndices=[wcol, wcol, ccol, ccol],
            linkVisualShapeIndices=[wvis, wvis, -1, -1],
            linkPositions=[[0, half_track, axle_dz], [0, -half_track, axle_dz],
                           [caster_x, 0, caster_dz + 0.004], [-caster_x, 0, caster_dz]],
            linkOrientations=[wheel_orn, wheel_orn, [0, 0, 0, 1], [0, 0, 0, 1]],
            linkInertialFramePositions=[[0, 0, 0]] * 4,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 4,
            linkParentIndices=[0, 0, 0, 0],
            # Casters on sprung prismatic joints: rigid ones would hold the wheels off the ground
            # in every dip (the robot high-centres on its casters where a slope begins), and a
            # spring without preload would let the robot rock on them at rest.
            linkJointTypes=[p.JOINT_REVOLUTE, p.JOINT_REVOLUTE, p.JOINT_PRISMATIC, p.JOINT_PRISMATIC],
            # The axis is in the joint (= child link) frame, turned by wheel_orn.
            linkJointAxis=[[0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0, 1]],
        )

    def _set_up_joints(self) -> None:
        """Wheel motors (velocity control under the torque limit), caster springs, chassis
        friction."""
        c, client = self.cfg, self.client
        for j in (self.LEFT, self.RIGHT):
            p.changeDynamics(self.body, j, lateralFriction=c.friction, rollingFriction=0.0,
                             spinningFriction=0.0, physicsClientId=client)
            p.setJointMotorControl2(self.body, j, p.VELOCITY_CONTROL, targetVelocity=0.0,
                                    force=c.wheel_torque, physicsClientId=client)
        for j in self.CASTERS:  # ball casters: roll freely (modelled as frictionless), sprung
            # (joint position = compression: 0 on the stop, the caster fully out)
            p.changeDynamics(self.body, j, lateralFriction=0.0, rollingFriction=0.0,
                             spinningFriction=0.0, jointLowerLimit=0.0,
                             jointUpperLimit=self.CASTER_STROKE_M, physicsClientId=client)
        self._caster_springs()
        p.changeDynamics(self.body, -1, lateralFriction=0.3, physicsClientId=client)

    def _caster_springs(self) -> None:
        """This physics step's caster forces: the spring (preload + rate x compression) as a
        force pair between the caster and the chassis along the chassis' up axis, the damper
        and the friction as a velocity motor holding the joint still with at most
        ``friction + damping x |speed|``. (An explicit damping force would be unstable: 73 N
        s/m on a 50 g caster at 240 Hz is six times what an explicit step can take; the motor
        is solved with the contacts and can only take speed away.)"""
        client = self.client
        up = self.rotation()[:, 2]
        for j, (x, v, _, _) in zip(self.CASTERS, p.getJointStates(
                self.body, list(self.CASTERS), physicsClientId=client)):
            force = (self.CASTER_PRELOAD_N + self.CASTER_RATE_N_PER_M * max(x, 0.0)) * up
            at = p.getLinkState(self.body, j, physicsClientId=client)[0]
            p.applyExternalForce(self.body, j, (-force).tolist(), at, p.WORLD_FRAME,
                                 physicsClientId=client)
            p.applyExternalForce(self.body, -1, force.tolist(), at, p.WORLD_FRAME,
                                 physicsClientId=client)
            p.setJointMotorControl2(self.body, j, p.VELOCITY_CONTROL, targetVelocity=0.0,
                                    force=self.CASTER_FRICTION_N
                                    + self.CASTER_DAMPING_NS_PER_M * abs(v),
                                    physicsClientId=client)

    def _joint_angles(self) -> tuple[float, float]:
        s = p.getJointStates(self.body, [self.LEFT, self.RIGHT], physicsClientId=self.client)
        return (self._sign * s[0][0], self._sign * s[1][0])

    def command(self, v: float, w: float) -> None:
        c = self.cfg
        self._wheel_targets = None
        self.cmd = (float(np.clip(v, -c.max_v, c.max_v)), float(np.clip(w, -c.max_w, c.max_w)))

    def command_wheels(self, v_left: float, v_right: float) -> None:
        """Wheel surface speeds (m/s) straight to the motors, as PWM does (no ramp here)."""
        lim = self.cfg.max_v + self.cfg.max_w * self.cfg.track / 2
        self._wheel_targets = (float(np.clip(v_left, -lim, lim)), float(np.clip(v_right, -lim, lim)))

    def substep(self, dt: float) -> None:
        c = self.cfg
        if self._wheel_targets is None:
            v, w = self.vel
            v += float(np.clip(self.cmd[0] - v, -c.max_accel * dt, c.max_accel * dt))
            w += float(np.clip(self.cmd[1] - w, -c.max_alpha * dt, c.max_alpha * dt))
            self.vel = (v, w)
            vl, vr = v - w * c.track / 2, v + w * c.track / 2
        else:
            vl, vr = self._wheel_targets
            self.vel = ((vl + vr) / 2, (vr - vl) / c.track)
        for j, vw in ((self.LEFT, vl), (self.RIGHT, vr)):
            p.setJointMotorControl2(self.body, j, p.VELOCITY_CONTROL,
                                    targetVelocity=self._sign * vw / c.wheel_radius,
                                    force=c.wheel_torque, physicsClientId=self.client)
        self._caster_springs()

    def after_step(self) -> None:
        """Integrate odometry from the change of the wheel joint angles."""
        c = self.cfg
        a = self._joint_angles()
        dl = (a[0] - self._angles[0]) * c.wheel_radius
        dr = (a[1] - self._angles[1]) * c.wheel_radius
        self._angles = a
        self.wheel_travel[0] += dl
        self.wheel_travel[1] += dr
        if c.odom_noise > 0:
            dl *= 1.0 + self._rng.normal(0, c.odom_noise)
            dr *= 1.0 + self._rng.normal(0, c.odom_noise)
        d, dth = (dl + dr) / 2, (dr - dl) / c.track
        th = self._odom[2] + 0.5 * dth
        self._odom[0] += d * math.cos(th)
        self._odom[1] += d * math.sin(th)
        self._odom[2] = wrap_angle(self._odom[2] + dth)

    def settle(self) -> None:
        """Nothing to do: gravity and the contacts hold the wheeled body."""

    def rotation(self) -> np.ndarray:
        """Chassis rotation (3, 3): columns forward, left, up in the world."""
        _, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        return _rotation(orn)

    def position(self) -> np.ndarray:
        """World position of the chassis frame's origin (midway between the wheels' axles,
        ``z_rest`` above the ground), not of the centre of mass."""
        pos, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        return np.asarray(pos, float) - _rotation(orn) @ np.asarray(self._COM)

    def roll_pitch(self) -> tuple[float, float]:
        _, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        roll, pitch, _ = p.getEulerFromQuaternion(orn)
        return float(roll), float(pitch)

    def wheel_points(self) -> np.ndarray:
        """World positions (2, 3) of the lowest points of the two wheels."""
        out = []
        for j in (self.LEFT, self.RIGHT):
            pos = p.getLinkState(self.body, j, physicsClientId=self.client)[0]
            out.append(pos)
        pts = np.asarray(out, float)
        up = self.rotation()[:, 2]
        # The lowest point of a wheel rim is about one radius down along the chassis' up axis.
        return pts - self.cfg.wheel_radius * up[None, :]

    def pose(self) -> Pose2D:
        """Planar pose of the point midway between the wheels (the turning centre)."""
        pos, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        R = _rotation(orn)
        o = np.asarray(pos, float) - R @ np.asarray(self._COM)
        return Pose2D(float(o[0]), float(o[1]), float(math.atan2(R[1, 0], R[0, 0])))

    def odometry(self) -> Pose2D:
        return Pose2D(*self._odom)
