"""``stereotrav run``: the main job. With no arguments, the embedded default: a seeded simulated
world with obstacles on an expanding-square search, the simulated base behind a real
pseudo-terminal speaking the real protocol, the simulated stereo camera and the shipped ONNX
model. With ``--camera``/``--link`` the same loop drives a real robot.

Ctrl-C (SIGINT, to this process or its whole group) and SIGTERM send STOP, write the report
and exit with 130 / 143; the simulator's child processes ignore both and end when closed. The
base's deadman covers a harder death.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from .config import RobotConfig, load_config, shipped_model_path
from .errors import ConfigError

log = logging.getLogger("stereotrav.run")


class _Terminate(BaseException):
    """SIGTERM, raised in the main thread like KeyboardInterrupt -- and, like it, not an
    ``Exception``: the loop takes any ``Exception`` from a link call as a link fault and goes
    on, so a SIGTERM landing in a heartbeat's write was logged "link: heartbeat failed" and the
    host ran on (seen under load: the process did not exit within 60 s)."""


def _on_sigterm(signum, frame):
    raise _Terminate()


#: exit status for a run ended by a signal (128 + signal number, as a shell reports it)
EXIT_SIGINT, EXIT_SIGTERM = 128 + signal.SIGINT, 128 + signal.SIGTERM


def _health(link) -> Any:
    h = link.health
    return h() if callable(h) else h


def _status_line(loop, t0: float, now: float, cover: float | None, link) -> str:
    recs = loop.records
    frames = [r for r in recs[-30:] if r.seq is not None]
    span = (frames[-1].wall - frames[0].wall) if len(frames) > 1 else 0.0
    fps = (len(frames) - 1) / span if span > 0 else 0.0  # frames per wall second
    last = recs[-1] if recs else None
    st = link.status()  # the real link: the loop's may be a recording proxy
    h = _health(link)
    leg = f"{st.leg}/{st.legs}" if st is not None else "?"
    rtt = f"{h.rtt_median_s * 1e3:.1f}ms" if h.rtt_median_s else "-"
    cov = f" cover {cover:4.0%}" if cover is not None else ""
    return (f"t={now - t0:6.1f}s {fps:4.1f} fps | {last.mode if last else '-':9s} "
            f"{(last.command if last else '-'):5s} | leg {leg}{cov} | stops {loop.decider.stops} "
            f"detours {loop.decider.detours} | link {'ok' if h.alive else 'DOWN'} rtt {rtt} "
            f"crc {h.crc_errors}")


def sim_world_name(cfg: RobotConfig, world: str | None) -> str:
    """The simulated mission world: ``world``, else ``sim://?world=NAME`` when NAME is a mission
    world, else ``flat`` (the quick default)."""
    from urllib.parse import parse_qs, urlsplit

    from .sim.missions import MISSION_WORLDS

    if world is None:
        named = parse_qs(urlsplit(cfg.camera).query).get("world", [""])[-1]
        world = named if named in MISSION_WORLDS else "flat"
    if world not in MISSION_WORLDS:
        raise ConfigError(f"world must be one of {', '.join(MISSION_WORLDS)}, got {world!r}")
    return world


def run_mission(cfg: RobotConfig, *, seed: int = 1, out: Path | None = None, quiet: bool = False,
                obstacles_on_path: int = 2, max_wall_s: float | None = None,
                record: Path | str | None = None, live: Any = None,
                world: str | None = None, base: str = "sim") -> dict[str, Any]:
    """Run one mission with ``cfg`` and write the report; returns the summary.

    ``record``: also write the whole run to this MCAP file (:mod:`robot.recording`).
    ``live``: a :class:`robot.live.LiveOptions` to serve the live view and status page.
    In simulation ``world`` names the mission world and ``base`` is ``sim`` (the Python
    simulated base) or ``firmware`` (the C firmware under simavr).

    The steps: open the viewer, the model, the camera and the link; build the loop (with its
    recorder and hooks); drive until the mission ends; gather the summary; write the report;
    close everything."""
    from models.runtime import TraversabilityClassifier
    from perception.terrain import DEFAULT_SPEC

    from .mission import pattern_from_config, pattern_polyline
    from .pipeline import PerceptionPipeline, veto_params_for

    out = Path(out or cfg.out)
    pattern = pattern_from_config(cfg)
    viewer = _open_viewer(live, quiet)
    model_path = Path(cfg.model) if cfg.model else shipped_model_path()
    spec = DEFAULT_SPEC
    classifier = TraversabilityClassifier.load(model_path, expected_spec=spec)
    simulated = cfg.camera.startswith("sim://") and cfg.link.startswith("pty://")
    harness, camera, link, world = _open_camera_and_link(
        cfg, pattern, seed, simulated=simulated, obstacles_on_path=obstacles_on_path,
        world=world, base=base)
    calib = camera.camera_info.calibration
    pipeline = PerceptionPipeline(calib, classifier, spec, matcher=cfg.matcher,
                                  vetoes=veto_params_for(camera.camera_info))
    samples = _ReportSamples(cfg.report_frames)
    loop, recorder, clock = _build_loop(
        cfg, camera, link, calib, pipeline, harness, samples, viewer, pattern, record=record,
        run_meta={"config": cfg.to_dict(), "seed": seed, "model": str(model_path),
                  "simulated": simulated, "obstacles_on_path": obstacles_on_path})
    # restored in the finally whatever fails (also undoes `_drive`'s hold)
    entry = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)} if _main_thread() else {}
    if entry:
        signal.signal(signal.SIGTERM, _on_sigterm)
    # run.py reads the clock itself, not through the loop's (maybe recording) one: a replay
    # gives the loop exactly the clock values the loop read
    t0 = clock()
    wall0 = time.monotonic()
    pts = pattern_polyline(pattern)
    try:
        result, exit_code = _drive(loop, pattern, cfg, link, clock, t0, wall0, pts,
                                   harness=harness, viewer=viewer, quiet=quiet,
                                   max_wall_s=max_wall_s)
        wall_s = time.monotonic() - wall0
        info, stages, odom_path = _mission_info(loop, cfg, link, result, model_path, pts, t0,
                                                wall_s, simulated_clock=harness is not None)
        if viewer is not None:
            info["live"] = viewer.stats()
        drawn = _sim_info(info, harness, cfg, pts, seed, world, base, odom_path)
        summary = _write_run_report(out, cfg, info, stages, samples, pts, odom_path, drawn, loop,
                                    t0, wall0)
        if recorder is not None:
            recorder.close({k: v for k, v in summary.items() if k not in ("latency", "config")})
            summary["recording"] = str(recorder.path)
    finally:
        # whatever failed after the STOP, the simulator's children are closed here (they ignore
        # SIGTERM, so multiprocessing's exit handler would wait for them for ever), and the
        # caller's Ctrl-C is not left ignored (a process started from here would inherit
        # SIG_IGN and never see its Ctrl-C)
        _close_camera_and_link(harness, camera, link)
        for sig, h in entry.items():  # also undoes `_drive`'s hold and our SIGTERM handler
            signal.signal(sig, h)
    summary["records"] = loop.records
    summary["exit_code"] = exit_code
    return summary


def _open_viewer(live: Any, quiet: bool):
    """The live view and status page, or None without ``live``."""
    if live is None:
        return None
    from .live import LiveView

    # started first, so a viewer can connect while the simulation starts
    viewer = LiveView(live)
    if not quiet:
        print(f"live: Foxglove WebSocket ws://{live.host}:{viewer.port}"
              + (f", status page http://{live.host}:{viewer.web.port}/" if viewer.web else ""),
              flush=True)
    return viewer


def _open_camera_and_link(cfg: RobotConfig, pattern, seed: int, *, simulated: bool,
                          obstacles_on_path: int, world: str | None, base: str):
    """``(harness, camera, link, world)``: the simulation harness's camera and link (and the
    mission world's name), or the camera and link the config names (harness None)."""
    if simulated:
        from .simulation import open_sim_harness

        world = sim_world_name(cfg, world)
        harness = open_sim_harness(pattern, seed, obstacles_on_path=obstacles_on_path,
                                   deadman_ms=cfg.deadman_ms, world=world, base=base)
        return harness, harness.camera, harness.link, world
    from firmware_link import open_link
    from perception.camera import open_camera

    camera = open_camera(cfg.camera)
    try:
        link = open_link(cfg.link, auto_heartbeat_s=None)  # the loop owns liveness
    except BaseException:
        camera.close()
        raise
    return None, camera, link, world


