"""``stereotrav bench soak``: the whole robot loop for many frames against the simulated base on
a real pty, watching for leaks and slow-downs: resident memory, open file descriptors and the
step latency (p50/p99) of the first thousand frames against the last thousand.

The p99 goal (the last thousand within 20 % of the first) is judged on each step's CPU time in
the loop's own thread (``time.thread_time``): what the step costs, whatever else the machine
runs. Wall-clock latency is printed beside it, but on a shared machine it follows the load
average of each window (ratios 0.87-7.05 were seen with the CPU ratio flat at ~1.0).

Frames are rendered once and replayed from memory as fast as the loop takes them, with
device-style disparity attached (as an OAK-D with ``disparity=device`` delivers), so a long soak
is quick and measures the loop, the link and the base, not the renderer.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def bench_soak(argv: list[str] | None = None) -> int:
    """The steps: render the frames once, run the loop on them for ``--frames`` steps sampling
    memory and descriptors, print the first window against the last."""
    import cv2

    ap = argparse.ArgumentParser(prog="stereotrav bench soak")
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--window", type=int, default=1000, help="frames compared at start and end")
    args = ap.parse_args(argv or [])
    if args.frames < 2 * args.window:
        ap.error("--frames must be at least twice --window")
    cv2.setNumThreads(1)
    camera, pipe = _memory_camera()
    load0 = os.getloadavg()[0]
    loop, lat, cpu, rss, fds, wall = _soak(camera, pipe, args.frames, args.window)
    met = _report(loop, lat, cpu, rss, fds, wall, args.frames, args.window, load0)
    return 0 if met else 1


def _memory_camera():
    """``(camera, pipeline)``: eight rendered frames with device-style disparity attached,
    replayed from memory with fresh seq and host times, and the pipeline that matched them."""
    from models.runtime import TraversabilityClassifier
    from perception.camera.base import CameraInfo, StereoSource, now
    from perception.terrain import DEFAULT_SPEC

    from ..pipeline import PerceptionPipeline
    from ..config import shipped_model_path
    from .loop_bench import _frames

    frames, calib = _frames(8)
    clf = TraversabilityClassifier.load(shipped_model_path(), expected_spec=DEFAULT_SPEC)
    pipe = PerceptionPipeline(calib, clf, DEFAULT_SPEC)
    frames = [dataclasses.replace(f, disparity=pipe.matcher.match(f.left, f.right)) for f in frames]

    class Replay(StereoSource):
        def __init__(self) -> None:
            super().__init__()
            self.n = 0

        @property
        def camera_info(self):
            return CameraInfo(url="soak://", backend="memory", calibration=calib, fps=30.0,
                              has_color=True, has_device_disparity=True)

        def _read_internal(self, timeout):
            f = frames[self.n % len(frames)]
            self.n += 1
            return dataclasses.replace(f, seq=self.n, host_time=now())

    return Replay(), pipe


def _soak(camera, pipe, n_frames: int, window: int):
    """Run the loop against the simulated base on a pty for ``n_frames`` steps; ``(loop, step
    latencies, step CPU times, RSS samples, fd samples, wall seconds)``, a sample every 100
    steps. The CPU times are ``{"thread": ..., "process": ...}``: the loop's own thread (what
    a step costs whatever else the machine runs: the judged figure) and the whole process (the
    simulated base's and the link reader's threads too, whose share grows with a step's wall
    time); the latency adds the time other processes held the cores."""
    from firmware_link import open_link

    from ..config import RobotConfig
    from ..loop import RobotLoop
    from ..mission import pattern_from_config

    link = open_link("pty://")
    # rearm "healthy": a niced soak on a loaded machine can be starved past the deadman; left
    # in FAILSAFE the loop would spend the rest stopped (fusing every frame: twice the CPU per
    # step), and the last window would measure another mode, not a slow-down. Every FAILSAFE
    # is still counted and printed.
    cfg = RobotConfig(spacing=2.0, legs=64, blocked_timeout=1000.0, deadman_ms=2000,
                      rearm="healthy", rearm_after_s=1.0)
    loop = RobotLoop(camera, link, pipe, cfg)
    lat: list[float] = []
    cpu: dict[str, list[float]] = {"thread": [], "process": []}
    modes: list[str] = []
    rss: list[float] = []
    fds: list[int] = []
    t_start = time.monotonic()
    try:
        loop.start(pattern_from_config(cfg))
        for i in range(n_frames):
            a, c, t = time.perf_counter(), time.process_time(), time.thread_time()
            loop.step()
            lat.append(time.perf_counter() - a)
            cpu["thread"].append(time.thread_time() - t)
            cpu["process"].append(time.process_time() - c)
            modes.append(loop.decider.mode.value)
            if i % 100 == 99:
                rss.append(_rss_mb())
                fds.append(_fds())
            if len(loop.records) > 2 * window:
                del loop.records[: window]  # the report keeps them; a soak must not
    finally:
        loop.safe_stop()
        link.close()
    loop.modes = modes
    return loop, lat, cpu, rss, fds, time.monotonic() - t_start


#: the soak's goals: memory growth (MB), p99 of the step's CPU time, last window / first
SOAK_RSS_GROWTH_MB, SOAK_P99_RATIO = 20.0, 1.20


def _report(loop, lat: list[float], cpu: dict[str, list[float]], rss: list[float],
            fds: list[int], wall: float, n_frames: int, window: int,
            load0: float = float("nan")) -> bool:
    """The first ``window`` steps against the last: memory, descriptors, latency; prints the
    verdict and returns whether every goal is met."""
    w = window
    first, last = np.asarray(lat[:w]) * 1e3, np.asarray(lat[-w:]) * 1e3
    k = max(1, w // 100)  # samples per window
    rss_growth = float(np.median(rss[-k:]) - np.median(rss[k:2 * k])) if len(rss) >= 3 * k else float("nan")
    fd_growth = int(max(fds[-k:]) - max(fds[:k]))
    p50a, p99a, p50b, p99b = (float(np.percentile(first, 50)), float(np.percentile(first, 99)),
                              float(np.percentile(last, 50)), float(np.percentile(last, 99)))
    print(f"soak: {n_frames} loop steps in {wall:.0f} s ({n_frames / wall:.1f} steps/s), "
          f"load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end "
          f"(machine shared)")
    print(f"  resident memory: {rss[0]:.1f} MB after 100 steps, {rss[-1]:.1f} MB at the end; "
          f"growth after the first {w} steps {rss_growth:+.1f} MB (goal < 20 MB)")
    print(f"  open file descriptors: {fds[0]} -> {fds[-1]} (growth {fd_growth:+d}; goal 0)")
    print(f"  step latency first {w}: p50 {p50a:.1f} ms, p99 {p99a:.1f} ms; last {w}: "
          f"p50 {p50b:.1f} ms, p99 {p99b:.1f} ms; p99 ratio last/first {p99b / p99a:.2f} "
          f"(wall clock: follows the machine's load, not judged)")
    ratios = {}
    for kind, what in (("process", "whole process, all its threads"),
                       ("thread", "the loop's thread: judged")):
        ca, cb = np.asarray(cpu[kind][:w]) * 1e3, np.asarray(cpu[kind][-w:]) * 1e3
        c99a, c99b = float(np.percentile(ca, 99)), float(np.percentile(cb, 99))
        ratios[kind] = c99b / c99a
        print(f"  step CPU time ({what}): first {w}: p50 {np.percentile(ca, 50):.1f} ms, "
              f"p99 {c99a:.1f} ms; last {w}: p50 {np.percentile(cb, 50):.1f} ms, "
              f"p99 {c99b:.1f} ms; p99 ratio {ratios[kind]:.2f}")
    modes = getattr(loop, "modes", [])
    if modes:
        def share(ms):
            return sum(m == "searching" for m in ms) / max(len(ms), 1) * 100

        print(f"  steps with the base searching (fusing every fuse_every-th frame, the rest fuse "
              f"each): first {w} {share(modes[:w]):.0f} %, last {w} {share(modes[-w:]):.0f} %")
    print(f"  link errors {loop.link_errors}, FAILSAFE events {len(loop.failsafe_events)}, "
          f"stops {loop.decider.stops}")
    goals = {"memory growth < 20 MB": None if np.isnan(rss_growth) else rss_growth < SOAK_RSS_GROWTH_MB,
             "no descriptor growth": fd_growth <= 0,
             "step CPU p99 last/first <= 1.20": ratios["thread"] <= SOAK_P99_RATIO}
    verdict = {None: "not judged (run too short)", True: "met", False: "MISSED"}
    print("  goals: " + "; ".join(f"{k}: {verdict[ok]}" for k, ok in goals.items()))
    return all(ok is not False for ok in goals.values())
