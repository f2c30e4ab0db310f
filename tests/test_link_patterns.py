"""Search-pattern geometry: IAMSAR properties, validation, and the checked-in vectors."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_link.tools import gen_vectors
from firmware_link.errors import PatternError
from firmware_link.patterns import PatternKind, SearchPattern, leg_count, waypoints
from firmware_link.patterns import pattern_from_message, pattern_to_message

VEC = json.loads((gen_vectors.VECTOR_DIR / "pattern_vectors.json").read_text())


def _legs(pts):
    return [math.dist(a, b) for a, b in zip(pts, pts[1:])]


def _turns(pts):
    out = []
    for a, b, c in zip(pts, pts[1:], pts[2:]):
        h1 = math.atan2(b[1] - a[1], b[0] - a[0])
        h2 = math.atan2(c[1] - b[1], c[0] - b[0])
        out.append((h2 - h1 + math.pi) % (2 * math.pi) - math.pi)
    return out


def test_vectors_file_is_current():
    assert json.loads(gen_vectors.render()["pattern_vectors.json"]) == VEC


@settings(max_examples=60, deadline=None)
@given(s=st.floats(0.1, 20), legs=st.integers(1, 60), h=st.floats(-7, 7),
       ox=st.floats(-100, 100), oy=st.floats(-100, 100))
def test_expanding_square(s, legs, h, ox, oy):
    pts = waypoints(SearchPattern(PatternKind.EXPANDING_SQUARE, s, legs, 0.5, h), (ox, oy))
    assert pts[0] == pytest.approx((ox, oy))
    assert len(pts) == legs + 1
    assert _legs(pts) == pytest.approx([(k // 2 + 1) * s for k in range(legs)])
    assert _turns(pts) == pytest.approx([-math.pi / 2] * (legs - 1), abs=1e-9)
    h1 = math.atan2(pts[1][1] - oy, pts[1][0] - ox)
    assert math.cos(h1 - h) == pytest.approx(1.0)


@pytest.mark.parametrize("legs", [0, 9, 4, 18])
def test_sector(legs):
    r = 2.5
    pts = waypoints(SearchPattern(PatternKind.SECTOR, r, legs, 0.5, 0.3), (1.0, -2.0))
    n = legs or 9
    assert len(pts) == n + 1
    assert _legs(pts) == pytest.approx([r] * n)
    # 120 degree right turns, except where the track runs straight on through the datum
    for k, t in enumerate(_turns(pts)):
        at = k + 1  # the point where this turn happens
        want = -2 * math.pi / 3
        if at % 3 == 0:  # straight on through the datum; into the second pass: 30 deg right
            want = -math.pi / 6 if at == 9 else 0.0
        assert t == pytest.approx(want, abs=1e-9)
    for k, p in enumerate(pts):
        d = math.dist(p, (1.0, -2.0))
        assert d == pytest.approx(0.0 if k % 3 == 0 else r, abs=1e-9)
    if legs == 18:  # second pass rotated 30 degrees to the right
        a1 = math.atan2(pts[1][1] + 2, pts[1][0] - 1)
        a10 = math.atan2(pts[10][1] + 2, pts[10][0] - 1)
        assert (a10 - a1 + math.pi) % (2 * math.pi) - math.pi == pytest.approx(-math.pi / 6)


@settings(max_examples=60, deadline=None)
@given(s=st.floats(0.2, 5), length=st.floats(5, 80), width=st.floats(5, 25), h=st.floats(-4, 4))
def test_parallel_track_covers_the_area(s, length, width, h):
    p = SearchPattern(PatternKind.PARALLEL_TRACK, s, 0, 0.5, h, (length, width))
    pts = waypoints(p)
    c, sn = math.cos(h), math.sin(h)
    local = [(x * c + y * sn, -x * sn + y * c) for x, y in pts]  # back to (u, v)
    lanes = int(math.floor(width / s + 1e-9))
    assert len(pts) == 2 * lanes + 1
    assert local[1] == pytest.approx((s / 2, -s / 2), abs=1e-9)
    for u, v in local[1:]:
        assert s / 2 - 1e-9 <= u <= length - s / 2 + 1e-9
        assert -width + s / 2 - 1e-9 <= v <= -s / 2 + 1e-9
    # two points per lane, lanes S apart: v = -(S/2 + k S)
    ks = [round((-v - s / 2) / s) for _, v in local[1:]]
    for (_, v), k in zip(local[1:], ks):
        assert v == pytest.approx(-(s / 2 + k * s), abs=1e-9)
    assert sorted(ks) == sorted(list(range(lanes)) * 2)
    assert leg_count(p) == 2 * lanes


def test_parallel_track_is_capped_at_255_legs():
    p = SearchPattern(PatternKind.PARALLEL_TRACK, 0.1, 0, 0.5, 0.0, (10.0, 100.0))
    assert leg_count(p) == 255  # the base's leg counter is one byte


@pytest.mark.parametrize(
    "kw",
    [
        dict(kind=PatternKind.EXPANDING_SQUARE, spacing_m=1.0, legs=0),
        dict(kind=PatternKind.EXPANDING_SQUARE, spacing_m=0.0, legs=3),
        dict(kind=PatternKind.EXPANDING_SQUARE, spacing_m=float("nan"), legs=3),
        dict(kind=PatternKind.SECTOR, spacing_m=1.0, legs=19),
        dict(kind=PatternKind.PARALLEL_TRACK, spacing_m=1.0),
        dict(kind=PatternKind.PARALLEL_TRACK, spacing_m=2.0, area_m=(10, 1.0)),
        dict(kind=PatternKind.SECTOR, spacing_m=1.0, speed_mps=0),
        dict(kind=7, spacing_m=1.0, legs=3),
        dict(kind=PatternKind.EXPANDING_SQUARE, spacing_m=1.0, legs=256),
    ],
)
def test_invalid_patterns_raise_pattern_error(kw):
    with pytest.raises(PatternError):
        SearchPattern(**kw)


@pytest.mark.parametrize("case", VEC["cases"], ids=lambda c: f"{c['kind']}-{c['spacing_mm']}")
def test_message_round_trip_keeps_vector_geometry(case):
    """SEARCH message -> pattern -> waypoints reproduces the vector (what the base computes)."""
    from firmware_link.protocol import Search

    msg = Search(case["kind_code"], case["spacing_mm"], case["legs"], case["speed_mm_s"],
                 case["start_heading_mrad"], case["area_length_mm"], case["area_width_mm"])
    pat = pattern_from_message(msg)
    assert pattern_to_message(pat) == msg
    ox, oy = (v / 1000 for v in case["origin_mm"])
    pts = [[round(x * 1000), round(y * 1000)] for x, y in waypoints(pat, (ox, oy))]
    assert pts == case["waypoints_mm"]