def _close_camera_and_link(harness, camera, link) -> None:
    if harness is not None:
        with contextlib.suppress(Exception):
            harness.close()
    else:
        with contextlib.suppress(Exception):
            link.close()
        with contextlib.suppress(Exception):
            camera.close()


class _ReportSamples:
    """What the report keeps from the steps: sample overlay frames (every ``KEEP_EVERY``-th and
    the stops) and the points where the robot stopped for an obstacle."""

    KEEP_EVERY = 25

    def __init__(self, report_frames: int) -> None:
        self.report_frames = report_frames
        self.frames: list[tuple[str, np.ndarray]] = []
        self.stop_points: list[tuple[float, float]] = []

    def on_step(self, rec, output) -> None:
        frames_kept, stop_points = self.frames, self.stop_points
        if rec.command == "stop" and rec.odom is not None and (
                not stop_points or np.hypot(rec.odom[0] - stop_points[-1][0],
                                            rec.odom[1] - stop_points[-1][1]) > 0.3):
            if rec.mode == "stopped" and rec.reason == "obstacle ahead":
                stop_points.append(rec.odom[:2])
        if output is not None and output.fusion is not None and rec.seq is not None and (
                rec.seq % self.KEEP_EVERY == 1
                or (rec.command == "stop" and len(frames_kept) < self.report_frames)):
            if len(frames_kept) < self.report_frames * 3:
                from perception.fusion import overlay

                img = output.image if output.image.ndim == 3 else np.dstack([output.image] * 3)
                frames_kept.append((f"frame_{rec.seq:05d}_{rec.mode}",
                                    overlay(img, output.fusion.classes)))


