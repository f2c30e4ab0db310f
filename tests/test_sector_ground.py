"""The per-sector local ground fit (robot/sector_ground.py) behind robot/view_floor.py: on
ground rising ahead at a drivable slope the sectors are vouched for where the robot's floor
plane calls the slope standing; a drop's lower floor, a hole and a box are never followed.
Synthetic disparity maps ray-cast from a height profile; rendered seed-21 frames (slow)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception import disparity as fmt
from robot.floor_pose import mount_frame
from robot.pipeline import VetoParams
from robot.sim.rig import RigConfig
from robot.view_floor import ViewParams, view_floor


class _Line:
    def __init__(self, h, pitch_rad):
        self.pose = (h, pitch_rad)

    def __bool__(self):
        return True

    def camera_pose(self, _calibration):
        return self.pose


def _cast(height_at, line_pitch_deg=None):
    """A disparity map of ground whose height above the robot's floor is ``height_at(forward,
    lateral)`` (m, the mount frame: forward from the point below the camera, lateral + right),
    ray-marched from the rig's camera; the ground line fitted at ``line_pitch_deg`` (None: the
    mounting's). Returns ``cal, vp, disp, line``."""
    rig = RigConfig()
    cal = rig.calibration()
    vp = VetoParams(mount_height_m=rig.mount_height, mount_pitch_deg=rig.pitch_deg)
    mount = mount_frame(cal, vp, (rig.height, rig.width))
    rows, cols = np.mgrid[0:rig.height, 0:rig.width]
    ry, rx = (rows - cal.cy) / cal.f, (cols - cal.cx) / cal.f
    cp, sp = math.cos(mount.pitch_rad), math.sin(mount.pitch_rad)
    fwd_dir, down_dir = cp - ry * sp, sp + ry * cp
    hit = np.full(ry.shape, np.inf)
    prev = None
    dz = 0.01
    for z in np.arange(0.2, 4.0, dz):   # camera depth
        above = mount.height_m - z * down_dir - height_at(z * fwd_dir,
                                                          z * rx + mount.camera_lateral_m)
        if prev is not None:
            new = np.isinf(hit) & (above <= 0) & (prev > 0)
            hit[new] = z - dz * above[new] / (above[new] - prev[new])
        prev = above
    d = cal.f * cal.baseline / hit - cal.doffs
    disp = np.where(np.isfinite(hit) & (d > 0.5), np.round(d * fmt.DPP), fmt.INVALID)
    pitch = mount.pitch_rad if line_pitch_deg is None else math.radians(line_pitch_deg)
    return cal, vp, disp.astype(fmt.DTYPE), _Line(mount.height_m, pitch)


def _slope(deg, start):
    t = math.tan(math.radians(deg))
    return lambda f, lat: np.where(f > start, (f - start) * t, 0.0)


def test_flat_ground_both_measures_vouch_for_the_whole_view():
    cal, vp, disp, line = _cast(lambda f, lat: np.zeros_like(f))
    lo, plane = view_floor(disp, line, cal, vp, ViewParams(local_fit=False))
    lo2, local = view_floor(disp, line, cal, vp)
    assert lo2 == lo
    # the leftmost/rightmost sectors end where the image does; the same for both
    assert np.allclose(local, plane, atol=0.051), (local, plane)
    assert (local[2:10] == ViewParams().within_m).all(), local


@pytest.mark.parametrize("deg", [8.0, 12.0])
def test_ground_rising_ahead_at_a_drivable_slope_is_vouched_for(deg):
    # the ridge's flank: the ground rises from 0.45 m ahead; against the robot's plane it
    # stands 6 cm up by ~0.8 m (8 deg) and every sector is cut there
    cal, vp, disp, line = _cast(_slope(deg, 0.45))
    lo, plane = view_floor(disp, line, cal, vp, ViewParams(local_fit=False))
    _, local = view_floor(disp, line, cal, vp)
    stands = 0.45 + vp.min_height_m / math.tan(math.radians(deg))
    assert (plane[2:10] <= stands + 0.1).all(), plane     # the premise: the plane stops there
    assert (local[2:10] >= min(1.2, stands + 0.4)).all(), (local, plane)


