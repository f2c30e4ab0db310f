"""Search-pattern geometry (IAMSAR), defined once and shared by the simulated base and the robot.

Frame and conventions: the base's odometry frame (x forward at boot, y to the left, heading
counter-clockwise from +x, REP-103). All three patterns turn to the right (clockwise), as IAMSAR
draws them. :func:`waypoints` returns the corner points the base drives through, starting at
``origin``; the legs are the straight segments between consecutive points.

- **Expanding square**: from the datum, legs S, S, 2S, 2S, 3S, 3S, ... with 90 degree right turns;
  the first leg runs along ``start_heading_rad``.
- **Sector**: three equilateral triangles of side R = ``spacing_m`` through the datum with
  120 degree right turns (9 legs); legs 10-18 repeat it rotated 30 degrees to the right.
- **Parallel track**: a ``length x width`` rectangle whose corner is ``origin``, long side along
  the start heading, the area to the right of it. A transit leg reaches the start point S/2
  inside the corner, then lanes S apart run the length (S/2 short of each end), joined by
  crossovers.

``legs`` caps the number of segments; 0 means the pattern's natural length (9 for a sector, the
whole area for a parallel track; an expanding square has no natural end and needs ``legs >= 1``).
The C firmware (``firmware/pattern.c``) computes the same points in integer millimetres;
``vectors/pattern_vectors.json`` holds this module's answers for it to be checked against.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from . import protocol as P
from .errors import PatternError

__all__ = ["PatternKind", "SearchPattern", "waypoints", "leg_count", "MAX_LEGS",
           "pattern_from_message", "pattern_to_message"]

#: one byte on the wire
MAX_LEGS = 255
SECTOR_PASS_LEGS = 9


class PatternKind(enum.IntEnum):
    """Pattern kind; the values are the SEARCH message's kind byte."""

    EXPANDING_SQUARE = 1
    SECTOR = 2
    PARALLEL_TRACK = 3


@dataclass(frozen=True)
class SearchPattern:
    """One search pattern.

    Parameters
    ----------
    kind : PatternKind
    spacing_m : float
        Track spacing S (expanding square, parallel track) or sector radius R, metres, > 0.
    legs : int
        Segments to drive, 0..255 (0 = natural length; see module docstring).
    speed_mps : float
        Cruise speed along the legs, > 0.
    start_heading_rad : float
        Heading of the first leg (parallel track: of the long side) in the odometry frame.
    area_m : tuple of float, optional
        ``(length, width)`` of the parallel-track rectangle, metres, each >= ``spacing_m`` and <= 1000 m (the
        base's odometry spans +-2 km).
    """

    kind: PatternKind
    spacing_m: float
    legs: int = 0
    speed_mps: float = 0.3
    start_heading_rad: float = 0.0
    area_m: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "kind", PatternKind(self.kind))
        except ValueError as exc:
            raise PatternError(f"kind must be a PatternKind, got {self.kind!r}") from exc
        if not (math.isfinite(self.spacing_m) and 0.01 <= self.spacing_m <= 65.535):
            raise PatternError(f"spacing_m must be in [0.01, 65.535] m, got {self.spacing_m!r}")
        if not (isinstance(self.legs, int) and 0 <= self.legs <= MAX_LEGS):
            raise PatternError(f"legs must be an int in 0..{MAX_LEGS}, got {self.legs!r}")
        if not (math.isfinite(self.speed_mps) and 0.01 <= self.speed_mps <= 3.0):
            raise PatternError(f"speed_mps must be in [0.01, 3] m/s, got {self.speed_mps!r}")
        if not math.isfinite(self.start_heading_rad):
            raise PatternError("start_heading_rad must be finite")
        if self.kind == PatternKind.EXPANDING_SQUARE and self.legs < 1:
            raise PatternError("an expanding square needs legs >= 1 (it has no natural end)")
        if self.kind == PatternKind.SECTOR and self.legs > 2 * SECTOR_PASS_LEGS:
            raise PatternError(f"a sector search has at most {2 * SECTOR_PASS_LEGS} legs")
        if self.kind == PatternKind.PARALLEL_TRACK:
            if self.area_m is None:
                raise PatternError("a parallel track needs area_m=(length, width)")
            length, width = (float(v) for v in self.area_m)
            if not (math.isfinite(length) and math.isfinite(width)):
                raise PatternError("area_m must be finite")
            if length < self.spacing_m or width < self.spacing_m or max(length, width) > 1000:
                raise PatternError(
                    f"area_m sides must be >= spacing_m ({self.spacing_m}) and <= 1000 m, "
                    f"got {self.area_m}"
                )
            object.__setattr__(self, "area_m", (length, width))

    def quantized(self) -> "SearchPattern":
        """The pattern as the base sees it after the SEARCH message (mm, mm/s, mrad)."""
        h = round(_wrap(self.start_heading_rad) * 1000) / 1000
        area = None
        if self.area_m is not None:
            area = (round(self.area_m[0] * 1000) / 1000, round(self.area_m[1] * 1000) / 1000)
        return SearchPattern(
            self.kind, round(self.spacing_m * 1000) / 1000, self.legs,
            round(self.speed_mps * 1000) / 1000, h, area,
        )


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _local_points(p: SearchPattern) -> list[tuple[float, float]]:
    """Corner points in the pattern frame (u along the start heading, v to the left)."""
    s = p.spacing_m
    pts = [(0.0, 0.0)]
    if p.kind == PatternKind.EXPANDING_SQUARE:
        dirs = ((1, 0), (0, -1), (-1, 0), (0, 1))  # right turns
        u = v = 0.0
        for k in range(p.legs):
            du, dv = dirs[k % 4]
            n = k // 2 + 1
            u, v = u + du * n * s, v + dv * n * s
            pts.append((u, v))
        return pts
    if p.kind == PatternKind.SECTOR:
        # Vertex bearings (multiples of 30 degrees) of the two passes; 0 = the datum.
        one = (0, -60, None, 120, 60, None, -120, 180, None)
        seq = [(b, 0) for b in one] + [(b, -30) for b in one]
        n = p.legs or SECTOR_PASS_LEGS
        for bearing, rot in seq[:n]:
            if bearing is None:
                pts.append((0.0, 0.0))
            else:
                a = math.radians(bearing + rot)
                pts.append((s * math.cos(a), s * math.sin(a)))
        return pts
    length, width = p.area_m  # type: ignore[misc]
    lanes = max(1, int(math.floor(width / s + 1e-9)))
    near, far = s / 2, length - s / 2
    for i in range(lanes):
        v = -(s / 2 + i * s)
        a, b = (near, far) if i % 2 == 0 else (far, near)
        pts.append((a, v))
        pts.append((b, v))
    # The base's leg counter is one byte.
    return pts[: (p.legs or MAX_LEGS) + 1]


