"""How ``state.json`` was made (not run by the tests): seed 21's closed loop on main 6eec817
(``decisions.csv`` of a ``run_mission(RobotConfig(spacing=1.2, legs=4, speed=0.3), seed=21,
world="terrain")`` run) reconstructed at 27.9 s. The run's odometry poses of steps 40-279 are
rendered (shifted +0.02 m in y: the odometry-to-true offset the stored true path shows there)
and run through the pipeline, its hazard memory on the odometry; the motion guard's floor and
view and the decider's track are fed as the loop feeds them. Then the cells within 1.3 m of
(0.45, -0.16), that state and the run's own odometry of steps 280-375 (28.0-37.5 s) are written.

    PYTHONPATH=. python tests/data/seed21-stall/reconstruct.py RUN_DIR OUT.json
"""
import csv, json, math, sys, time

import numpy as np

from models.runtime import TraversabilityClassifier
from perception.camera import Frame
from perception.terrain import DEFAULT_SPEC
import robot.pipeline as rp
from robot.config import RobotConfig, shipped_model_path
from robot.mission import pattern_from_config
from robot.motion_guard import MotionGuard
from robot.sim.body import BodyConfig, Pose2D
from robot.sim.rig import RigConfig
from robot.sim.world import SimWorld
from robot.simulation import world_scene_for
from robot.sweep import SweepMemory
from robot.view_floor import with_view_floor

FIRST, LAST, OFF = 40, 279, (0.0, 0.02)
P = (0.45, -0.16)


def main():
    rows = list(csv.DictReader(open(sys.argv[1] + "/decisions.csv")))
    cfg = RobotConfig(spacing=1.2, legs=4, speed=0.3)
    scene = world_scene_for("terrain", 21, pattern_from_config(cfg))
    rig = RigConfig().with_(mount_x=BodyConfig().length / 2)
    world = SimWorld(scene, rig, rng=21)
    clf = TraversabilityClassifier.load(shipped_model_path(), expected_spec=DEFAULT_SPEC)
    vp = rp.VetoParams(mount_height_m=rig.mount_height, mount_pitch_deg=rig.pitch_deg)
    pipe = rp.PerceptionPipeline(rig.calibration(), clf, DEFAULT_SPEC, vetoes=vp)
    track = SweepMemory()
    guard = MotionGuard(pipe.memory, track)
    for r in rows[FIRST - 1:LAST]:
        t = float(r["t"])
        x, y, th = float(r["odom_x"]), float(r["odom_y"]), float(r["odom_heading"])
        rr = world.render_stereo(world.camera_pose(Pose2D(x + OFF[0], y + OFF[1], th)))
        fr = Frame(left=rr.left, right=rr.right, seq=int(r["seq"]), device_time=t, host_time=0.0,
                   color=rr.color)
        out = pipe.process(fr, fuse=True)
        pipe.remember(out, (x, y, th), t, None)
        guard.update((x, y, th), with_view_floor(out, pipe))
        track.add(x, y, th, None)
    mem = pipe.memory
    cells = sorted(k for k in mem._cells
                   if math.hypot((k[0] + .5) * .05 - P[0], (k[1] + .5) * .05 - P[1]) <= 1.3)
    stamp = {k: tuple(round(v, 5) for v in mem._cells[k]) for k in cells}
    stamps = sorted(set(stamp.values()))
    out = dict(
        memory=dict(moving_s=mem.moving_s, path_m=mem.path_m, turned_rad=mem.turned_rad,
                    pose=list(mem._pose), t=mem._t),
        stamps=[list(s) for s in stamps],
        cells=[[k[0], k[1], stamps.index(stamp[k])] for k in cells],
        track=[[round(v, 4) for v in p] for p in track.poses],
        floor=[[round(float(v), 4) for v in f] for f in guard.floor],
        # views with nothing trusted (every range 0) make nothing known: left out
        view=[[round(float(v), 4) for v in e[:4]] + [[round(float(r), 3) for r in e[4]]]
              for e in guard.view if e[4].max() > 0],
        stand=[[float(r["t"]), float(r["odom_x"]), float(r["odom_y"]), float(r["odom_heading"])]
               for r in rows[LAST:375]])
    open(sys.argv[2], "w").write(json.dumps(out, separators=(",", ":")))


if __name__ == "__main__":
    main()
