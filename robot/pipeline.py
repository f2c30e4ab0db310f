"""One frame through perception: disparity -> terrain -> classifier + vetoes -> fused map.

:class:`PerceptionPipeline` owns the per-camera state (matcher buffers, ground-line tracking,
ground-colour tracking) and times every stage. It takes the device's disparity when the frame
carries one (OAK-D ``disparity=device``) and runs the host matcher otherwise.

The classifier's go can be vetoed (:func:`frame_vetoes`, names in :data:`VETOES`): no ground
line, a blind camera, an obstacle standing in the corridor nearer than the stop distance, or
missing ground (a hole, drop or stair down) nearer than that. Distances are measured the way
the label measures them: forward along the ground from the point below the camera, with the
camera's height and pitch taken from the ground line (:mod:`perception.ground_frame`), not as
depth along a pitched optical axis. Missing ground once seen is remembered on the loop's
odometry and vetoes while the corridor points at it (:meth:`PerceptionPipeline.remember`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from perception import disparity as fmt
from perception.calibration import StereoCalibration
from perception.camera import Frame
from perception.fusion import TraversabilityFuser
from perception.ground_frame import GroundFrame, drop_edges, ground_frame
from perception.stereo import StereoMatcher, StereoParams, preset
from perception.terrain import DEFAULT_SPEC, FeatureSpec, TerrainAnalyzer, TerrainResult

from .floor_pose import (  # noqa: F401  (Floor .. slope_hinge_m: re-exported, their old home)
    Floor,
    choose_floor,
    convex_break,
    corridor_clearance,
    floor_disparity,
    meets_robot_floor,
    mount_frame,
    nearest_visible_ground_m,
    slope_hinge_m,
)
from .hazard_memory import VETO_REMEMBERED, HazardMemory, MemoryParams, Sighting, sighting_of
from .missing_ground import (  # noqa: F401  (the two clearances: re-exported, their old home)
    deep_beside,
    floor_missing_clearance,
    kth_nearest,
    missing_depth_m,
    missing_ground_clearance,
    missing_ground_extent,
    rounds_off,
)
from .model_input import model_features
from .perception_output import PerceptionOutput  # noqa: F401  (re-exported, its old home)
from .view_floor import ViewParams, with_view_floor

#: Veto names, in the order they are checked (``PerceptionOutput.vetoes``).
VETO_NO_GROUND = "no-ground"
VETO_BLIND = "blind"
VETO_OBSTACLE = "obstacle-in-corridor"
VETO_NEGATIVE = "negative-obstacle"
VETOES: tuple[str, ...] = (VETO_NO_GROUND, VETO_BLIND, VETO_OBSTACLE, VETO_NEGATIVE)


@dataclass(frozen=True)
class VetoParams:
    """When a frame's geometry overrules the classifier's go.

    Attributes
    ----------
    stop_distance_m : float
        Nearer than this (along the ground, from below the camera) an obstacle or missing
        ground stops the robot: the label's threshold.
    obstacle_margin_m : float
        An obstacle this much beyond the stop distance still stops: the measured distance is a
        couple of centimetres off near 0.5 m (fitted floor, disparity steps); on the training
        set a 2 cm margin caught 7 of the 16 blocked scenes no veto saw, for 4 of 200 clear ones.
    corridor_half_width_m : float
        Half the width of the driving corridor (the robot's half-width plus a margin).
    negative_side_margin_m : float
        Missing ground (and drop edges) is looked for this much wider on each side: a hole's
        missing pixels end inside its side walls (likely: the top of a wall lies within
        ``floor_tolerance``, and the matcher), per image row medians 1-13 cm for 3 holes seen
        from 3 distances. Without it a hole overlapping the corridor by 1-3 cm 0.46 m ahead
        went on 5 of 6 frames (tests/test_lateral_centre.py); the cost: one 2 cm outside the
        corridor on the right stops too.
    min_valid_fraction : float
        Fewer pixels with a disparity: the camera is blind (covered, no texture, or a surface
        nearer than the search range fills the view).
    min_height_m, max_height_m : float
        Obstacle points count between these heights above the ground. Lower is rough ground
        and the error of the fitted floor; higher than 0.30 m (below the 0.40 m camera) a
        mismatched far wall reads as a point at camera height just ahead, while anything that
        stands on the ground in the corridor shows pixels in between.
    min_pixels : int
        Pixels (at 640x400, scaled with the map's area) an obstacle or a patch of missing
        ground must have to count: speckle never stops the robot, a surface does.
    negative_margin_m : float
        The camera sees the ground only from some distance on (about 0.49 m for the sim rig);
        missing ground is looked for up to ``max(stop_distance_m, nearest visible ground +
        negative_margin_m)``, so a drop nearer than what the camera can see still stops it.
    mount_height_m, mount_pitch_deg : float or None
        How the camera is mounted on the robot (height of the optical centre above the floor
        the wheels stand on, downward pitch). Without them the floor is only the fitted ground
        line -- and in front of a drop the line fits the *lower* floor, which then looks like
        ordinary ground seen from higher up. With them, the robot's own floor is checked too,
        and replaces the fitted one when the two disagree by more than
        ``mount_height_slack_m`` / ``mount_pitch_slack_deg``.
    floor_tolerance : float
        A pixel seen this much (relative disparity) farther than the floor is missing ground.
    max_slope_deg, slope_slack_deg : float
        The steepest slope the robot drives (the mission worlds' limit) and the error allowed on
        it: a fitted floor tilted up to ``max_slope_deg + slope_slack_deg`` from the robot's
        own floor, meeting it ahead (or at most ``hinge_behind_m`` behind, or within
        ``mount_height_slack_m`` below the robot), is the ground ahead -- a climb, the foot of a
        slope, a ditch -- and is measured against; steeper, or a parallel lower floor (a drop),
        is not.
    hinge_behind_m : float
        See ``max_slope_deg``.
    max_hinge_m : float
        A fitted floor meeting the robot's farther ahead than this is a lower floor (a drop,
        or the field beyond a crest), not a slope to measure against.
    edge_latch_near_m, edge_latch_m : float
        Missing ground measured against the robot's floor alone is ambiguous (see
        :attr:`VetoResult.ambiguous`); it vetoes while the pipeline's drop latch is set: from a
        drop edge seen nearer than the stop distance plus ``edge_latch_near_m`` -- the edge
        about to go under the camera's blind zone; at 0.3 m/s a stair's edge is seen in every
        frame from 0.96 to 0.49 m, five of them within 0.65 m -- until a frame shows no missing
        ground within the stop distance plus ``edge_latch_m`` (:meth:`PerceptionPipeline.process`;
        a fresh pipeline starts latched). Not from farther edges: behind a crest seen from its
        upslope the far side is hidden, an occlusion edge that stays 0.86-0.93 m ahead as the
        robot climbs (seed 21: 8 frames; latched, it stopped the robot 0.66 m short of the
        crest), while a ledge's comes nearer.
    edge_jump, edge_rows : float, int
        A drop's edge: up an image column, the disparity falls by at least ``edge_jump``
        (relative) within ``edge_rows`` rows -- the ground behind the edge is hidden by it, so
        the surface seen next is farther. A crest or a slope is continuous; a 5.5 cm step
        below a 0.40 m camera is a 12 % jump. The edge counts as missing ground at the
        forward distance of its near side.
    slope_go_min_deg, slope_go_edge_m, slope_go_hinge_m : float
        When the geometry's go stands in for the classifier's (:attr:`VetoResult.slope_go`):
        the fitted floor tilted at least ``slope_go_min_deg`` (and at most ``max_slope_deg +
        slope_slack_deg``) from the robot's own and meeting it within ``slope_go_hinge_m``
        ahead or behind -- a climb, a crest, the foot of a slope, a pose the classifier never
        saw in training; a drop's or a stair's lower floor is parallel and never qualifies,
        nor does a pit's floor seen from its rim; missing ground within the drop latch's
        reach shallow in each lateral strip (:func:`robot.missing_ground.deep_beside`) -- or,
        at any tilt within the limit, the nearest missing ground the ground rounding off past
        a crest (ambiguous, within the
        latch's ``edge_latch_m``; :func:`robot.missing_ground.rounds_off`: shallower than
        ``crest_depth_m`` and ``crest_margin_m`` off the fitted floor; on main the classifier's
        missing-floor rule stopped seed 21 on every ridge top) -- and no drop edge nearer than
        ``slope_go_edge_m``. The crest case is opt-in (``slope_go_crest``; with it,
        ``slope_go_edge_m`` = 0.65 m, the drop latch's distance, lets seed 23 reach its drop).
    extent_within_m, extent_range_m, extent_bin_m, extent_min_pixels : float, int
        The far side of missing ground nearer than ``extent_within_m``
        (:func:`robot.missing_ground.missing_ground_extent`, :attr:`VetoResult.negative_far_m`):
        looked for up to ``extent_range_m`` beyond its near side, in steps of ``extent_bin_m``;
        a step is floor again when it holds ``extent_min_pixels`` corridor pixels (at 640x400)
        within ``min_height_m`` of the floor, at least ``extent_seen_share`` of what a floor
        there would show, and at most a share ``extent_low_share`` off it.
    extent_low_share, extent_seen_share : float
        See ``extent_within_m``.
    crest_depth_m, crest_edge_m, crest_margin_m : float
        Missing ground measured against a fitted floor is ambiguous all the same when no drop
        edge is seen nearer than it plus ``crest_edge_m`` and its nearest pixels lie less than
        ``crest_depth_m`` below the floor (:func:`robot.missing_ground.missing_depth_m`): ground
        rounding off past a crest seen at an angle from the ridge's flank (seed 21's corner:
        8-10 cm down at the corridor's uphill edge, 0.5-0.6 m ahead, under a line that agrees
        with the robot's floor) -- or a shallow drop whose edge the matcher smeared.
    tracked_features : bool
        Opt-in: measure the model's mount-frame block against the floor the vetoes track
        (:attr:`VetoResult.tracked`) where that is a fitted slope. Off: on the probe frames it
        freed 0-3 of 484 classifier-only stops (0 of 165 rule stops at seed 21's stall poses,
        where no slope is tracked) and let the classifier go on holes 0-0.23 m ahead.
    rule_blind_fall_m : float
        The model's missing-floor distances (its rule's input) against the per-sector ground
        (:func:`robot.sector_ground.corridor_missing`; 0: the wheels' plane), the blind zone
        falling to ground followed up to this (+ ``fit_tol_m``) below the wheels' plane. Off:
        at 0.06 it freed 63 goes on 18 probe sets without one more unsafe, but let a go
        through beside seed 21's drop (0.06 m ahead, tests/test_robot_terrain.py).
    rule_seen_fall_m : float
        The same measure (this fall) taken only where the hazard memory saw the corridor from
        the camera's point to ``stop_distance_m`` + a cell as floor from farther away (in
        earlier frames' corridors or whole views, robot/view_floor.py;
        :meth:`robot.hazard_memory.HazardMemory.floor_seen`), never with the drop latch set:
        the classifier's go on it is taken in :meth:`PerceptionPipeline.remember`. A crest's
        blind zone was driven towards and seen as floor; a hole under it never was. 0: off.
    """

    stop_distance_m: float = 0.5
    obstacle_margin_m: float = 0.02
    corridor_half_width_m: float = 0.25
    negative_side_margin_m: float = 0.04
    min_valid_fraction: float = 0.05
    min_height_m: float = 0.06
    max_height_m: float = 0.30
    min_pixels: int = 150
    negative_margin_m: float = 0.03
    mount_height_m: float | None = None
    mount_pitch_deg: float | None = None
    floor_tolerance: float = 0.15
    mount_height_slack_m: float = 0.06
    mount_pitch_slack_deg: float = 3.0
    max_slope_deg: float = 15.0
    slope_slack_deg: float = 3.0
    hinge_behind_m: float = 0.3
    max_hinge_m: float = 2.0
    edge_latch_m: float = 0.4
    edge_latch_near_m: float = 0.15
    edge_jump: float = 0.12
    edge_rows: int = 6
    slope_go_min_deg: float = 5.0
    slope_go_edge_m: float = 1.5
    slope_go_crest: bool = False
    slope_go_hinge_m: float = 2.0
    extent_within_m: float = 2.0
    extent_range_m: float = 3.0
    extent_bin_m: float = 0.05
    extent_min_pixels: int = 15
    extent_low_share: float = 0.1
    extent_seen_share: float = 0.3
    crest_depth_m: float = 0.12
    crest_margin_m: float = 0.04
    crest_edge_m: float = 0.1
    tracked_features: bool = False
    rule_blind_fall_m: float = 0.0
    rule_seen_fall_m: float = 0.06

    def __post_init__(self) -> None:
        if (self.mount_height_m is None) != (self.mount_pitch_deg is None):
            raise ValueError("VetoParams: give both mount_height_m and mount_pitch_deg, or neither")
        if self.mount_height_m is not None and not self.mount_height_m > 0:
            raise ValueError(f"VetoParams: mount_height_m must be > 0, got {self.mount_height_m!r}")

    @property
    def negative_half_width_m(self) -> float:
        return self.corridor_half_width_m + self.negative_side_margin_m

    def pixels_for(self, shape: tuple[int, int]) -> int:
        return max(4, int(round(self.min_pixels * shape[0] * shape[1] / (640 * 400))))


@dataclass(frozen=True)
class VetoResult:
    """The vetoes of one frame and the distances behind them (metres, ``inf`` = none seen,
    ``nan`` = not measurable: no calibration or no ground line)."""

    vetoes: tuple[str, ...]
    obstacle_m: float
    negative_m: float
    checked: tuple[str, ...]
    #: Nearest drop edge (m): the certain sign of missing ground (:func:`edge_clearance`).
    edge_m: float = float("nan")
    #: Whether ``negative_m`` was measured against the robot's own floor alone, or a fitted
    #: floor parallel below it: a drop whose edge is already under the camera's blind zone
    #: and the ground just past a crest, 10-20 cm below the robot's chord, look alike there.
    ambiguous: bool = False
    #: The fitted floor's tilt from the robot's own (degrees, + = rising ahead; nan: unknown).
    tilt_deg: float = float("nan")
    #: All four vetoes checked, none fired, and the ground ahead is a drivable slope seen from
    #: a robot not standing on it (``VetoParams.slope_go_min_deg``) or a crest rounding off
    #: (``crest_margin_m``): the pipeline then takes
    #: the geometry's go over the classifier's stop, unless the drop latch is set.
    slope_go: bool = False
    #: Where the nearest missing ground ends (m, along the ground like ``negative_m``): floor
    #: seen again beyond it; ``inf``: no far side in view (a drop); ``nan``: no missing ground
    #: nearer than ``VetoParams.extent_within_m``, or not measurable.
    negative_far_m: float = float("nan")
    #: Where the floor's nearest visible ground is (m): the camera's blind zone ends there.
    visible_m: float = float("nan")
    #: ``(forward, lateral)`` (m, float32, N x 2) of the corridor's missing-ground and drop-edge
    #: pixels, where the vetoes placed them (None: not measured), for the hazard memory.
    negative_points: np.ndarray | None = None
    #: ``visible_m`` on the robot's own floor (the mounting's; nan: not given), for the memory.
    blind_m: float = float("nan")
    #: The floor the vetoes measured against when it is not the mounting's plane alone (a
    #: fitted slope, from the robot on or beyond where it meets the robot's floor), else None:
    #: what the model's mount-frame features are measured against (``VetoParams.tracked_features``).
    tracked: Floor | None = None


def veto_params_for(camera_info, **overrides) -> VetoParams:
    """Veto parameters for a camera: its mounting when the source knows it
    (``CameraInfo.extra["mount"] = [height_m, pitch_deg]``, e.g. the simulator's rig)."""
    mount = (getattr(camera_info, "extra", None) or {}).get("mount")
    if mount is not None and len(mount) == 2:
        overrides.setdefault("mount_height_m", float(mount[0]))
        overrides.setdefault("mount_pitch_deg", float(mount[1]))
    return VetoParams(**overrides)


def _points_over(disp: np.ndarray, floor: Floor, select: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(forward, lateral, height)`` of the selected pixels over the floor piece they stand on."""
    rows, cols, fwd, lat, hgt = floor.near.of_map(disp, select)
    if floor.far is not None:
        d = disp[rows, cols].astype(np.float32) / np.float32(fmt.DPP)
        f2, l2, h2 = floor.far.points(rows, cols, d)
        beyond = fwd >= floor.hinge_m
        fwd, lat, hgt = (np.where(beyond, f2, fwd), np.where(beyond, l2, lat),
                         np.where(beyond, h2, hgt))
    return fwd, lat, hgt


def obstacle_clearance(disp: np.ndarray, frame: GroundFrame | Floor, params: VetoParams) -> float:
    """Forward distance along the ground to the nearest obstacle standing in the corridor:
    pixels whose 3-D point lies inside the corridor between the height limits above the
    floor; the ``min_pixels``-th nearest (``inf`` if too few)."""
    floor = frame if isinstance(frame, Floor) else Floor(frame)
    c = floor.near.calibration
    # Only points nearer than a few stop distances can matter: skip the far ones cheaply.
    near_fp = int(c.f * c.baseline / (3.0 * params.stop_distance_m + 0.5) * fmt.DPP)
    fwd, lat, hgt = _points_over(disp, floor, disp > near_fp)
    inside = ((np.abs(lat) <= params.corridor_half_width_m) & (hgt >= params.min_height_m)
              & (hgt <= params.max_height_m) & (fwd > 0))
    return kth_nearest(fwd[inside], params.pixels_for(disp.shape))


def edge_clearance(disp: np.ndarray, floor: Floor, params: VetoParams,
                   points: list | None = None) -> float:
    """Forward distance to the nearest drop edge in the corridor (:func:`drop_edges` on the
    near pixels whose point lies on the ground, not on top of an obstacle); ``inf`` if none."""
    c = floor.near.calibration
    near_fp = int(c.f * c.baseline / (2.0 * params.stop_distance_m + 0.5) * fmt.DPP)
    edges = drop_edges(disp, params.edge_jump, params.edge_rows, disp > near_fp)
    fwd, lat, hgt = _points_over(disp, floor, edges)
    inside = (np.abs(lat) <= params.negative_half_width_m) & (hgt < params.min_height_m) & (fwd > 0)
    if points is not None:
        points.append((fwd[inside], lat[inside]))
    return kth_nearest(fwd[inside], params.pixels_for(disp.shape))


def frame_vetoes(disp: np.ndarray, terrain: TerrainResult, calibration: StereoCalibration | None,
                 params: VetoParams = VetoParams(), *, drop_latched: bool = True) -> VetoResult:
    """Which vetoes overrule a go on this frame (empty tuple: none).

    Without a calibration only ``no-ground`` and ``blind`` can be checked (``checked`` says
    which were); the metric ones need the rig's geometry. The floor the distances and heights
    are measured against is chosen by :func:`choose_floor` (the fitted line, the robot's
    floor followed by a fitted slope, or the robot's floor alone). Missing ground is ground
    seen farther than that floor, or the near side of a drop edge (:func:`edge_clearance`).
    Past a convex break obstacles are measured against the robot's floor too (up to its camera).
    Missing ground measured against the robot's floor alone, or shallow with no drop edge at
    or before it (``crest_depth_m``), is ``ambiguous``: it vetoes only when
    ``drop_latched`` (the default, fail safe: one frame alone cannot tell a drop under the
    blind zone from the ground past a crest); a drop edge always does.
    """
    vetoes: list[str] = []
    checked = [VETO_NO_GROUND, VETO_BLIND]
    if not terrain.ground:
        vetoes.append(VETO_NO_GROUND)
    if terrain.valid_fraction < params.min_valid_fraction:
        vetoes.append(VETO_BLIND)
    obstacle_m = negative_m = edge_m = tilt_deg = far_m = visible_m = blind_m = float("nan")
    ambiguous, crest, beside, pts, tracked = False, False, True, [], None
    if calibration is not None:
        checked += [VETO_OBSTACLE, VETO_NEGATIVE]
        fitted = ground_frame(terrain.ground, calibration, disp.shape)
        mount = mount_frame(calibration, params, disp.shape)
        floor, also_mount = choose_floor(fitted, mount, params)
        if fitted is not None and mount is not None:
            tilt_deg = math.degrees(fitted.tilt_from(mount)[0])
            if floor is not None and not also_mount and (floor.far is not None
                                                         or floor.near is not mount):
                tracked = floor  # a fitted slope: the robot's floor does not hold throughout
        if floor is not None:
            rows = disp.shape[0]
            obstacle_m = obstacle_clearance(disp, floor, params)
            if convex_break(fitted, mount, params):  # :func:`robot.floor_pose.convex_break`
                obstacle_m = min(obstacle_m, obstacle_clearance(disp, Floor(mount), replace(
                    params, max_height_m=mount.height_m + params.mount_height_slack_m)))
            visible_m = nearest_visible_ground_m(floor.near, rows)
            blind_m = nearest_visible_ground_m(mount, rows) if mount is not None else blind_m
            reach = max(params.stop_distance_m, visible_m + params.negative_margin_m)
            sure_m, ambiguous_m = floor_missing_clearance(disp, floor, params, pts)
            if also_mount and mount is not None:
                sure_m = min(sure_m, missing_ground_clearance(
                    disp, floor_disparity(mount, rows), mount, params, points=pts))
            edge_m = edge_clearance(disp, floor, params, pts)
            if (mount is not None and math.isfinite(sure_m)
                    and not edge_m <= sure_m + params.crest_edge_m
                    and not missing_depth_m(disp, floor, (mount,), params) >= params.crest_depth_m):
                ambiguous_m, sure_m = min(ambiguous_m, sure_m), math.inf  # a crest's, maybe
            ambiguous = ambiguous_m < sure_m
            crest = (params.slope_go_crest and ambiguous
                     and ambiguous_m < params.stop_distance_m + params.edge_latch_m
                     and rounds_off(disp, floor, fitted, mount, ambiguous_m, params))
            negative_m = min(sure_m, ambiguous_m, edge_m)
            beside = deep_beside(disp, floor, mount, min(sure_m, ambiguous_m), params)
            if negative_m < params.extent_within_m:  # floor again: the robot's own, if known
                far_m = missing_ground_extent(disp, Floor(mount) if mount is not None else floor,
                                              params, negative_m)
            if obstacle_m < params.stop_distance_m + params.obstacle_margin_m:
                vetoes.append(VETO_OBSTACLE)
            if min(edge_m, sure_m, ambiguous_m if drop_latched else math.inf) < reach:
                vetoes.append(VETO_NEGATIVE)
    slope_go = (not vetoes and len(checked) == len(VETOES) and not edge_m < params.slope_go_edge_m
                and abs(tilt_deg) <= params.max_slope_deg + params.slope_slack_deg
                and (crest or (not beside and params.slope_go_min_deg <= abs(tilt_deg)
                               and meets_robot_floor(fitted, mount, params.slope_go_hinge_m))))
    return VetoResult(tuple(vetoes), obstacle_m, negative_m, tuple(checked), edge_m, ambiguous,
                      tilt_deg, slope_go, far_m, visible_m, np.stack(
                          [np.concatenate([p[i] for p in pts]) for i in (0, 1)], axis=1)
                      if pts else None, blind_m, tracked)


def make_host_matcher(name: str, spec: FeatureSpec) -> Callable[[np.ndarray, np.ndarray], np.ndarray] | None:
    """The host disparity for the robot's ``matcher`` key: ``kostavelis`` (the paper's matcher,
    what the shipped classifier was trained on), ``scanline`` (the preset tuned on real road
    frames), OpenCV's ``sgbm`` / ``bm``, or ``device`` (None: the camera must supply it)."""
    from perception.errors import InputError

    kw = {"min_disparity": spec.min_disparity, "disparity_range": spec.disparity_range}
    if name == "kostavelis":
        return StereoMatcher(StereoParams(**kw)).match
    if name == "scanline":
        return StereoMatcher(preset("scanline", **kw)).match
    if name in ("sgbm", "bm"):
        from perception.baselines import make_opencv_matcher, match_opencv

        m = make_opencv_matcher(name, spec.disparity_range, spec.min_disparity)
        return lambda left, right: match_opencv(left, right, name, spec.disparity_range,
                                                spec.min_disparity, matcher=m)
    if name == "device":
        return None
    raise InputError(f"unknown matcher {name!r}; expected kostavelis, scanline, sgbm, bm or device")


class PerceptionPipeline:
    """Perception for one camera.

    Parameters
    ----------
    calibration : StereoCalibration or None
        Rectified geometry (needed for metric steering).
    classifier : object with ``predict(features) -> Prediction`` and ``expected`` spec
        The ONNX runtime classifier; its feature spec must be ``spec``.
    spec : FeatureSpec
        Features the classifier was trained on.
    stereo : StereoParams, optional
        Host matcher parameters; defaults use ``spec.disparity_range``.
    matcher : str
        Host disparity source (:func:`make_host_matcher`; ignored when ``stereo`` is given). A
        frame that carries a device disparity uses it whatever this says; with ``"device"`` a
        frame without one gets no disparity at all (so no ground, so STOP).
    fuse : bool
        Compute the colour/depth fused map (steering) every frame.
    stop_distance_m, corridor_half_width_m, min_valid_fraction : float
        Shorthands for the same :class:`VetoParams` fields (used when ``vetoes`` is None).
    vetoes : VetoParams, optional
        When the geometry overrules the classifier (give the camera's mounting here).
    """

    def __init__(
        self,
        calibration: StereoCalibration | None,
        classifier,
        spec: FeatureSpec = DEFAULT_SPEC,
        stereo: StereoParams | None = None,
        *,
        fuse: bool = True,
        matcher: str = "kostavelis",
        stop_distance_m: float = 0.5,
        corridor_half_width_m: float = 0.25,
        min_valid_fraction: float = 0.05,
        clock: Callable[[], float] = time.perf_counter,
        vetoes: VetoParams | None = None,
    ) -> None:
        self.calibration = calibration
        self.classifier = classifier
        self.spec = spec
        if stereo is not None:
            self.matcher = StereoMatcher(stereo)
            self._host = self.matcher.match
        else:
            self._host = make_host_matcher(matcher, spec)
            self.matcher = getattr(self._host, "__self__", None)
        self.terrain = TerrainAnalyzer(spec, calibration)
        self.fuser = TraversabilityFuser(calibration=calibration) if fuse else None
        self._clock = clock
        self.veto_params = vetoes or VetoParams(
            stop_distance_m=stop_distance_m, corridor_half_width_m=corridor_half_width_m,
            min_valid_fraction=min_valid_fraction)
        self.drop_latched = True  # fail safe until a frame shows the way ahead whole
        vp = self.veto_params
        self.memory = HazardMemory(MemoryParams(
            corridor_half_width_m=vp.corridor_half_width_m, reach_m=vp.stop_distance_m,
            hold_reach_m=vp.stop_distance_m + vp.edge_latch_m))

    def reset(self) -> None:
        self.drop_latched = True
        self.memory.reset()
        self.terrain.reset()
        if self.fuser is not None:
            self.fuser.reset()

    def _update_drop_latch(self, veto: VetoResult) -> None:
        """Set on a drop edge seen nearer than the stop distance plus ``edge_latch_near_m``,
        or a negative veto on missing ground measured against a fitted floor (not the
        ambiguous kind); cleared by a frame with no missing ground within the stop distance
        plus ``edge_latch_m`` (so a crest approached over continuous ground does not stop the
        robot, and a stair or a hole whose near side has gone under the camera's blind zone --
        the fitted line then jumps to its floor -- still does). Missing ground farther than
        the reach does not set it: a side slope (the camera rolled) shows some under a line
        fitted without roll."""
        p = self.veto_params
        near = p.stop_distance_m + p.edge_latch_m
        edge = veto.edge_m < p.stop_distance_m + p.edge_latch_near_m
        if edge or (VETO_NEGATIVE in veto.vetoes and not veto.ambiguous):
            self.drop_latched = True
        elif not veto.negative_m < near:  # inf, or nan (not measurable) keeps it as it is
            if not math.isnan(veto.negative_m):
                self.drop_latched = False

    def _model_features(self, disp: np.ndarray, terrain: TerrainResult, veto: VetoResult
                        ) -> np.ndarray:
        """The classifier's input (:func:`robot.model_input.model_features`)."""
        return model_features(terrain.features, disp, self.spec, self.calibration,
                              self.veto_params, veto.tracked)

    def _fall_go(self, disp: np.ndarray, terrain: TerrainResult) -> bool:
        """The classifier's go with its missing-floor distances measured with the blind zone
        falling ``VetoParams.rule_seen_fall_m`` (False when that is 0): taken only where the
        memory saw the blind zone as floor (:meth:`remember`)."""
        vp = self.veto_params
        if not vp.rule_seen_fall_m > 0:
            return False
        fall = replace(vp, rule_blind_fall_m=vp.rule_seen_fall_m, tracked_features=False)
        feats = model_features(terrain.features, disp, self.spec, self.calibration, fall, None)
        return bool(self.classifier.predict(feats).traversable)

    def process(self, frame: Frame, fuse: bool = True) -> PerceptionOutput:
        """Run the stages on one frame; ``fuse=False`` skips the colour/depth map (the loop
        needs it for steering, not for stop/go)."""
        t = self._clock
        times: dict[str, float] = {}
        t0 = t()
        if frame.disparity is not None:
            disp, source = frame.disparity, "device"
        else:
            if self._host is None:  # matcher = device, and this frame has none
                disp, source = np.full(frame.left.shape[:2], fmt.INVALID, fmt.DTYPE), "none"
            else:
                disp, source = self._host(frame.left, frame.right), "host"
        t1 = t()
        times["disparity"] = (t1 - t0) * 1e3
        terrain = self.terrain.analyze(disp)
        t2 = t()
        times["terrain"] = (t2 - t1) * 1e3
        latched = self.drop_latched
        veto = frame_vetoes(disp, terrain, self.calibration, self.veto_params, drop_latched=latched)
        pred = self.classifier.predict(self._model_features(disp, terrain, veto))
        self._update_drop_latch(veto)
        fall_go = (not pred.traversable and not (latched or self.drop_latched)
                   and self._fall_go(disp, terrain))
        t3 = t()
        times["classifier"] = (t3 - t2) * 1e3
        fusion = None
        image = frame.color if frame.color is not None else frame.left
        if self.fuser is not None and fuse:
            fusion = self.fuser.fuse(image, disp, terrain.ground, terrain.obstacle)
            times["fusion"] = (t() - t3) * 1e3
        times["perception"] = (t() - t0) * 1e3
        # The classifier says go; the geometry can veto it (fail safe): no ground line means the
        # features describe no floor; a blind map is also what a surface closer than the search
        # range looks like (its disparities are out of range, so it vanishes); an obstacle or
        # missing ground in the corridor nearer than the stop distance is in the way whatever
        # the scene looks like to the classifier.
        # On a slope seen from off it (a crest, a climb's foot: poses the classifier never saw),
        # the slope-aware geometry's go stands in for a classifier stop, never near a drop edge.
        slope_go = veto.slope_go and not (latched or self.drop_latched) and not pred.traversable
        traversable = (bool(pred.traversable) or slope_go) and not veto.vetoes
        return PerceptionOutput(disp, terrain, traversable, float(pred.decision), pred.label,
                                fusion, source, image, times,
                                classifier_traversable=bool(pred.traversable),
                                corridor_clear_m=veto.obstacle_m, vetoes=veto.vetoes,
                                negative_clear_m=veto.negative_m, vetoes_checked=veto.checked,
                                slope_go=slope_go, negative_far_m=veto.negative_far_m,
                                fall_go=fall_go,
                                sighting=sighting_of(veto, VETO_NEGATIVE in veto.vetoes,
                                                     self.memory.params,
                                                     disp.shape[0] * disp.shape[1] / 256000))

    def remember(self, out: PerceptionOutput | None, odom: tuple[float, float, float] | None,
                 now: float, boot: int | None = None) -> PerceptionOutput | None:
        """The memory's part (:mod:`robot.hazard_memory`), on the odometry the loop has from
        the base's STATUS for this step (``(x, y, heading)``; None: no fresh STATUS, and the
        decision stops anyway; ``boot``: that STATUS's boot id, so a reboot's restarted
        odometry re-anchors the memory): follow the pose, lay ``out``'s sighting, and update
        ``out`` in place (the loop's ``last_output`` is the same object): :data:`VETO_REMEMBERED`
        added while remembered missing ground lies in the corridor within the stop distance, no
        slope go while any lies within the drop latch's reach (``slope_go_held``). Returns ``out``;
        ``out`` None (no frame this step): the pose only."""
        if odom is None or out is None:
            if odom is not None:
                self.memory.advance(odom, now, boot)
            return out
        self.memory.advance(odom, now, boot)
        if out.sighting is not None:
            self.memory.observe(odom, now, out.sighting)
        if self.veto_params.rule_seen_fall_m > 0:    # the floor across the whole view too
            view = getattr(with_view_floor(out, self), "view_floor", None)
            if view is not None:
                self.memory.observe_view(odom, float(view[0]), view[1], ViewParams().half_rad)
        out.remembered_m = ahead = self.memory.nearest_ahead(odom, now)
        if out.fall_go and not out.classifier_traversable and self.memory.floor_seen(
                odom, 0.0, self.veto_params.stop_distance_m + self.memory.params.cell_m):
            out.floor_seen_go = True  # beside the classifier's own verdict, as slope_go is
        if ahead < self.memory.params.reach_m and VETO_REMEMBERED not in out.vetoes:
            out.vetoes = out.vetoes + (VETO_REMEMBERED,)
        out.slope_go_held = out.slope_go and self.memory.holds_slope_go(odom, now)
        out.slope_go = out.slope_go and not out.slope_go_held
        out.traversable = ((out.classifier_traversable or out.slope_go or out.floor_seen_go)
                           and not out.vetoes)
        return out