def _build_loop(cfg: RobotConfig, camera, link, calib, pipeline, harness,
                samples: _ReportSamples, viewer, pattern, *, record, run_meta: dict[str, Any]):
    """``(loop, recorder, clock)``: the robot loop on the camera and link (through the recorder
    with ``record``), its step hooks (report samples, recorder, viewer), and the mission clock."""
    from .loop import RobotLoop
    from .mission import pattern_polyline

    recorder = None
    loop_camera, loop_link = camera, link
    # Lock-step simulation: the loop's clock is the simulated time, STATUS is asked for every
    # step, and a step waits for its frame however long the host takes to render it.
    loop_kw: dict[str, Any] = (dict(poll_status=True, read_timeout_s=3600.0)
                               if harness is not None else {})
    loop_clock = clock = harness.clock if harness is not None else time.monotonic
    loop_wall = time.monotonic
    if record is not None:
        from .recording import RunRecorder

        recorder = RunRecorder(record, calibration=calib, camera_url=camera.camera_info.url,
                               run_meta={**run_meta, "loop": loop_kw},
                               gyro_up=(camera.camera_info.extra or {}).get("gyro_up"),
                               mount=(camera.camera_info.extra or {}).get("mount"))
        loop_camera, loop_link, loop_clock, loop_wall = recorder.wrap(camera, link, loop_clock,
                                                                      loop_wall)
    hooks = [h for h in (samples.on_step, recorder.on_step if recorder else None,
                         viewer.on_step if viewer else None) if h is not None]

    def step_hooks(rec, output):
        for h in hooks:
            h(rec, output)

    loop = RobotLoop(loop_camera, loop_link, pipeline, cfg, on_step=step_hooks, clock=loop_clock,
                     wall=loop_wall, **loop_kw)
    if viewer is not None:
        viewer.attach(loop, link=link, camera=camera, calibration=calib,
                      pattern=pattern_polyline(pattern))
    return loop, recorder, clock


