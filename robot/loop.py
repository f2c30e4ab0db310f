"""The on-board loop: camera -> perception -> health -> stop/go decision -> link commands.

Every input is injected (``camera``, ``link``, ``pipeline``, ``clock``) so the same loop runs on
the robot, against the simulated base on a pseudo-terminal, and in deterministic replay.
Stream health decides first: a stale or invalid camera, or a link without fresh base status
means STOP. Per-stage timings are kept for every frame.

The loop is the only owner of the base's liveness: every HEARTBEAT and command comes from
:meth:`RobotLoop.step` (the link's own auto heartbeat is switched off), and the one wait in a
step, the camera read, is sliced so that a live loop sends at least every ``HEARTBEAT_S`` of
wall time. A loop that hangs anywhere else (perception, a stuck call) sends nothing, and the
base's deadman stops the motors.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import Any, NamedTuple

from firmware_link.protocol import State
from models.errors import ModelError
from perception.camera.base import EndOfStream
from perception.errors import PerceptionError

from .config import RobotConfig
from .decision import DETOUR_MODES, Command, DecisionParams, Inputs, Mode, StopGoDecider
from .health import StreamHealth
from .mission import inside_side, leg_line, leg_remaining_m
from .motion_guard import MotionGuard
from .negative_extent import extent_for_decision
from .loop_slip import LoopSlip
from .pipeline import PerceptionOutput, PerceptionPipeline
from .loop_records import FailsafeEvent, StepRecord  # noqa: F401  (re-exported)
from .stall_guard import StallGuard
from .view_floor import with_view_floor

log = logging.getLogger(__name__)

#: How often a held command is repeated on the wire (s). DRIVE is re-sent every step.
STOP_REPEAT_S = 0.25
#: Longest gap between two frames to the base while the loop is alive (wall s).
HEARTBEAT_S = 0.1
#: The camera read is waited for in slices of this much (wall s), with a heartbeat between.
READ_SLICE_S = 0.05
FAILSAFE_STATE = int(State.FAILSAFE)
DRIVE_TTL_S = 0.3


class _Perceived(NamedTuple):
    """What one step's perception stage produced."""

    seq: int | None                 # the frame's seq, None when no frame came
    out: PerceptionOutput | None    # this step's output, None without a frame or on an error
    read_ms: float                  # time spent waiting for the frame
    now: float                      # the loop's clock right after the read
    error: str | None               # why perception could not judge the frame
    guard_stop: bool = False        # the stall guard sent STOP during this step's perception
    gyro: Any = None                # the frame's gyro samples (None: no frame, or no gyro)
    frame_time: Any = None          # (its arrival on the loop's clock, its device time)


