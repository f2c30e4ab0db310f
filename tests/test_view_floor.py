"""The floor a frame saw across its whole view (robot/view_floor.py), for the motion guard:
each bearing sector ends at or before the nearest missing ground in it and no farther than
the floor was seen; on synthetic maps (unit) and on frames rendered beside a hole (slow)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from perception import disparity as fmt
from robot.floor_pose import floor_disparity, mount_frame
from robot.pipeline import VetoParams
from robot.sim.rig import RigConfig
from robot.view_floor import ViewParams, view_floor, with_view_floor


class _Line:
    """A ground line that puts the camera where the rig mounts it."""

    def __init__(self, h, pitch_deg):
        self.pose = (h, math.radians(pitch_deg))

    def __bool__(self):
        return True

    def camera_pose(self, _calibration):
        return self.pose


def _flat_map():
    rig = RigConfig()
    cal = rig.calibration()
    vp = VetoParams(mount_height_m=rig.mount_height, mount_pitch_deg=rig.pitch_deg)
    mount = mount_frame(cal, vp, (rig.height, rig.width))
    g = floor_disparity(mount, rig.height)
    disp = np.where(g[:, None] > 0.5, np.round(g[:, None] * fmt.DPP), fmt.INVALID)
    disp = np.broadcast_to(disp, (rig.height, rig.width)).astype(fmt.DTYPE).copy()
    rows, cols = np.mgrid[0:rig.height, 0:rig.width]
    pf, pl = mount.plane_points(rows.ravel(), cols.ravel())
    return cal, vp, disp, pf.reshape(disp.shape), pl.reshape(disp.shape), _Line(
        rig.mount_height, rig.pitch_deg)


def _truth(pf, pl, mask, p: ViewParams) -> np.ndarray:
    """Per sector, the nearest radial distance of the ground under ``mask`` (inf: none)."""
    r = np.hypot(pf, pl)[mask]
    j = np.floor((np.arctan2(-pl[mask], pf[mask]) + p.half_rad) / (2 * p.half_rad) * p.sectors)
    return np.array([r[j == k].min() if (j == k).any() else np.inf for k in range(p.sectors)])


def test_a_hole_and_an_unseen_patch_beside_the_corridor_end_their_sectors():
    cal, vp, disp, pf, pl, line = _flat_map()
    p = ViewParams()
    hole = (pf >= 0.8) & (pf <= 1.1) & (pl >= 0.4) & (pl <= 0.7)         # right, off the corridor
    blank = (pf >= 0.9) & (pf <= 1.3) & (pl <= -0.35) & (pl >= -0.7)     # left: no disparity
    disp[hole] = (disp[hole] * 0.6).astype(fmt.DTYPE)
    disp[blank] = fmt.INVALID
    lo, ranges = view_floor(disp, line, cal, vp, p)
    assert lo == pytest.approx(0.49 + p.margin_m, abs=0.01)
    th, tb = _truth(pf, pl, hole, p), _truth(pf, pl, blank, p)
    cut = np.isfinite(th) | np.isfinite(tb)
    assert cut[:3].any() and cut[-3:].any(), (th, tb)   # the premise: both beside the corridor
    # at or before them (the unseen patch within the pixels taken, every 2nd: 1.1 cm at 1.1 m)
    assert (ranges <= th).all() and (ranges <= tb + 0.015).all(), (ranges, th, tb)
    # and not the whole sector dropped: the floor before them is vouched for
    assert (ranges[cut] >= np.minimum(th, tb)[cut] - 0.3).all(), (ranges, th, tb)
    assert (ranges[4:8] == p.within_m).all(), ranges    # plain floor ahead: all of its range


def test_no_disparity_no_floor_and_no_ground_line_nothing():
    cal, vp, disp, pf, pl, line = _flat_map()
    lo, ranges = view_floor(np.full_like(disp, fmt.INVALID), line, cal, vp)
    assert (ranges == 0).all(), ranges      # nothing seen: nothing trusted
    assert view_floor(disp, None, cal, vp) is None
    assert view_floor(disp, line, None, vp) is None
    lo, ranges = view_floor(disp, line, cal, vp)
    assert (ranges == ViewParams().within_m).all(), ranges


def test_the_loop_hook_fills_the_output_the_guard_reads():
    from robot.hazard_memory import HazardMemory
    from robot.motion_guard import MotionGuard

    cal, vp, disp, pf, pl, line = _flat_map()
    out = SimpleNamespace(disparity=disp, terrain=SimpleNamespace(ground=line), timings_ms={},
                          sighting=None, negative_clear_m=math.nan)
    assert with_view_floor(out, SimpleNamespace(calibration=cal, veto_params=vp)) is out
    assert out.view_floor is not None and out.timings_ms["view_floor"] > 0
    guard = MotionGuard(HazardMemory(), None)
    guard.update((0.0, 0.0, 0.0), out)
    assert len(guard.view) == 1 and guard.view[0][3] == out.view_floor[0]
    bare = SimpleNamespace(disparity=disp, terrain=SimpleNamespace(ground=line))
    assert not hasattr(with_view_floor(bare, SimpleNamespace()), "view_floor")


@pytest.mark.slow
@pytest.mark.parametrize("ahead, right", [(1.0, 0.35), (0.6, 0.1), (1.2, -0.9)])
def test_rendered_beside_a_hole_its_sectors_end_before_its_near_edge(ahead, right):
    """Seed 21's hole alone on flat ground (no ridge, patch or obstacle), the wheeled robot's
    robot ``ahead`` m short of its near edge and facing along it at y = -``right`` (the hole
    spans y 0 .. 0.48 m: on the robot's right for 0.35 and 0.1, on its left for -0.9), driving:
    the sectors holding the hole end at or before its near edge in them (the scene's ground
    truth), those two sectors and more away from it reach the view's whole
    1.5 m. Without ``spread_m`` the first pose's third sector ran 0.10 m into the hole (the
    matcher carries the floor's disparity into the hole's side along the image rows)."""
    from dataclasses import replace

    from perception.camera import Frame
    from robot.config import RobotConfig
    from robot.mission import pattern_from_config
    from robot.sim.body import Pose2D
    from robot.sim.world import SimWorld
    from robot.simulation import world_scene_for
    from tests.test_robot_terrain import _wheeled_robot_pipeline

    scene = world_scene_for("terrain", 21, pattern_from_config(RobotConfig(spacing=1.2, legs=4)))
    hole = next(h for h in scene.holes if h.kind == "hole")
    scene = replace(scene, obstacles=(), hills=(), patches=(), holes=(hole,))
    body, rig, pipe = _wheeled_robot_pipeline()
    mount = mount_frame(pipe.calibration, pipe.veto_params, (rig.height, rig.width))
    p = ViewParams()
    gx, gy = np.meshgrid(np.linspace(hole.x0, hole.x1, 150), np.linspace(hole.y0, hole.y1, 150))
    rows = []
    with SimWorld(scene, rig, robot=body, rng=21,
                  start=Pose2D(hole.x1 + ahead, -right, math.pi)) as w:
        w.step(0.3, 0.0, 0.0)
        for i in range(3):
            r = w.render_stereo()
            out = pipe.process(Frame(r.left, r.right, i, 0.0, 0.0), fuse=False)
            lo, ranges = view_floor(out.disparity, out.terrain.ground, pipe.calibration,
                                    pipe.veto_params, p)
            q = w.pose()
            c, s = math.cos(q.yaw), math.sin(q.yaw)
            dx = gx.ravel() - (q.x + rig.mount_x * c)
            dy = gy.ravel() - (q.y + rig.mount_x * s)
            f, right_m = c * dx + s * dy, s * dx - c * dy
            truth = _truth(f, right_m, np.ones(f.shape, bool), p)
            rows.append((i, np.round(ranges, 2), np.round(truth, 2)))
            assert (ranges <= truth + 0.005).all(), rows
            hit = np.flatnonzero(np.isfinite(truth))
            far = np.array([np.abs(hit - k).min() > 2 for k in range(p.sectors)])
            assert len(hit) and far.any(), rows
            # the floor is seen to the view's end, but for the reference image's first
            # columns, which the matcher cannot match (no disparity: not seen): the leftmost
            # sector ends where they begin in it
            d = out.disparity
            c0 = int(np.argmax((d[d.shape[0] // 2:] > 0).mean(axis=0) > 0.5))
            rr, cc = np.nonzero(d[:, :c0] <= 0)
            bf, bl = mount.plane_points(rr, cc)
            bj = np.floor((np.arctan2(-bl, bf) + p.half_rad) / (2 * p.half_rad) * p.sectors)
            rb = float(np.hypot(bf, bl)[(bj == p.sectors - 1) & (bf >= lo)].min(initial=9.0))
            rows[-1] += (c0, round(rb, 3))
            assert (ranges[far][:-1] == p.within_m).all(), rows
            if far[-1]:   # the columns partly matched at that border are partly not seen
                # (from the rig's centre, 3.75 cm right of the left camera, they may lie
                # beyond the leftmost sector within the view's range: then it is all seen)
                assert min(rb, p.within_m) - 0.15 <= ranges[-1] <= rb + 0.01, rows
            w.step(0.1, 0.3, 0.0)
