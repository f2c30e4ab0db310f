"""A differential-drive robot body for the simulated world.

The body is a rigid box (PyBullet dynamics: gravity, friction-free sliding, contacts with the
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
    """Size and drive limits of the simulated base (defaults: a small 0.40 x 0.34 m robot)."""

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


@dataclass(frozen=True)
class Pose2D:
    """Planar pose: ``x``, ``y`` metres, ``yaw`` radians (counter-clockwise from +x)."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def distance_to(self, other: Pose2D) -> float:
        return math.hypot(self.x - other.x, self.y - other.y)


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
