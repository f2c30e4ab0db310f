"""Lateral figures are measured from the rig's centre, not from the left camera the map is of.

The disparity map is the left camera's; the rig's centre (midway between the cameras, on the
robot's centre line) lies half a baseline (3.75 cm) to its right. Measured from the left camera's
axis, a hole's side edges came out 3.75 cm right of the simulator's truth: with the true
disparity both edges sat +3.7 cm off; through the wheeled robot's pipeline the remembered cells
ran one 5 cm cell right of a hole whose edges lie on cell boundaries (a cell outside it on the
right, one short on the left), and the live veto's missing-ground points' midpoint +3-4 cm off.
The holes here are met head-on, their side edges inside the corridor, the truth the scene's
rectangle.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception import disparity as fmt
from robot.sim.scene import HoleSpec, SceneSpec

#: (y0, y1) of the holes (x ahead, y left): lateral (+ = right) edges -0.15..+0.15 and -0.20..+0.05,
#: both edges inside the corridor and on the hazard memory's 5 cm cell boundaries, each side wall
#: in the left camera's view (the +0.05 edge lies 8.75 cm right of that camera)
HOLES = [(-0.15, 0.15), (-0.05, 0.20)]


def test_a_pixel_straight_ahead_of_the_left_camera_lies_half_a_baseline_left_of_centre():
    from perception.calibration import StereoCalibration
    from perception.ground_frame import GroundFrame

    c = StereoCalibration(f=400.0, cx=160.0, cy=100.0, baseline=0.075, width=320, height=200)
    g = GroundFrame(c, 0.4, math.radians(15.0))
    rows, cols = np.array([150, 190]), np.array([160, 160])
    _, lat = g.plane_points(rows, cols)
    assert np.allclose(lat, -0.0375, atol=1e-6)
    _, lat3, _ = g.points(rows, cols, np.array([20.0, 30.0], np.float32))
    assert np.allclose(lat3, -0.0375, atol=1e-6) and g.camera_lateral_m == -0.0375


@pytest.mark.parametrize("y0, y1", HOLES)
def test_a_holes_side_edges_from_the_true_disparity_lie_on_the_scenes_rectangle(y0, y1):
    """The rig standing still (no body) 0.6 m short of the hole; the simulator's true disparity
    of the hole's pixels, in the rig's true mounting: the outermost points (its side walls) lie
    within 1 cm of both edges (3.7-3.8 cm right of them from the left camera's axis)."""
    from perception.ground_frame import GroundFrame
    from robot.sim.rig import RigConfig
    from robot.sim.world import MASK_NEGATIVE, SimWorld

    rig = RigConfig(width=320, height=200)
    scene = SceneSpec(holes=(HoleSpec(0.6, 1.3, y0, y1, 0.3),))
    with SimWorld(scene, rig) as w:
        r = w.render_stereo()
    sel = (r.mask == MASK_NEGATIVE) & (r.disparity > 0)
    rows, cols = np.nonzero(sel)
    frame = GroundFrame(rig.calibration(), rig.mount_height, math.radians(rig.pitch_deg))
    _, lat, hgt = frame.points(rows, cols, r.disparity[sel].astype(np.float32) / fmt.DPP)
    assert rows.size > 500 and np.percentile(hgt, 90) < -0.02
    assert abs(float(lat.min()) - (-y1)) <= 0.01, (float(lat.min()), -y1)
    assert abs(float(lat.max()) - (-y0)) <= 0.01, (float(lat.max()), -y0)


def _drive(y0, y1):
    """Per frame with remembered cells: ``(left, right)`` edges (lateral, m) of the remembered
    cells in the corridor and the midpoint of the live veto's missing-ground points (their 1st
    and 99th lateral percentiles), the wheeled robot on its true pose driving at 0.3 m/s from
    its camera's point 0.75 m short of the hole to 0.45 m."""
    import robot.pipeline as rp
    from perception.camera import Frame
    from robot.sim.body import Pose2D
    from robot.sim.world import SimWorld

    from test_robot_terrain import _wheeled_robot_pipeline

    body, rig, pipe = _wheeled_robot_pipeline()
    x0 = 0.95
    scene = SceneSpec(holes=(HoleSpec(x0, x0 + 0.7, y0, y1, 0.3),))
    a, half = pipe.memory.params.camera_ahead_m, pipe.memory.params.cell_m / 2
    raw = []
    seen = []
    real = rp.sighting_of

    def spy(veto, *args, **kw):
        raw.append(veto.negative_points)
        return real(veto, *args, **kw)

    rp.sighting_of = spy
    try:
        with SimWorld(scene, rig, robot=body, rng=1, start=Pose2D(0.0, 0.0, 0.0)) as w:
            w.step(0.3, 0.0, 0.0)
            for i in range(18):
                r = w.render_stereo()
                out = pipe.process(Frame(r.left, r.right, i, 0.1 * i, 0.1 * i), fuse=False)
                p = w.pose()
                pipe.remember(out, (p.x, p.y, p.yaw), 0.1 * i)
                c, s = math.cos(p.yaw), math.sin(p.yaw)
                cx, cy = p.x + a * c, p.y + a * s
                keys, xy, _ = pipe.memory._arrays()
                pts = raw[-1] if raw else None
                if keys and pts is not None and len(pts):
                    lat = (xy[:, 0] - cx) * s - (xy[:, 1] - cy) * c
                    # the truth from the robot's own centre line (it drifts a little sideways)
                    true = (-(y1 - p.y), -(y0 - p.y))
                    lo, hi = np.percentile(np.asarray(pts)[:, 1], [1, 99])
                    seen.append((float(lat.min() - half) - true[0],
                                 float(lat.max() + half) - true[1],
                                 float(lo + hi) / 2 - sum(true) / 2))
                if x0 - cx < 0.45:
                    break
                w.step(0.1, 0.3, 0.0)
    finally:
        rp.sighting_of = real
    return seen


@pytest.mark.slow
@pytest.mark.parametrize("y0, y1", HOLES)
def test_the_remembered_cells_and_the_live_points_lie_on_both_side_edges_of_a_hole(y0, y1):
    """Measured over 8 frames each (this tree): the cells' edges on the true ones (0.0 cm; the
    first hole's left one a cell short on its first two frames), the points' midpoint -0.9..+1.4
    cm (median -0.9 / +0.1 cm). From the left camera's axis the cells ran +5 cm right on both
    edges (from the third frame on the first hole) and the midpoint's median was +2.8 / +3.7 cm."""
    seen = _drive(y0, y1)
    assert len(seen) >= 6, seen
    cell = 0.05
    # never a cell outside either edge (they lie on cell boundaries), none short at the end
    assert all(left >= -cell / 2 and right <= cell / 2 for left, right, _ in seen), seen
    assert abs(seen[-1][0]) <= cell / 2 and abs(seen[-1][1]) <= cell / 2, seen
    assert abs(float(np.median([m for _, _, m in seen]))) <= 0.015, seen


@pytest.mark.parametrize("side", [1, -1], ids=["left", "right"])
def test_a_hole_overlapping_the_corridors_side_by_a_few_centimetres_stops_the_robot(side):
    """A hole 0.46 m ahead of the camera's point (under the blind zone's edge: only its far part
    is seen) overlapping the +-0.25 m corridor by 1, 2 or 3 cm on either side. The walls' missing
    pixels end a few centimetres inside them (likely: the top of the wall lies within the floor
    tolerance), so looked for only in the corridor all 3 on the left and 2 on the right went
    (this tree, margin 0); with the side margin (``negative_side_margin_m``, 4 cm) every
    one is a negative-obstacle veto and a STOP."""
    from dataclasses import replace

    from perception.camera import Frame
    from robot.pipeline import VETO_NEGATIVE
    from robot.sim.body import Pose2D
    from robot.sim.world import SimWorld

    from test_robot_terrain import _wheeled_robot_pipeline

    body, rig, pipe = _wheeled_robot_pipeline()
    base = pipe.veto_params
    x0 = body.length / 2 + 0.46
    seen = []
    for overlap in (0.01, 0.02, 0.03):
        inner = base.corridor_half_width_m - overlap       # the hole's inner edge, lateral
        y0, y1 = (inner, 0.8) if side > 0 else (-0.8, -inner)   # y to the left
        scene = SceneSpec(holes=(HoleSpec(x0, x0 + 0.6, y0, y1, 0.3),))
        with SimWorld(scene, rig, robot=body, rng=1, start=Pose2D(0.0, 0.0, 0.0)) as w:
            w.step(0.3, 0.0, 0.0)
            r = w.render_stereo()
            hit = w.corridor(2 * base.corridor_half_width_m)
            assert hit.kind == "hole" and hit.distance < base.stop_distance_m, hit
            for margin in (0.0, base.negative_side_margin_m):
                pipe.veto_params = replace(base, negative_side_margin_m=margin)
                pipe.reset()
                out = pipe.process(Frame(r.left, r.right, 0, 0.0, 0.0), fuse=False)
                seen.append((overlap, margin, VETO_NEGATIVE in out.vetoes, out.traversable))
    with_margin = [s for s in seen if s[1] > 0]
    assert all(s[2] and not s[3] for s in with_margin), seen
    assert sum(s[3] for s in seen if s[1] == 0) >= 2, seen  # why the margin is there