def leg_count(pattern: SearchPattern) -> int:
    """Number of legs (segments) the base will drive for ``pattern``."""
    return len(_local_points(pattern)) - 1


def waypoints(
    pattern: SearchPattern, origin: tuple[float, float] = (0.0, 0.0)
) -> list[tuple[float, float]]:
    """Corner points of ``pattern`` in the odometry frame, metres, starting with ``origin``.

    Returns
    -------
    list of (x, y)
        ``leg_count(pattern) + 1`` points; leg ``i`` runs from point ``i`` to point ``i + 1``.
    """
    h = pattern.start_heading_rad
    c, s = math.cos(h), math.sin(h)
    ox, oy = float(origin[0]), float(origin[1])
    return [(ox + u * c - v * s, oy + u * s + v * c) for u, v in _local_points(pattern)]


# --------------------------------------------------------------------------- on the wire


def pattern_from_message(msg: P.Search) -> SearchPattern:
    """The :class:`SearchPattern` a SEARCH message describes (raises ``PatternError``)."""
    try:
        kind = PatternKind(msg.kind)
    except ValueError as exc:
        raise PatternError(f"unknown pattern kind {msg.kind}") from exc
    area = None
    if kind == PatternKind.PARALLEL_TRACK:
        area = (msg.area_length_mm / 1000, msg.area_width_mm / 1000)
    return SearchPattern(
        kind, msg.spacing_mm / 1000, msg.legs, msg.speed_mm_s / 1000,
        msg.start_heading_mrad / 1000, area,
    )


def pattern_to_message(pattern: SearchPattern) -> P.Search:
    """The SEARCH message for ``pattern`` (values rounded to mm, mm/s and mrad)."""
    q = pattern.quantized()
    alen, awid = (0, 0)
    if q.area_m is not None:
        alen, awid = round(q.area_m[0] * 1000), round(q.area_m[1] * 1000)
    return P.Search(
        int(q.kind), round(q.spacing_m * 1000), q.legs, round(q.speed_mps * 1000),
        round(q.start_heading_rad * 1000), alen, awid,
    )
