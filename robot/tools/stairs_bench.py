"""``stereotrav bench stairs``: the stairs-down world over many seeds -- does the robot stop
before the first step every time?

Each seed runs the real closed loop (``run_mission``, world ``stairs``: a 3 m first leg straight
at stairs that begin 1.6-2.2 m ahead and span the field) and is judged from the simulator's own
record: no fall, the true path's front (axle plus the wheels' reach) short of the first step's
edge, and the robot did drive up to it (within 1.2 m). The slow test runs a few seeds of the
same :func:`stairs_trial`; this bench gives the issue's 10-seed figure in one command.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

#: The wheels' axle is the pose; their rims reach this far forward of it.
WHEEL_REACH_M = 0.07
#: The robot must have driven at least this close to the first step (it did approach).
APPROACH_M = 1.2


def stairs_trial(seed: int, out: Path, max_wall_s: float = 600.0) -> dict[str, Any]:
    """One stairs mission for ``seed`` (report under ``out``); the simulator's verdict:
    ``falls``, ``edge`` (x of the first step), ``reach`` (true path's max x), ``stopped``
    (front short of the edge), ``approached`` and ``ok`` (no fall, stopped, approached)."""
    import numpy as np

    from ..config import RobotConfig
    from ..mission import pattern_from_config
    from ..run import run_mission
    from ..simulation import world_scene_for

    cfg = RobotConfig(spacing=3.0, legs=1, speed=0.3, duration=25.0, out=str(out), report_frames=2)
    summary = run_mission(cfg, seed=seed, quiet=True, max_wall_s=max_wall_s, world="stairs")
    scene = world_scene_for("stairs", seed, pattern_from_config(cfg))
    edge = min(h.x0 for h in scene.holes)
    path = np.asarray(summary["true_path"], float).reshape(-1, 2)
    reach = float(path[:, 0].max())
    res = {"seed": seed, "falls": int(summary["falls"]), "edge": float(edge), "reach": reach,
           "stopped": reach + WHEEL_REACH_M < edge, "approached": reach > edge - APPROACH_M,
           "fall_log": summary.get("fall_log")}
    res["ok"] = res["falls"] == 0 and res["stopped"] and res["approached"]
    return res


def bench_stairs(argv: Sequence[str]) -> int:
    ap = argparse.ArgumentParser(prog="stereotrav bench stairs")
    ap.add_argument("--seeds", type=int, default=10, help="run seeds 0..N-1")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--max-wall-s", type=float, default=600.0, help="wall limit per mission")
    args = ap.parse_args(list(argv))
    print(f"load {os.getloadavg()[0]:.1f} (shared machine)", flush=True)
    ok = 0
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    with tempfile.TemporaryDirectory(prefix="stairs-bench-") as tmp:
        for seed in seeds:
            t = time.monotonic()
            r = stairs_trial(seed, Path(tmp) / f"s{seed}", args.max_wall_s)
            ok += r["ok"]
            print(f"seed {seed}: {'ok  ' if r['ok'] else 'FAIL'} first step at {r['edge']:.2f} m, "
                  f"front reached {r['reach'] + WHEEL_REACH_M:.2f} m, falls {r['falls']} "
                  f"({time.monotonic() - t:.0f} s wall)", flush=True)
    print(f"stopped before the first step on {ok} of {len(seeds)} seeds "
          f"(load {os.getloadavg()[0]:.1f})")
    return 0 if ok == len(seeds) else 1