def test_a_slope_steeper_than_drivable_and_a_box_still_end_their_sectors():
    # 30 deg up from 0.7 m: more than the 15 deg the fit follows: it stands (6 cm over the
    # followed ground 0.19 m on), as on the plane
    p = ViewParams()
    cal, vp, disp, line = _cast(_slope(30.0, 0.7))
    _, local = view_floor(disp, line, cal, vp)
    mid = np.abs(np.linspace(-p.half_rad, p.half_rad, p.sectors + 1))
    inner = np.minimum(mid[:-1], mid[1:])
    assert (local * np.cos(inner) <= 0.7 + 0.06 / (math.tan(math.radians(30)) - math.tan(
        math.radians(p.max_slope_deg))) + 0.01).all(), local
    # a 0.2 m box 0.9-1.1 m ahead, 0.2 m wide, right of the heading, on the 8-deg slope
    base = _slope(8.0, 0.45)
    box = lambda f, lat: base(f, lat) + np.where((f > 0.9) & (f < 1.1) & (lat > 0.05) &
                                                 (lat < 0.25), 0.2, 0.0)
    cal, vp, disp, line = _cast(box)
    _, local = view_floor(disp, line, cal, vp)
    b = np.arctan2(-np.array([0.05, 0.25]), 0.9)   # its bearings (+ = left)
    k = np.floor((b + p.half_rad) / (2 * p.half_rad) * p.sectors).astype(int)
    assert (local[k.min():k.max() + 1] <= math.hypot(0.9, 0.05) + 0.01).all(), local
    assert local[p.sectors - 3] >= 1.2, local   # the slope left of it still vouched for


@pytest.mark.parametrize("depth", [0.1, 0.3])
def test_a_drop_on_the_slope_and_a_hole_are_never_followed(depth):
    # the ridge's flank rising from 0.45 m at 8 deg, then a drop ``depth`` down from 0.85 m
    # on the left half of the view, and a hole 0.9-1.2 m ahead on the right
    base = _slope(8.0, 0.45)

    def ground(f, lat):
        g = base(f, lat)
        g = np.where((f > 0.85) & (lat < -0.05), g - depth - 0.2 * (f - 0.85), g)
        return np.where((f > 0.9) & (f < 1.2) & (lat > 0.15) & (lat < 0.6), g - 0.25, g)

    cal, vp, disp, line = _cast(ground)
    _, local = view_floor(disp, line, cal, vp)
    p = ViewParams()
    edges = np.linspace(-p.half_rad, p.half_rad, p.sectors + 1)
    for k in range(p.sectors):
        b = np.linspace(edges[k], edges[k + 1], 25)   # + = left
        r = np.linspace(0.3, 1.6, 600)
        f, lat = r[:, None] * np.cos(b)[None], -r[:, None] * np.sin(b)[None]
        bad = (ground(f, lat) < base(f, lat) - 0.05)
        near = float(r[bad.any(axis=1)].min()) if bad.any() else math.inf
        assert local[k] <= near + 0.005, (k, local, near)



@pytest.mark.parametrize("depth", [0.1, 0.15])
def test_a_drop_whose_edge_lies_in_the_blind_zone_is_not_followed(depth):
    # the lower floor ``depth`` down from 0.3 m ahead (inside the ~0.5 m blind zone): the
    # first ground in view lies that far below the wheels' plane, and first seen past the
    # view's start (the lower floor's nearest visible point lies farther than the plane's):
    # a fall unseen may be the drop's edge, nothing is vouched (the fit does not follow it,
    # ``unseen_fall_m``; and the range bins from the view's start on are not seen as floor)
    cal, vp, disp, line = _cast(lambda f, lat: np.where(f > 0.3, -depth, 0.0))
    _, plane = view_floor(disp, line, cal, vp, ViewParams(local_fit=False))
    _, local = view_floor(disp, line, cal, vp)
    assert (plane == 0).all(), plane   # the premise: missing ground from the view's start
    assert (local == 0).all(), local


