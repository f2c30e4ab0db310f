"""Search-pattern missions: the pattern from the configuration, and how much of it was covered.

The geometry itself lives in :mod:`firmware_link.patterns` (one definition shared with the
simulated base and checked against the C firmware); this module turns a
:class:`~robot.config.RobotConfig` into a pattern and measures coverage of the driven path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware_link.patterns import PatternKind, SearchPattern, waypoints

from .config import RobotConfig

_KINDS = {
    "expanding-square": PatternKind.EXPANDING_SQUARE,
    "sector": PatternKind.SECTOR,
    "parallel-track": PatternKind.PARALLEL_TRACK,
}


def pattern_from_config(cfg: RobotConfig) -> SearchPattern:
    """The :class:`SearchPattern` that ``stereotrav run`` sends to the base."""
    kind = _KINDS[cfg.mission]
    area = (cfg.area_length, cfg.area_width) if kind is PatternKind.PARALLEL_TRACK else None
    return SearchPattern(kind=kind, spacing_m=cfg.spacing, legs=cfg.legs, speed_mps=cfg.speed,
                         start_heading_rad=cfg.start_heading, area_m=area)


def pattern_polyline(pattern: SearchPattern, origin=(0.0, 0.0)) -> np.ndarray:
    """Waypoints as an ``(N, 2)`` array, metres, odometry frame."""
    return np.asarray(waypoints(pattern, origin), dtype=np.float64)


def polyline_length(points: np.ndarray) -> float:
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def _resample(points: np.ndarray, step: float) -> np.ndarray:
    out = [points[0]]
    for a, b in zip(points[:-1], points[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        t = np.linspace(0, 1, n + 1)[1:, None]
        out.extend(a + t * (b - a))
    return np.asarray(out)


@dataclass(frozen=True)
class Coverage:
    """Share of the pattern's length that the robot passed within ``radius_m`` of."""

    share: float
    pattern_length_m: float
    driven_length_m: float
    radius_m: float


def coverage(pattern_points: np.ndarray, path: np.ndarray, radius_m: float = 0.35,
             step_m: float = 0.05) -> Coverage:
    """Coverage of the polyline ``pattern_points`` by the driven ``path`` (both ``(N, 2)``).

    The pattern is sampled every ``step_m``; a sample counts when some point of the (also
    resampled) path lies within ``radius_m``: detours around obstacles lose only the stretch
    they skipped.
    """
    pattern_points = np.asarray(pattern_points, dtype=np.float64)
    path = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    total = polyline_length(pattern_points)
    if total == 0 or len(path) == 0:
        return Coverage(0.0, total, polyline_length(path), radius_m)
    samples = _resample(pattern_points, step_m)
    dense = _resample(path, step_m) if len(path) > 1 else path
    covered = np.zeros(len(samples), bool)
    for start in range(0, len(dense), 2048):  # bounded memory for long runs
        chunk = dense[start:start + 2048]
        d2 = ((samples[:, None, :] - chunk[None, :, :]) ** 2).sum(axis=2)
        covered |= (d2 <= radius_m ** 2).any(axis=1)
    return Coverage(float(covered.mean()), total, polyline_length(path), radius_m)


def leg_remaining_m(status, pattern: SearchPattern | None) -> float | None:
    """What is left of the leg the base drives (metres), from its STATUS (``leg``,
    ``along_mm``) and the pattern it was given; None when either is unknown."""
    legs = _leg(status, pattern)
    if legs is None:
        return None
    pts, leg = legs
    (ax, ay), (bx, by) = pts[leg], pts[leg + 1]
    return float(np.hypot(bx - ax, by - ay)) - int(getattr(status, "along_mm", 0)) / 1000.0


def inside_side(status, pattern: SearchPattern | None) -> float | None:
    """Which side of the current leg the pattern turns to at its end: +1 left, -1 right (the
    side its other legs lie on); None for the last leg or when unknown."""
    legs = _leg(status, pattern)
    if legs is None or legs[1] + 2 >= len(legs[0]):
        return None
    pts, leg = legs
    a, b, c = (np.asarray(pts[i], float) for i in (leg, leg + 1, leg + 2))
    u, w = b - a, c - b
    cross = float(u[0] * w[1] - u[1] * w[0])
    return None if abs(cross) < 1e-9 else (1.0 if cross > 0 else -1.0)


def leg_line(status, pattern: SearchPattern | None):
    """``((ax, ay), (bx, by))``: the ends of the leg the base drives (odometry frame), or None."""
    legs = _leg(status, pattern)
    return None if legs is None else (tuple(legs[0][legs[1]]), tuple(legs[0][legs[1] + 1]))


def _leg(status, pattern: SearchPattern | None):
    if status is None or pattern is None:
        return None
    pts = waypoints(pattern)
    leg = int(getattr(status, "leg", -1))
    return (pts, leg) if 0 <= leg < len(pts) - 1 else None
