"""Drivetrains the simulated base can move: the protocol the base needs and a kinematic default.

The simulated base only needs ``set_velocity(v, w)``, ``step(dt)`` and ``pose()``; the robot
package passes a PyBullet-backed object with the same three methods to drive the simulated robot.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable


@runtime_checkable
class Drivetrain(Protocol):
    """What the simulated base drives."""

    def set_velocity(self, v_mps: float, w_radps: float) -> None:
        """Command body linear (m/s) and angular (rad/s, CCW positive) velocity."""

    def step(self, dt: float) -> None:
        """Advance the drivetrain by ``dt`` seconds."""

    def pose(self) -> tuple[float, float, float]:
        """``(x_m, y_m, heading_rad)`` in the odometry frame."""


class KinematicDiffDrive:
    """Ideal differential drive: wheel speeds follow the command within acceleration limits.

    Parameters
    ----------
    wheel_base_m : float
        Distance between the wheels; wheel speeds are limited to ``max_wheel_mps``.
    max_accel_mps2, max_wheel_mps : float, optional
        Physical limits (``None`` = follow the command exactly, which is what the firmware's
        dead-reckoning assumes).
    """

    def __init__(
        self,
        wheel_base_m: float = 0.2,
        max_accel_mps2: float | None = None,
        max_wheel_mps: float | None = None,
        pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.wheel_base_m = float(wheel_base_m)
        self.max_accel = max_accel_mps2
        self.max_wheel = max_wheel_mps
        self.x, self.y, self.theta = (float(v) for v in pose)
        self._cmd = (0.0, 0.0)
        self.v_left = self.v_right = 0.0
        self.distance_m = 0.0

    def set_velocity(self, v_mps: float, w_radps: float) -> None:
        self._cmd = (float(v_mps), float(w_radps))

    def step(self, dt: float) -> None:
        if dt <= 0:
            return
        v, w = self._cmd
        half = w * self.wheel_base_m / 2
        targets = [v - half, v + half]
        if self.max_wheel is not None:
            peak = max(abs(t) for t in targets)
            if peak > self.max_wheel:
                targets = [t * self.max_wheel / peak for t in targets]
        wheels = [self.v_left, self.v_right]
        for i, t in enumerate(targets):
            if self.max_accel is None:
                wheels[i] = t
            else:
                dv = max(-self.max_accel * dt, min(self.max_accel * dt, t - wheels[i]))
                wheels[i] += dv
        self.v_left, self.v_right = wheels
        v_act = (self.v_left + self.v_right) / 2
        w_act = (self.v_right - self.v_left) / self.wheel_base_m
        mid = self.theta + w_act * dt / 2
        self.x += v_act * dt * math.cos(mid)
        self.y += v_act * dt * math.sin(mid)
        self.theta = (self.theta + w_act * dt + math.pi) % (2 * math.pi) - math.pi
        self.distance_m += abs(v_act) * dt

    def pose(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.theta)

    def velocity(self) -> tuple[float, float]:
        return ((self.v_left + self.v_right) / 2, (self.v_right - self.v_left) / self.wheel_base_m)
