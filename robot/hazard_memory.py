"""Negative obstacles remembered on odometry: where the camera saw one and can see it no more.

The camera sees the ground only from about 0.49 m ahead of the point below it (the blind zone),
and one frame alone cannot tell a drop whose near edge has gone under that zone from the ground
just past a crest (:class:`robot.pipeline.PerceptionPipeline`'s drop latch). The latch is one
bit: a turn in place that looks away clears it, and turned back the robot faces the drop with
nothing in view to say so (seed 23 on the ridge: the slope go said clear, the base drove in).
So what the frames did see is kept here, on the odometry the decision loop has from the base's
STATUS: each frame's missing ground in the corridor (:class:`Sighting`: from its near side to
its far side where measured, else ``default_depth_m``) is laid as cells of ``cell_m`` in the
odometry frame of the pose the loop had when it judged that frame; while the corridor the robot
would drive into from its current pose (from its odometry point to ``reach_m`` ahead of the
camera's point, ``corridor_half_width_m`` wide plus each cell's error bound) holds a cell, the
pipeline reports :data:`VETO_REMEMBERED`. Only forward motion is refused: a turn in place that
points the corridor away from the cells has no veto at its end.

Forgetting is honest, by three rules:

- **seen clear**: a frame that shows floor (no missing ground, no obstacle hiding it) over a
  stretch of its corridor that the camera sees (beyond its blind zone) erases the cells there;
- **time**: a cell not seen again for ``keep_s`` of moving (driving or turning) is dropped;
  time standing still does not count (a drop does not go away while the robot waits: a
  FAILSAFE held for an operator's re-arm, a link cut, a stale camera, each longer than
  ``keep_s``, would otherwise end in a GO towards what it stopped for);
- **odometry error**: each cell's position error is bounded by ``margin_m`` + ``drift_per_m`` x
  the path driven since it was seen (measured: <= 1.1 cm per 1.5 m on slopes) +
  ``heading_error_per_rad`` x the heading turned since then x its distance from the robot
  (turning in place slips 0.6-4 degrees a turn); the corridor is widened by that bound, and a
  cell whose bound passes ``max_margin_m`` can no longer be placed and is dropped.

**Odometry restarts are not forgetting.** A base that reboots (its STATUS carries a new
``boot_id``; the odometry restarts near (0, 0)) or whose pose jumps between two steps (more
than ``jump_m`` / ``jump_rad``: faster than the robot moves) has not carried the robot anywhere:
the motors stop at a reset, and the host re-arms and sends GO only after it has seen the new
boot's STATUS. Forgetting then is the dangerous direction (a robot stopped with a drop's edge
under its blind zone would be sent into it), so the cells are **re-anchored**: each is carried
from where it lay relative to the last trusted pose to the same place relative to the new pose,
its error bound grown by ``reanchor_m`` + the last measured speed x the time since the last
trusted pose, at most ``coast_s`` (what the robot may have driven before its motors stopped:
the deadman stops them within ``deadman_ms``, 0.4 s by default) + (``reanchor_rad`` + the last
turn rate x that time) x its distance. After a jump on the same boot the cells also stay where the odometry had them (the
jump may have been real motion during a STATUS gap): both placements veto. Only a cell whose
grown bound passes ``max_margin_m`` (it cannot be placed) is forgotten. A FAILSAFE without a
reboot keeps the odometry (the base does not reset it on ARM): nothing to re-anchor, and the
time it is held does not age the cells (above).

**Floor seen** is kept beside the missing ground (:meth:`HazardMemory.floor_seen`): cells a
frame saw whole as floor (its corridor's ``clear`` stretch, and its whole view's floor per
bearing sector, :meth:`HazardMemory.observe_view`), no farther than ``floor_within_m``, with
the moving time seen. It is what tells a crest from a hole once either lies under the blind
zone (one frame shows them alike): the crest's ground was seen as floor on the way to it, a
hole's never was. It only ever frees (the classifier's rule, ``VetoParams.rule_seen_fall_m``),
so it forgets at the first doubt: after ``floor_keep_s`` of moving, once a cell's error bound
passes ``floor_max_margin_m``, where missing ground is seen, and wholly on an odometry restart
or jump and when the heading is set after a slip (:meth:`HazardMemory.forget_floor`).

Distances of a :class:`Sighting` are along the ground from the point below the camera, as the
vetoes measure them (``negative_clear_m``); the camera's point is ``camera_ahead_m`` ahead of
the odometry point (the sim rig sits at the chassis' front, half its 0.40 m length).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The veto's name in ``PerceptionOutput.vetoes``.
VETO_REMEMBERED = "remembered-negative"


@dataclass(frozen=True)
class MemoryParams:
    """How the memory places, keeps and queries remembered missing ground (metres, seconds,
    radians). See the module's docstring for the rules."""

    camera_ahead_m: float = 0.2
    corridor_half_width_m: float = 0.25
    #: forward from the camera's point: a cell nearer than this in the corridor vetoes (the
    #: stop distance; a cell's near side is taken at its centre less half a cell and the
    #: odometry's error growth, so missing ground seen at 0.50-0.55 m vetoes from memory)
    reach_m: float = 0.5
    #: a remembered cell this wide a band (half width) within ``hold_reach_m`` holds the slope go
    hold_half_width_m: float = 0.35
    #: forward from the camera's point, the slope go's hold: the drop latch's reach (the stop
    #: distance + ``VetoParams.edge_latch_m``), not ``reach_m``. A cell lies where a frame saw
    #: missing ground, which is not the hazard's near side when that lay under the blind zone:
    #: seed 21's hole met at its corner was seen 0.82 m ahead with the corner 0.22 m ahead, and
    #: the next frames (tilt-case slope go, no ground nearer than 0.64-0.79 m) had its cells
    #: 0.58-0.70 m ahead while the hole was 0.0-0.1 m ahead
    hold_reach_m: float = 0.9
    cell_m: float = 0.05
    #: missing ground with no far side in view (a drop) is remembered this deep
    default_depth_m: float = 0.6
    max_depth_m: float = 1.0
    keep_s: float = 30.0
    #: a step of the pose under this (m and rad) is standing still: its time does not age cells
    still_m: float = 0.002
    still_rad: float = 0.002
    margin_m: float = 0.03
    drift_per_m: float = 0.01
    heading_error_per_rad: float = 0.05
    max_margin_m: float = 0.2
    #: a pose step longer than this (or a heading step over ``jump_rad``) is an odometry jump:
    #: the cells are re-anchored (and kept where they were)
    jump_m: float = 0.5
    jump_rad: float = 1.0
    #: a re-anchored cell's error bound grows by this (m) + the last speed x the time since the
    #: last trusted pose (at most ``coast_s``) + (this (rad) + the last turn rate x that time)
    #: x its distance from the robot
    reanchor_m: float = 0.05
    reanchor_rad: float = 0.05
    coast_s: float = 1.0
    #: a frame's missing ground is remembered when it vetoed, or when it is sure (a drop edge,
    #: or measured against a fitted floor) and nearer than this: a ledge's edge comes nearer
    #: frame by frame (0.96 -> 0.49 m), while the occlusion behind a crest seen from its
    #: upslope stays ~0.9 m ahead (the drop latch's ``edge_latch_near_m`` rule)
    record_within_m: float = 0.65
    #: a frame vouches for floor from its nearest visible ground plus this, up to the nearest
    #: missing ground or obstacle, at most ``clear_within_m`` ahead
    clear_margin_m: float = 0.02
    clear_within_m: float = 1.5
    #: missing ground whose near side is within this of the frame's nearest visible ground,
    #: that lying farther than this past the robot's own floor's (``VetoResult.blind_m``: a
    #: floor fitted on a hole's inside or a drop's lower floor), is remembered from the robot's
    #: floor's nearest visible ground on, corridor-wide: nothing between was seen as floor
    #: (seed 21's hole met at its corner: seen 0.82 m ahead, no ground nearer, corner 0.22 m)
    unseen_near_m: float = 0.05
    #: a cell of a frame's missing ground counts with at least this many of its pixels (at
    #: 640x400, scaled with the map's area): speckle is not remembered
    cell_pixels: int = 10
    #: the floor-seen record (:meth:`HazardMemory.floor_seen`): a cell a frame's ``clear``
    #: stretch covered whole, seen no farther than ``floor_within_m`` ahead (where a pixel of
    #: disparity error moves the ground less than a few centimetres), is floor seen for
    #: ``floor_keep_s`` of moving and while its error bound stays under ``floor_max_margin_m``
    #: (one cell); missing ground seen there later, an odometry jump or reboot, or a heading
    #: set (:meth:`HazardMemory.forget_floor`) removes it
    floor_within_m: float = 1.2
    floor_keep_s: float = 10.0
    floor_max_margin_m: float = 0.05