def _drive(loop, pattern, cfg: RobotConfig, link, clock, t0: float, wall0: float,
           pts: np.ndarray, *, harness, viewer, quiet: bool, max_wall_s: float | None,
           ) -> tuple[str, int | None]:
    """Start the mission and step the loop until it ends; ``(result, exit code)``. Whatever
    ends it (a signal, an error), STOP goes out, with SIGINT and SIGTERM ignored from then on;
    the caller restores them once it has written the report."""
    from .mission import coverage

    result = "completed"
    exit_code = None
    last_print = 0.0
    last_cover, cover_share = 0.0, None
    page_stop_wall = None
    try:
        loop.start(pattern)
        while True:
            loop.step()
            now = clock()
            wall = time.monotonic()
            if loop.done:
                if loop.decider.mode.value == "gave up":
                    # the decider's own words: the guard's give-up, boxed in, or both sides
                    result = loop.decider.gave_up_why or "gave up"
                break
            if viewer is not None and viewer.stop_requested:
                # The latched loop keeps sending STOP and reading STATUS; end once the base has
                # reported standing still for a second (or after 5 s), so the report and the
                # recording show the stop taking effect.
                page_stop_wall = page_stop_wall if page_stop_wall is not None else wall
                st = link.status()
                still = st is not None and st.v_mm_s == 0 and st.w_mrad_s == 0
                if (still and wall - page_stop_wall >= 1.0) or wall - page_stop_wall >= 5.0:
                    result = "stopped from the status page"
                    break
                continue
            if loop.camera_ended:
                result = "camera stream ended"
                break
            if loop.failsafe_latched:
                ev = loop.failsafe_events[-1] if loop.failsafe_events else None
                result = f"base in FAILSAFE ({ev.cause if ev else 'unknown cause'}); not re-armed (rearm = never)"
                break
            if cfg.duration and now - t0 >= cfg.duration:
                result = "duration reached"
                break
            if max_wall_s is not None and wall - wall0 >= max_wall_s:
                result = "time limit"
                break
            if not quiet and wall - last_print >= 0.5:
                last_print = wall
                cov = None
                if harness is not None and wall - last_cover >= 3.0:
                    last_cover = wall
                    tp = harness.true_path()
                    cover_share = (coverage(pts, tp[:, :2], radius_m=cfg.spacing / 2).share
                                   if len(tp) else 0.0)
                cov = cover_share
                print("\r" + _status_line(loop, t0, now, cov, link), end="", flush=True)
    except KeyboardInterrupt:
        result, exit_code = "interrupted (SIGINT)", EXIT_SIGINT
    except _Terminate:
        result, exit_code = "interrupted (SIGTERM)", EXIT_SIGTERM
    except Exception as exc:  # noqa: BLE001 - stop, keep what was recorded, report the cause
        log.error("mission aborted: %s", exc)
        result = f"aborted: {type(exc).__name__}: {exc}"
    finally:
        # A second Ctrl-C must not cost the STOP or the report: both signals wait until done.
        _hold_signals()
        loop.safe_stop()
        if viewer is not None:
            viewer.close()
        if not quiet:
            print()
    return result, exit_code


