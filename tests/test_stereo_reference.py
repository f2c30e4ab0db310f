"""The fast matcher equals the pure-integer reference (perception.stereo_reference) bit for bit,
on real pairs and random images; the OpenCV calls whose exactness rests on floating point are
pinned against the integer rules over every input they can see; a golden digest pins the
default output on one real KITTI frame."""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception import stereo_reference as ref
from perception.errors import InputError
from perception.stereo import AGGREGATIONS, StereoMatcher, StereoParams, preset
from perception.stereo.matcher import _log_kernel

DATA = Path(__file__).parent / "data"
KITTI = DATA / "kitti"


def _grey(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    assert img is not None, path
    return img


def _texture(rng, shape, smooth):
    noise = rng.integers(0, 256, shape).astype(np.float32)
    img = cv2.GaussianBlur(noise, (0, 0), smooth)
    img = (img - img.min()) / max(float(img.max() - img.min()), 1e-6) * 255
    return np.clip(img, 0, 255).astype(np.uint8)


def _pairs():
    out = {}
    for i in ("000000", "000001"):
        out[f"kitti2015_{i}"] = (_grey(KITTI / f"k15_{i}_crop_left.png"), _grey(KITTI / f"k15_{i}_crop_right.png"))
    ol = _grey(DATA / "oakd-indoor" / "living_room_left.png")
    orr = _grey(DATA / "oakd-indoor" / "living_room_right.png")
    out["oakd_living_room"] = (ol[200:330, 150:510], orr[200:330, 150:510])
    rng = np.random.default_rng(14)
    a = _texture(rng, (90, 230), 1.2)
    m = np.float32([[1, 0, -9.4], [0, 1, 0]])
    b = cv2.warpAffine(a, m, (230, 90), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    b = cv2.add(b, rng.integers(0, 6, b.shape).astype(np.uint8))  # sensor noise
    out["random_shift"] = (a, b)
    out["random_unrelated"] = (_texture(rng, (70, 150), 0.8), _texture(rng, (70, 150), 0.8))
    return out


PAIRS = _pairs()
CONFIGS = {
    "default": {},
    "binomial": {"aggregation": "binomial"},
    "triangle": {"aggregation": "triangle"},
    "prefilter5": {"prefilter_size": 5, "log_gain": 3, "correlation_window_size": 11},
    "no_lr_no_subpixel": {"lr_tolerance": -1, "subpixel": False, "speckle_size": 0},
    "offset_plain_sad": {"min_disparity": 4, "certainty_threshold": 0.1, "cost_doublings": 0,
                         "correlation_window_size": 7, "log_gain": 0},
}


@pytest.mark.parametrize("config", list(CONFIGS))
@pytest.mark.parametrize("pair", list(PAIRS))
def test_fast_path_equals_integer_reference_bit_for_bit(pair, config):
    left, right = PAIRS[pair]
    n = 48 if left.shape[1] >= 200 else 32
    p = StereoParams(disparity_range=n, **CONFIGS[config])
    fast = StereoMatcher(p).match(left, right)
    slow = ref.match(left, right, p)
    assert fast.dtype == slow.dtype == np.int16
    diff = fast != slow
    assert not diff.any(), f"{int(diff.sum())} pixels differ, first at {np.argwhere(diff)[:3].tolist()}"
    # and the comparison is not vacuous: real pairs give disparities
    if pair != "random_unrelated":
        assert (fast != -32768).mean() > 0.2


VOLUME_CONFIGS = {
    "scanline": {},
    "scanline_vertical": {"scanline_paths": 2},
    "census_window_only": {"scanline_paths": 0, "correlation_window_size": 7, "census_radius": 1},
    "sad_scanline": {"cost": "sad", "correlation_window_size": 9, "log_gain": 6},
    "offset_certainty": {"min_disparity": 3, "uniqueness_ratio": 0, "certainty_threshold": 0.2,
                         "census_radius": 3, "subpixel": False},
}


@pytest.mark.parametrize("band_rows", [None, 37, 50])
def test_offset_range_and_row_bands_equal_the_reference(band_rows):
    """A range that starts above 0 and an 11-tap binomial window, whole or in row bands (the
    buffers reused for a shorter last band): bit for bit the reference."""
    left, right = PAIRS["kitti2015_000000"]
    for p in (StereoParams(disparity_range=45, min_disparity=3),
              StereoParams(disparity_range=45, aggregation="binomial", correlation_window_size=11),
              # the first slices already skip border columns (their buffers start stale)
              StereoParams(disparity_range=20, min_disparity=70, certainty_threshold=0.1)):
        m = StereoMatcher(p, band_rows=band_rows)
        slow, slow_conf = ref.match(left, right, p, with_confidence=True)
        for _ in range(2):  # fresh buffers, then reused ones
            fast, fast_conf = m.match_with_confidence(left, right)
            np.testing.assert_array_equal(fast, slow)
            np.testing.assert_array_equal(fast_conf, slow_conf)
        assert (slow != -32768).mean() > 0.05


@pytest.mark.parametrize("config", list(VOLUME_CONFIGS))
@pytest.mark.parametrize("pair", ["kitti2015_000001", "oakd_living_room", "random_shift"])
def test_cost_volume_path_equals_integer_reference_with_confidence(pair, config):
    left, right = PAIRS[pair]
    p = preset("scanline", disparity_range=32, **VOLUME_CONFIGS[config])
    threads = 2 if config == "scanline" else 1  # the two scanline directions in parallel
    m = StereoMatcher(p, threads=threads)
    try:
        fast, fast_conf = m.match_with_confidence(left, right)
    finally:
        m.close()
    slow, slow_conf = ref.match(left, right, p, with_confidence=True)
    np.testing.assert_array_equal(fast, slow)
    np.testing.assert_array_equal(fast_conf, slow_conf)
    assert (fast != -32768).mean() > 0.2


@pytest.mark.parametrize("pair", ["kitti2015_000000", "random_shift"])
def test_confidence_image_of_the_default_equals_the_reference(pair):
    left, right = PAIRS[pair]
    p = StereoParams(disparity_range=48)
    disp, conf = StereoMatcher(p).match_with_confidence(left, right)
    slow, slow_conf = ref.match(left, right, p, with_confidence=True)
    np.testing.assert_array_equal(disp, slow)
    np.testing.assert_array_equal(conf, slow_conf)
    assert conf.dtype == np.uint8 and conf.shape == left.shape
    np.testing.assert_array_equal(disp, StereoMatcher(p).match(left, right))
    # the certainty test is a threshold on this ratio: every kept pixel has conf >= 64 * 0.30
    assert conf[disp != -32768].min() >= int(64 * 0.30)
    assert np.unique(conf).size > 20


def test_unknown_preset_is_named():
    with pytest.raises(InputError, match="unknown stereo preset 'fast'"):
        preset("fast")


def test_every_stage_of_the_reference_matches_the_fast_stage():
    left = PAIRS["kitti2015_000000"][0]
    p = StereoParams(disparity_range=48)
    m = StereoMatcher(p)
    np.testing.assert_array_equal(m.enhance(left), ref.enhance(left, p))
    rng = np.random.default_rng(2)
    for agg in AGGREGATIONS:
        for w in (3, 5, 9, 15):
            q = StereoParams(correlation_window_size=w, aggregation=agg)
            mq = StereoMatcher(q)
            a8 = rng.integers(0, 256, (40, 70)).astype(np.uint8)
            a16 = rng.integers(0, 65536, (40, 70)).astype(np.uint16)
            np.testing.assert_array_equal(mq._aggregate(a8, np.empty_like(a8), np.empty_like(a8)),
                                          ref.aggregate(a8, q, 255))
            np.testing.assert_array_equal(mq._aggregate(a16, np.empty_like(a16), np.empty_like(a16)),
                                          ref.aggregate(a16, q, 65535))


# -- OpenCV calls whose exactness rests on floating point: pinned over their whole domain ----


@pytest.mark.parametrize("size", [3, 5])
def test_log_superposition_equals_round_half_even_for_every_input(size):
    """cv2.addWeighted(I, 1, LoG, -gain/norm) for every uint8 I, every int16 LoG value, every gain."""
    _, norm = _log_kernel(size)
    shift = norm.bit_length() - 1
    img = np.repeat(np.arange(256, dtype=np.int16), 65536).reshape(256, 65536)
    lap = np.ascontiguousarray(np.broadcast_to(np.arange(-32768, 32768, dtype=np.int16), (256, 65536)))
    for gain in range(1, 9):
        fast = cv2.addWeighted(img, 1.0, lap, -gain / norm, 0.0, dtype=cv2.CV_8U)
        v = norm * img.astype(np.int32) - gain * lap.astype(np.int32)
        # round half to even by shifts: add just under a half, plus one when the quotient is odd
        want = np.clip((v + (norm // 2 - 1) + ((v >> shift) & 1)) >> shift, 0, 255)
        assert np.array_equal(fast, want), gain
    # the shift rule is the reference's rule
    few = v[::17, ::257].astype(np.int64)
    np.testing.assert_array_equal((few + (norm // 2 - 1) + ((few >> shift) & 1)) >> shift,
                                  ref.div_round_half_even(few, np.full_like(few, norm)))


@pytest.mark.parametrize("size", [3, 5])
def test_log_filter_is_exact_in_float32_and_equals_the_integer_kernel(size):
    k, _ = _log_kernel(size)
    ki, _ = ref._log_kernel_int(size)
    np.testing.assert_array_equal(k.astype(np.int64), ki)
    # every partial sum of integer products is an integer below 2**24: float32 cannot round
    assert np.abs(ki).sum() * 255 < 2**24
    # the extreme images (checkerboards of 0 and 255 saturate the int16 output) and a real one
    rng = np.random.default_rng(size)
    cb = (np.indices((40, 60)).sum(axis=0) % 2 * 255).astype(np.uint8)
    for img in (cb, 255 - cb, rng.integers(0, 256, (40, 60)).astype(np.uint8),
                PAIRS["kitti2015_000001"][0]):
        lap = cv2.filter2D(img, cv2.CV_16S, k, borderType=cv2.BORDER_REPLICATE)
        r = ki.shape[0] // 2
        pad = np.pad(img.astype(np.int64), r, mode="edge")
        h, w = img.shape
        want = sum(int(ki[dy, dx]) * pad[dy:dy + h, dx:dx + w]
                   for dy in range(ki.shape[0]) for dx in range(ki.shape[1]))
        np.testing.assert_array_equal(lap, np.clip(want, -32768, 32767))


def test_subpixel_division_equals_round_half_even_for_every_input():
    """cv2.divide on int16 as the matcher calls it: num = (c- - c+) * 8, den = c- + c+ - 2 c0."""
    num = (np.arange(-255, 256, dtype=np.int16) * 8)[:, None]
    den = np.arange(-510, 511, dtype=np.int16)[None, :]
    num, den = np.broadcast_arrays(num, den)
    fast = cv2.divide(np.ascontiguousarray(num), np.ascontiguousarray(den))
    np.testing.assert_array_equal(fast, ref.div_round_half_even(num, den))


@pytest.mark.parametrize("k", [3, 5, 7, 9])
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_box_blur_rounds_every_window_sum_to_nearest(k, dtype):
    """cv2.blur (the box passes) for every window sum a k x k window of the dtype can hold."""
    top = 255 if dtype == np.uint8 else 65535
    step = 1 if dtype == np.uint8 else 97  # 16-bit sums: a dense comb, not all 4e9
    sums = np.arange(0, top * k * k + 1, step, dtype=np.int64)
    # one k x k tile per sum; the tile's centre pixel sees exactly its own tile
    base, extra = np.divmod(sums, k * k)
    tiles = np.repeat(base[:, None], k * k, axis=1)
    tiles[np.arange(k * k)[None, :] < extra[:, None]] += 1
    img = tiles.reshape(-1, k, k).transpose(1, 0, 2).reshape(k, -1).astype(dtype)
    out = cv2.blur(img, (k, k), borderType=cv2.BORDER_REPLICATE)
    centres = out[k // 2, k // 2::k].astype(np.int64)
    np.testing.assert_array_equal(centres, (2 * sums + k * k) // (2 * k * k))


# -- golden digest ------------------------------------------------------------------------------

#: sha256 of the default matcher's disparity (128 disparities, int16 bytes) on KITTI raw frame
#: 60 (tests/data/kitti/raw_0060_*.png). Recorded from the matcher the shipped classifier was
#: trained on; a change here changes the classifier's features.
GOLDEN_KITTI_RAW_0060 = "00c0dea752da24a3d1a613fb4075d57bdf66e45b6a98f5a16b1419e60a9c999c"


def test_golden_digest_of_the_default_matcher_on_a_real_kitti_frame():
    left, right = _grey(KITTI / "raw_0060_left.png"), _grey(KITTI / "raw_0060_right.png")
    disp = StereoMatcher(StereoParams(disparity_range=128)).match(left, right)
    assert (disp != -32768).mean() > 0.2
    assert hashlib.sha256(disp.tobytes()).hexdigest() == GOLDEN_KITTI_RAW_0060
