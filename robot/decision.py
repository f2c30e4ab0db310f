"""Stop/go with hysteresis, and the detour state machine the loop drives.

Pure and clocked by the caller, and it decides on measured data only: a GO or any detour step
needs odometry (the loop passes it only from a fresh STATUS); without it the decider STOPs.
One bad frame stops at once; ``resume_frames`` good frames in a
row are needed to go again. When the way stays blocked for ``blocked_timeout_s`` the decider asks
for a detour: turn toward the freest heading, drive a short way while it stays clear, then hand
the pattern back to the base.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field


class Mode(enum.Enum):
    STOPPED = "stopped"      # motors stopped, waiting for good frames (or blocked)
    SEARCHING = "searching"  # the base runs its search pattern (GO sent)
    TURNING = "turning"      # detour: host turns toward the freest heading (DRIVE)
    BYPASSING = "bypassing"  # detour: host drives out, diagonally, beside the obstacle (DRIVE)
    RETURNING = "returning"  # detour: host turns back to the pattern's direction (DRIVE)
    PASSING = "passing"      # detour: host drives on, parallel to the leg, past it (DRIVE)
    MERGING = "merging"      # detour: host angles back onto the leg's line (DRIVE)
    DONE = "done"


DETOUR_MODES = (Mode.TURNING, Mode.BYPASSING, Mode.RETURNING, Mode.PASSING, Mode.MERGING)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class DecisionParams:
    resume_frames: int = 3
    blocked_timeout_s: float = 1.5
    turn_rate_radps: float = 0.6
    heading_tolerance_rad: float = 0.12
    bypass_distance_m: float = 0.8
    pass_distance_m: float = 0.9       # then parallel to the leg, past the obstacle
    min_turn_rad: float = 0.8          # turn at least this far: clears the robot's half-width
    bypass_speed_mps: float = 0.15
    max_turn_s: float = 6.0
    # Where the pass ends, from the obstacle distance measured when the detour began: the
    # camera's offset ahead of the odometry point, the depth a face hides (assumed: only the
    # face is seen), the body behind the odometry point and a clearance. Then the host turns
    # square toward the leg and looks; still blocked, it passes on by ``pass_step_m``.
    camera_ahead_m: float = 0.2
    assumed_depth_m: float = 0.5
    body_rear_m: float = 0.2
    pass_clearance_m: float = 0.1
    pass_step_m: float = 0.25
    rejoin_tolerance_m: float = 0.03


@dataclass(frozen=True)
class Inputs:
    """What the loop knows at one decision step."""

    now: float
    # camera (fresh frames perception could judge) and link (fresh STATUS, base not in
    # FAILSAFE) ok; a missing ground line is not a health fault: it makes traversable False
    healthy: bool
    traversable: bool             # classifier (and, when available, fused map) says go
    best_heading_rad: float | None = None   # freest heading, + = left (counter-clockwise)
    free_ahead_m: float | None = None       # free distance straight ahead
    obstacle_m: float | None = None         # nearest obstacle in the corridor, from the camera
    odometry_xy: tuple[float, float] | None = None  # None: no fresh STATUS
    odometry_heading: float | None = None  # rad; None: no fresh STATUS
    pattern_done: bool = False
    reason: str = ""


@dataclass(frozen=True)
class Command:
    """What to send: ``kind`` in stop, go, drive, none; drive carries (v, w)."""

    kind: str
    v_mps: float = 0.0
    w_radps: float = 0.0
    reason: str = ""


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
        self.stops = 0
        self.detours = 0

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
        if self.held_detour is not None and self.mode is Mode.STOPPED:
            self.mode, self.held_detour = self.held_detour, None
            self._last_t = inp.now
            return self._detour(inp, 0.0)

        if self.mode in DETOUR_MODES:
            return self._detour(inp, dt)

        if not inp.traversable:
            if self.blocked_since is None or self.mode is not Mode.STOPPED:
                self.blocked_since = inp.now
            cmd = self._stop(inp, inp.reason or "obstacle ahead")
            if inp.now - self.blocked_since >= p.blocked_timeout_s and inp.best_heading_rad is not None:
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

    def _start_turn(self, inp: Inputs) -> Command:
        self.mode = Mode.TURNING
        self.detours += 1
        self.turn_started = inp.now
        best = float(inp.best_heading_rad)
        sign = 1.0 if best >= 0 else -1.0
        self.turn_target = sign * min(max(abs(best), self.params.min_turn_rad), math.pi / 2)
        self.out_angle = self.turn_target
        self._merging = False
        self.turned = 0.0
        self.turn_from = inp.odometry_heading
        if self.path_heading is None:
            self.path_heading = inp.odometry_heading
            self.detour_origin = inp.odometry_xy
            p, ob = self.params, inp.obstacle_m
            self.pass_until = (p.camera_ahead_m + ob + p.assumed_depth_m + p.body_rear_m
                               + p.pass_clearance_m) if ob is not None and math.isfinite(ob) else None
        return self._turn_cmd("turn toward freest heading")

    def _turn_cmd(self, reason: str) -> Command:
        sign = 1.0 if self.turn_target - self.turned >= 0 else -1.0
        return Command("drive", 0.0, sign * self.params.turn_rate_radps, reason=reason)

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
            return self._travelled(inp) >= self.params.pass_distance_m
        return frame[0] >= self.pass_until

    def _out_side(self) -> float:
        """+1 when the detour went out to the left of the leg, -1 to the right."""
        return 1.0 if self.out_angle >= 0 else -1.0

    def _on_leg_line(self, inp: Inputs) -> bool:
        """Back on the leg's line: the offset to the side the detour went out to is gone."""
        frame = self._leg_frame(inp)
        if frame is None:
            return self._travelled(inp) >= self.params.bypass_distance_m
        return self._out_side() * frame[1] <= self.params.rejoin_tolerance_m

    def _pass_on(self, inp: Inputs) -> Command:
        """Turned toward the leg but the way is not clear: back to the leg's direction and
        pass on a step further before looking again."""
        if self.pass_until is not None:
            frame = self._leg_frame(inp)
            self.pass_until = max(self.pass_until, frame[0] if frame else 0.0) + self.params.pass_step_m
        self._merging = False
        return self._turn_to(inp, self.path_heading, Mode.RETURNING, "pass on, still in the way")

    def _rejoin(self) -> Command:
        self.held_detour = None
        self.mode = Mode.SEARCHING
        self.path_heading = None
        self.detour_origin = None
        self.pass_until = None
        self._merging = False
        return Command("go", reason="rejoin pattern")

    def _detour(self, inp: Inputs, dt: float) -> Command:
        """Turn out toward the freer side, drive out beside the obstacle, turn back to the leg's
        direction, drive on past it, then give the pattern back to the base."""
        p = self.params
        if self.mode is Mode.TURNING:
            self._turn_progress(inp, dt)
            facing = abs(self.turn_target - self.turned) <= p.heading_tolerance_rad
            if (facing or inp.now - (self.turn_started or inp.now) > p.max_turn_s) and inp.traversable:
                self.mode = Mode.BYPASSING
                self.bypass_start = inp.odometry_xy
                return Command("drive", p.bypass_speed_mps, 0.0, reason="bypass")
            if inp.now - (self.turn_started or inp.now) > p.max_turn_s and not inp.traversable:
                # Keep turning the same way: an enclosed corner is escaped by rotating.
                self.turn_target = self.turned + (0.8 if self.turn_target >= 0 else -0.8)
                self.turn_started = inp.now
            return self._turn_cmd("turning")
        if self.mode in (Mode.RETURNING, Mode.MERGING):
            self._turn_progress(inp, dt)
            if abs(self.turn_target - self.turned) <= p.heading_tolerance_rad or \
                    inp.now - (self.turn_started or inp.now) > p.max_turn_s:
                if not inp.traversable and self.mode is Mode.MERGING and \
                        self.path_heading is not None:
                    return self._pass_on(inp)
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
        if not inp.traversable and self._merging and self.path_heading is not None:
            return self._pass_on(inp)
        if not inp.traversable:
            self.blocked_since = inp.now
            return self._start_turn(inp) if inp.best_heading_rad is not None else \
                self._stop(inp, "blocked during detour")
        if self.mode is Mode.BYPASSING:
            if self._merging:
                if not self._on_leg_line(inp):
                    return Command("drive", p.bypass_speed_mps, 0.0, reason="rejoin the leg")
                return self._rejoin()   # back on the leg's line: the base takes over
            if self._travelled(inp) < p.bypass_distance_m:
                return Command("drive", p.bypass_speed_mps, 0.0, reason="bypass")
            if self.path_heading is None or inp.odometry_heading is None:
                return self._rejoin()   # no heading to find the leg by
            return self._turn_to(inp, self.path_heading, Mode.RETURNING, "turn back to the leg")
        if not self._passed(inp):
            return Command("drive", p.bypass_speed_mps, 0.0, reason="pass")
        # Past it: turn square toward the leg's line (the shortest way back onto it, so the
        # pattern just behind the obstacle is driven), look, drive onto it, hand over.
        return self._turn_to(inp, self.path_heading - self._out_side() * math.pi / 2, Mode.MERGING,
                             "merge back")

    def _turn_to(self, inp: Inputs, heading: float, mode: Mode, reason: str) -> Command:
        self.mode = mode
        self.turn_started = inp.now
        self.turn_from = inp.odometry_heading
        self.turned = 0.0
        self.turn_target = _wrap(heading - inp.odometry_heading)
        return self._turn_cmd(reason)