@dataclass(frozen=True)
class Sighting:
    """What one frame saw in its corridor, forward along the ground from the camera's point.

    ``hazard``: missing ground from its near side to its far side (``inf``: no far side in
    view), None if the frame saw none worth remembering. ``points``: where in the corridor it
    lies (``(forward, lateral)`` of its pixels in ``cell_m`` bins holding enough of them,
    rounded to :data:`POINT_M`, M x 2; None: the whole corridor's width from ``hazard``'s near
    to its far side). ``clear``: a
    stretch the camera saw as floor, None if none (no ground line, a blind map, missing ground
    at its first row)."""

    hazard: tuple[float, float] | None = None
    clear: tuple[float, float] | None = None
    points: np.ndarray | None = None


#: A sighting's points are rounded to this (m) to bound their number (tens of thousands of
#: pixels at 640x400); half of it is all a point moves, either way.
POINT_M = 0.01


def _binned(points: np.ndarray, near: float, far: float, params: MemoryParams, scale: float
            ) -> np.ndarray:
    """The ``points`` between ``near`` and ``far`` in the ``cell_m`` bins (forward, lateral)
    holding at least ``cell_pixels`` (x ``scale``) of them, rounded to :data:`POINT_M` (each
    once). The points themselves, not their bins' centres: the memory lays them into its own
    cells (:meth:`HazardMemory._cells_at`), and a bin's centre sampled there laid cells up to
    a cell short of the bin's nearest pixel (seed 23's drop: cells 5-10 cm short of the rim
    where the live veto measured 1.3 cm), the bin's rounding on top of the memory's."""
    c = params.cell_m
    pts = points[(points[:, 0] >= near) & (points[:, 0] <= far)]
    if pts.size == 0:
        return np.zeros((0, 2))
    _, inverse, counts = np.unique(np.floor(pts / c).astype(np.int64), axis=0,
                                   return_inverse=True, return_counts=True)
    dense = counts[np.ravel(inverse)] >= max(2, round(params.cell_pixels * scale))
    return np.unique(np.round(pts[dense] / POINT_M), axis=0) * POINT_M


