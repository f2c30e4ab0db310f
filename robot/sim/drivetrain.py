"""The PyBullet robot as a drivetrain for ``firmware_link``'s simulated base (contract 4).

``firmware_link.simbase.BaseCore(drivetrain=SimDrivetrain(world))`` makes the simulated base's
motor commands move the robot in the simulated world, so the serial protocol, the base's
pattern executor and the camera (``sim://`` or :meth:`SimWorld.render_stereo`) all act on one
world. ``pose()`` reports the base's odometry (wheel speeds), as a real base's encoders do;
the true pose stays available as ``world.pose()``.
"""

from __future__ import annotations

from .world import SimWorld


class SimDrivetrain:
    """``set_velocity(v, w)``, ``step(dt)``, ``pose()`` over a :class:`SimWorld` with a robot."""

    def __init__(self, world: SimWorld) -> None:
        world._need_body()  # fail now, not at the first step, if the world has no robot
        self.world = world
        self._cmd = (0.0, 0.0)

    def set_velocity(self, v_mps: float, w_radps: float) -> None:
        self._cmd = (float(v_mps), float(w_radps))

    def step(self, dt: float) -> None:
        if dt > 0:
            self.world.step(dt, *self._cmd)

    def pose(self) -> tuple[float, float, float]:
        o = self.world.odometry()
        return (o.x, o.y, o.yaw)

    def velocity(self) -> tuple[float, float]:
        return self.world.velocity()
