"""Mission geometry from the config and coverage of a driven path."""

import numpy as np

from firmware_link.patterns import PatternKind
from robot.config import RobotConfig
from robot.mission import coverage, pattern_from_config, pattern_polyline, polyline_length


def test_expanding_square_from_default_config():
    p = pattern_from_config(RobotConfig())
    assert p.kind is PatternKind.EXPANDING_SQUARE
    pts = pattern_polyline(p)
    legs = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    np.testing.assert_allclose(legs[:6], [2, 2, 4, 4, 6, 6], atol=1e-6)


def test_coverage_full_partial_and_detour():
    pts = np.array([[0, 0], [4, 0], [4, 4]], float)
    assert polyline_length(pts) == 8
    assert coverage(pts, pts).share == 1.0
    half = np.array([[0, 0], [4, 0]], float)
    assert abs(coverage(pts, half).share - 0.5) < 0.06
    # a detour of 1 m sideways around x = 2 skips only its own stretch
    detour = np.array([[0, 0], [1.5, 0], [1.5, 1], [2.5, 1], [2.5, 0], [4, 0], [4, 4]], float)
    share = coverage(pts, detour, radius_m=0.35).share
    assert 0.85 < share < 0.97
    assert coverage(pts, np.empty((0, 2))).share == 0.0