#: seed 21's closed loop on main 6eec817 (tests/data/seed21-stall/state.json's track): odometry
#: poses on the bypass toward the drop and turning in place to face it (rendered +0.02 m in y,
#: the odometry-to-true offset there, as that state was)
_BYPASS = [(0.923, -0.05, -2.884), (0.578, -0.142, -2.88), (0.405, -0.188, -2.878),
           (0.396, -0.191, -2.502), (0.397, -0.19, -2.141), (0.397, -0.188, -1.78),
           (0.398, -0.177, -1.932), (0.403, -0.172, -2.647)]


@pytest.mark.slow
def test_rendered_seed_21_beside_its_drop_the_fit_never_vouches_past_a_negative():
    """Seed 21's whole scene (ridges, drop, hole), the poses its robot stood at beside the drop:
    no sector reaches past the drop's or the hole's near edge in it (the scene's ground truth),
    and the fit vouches for more of the view than the plane (the flank the plane calls
    standing)."""
    from perception.camera import Frame
    from robot.config import RobotConfig
    from robot.mission import pattern_from_config
    from robot.sim.body import BodyConfig, Pose2D
    from robot.sim.world import SimWorld
    from robot.simulation import world_scene_for
    from tests.test_robot_terrain import _wheeled_robot_pipeline

    scene = world_scene_for("terrain", 21, pattern_from_config(RobotConfig(spacing=1.2, legs=4)))
    _, rig, pipe = _wheeled_robot_pipeline()
    assert rig.mount_x == pytest.approx(BodyConfig().length / 2)
    p = ViewParams()
    grid = []
    for h in scene.holes:
        gx, gy = np.meshgrid(np.linspace(h.x0, h.x1, 120), np.linspace(h.y0, h.y1, 120))
        grid.append(np.stack([gx.ravel(), gy.ravel()], axis=1))
    grid = np.vstack(grid)
    edges = np.linspace(-p.half_rad, p.half_rad, p.sectors + 1)
    total = {"plane": 0.0, "fit": 0.0}
    rows = []
    with SimWorld(scene, rig, rng=21) as w:
        for i, (x, y, th) in enumerate(_BYPASS):
            q = Pose2D(x, y + 0.02, th)
            r = w.render_stereo(w.camera_pose(q))
            out = pipe.process(Frame(r.left, r.right, i, 0.0, 0.0), fuse=False)
            c, s = math.cos(th), math.sin(th)
            dx, dy = grid[:, 0] - (q.x + rig.mount_x * c), grid[:, 1] - (q.y + rig.mount_x * s)
            f, left = c * dx + s * dy, -s * dx + c * dy
            b, rad = np.arctan2(left, f), np.hypot(f, left)
            truth = np.array([rad[(b >= edges[k]) & (b < edges[k + 1]) & (f > 0)].min(
                initial=np.inf) for k in range(p.sectors)])
            for name, vp_ in (("plane", ViewParams(local_fit=False)), ("fit", p)):
                seen = view_floor(out.disparity, out.terrain.ground, pipe.calibration,
                                  pipe.veto_params, vp_)
                ranges = np.zeros(p.sectors) if seen is None else seen[1]
                total[name] += float(ranges.sum())
                rows.append((i, name, np.round(ranges, 2), np.round(truth, 2)))
                assert (ranges <= truth + 0.005).all(), rows
    assert np.isfinite(np.array([r[3] for r in rows])).any(), rows   # the premise: in view
    assert total["fit"] > 1.2 * total["plane"], (total, rows)
