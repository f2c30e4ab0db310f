"""``stereotrav bench sim``: cost of one dataset scene and of the closed loop's robot against the
bare PyBullet render floor.

Baseline: rendering the stereo pair of an empty flat world (what any PyBullet rig pays).
Measured: a full dataset scene (draw, build, ray-cast label, render, ground truth, PNG encode);
per physics step of the wheeled robot (its motors, contacts, odometry and the per-step fall and
collision checks) on flat ground and on a mission world's terrain mesh; and per rendered frame
of the robot's rig in that mission world. All in the same run, medians, on this machine; the
ratios are the figures to compare across runs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Sequence

import cv2
from perception.tools.machine import cpu_model as _cpu_model


def bench_sim(argv: Sequence[str]) -> int:
    from ..sim.dataset import DatasetConfig, make_sample
    from ..sim.rig import RigConfig
    from ..sim.scene import SceneSpec
    from ..sim.world import SimWorld

    ap = argparse.ArgumentParser(prog="stereotrav bench sim")
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=400)
    ap.add_argument("--world", default="terrain", help="mission world for the robot figures")
    args = ap.parse_args(list(argv))
    rig = RigConfig(width=args.width, height=args.height, noise_sigma=1.0)
    base, full = [], []
    with SimWorld(SceneSpec(setting="outdoor", ground="grass"), rig) as w:
        w.render_stereo()
        for _ in range(max(3, args.scenes // 2)):
            t = time.perf_counter()
            w.render_stereo()
            base.append(time.perf_counter() - t)
    cfg = DatasetConfig(scenes=args.scenes, seed=0, rig=rig)
    for i in range(args.scenes):
        t = time.perf_counter()
        s = make_sample(cfg, i)
        for img in (s.render.left, s.render.right, s.render.color, s.render.mask):
            cv2.imencode(".png", img)
        full.append(time.perf_counter() - t)
    b, f = statistics.median(base), statistics.median(full)
    robot = _robot_costs(args.world, rig)
    print(f"machine: {_cpu_model()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f} "
          "(shared machine: compare ratios)")
    print(f"baseline empty-world stereo render {args.width}x{args.height}: {b * 1000:.0f} ms (median)")
    print(f"dataset scene (build+label+render+GT+PNG): {f * 1000:.0f} ms (median of {len(full)})")
    print(f"ratio scene / bare render: {f / b:.2f}")
    print(f"400 scenes on 2 workers at this load: about {400 * f / 2:.0f} s")
    step_flat, step_world, frame_world = robot
    print(f"wheeled robot, per physics step (1/240 s, flat ground): {step_flat * 1e3:.3f} ms")
    print(f"wheeled robot, per physics step ({args.world} world terrain mesh): {step_world * 1e3:.3f} ms"
          f" ({step_world / b * 100:.2f} % of a bare render)")
    print(f"robot's rig, per rendered stereo frame in the {args.world} world: {frame_world * 1e3:.0f} ms"
          f" (ratio to bare render {frame_world / b:.2f})")
    print(f"one closed-loop frame period (0.1 s = 24 physics steps + 1 render): about "
          f"{(24 * step_world + frame_world) * 1e3:.0f} ms of simulator time")
    return 0


def _robot_costs(world: str, rig) -> tuple[float, float, float]:
    """Median seconds per physics step (flat, mission world) and per rendered frame."""
    from firmware_link.patterns import PatternKind, SearchPattern

    from ..simulation import world_scene_for
    from ..sim.body import BodyConfig
    from ..sim.scene import SceneSpec
    from ..sim.world import SimWorld

    pattern = SearchPattern(PatternKind.EXPANDING_SQUARE, 1.2, 4, 0.3, 0.0)
    out = []
    for scene in (SceneSpec(setting="outdoor", ground="grass"), world_scene_for(world, 11, pattern)):
        with SimWorld(scene, rig.with_(mount_x=0.2), robot=BodyConfig(), rng=0) as w:
            w.step(0.25, 0.0, 0.0)
            steps, frames = [], []
            for k in range(6):
                t = time.perf_counter()
                w.step(0.25, 0.4, 0.3 if k % 2 else -0.3)  # 60 physics steps
                steps.append((time.perf_counter() - t) / 60)
                if scene.holes or scene.hills or scene.patches:
                    t = time.perf_counter()
                    w.render_stereo()
                    frames.append(time.perf_counter() - t)
            out.append(statistics.median(steps))
            if frames:
                out.append(statistics.median(frames))
    return out[0], out[1], out[2]
