"""Stop/go with hysteresis, and the detour state machine the loop drives.

Pure and clocked by the caller, and it decides on measured data only: a GO or any detour step
needs odometry (the loop passes it only from a fresh STATUS); without it the decider STOPs.
One bad frame stops at once; ``resume_frames`` good frames in a
row are needed to go again. When the way stays blocked for ``blocked_timeout_s`` the decider asks
for a detour: turn toward the freest heading, drive a short way while it stays clear, then hand
the pattern back to the base.

A hole or drop whose footprint the loop measured (``Inputs.negative_extent``: near and far
edge, how far it reaches to each side) gets a *planned* detour instead: out to the narrower side
by what it measured plus the robot's turning radius, diagonally so that the pattern before the
hole is driven, parallel past its far edge (never past the leg's end), square back onto the leg
just behind it. Every step still needs a fresh verdict and odometry; the camera checks each
heading before the robot drives it. A turn in place during a detour sweeps the body's corners
through a disc of ``sweep_radius_m``, its wheels and casters through ``hole_sweep_m``: the
planned detour keeps that smaller disc off the measured hole (a corner may overhang it),
and no detour goes further than ``max_offset_m`` from the leg's line (chained turns once took the
robot 2.4 m off the pattern into a curb it had never looked at): it STOPs instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .boxed_in import GIVE_UP, BoxedIn
from .decision_params import DecisionParams
from .decision_types import DETOUR_MODES, Command, Inputs, Mode, _wrap
from .detour_plan import aligned, leg_along, leg_origin, memory_lane, plan_round
from .sweep import SweepMemory

__all__ = ["DETOUR_MODES", "Command", "DecisionParams", "Inputs", "Mode", "StopGoDecider"]

BOTH_SIDES = "gave up: no way round either side of this place (boxed in or came back)"


@dataclass
class StopGoDecider:
    params: DecisionParams = field(default_factory=DecisionParams)

    def __post_init__(self) -> None:
        self.mode = Mode.STOPPED
        self.good_streak = 0
        self.blocked_since: float | None = None
        self.turn_started: float | None = None
        self.bypass_start: tuple[float, float] | None = None
        self.turn_target: float = 0.0
        self.turned: float = 0.0
        self.turn_from: float | None = None
        self.path_heading: float | None = None  # odometry heading when the detour began
        self.out_angle = 0.0                    # signed angle of the way out, for the way back
        self._merging = False                   # the current BYPASSING leg is the way back
        self.detour_origin: tuple[float, float] | None = None  # odometry where it began
        self.pass_until: float | None = None    # along the leg from the origin: pass ends
        self._last_t: float | None = None
        self.held_detour: Mode | None = None   # a detour stopped by bad inputs, to resume
        self.out_distance = self.params.bypass_distance_m  # how far this detour drives out
        self.leg_end: float | None = None       # along the leg from the origin: the leg ends
        self.planned = False                    # this detour is planned on a measured hole
        self.planned_detours = 0
        self._wait_since: float | None = None
        self._faced: float | None = None        # turn_started of the turn that faced its target
        self._faced_at = 0.0                     # ... and when it first faced it
        self.sweep = SweepMemory()
        self.motion_guard = None   # robot/motion_guard.MotionGuard, set by the loop: asked per turn
        self.memory = None   # the hazard memory for lane steps (None: the motion guard's)
        self.lane_steps = 0   # lane steps taken (robot/detour_plan.memory_lane)
        self.turn_checks: list[tuple[float, int]] = []  # (turn angle, sweep points not seen)
        self.stops = 0
        self.detours = 0
        self.boxed = BoxedIn(self.params)        # the boxed-in clock (robot/boxed_in.py)
        self.side: float | None = None           # the side of the leg a detour keeps to
        self._far = (0.0, 0.0)                   # ... its farthest offset off the line, side
        self.gave_up_why = ""                    # why the mission was given up (GAVE_UP)
        self._side_turned: list = [None, 0]      # ... where it last turned back to keep it, times

    def detour_stats(self) -> dict[str, object]:
        """For the run's summary: planned detours, and the turns in place that swept ground
        no recent frame had seen clear (their count and the most points one swept so)."""
        unseen = [n for _, n in self.turn_checks if n > 0]
        return {"planned_detours": self.planned_detours, "turns": len(self.turn_checks),
                "turns_sweeping_unseen": len(unseen), "most_unseen_points": max(unseen, default=0)}

    def _stop(self, inp: Inputs, reason: str) -> Command:
        if self.mode not in (Mode.STOPPED,):
            self.stops += 1
        self.mode = Mode.STOPPED
        self.good_streak = 0
        return Command("stop", reason=reason)

    def step(self, inp: Inputs) -> Command:
        p = self.params
        dt = 0.0 if self._last_t is None else max(0.0, inp.now - self._last_t)
        self._last_t = inp.now
        if inp.pattern_done:
            self.held_detour = None
            self.mode = Mode.DONE
            return Command("stop", reason="pattern done")
        if self.mode is Mode.GAVE_UP:
            return Command("stop", reason=self.gave_up_why)   # the real one, every step
        if not inp.healthy or inp.odometry_xy is None or inp.odometry_heading is None:
            # Unhealthy inputs always stop, and never count as "blocked by an obstacle"; never
            # move on invented data (a detour step or a GO needs to know where the base is).
            # A detour interrupted here is resumed, not abandoned: a GO from beside the
            # obstacle would send the base diagonally back to its leg, into the obstacle.
            self.blocked_since = None
            if self.mode in DETOUR_MODES:
                self.held_detour = self.mode
            reason = (inp.reason or "unhealthy input") if not inp.healthy else "no fresh odometry"
            return self._stop(inp, reason)
        self.sweep.add(inp.odometry_xy[0], inp.odometry_xy[1], inp.odometry_heading, inp.obstacle_m)
        if self.held_detour is not None and self.mode is Mode.STOPPED:
            self.mode, self.held_detour = self.held_detour, None
            self._last_t = inp.now
            return self._detour(inp, 0.0)

        if self.mode in DETOUR_MODES:
            if not inp.traversable and self._boxed_expired(inp):
                return self._end_mission(self.boxed.why())   # whatever step it is at
            return self._detour(inp, dt)

        if not inp.traversable:
            if self.blocked_since is None or self.mode is not Mode.STOPPED:
                self.blocked_since = inp.now
            cmd = self._stop(inp, inp.reason or "obstacle ahead")
            measured = self._thing_ahead(inp) or inp.negative_extent is not None
            if inp.now - self.blocked_since >= (p.blocked_timeout_s if measured
                                                else max(p.blocked_timeout_s, p.unmeasured_wait_s)):
                plan = plan_round(inp.negative_extent, p, inp.inside_side) \
                    if self.path_heading is None and \
                    aligned(inp.leg_line, inp.odometry_heading, p.align_rad) else None
                side = plan and self.boxed.side_here(self._along(inp), inp.leg_line, plan[0],
                                                     inp.now)
                if plan is not None and side != plan[0]:   # boxed in on its side here before
                    if side is None:
                        return self._end_mission(BOTH_SIDES)   # ... and on the other
                    plan = plan_round(inp.negative_extent, p, inp.inside_side, side)
                if plan is not None:
                    return self._start_planned(inp, *plan)
                if inp.best_heading_rad is not None:
                    return self._start_turn(inp)
            return cmd

        self.blocked_since = None
        if self.mode is Mode.SEARCHING:
            return Command("none")
        self.good_streak += 1
        if self.good_streak >= p.resume_frames:
            self.mode = Mode.SEARCHING
            return Command("go", reason="clear")
        return Command("stop", reason=f"clear {self.good_streak}/{p.resume_frames}")

    def _start_planned(self, inp: Inputs, side: float, offset: float, angle: float,
                       pass_until: float) -> Command:
        self._start_turn(inp, side * angle)
        self.planned = True
        self.planned_detours += 1
        self.out_distance = offset / math.sin(angle)
        self.pass_until = pass_until if self.leg_end is None else \
            min(pass_until, self.leg_end - self.params.leg_end_margin_m)
        return self._turn_cmd("planned detour: out beside the hole")

    def _start_turn(self, inp: Inputs, target: float | None = None) -> Command:
        frame = self._leg_frame(inp) if target is None else None
        tol = self.params.rejoin_tolerance_m
        if self._beyond(frame, tol) and abs(frame[1]) > tol:
            # As far off the leg (or along it) as a detour may go: the way on is back toward
            # the leg's line, not out toward the freest heading (chained turns once went 2.4 m
            # off the pattern, and 1.6 m past a leg's end). Within ``tol`` of the widest
            # offset counts (a pass on 1 cm inside it turned out again for 16 s).
            boxed = self._boxed(inp, frame)
            if boxed is not None:
                return boxed
            self.out_angle = 1.0 if frame[1] > 0 else -1.0
            self._merging = False
            return self._turn_to(inp, self.path_heading - self.out_angle * math.pi / 2,
                                 Mode.MERGING, "back toward the leg: widest offset")
        if target is None:
            best = float(inp.best_heading_rad)
            sign = 1.0 if best >= 0 else -1.0
            target = self._keep_side(inp, sign * min(max(abs(best), self.params.min_turn_rad),
                                                     math.pi / 2))
            target = self._side_here(inp, target) if self.path_heading is None else target
            if target is None:
                return self._end_mission(BOTH_SIDES)   # boxed in round both sides here
        self.mode = Mode.TURNING
        self.detours += 1
        self.turn_started = inp.now
        self.turn_target = target
        self.out_angle = self.turn_target
        self._merging = False
        self.turned = 0.0
        self.turn_from = inp.odometry_heading
        self.out_distance = self.params.bypass_distance_m
        if self.path_heading is None:
            self.planned = False
            self.path_heading, self.detour_origin, _ = leg_origin(
                inp.leg_line, inp.odometry_heading, inp.odometry_xy)
            p, ob = self.params, inp.obstacle_m
            # The leg's end bounds the detour, unless the leg is over: at its end it bounded
            # every detour from there at once (seed 22 held STOPs at leg 1's end 175 s).
            rest = inp.leg_remaining_m
            rest = rest if rest is not None and rest > 2 * p.leg_end_margin_m else None
            self.leg_end = float(rest) if rest is not None and math.isfinite(rest) else None
            out = _wrap(inp.odometry_heading + target - self.path_heading)
            self.side = (1.0 if out > 0 else -1.0) if abs(out) > 1e-6 else \
                (1.0 if target >= 0 else -1.0)
            self.pass_until = (p.camera_ahead_m + ob + p.assumed_depth_m + p.body_rear_m
                               + p.pass_clearance_m) if ob is not None and math.isfinite(ob) else None
            if self.pass_until is not None and self.leg_end is not None:
                self.pass_until = min(self.pass_until, self.leg_end - p.leg_end_margin_m)
        self._note_turn(inp)
        return self._turn_cmd("turn toward freest heading")

    def _side_here(self, inp: Inputs, target: float) -> float | None:
        """A new detour's turn ``target`` (radians, + = left), or the same turn round the other
        side of the leg's line when it was boxed in on this side at this place (seed 23 went
        out the same side four times, 45 s each); None: boxed in on both sides here."""
        lh = leg_origin(inp.leg_line, inp.odometry_heading, inp.odometry_xy)[0]
        out = _wrap(inp.odometry_heading + target - lh)
        side = 1.0 if out > 0 or (abs(out) <= 1e-6 and target >= 0) else -1.0
        want = self.boxed.side_here(self._along(inp), inp.leg_line, side, inp.now)
        if want is None or want == side:
            return None if want is None else target
        turn = min(max(abs(out), self.params.min_turn_rad), math.pi / 2)
        return _wrap(lh + want * turn - inp.odometry_heading)

    def _note_turn(self, inp: Inputs) -> None:
        """A turn in place begins: how much of its sweep the robot has not looked at."""
        n = self.sweep.unseen(inp.odometry_xy[0], inp.odometry_xy[1], inp.odometry_heading,
                              self.turn_target)
        self.turn_checks.append((self.turn_target, n))

    def _beyond(self, frame: tuple[float, float] | None, tol: float = 0.0) -> bool:
        """Out as far as a detour may go (less ``tol``): ``max_offset_m`` off the leg's line,
        or at its end."""
        if frame is None:
            return False
        p = self.params
        end = self.leg_end is not None and frame[0] >= self.leg_end - p.leg_end_margin_m
        return end or abs(frame[1]) >= p.max_offset_m - tol

    def _turn_cmd(self, reason: str) -> Command:
        sign = 1.0 if self.turn_target - self.turned >= 0 else -1.0
        cmd = Command("drive", 0.0, sign * self.params.turn_rate_radps, reason=reason)
        guard = self.motion_guard
        cmd = cmd if guard is None else guard.for_turn(cmd, self.turn_target - self.turned,
                                                       self._last_t)
        if cmd.kind != "stop":
            return cmd   # the turn, the other way round, or backing off along its own track
        stuck = guard.stuck(self._last_t) if self._last_t is not None else None
        if stuck is not None:   # refused in one place too long: an honest end, not for ever
            guard.gave_up = stuck
            return self._end_mission(f"gave up: {stuck}")
        self.held_detour, self._merging, self.planned = None, False, False
        self.blocked_since = self._last_t   # no turn clear, no way back: blocked, STOP
        return self._stop(None, cmd.reason)

    def _turn_progress(self, inp: Inputs, dt: float) -> None:
        if self.turn_from is not None and inp.odometry_heading is not None:
            # Odometry says how far the base really turned (robust to a slow loop).
            self.turned = _wrap(inp.odometry_heading - self.turn_from)
        else:
            self.turned += dt * self.params.turn_rate_radps * (1 if self.turn_target >= 0 else -1)

    def _travelled(self, inp: Inputs) -> float:
        sx, sy = self.bypass_start or inp.odometry_xy
        ox, oy = inp.odometry_xy
        return math.hypot(ox - sx, oy - sy)

    def _leg_frame(self, inp: Inputs) -> tuple[float, float] | None:
        """``(along, left)`` of the odometry point from the detour's origin, in the leg's
        direction (None before a detour has an origin)."""
        if self.detour_origin is None or self.path_heading is None:
            return None
        dx = inp.odometry_xy[0] - self.detour_origin[0]
        dy = inp.odometry_xy[1] - self.detour_origin[1]
        c, s = math.cos(self.path_heading), math.sin(self.path_heading)
        return c * dx + s * dy, -s * dx + c * dy

    def _passed(self, inp: Inputs) -> bool:
        frame = self._leg_frame(inp)
        if self.pass_until is None or frame is None:
            end = self.leg_end is not None and frame is not None and \
                frame[0] >= self.leg_end - self.params.leg_end_margin_m
            return end or self._travelled(inp) >= self.params.pass_distance_m
        return frame[0] >= self.pass_until

    def _out_side(self, inp: Inputs | None = None) -> float:
        """+1 when the robot is out to the left of the leg's line, -1 to the right: the side
        its odometry lies on (a chained turn's sign once said right while it stood 0.28 m
        left: it 'rejoined' there, beyond the leg's end), else the way the detour went out."""
        frame = self._leg_frame(inp) if inp is not None else None
        if frame is not None and abs(frame[1]) > self.params.rejoin_tolerance_m:
            return 1.0 if frame[1] > 0 else -1.0
        return 1.0 if self.out_angle >= 0 else -1.0

    def _on_leg_line(self, inp: Inputs) -> bool:
        """Back on the leg's line: the offset to the side the detour went out to is gone."""
        frame = self._leg_frame(inp)
        if frame is None:
            return self._travelled(inp) >= self.params.bypass_distance_m
        return self._out_side(inp) * frame[1] <= self.params.rejoin_tolerance_m

    def _pass_on(self, inp: Inputs) -> Command:
        """Turned toward the leg but the way is not clear: back to the leg's direction and
        pass on a step further before looking again."""
        frame = self._leg_frame(inp)
        boxed = self._boxed(inp, frame, hold=False)   # held facing the leg's way on, not here
        if boxed is not None:
            return boxed
        if self.pass_until is None and frame is not None and self.leg_end is not None:
            self.pass_until = frame[0]   # no measured pass: the leg's end still bounds it
        if self.pass_until is not None:
            here = max(self.pass_until, frame[0] if frame else 0.0)
            if self.leg_end is not None:
                end = self.leg_end - self.params.leg_end_margin_m
                if here >= end - 1e-6:
                    # No way back onto this leg before its end. Round a measured hole: STOP,
                    # never rejoin beyond it (the base would skip to the next leg, diagonally
                    # across the hole). On a STOP with nothing measured: pass on beyond it as
                    # on main (held at the end, seed 22's classifier STOPs on gravel kept the
                    # robot at leg 1's end 175 s: 56 -> 21 % strict). Either way the end no
                    # longer bounds what follows (else every later detour stops at once).
                    self.leg_end = None
                    if self.planned:
                        return self._give_up(inp, "detour: no way back onto the leg before its end")
                    here = max(here, end)
                else:
                    self.pass_until = min(here + self.params.pass_step_m, end)
            if self.leg_end is None:
                self.pass_until = here + self.params.pass_step_m
        self._merging = False
        return self._turn_to(inp, self.path_heading, Mode.RETURNING, "pass on, still in the way")

    def _boxed(self, inp: Inputs, frame: tuple[float, float] | None,
               hold: bool = True) -> Command | None:
        """At the widest offset and the way faced is blocked, about to turn to the other one
        (the leg's heading, or back toward its line): None to turn, else hold still facing the
        leg's heading (a hole's remembered cells toward the line stay, a STOP along it may
        clear), or, boxed in too long, STOP for good (:class:`robot.boxed_in.BoxedIn`). No
        route on is known to be safe: a GO sends the base straight at the leg's end past what
        blocks both ways, and a way round would go beyond ``max_offset_m`` onto ground never
        looked at."""
        origin = None if inp.leg_line is None or self.detour_origin is None else \
            leg_along(inp.leg_line, self.detour_origin)
        what = self.boxed.check(frame, self._along(inp), inp.leg_line, inp.now, hold, origin)
        if what is None:
            return None
        if what == GIVE_UP:
            return self._end_mission(self.boxed.why())
        if self.mode is Mode.STOPPED:
            return Command("stop", reason="boxed in at the widest offset: holding")
        return Command("drive", 0.0, 0.0, reason="boxed in at the widest offset: holding")

    def _boxed_expired(self, inp: Inputs) -> bool:
        """The boxed-in clock has run out here (see :meth:`BoxedIn.expired`)."""
        return self.boxed.expired(self._along(inp), inp.leg_line, inp.now)

    def _along(self, inp: Inputs) -> float | None:
        """How far along the leg the robot is: from the base's leg's start when it is known
        (a place told again after a rejoin), else from the detour's origin (None without)."""
        if inp.leg_line is not None:
            return leg_along(inp.leg_line, inp.odometry_xy)
        frame = self._leg_frame(inp)
        return None if frame is None else frame[0]

    def end_mission(self, why: str) -> Command:
        """STOP for good for a reason found outside the decider (the loop's slip check): the
        same one give-up path as the decider's own, ``why`` the run's result."""
        return self._end_mission(why)

    def _end_mission(self, why: str) -> Command:
        """Boxed in too long (or round both sides of a place, or the guard refused every turn
        in one place: ``why``, said on every step from here): STOP for good, the mission ends."""
        self.held_detour = None
        self._forget_leg()
        self.mode = Mode.GAVE_UP
        self.gave_up_why = why
        self.stops += 1
        return Command("stop", reason=why)

    def _planned_wait(self, inp: Inputs) -> Command | None:
        """A detour whose next step is not clear holds still for ``planned_wait_s`` first
        (rough ground makes the classifier say stop now and then: turning out again at once
        chained detours into a wander); None: act."""
        if inp.traversable:
            self._wait_since = None
            return None
        if self._wait_since is None:
            self._wait_since = inp.now
        if inp.now - self._wait_since < self.params.planned_wait_s:
            return Command("drive", 0.0, 0.0, reason="planned detour: waiting for a clear view")
        self._wait_since = None
        return None

    def _thing_ahead(self, inp: Inputs) -> bool:
        """Something standing in the corridor within the stop distance (not a hole): going
        out further toward it is no way round."""
        ob = inp.obstacle_m
        return ob is not None and math.isfinite(ob) and ob < self.params.out_stop_m

    def _give_up(self, inp: Inputs, reason: str) -> Command:
        """STOP where it stands. The leg it left is kept (its heading, origin and end), so a
        detour started from here later still finds its way back onto it."""
        self.held_detour = None
        self._merging = self.planned = False
        self.blocked_since = inp.now
        return self._stop(inp, reason)

    def _out_further(self, inp: Inputs) -> Command:
        """Facing the leg's direction beside the hole and it is still in the way: square out
        ``out_step_m`` further, never beyond ``max_offset_m`` from the leg's line."""
        frame = self._leg_frame(inp)
        side = self._out_side(inp)
        if frame is None or side * frame[1] + self.params.out_step_m > self.params.max_offset_m:
            return self._give_up(inp, "detour: still in the way at the widest offset")
        cmd = self._turn_to(inp, self.path_heading + side * math.pi / 2, Mode.TURNING,
                            "out further beside the hole")
        self.turn_started = inp.now
        self.out_angle = side * math.pi / 2
        self.out_distance = self.params.out_step_m
        return cmd

    def _lane_step(self, inp: Inputs) -> Command | None:
        """Facing the leg's way beside what it goes round, stopped by remembered cells alone
        (nothing standing within ``out_stop_m``, no hole measured this frame): out to the
        lane the memory leaves clear (:func:`robot.detour_plan.memory_lane`), not a blind step
        (seed 23, 64-67 s). None: as before (nothing remembered blocks, or no such lane)."""
        mem = self.memory if self.memory is not None else getattr(self.motion_guard, "memory", None)
        frame, p, pose = self._leg_frame(inp), self.params, (*inp.odometry_xy, inp.odometry_heading)
        if mem is None or frame is None or self._thing_ahead(inp) or \
                inp.negative_extent is not None or not mem.blocks(pose, inp.now):
            return None
        side = self._out_side(inp)
        end = frame[0] + max(p.pass_distance_m, (self.pass_until or frame[0]) - frame[0])
        o = memory_lane(mem, pose, frame, (self.detour_origin, self.path_heading), side, end, p)
        if o is None or o <= side * frame[1]:
            return None   # none, or this lane is clear of them (the memory judged a skew)
        self.lane_steps += 1
        cmd = self._turn_to(inp, self.path_heading + side * p.min_turn_rad, Mode.TURNING,
                            f"out to the lane the memory leaves clear ({o:.2f} m)")
        self.out_angle, self.out_distance = side * p.min_turn_rad, \
            (o - side * frame[1]) / math.sin(p.min_turn_rad)
        return cmd

    def _forget_leg(self) -> None:
        """The detour is over: the next one starts from where the robot is."""
        self.path_heading = None
        self.detour_origin = None
        self.pass_until = None
        self.leg_end = None
        self._merging = False
        self.planned = False
        self.boxed.rejoined()
        self.side, self._side_turned, self._far = None, [None, 0], (0.0, 0.0)

    def _keep_side(self, inp: Inputs, turn: float) -> float:
        """A chained detour turn (the leg still held) keeps to the side the detour went out on:
        ``turn`` (radians, + = left) unless it would aim the robot toward the leg's line, then
        the same turn the other way, else round to the leg's heading. Following the freest
        heading alone, seed 22's chained turns in front of the drop went left, back across the
        line and out right, then left again (118-246 s, back where it began). A side is left
        when something standing is measured in the corridor it faces, or once the turns have
        swept its half edge to edge in one place (blocked all round there: on past the line as
        before, a corner is escaped by rotating); at the widest offset the way is back toward
        the line (:meth:`_start_turn`)."""
        frame = self._leg_frame(inp)
        if frame is None or self.side is None or inp.odometry_heading is None:
            return turn
        if abs(frame[1]) > self.params.sweep_radius_m:
            self.side = 1.0 if frame[1] > 0 else -1.0   # clearly out on a side: that one
        side = self.side
        rel = _wrap(inp.odometry_heading - self.path_heading)
        if self._thing_ahead(inp) and side * rel > self.params.align_rad:
            return turn   # the side faced is measured blocked: the freest heading, as before
        if side * _wrap(rel + turn) >= -self.params.heading_tolerance_rad:
            return turn
        at, n = self._side_turned
        xy = inp.odometry_xy
        n = 1 if at is None or math.hypot(xy[0] - at[0], xy[1] - at[1]) > 0.1 else n + 1
        self._side_turned = [xy, n]
        if n > 1:
            return turn   # its half swept edge to edge here, blocked all round
        if side * _wrap(rel - turn) >= -self.params.heading_tolerance_rad:
            return -turn
        return -rel   # facing the line whichever way it turns: round to the leg's heading

    def _rejoin(self, inp: Inputs) -> Command:
        """Back on the leg: the base takes over. A detour that rejoined short of
        ``boxed_progress_m`` past where it began failed on its side (:meth:`BoxedIn.came_back`)."""
        if inp.leg_line is not None and self.detour_origin is not None:
            far, side = self._far
            side = side if far > self.params.rejoin_tolerance_m else (self.side or 0.0)
            self.boxed.came_back(self._along(inp), inp.leg_line,
                                 leg_along(inp.leg_line, self.detour_origin), side)
        self.held_detour = None
        self._forget_leg()
        self.mode = Mode.SEARCHING
        return Command("go", reason="rejoin pattern")

    def _detour_turning(self, inp: Inputs, dt: float) -> Command:
        """TURNING: out toward the way round; drive out once facing it and it is clear."""
        p = self.params
        self._turn_progress(inp, dt)
        facing = abs(self.turn_target - self.turned) <= p.heading_tolerance_rad
        if facing and self._faced != self.turn_started:
            self._faced, self._faced_at = self.turn_started, inp.now   # this turn faced it
        faced = facing or (self._faced is not None and self._faced == self.turn_started)
        timed_out = inp.now - (self.turn_started or inp.now) > p.max_turn_s
        if faced and not self.planned and inp.now - self._faced_at >= p.look_s:
            timed_out = True   # looked long enough (seeds 21/22: a view that cleared did so
            # within 0.5 s of facing; looking on to max_turn_s cost 4.8 s a turn, 178 s of 434)
        if faced and not inp.traversable and not timed_out:
            # Faced the target and the way is not clear: hold still and look, never turn on
            # past it nor back toward it (a base that lags overshoots the tolerance: seed 23
            # flipped w round its target every 0.4 s for 11 s).
            why = "planned detour: looking" if self.planned else "looking"
            return Command("drive", 0.0, 0.0, reason=why)
        if self.planned and faced and not inp.traversable:
            # The heading the plan needs is not clear: wait for it, never turn on past it.
            return self._give_up(inp, "planned detour: the way out is not clear")
        if (facing or timed_out) and inp.traversable:
            self.mode = Mode.BYPASSING
            self.bypass_start = inp.odometry_xy
            return Command("drive", p.bypass_speed_mps, 0.0, reason="bypass")
        if timed_out and not inp.traversable:
            # Keep turning the same way: an enclosed corner is escaped by rotating. A new turn
            # from here (0.8 beyond the turn so far wrapped at pi: never faced, seed 22 spun 3.6
            # rad at a time past headings seen clear 2-3 s).
            self.turn_target = self._keep_side(inp, 0.8 if self.turn_target >= 0 else -0.8)
            self.turn_started, self.turn_from, self.turned = inp.now, inp.odometry_heading, 0.0
            self._note_turn(inp)
        return self._turn_cmd("turning")

    def _detour(self, inp: Inputs, dt: float) -> Command:
        """Turn out toward the freer side, drive out beside the obstacle, turn back to the leg's
        direction, drive on past it, then give the pattern back to the base."""
        p = self.params
        frame = self._leg_frame(inp)
        if frame is not None and abs(frame[1]) > self._far[0]:
            self._far = (abs(frame[1]), 1.0 if frame[1] > 0 else -1.0)   # out farthest so far
        if self.mode is Mode.TURNING:
            return self._detour_turning(inp, dt)
        if self.mode in (Mode.RETURNING, Mode.MERGING):
            self._turn_progress(inp, dt)
            if abs(self.turn_target - self.turned) <= p.heading_tolerance_rad or \
                    inp.now - (self.turn_started or inp.now) > p.max_turn_s:
                wait = self._planned_wait(inp)
                if wait is not None:
                    return wait
                if not inp.traversable and self.mode is Mode.MERGING and \
                        self.path_heading is not None:
                    return self._pass_on(inp)
                lane = self._lane_step(inp) if not inp.traversable and \
                    self.mode is Mode.RETURNING else None
                if lane is not None:
                    return lane
                if not inp.traversable and self.planned and self.mode is Mode.RETURNING:
                    if self._thing_ahead(inp):
                        return self._give_up(inp, "planned detour: an obstacle beside the hole")
                    return self._out_further(inp)
                if not inp.traversable:
                    # Still in the way: go out further.
                    self.blocked_since = inp.now
                    return self._start_turn(inp) if inp.best_heading_rad is not None else \
                        self._stop(inp, "blocked while turning back")
                self.mode = Mode.PASSING if self.mode is Mode.RETURNING else Mode.BYPASSING
                self._merging = self.mode is Mode.BYPASSING
                self.bypass_start = inp.odometry_xy
                return Command("drive", p.bypass_speed_mps, 0.0, reason="pass")
            return self._turn_cmd("turning back")
        # BYPASSING or PASSING: straight ahead while clear
        wait = self._planned_wait(inp)
        if wait is not None:
            return wait
        if not inp.traversable and self._merging and self.path_heading is not None:
            return self._pass_on(inp)
        lane = self._lane_step(inp) if not inp.traversable and self.mode is Mode.PASSING else None
        if lane is not None:
            return lane
        if not inp.traversable and self.planned and self.mode is Mode.PASSING and \
                not self._thing_ahead(inp):
            return self._out_further(inp)   # the hole reaches further out than measured
        if not inp.traversable and self.planned:
            # Planned on what was measured, and now something is in the way: stop here.
            return self._give_up(inp, "blocked during a planned detour")
        if not inp.traversable:
            self.blocked_since = inp.now
            return self._start_turn(inp) if inp.best_heading_rad is not None else \
                self._stop(inp, "blocked during detour")
        if self.mode is Mode.BYPASSING:
            if self._merging:
                if not self._on_leg_line(inp):
                    return Command("drive", p.bypass_speed_mps, 0.0, reason="rejoin the leg")
                return self._rejoin(inp)   # back on the leg's line: the base takes over
            wide = self._beyond(self._leg_frame(inp))
            if self._travelled(inp) < self.out_distance and not wide:
                return Command("drive", p.bypass_speed_mps, 0.0, reason="bypass")
            if self.path_heading is None or inp.odometry_heading is None:
                return self._rejoin(inp)   # no heading to find the leg by
            return self._turn_to(inp, self.path_heading, Mode.RETURNING, "turn back to the leg")
        if not self._passed(inp):
            return Command("drive", p.bypass_speed_mps, 0.0, reason="pass")
        # Past it: turn square toward the leg's line (the shortest way back onto it, so the
        # pattern just behind the obstacle is driven), look, drive onto it, hand over.
        return self._turn_to(inp, self.path_heading - self._out_side(inp) * math.pi / 2, Mode.MERGING,
                             "merge back")

    def _turn_to(self, inp: Inputs, heading: float, mode: Mode, reason: str) -> Command:
        self.mode = mode
        self.turn_started = inp.now
        self.turn_from = inp.odometry_heading
        self.turned = 0.0
        self.turn_target = _wrap(heading - inp.odometry_heading)
        self._note_turn(inp)
        return self._turn_cmd(reason)