def _mission_info(loop, cfg: RobotConfig, link, result: str, model_path: Path, pts: np.ndarray,
                  t0: float, wall_s: float, *, simulated_clock: bool,
                  ) -> tuple[dict[str, Any], dict[str, list[float]], np.ndarray]:
    """``(info, stage timings, odometry path)``: what every run reports."""
    summary = loop.summary()
    stages = summary.pop("stages_ms")
    st = link.status()
    odom_path = np.array([r.odom[:2] for r in loop.records if r.odom is not None]).reshape(-1, 2)
    info: dict[str, Any] = {
        "result": result, "mission": cfg.mission, "camera": cfg.camera, "link": cfg.link,
        "model": str(model_path), "clock": "simulated" if simulated_clock else "wall",
        "duration_s": (loop.records[-1].t - t0) if loop.records else 0.0, "wall_s": wall_s,
        "frames_processed": summary["frames"],
        "wall_fps": summary["frames"] / wall_s if wall_s > 0 else 0.0,
        "fps": summary["fps"], "stops": summary["stops"], "detours": summary["detours"],
        "link_errors": summary["link_errors"], "perception_errors": summary["perception_errors"],
        "failsafe_events": [dict(e, t=e["t"] - t0, rearmed_t=None if e["rearmed_t"] is None
                                 else e["rearmed_t"] - t0) for e in summary["failsafe_events"]],
        "failsafe_recoveries": summary["failsafe_recoveries"], "pattern_length_m": float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()),
        "final_state": (st.state.name if st is not None and hasattr(st.state, "name") else str(getattr(st, "state", None))),
        "link_health": {k: v for k, v in vars(_health(link)).items()} if hasattr(_health(link), "__dict__") else str(_health(link)),
        "config": cfg.to_dict(),
        "slip_check": summary["slip_check"],   # odometry against the gyro (robot/slip_check.py)
        "slip_recovery": summary["slip_recovery"],   # headings set from the gyro (robot/slip_recovery.py)
        "detour_turns": {k: v for k, v in summary.items() if k in (
            "planned_detours", "turns", "turns_sweeping_unseen", "most_unseen_points")},
    }
    return info, stages, odom_path


def _sim_info(info: dict[str, Any], harness, cfg: RobotConfig, pts: np.ndarray, seed: int,
              world: str | None, base: str, odom_path: np.ndarray) -> dict[str, Any]:
    """Coverage into ``info`` (in simulation also the true path, collisions, falls and the
    obstacles); returns what the path plot draws beyond the odometry."""
    from .mission import coverage

    drawn: dict[str, Any] = {"true_path": None, "obstacles": None,
                             "collisions": np.empty((0, 2)), "falls": np.empty((0, 2))}
    if harness is None:
        info.update(coverage=coverage(pts, odom_path, radius_m=cfg.spacing / 2).share
                    if len(odom_path) else 0.0)
        return drawn
    from .simulation import obstacle_footprints

    true_path = drawn["true_path"] = harness.true_path()[:, :2]
    driven = true_path if len(true_path) else odom_path
    # Coverage as search-and-rescue planning means it: a point of the pattern is searched
    # when the robot passed within half the track spacing (the sweep width is the
    # spacing); the strict figure asks for the robot's own width.
    cov = coverage(pts, driven, radius_m=cfg.spacing / 2)
    info["coverage_strict"] = coverage(pts, driven, radius_m=0.35).share
    info["true_path"] = [[round(float(x), 3), round(float(y), 3)] for x, y in true_path]
    safety = harness.safety()
    hits, falls = safety["collisions"], safety["falls"]
    # the harness's camera, not the config's URL (whose world and seed the run did not use)
    info["camera"] = f"sim://?seed={seed}&world={world}"
    info.update(coverage=cov.share, driven_length_m=cov.driven_length_m, seed=seed,
                collisions=len(hits), falls=len(falls), world=world, base=base,
                physics_steps=safety["physics_steps"], max_tilt_deg=safety["max_tilt_deg"],
                collision_log=[{"t": t, "x": x, "y": y, "kind": k} for t, x, y, k in hits][:20],
                fall_log=[{"t": t, "x": x, "y": y, "what": k} for t, x, y, k in falls][:20])
    err = safety.get("odometry_error")
    if err:  # the base's wheel odometry against the truth: what the decisions stood on
        info.update(odometry_error_max_m=round(err["max_m"], 3),
                    odometry_error_max_deg=round(math.degrees(err["max_rad"]), 1),
                    odometry_error_max_at_s=(err["max_m_t"], err["max_rad_t"]),
                    odometry_error_log=err["samples"])
    obstacles = drawn["obstacles"] = obstacle_footprints(harness.scene)
    on_path = [(o["x"], o["y"]) for o in obstacles if o.get("role") == "on-path"]
    info["coverage_strict_beyond_detours"] = _strict_beyond(pts, driven, on_path)
    if hits:
        drawn["collisions"] = np.array([[x, y] for _, x, y, _ in hits])
    if falls:
        drawn["falls"] = np.array([[x, y] for _, x, y, _ in falls])
    return drawn