def sighting_of(veto, vetoed: bool, params: MemoryParams = MemoryParams(),
                scale: float = 1.0) -> Sighting:
    """The :class:`Sighting` of one frame's vetoes (a :class:`robot.pipeline.VetoResult`, read
    by attribute; ``vetoed``: its negative veto fired). Missing ground is remembered from its
    nearest measure (``negative_m``) when it vetoed or is sure and near; the ambiguous kind
    alone (measured against the robot's floor only: the ground past a crest looks so) is not.
    The floor is vouched for beyond the blind zone up to the nearest missing ground or obstacle.
    With the pixels (``veto.negative_points``) the missing ground is laid where they are (bins
    of at least ``cell_pixels`` x ``scale``, the map's area over 640x400's), not corridor-wide;
    with nothing seen as floor before it, from the robot's floor's nearest visible ground on
    (``unseen_near_m``)."""
    neg = float(veto.negative_m)
    if math.isnan(neg):
        return Sighting()
    hazard = None
    sure = float(veto.edge_m) < params.record_within_m or (
        not veto.ambiguous and neg < params.record_within_m)
    points = None
    if vetoed or sure:
        hazard = (neg, float(veto.negative_far_m))
        raw = getattr(veto, "negative_points", None)
        if raw is not None:
            deep = neg + params.default_depth_m
            far = hazard[1] if math.isfinite(hazard[1]) and hazard[1] > neg else deep
            points = _binned(np.asarray(raw, np.float64), neg, min(far, neg + params.max_depth_m),
                             params, scale)
        hazard, points = _unseen_before(veto, hazard, points, params)
    clear = None
    lo = float(getattr(veto, "visible_m", math.nan)) + params.clear_margin_m
    obstacle = float(veto.obstacle_m)
    hi = min(neg, obstacle if not math.isnan(obstacle) else math.inf, params.clear_within_m)
    if math.isfinite(lo) and hi > lo:
        clear = (lo, hi)
    return Sighting(hazard, clear, points)


