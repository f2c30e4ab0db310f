"""``stereotrav bench loop``: end-to-end frames per second of the on-board loop's host work at
640x400 on one thread, per stage, with the host matcher and with device-style disparity.

Frames are rendered once in the simulated world and replayed from memory, so the figure is
the loop's own cost (perception, classifier, fusion, decision), not the renderer's. The
device-style run attaches a precomputed disparity to every frame, as an OAK-D with
``disparity=device`` does, and so skips the host matcher.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np


def _frames(n: int):
    from perception.camera.base import Frame
    from robot.sim.body import Pose2D
    from robot.sim.rig import RigConfig
    from robot.sim.worlds import world_scene
    from robot.sim.world import SimWorld

    rig = RigConfig()
    frames = []
    with SimWorld(world_scene(3, "outdoor"), rig, robot=False) as world:
        for i in range(n):
            r = world.render_stereo(world.camera_pose(Pose2D(0.25 * i, 0.1 * i, 0.15 * i)))
            frames.append(Frame(left=r.left, right=r.right, seq=i, device_time=0.0,
                                host_time=0.0, color=r.color))
        calib = rig.calibration()
    return frames, calib


def bench_loop(argv: list[str] | None = None) -> int:
    from dataclasses import replace

    from models.runtime import TraversabilityClassifier
    from perception.tools.machine import machine_description
    from perception.terrain import DEFAULT_SPEC
    from robot.decision import Inputs, StopGoDecider
    from robot.pipeline import PerceptionPipeline
    from robot.config import shipped_model_path

    ap = argparse.ArgumentParser(prog="stereotrav bench loop")
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--model", default=str(shipped_model_path()))
    args = ap.parse_args(argv or [])
    cv2.setNumThreads(1)
    frames, calib = _frames(args.frames)
    clf = TraversabilityClassifier.load(args.model, expected_spec=DEFAULT_SPEC)
    host = PerceptionPipeline(calib, clf, DEFAULT_SPEC)
    device_frames = [replace(f, disparity=host.matcher.match(f.left, f.right)) for f in frames]
    print(f"machine: {machine_description()}")
    print(f"loop host work at {frames[0].size[0]}x{frames[0].size[1]}, "
          f"{DEFAULT_SPEC.disparity_range} disparities, 1 thread, {len(frames)} frames x {args.repeats}")
    fuse_every = 5
    print(f"  (the fused map is computed on every {fuse_every}th frame while driving, as in the loop)")
    for name, fs in (("host matcher", frames), ("device disparity", device_frames)):
        pipe = PerceptionPipeline(calib, clf, DEFAULT_SPEC)
        decider = StopGoDecider()
        per_stage: dict[str, list[float]] = {}
        totals = []
        pipe.process(fs[0])
        for rep in range(args.repeats):
            for i, f in enumerate(fs):
                t0 = time.perf_counter()
                out = pipe.process(f, fuse=(rep * len(fs) + i) % fuse_every == 0)
                t1 = time.perf_counter()
                steer = out.fusion.steering if out.fusion is not None else None
                decider.step(Inputs(now=rep * 10 + i * 0.1, healthy=True, odometry_xy=(0.0, 0.0),
                                    odometry_heading=0.0,
                                    traversable=out.traversable,
                                    best_heading_rad=steer.best_heading_rad if steer else None))
                t2 = time.perf_counter()
                totals.append(t2 - t0)
                for k, v in out.timings_ms.items():
                    per_stage.setdefault(k, []).append(v)
                per_stage.setdefault("decision", []).append((t2 - t1) * 1e3)
        med = float(np.median(totals))
        goal = 15 if name == "host matcher" else 100
        print(f"  {name:16s} {1 / med:6.1f} Hz end to end (median {med * 1e3:.1f} ms/frame; "
              f"goal >= {goal} Hz)")
        for k in sorted(per_stage, key=lambda k: -np.median(per_stage[k])):
            if k == "perception":
                continue
            print(f"      {k:12s} {np.median(per_stage[k]):7.2f} ms")
    return 0
