"""The on-board loop: camera -> perception -> health -> stop/go decision -> link commands.

Every input is injected (``camera``, ``link``, ``pipeline``, ``clock``) so the same loop runs on
the robot, against the simulated base on a pseudo-terminal, and in deterministic replay.
Stream health decides first: a stale or invalid camera, a ground line missing for too long, or
a link without fresh base status means STOP. Per-stage timings are kept for every frame.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from firmware_link.protocol import State
from perception.camera.base import EndOfStream
from perception.errors import PerceptionError

from .config import RobotConfig
from .decision import DETOUR_MODES, Command, DecisionParams, Inputs, Mode, StopGoDecider
from .health import StreamHealth
from .pipeline import PerceptionOutput, PerceptionPipeline

log = logging.getLogger(__name__)

#: How often a held command is repeated on the wire (s). DRIVE is re-sent every step.
STOP_REPEAT_S = 0.25
HEARTBEAT_S = 0.1
FAILSAFE_STATE = int(State.FAILSAFE)
DRIVE_TTL_S = 0.3


@dataclass
class StepRecord:
    """One loop iteration, as the report and the replay tests see it."""

    t: float
    seq: int | None
    healthy: bool
    traversable: bool | None
    ground: bool | None
    decision: float | None
    command: str
    v: float
    w: float
    mode: str
    reason: str
    odom: tuple[float, float, float] | None
    timings_ms: dict[str, float] = field(default_factory=dict)

    def key(self) -> tuple:
        """The fields that must repeat exactly in a replay (no wall-clock values)."""
        return (self.seq, self.healthy, self.traversable, self.ground, self.command,
                round(self.v, 3), round(self.w, 3), self.mode)


class RobotLoop:
    """Runs one mission.

    Parameters
    ----------
    camera : StereoSource
    link : firmware_link Link (``stop/go/arm/search/drive/heartbeat/status``)
    pipeline : PerceptionPipeline
    config : RobotConfig
    clock : callable returning seconds (monotonic); injected for replay.
    """

    def __init__(self, camera, link, pipeline: PerceptionPipeline, config: RobotConfig, *,
                 clock: Callable[[], float] = time.monotonic,
                 decision: DecisionParams | None = None,
                 on_step: Callable[[StepRecord, PerceptionOutput | None], None] | None = None) -> None:
        self.camera = camera
        self.link = link
        self.pipeline = pipeline
        self.cfg = config
        self.clock = clock
        self.decider = StopGoDecider(decision or DecisionParams(
            resume_frames=config.resume_frames, blocked_timeout_s=config.blocked_timeout))
        self.camera_health = StreamHealth("camera", config.camera_timeout)
        self.ground_health = StreamHealth("ground", config.ground_timeout)
        self.link_health = StreamHealth("link", config.link_timeout)
        self.on_step = on_step
        self.records: list[StepRecord] = []
        self.last_output: PerceptionOutput | None = None
        self._last_cmd: str | None = None
        self._last_send = -math.inf
        self.link_errors = 0
        self.failsafe_recoveries = 0
        self.camera_ended = False
        self._last_steer = None
        self._pattern = None
        self.pattern_started = False
        self._seen_progress = False

    # -- commands ------------------------------------------------------------------------
    def _send(self, cmd: Command, now: float) -> None:
        link = self.link
        try:
            if cmd.kind == "stop":
                if self._last_cmd != "stop" or now - self._last_send >= STOP_REPEAT_S:
                    link.stop()
                    self._last_send = now
                elif now - self._last_send >= HEARTBEAT_S:
                    link.heartbeat()
                    self._last_send = now
            elif cmd.kind == "go":
                link.go()
                self._last_send = now
            elif cmd.kind == "drive":
                link.drive(cmd.v_mps, cmd.w_radps, DRIVE_TTL_S)
                self._last_send = now
            elif now - self._last_send >= HEARTBEAT_S:
                link.heartbeat()
                self._last_send = now
            if cmd.kind != "none":
                self._last_cmd = cmd.kind
        except Exception as exc:  # noqa: BLE001 - any link failure is a health event
            self.link_errors += 1
            self._last_cmd = None  # resend next step
            log.warning("link: %s failed: %s", cmd.kind, exc)

    def start(self, pattern, attempts: int = 5) -> None:
        """Arm the base and hand it the search pattern (it stays stopped until GO).

        Each command is retried (the link already resends with the same seq within one
        attempt); a base that stays silent raises the link's typed error."""
        for send in (self.link.stop, self.link.arm, lambda: self.link.search(pattern)):
            for i in range(attempts):
                try:
                    send()
                    break
                except Exception as exc:  # noqa: BLE001 - re-raised on the last attempt
                    if i == attempts - 1:
                        raise
                    log.warning("mission start: %s; retrying", exc)
        self._pattern = pattern
        self.pattern_started = True
        self._last_cmd = "stop"
        self._last_send = self.clock()

    def safe_stop(self) -> None:
        """Stop the motors; used on exit, Ctrl-C and SIGTERM. Never raises."""
        try:
            self.link.stop()
        except Exception as exc:  # noqa: BLE001
            log.error("could not send STOP on exit: %s", exc)

    # -- one iteration ---------------------------------------------------------------------
    def _status(self, now: float):
        try:
            status = self.link.status(max_age_s=self.cfg.link_timeout)
        except Exception:  # noqa: BLE001
            status = None
        if status is not None:
            self.link_health.update(now, valid=True)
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

    def step(self, read_timeout: float | None = None) -> StepRecord:
        cfg = self.cfg
        timeout = cfg.camera_timeout / 2 if read_timeout is None else read_timeout
        out: PerceptionOutput | None = None
        seq = None
        frame = None
        t_read = time.perf_counter()
        try:
            frame = self.camera.read(timeout=timeout)
        except EndOfStream:
            self.camera_ended = True
        except PerceptionError as exc:
            log.warning("camera: %s", exc)
        read_ms = (time.perf_counter() - t_read) * 1e3
        now = self.clock()
        if frame is not None:
            seq = frame.seq
            try:
                # Steering needs the fused map only while stopped or going around; while the
                # base runs the pattern, every fuse_every-th frame keeps it fresh.
                fuse = (self.decider.mode is not Mode.SEARCHING
                        or frame.seq % max(cfg.fuse_every, 1) == 0)
                out = self.pipeline.process(frame, fuse=fuse)
                self.camera_health.update(now, valid=True)
                self.ground_health.update(now, valid=out.ground_found)
            except PerceptionError as exc:
                log.warning("perception: %s", exc)
                self.camera_health.update(now, valid=False)
        if out is not None:
            self.last_output = out
        status = self._status(now)
        if status is not None and self.pattern_started and int(status.state) == FAILSAFE_STATE:
            self._recover_failsafe(status)
        # Camera and link health gate everything. A missing ground line is not a sensor fault:
        # it is what an obstacle filling the view looks like, so it makes the frame
        # non-traversable (STOP) while still letting a detour rotate in place to look for a
        # free heading; forward motion needs a frame with ground that says go.
        reasons = [r for r in (self.camera_health.why_not(now), self.link_health.why_not(now)) if r]
        cur = self.last_output
        fresh = out is not None
        if out is not None and out.fusion is not None and out.fusion.steering is not None:
            self._last_steer = out.fusion.steering
        steer = self._last_steer
        odom = None
        if status is not None:
            odom = (status.x_mm / 1000.0, status.y_mm / 1000.0, status.heading_mrad / 1000.0)
            if int(status.state) == FAILSAFE_STATE:
                reasons.append("base in FAILSAFE")
        healthy = not reasons
        traversable = bool(cur.traversable) if (cur is not None and fresh) else False
        if reasons:
            reason = "; ".join(reasons)
        elif traversable:
            reason = "clear"
        else:
            reason = self.ground_health.why_not(now) or "obstacle ahead"
        inp = Inputs(
            now=now, healthy=healthy, traversable=traversable,
            best_heading_rad=steer.best_heading_rad if steer else None,
            free_ahead_m=steer.free_ahead_m if steer else None,
            odometry_xy=(odom[0], odom[1]) if odom else (0.0, 0.0),
            odometry_heading=odom[2] if odom else None,
            pattern_done=self._pattern_done(status), reason=reason,
        )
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
        self._send(cmd, now)
        rec = StepRecord(
            t=now, seq=seq, healthy=healthy, traversable=(cur.traversable if fresh else None),
            ground=(cur.ground_found if fresh else None),
            decision=(cur.decision if fresh else None), command=cmd.kind, v=cmd.v_mps,
            w=cmd.w_radps, mode=self.decider.mode.value, reason=cmd.reason or reason, odom=odom,
            timings_ms=(dict(out.timings_ms, camera=read_ms) if out is not None else {}),
        )
        self.records.append(rec)
        if self.on_step is not None:
            self.on_step(rec, out)
        return rec

    def _recover_failsafe(self, status) -> None:
        """The base latched FAILSAFE (deadman, reboot): re-arm it and hand the pattern back.

        Motion only resumes through the normal stop/go path (GO after good frames)."""
        if not self.cfg.auto_rearm:
            return
        try:
            self.link.stop()
            self.link.arm()
            if self._pattern is not None and not int(getattr(status, "legs", 0) or 0):
                self.link.search(self._pattern)
            self.failsafe_recoveries += 1
            self.decider.mode = Mode.STOPPED
            self.decider.good_streak = 0
            self._last_cmd = "stop"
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
        return self.decider.mode is Mode.DONE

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
            "detours": self.decider.detours,
            "link_errors": self.link_errors,
            "failsafe_recoveries": self.failsafe_recoveries,
            "stages_ms": stages,
        }