def _unseen_before(veto, hazard: tuple[float, float], points: np.ndarray | None,
                   params: MemoryParams) -> tuple[tuple[float, float], np.ndarray | None]:
    """``hazard`` and ``points`` reaching back to the robot's floor's nearest visible ground
    (``veto.blind_m``) when nothing in front of the missing ground was seen as floor (its near
    side at the frame's nearest visible ground, which lies past the robot's: ``unseen_near_m``);
    as they are otherwise."""
    u = params.unseen_near_m
    blind = float(getattr(veto, "blind_m", math.nan))
    seen_from = float(getattr(veto, "visible_m", math.nan))
    if not (u > 0 and hazard[0] <= seen_from + u and seen_from > blind + u):
        return hazard, points
    if points is not None:
        h, hw = params.cell_m / 2, params.corridor_half_width_m   # as :meth:`_cells_in` samples
        f, s = np.meshgrid(np.arange(blind, hazard[0], h), np.arange(-hw, hw + 1e-9, h),
                           indexing="ij")
        points = np.concatenate([points, np.stack([f.ravel(), s.ravel()], axis=1)])
    return (blind, hazard[1]), points


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class HazardMemory:
    """Remembered missing ground in the odometry frame. Clocked and posed by the caller: poses
    are ``(x_m, y_m, heading_rad)`` from odometry, ``now`` the loop's clock; cells age on the
    time of the :meth:`advance` steps that moved (``moving_s``), not on ``now`` alone."""

    def __init__(self, params: MemoryParams = MemoryParams()) -> None:
        self.params = params
        self.reset()

    def reset(self) -> None:
        # cell (ix, iy) -> (moving time seen, path driven then, heading turned then, added bound)
        self._cells: dict[tuple[int, int], tuple[float, float, float, float]] = {}
        #: floor seen: cell -> (moving time seen, path driven then, heading turned then)
        self._floor: dict[tuple[int, int], tuple[float, float, float]] = {}
        self._pose: tuple[float, float, float] | None = None
        self._boot: int | None = None
        self._speed = self._turn_rate = 0.0  # m/s and rad/s over the last step not a jump
        self._t: float | None = None
        #: the memory's clock: time of the steps that moved (what ``keep_s`` is counted on)
        self.moving_s = 0.0
        self.path_m = 0.0
        self.turned_rad = 0.0
        #: odometry restarts (reboots, jumps) the cells were re-anchored across
        self.restarts = 0

    def __len__(self) -> int:
        return len(self._cells)

    # -- odometry ----------------------------------------------------------------------------
    def advance(self, pose: tuple[float, float, float], now: float,
                boot: int | None = None) -> None:
        """Follow the odometry to ``pose``: path driven, heading turned; forget what expired.
        ``boot``: the boot id of the STATUS the pose is from (None: not known). A new boot id
        (the base rebooted) or a jump re-anchors the cells (the module's docstring)."""
        p = self.params
        rebooted = boot is not None and self._boot is not None and boot != self._boot
        if boot is not None:
            self._boot = boot
        if self._pose is not None:
            step = math.hypot(pose[0] - self._pose[0], pose[1] - self._pose[1])
            turn = abs(_wrap(pose[2] - self._pose[2]))
            dt = max(0.0, now - self._t)
            if rebooted or step > p.jump_m or turn > p.jump_rad:
                coast = min(dt, p.coast_s)
                self._floor.clear()      # floor seen is never carried across a restart
                self._reanchor(self._pose, pose, keep=not rebooted, step=(step, turn),
                               coast=(self._speed * coast, self._turn_rate * coast))
                self.restarts += 1
            else:
                self.path_m += step
                self.turned_rad += turn
                if dt > 0:
                    self._speed, self._turn_rate = step / dt, turn / dt
                if step >= p.still_m or turn >= p.still_rad:
                    self.moving_s += dt
        self._pose = tuple(float(v) for v in pose)
        self._t = float(now)
        self._expire()

    def _reanchor(self, old, new, keep: bool, step: tuple[float, float],
                  coast: tuple[float, float]) -> None:
        """Carry every cell from where it lies relative to pose ``old`` to the same place
        relative to ``new`` (each cell's square sampled at its centre and near its corners),
        its bound grown by the re-anchor's error (``coast``: m and rad the robot may have
        driven and turned since ``old``); with ``keep``, also leave it where it was, its bound grown as if ``step``
        (distance, turn) had been driven."""
        p = self.params
        keys, xy, meta = self._arrays()
        if not keys:
            return
        r_old = np.hypot(xy[:, 0] - old[0], xy[:, 1] - old[1])
        grow = p.reanchor_m + coast[0] + (p.reanchor_rad + coast[1]) * r_old
        q = 0.45 * p.cell_m
        offs = np.array([[0, 0], [q, q], [q, -q], [-q, q], [-q, -q]], np.float64)
        moved: dict[tuple[int, int], tuple[float, float, float, float]] = {}
        for i, k in enumerate(keys):
            pts = xy[i] + offs
            fwd, lat = self._local(old, pts[:, 0], pts[:, 1])
            stamp = (*meta[i, :3], meta[i, 3] + grow[i])
            for nk in self._keys(new, fwd, lat):
                if nk not in moved or moved[nk][3] < stamp[3]:
                    moved[nk] = stamp
        if keep:
            r_new = np.hypot(xy[:, 0] - new[0], xy[:, 1] - new[1])
            drove = p.drift_per_m * step[0] + p.heading_error_per_rad * step[1] * r_new
            for i, k in enumerate(keys):
                stamp = (*meta[i, :3], meta[i, 3] + drove[i])
                if k not in moved or moved[k][3] < stamp[3]:
                    moved[k] = stamp
        self._cells = {k: tuple(float(v) for v in st) for k, st in moved.items()}

    def _bounds(self, xy: np.ndarray, meta: np.ndarray, pose) -> np.ndarray:
        """Each cell's position error bound (m) at ``pose``."""
        p = self.params
        r = np.hypot(xy[:, 0] - pose[0], xy[:, 1] - pose[1])
        return (p.margin_m + meta[:, 3] + p.drift_per_m * (self.path_m - meta[:, 1])
                + p.heading_error_per_rad * (self.turned_rad - meta[:, 2]) * r)

    def _arrays(self) -> tuple[list, np.ndarray, np.ndarray]:
        keys = list(self._cells)
        if not keys:
            return keys, np.zeros((0, 2)), np.zeros((0, 4))
        xy = (np.asarray(keys, np.float64) + 0.5) * self.params.cell_m
        meta = np.asarray([self._cells[k] for k in keys], np.float64)
        return keys, xy, meta

    def _expire(self) -> None:
        if not self._cells or self._pose is None:
            return
        p = self.params
        keys, xy, meta = self._arrays()
        old = ((self.moving_s - meta[:, 0] > p.keep_s)
               | (self._bounds(xy, meta, self._pose) > p.max_margin_m))
        for i in np.flatnonzero(old):
            del self._cells[keys[i]]

    # -- frames ------------------------------------------------------------------------------
    def _cells_in(self, pose, near_m: float, far_m: float, shrink: float = 0.0
                  ) -> set[tuple[int, int]]:
        """Cells the corridor ``near_m..far_m`` ahead of the camera's point at ``pose`` covers
        (sampled every half cell); with ``shrink``, only those whose centre lies at least that
        far inside its forward ends (a cell straddling an end is not wholly seen)."""
        p = self.params
        if far_m < near_m:
            return set()
        h = p.cell_m / 2
        fwd = np.arange(near_m, far_m + 1e-9, h)
        lat = np.arange(-p.corridor_half_width_m, p.corridor_half_width_m + 1e-9, h)
        f, s = np.meshgrid(fwd, lat, indexing="ij")
        cells = self._keys(pose, f, s)
        if shrink > 0:
            keys = list(cells)
            xy = (np.asarray(keys, np.float64) + 0.5) * p.cell_m
            fx, _ = self._local(pose, xy[:, 0], xy[:, 1])
            inside = (fx >= near_m + shrink) & (fx <= far_m - shrink)
            cells = {k for k, ok in zip(keys, inside) if ok}
        return cells

    def _keys(self, pose, fwd, lat) -> set[tuple[int, int]]:
        """The cells holding the points ``(forward from the camera's point, lateral)`` at
        ``pose`` (lateral + = right of the heading)."""
        p = self.params
        c, sn = math.cos(pose[2]), math.sin(pose[2])
        f = np.ravel(fwd) + p.camera_ahead_m
        s = np.ravel(lat)
        ix = np.floor((pose[0] + f * c + s * sn) / p.cell_m).astype(np.int64)
        iy = np.floor((pose[1] + f * sn - s * c) / p.cell_m).astype(np.int64)
        return set(zip(ix.tolist(), iy.tolist()))

    def _local(self, pose, x, y):
        """``(forward from the camera's point, lateral)`` of odometry point(s) ``x, y``."""
        c, s = math.cos(pose[2]), math.sin(pose[2])
        dx, dy = x - pose[0], y - pose[1]
        return dx * c + dy * s - self.params.camera_ahead_m, dx * s - dy * c

    def observe(self, pose: tuple[float, float, float], now: float, seen: Sighting) -> None:
        """Lay one frame's :class:`Sighting`, judged at ``pose``: erase the cells it saw clear,
        then remember (or refresh) those of its missing ground."""
        p = self.params
        if seen.clear is not None:
            # whole cells only: a cell straddling the stretch's end may hold the hazard's start
            whole = self._cells_in(pose, seen.clear[0], seen.clear[1], p.cell_m * 0.71)
            for k in whole:
                self._cells.pop(k, None)
            far = min(seen.clear[1], p.floor_within_m)
            if far > seen.clear[0]:
                floor = (self.moving_s, self.path_m, self.turned_rad)
                for k in self._cells_in(pose, seen.clear[0], far, p.cell_m * 0.71):
                    self._floor[k] = floor
        if seen.hazard is None:
            return
        stamp = (self.moving_s, self.path_m, self.turned_rad, 0.0)
        if seen.points is not None:
            cells = self._cells_at(pose, seen.points)
        else:
            near, far = seen.hazard
            far = near + p.default_depth_m if not math.isfinite(far) or far <= near else far
            cells = self._cells_in(pose, near, min(far, near + p.max_depth_m))
        for k in cells:
            self._cells[k] = stamp
            self._floor.pop(k, None)

    def _cells_at(self, pose, points: np.ndarray) -> set[tuple[int, int]]:
        """Cells holding ``points`` (forward from the camera's point, lateral: a
        :class:`Sighting`'s) at ``pose``: only where missing ground was measured, so a cell's
        near side lies within one cell short of it (the grid's rounding, the safe way)."""
        if len(points) == 0:
            return set()
        pts = np.asarray(points, np.float64)
        return self._keys(pose, pts[:, 0], pts[:, 1])

    # -- queries -----------------------------------------------------------------------------
    def nearest_ahead(self, pose: tuple[float, float, float], now: float,
                      half_width_m: float | None = None) -> float:
        """Forward distance (m, from the camera's point, along the heading) to the nearest
        remembered cell in the corridor ahead of ``pose`` -- ``half_width_m`` (default the
        corridor's) widened by each cell's error bound and half size; ``inf`` if none. Cells
        behind the odometry point do not count (forward motion leaves them)."""
        p = self.params
        self._expire()
        keys, xy, meta = self._arrays()
        if not keys:
            return math.inf
        hw = p.corridor_half_width_m if half_width_m is None else half_width_m
        err = self._bounds(xy, meta, pose) + p.cell_m / 2
        fx, ly = self._local(pose, xy[:, 0], xy[:, 1])
        inside = (np.abs(ly) <= hw + err) & (fx + err >= -p.camera_ahead_m)
        if not inside.any():
            return math.inf
        # forward, only the odometry's growth: a cell just seen stops where the live veto
        # does (its ``margin_m`` is for the sides, where the corridor's width is a guess)
        return float(np.min(fx[inside] - (err - p.margin_m)[inside]))

    def cells_near(self, pose: tuple[float, float, float], radius_m: float,
                   seen_within_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Remembered cells that may lie within ``radius_m`` of the odometry point of ``pose``:
        ``(centres (M x 2, odometry frame), reach (M,))``, a cell's reach being its error
        bound plus its half diagonal (the missing ground it stands for lies within that of its
        centre). What a turn in place or a reverse would sweep is judged on these
        (:mod:`robot.motion_guard`); unlike :meth:`nearest_ahead`, every side counts. With
        ``seen_within_s``: only cells last seen at most that long ago on the memory's moving
        clock (which runs no faster than the loop's: every cell seen within that much loop
        time is among them, and some older ones)."""
        self._expire()
        keys, xy, meta = self._arrays()
        if not keys:
            return np.zeros((0, 2)), np.zeros(0)
        reach = self._bounds(xy, meta, pose) + self.params.cell_m * math.sqrt(0.5)
        near = np.hypot(xy[:, 0] - pose[0], xy[:, 1] - pose[1]) <= radius_m + reach
        if seen_within_s is not None:
            near &= meta[:, 0] >= self.moving_s - seen_within_s
        return xy[near], reach[near]

    def blocks(self, pose: tuple[float, float, float], now: float) -> bool:
        """Whether a remembered cell lies in the corridor nearer than ``reach_m``."""
        return self.nearest_ahead(pose, now) < self.params.reach_m

    def holds_slope_go(self, pose: tuple[float, float, float], now: float) -> bool:
        """Whether a remembered cell lies within ``hold_reach_m`` ahead in a band
        ``hold_half_width_m`` wide: the slope go must not stand in for the classifier (what
        was remembered may reach back under the blind zone from where it was seen)."""
        p = self.params
        return self.nearest_ahead(pose, now, p.hold_half_width_m) < p.hold_reach_m

    # -- floor seen --------------------------------------------------------------------------
    def forget_floor(self) -> None:
        """Drop the floor-seen record (the odometry's heading was set: part of it may be off)."""
        self._floor.clear()

    def observe_view(self, pose: tuple[float, float, float], lo: float, ranges, half_rad: float,
                     now: float | None = None) -> None:
        """Lay one frame's floor across its whole view (:func:`robot.view_floor.view_floor`'s
        ``(lo, ranges)``: floor from ``lo`` m ahead of the camera's point out to ``ranges[k]``
        m from it along each of K bearing sectors across ``half_rad`` either side, right to
        left), judged at ``pose``, into the floor-seen record: whole cells only (their centre
        and four points near their corners all inside), no farther than ``floor_within_m``,
        none that holds remembered missing ground."""
        p = self.params
        ranges = np.minimum(np.asarray(ranges, np.float64), p.floor_within_m)
        if ranges.size == 0 or not float(ranges.max()) > lo:
            return
        c, sn, h = math.cos(pose[2]), math.sin(pose[2]), p.cell_m
        cx, cy = pose[0] + p.camera_ahead_m * c, pose[1] + p.camera_ahead_m * sn
        n = int(math.ceil(float(ranges.max()) / h)) + 1
        ix, iy = np.meshgrid(np.arange(-n, n + 1) + int(math.floor(cx / h)),
                             np.arange(-n, n + 1) + int(math.floor(cy / h)), indexing="ij")
        ix, iy = ix.ravel(), iy.ravel()
        q = 0.45 * h
        offs = np.array([[0.0, 0.0], [q, q], [q, -q], [-q, q], [-q, -q]])
        sx = (ix[:, None] + 0.5) * h + offs[None, :, 0]
        sy = (iy[:, None] + 0.5) * h + offs[None, :, 1]
        fwd, lat = self._local(pose, sx, sy)
        k = np.floor((np.arctan2(-lat, fwd) + half_rad) / (2 * half_rad) * ranges.size)
        k = k.astype(np.int64)
        inside = (k >= 0) & (k < ranges.size) & (fwd >= lo)
        ok = inside & (np.hypot(fwd, lat) <= ranges[np.clip(k, 0, ranges.size - 1)])
        floor = (self.moving_s, self.path_m, self.turned_rad)
        for a, b in zip(ix[ok.all(axis=1)].tolist(), iy[ok.all(axis=1)].tolist()):
            if (a, b) not in self._cells:
                self._floor[(a, b)] = floor

    def floor_seen(self, pose: tuple[float, float, float], near_m: float, far_m: float) -> bool:
        """Whether every cell of the corridor ``near_m..far_m`` ahead of the camera's point at
        ``pose`` was seen as floor (``MemoryParams.floor_within_m``: from farther away than
        the blind zone, recently, placed within one cell) and holds no remembered missing
        ground. A hole under the blind zone never was (its pixels read as missing ground, or
        were hidden by its near rim), so it is never vouched for. Forgets the record's cells
        that are too old or too uncertain at ``pose``."""
        p = self.params
        if self._floor:
            keys = list(self._floor)
            meta = np.asarray([(*self._floor[k], 0.0) for k in keys], np.float64)
            xy = (np.asarray(keys, np.float64) + 0.5) * p.cell_m
            for i in np.flatnonzero(self._floor_stale(xy, meta, pose)):
                del self._floor[keys[i]]
        return self.floor_share(pose, near_m, far_m) == 1.0

    def floor_share(self, pose: tuple[float, float, float], near_m: float, far_m: float) -> float:
        """The share of the corridor's cells (as :meth:`floor_seen` counts them) that the
        floor-seen record vouches for at ``pose``, 0 when the stretch holds no cell; 1.0 is
        :meth:`floor_seen`'s yes. Changes nothing (tools ask it on every frame: where a stop
        stood on ground the robot never saw, e.g. just after a turn in place)."""
        need = list(self._cells_in(pose, near_m, far_m))
        if not need:
            return 0.0
        held = [k for k in need if k in self._floor and k not in self._cells]
        if not held:
            return 0.0
        meta = np.asarray([(*self._floor[k], 0.0) for k in held], np.float64)
        xy = (np.asarray(held, np.float64) + 0.5) * self.params.cell_m
        return int(np.count_nonzero(~self._floor_stale(xy, meta, pose))) / len(need)

    def _floor_stale(self, xy: np.ndarray, meta: np.ndarray, pose) -> np.ndarray:
        """Which floor-seen cells (centres ``xy``, stamps ``meta``) no longer vouch at ``pose``."""
        p = self.params
        return ((self.moving_s - meta[:, 0] > p.floor_keep_s)
                | (self._bounds(xy, meta, pose) > p.floor_max_margin_m))