class RobotLoop:
    """Runs one mission.

    Parameters
    ----------
    camera : StereoSource
    link : firmware_link Link (``stop/go/arm/search/drive/heartbeat/status``)
    pipeline : PerceptionPipeline
    config : RobotConfig
    clock : callable returning seconds (monotonic); injected for replay and simulation (there
        it is the simulated time, so the same world gives the same decisions on any machine).
    poll_status : bool
        Ask the base for its STATUS every step (GET_STATUS) instead of using the periodic one:
        the lock-step simulation does this so the STATUS a decision sees does not depend on
        thread timing.
    read_timeout_s : float, optional
        Wall-clock bound on the camera wait in one step (default ``camera_timeout / 2``).
    wall : callable
        The wall clock the heartbeat cadence is kept on (the base's deadman runs on real time).
    stall_guard : bool, optional
        Watch the camera during perception and STOP at once if it stalls
        (:class:`robot.stall_guard.StallGuard`). Default: on when both clocks are the real
        monotonic clock and STATUS is not polled (not in lock-step simulation, and not through
        a recorder, whose replay needs every camera read in the loop's thread).
    """

    def __init__(self, camera, link, pipeline: PerceptionPipeline, config: RobotConfig, *,
                 clock: Callable[[], float] = time.monotonic,
                 decision: DecisionParams | None = None,
                 on_step: Callable[[StepRecord, PerceptionOutput | None], None] | None = None,
                 poll_status: bool = False, read_timeout_s: float | None = None,
                 wall: Callable[[], float] = time.monotonic,
                 stall_guard: bool | None = None) -> None:
        self.camera = camera
        self.link = link
        self.pipeline = pipeline
        self.cfg = config
        self.clock = clock
        self.wall = wall
        self.poll_status = poll_status
        self.read_timeout_s = config.camera_timeout / 2 if read_timeout_s is None else read_timeout_s
        if getattr(link, "auto_heartbeat_s", None) is not None:
            # One owner of liveness: a helper thread that heartbeats would keep the deadman fed
            # while this loop hangs.
            link.auto_heartbeat_s = None
        self.decider = StopGoDecider(decision or DecisionParams(
            resume_frames=config.resume_frames, blocked_timeout_s=config.blocked_timeout))
        # Turns in place and reverse are judged on the ground beside and behind (no camera
        # sees it): refused before they are sent, and the decider told (robot/motion_guard.py).
        self.motion_guard = self.decider.motion_guard = MotionGuard(
            getattr(pipeline, "memory", None), self.decider.sweep)
        self.camera_health = StreamHealth("camera", config.camera_timeout)
        self.link_health = StreamHealth("link", config.link_timeout)
        self.on_step = on_step
        if stall_guard is None:
            stall_guard = clock is time.monotonic and wall is time.monotonic and not poll_status
        self.stall_guard = (StallGuard(camera, self._guard_stop, config.camera_timeout)
                            if stall_guard else None)
        #: the slip check and its recovery (``slip.check``, ``slip.recovery``: tests swap them)
        self.slip = LoopSlip(camera, lockstep=poll_status)   # odometry vs gyro (robot/loop_slip.py)
        self.records: list[StepRecord] = []
        self.last_output: PerceptionOutput | None = None
        self._last_cmd: str | None = None
        self._last_send = -math.inf      # loop clock, for STOP repeats
        self._last_tx_wall = -math.inf   # wall clock, for the deadman
        self._status_seen = None
        self._status_stamp: float | None = None   # when the newest STATUS reached the host
        self._guard_stopped: float | None = None
        self.link_errors = 0
        self.perception_errors = 0
        self.failsafe_recoveries = 0
        self.failsafe_events: list[FailsafeEvent] = []
        self._in_failsafe = False
        self._reboots_seen = int(getattr(link, "reboots", 0) or 0)
        self._healthy_since: float | None = None
        self._pre_start_status = None
        self.camera_ended = False
        self._last_steer = None
        self._pattern = None
        self.pattern_started = False
        self._seen_progress = False

    # -- commands ------------------------------------------------------------------------
    def _tx(self, fn, *args) -> None:
        fn(*args)
        self._last_tx_wall = self.wall()

    def _send(self, cmd: Command, now: float) -> None:
        link = self.link
        try:
            if cmd.kind == "stop":
                if self._last_cmd != "stop" or now - self._last_send >= STOP_REPEAT_S:
                    self._tx(link.stop)
                    self._last_send = now
            elif cmd.kind == "go":
                self._tx(link.go)
                self._last_send = now
            elif cmd.kind == "drive":
                self._tx(link.drive, cmd.v_mps, cmd.w_radps, DRIVE_TTL_S)
                self._last_send = now
            if cmd.kind != "none":
                self._last_cmd = cmd.kind
        except Exception as exc:  # noqa: BLE001 - any link failure is a health event
            self.link_errors += 1
            self._last_cmd = None  # resend next step
            log.warning("link: %s failed: %s", cmd.kind, exc)
        self._keepalive()

    def _keepalive(self) -> None:
        """A HEARTBEAT if nothing went to the base for ``HEARTBEAT_S`` of wall time."""
        if self.wall() - self._last_tx_wall < HEARTBEAT_S:
            return
        try:
            # fire and forget when the link can: only the frame feeds the deadman
            self._tx(getattr(self.link, "send_heartbeat", None) or self.link.heartbeat)
        except Exception as exc:  # noqa: BLE001 - a dead link shows in its health
            self.link_errors += 1
            self._last_tx_wall = self.wall()  # do not hammer a dead port every slice
            log.warning("link: heartbeat failed: %s", exc)

    def start(self, pattern, attempts: int = 5) -> None:
        """Set the deadman, arm the base and hand it the search pattern (stopped until GO).

        ``deadman_ms`` is written with SET_PARAM and read back with GET_PARAM: a base that
        does not hold the value the config asks for refuses the mission. Each command is
        retried (the link already resends with the same seq within one attempt); a base that
        stays silent raises the link's typed error."""
        from firmware_link.protocol import Param

        from .errors import RobotError

        def set_deadman():
            want = int(self.cfg.deadman_ms)
            self.link.set_param(Param.DEADMAN_MS, want)
            got = int(self.link.get_param(Param.DEADMAN_MS))
            if got != want:
                raise RobotError(f"base reports DEADMAN_MS = {got} after SET_PARAM {want}")

        steps = [self.link.stop]
        if hasattr(self.link, "set_param"):
            steps.append(set_deadman)
        steps += [self.link.arm, lambda: self.link.search(pattern)]
        for send in steps:
            for i in range(attempts):
                try:
                    self._tx(send)
                    break
                except Exception as exc:  # noqa: BLE001 - re-raised on the last attempt
                    if i == attempts - 1 or isinstance(exc, RobotError):
                        raise
                    log.warning("mission start: %s; retrying", exc)
        self._pattern = pattern
        self.pattern_started = True
        self._last_cmd = "stop"
        self._last_send = self.clock()
        self._reboots_seen = int(getattr(self.link, "reboots", 0) or 0)
        # A periodic STATUS that was already here when the ARM was acknowledged may still say
        # FAILSAFE (the boot's): only STATUS sent after the ARM speaks for the armed base.
        self._pre_start_status = self.link.status_age()[0] if hasattr(self.link, "status_age") else None

    def _guard_stop(self) -> None:
        """The stall guard's one action (its thread): STOP, nothing else."""
        self.link.stop()

    def safe_stop(self) -> None:
        """Stop the motors; used on exit, Ctrl-C and SIGTERM. Never raises."""
        try:
            self.link.stop()
        except Exception as exc:  # noqa: BLE001
            log.error("could not send STOP on exit: %s", exc)

    # -- inputs --------------------------------------------------------------------------
    def _read_frame(self, timeout: float):
        """Wait up to ``timeout`` wall seconds for a frame, heartbeating between slices."""
        end = self.wall() + timeout
        guard = self.stall_guard
        while True:
            left = end - self.wall()
            try:
                frame = guard.take() if guard is not None else None
                if frame is None and guard is not None and guard.reading:
                    # the guard's read outlived perception: never two readers at once
                    guard.wait_read(max(0.0, min(READ_SLICE_S, left)))
                    frame = guard.take()
                if frame is None and (guard is None or not guard.reading):
                    # (also when the guard's thread has just ended: its frame is not skipped)
                    left = end - self.wall()
                    frame = self.camera.read(timeout=max(0.0, min(READ_SLICE_S, left)))
            except EndOfStream:
                self.camera_ended = True
                return None
            except PerceptionError as exc:
                log.warning("camera: %s", exc)
                return None
            if frame is not None or left <= READ_SLICE_S:
                return frame
            self._keepalive()

    def _status(self, now: float):
        """The base's STATUS if it is fresh (received within ``link_timeout``), else None.

        Freshness is judged on the time the STATUS reached the host, on the loop's clock."""
        link = self.link
        status, stamp = None, None
        try:
            if self.poll_status:
                # Lock-step: the base is there and only slow when the host is loaded; a late
                # answer is waited for (bounded), so the decision does not depend on the load.
                for attempt in range(5):
                    try:
                        status = link.request_status()
                        break
                    except Exception:  # noqa: BLE001 - re-raised after the last attempt
                        if attempt == 4:
                            raise
                stamp = now
                self._last_tx_wall = self.wall()
            elif hasattr(link, "status_age"):
                status, age = link.status_age()
                if status is not None:
                    stamp = now - age
            else:
                status = link.status(max_age_s=self.cfg.link_timeout)
                stamp = now if status is not None else None
        except Exception as exc:  # noqa: BLE001 - a link failure is a health event
            log.debug("status: %s", exc)
            status = None
        if status is not None and status is not self._status_seen:
            self._status_seen, self._status_stamp = status, stamp
            self.link_health.update(stamp, valid=True)
        if status is None or not self.link_health.alive(now):
            return None
        return status

    def _pattern_done(self, status) -> bool:
        if status is None or not self.pattern_started:
            return False
        legs = int(getattr(status, "legs", 0) or 0)
        leg = int(getattr(status, "leg", 0) or 0)
        state = int(getattr(status, "state", -1))
        if legs and leg > 0:
            self._seen_progress = True
        # The base returns to IDLE after the last leg.
        return self._seen_progress and legs > 0 and leg >= legs and state == int(State.IDLE)

    # -- one iteration ---------------------------------------------------------------------
    def step(self, read_timeout: float | None = None) -> StepRecord:
        """One iteration, in the loop's stages: perception on the next frame, health of the
        inputs (base STATUS, FAILSAFE, camera and link), the decision, the commands on the
        link, the record. Each stage runs its checks and sends its messages in the order the
        safety case was written for; the stages only name them."""
        seen = self._perceive(self._read_timeout(read_timeout))
        # The link is judged when its STATUS is read, after perception (real time: a whole
        # perception later than the frame; a STATUS silence is answered that much sooner).
        link_now = seen.now if self.poll_status else self.clock()
        status = self._status(link_now)
        self._watch_failsafe(status, seen.now)
        healthy, reasons, odom = self._judge_health(status, seen, link_now)
        boot = getattr(status, "boot_id", None)  # the memory re-anchors on a new boot's odometry
        end, why = self.slip.update(   # the heading set from the gyro, or the honest end
            self, seen, odom, status, boot, self.decider.mode in (Mode.GAVE_UP, Mode.DONE))
        if end:
            self.decider.end_mission(end)   # the odometry lost the body: STOP for good
        if why:   # recovering (robot/slip_recovery.py): STOP; a GO only on the decider's path
            healthy, reasons = False, [*reasons, why]
        getattr(self.pipeline, "remember", lambda *_: None)(seen.out, odom, seen.now, boot)
        self.motion_guard.update(odom, with_view_floor(seen.out, self.pipeline))  # whole view
        cmd, reason = self._decide(seen, status, healthy, reasons, odom)
        cmd = self.slip.command(self, cmd, odom, seen.now, DRIVE_TTL_S, reasons)   # a nudge?
        cmd = self.motion_guard.check(cmd, DRIVE_TTL_S, leg_line(status, self._pattern))
        if cmd.kind == "stop" and self.decider.mode is Mode.SEARCHING:   # a GO refused
            self.decider.mode, self.decider.good_streak = Mode.STOPPED, 0
        self._command(cmd, seen.now)
        return self._record(seen, healthy, cmd, reason, odom)

    def _read_timeout(self, read_timeout: float | None) -> float:
        """How long this step waits for its frame."""
        cfg = self.cfg
        timeout = self.read_timeout_s if read_timeout is None else read_timeout
        last = self.camera_health.last_valid_time
        if read_timeout is None and timeout <= cfg.camera_timeout and last is not None:
            # Real time: wait no longer than until the camera goes stale, so the STOP for a
            # stalled camera goes out as soon as it is due.
            timeout = min(timeout, max(0.0, last + cfg.camera_timeout - self.clock()) + 0.005)
        return timeout

    def _perceive(self, timeout: float) -> _Perceived:
        """Perception: read the next frame (heartbeating while waiting), run the pipeline on it
        and update the camera's health; keep the newest output and steering."""
        cfg = self.cfg
        out: PerceptionOutput | None = None
        seq = None
        t_read = time.perf_counter()
        frame = self._read_frame(timeout)
        read_ms = (time.perf_counter() - t_read) * 1e3
        now = self.clock()
        perception_error = None
        stamp = now
        if frame is not None:
            seq = frame.seq
            host_time = getattr(frame, "host_time", None)
            if host_time and not self.poll_status:
                # Judged on when the frame reached this host (a frame that waited in a queue
                # is that much older), expressed on the loop's clock.
                stamp = now - min(max(0.0, self.wall() - host_time), 10.0)
            try:
                # Steering needs the fused map only while stopped or going around; while the
                # base runs the pattern, every fuse_every-th frame keeps it fresh.
                fuse = (self.decider.mode is not Mode.SEARCHING
                        or frame.seq % max(cfg.fuse_every, 1) == 0)
                out = self._process(frame, fuse, host_time, timeout)
                self.camera_health.update(stamp, valid=True)
            except (PerceptionError, ModelError) as exc:  # also FeatureError
                # A frame perception cannot judge is a bad input, not the end of the mission:
                # STOP now and carry on when frames are good again.
                self.perception_errors += 1
                perception_error = f"perception: {type(exc).__name__}: {exc}"
                log.warning("%s", perception_error)
                self.camera_health.update(stamp, valid=False)
        guard_stop = self._guard_stopped is not None
        if guard_stop:
            # the guard's STOP is on the wire: the loop's state follows it before it decides
            self._last_cmd, self._last_send = "stop", now
            self._last_tx_wall = max(self._last_tx_wall, self._guard_stopped)
            self._guard_stopped = None
        if out is not None:
            self.last_output = out
        if out is not None and out.fusion is not None and out.fusion.steering is not None:
            self._last_steer = out.fusion.steering
        return _Perceived(seq, out, read_ms, now, perception_error, guard_stop,
                          getattr(frame, "gyro", None),
                          None if frame is None else (stamp, float(frame.device_time)))

    def _process(self, frame, fuse: bool, host_time, read_timeout: float):
        """The pipeline on ``frame``, with the stall guard watching the camera meanwhile: it
        STOPs when the loop's own read would have (no frame ``camera_timeout`` after this one,
        or the longer wait a caller asked of this step)."""
        guard = self.stall_guard
        if guard is None:
            return self.pipeline.process(frame, fuse=fuse)
        guard.watch(host_time if host_time else time.monotonic(),
                    max(self.cfg.camera_timeout, read_timeout))
        try:
            return self.pipeline.process(frame, fuse=fuse)
        finally:
            self._guard_stopped = guard.finish()

    def _judge_health(self, status, seen: _Perceived, link_now: float,
                      ) -> tuple[bool, list[str], tuple[float, float, float] | None]:
        """Health: ``(healthy, reasons, odometry)``. Camera and link health gate everything;
        the link's on ``link_now``, when its STATUS was read."""
        now = seen.now
        # A missing ground line is not a sensor fault: it is what an obstacle filling the view
        # looks like, so it makes the frame non-traversable (STOP, in :meth:`_decide`) while
        # still letting a detour rotate in place to look for a free heading; forward motion
        # needs a frame with ground that says go.
        guard = (f"camera: no frame for {self.cfg.camera_timeout:g} s during perception "
                 "(stall guard sent STOP)" if seen.guard_stop else None)
        reasons = [r for r in (seen.error, guard, self.camera_health.why_not(now),
                               self.link_health.why_not(link_now)) if r]
        if status is None and not any(r.startswith("link") for r in reasons):
            reasons.append("link: no fresh STATUS")
        odom = None
        if status is not None:
            odom = (status.x_mm / 1000.0, status.y_mm / 1000.0, status.heading_mrad / 1000.0)
            if int(status.state) == FAILSAFE_STATE and status is not self._pre_start_status:
                reasons.append("base in FAILSAFE")
        healthy = not reasons
        self._track_healthy(healthy or reasons == ["base in FAILSAFE"], now)
        return healthy, reasons, odom

    def _decide(self, seen: _Perceived, status, healthy: bool, reasons: list[str],
                odom: tuple[float, float, float] | None) -> tuple[Command, str]:
        """Decision: the command for this step and the reason the inputs give."""
        now = seen.now
        cur = self.last_output
        fresh = seen.out is not None
        steer = self._last_steer
        traversable = bool(cur.traversable) if (cur is not None and fresh) else False
        if reasons:
            reason = "; ".join(reasons)
        elif traversable:
            reason = "clear"
        elif cur is not None and fresh and not cur.ground_found:
            reason = "no ground line"
        else:
            reason = "obstacle ahead"
        dec = self.decider
        if traversable and not reasons and dec.mode is Mode.STOPPED and dec.held_detour is None:
            # a GO the motion guard would refuse is a blocked way (robot/motion_guard.py)
            refused = self.motion_guard.go_refused(leg_line(status, self._pattern))
            traversable, reason = refused is None, refused or reason
        # Decisions on measured data only: no odometry -> not healthy (above), never (0, 0).
        inp = Inputs(
            now=now, healthy=healthy, traversable=traversable,
            best_heading_rad=steer.best_heading_rad if steer else None,
            free_ahead_m=steer.free_ahead_m if steer else None,
            obstacle_m=(cur.corridor_clear_m if cur is not None and fresh else None),
            odometry_xy=(odom[0], odom[1]) if odom else None,
            odometry_heading=odom[2] if odom else None,
            pattern_done=self._pattern_done(status), reason=reason,
            negative_extent=extent_for_decision(seen.out, self.pipeline,
                                                self.decider.mode is Mode.STOPPED),
            leg_remaining_m=leg_remaining_m(status, self._pattern),
            inside_side=inside_side(status, self._pattern), leg_line=leg_line(status, self._pattern))
        if not fresh and healthy and not inp.pattern_done:
            # No new frame this step, but the camera is still within its timeout: decisions are
            # made on frames only, so hold what was last decided (a held STOP stays a STOP).
            if self.decider.mode in DETOUR_MODES:
                cmd = Command("drive", *self._held_drive(), reason="holding")
            elif self.decider.mode is Mode.STOPPED:
                cmd = Command("stop", reason="holding")
            else:
                cmd = Command("none")
        else:
            cmd = self.decider.step(inp)
        return cmd, reason

    def _command(self, cmd: Command, now: float) -> None:
        """Commands: send ``cmd`` (and a heartbeat when due); in lock-step, a barrier after a
        failed send."""
        errors = self.link_errors
        self._send(cmd, now)
        if self.poll_status and self.link_errors > errors:
            # Lock-step: before the world moves on, the base must have handled what was sent;
            # a GET_STATUS answered is a barrier (the base handles frames in order).
            for _ in range(3):
                try:
                    self.link.request_status()
                    break
                except Exception as exc:  # noqa: BLE001
                    log.warning("link: barrier GET_STATUS failed: %s", exc)

    def _record(self, seen: _Perceived, healthy: bool, cmd: Command, reason: str,
                odom: tuple[float, float, float] | None) -> StepRecord:
        """Record: the step's StepRecord, kept and handed to ``on_step``."""
        cur = self.last_output
        fresh = seen.out is not None
        out = seen.out
        rec = StepRecord(
            t=seen.now, seq=seen.seq, healthy=healthy,
            traversable=(cur.traversable if fresh else None),
            ground=(cur.ground_found if fresh else None),
            decision=(cur.decision if fresh else None), command=cmd.kind, v=cmd.v_mps,
            w=cmd.w_radps, mode=self.decider.mode.value, reason=cmd.reason or reason, odom=odom,
            timings_ms=(dict(out.timings_ms, camera=seen.read_ms) if out is not None else {}),
            wall=self.wall(),
            why_not=getattr(out, "why_not", ""),
        )
        self.records.append(rec)
        if self.on_step is not None:
            self.on_step(rec, out)
        return rec

    # -- FAILSAFE and re-arm -------------------------------------------------------------
    def _track_healthy(self, inputs_ok: bool, now: float) -> None:
        if not inputs_ok:
            self._healthy_since = None
        elif self._healthy_since is None:
            self._healthy_since = now

    def _watch_failsafe(self, status, now: float) -> None:
        """Note every FAILSAFE (and reboot) with its cause; re-arm only as the policy says."""
        from firmware_link.protocol import Fault

        reboots = int(getattr(self.link, "reboots", 0) or 0)
        rebooted = reboots > self._reboots_seen
        self._reboots_seen = reboots
        in_fs = (status is not None and int(status.state) == FAILSAFE_STATE
                 and status is not self._pre_start_status)
        if self.pattern_started and (rebooted or (in_fs and not self._in_failsafe)):
            faults = int(getattr(status, "faults", 0) or 0) if status is not None else 0
            if rebooted or faults & Fault.BOOT:
                cause = f"base rebooted (boot id {getattr(self.link, 'boot_id', '?')})"
            elif faults & Fault.DEADMAN:
                cause = "deadman: the base heard nothing valid for deadman_ms"
            else:
                cause = "base in FAILSAFE"
            action = ("STOP and hold; not re-armed (rearm = never: an operator re-arms)"
                      if self.cfg.rearm == "never" else
                      f"STOP and hold; re-arm after {self.cfg.rearm_after_s:g} s of healthy inputs")
            self.failsafe_events.append(FailsafeEvent(now, cause, action))
            self._healthy_since = None  # "N s of healthy inputs" are counted from the event on
            log.warning("FAILSAFE at t=%.2f: %s; %s", now, cause, action)
            self.decider.mode = Mode.STOPPED
            self.decider.good_streak = 0
            self.decider.held_detour = None  # odometry may have restarted: no detour to resume
        if in_fs or rebooted:
            self._in_failsafe = True
        if status is not None and not in_fs and not rebooted:
            self._in_failsafe = False
        if in_fs and self.pattern_started and self.cfg.rearm == "healthy" and \
                self._healthy_since is not None and now - self._healthy_since >= self.cfg.rearm_after_s:
            self._rearm(status, now)

    @property
    def failsafe_latched(self) -> bool:
        """The base is in FAILSAFE and this loop will not re-arm it (policy "never")."""
        return self._in_failsafe and self.cfg.rearm == "never"

    def _rearm(self, status, now: float) -> None:
        """Re-arm a base in FAILSAFE and hand the pattern back if it lost it (reboot).

        Motion only resumes through the normal stop/go path (GO after good frames)."""
        try:
            self._tx(self.link.stop)
            self._tx(self.link.arm)
            if self._pattern is not None and not int(getattr(status, "legs", 0) or 0):
                self._tx(self.link.search, self._pattern)
                self._seen_progress = False
            self.failsafe_recoveries += 1
            self.decider.mode = Mode.STOPPED
            self.decider.good_streak = 0
            self.decider.held_detour = None  # odometry may have restarted: no detour to resume
            self._last_cmd = "stop"
            self._healthy_since = None
            if self.failsafe_events:
                self.failsafe_events[-1].rearmed_t = now
            log.warning("base was in FAILSAFE: re-armed (%d)", self.failsafe_recoveries)
        except Exception as exc:  # noqa: BLE001
            self.link_errors += 1
            log.warning("re-arm failed: %s", exc)

    def _held_drive(self) -> tuple[float, float]:
        for r in reversed(self.records):
            if r.command == "drive":
                return r.v, r.w
        return 0.0, 0.0

    @property
    def done(self) -> bool:
        return self.decider.mode in (Mode.DONE, Mode.GAVE_UP)

    def summary(self) -> dict[str, Any]:
        stages: dict[str, list[float]] = {}
        for r in self.records:
            for k, v in r.timings_ms.items():
                stages.setdefault(k, []).append(v)
        frames = sum(1 for r in self.records if r.seq is not None)
        span = (self.records[-1].t - self.records[0].t) if len(self.records) > 1 else 0.0
        return {
            "steps": len(self.records),
            "frames": frames,
            "fps": frames / span if span > 0 else 0.0,
            "stops": self.decider.stops,
            "detours": self.decider.detours, **self.decider.detour_stats(),
            "link_errors": self.link_errors,
            "perception_errors": self.perception_errors,
            "failsafe_recoveries": self.failsafe_recoveries,
            "failsafe_events": [e.as_dict() for e in self.failsafe_events],
            "slip_check": self.slip.check.summary(), "slip_recovery": self.slip.recovery.summary(),
            "stages_ms": stages,
        }
