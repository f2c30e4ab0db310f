"""After the slip check fires: give the base the heading the gyro says, then let the decider resume.

The slip check (:mod:`robot.slip_check`) finds the odometry's heading no longer follows the body
(the wheels turned the odometry in place while something held the body). Ending the
mission there is safe but gives the rest of the area up. Instead, in the decision loop itself:

1. While recovering, the loop's health says so (a reason), so the decider STOPs, as for any
   unhealthy input, and no GO or DRIVE can go out; a detour in progress is held, as it is for a
   camera dropout.
2. Once a STATUS newer than the slip shows the base stopped (not DRIVING or SEARCHING, both
   commanded velocities zero) and the gyro's samples cover that STATUS's time, the heading is
   the odometry's at the start of the check's window plus the gyro's integral since, and goes to
   the base with SET_HEADING (PROTOCOL.md), which the base accepts only while stopped. Its
   position is kept: a turn in place that slipped moved the odometry's heading, not its x, y.
3. The check starts its window again from the new heading; the reason is dropped and the
   decider resumes only on its usual path: fresh frames, the classifier and the vetoes, the
   resume streak for a GO (a held detour goes on from where it was, its turn measured on the
   corrected heading).

What the heading jump does to what stands on the odometry: the hazard memory keeps its cells in
the odometry frame, and SET_HEADING rotates the robot in that frame about its own position. Cells
seen before the slip's window are where they were in the world again (the odometry was right
then); cells seen during the window were placed with the wrong heading, off in *bearing* by up to
the correction about the robot's position, at their own range (a rotation about the robot keeps
every cell's distance to it). A cell far enough away is seen again by the camera before the robot
reaches it; near ones are what only the memory knows. So: with a remembered cell that may lie
within ``refuse_near_m`` of the robot *and was seen since the check's window began* (the slip
can have begun anywhere in it; ``margin_s`` more, and checked again just before the heading is
sent, counting the time since the slip) the recovery refuses, and the mission ends honestly as
before. (Seed 22, 47.4 s: the hole just bypassed lay within 1 m, its 20 cells all seen before
the window, where the odometry agreed with the gyro: refusing on any cell ended that mission.) The motion guard's record of floor seen (what lets a turn or a reverse pass near memory)
is dropped whole: some of it was placed with the wrong heading, and without it the guard only
refuses more. (The memory itself treats a correction above its ``jump_rad`` as an odometry jump
and re-anchors, keeping each cell in both places: more, never less, stays remembered.)

Bounded: a slip within ``retry_m`` (odometry) of the last one, or more than ``max_recoveries``
in a mission, ends the mission as before, the reason saying so; so does a base that refuses the
heading or a recovery that cannot finish within ``timeout_s`` (no stopped STATUS, no gyro).

The nudge, between 2. and 3.: where the body cannot turn in place (a post or a rock beside a
corner, out of the camera's view: the chassis meets it a few degrees into the turn, the wheels
spin and the body stays), the retried turn would slip again at the same spot. So after the
heading is set, before the decider's path resumes, the loop turns the robot back onto the
heading it arrived with (the ground the body has just swept, now measured by the gyro) and backs
it ``nudge_m`` straight back along the track it drove in on, at ``nudge_speed_mps``: ground its
wheels and casters stood on, which held. The motion guard
(:mod:`robot.motion_guard`) judges the whole nudge once when it is planned
(:meth:`~robot.motion_guard.MotionGuard.back_refused`, from the arrival heading: on the body's
own footprints, no contact onto remembered or seen missing ground) and every turn and reverse
command as it goes out (its ``check``, as for the decider's own turns and backing off); refused,
there is no nudge (STOP, and the retry is the decider's as before). The nudge waits for a STATUS
with the heading just set (the guard judges the track on it). The turn back is at most
``align_max_rad``: a body that turned further before it stopped is not where a short turn puts
it back. It ends, with STOP, at ``nudge_m`` by odometry, on no odometry,
or after ``nudge_timeout_s``; then the decider resumes on its usual path. While it runs the
loop's health carries its reason, so the decider STOPs and holds a detour; the reverse is the
loop's command, from the decision loop only. One nudge per recovery, and the bounds above are
unchanged: a retry that slips again within ``retry_m`` ends the mission honestly.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

log = logging.getLogger(__name__)

MOVING_STATES = (2, 3)   # the protocol's DRIVING, SEARCHING


@dataclass(frozen=True)
class RecoveryParams:
    """``retry_m``: a slip this near the last one is the same place slipping again;
    ``refuse_near_m``: remembered missing ground this near, seen since the check's window
    began (``margin_s`` more), forbids the heading jump (the camera sees the ground from about
    half a metre ahead: nearer, only the memory knows it)."""

    retry_m: float = 0.5
    max_recoveries: int = 3
    refuse_near_m: float = 1.0
    timeout_s: float = 5.0
    margin_s: float = 0.5
    #: the nudge (0: none): 0.10 m takes the body's corner off an obstacle it met a few
    #: degrees into the turn (a post 2 cm off its side beside the front corner, the loop
    #: tests' spot: 0.05 m back freed the retried turn at 1 of 3 post positions 2 cm apart,
    #: 0.10 m at 3 of 3), well inside the guard's ``max_back_m`` and the track a pass drives in
    #: on; at the guard's backing-off speed; the timeout covers the turn back (at most 0.6 rad
    #: at 0.3 rad/s) and twice the reverse's time at that speed, plus the base's ramps
    nudge_m: float = 0.10
    nudge_speed_mps: float = 0.08
    nudge_timeout_s: float = 5.0
    #: the turn back onto the arrival heading before the reverse: done within ``align_tol_rad``
    #: (the guard's track heading tolerance is 0.1 rad); slowly (the chassis may still touch
    #: what stopped it); none beyond ``align_max_rad``
    align_tol_rad: float = 0.02
    align_rate_rad_s: float = 0.3
    align_max_rad: float = 0.6


class SlipRecovery:
    """The loop's slip recovery (the module docstring); one per mission."""

    def __init__(self, slip_check, params: RecoveryParams | None = None) -> None:
        self.check = slip_check
        self.p = params or RecoveryParams()
        self.pending: dict | None = None     # the slip being recovered from
        self.nudging: dict | None = None     # the nudge after the heading was set
        #: every recovery: slip reason, where (odometry x, y), when, heading sent (rad), delta
        self.done: list[dict] = []

    def update(self, slip: str | None, ended: bool, now: float, odom, status, status_time,
               link, memory=None, motion_guard=None) -> tuple[str | None, str | None]:
        """One loop step after the check: ``(reason the mission ends for, health reason while
        recovering)``; ``ended``: the mission has ended already (nothing to do)."""
        if ended:
            return None, None
        end = self.on_slip(slip, odom, now, memory) if slip else None
        end = end or self.step(now, status, status_time, link, motion_guard, memory)
        return end, self.why_not()

    def on_slip(self, reason: str, odom, now: float, memory=None) -> str | None:
        """The check fired at loop time ``now``: None (recovery begins) or the reason the
        mission ends for instead."""
        if self.pending is not None:
            return None
        xy = None if odom is None else (float(odom[0]), float(odom[1]))
        last = self.done[-1]["xy"] if self.done else None
        if len(self.done) >= self.p.max_recoveries:
            return f"{reason}; {len(self.done)} recoveries already (at most {self.p.max_recoveries})"
        if last is not None and xy is not None and math.dist(xy, last) < self.p.retry_m:
            return (f"{reason}; again {math.dist(xy, last):.2f} m from the last slip "
                    f"(a recovery needs {self.p.retry_m:g} m between)")
        near = self._memory_near(memory, odom, 0.0)
        if near:
            return f"{reason}; not recovered: {near}"
        self.pending = {"reason": reason, "xy": xy, "at": now}
        log.warning("slip: recovering the heading (%s)", reason)
        return None

    def _memory_near(self, memory, odom, since_slip_s: float) -> str | None:
        """Why the jump is refused: cells near, seen since the check's window began (the slip
        fired ``since_slip_s`` ago); None: none."""
        if memory is None or odom is None or not len(memory):
            return None
        within = self.check.params.window_s + self.p.margin_s + max(0.0, since_slip_s)
        xy, _ = memory.cells_near(tuple(odom), self.p.refuse_near_m, seen_within_s=within)
        if len(xy):
            return (f"{len(xy)} remembered missing-ground cell(s) seen in the slip's window may "
                    f"lie within {self.p.refuse_near_m:g} m (a heading jump moves them relative "
                    f"to the robot)")
        return None

    def why_not(self) -> str | None:
        """The health reason while recovering (the decider STOPs on it), else None."""
        if self.pending is not None:
            return "slip: recovering the heading"
        if self.nudging is not None:
            if self.nudging["align"] is not None:
                return "slip: turning back onto the heading it arrived with before backing off"
            return f"slip: backing off {self.p.nudge_m:g} m along the track before the retry"
        return None

    def step(self, now: float, status, status_time: float | None, link, motion_guard=None,
             memory=None) -> str | None:
        """One step while recovering: sends SET_HEADING once the base is seen stopped and the
        gyro covers that STATUS. Returns the reason the mission ends for, or None."""
        pend = self.pending
        if pend is None:
            return None
        if now - pend["at"] > self.p.timeout_s:
            self.pending = None
            return f"{pend['reason']}; not recovered within {self.p.timeout_s:g} s"
        if status is None or status_time is None or status_time <= pend["at"]:
            return None                      # only a STATUS newer than the slip
        if int(status.state) in MOVING_STATES or status.v_mm_s or status.w_mrad_s:
            return None                      # not stopped yet
        heading = self.check.heading_at(status_time)
        if heading is None:
            return None                      # the gyro has not covered that STATUS yet
        near = self._memory_near(memory, (status.x_mm / 1000.0, status.y_mm / 1000.0),
                                 now - pend["at"])
        if near:                             # (seen while the base was stopping)
            self.pending = None
            return f"{pend['reason']}; not recovered: {near}"
        old = status.heading_mrad / 1000.0
        try:
            ack = link.set_heading(heading)
        except Exception as exc:  # noqa: BLE001 - refused or lost: the honest end
            self.pending = None
            return f"{pend['reason']}; the base did not take the heading ({exc})"
        delta = math.remainder(ack.value / 1000.0 - old, 2 * math.pi)
        self.check.restart()
        if motion_guard is not None:
            motion_guard.floor.clear()
            motion_guard.view.clear()
        if memory is not None and hasattr(memory, "forget_floor"):
            memory.forget_floor()        # the floor-seen record: part of it placed off too
        self.done.append({**pend, "heading_rad": round(ack.value / 1000.0, 3),
                          "delta_rad": round(delta, 3), "set_at": now})
        self.pending = None
        log.warning("slip: heading set to %.3f rad (%+.3f)", ack.value / 1000.0, delta)
        self._plan_nudge(now, (status.x_mm / 1000.0, status.y_mm / 1000.0, ack.value / 1000.0),
                         motion_guard)
        return None

    def _plan_nudge(self, now: float, pose, motion_guard) -> None:
        """After the heading is set at ``pose``: the nudge if the guard lets the whole of it
        follow the track driven (the module docstring), else none (said in the record)."""
        if self.p.nudge_m <= 0:
            return
        align = self._arrival_heading(pose, motion_guard)
        if align is not None and not (self.p.align_tol_rad
                                      < abs(math.remainder(pose[2] - align, 2 * math.pi))
                                      <= self.p.align_max_rad):
            align = None
        back_from = pose if align is None else (pose[0], pose[1], align)
        why = ("no motion guard" if motion_guard is None else
               motion_guard.back_refused(back_from, self.p.nudge_m))
        self.done[-1]["nudge"] = f"refused: {why}" if why else "planned"
        if align is not None:
            self.done[-1]["turn_back_rad"] = round(math.remainder(align - pose[2], 2 * math.pi), 3)
        if why is None:
            self.nudging = {"heading": pose[2], "align": align, "at": now, "set": False,
                            "from": None}

    @staticmethod
    def _arrival_heading(pose, motion_guard) -> float | None:
        """The heading of the first footprint of the guard's track at this spot (the last run
        of footprints within its track tolerance of ``pose``): the one the robot arrived
        with, before the turn that slipped. None without a track."""
        track = getattr(motion_guard, "track", None)
        if track is None or not track.poses:
            return None
        tol, heading = motion_guard.p.track_tol_m, None
        for x, y, th in reversed(track.poses):
            if math.hypot(x - pose[0], y - pose[1]) > tol:
                break
            heading = th
        return heading

    def command(self, cmd, odom, now: float, motion_guard, ttl_s: float, ended: bool = False,
                doubt: str | None = None):
        """The loop's command this step: ``cmd`` (the decider's) unless nudging, then the
        reverse (judged by the guard's ``check``) or, waiting for the new heading or at the
        nudge's end, STOP. ``doubt``: any other reason the loop's health gives this step (a
        stale camera or link, FAILSAFE, a frame perception could not judge): the nudge ends."""
        n = self.nudging
        if n is None:
            return cmd
        stop = type(cmd)("stop", reason=self.why_not() or "")
        end = None
        if ended or odom is None or doubt:
            end = "mission ended" if ended else f"stopped: {doubt}" if doubt else "no odometry"
        elif now - n["at"] > self.p.nudge_timeout_s:
            end = f"not done within {self.p.nudge_timeout_s:g} s"
        elif n["from"] is None:
            if not n["set"]:
                if abs(math.remainder(float(odom[2]) - n["heading"], 2 * math.pi)) > 0.01:
                    return stop              # no STATUS with the heading set yet
                n["set"] = True
            err = (0.0 if n["align"] is None
                   else math.remainder(float(odom[2]) - n["align"], 2 * math.pi))
            if abs(err) > self.p.align_tol_rad:
                checked = motion_guard.check(type(cmd)(
                    "drive", 0.0, -math.copysign(self.p.align_rate_rad_s, err),
                    reason=self.why_not()), ttl_s)
                if checked.kind == "drive":
                    return checked
                end = f"refused: {checked.reason}"
            else:
                n["align"] = None
                n["from"] = (float(odom[0]), float(odom[1]))
        if end is None:
            back = math.dist((float(odom[0]), float(odom[1])), n["from"])
            if back >= self.p.nudge_m:
                end = f"done, {back:.3f} m"
            else:
                checked = motion_guard.check(
                    type(cmd)("drive", -self.p.nudge_speed_mps, 0.0, reason=self.why_not()), ttl_s)
                if checked.kind == "drive":
                    return checked
                end = f"refused: {checked.reason}"
        self.nudging = None
        self.done[-1]["nudge"] = end
        log.warning("slip: nudge %s", end)
        return stop

    def summary(self) -> dict:
        return {"recoveries": self.done, "pending": self.pending is not None,
                "params": {"retry_m": self.p.retry_m, "max_recoveries": self.p.max_recoveries,
                           "refuse_near_m": self.p.refuse_near_m, "margin_s": self.p.margin_s,
                           "nudge_m": self.p.nudge_m}}
