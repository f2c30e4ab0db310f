"""Fixtures for the robot tests: a replay folder rendered in the simulated world as the robot
approaches a box, so each frame's true distance to the obstacle is known."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2

APPROACH_BOX_X = 2.4  # m, near face of the box ahead of the start pose


def render_approach(folder: Path, distances=(2.2, 2.1, 2.0, 1.9, 1.8, 1.7, 0.34, 0.32, 0.3, 0.3)) -> list[float]:
    """Frames at the given camera-to-box distances (m) as ``NNN_left/right/color.png`` plus
    ``calibration.json``; returns the distances in frame order."""
    from robot.sim.rig import RigConfig
    from robot.sim.scene import ObstacleSpec, SceneSpec
    from robot.sim.body import Pose2D
    from robot.sim.world import SimWorld

    box = ObstacleSpec("box", APPROACH_BOX_X + 0.2, 0.0, 0.0, (0.4, 0.6, 0.5), texture="cardboard")
    scene = SceneSpec(setting="outdoor", ground="grass", obstacles=(box,))
    folder.mkdir(parents=True, exist_ok=True)
    rig = RigConfig()
    with SimWorld(scene, rig, robot=False) as world:
        for i, dist in enumerate(distances):
            x = APPROACH_BOX_X - dist - rig.mount_x
            r = world.render_stereo(world.camera_pose(Pose2D(x, 0.0, 0.0)))
            cv2.imwrite(str(folder / f"{i:03d}_left.png"), r.left)
            cv2.imwrite(str(folder / f"{i:03d}_right.png"), r.right)
            cv2.imwrite(str(folder / f"{i:03d}_color.png"), r.color)
        (folder / "calibration.json").write_text(json.dumps(rig.calibration().to_dict()))
    return list(distances)


def start_replay_host(approach: Path, port_path: str, out: Path, deadman_ms: int) -> subprocess.Popen:
    """``stereotrav run`` as its own process: the approach folder replayed in a loop, against a
    base on ``port_path``, with ``deadman_ms`` for the host to write with SET_PARAM."""
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]),
               STEREOTRAV_DEADMAN_MS=str(deadman_ms))
    return subprocess.Popen(
        [sys.executable, "-m", "robot.cli", "run", "--camera", f"replay://{approach}?loop=1",
         "--link", f"serial://{port_path}", "--spacing", "1.0", "--legs", "4",
         "--out", str(out), "--quiet"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