def _write_run_report(out: Path, cfg: RobotConfig, info: dict[str, Any],
                      stages: dict[str, list[float]], samples: _ReportSamples, pts: np.ndarray,
                      odom_path: np.ndarray, drawn: dict[str, Any], loop, t0: float,
                      wall0: float) -> dict[str, Any]:
    """``path.png``, the summary with its sample frames, and ``decisions.csv``; returns the
    summary."""
    from .report import plot_path, write_decisions, write_report

    out.mkdir(parents=True, exist_ok=True)
    plot_path(out / "path.png", pts, odom_path, drawn["true_path"], drawn["obstacles"],
              np.asarray(samples.stop_points).reshape(-1, 2), drawn["collisions"],
              title=f"{cfg.mission}: {info.get('coverage', 0):.0%} covered, "
                    f"{info['stops']} stops, {info['detours']} detours", falls=drawn["falls"])
    summary = write_report(out, info, stages, samples.frames[: cfg.report_frames * 3])
    write_decisions(out / "decisions.csv", loop.records, t0, wall0)
    return summary


def _hold_signals() -> None:
    """Ignore SIGINT and SIGTERM (main thread only) until the caller restores its own."""
    if not _main_thread():
        return
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_IGN)


#: Pattern points farther than this from an obstacle on it are outside any detour.
DETOUR_REACH_M = 1.6


