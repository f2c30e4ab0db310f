"""The decision loop's slip stage: the odometry-against-gyro check and the heading recovery
after it, wired as one call per step (:class:`LoopSlip`).

:mod:`robot.slip_check` says when the odometry's heading no longer follows the body;
:mod:`robot.slip_recovery` sets the base's heading from the gyro, or ends the mission honestly.
This module only joins the two for :class:`robot.loop.RobotLoop` (moved out of ``robot/loop.py``
unchanged, to keep that module within the house's line limit): the loop gets back the reason the
mission ends for (the decider ends it) and the health reason while recovering (the decider STOPs
on it, so a GO comes only on the decider's usual path afterwards), and, after a heading was set,
the command of the recovery's nudge in place of the decider's STOP (:meth:`LoopSlip.command`).
"""

from __future__ import annotations

from .slip_check import SlipCheck
from .slip_recovery import SlipRecovery


class LoopSlip:
    """The slip check and its recovery for one mission (the loop's ``slip``; tests swap its
    ``check`` and ``recovery``)."""

    def __init__(self, camera, lockstep: bool) -> None:
        self.check = SlipCheck.for_loop(camera, lockstep=lockstep)   # odometry vs gyro
        self.recovery = SlipRecovery(self.check)

    def update(self, loop, seen, odom, status, boot, ended: bool) -> tuple[str | None, str | None]:
        """One step, after health: ``(reason the mission ends for, health reason while
        recovering)``. ``loop`` is the :class:`robot.loop.RobotLoop` (its link, memory, motion
        guard and newest STATUS's arrival time)."""
        slip = self.check.update(seen.now, odom, seen.gyro, boot, loop._status_stamp,
                                 seen.frame_time)
        return self.recovery.update(   # the heading set from the gyro, or the honest end
            slip, ended, seen.now, odom, status, loop._status_stamp, loop.link,
            getattr(loop.pipeline, "memory", None), loop.motion_guard)

    def command(self, loop, cmd, odom, now: float, ttl_s: float, reasons: list[str]):
        """The command for this step: the decider's ``cmd``, or while the recovery nudges the
        robot back along its track, the nudge's (a reverse the motion guard let through, or
        STOP); ``reasons`` the step's health reasons (any but the nudge's own ends it: when in
        doubt, STOP); the loop's own last-line check still follows."""
        own = self.recovery.why_not()
        doubt = "; ".join(r for r in reasons if r != own) or None
        return self.recovery.command(cmd, odom, now, loop.motion_guard, ttl_s, ended=loop.done,
                                     doubt=doubt)
