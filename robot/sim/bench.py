"""``stereotrav bench sim``: cost of one dataset scene against the bare PyBullet render floor.

Baseline: rendering the stereo pair of an empty flat world (what any PyBullet rig pays).
Measured: a full dataset scene (draw, build, ray-cast label, render, ground truth, PNG encode).
Both in the same run, medians, on this machine; the ratio is the figure to compare across runs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Sequence

import cv2
from perception.bench import cpu_model as _cpu_model


def bench_sim(argv: Sequence[str]) -> int:
    from .dataset import DatasetConfig, make_sample
    from .rig import RigConfig
    from .scene import SceneSpec
    from .world import SimWorld

    ap = argparse.ArgumentParser(prog="stereotrav bench sim")
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=400)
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
    print(f"machine: {_cpu_model()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    print(f"baseline empty-world stereo render {args.width}x{args.height}: {b * 1000:.0f} ms (median)")
    print(f"dataset scene (build+label+render+GT+PNG): {f * 1000:.0f} ms (median of {len(full)})")
    print(f"ratio scene / bare render: {f / b:.2f}")
    print(f"400 scenes on 2 workers at this load: about {400 * f / 2:.0f} s")
    return 0
