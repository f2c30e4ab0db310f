"""The detour's boxed-in clock (used by :class:`robot.decision.StopGoDecider`).

Boxed in at the widest offset (the leg's heading and the way back toward its line both
blocked): the decider holds still facing the leg's heading and looks back toward the line at
most every ``boxed_look_s``; boxed in for ``boxed_give_up_s`` it gives the mission up (STOP for
good: no route on is known to be safe). The clock runs until the robot gets
``boxed_progress_m`` further along the leg than where it started, or the base is on another
leg. Pure and clocked by the caller: it is given the robot's leg frame (``(along, left)`` from
the detour's origin, None without one), the base's leg and the time, and answers what to do.
"""

from __future__ import annotations

from dataclasses import dataclass

from .decision_params import DecisionParams

__all__ = ["BoxedIn"]

GIVE_UP = "give up"   # boxed in too long: the mission ends
HOLD = "hold"         # hold still facing the way on (the leg's heading)


@dataclass
class BoxedIn:
    """Where and since when the robot has been boxed in at the widest offset."""

    params: DecisionParams
    since: float | None = None   # boxed in at the widest offset since
    look: float | None = None    # ... and looked the other way last then
    at: float | None = None      # ... how far along the leg it was then
    leg: object = None           # ... and the base's leg then

    def reset(self) -> None:
        """A new place: the clock stops."""
        self.since = self.at = None

    def expired(self, frame: tuple[float, float] | None, leg_line: object, now: float) -> bool:
        """The clock has run ``boxed_give_up_s``; it stops once the robot is
        ``boxed_progress_m`` further along the leg than where it started (or the base is on
        another leg)."""
        if self.since is None:
            return False
        if frame is None or frame[0] >= self.at + self.params.boxed_progress_m or \
                leg_line != self.leg:
            self.reset()   # it got on: a new place
            return False
        return now - self.since >= self.params.boxed_give_up_s

    def check(self, frame: tuple[float, float] | None, leg_line: object, now: float,
              hold: bool = True) -> str | None:
        """At the widest offset and the way faced is blocked, about to turn to the other one:
        None to turn, :data:`HOLD` to hold still, :data:`GIVE_UP` to end the mission."""
        p = self.params
        if self.expired(frame, leg_line, now):
            return GIVE_UP
        if frame is None or abs(frame[1]) < p.max_offset_m - p.rejoin_tolerance_m:
            return None   # not at the widest offset here (the clock runs on)
        if self.since is None:
            self.since = self.look = now
            self.at, self.leg = frame[0], leg_line
            return None
        if not hold or now - self.look >= p.boxed_look_s:
            self.look = now
            return None
        return HOLD