def _strict_beyond(pts: np.ndarray, driven: np.ndarray, obstacles_xy, reach_m: float = DETOUR_REACH_M,
                   radius_m: float = 0.35) -> float:
    """Strict coverage (the robot's width) of the pattern outside the detours: a detour that
    rejoins the leg just past its obstacle leaves this at 100 %; one that cuts a corner or
    rejoins far down the leg does not."""
    from .mission import _resample

    samples = _resample(np.asarray(pts, float), 0.05)
    if len(obstacles_xy):
        ob = np.asarray(obstacles_xy, float)
        far = (((samples[:, None, :] - ob[None]) ** 2).sum(axis=2) > reach_m ** 2).all(axis=1)
        samples = samples[far]
    if not len(samples) or len(driven) == 0:
        return 0.0
    dense = _resample(np.asarray(driven, float), 0.05) if len(driven) > 1 else np.asarray(driven, float)
    covered = np.zeros(len(samples), bool)
    for start in range(0, len(dense), 2048):
        chunk = dense[start:start + 2048]
        covered |= (((samples[:, None, :] - chunk[None]) ** 2).sum(axis=2) <= radius_m ** 2).any(axis=1)
    return float(covered.mean())


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _cmd_run(args: argparse.Namespace) -> int:
    overrides = {k: getattr(args, k) for k in ("camera", "link", "model", "mission", "spacing",
                                                 "legs", "speed", "duration", "out", "matcher")}
    cfg = load_config(overrides, os.environ, args.config)  # a ConfigError ends in robot.cli.main
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    live = None
    if args.live:
        from .live import LiveOptions

        live = LiveOptions(port=args.live_port, host=args.live_host or "127.0.0.1",
                           web_port=args.web_port)
    if _main_thread():
        # a signal mask is inherited through fork and exec: a run started with SIGINT or SIGTERM
        # blocked would never see its Ctrl-C (SIG_IGN, e.g. for a background job, is kept)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    prev = signal.signal(signal.SIGTERM, _on_sigterm) if _main_thread() else None
    try:
        summary = run_mission(cfg, seed=args.seed, quiet=args.quiet, record=args.record, live=live,
                              world=args.world, base=args.base)
    except KeyboardInterrupt:  # before the mission started: nothing moved, nothing to report
        print("stereotrav run: interrupted before the mission started", file=sys.stderr)
        return EXIT_SIGINT
    except _Terminate:
        print("stereotrav run: terminated before the mission started", file=sys.stderr)
        return EXIT_SIGTERM
    except OSError as exc:  # a port or file that will not open; typed errors end in robot.cli.main
        print(f"stereotrav run: {exc}", file=sys.stderr)
        return 2
    finally:
        if prev is not None:
            signal.signal(signal.SIGTERM, prev)
    out = Path(cfg.out)
    print(f"run: {summary['result']}; coverage {summary.get('coverage', 0):.1%}, "
          f"{summary['stops']} stops, {summary['detours']} detours, "
          f"{summary.get('collisions', 0)} collisions, {summary.get('falls', 0)} falls, "
          f"{summary.get('wall_fps', summary['fps']):.1f} fps")
    print(f"run: report in {out}/summary.md (path.png, frames/, summary.json, decisions.csv)")
    if summary.get("recording"):
        print(f"run: recording in {summary['recording']} (replay-check it with "
              f"'stereotrav replay-check {summary['recording']}')")
    if summary.get("exit_code"):
        return summary["exit_code"]
    return 0 if summary["result"] in ("completed", "duration reached", "camera stream ended") else 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a search mission (default: the embedded simulation)")
    p.add_argument("--camera", help="camera URL (oak://, v4l2:///dev/videoN, replay://PATH, sim://)")
    p.add_argument("--link", help="base link URL (serial:///dev/ttyUSB0?baud=115200, pty://)")
    p.add_argument("--model", help="ONNX model (default: the shipped models/traversability.onnx)")
    p.add_argument("--mission", help="expanding-square | sector | parallel-track")
    p.add_argument("--spacing", type=float, help="track spacing, metres")
    p.add_argument("--legs", type=int, help="number of legs")
    p.add_argument("--speed", type=float, help="speed along the pattern, m/s")
    p.add_argument("--duration", type=float, help="stop after this many seconds (0 = until done)")
    p.add_argument("--out", help="report folder (default out/run)")
    p.add_argument("--matcher", help="host disparity: kostavelis (default) | scanline | sgbm | bm | device")
    p.add_argument("--config", help="TOML config file (else $STEREOTRAV_CONFIG)")
    p.add_argument("--seed", type=int, default=1, help="simulated world seed (default 1)")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument("--record", metavar="FILE.mcap",
                   help="record the whole run (frames, perception, decisions, link bytes, STATUS)")
    p.add_argument("--live", action="store_true",
                   help="serve the live view (Foxglove WebSocket) and the status page")
    p.add_argument("--live-port", type=int, default=8765, help="Foxglove WebSocket port (default 8765)")
    p.add_argument("--live-host", metavar="ADDR",
                   help="interface the live servers listen on (default 127.0.0.1 only)")
    p.add_argument("--web-port", type=int, default=8080, help="status page port (default 8080)")
    p.add_argument("--world", help="simulated mission world: flat (default), hills, rough, "
                                   "holes, terrain, stairs")
    p.add_argument("--base", choices=("sim", "firmware"), default="sim",
                   help="simulated base: the Python one (default) or the C firmware under simavr")
    p.set_defaults(func=_cmd_run)
