"""The detour's boxed-in clock (used by :class:`robot.decision.StopGoDecider`).

Boxed in at the widest offset (the leg's heading and the way back toward its line both
blocked): the decider holds still facing the leg's heading and looks back toward the line at
most every ``boxed_look_s``; boxed in for ``boxed_give_up_s`` it gives the mission up (STOP for
good: no route on is known to be safe). The clock runs until the robot gets
``boxed_progress_m`` further along the leg than where it started, or the base is on another
leg. Pure and clocked by the caller: it is given the robot's leg frame (``(along, left)`` from
the detour's origin, None without one), how far along the leg it is (from the leg's start when
the base's leg is known, else the frame's), the base's leg and the time, and answers what to do.

**The place is remembered past a rejoin.** Seed 23 (main 6eec817) went out to the widest offset
on -y beside its drop, back onto the leg, rejoined, was stopped by the same remembered drop
within 0.1 m of where it had been boxed in, and out the same way again (rejoins at 48.6, 89.5,
138.1, 179.8 s): each rejoin restarted the clock, so it neither got on nor gave up. With the
base's leg known, a rejoin keeps the clock and the side it was boxed in on (:meth:`rejoined`);
a detour begun again at that place (less than ``boxed_progress_m`` further along the same leg)
goes round the other side (:meth:`side_here`, the clock restarts for it once), and with both
sides boxed in there the mission is given up. Without a known leg the place cannot be told
again: a rejoin forgets it, as before.

**A detour that came back without getting on is a failed way too** (:meth:`came_back`), at the
widest offset or not: one that rejoins the leg less than ``boxed_progress_m`` past where it
began has not got round on its side, and the base will meet the same view again. Round 1's
rule counted only the widest offset, and a place with no widest offset had no clock: a way
that came back short of it could be tried again for ever. (Seed 21 with the stall fix cycled at
leg 2's start without any memory: s11-stall had no boxed-in place; its three rejoins, 58.5,
101.5, 188.4 s, each came from the widest offset, 1.12-1.13 m west of leg 2, and the base's
corner turn was stopped again 0.6 s after each GO, heading -0.73..-0.77, classifier decision
-1.0.) The place (:attr:`at`, :attr:`leg`) is kept apart from the clock (:attr:`since`): a
place may be known with no clock running.
"""

from __future__ import annotations

from dataclasses import dataclass, field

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
    failed: set = field(default_factory=set)   # sides (+1 left, -1 right) boxed in here

    def reset(self) -> None:
        """A new place: the clock stops, the sides tried are forgotten."""
        self.since = self.at = None
        self.failed = set()

    def rejoined(self) -> None:
        """The detour rejoined the leg: the place is kept while the base's leg is known (a
        stop there again is the same place), else forgotten."""
        if self.leg is None:
            self.reset()

    def _here(self, along: float | None, leg_line: object) -> bool:
        """Still at the place it was boxed in: the same leg, not ``boxed_progress_m`` on."""
        return self.at is not None and along is not None and leg_line == self.leg and \
            along < self.at + self.params.boxed_progress_m

    def came_back(self, along: float | None, leg_line: object, origin: float | None,
                  side: float) -> bool:
        """A detour that went out on ``side`` (+1 left, -1 right) rejoined the leg ``along``
        from its start, having begun at ``origin`` (both None without a known leg): less than
        ``boxed_progress_m`` past ``origin``, it did not get round: ``side`` failed at that
        place (a new detour there goes round the other, both failed: give up). True if so."""
        if leg_line is None or along is None or origin is None or not side:
            return False
        here = self._here(origin, leg_line)   # begun at a place known: not past it either
        if along >= max(origin, self.at if here else origin) + self.params.boxed_progress_m:
            return False
        if not here:
            self.reset()
            self.at, self.leg = origin, leg_line
        self.failed.add(1.0 if side > 0 else -1.0)
        return True

    def expired(self, along: float | None, leg_line: object, now: float) -> bool:
        """The clock has run ``boxed_give_up_s``; it stops once the robot is
        ``boxed_progress_m`` further along the leg than where it started (or the base is on
        another leg)."""
        if self.since is None:
            return False
        if not self._here(along, leg_line):
            self.reset()   # it got on: a new place
            return False
        return now - self.since >= self.params.boxed_give_up_s

    def why(self) -> str:
        """The give-up's reason when the clock ran out: boxed in at the widest offset on one
        side or both (seed 21, s11-cycle2: it ran out 0.8 m out on the other side, which
        had not reached its widest offset; "boxed in at the widest offset" said too much)."""
        both = len(self.failed) > 1
        return (f"gave up: no way on in {self.params.boxed_give_up_s:.0f} s at a place "
                f"boxed in at the widest offset ({'both sides' if both else 'one side'})")

    def side_here(self, along: float | None, leg_line: object, side: float,
                  now: float) -> float | None:
        """The side (+1 left, -1 right) a detour begun here goes round: ``side``, unless it
        was boxed in on that side at this place (or came back there from it), then the other
        (a clock running restarts: the other side gets its own ``boxed_give_up_s``); None:
        both were, give up."""
        if not self._here(along, leg_line):
            if self.at is not None:
                self.reset()
            return side
        if side in self.failed and -side in self.failed:
            return None
        if self.since is not None:   # boxed in at the widest offset: the other side's clock
            self.since = self.look = now   # (also when the freest heading chose it anyway)
        return side if side not in self.failed else -side

    def check(self, frame: tuple[float, float] | None, along: float | None,
              leg_line: object, now: float, hold: bool = True,
              origin: float | None = None) -> str | None:
        """At the widest offset and the way faced is blocked, about to turn to the other one:
        None to turn, :data:`HOLD` to hold still, :data:`GIVE_UP` to end the mission.
        ``origin``: how far along the leg the detour began (where it was stopped on the leg);
        the place is the farther of that and where it is boxed in (a detour that went out
        backwards was boxed in 0.3-0.4 m short of where the stop on the leg came again)."""
        p = self.params
        if self.expired(along, leg_line, now):
            return GIVE_UP
        if frame is None or abs(frame[1]) < p.max_offset_m - p.rejoin_tolerance_m:
            return None   # not at the widest offset here (the clock runs on)
        side = 1.0 if frame[1] > 0 else -1.0
        if self.since is None:
            self.since = self.look = now
            if not self._here(along, leg_line):   # a new place (else one a detour came back to)
                self.at, self.leg = along if origin is None else max(along, origin), leg_line
                self.failed = set()
            self.failed.add(side)
            return None
        if side not in self.failed:
            self.failed.add(side)   # boxed in on the other side too, at this place
        if not hold or now - self.look >= p.boxed_look_s:
            self.look = now
            return None
        return HOLD
