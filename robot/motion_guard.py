"""The last line of defence for the motion the camera cannot vouch for: turns in place, reverse.

The camera looks ahead, and not nearer than its blind zone (~0.5 m past the point below it);
every veto and the hazard memory's corridor (:mod:`robot.hazard_memory`) speak for forward
motion only. A turn in place swings the wheels and casters through a disc of ~0.15 m and the
body's corners through one of 0.26 m, all of it ground beside and under the robot, out of view
(seed 21 stood on a hole's edge after a detour's bypass, turned toward the freest heading and
a wheel went in). :class:`MotionGuard` judges such motion on what is known of the ground there:

- **missing ground**: the hazard memory's cells (each with its position bound, every side, not
  only ahead: :meth:`~robot.hazard_memory.HazardMemory.cells_near`) and the current frame's
  missing ground (laid on the odometry as the memory would, the ambiguous kind too). A turn is
  refused when a ground contact (the wheels on the axle, the ball casters fore and aft:
  :mod:`robot.sim.body`), at any step of the turn from where it stands now, comes within
  ``contact_margin_m`` of that (optionally also the body's outline within ``body_margin_m``);
- **reverse**: allowed only back along the track the body itself drove (its recent footprints,
  :class:`robot.sweep.SweepMemory`: ground that held it), straight, and never bringing a contact
  onto a remembered cell's reach (the contacts retrace ground they stood on, so no margin
  beyond the cells' own bound; nearer than it is now only if it stays off it). Nothing else is
  known behind the robot.

Two places use it. The decision loop (:mod:`robot.loop`) applies :meth:`MotionGuard.check` to
every command before it is sent, over what the command can do before the next one (at least
``min_turn_rad`` of turn, ``back_ahead_m`` of reverse; a GO on which the base's pattern follower
would turn on the spot toward its leg's end, over that whole turn): a refused one becomes STOP
(a GO refused also puts the decider back to STOPPED; while the view is clear the loop asks
:meth:`MotionGuard.go_refused` before the decision, and a GO it would refuse is a blocked way
for the decider, so its blocked timeout leads to a detour turn and its boxed-in clock runs,
instead of a STOP held for good). And the
decider asks :meth:`MotionGuard.for_turn` for each turn command with the rest of its turn, so it
does something sensible instead of being stopped by the last line: the turn as asked if its
sweep is clear; else the same heading the other way round if that sweep is clear; else back
off along its own track (at most ``max_back_m`` from where it began to) until a turn is clear;
else, turned in place off the heading it drove in on (or, part way back, drifted off it),
turn back onto it (over its own footprints) to back off from there; else STOP (the decider
then waits as for any blocked way; after :meth:`MotionGuard.stuck` says so, ``stuck_stops``
such STOPs in one place, it gives the mission up: STOP for good). When in doubt, STOP: no
odometry, no turn.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .hazard_memory import HazardMemory
from .sweep import SweepMemory


@dataclass(frozen=True)
class GuardParams:
    """Geometry and margins (metres, radians) of :class:`MotionGuard`."""

    #: ground contacts, ``(forward, left)`` of the odometry point: the wheels (track 0.26 m)
    #: and the ball casters 0.15 m fore and aft (robot/sim/body.py's wheeled body)
    contacts: tuple[tuple[float, float], ...] = ((0.0, 0.13), (0.0, -0.13), (0.15, 0.0),
                                                 (-0.15, 0.0))
    #: a contact this near missing ground (beyond a cell's bound) is refused: the wheel is a
    #: 0.07 m sphere, it rolls in once its contact passes the edge
    contact_margin_m: float = 0.05
    #: the body's outline (SweepMemory's) may not sweep nearer than this to missing ground;
    #: None: not judged (the default, as the planned detour has it: a corner may overhang a
    #: hole, a wheel or caster may not; judged, it refused the GO at a planned detour's
    #: rejoin, whose turn to the leg keeps 0.26 m off the hole's far edge)
    body_margin_m: float | None = None
    #: what a decider's turn must clear by beyond the margins to begin (its cells' bound
    #: grows 0.05 x the turn x their distance as it turns)
    start_slack_m: float = 0.03
    #: a turn command is judged over at least this much turn (the base turns 0.18 rad in a
    #: drive's 0.3 s TTL at 0.6 rad/s), and sampled every ``step_rad``
    min_turn_rad: float = 0.25
    step_rad: float = 0.05
    #: |v| under this with w turning: a turn in place (what the decider sends is v = 0)
    turn_v_mps: float = 0.02
    #: backing off: speed, how far ahead a reverse command is judged, the most from where it began
    back_speed_mps: float = 0.08
    back_ahead_m: float = 0.06
    max_back_m: float = 0.5
    #: a pose counts as on the track when within this (m, rad) of a footprint the body stood on
    track_tol_m: float = 0.03
    track_tol_rad: float = 0.1
    #: the base's pattern follower turns on the spot above this heading error (firmware
    #: base.c TURN_IN_PLACE, simbase.TURN_IN_PLACE_RAD): a GO is then a turn in place
    go_turn_rad: float = 0.15
    #: remembered missing ground this near the odometry point (m, beyond a cell's reach): a
    #: turn's contacts may not sweep ground nearer it than the centre is unless that ground is
    #: known to hold (a contact's own track, or floor a frame saw), since missing ground seen
    #: ahead may reach back through the blind zone under the robot (seed 21: seen from 0.41 m,
    #: the hole reached under its centre)
    near_hazard_m: float = 0.55
    corridor_half_m: float = 0.25
    camera_ahead_m: float = 0.2
    #: the current frame's missing ground with no far side in view is taken this deep (m)
    frame_depth_m: float = 0.6
    #: a frame's view of the floor beyond the corridor (``PerceptionOutput.view_floor``): its
    #: extent along each of the sectors across the field of view
    view_half_rad: float = math.radians(36.0)
    #: giving up (:meth:`MotionGuard.stuck`): ``stuck_stops`` STOPs of ``for_turn`` (no turn
    #: clear, no track back) over at least ``stuck_s``, all within ``stuck_radius_m`` of the
    #: first and none more than ``stuck_quiet_s`` after the one before (seed 21 had one every
    #: ~3 s, the decider's blocked timeout and turn, for 140 s)
    stuck_stops: int = 8
    stuck_s: float = 30.0
    stuck_radius_m: float = 1.0
    stuck_quiet_s: float = 60.0


def _rel(pts: np.ndarray, x: float, y: float, th: float) -> tuple[np.ndarray, np.ndarray]:
    """``pts`` (N x 2, odometry) as (forward, left) of the pose ``(x, y, th)``."""
    c, s = math.cos(th), math.sin(th)
    dx, dy = pts[:, 0] - x, pts[:, 1] - y
    return c * dx + s * dy, -s * dx + c * dy


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


class MotionGuard:
    """Judges turns in place and reverse against known missing ground (the module docstring).

    ``memory``: the pipeline's :class:`~robot.hazard_memory.HazardMemory` (None: none kept);
    ``track``: the decider's :class:`~robot.sweep.SweepMemory` (its footprints are the track
    reverse may follow). The loop calls :meth:`update` each step with the odometry and the
    frame's output, before the decision."""

    def __init__(self, memory: HazardMemory | None, track: SweepMemory | None,
                 params: GuardParams | None = None) -> None:
        self.memory = memory
        self.track = track
        self.p = params or GuardParams()
        self.pose: tuple[float, float, float] | None = None
        self._frame = np.zeros((0, 2))     # this frame's missing ground, odometry frame
        self._frame_reach = 0.0
        self._back_from: tuple[float, float] | None = None
        self._turn_from: float | None = None   # heading where the decider's turn let go began
        #: for_turn's STOPs in one place: (where the run began, first, last, how many)
        self._stuck: tuple[tuple[float, float], float, float, int] | None = None
        #: why the decider gave the mission up on :meth:`stuck`'s word (None: it did not)
        self.gave_up: str | None = None
        self._steps, self._turn_step = 0, -2   # update() calls; the last that turned
        #: floor the frames saw: (camera point x, y, heading, from, to) on odometry
        self.floor: deque[tuple[float, float, float, float, float]] = deque(maxlen=400)
        #: floor the frames saw across their view: (camera point x, y, heading, from, the
        #: range it reached along each sector of ``view_half_rad`` either side, K,)
        self.view: deque[tuple[float, float, float, float, np.ndarray]] = deque(maxlen=400)
        #: every refusal: (pose, what was asked, why)
        self.refusals: list[tuple[tuple[float, float, float] | None, str, str]] = []

    # -- inputs ----------------------------------------------------------------------------
    def update(self, pose: tuple[float, float, float] | None, out=None) -> None:
        """This step's odometry pose (None: no fresh STATUS) and perception output (its
        missing ground in the corridor, ``negative_clear_m`` .. ``negative_far_m`` from the
        camera's point, or where its sighting's points lie; the floor it saw: its sighting's
        ``clear`` in the corridor and, if the output has it, ``view_floor`` = ``(from, ranges)``
        across the whole view, :meth:`saw_view`, which the loop fills: robot/view_floor.py)."""
        self.pose = None if pose is None else tuple(float(v) for v in pose)
        self._steps += 1
        self._frame = np.zeros((0, 2))
        if pose is None or out is None or self.memory is None:
            return
        clear = getattr(getattr(out, "sighting", None), "clear", None)
        if clear is not None:
            a = self.p.camera_ahead_m
            self.floor.append((pose[0] + a * math.cos(pose[2]), pose[1] + a * math.sin(pose[2]),
                               pose[2], float(clear[0]), float(clear[1])))
        view = getattr(out, "view_floor", None)
        if view is not None:
            self.saw_view(pose, float(view[0]), np.asarray(view[1], np.float64))
        near = float(getattr(out, "negative_clear_m", math.nan))
        if not math.isfinite(near):
            return
        mem = self.memory
        far = float(getattr(out, "negative_far_m", math.nan))
        far = far if math.isfinite(far) and far > near else near + self.p.frame_depth_m
        seen = getattr(out, "sighting", None)
        pts = getattr(seen, "points", None)
        cells = (mem._cells_at(pose, pts) if pts is not None and len(pts)
                 else mem._cells_in(pose, near, min(far, near + mem.params.max_depth_m)))
        if cells:
            self._frame = (np.asarray(list(cells), np.float64) + 0.5) * mem.params.cell_m
            self._frame_reach = mem.params.cell_m * math.sqrt(0.5)

    def saw_view(self, pose, lo: float, ranges: np.ndarray) -> None:
        """A frame at odometry ``pose`` saw floor from ``lo`` (m ahead of the camera's point)
        out to ``ranges[k]`` (m from it) along each of K sectors spanning ``view_half_rad``
        either side of its heading, right to left (the nearest missing ground or obstacle in
        the sector, or the range it measured to)."""
        a = self.p.camera_ahead_m
        self.view.append((pose[0] + a * math.cos(pose[2]), pose[1] + a * math.sin(pose[2]),
                          pose[2], lo, np.asarray(ranges, np.float64)))

    def _in_view(self, pts: np.ndarray, xy: np.ndarray, reach: np.ndarray) -> np.ndarray:
        """Which of ``pts`` lie in floor a frame saw across its view: past its ``lo``, and
        nearer along their sector than its range there and than any missing ground remembered
        now in that sector (``xy``, ``reach``: as the corridor's floor is cut short)."""
        ok = np.zeros(len(pts), bool)
        half = self.p.view_half_rad
        mid = pts.mean(axis=0)
        for cx, cy, th, lo, ranges in self.view:
            if math.hypot(mid[0] - cx, mid[1] - cy) > float(ranges.max()) + 0.5:
                continue   # too far to have seen them
            k = len(ranges)
            edges = np.linspace(-half, half, k + 1)
            hf, hl = _rel(xy, cx, cy, th)
            hr, hb = np.hypot(hf, hl), np.arctan2(hl, hf)
            ha = np.arcsin(np.clip(reach / np.maximum(hr, 1e-9), 0.0, 1.0))
            hit = ((hb + ha)[:, None] >= edges[None, :-1]) & \
                ((hb - ha)[:, None] <= edges[None, 1:]) & (hf + reach >= lo)[:, None]
            hi = np.minimum(ranges, np.where(hit, (hr - reach)[:, None], np.inf).min(axis=0,
                                                                                  initial=np.inf))
            pf, pl = _rel(pts, cx, cy, th)
            j = np.floor((np.arctan2(pl, pf) + half) / (2 * half) * k).astype(int)
            inside = (j >= 0) & (j < k) & (pf >= lo)
            ok[inside] |= np.hypot(pf, pl)[inside] <= hi[j[inside]]
        return ok

    def _hazards(self, pose, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Missing ground that may lie within ``radius`` of ``pose``: centres and reaches."""
        xy, reach = (self.memory.cells_near(pose, radius) if self.memory is not None
                     else (np.zeros((0, 2)), np.zeros(0)))
        if len(self._frame):
            d = np.hypot(self._frame[:, 0] - pose[0], self._frame[:, 1] - pose[1])
            f = self._frame[d <= radius + self._frame_reach]
            xy = np.vstack([xy, f])
            reach = np.concatenate([reach, np.full(len(f), self._frame_reach)])
        return xy, reach

    def _gap(self, pts: np.ndarray, xy: np.ndarray, reach: np.ndarray) -> float:
        """Least clearance of ``pts`` from the missing ground (centres ``xy``, ``reach``)."""
        if not len(pts) or not len(xy):
            return math.inf
        d = np.hypot(pts[:, None, 0] - xy[None, :, 0], pts[:, None, 1] - xy[None, :, 1])
        return float((d - reach[None, :]).min())

    def _near(self, pts: np.ndarray, xy: np.ndarray, reach: np.ndarray, margin: float) -> bool:
        return self._gap(pts, xy, reach) < margin

    def _known(self, pts: np.ndarray, xy: np.ndarray, reach: np.ndarray) -> np.ndarray:
        """Which of ``pts`` lie on ground known to hold: within ``track_tol_m`` of where a
        contact of the body has stood (its footprints), or in floor a frame saw, short of any
        missing ground remembered now in its corridor (``xy``, ``reach``: a frame that called
        floor what is now remembered missing was wrong from there on)."""
        p = self.p
        ok = np.zeros(len(pts), bool)
        poses = np.asarray(self.track.poses, np.float64) if self.track is not None else \
            np.zeros((0, 3))
        if len(poses):
            past = np.vstack([self._contacts(float(q[0]), float(q[1]), np.array([q[2]]))
                              for q in poses[-200:]])
            d = np.hypot(pts[:, None, 0] - past[None, :, 0], pts[:, None, 1] - past[None, :, 1])
            ok |= (d <= p.track_tol_m).any(axis=1)
        if self.floor:
            v = np.asarray(self.floor, np.float64)
            c, s = np.cos(v[:, 2]), np.sin(v[:, 2])
            hx, hy = xy[:, None, 0] - v[None, :, 0], xy[:, None, 1] - v[None, :, 1]
            f, lat = c * hx + s * hy, -s * hx + c * hy
            band = (np.abs(lat) <= p.corridor_half_m + reach[:, None]) & \
                (f + reach[:, None] >= v[None, :, 3])
            hi = np.minimum(v[:, 4], np.where(band, f - reach[:, None], np.inf).min(axis=0))
            px, py = pts[:, None, 0] - v[None, :, 0], pts[:, None, 1] - v[None, :, 1]
            f, lat = c * px + s * py, -s * px + c * py
            ok |= ((f >= v[None, :, 3]) & (f <= hi[None, :])
                   & (np.abs(lat) <= p.corridor_half_m)).any(axis=1)
        if self.view and not ok.all():
            ok[~ok] = self._in_view(pts[~ok], xy, reach)
        return ok

    def _contacts(self, x: float, y: float, th: np.ndarray) -> np.ndarray:
        c = np.asarray(self.p.contacts, np.float64)
        cs, sn = np.cos(th)[:, None], np.sin(th)[:, None]
        px = x + cs * c[None, :, 0] - sn * c[None, :, 1]
        py = y + sn * c[None, :, 0] + cs * c[None, :, 1]
        return np.stack([px.ravel(), py.ravel()], axis=1)

    # -- judgements ------------------------------------------------------------------------
    def turn_refused(self, pose, delta: float, slack: float = 0.0) -> str | None:
        """Why a turn in place by ``delta`` (rad, + = left) from ``pose`` is refused (None:
        its sweep is clear, by ``slack`` beyond the margins). Judged over at least
        ``min_turn_rad`` in its direction."""
        if pose is None:
            return "no odometry"
        p = self.p
        x, y, th = pose
        sign = 1.0 if delta >= 0 else -1.0
        delta = sign * max(abs(delta), p.min_turn_rad)
        xy, reach = self._hazards(pose, max(0.35, p.near_hazard_m))
        if not len(xy):
            return None
        n = max(1, int(math.ceil(abs(delta) / p.step_rad)))
        ths = th + np.linspace(0.0, delta, n + 1)
        if self._near(self._contacts(x, y, ths), xy, reach, p.contact_margin_m + slack):
            return "a wheel or caster would sweep missing ground"
        centre = np.hypot(xy[:, 0] - x, xy[:, 1] - y) - reach
        if centre.min() <= p.near_hazard_m:
            # unknown ground nearer the missing ground than the robot's centre: what the
            # missing ground seen ahead may reach back through (not the ground behind)
            pts = self._contacts(x, y, ths)
            d = np.hypot(pts[:, None, 0] - xy[None, :, 0], pts[:, None, 1] - xy[None, :, 1])
            toward = (d - reach[None, :]).min(axis=1) < centre.min()
            if (toward & ~self._known(pts, xy, reach)).any():
                return ("a wheel or caster would sweep ground not known to hold, toward "
                        "missing ground")
        if p.body_margin_m is None:
            return None
        body = SweepMemory().sweep_points(x, y, th, delta) if self.track is None else \
            self.track.sweep_points(x, y, th, delta)
        if self._near(body, xy, reach, p.body_margin_m + slack):
            return "the body would sweep over missing ground"
        return None

    def back_refused(self, pose, dist: float) -> str | None:
        """Why reversing straight by ``dist`` (m) from ``pose`` is refused (None: it follows
        the body's own track and stays clear of missing ground)."""
        if pose is None:
            return "no odometry"
        p = self.p
        x, y, th = pose
        s = np.linspace(0.0, dist, max(2, int(math.ceil(dist / 0.02)) + 1))
        cx, cy = x - s * math.cos(th), y - s * math.sin(th)
        poses = np.asarray(self.track.poses, np.float64) if self.track is not None else \
            np.zeros((0, 3))
        if not len(poses):
            return "no known track behind"
        # on the track: near a footprint, or on the straight between two (frames come 2-10 cm
        # apart at 0.3 m/s on a loaded host), heading within ``track_tol_rad``
        a, b = (poses[:-1], poses[1:]) if len(poses) > 1 else (poses, poses)
        seg = np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])
        straight = (seg <= 0.3) & (np.abs(_wrap(b[:, 2] - a[:, 2])) <= p.track_tol_rad)
        ux, uy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
        t = np.clip(((cx[:, None] - a[None, :, 0]) * ux + (cy[:, None] - a[None, :, 1]) * uy)
                    / np.maximum(seg ** 2, 1e-12), 0.0, 1.0)
        t = np.where(straight[None, :], t, 0.0)
        d = np.hypot(cx[:, None] - a[None, :, 0] - t * ux, cy[:, None] - a[None, :, 1] - t * uy)
        on = (d <= p.track_tol_m) & (np.abs(_wrap(th - a[None, :, 2])) <= p.track_tol_rad)
        end = np.hypot(cx - poses[-1, 0], cy - poses[-1, 1]) <= p.track_tol_m
        on = on.any(axis=1) | (end & (abs(_wrap(th - poses[-1, 2])) <= p.track_tol_rad))
        if not on[1:].all():
            return "off the track it drove"
        xy, reach = self._hazards(pose, dist + 0.3)
        if not len(xy):
            return None
        # clearance of the contacts at each point on the way (the first: where it stands)
        gap = [self._gap(self._contacts(float(a), float(b), np.array([th])), xy, reach)
               for a, b in zip(cx, cy)]
        if min(gap[1:]) < min(0.0, gap[0] - 1e-3):
            return "a wheel or caster would back onto missing ground"
        return None

    # -- the two uses ----------------------------------------------------------------------
    def check(self, cmd, ttl_s: float = 0.3, leg=None):
        """The last line: ``cmd`` as it is, or STOP if it is a turn in place or a reverse the
        guard refuses (judged over what it can do in ``ttl_s``), or a GO on which the base
        would turn in place toward the end of ``leg`` (``((ax, ay), (bx, by))``: its pattern
        follower turns on the spot while its heading is off by more than ``go_turn_rad``)."""
        kind = getattr(cmd, "kind", None)
        if kind == "go":
            why = self.go_refused(leg)
            if why is None:
                return cmd
            self.refusals.append((self.pose, "GO", why))
            return type(cmd)("stop", reason=why)
        if kind != "drive":
            return cmd
        v, w = float(cmd.v_mps), float(cmd.w_radps)
        why = None
        if v < -1e-3:
            why = ("reverse while turning" if abs(w) > 0.05 else
                   self.back_refused(self.pose, max(self.p.back_ahead_m, -v * ttl_s)))
        elif abs(v) < self.p.turn_v_mps and abs(w) > 1e-3:
            why = self.turn_refused(self.pose, math.copysign(abs(w) * ttl_s, w))
        if why is None:
            return cmd
        self.refusals.append((self.pose, f"drive {v:+.2f} m/s {w:+.2f} rad/s", why))
        return type(cmd)("stop", reason=f"motion guard: {why}")

    def go_refused(self, leg) -> str | None:
        """Why a GO now would be refused (None: it may go): the base's pattern follower would
        turn on the spot toward the end of ``leg`` (``((ax, ay), (bx, by))``, None: not known)
        by more than ``go_turn_rad``, and that turn is refused. The loop asks this before the
        decision too: a GO it would refuse is a blocked way for the decider (its timeout leads
        to a detour turn, judged by :meth:`for_turn`; the boxed-in clock runs), not a STOP held
        for good while the view stays clear."""
        if leg is None or self.pose is None:
            return None
        x, y, th = self.pose
        err = math.remainder(math.atan2(leg[1][1] - y, leg[1][0] - x) - th, 2 * math.pi)
        why = self.turn_refused(self.pose, err) if abs(err) > self.p.go_turn_rad else None
        return None if why is None else \
            f"motion guard: GO refused (a turn of {err:+.2f} rad), {why}"

    def for_turn(self, cmd, remaining: float, now: float | None = None):
        """What a decider's turn command becomes, ``remaining`` (rad) the rest of its turn:
        the turn, the other way round, a back-off along the track, or STOP (the docstring);
        ``now`` (the decider's clock) times the STOPs for :meth:`stuck`."""
        pose = self.pose
        # a turn begins only with ``start_slack_m`` to spare (the cells' bound grows as it
        # turns: begun on the margin's edge, it would be refused half way, off its track)
        slack = 0.0 if self._turn_step == self._steps - 1 else self.p.start_slack_m
        why = self.turn_refused(pose, remaining, slack)
        if why is None:
            if slack or self._turn_from is None:
                self._turn_from = pose[2]
            elif abs(math.remainder(pose[2] - self._turn_from, 2 * math.pi)) >= \
                    self.p.min_turn_rad:
                self._back_from = None   # it has turned (not a turn refused a step in)
            self._turn_step = self._steps
            return cmd
        make = type(cmd)
        if pose is None:
            return make("stop", reason="turn refused: no odometry")
        other = remaining - math.copysign(2 * math.pi, remaining)
        if self.turn_refused(pose, other, slack) is None:
            self._turn_step = self._steps
            return make("drive", 0.0, math.copysign(abs(cmd.w_radps), other),
                        reason=f"{cmd.reason} (the other way round: {why})")
        if self._back_from is None:
            self._back_from = pose[:2]
        backed = math.hypot(pose[0] - self._back_from[0], pose[1] - self._back_from[1])
        if backed + self.p.back_ahead_m <= self.p.max_back_m and \
                self.back_refused(pose, self.p.back_ahead_m) is None:
            return make("drive", -self.p.back_speed_mps, 0.0,
                        reason=f"turn refused ({why}): backing off along the track")
        head = self._track_heading(pose)
        head = self._arrival_heading(pose) if head is None and backed == 0.0 else head
        if head is not None and backed + self.p.back_ahead_m <= self.p.max_back_m:
            # turned in place off the heading it drove in on (or odometry's heading drifted
            # off it while it backed or stood on a slope: seed 21 backed 3 cm and stood 130
            # s): turn back onto it (the contacts retrace their own footprints) to back off
            # along the track from there, the whole of ``max_back_m``
            d = math.remainder(head - pose[2], 2 * math.pi)
            if abs(d) > self.p.track_tol_rad and self.turn_refused(pose, d, slack) is None:
                self._turn_step = self._steps
                return make("drive", 0.0, math.copysign(abs(cmd.w_radps), d),
                            reason=f"turn refused ({why}): back onto its track's heading")
        self.refusals.append((pose, f"turn {remaining:+.2f} rad", why))
        self._note_stuck(pose, now)
        return make("stop", reason=f"turn refused ({why}): no turn clear, no track back")

    def _track_heading(self, pose) -> float | None:
        """The heading the body last drove forward with over where it stands (a footprint
        within ``track_tol_m`` that it reached driving forward, not turning in place nor
        reversing), None if there is none (or no track is kept)."""
        poses = np.asarray(self.track.poses, np.float64) if self.track is not None else \
            np.zeros((0, 3))
        if len(poses) < 2:
            return None
        step = poses[1:, :2] - poses[:-1, :2]
        ahead = step[:, 0] * np.cos(poses[1:, 2]) + step[:, 1] * np.sin(poses[1:, 2])
        forward = (ahead >= 0.01) & (np.hypot(step[:, 0], step[:, 1]) <= 0.3) & \
            (np.abs(_wrap(poses[1:, 2] - poses[:-1, 2])) < 0.04)
        near = np.hypot(poses[1:, 0] - pose[0], poses[1:, 1] - pose[1]) <= self.p.track_tol_m
        hit = np.flatnonzero(forward & near)
        return float(poses[1 + hit[-1], 2]) if len(hit) else None

    # -- giving up -------------------------------------------------------------------------
    def _note_stuck(self, pose, now: float | None) -> None:
        """One more STOP of :meth:`for_turn` (no turn clear, no track back) at ``pose``: the
        same place as the run of them so far if within ``stuck_radius_m`` of where it began
        and within ``stuck_quiet_s`` of the last one, else a new run begins."""
        if now is None or pose is None:
            return
        run, p = self._stuck, self.p
        if run is None or math.hypot(pose[0] - run[0][0], pose[1] - run[0][1]) > \
                p.stuck_radius_m or now - run[2] > p.stuck_quiet_s:
            run = (pose[:2], now, now, 0)
        self._stuck = (run[0], run[1], now, run[3] + 1)

    def stuck(self, now: float) -> str | None:
        """Why the decider should give the mission up (None: not yet): :meth:`for_turn` has
        stopped it, no turn clear and no track back, ``stuck_stops`` times in one place over
        at least ``stuck_s`` (the refusals are the guard's last word there: the ground round it
        is not known to hold; standing for ever helps nothing, an honest end does)."""
        run, p = self._stuck, self.p
        if run is None or now - run[2] > p.stuck_quiet_s or run[3] < p.stuck_stops or \
                now - run[1] < p.stuck_s:
            return None
        return (f"every turn refused by the motion guard ({run[3]} times in "
                f"{now - run[1]:.0f} s within {p.stuck_radius_m:g} m)")

    def _arrival_heading(self, pose) -> float | None:
        """The heading the body drove in on to where it stands (its footprints before the
        turns in place here), None if it did not drive in (or no track is kept)."""
        poses = list(self.track.poses) if self.track is not None else []
        tol = self.p.track_tol_m
        i = len(poses)
        while i > 0 and math.hypot(poses[i - 1][0] - pose[0], poses[i - 1][1] - pose[1]) <= tol:
            i -= 1
        return float(poses[i][2]) if 0 < i < len(poses) else None
