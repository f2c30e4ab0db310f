"""The Kostavelis fixed-point matcher: accuracy on real ground truth, properties on synthetic
shifts, and every validation error."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest

from perception import disparity as fmt
from perception.baselines import match_opencv
from perception.tools.bench_stereo import accuracy
from perception.errors import InputError
from perception.stereo import StereoMatcher, StereoParams, compute_disparity


@pytest.mark.parametrize("aggregation", ["box", "triangle"])
def test_motorcycle_coverage_and_bad2_versus_stereobm(motorcycle, aggregation):
    left, right, gt = motorcycle
    p = StereoParams(disparity_range=64, aggregation=aggregation)
    ours = accuracy(compute_disparity(left, right, p), gt)
    bm = accuracy(match_opencv(left, right, "bm", 64), gt)
    assert ours["coverage"] >= 0.80, ours
    assert ours["bad2"] <= bm["bad2"], (ours, bm)


def test_triangle_aggregation_is_one_box_pass_fewer_with_the_same_window():
    for window in (7, 9, 11, 15):
        box = StereoMatcher(StereoParams(correlation_window_size=window))._passes
        tri = StereoMatcher(StereoParams(correlation_window_size=window, aggregation="triangle"))._passes
        assert len(tri) == len(box) - 1 == 2
        assert sum(-k - 1 for k in tri) == sum(-k - 1 for k in box) == window - 1  # same taps


def _texture(rng, shape, smooth=1.0):
    noise = rng.integers(0, 256, shape).astype(np.float32)
    img = cv2.GaussianBlur(noise, (0, 0), smooth)
    img = (img - img.min()) / (img.max() - img.min()) * 230 + 10
    return img


def _shift(img, d):
    """Right view of a fronto-parallel plane at disparity d: x_right = x_left - d."""
    m = np.float32([[1, 0, -d], [0, 1, 0]])
    return cv2.warpAffine(img, m, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC,
                          borderMode=cv2.BORDER_REFLECT)


@pytest.mark.parametrize("d_true", [0.0, 7.0, 12.5, 20.25, 33.75, 47.0])
def test_constant_shift_recovered_within_quarter_pixel(d_true):
    rng = np.random.default_rng(int(d_true * 4))
    left_f = _texture(rng, (120, 200))
    right_f = _shift(left_f, d_true)
    left = np.clip(left_f, 0, 255).astype(np.uint8)
    right = np.clip(right_f, 0, 255).astype(np.uint8)
    disp = compute_disparity(left, right, StereoParams(disparity_range=64))
    d = fmt.to_float(disp)
    inner = d[10:-10, 70:-10]  # away from the borders the shift leaves
    valid = np.isfinite(inner)
    assert valid.mean() > 0.9
    assert np.median(np.abs(inner[valid] - d_true)) <= 0.25
    assert np.mean(np.abs(inner[valid] - d_true) <= 0.25) > 0.8


def test_untextured_area_is_rejected_by_certainty():
    rng = np.random.default_rng(3)
    left = np.clip(_texture(rng, (100, 200)), 0, 255).astype(np.uint8)
    left[:, 100:] = 128  # a flat wall: every disparity matches equally well
    right = np.clip(_shift(left.astype(np.float32), 9.0), 0, 255).astype(np.uint8)
    d = fmt.to_float(compute_disparity(left, right, StereoParams(disparity_range=32)))
    flat = d[10:-10, 145:-10]  # farther than the search range from the textured part
    textured = d[10:-10, 50:90]
    assert np.isfinite(flat).mean() < 0.02
    assert np.isfinite(textured).mean() > 0.9


def test_certainty_threshold_is_monotone(motorcycle):
    left, right, _ = motorcycle
    left, right = left[:200, :400], right[:200, :400]
    cov = [
        fmt.valid_mask(compute_disparity(left, right, StereoParams(certainty_threshold=t,
                                                                   speckle_size=0))).mean()
        for t in (0.0, 0.3, 1.0)
    ]
    assert cov[0] > cov[1] > cov[2]


@pytest.mark.parametrize("aggregation", ["box", "triangle", "binomial"])
@pytest.mark.parametrize("window", [3, 5, 7, 9, 11, 15])
def test_aggregation_kernels_have_the_window_size_and_unit_gain(aggregation, window):
    m = StereoMatcher(StereoParams(correlation_window_size=window, aggregation=aggregation))
    impulse = np.zeros((41, 41), np.uint8)
    impulse[20, 20] = 255 - 255 % 45  # divisible by every normalisation used, so no rounding
    out = m._aggregate(impulse.copy(), np.empty_like(impulse), np.empty_like(impulse)).astype(int)
    rows = np.flatnonzero(out.sum(axis=1))
    assert rows[-1] - rows[0] + 1 <= window          # support no wider than the window
    assert out[20, 20] == out.max()                  # centre-weighted
    np.testing.assert_array_equal(out, out.T)        # separable and symmetric
    assert abs(out.sum() - impulse.sum()) <= 0.1 * impulse.sum()


def test_colour_input_is_converted_once_and_matches_grey():
    rng = np.random.default_rng(5)
    grey = np.clip(_texture(rng, (80, 160)), 0, 255).astype(np.uint8)
    right = np.clip(_shift(grey.astype(np.float32), 5.0), 0, 255).astype(np.uint8)
    bgr_l, bgr_r = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR), cv2.cvtColor(right, cv2.COLOR_GRAY2BGR)
    p = StereoParams(disparity_range=16)
    np.testing.assert_array_equal(compute_disparity(bgr_l, bgr_r, p), compute_disparity(grey, right, p))


def test_matcher_reuses_buffers_across_sizes():
    rng = np.random.default_rng(8)
    m = StereoMatcher(StereoParams(disparity_range=16))
    for shape in ((60, 100), (80, 120), (60, 100)):
        left = np.clip(_texture(rng, shape), 0, 255).astype(np.uint8)
        right = np.clip(_shift(left.astype(np.float32), 4.0), 0, 255).astype(np.uint8)
        out = m.match(left, right)
        assert out.shape == shape and out.dtype == np.int16


# -- validation -------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, match", [
    ({"correlation_window_size": 8}, "odd"),
    ({"correlation_window_size": 1}, ">= 3"),
    ({"disparity_range": 1}, ">= 2"),
    ({"disparity_range": 300}, "<= 256"),
    ({"min_disparity": -4}, ">= 0"),
    ({"min_disparity": 2040, "disparity_range": 16}, "int16"),
    ({"certainty_threshold": -0.1}, r"\[0, 10\]"),
    ({"prefilter_size": 7}, "3 or 5"),
    ({"cost_doublings": 5}, "0..4"),
    ({"aggregation": "mean"}, "one of"),
    ({"log_gain": 9}, "0..8"),
    ({"speckle_size": -1}, ">= 0"),
    ({"disparity_range": 64.0}, "integer"),
])
def test_bad_parameters_are_named(kwargs, match):
    with pytest.raises(InputError, match=match) as exc:
        StereoParams(**kwargs)
    assert next(iter(kwargs)) in str(exc.value) or "StereoParams" in str(exc.value)


def test_images_of_different_size_are_refused():
    with pytest.raises(InputError, match="differ in size"):
        compute_disparity(np.zeros((50, 100), np.uint8), np.zeros((50, 101), np.uint8))


def test_wrong_dtype_is_refused():
    with pytest.raises(InputError, match="uint8"):
        compute_disparity(np.zeros((50, 100), np.uint16), np.zeros((50, 100), np.uint16))


def test_wrong_channel_count_is_refused():
    with pytest.raises(InputError, match="channels"):
        compute_disparity(np.zeros((50, 100, 2), np.uint8), np.zeros((50, 100, 2), np.uint8))


def test_non_array_is_refused():
    with pytest.raises(InputError, match="numpy array"):
        compute_disparity([[0]], np.zeros((50, 100), np.uint8))


def test_range_too_large_for_width_is_refused():
    with pytest.raises(InputError, match="do not fit an image 60 px wide"):
        compute_disparity(np.zeros((50, 60), np.uint8), np.zeros((50, 60), np.uint8),
                          StereoParams(disparity_range=64))


def test_image_smaller_than_window_is_refused():
    with pytest.raises(InputError, match="smaller than the correlation window"):
        compute_disparity(np.zeros((5, 100), np.uint8), np.zeros((5, 100), np.uint8),
                          StereoParams(disparity_range=16))


@pytest.mark.parametrize("threads, band_rows", [(1, 5), (1, 33), (2, None), (2, 9), (3, 40)])
def test_row_bands_and_threads_change_no_output_bit(motorcycle, threads, band_rows):
    left, right, _ = motorcycle
    left, right = left[:150, :400], right[:150, :400]
    for params in (StereoParams(disparity_range=48), StereoParams(disparity_range=48, aggregation="binomial",
                                                                  correlation_window_size=11),
                   StereoParams(disparity_range=48, aggregation="triangle")):
        whole = StereoMatcher(params, band_rows=150).match(left, right)
        m = StereoMatcher(params, threads=threads, band_rows=band_rows)
        try:
            np.testing.assert_array_equal(m.match(left, right), whole)
            np.testing.assert_array_equal(m.match(left, right), whole)  # buffers reused
        finally:
            m.close()


@pytest.mark.parametrize("threads, band_rows", [(2, None), (3, 40)])
def test_worker_processes_change_no_output_bit_and_end_on_close(motorcycle, threads, band_rows):
    """processes=True: disparity and confidence bit for bit the one-thread matcher's, for two
    parameter sets and two image sizes (the workers restart for the new size); a SIGINT to a
    worker does not end it (Ctrl-C is the caller's); close() ends every worker."""
    import os
    import signal

    left, right, _ = motorcycle
    for params in (StereoParams(disparity_range=48),
                   StereoParams(disparity_range=32, min_disparity=5, aggregation="triangle",
                                prefilter_size=5, log_gain=3, speckle_size=30)):
        m = StereoMatcher(params, threads=threads, band_rows=band_rows, processes=True)
        try:
            for rows, cols in ((150, 400), (123, 300)):
                l, r = left[:rows, :cols].copy(), right[:rows, :cols].copy()
                want = StereoMatcher(params).match_with_confidence(l, r)
                for _ in range(2):  # shared buffers reused
                    got = m.match_with_confidence(l, r)
                    np.testing.assert_array_equal(got[0], want[0])
                    np.testing.assert_array_equal(got[1], want[1])
                np.testing.assert_array_equal(m.match(l, r), want[0])
                assert (want[0] != fmt.INVALID).mean() > 0.3
            workers = list(m._procs.procs)
            assert len(workers) == threads - 1 and all(p.is_alive() for p in workers)
            os.kill(workers[0].pid, signal.SIGINT)
            np.testing.assert_array_equal(m.match(l, r), want[0])
        finally:
            m.close()
        assert not any(p.is_alive() for p in workers)


def test_the_callers_share_of_rows_changes_no_output_bit(motorcycle):
    """processes=True moves rows between the caller and the worker after each match (by CPU
    time); wherever the cut falls -- a few rows, a third, past the middle -- disparity and
    confidence are the one-thread matcher's, bit for bit."""
    left, right, _ = motorcycle
    l, r = left[:160, :400].copy(), right[:160, :400].copy()
    params = StereoParams(disparity_range=48, speckle_size=40)
    want = StereoMatcher(params).match_with_confidence(l, r)
    m = StereoMatcher(params, threads=2, processes=True)
    try:
        m.match(l, r)
        seen = set()
        for share, cut in ((1, 120), (16, 3), (53, 40), (80, 80), (111, 150), (150, 60)):
            m._procs.caller_rows = share
            m._procs.speckle_at = cut  # the speckle filter's own cut, anywhere too
            got = m.match_with_confidence(l, r)
            seen.add(m.caller_rows)
            np.testing.assert_array_equal(got[0], want[0])
            np.testing.assert_array_equal(got[1], want[1])
        assert len(seen) >= 5  # the cut did move
        assert (want[0] != fmt.INVALID).mean() > 0.3
    finally:
        m.close()


def test_balance_gives_rows_to_the_process_that_waits():
    """ProcessBands.balance: the caller busier than its worker gives up rows, an idle caller
    takes rows, equal times leave the split; damped, and never past half / one and a half of
    an equal share."""
    from perception.stereo.procs import ProcessBands

    pb = object.__new__(ProcessBands)
    pb.shape, pb.procs = (400, 640), [None]
    pb.caller_rows = 200.0
    pb.balance(0.0088, [0.0080])  # caller 10 % busier: ~10 rows to the worker, halved
    assert 190 < pb.caller_rows < 199
    before = pb.caller_rows
    pb.balance(0.008, [0.008])
    assert pb.caller_rows == before
    pb.balance(0.004, [0.012])  # an idle caller takes rows
    assert pb.caller_rows > before
    for _ in range(50):
        pb.balance(0.020, [0.001])
    assert pb.caller_rows == 100.0  # half an equal share at least
    assert [b - a for a, b in pb.spans(16)] == [100, 300]
    pb.caller_rows = 3
    assert pb.spans(16)[0] == (0, 16)


def test_balance_speckle_moves_the_filters_cut_towards_the_idle_process():
    """ProcessBands.balance_speckle: the caller's filter slower than the worker's moves the cut
    up (fewer rows for the caller), faster moves it down, equal leaves it; damped, and kept
    within a quarter and three quarters of the rows."""
    from perception.stereo.procs import ProcessBands

    pb = object.__new__(ProcessBands)
    pb.shape, pb.procs = (400, 640), [None]
    pb.speckle_at = None
    assert pb.speckle_cut(190) == 190  # starts at the match's cut
    pb.balance_speckle(0.0011, 0.0009)  # caller 20 % slower: ~40 rows' worth, halved
    assert 175 < pb.speckle_at < 190
    before = pb.speckle_at
    pb.balance_speckle(0.001, 0.001)
    assert pb.speckle_at == before
    pb.balance_speckle(0.0008, 0.0012)
    assert pb.speckle_at > before
    for _ in range(60):
        pb.balance_speckle(0.0001, 0.002)
    assert pb.speckle_at == 300.0 and pb.speckle_cut(0) == 300


def test_the_workers_start_delay_counts_in_the_balance_capped(motorcycle):
    """ProcessBands.start_delay: the median of the last 9 measured delays between sending a
    match and the worker starting it (wall clock), at most 0.15 ms; a real match measures one."""
    from perception.stereo.procs import ProcessBands

    pb = object.__new__(ProcessBands)
    assert pb.start_delay() == 0.0
    pb._late = [0.00005, 0.00007, 0.004]
    assert pb.start_delay() == 0.00007
    pb._late = [0.003] * 5
    assert pb.start_delay() == 0.00015
    pb._late = [0.00004, 0.00008]  # an even count: the mean of the middle two
    assert pb.start_delay() == pytest.approx(0.00006)
    left, right, _ = motorcycle
    m = StereoMatcher(StereoParams(disparity_range=32), threads=2, processes=True)
    try:
        for _ in range(3):
            m.match(left[:100, :300].copy(), right[:100, :300].copy())
        assert len(m._procs._late) == 3 and all(x >= 0 for x in m._procs._late)
        assert 0.0 <= m._procs.start_delay() <= 0.00015
    finally:
        m.close()


def test_the_workers_pipe_frames_round_trip():
    """The raw frames on the workers' pipes (jobs, answers, errors) decode to what was sent,
    also when the reader gets them in pieces."""
    import os

    from perception.stereo import procs

    jobs = [("match", [(0, 7), (7, 400)], True), ("match", [(194, 400)], False),
            ("speckle", 201, 400), None]
    r, w = os.pipe()
    try:
        for job in jobs:
            os.write(w, procs._encode(job))
            assert procs._decode_job(r) == job
        procs._answer(w, 0.0093, 1.5, 1.75)
        procs._answer(w, error="ValueError: bad rows")
        assert procs._read_answer(r) == (0.0093, 1.5, 1.75)
        assert procs._read_answer(r) == "ValueError: bad rows"
        frame = procs._encode(jobs[0])
        os.write(w, frame[:5])  # a short read: the rest follows
        os.write(w, frame[5:])
        assert procs._decode_job(r) == jobs[0]
        os.close(w)
        w = -1
        with pytest.raises(EOFError):
            procs._decode_job(r)
    finally:
        os.close(r)
        if w >= 0:
            os.close(w)


@pytest.mark.parametrize("size", [3, 20, 100])
def test_speckle_filter_in_row_bands_equals_the_whole_image_filter(size):
    """speckle_rows and speckle_span (the worker processes' share of the speckle filter) give
    exactly the rows of OpenCV's filter on the whole image, on disparity maps made of regions of every size --
    tall thin ones that cross the cut rows included -- for cuts anywhere."""
    from perception.stereo.procs import speckle_rows, speckle_span

    rng = np.random.default_rng(size)
    removed = 0
    for _trial in range(6):
        rows, cols = int(rng.integers(60, 260)), int(rng.integers(20, 90))
        # blocky random disparities: region sizes from 1 pixel to whole bands; some INVALID
        cell = int(rng.integers(1, 5))
        small = rng.integers(0, 6, (rows // cell + 1, cols // cell + 1)) * 5 * fmt.DPP
        disp = np.kron(small, np.ones((cell, cell), np.int64))[:rows, :cols].astype(np.int16)
        disp[:, int(rng.integers(0, cols))] = 123  # a one-pixel-wide column crossing every cut
        disp[:, :3] = 777  # a large region that every window cuts
        disp[rng.random((rows, cols)) < 0.05] = fmt.INVALID
        whole = disp.copy()
        cv2.filterSpeckles(whole, fmt.INVALID, size, 4 * fmt.DPP)
        removed += int((whole != disp).sum())
        assert (whole != fmt.INVALID).any()
        cuts = sorted({0, rows, *rng.integers(1, rows, 3).tolist()})
        got = np.vstack([speckle_rows(disp, a, b, size, 4 * fmt.DPP) for a, b in zip(cuts, cuts[1:])])
        np.testing.assert_array_equal(got, whole)
        for margin in (0, 2, size // 2, 16):  # the short window and its check of cut regions
            got = np.vstack([speckle_span(disp, a, b, size, 4 * fmt.DPP, margin)
                             for a, b in zip(cuts, cuts[1:])])
            np.testing.assert_array_equal(got, whole)
    assert removed > 100  # the filter did remove regions: the comparison is not vacuous


def test_short_speckle_windows_decide_cut_regions_on_the_whole_region():
    """speckle_span with a short window on random blocky maps with long thin regions (which
    every short window cuts: the window's filter alone would remove them), many cut rows and
    speckle sizes: always the rows of the whole image's filter."""
    from perception.stereo.procs import speckle_span

    rng = np.random.default_rng(7)
    cut_regions = 0
    for _trial in range(300):
        rows, cols = int(rng.integers(8, 90)), int(rng.integers(3, 40))
        size, step = int(rng.integers(2, 45)), int(rng.integers(0, 3))
        small = rng.integers(0, 6, (rows // 3 + 1, cols // 3 + 1))
        disp = np.kron(small, np.ones((3, 3), np.int64))[:rows, :cols].astype(np.int16)
        disp[:, int(rng.integers(0, cols))] = 9  # a thin column through every window
        disp[rng.random((rows, cols)) < rng.random() * 0.4] = fmt.INVALID
        whole = disp.copy()
        cv2.filterSpeckles(whole, fmt.INVALID, size, step)
        cuts = sorted({0, rows, *rng.integers(1, rows, 3).tolist()})
        margin = int(rng.integers(0, size + 1))
        for a, b in zip(cuts, cuts[1:]):
            lo, hi = max(0, a - margin), min(rows, b + margin)
            alone = disp[lo:hi].copy()
            cv2.filterSpeckles(alone, fmt.INVALID, size, step)
            cut_regions += int((alone[a - lo:b - lo] != whole[a:b]).any())
            np.testing.assert_array_equal(speckle_span(disp, a, b, size, step, margin), whole[a:b])
    assert cut_regions > 30  # the short windows alone were wrong that often: the check worked


def test_a_dead_worker_process_is_an_error_and_the_next_match_restarts_them(motorcycle):
    import os
    import signal

    left, right, _ = motorcycle
    l, r = left[:120, :300].copy(), right[:120, :300].copy()
    params = StereoParams(disparity_range=32, speckle_size=0)  # (the path without the filter)
    want = StereoMatcher(params).match(l, r)
    m = StereoMatcher(params, threads=2, processes=True)
    try:
        np.testing.assert_array_equal(m.match(l, r), want)
        dead = m._procs.procs[0]
        os.kill(dead.pid, signal.SIGKILL)
        dead.join(timeout=5)
        with pytest.raises(RuntimeError, match="worker"):
            m.match(l, r)
        np.testing.assert_array_equal(m.match(l, r), want)
        assert m._procs.procs[0].pid != dead.pid
    finally:
        m.close()


@pytest.mark.parametrize("kwargs", [{"threads": 0}, {"threads": 1.5}, {"band_rows": 0}])
def test_bad_matcher_options_are_named(kwargs):
    with pytest.raises(InputError, match=next(iter(kwargs))):
        StereoMatcher(StereoParams(), **kwargs)


def test_bench_stereo_prints_both_matchers_one_thread_and_all_cores(capsys):
    from perception.tools.bench_stereo import bench_stereo

    assert bench_stereo(["--sizes", "160x100x16", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    for name in ("kostavelis 1 thread", "kostavelis-triangle 1 thread", "scanline 1 thread",
                 "processes", "worker process",
                 "StereoBM(15)", "SGBM_3WAY(5)",
                 "load average", "goal <= 2.5", "goal >= 1.7", "wall timeline of a 2-process match"):
        assert name in out, name


def test_bench_timeline_reads_where_the_caller_waited():
    """The bench's wall timeline from ProcessBands' events: the worker's start, both matches'
    ends, the caller's two waits and the end, medians, in ms from sending the match."""
    from perception.tools.bench_stereo import _timeline

    log = [("start", "match", 10.0), ("start", "speckle", 10.0070),
           ("wait", 10.0071, 10.0075, [(10.00006, 10.0074)]),
           ("wait", 10.0080, 10.0081, [(10.0075, 10.0080)])]
    line = _timeline([log, log, log])
    assert "worker starts 0.060" in line and "match ends: caller 7.00, worker 7.40" in line
    assert "caller waits 0.400" in line and "speckle rows end: caller 8.00, worker 8.00" in line
    assert "caller waits 0.100; done 8.10" in line
    assert _timeline([log[:3]]) is None  # another shape: no line


def test_bench_stereo_does_not_judge_thread_scaling_on_busy_cores(monkeypatch):
    from perception.tools import bench_stereo as bs

    monkeypatch.setattr(bs.os, "getloadavg", lambda: (4.5, 3.0, 2.0))
    assert "NOT JUDGED: load 4.5 > 2 cores" in bs._busy(2)
    monkeypatch.setattr(bs.os, "getloadavg", lambda: (1.2, 3.0, 2.0))
    assert bs._busy(2) == ""


def test_bench_cpu_ab_compares_a_base_copy_with_this_package(tmp_path, capsys):
    """bench stereo --cpu-ab DIR: the interleaved CPU-time A/B runs both the base copy (here
    this package copied as perception_base) and this one, checks they agree bit for bit, and
    prints both CPU estimates and the ratio."""
    import shutil
    from pathlib import Path

    import perception
    from perception.tools.bench_stereo import bench_stereo

    shutil.copytree(Path(perception.__file__).parent, tmp_path / "perception_base",
                    ignore=shutil.ignore_patterns("__pycache__", "data"))
    assert bench_stereo(["--cpu-ab", str(tmp_path), "--sizes", "160x100x16", "--repeats", "3"]) == 0
    out = capsys.readouterr().out
    for text in ("CPU A/B 160x100/16, 3 interleaved rounds", "base one thread", "new  one thread",
                 "CPU estimate", "new / base: busier process"):
        assert text in out, text


def test_aggregation_passes_skip_the_halo_rows_nobody_reads():
    """At a band's cut each pass filters only the rows the later passes and the winner search
    read (the band's rows widened by the later radii, plus its own radius); at the image's
    edges every row (each pass replicates its own input's edge there). Exactness of the
    result: the row-band and process tests above."""
    m = StereoMatcher(StereoParams())  # passes 5, 3, 3: radii 2, 1, 1, halo 4
    assert m._passes == [-5, -3, -3]
    assert m._pass_rows(204, slice(4, 204), False, True) == [(0, 204), (2, 204), (3, 204)]
    assert m._pass_rows(204, slice(0, 200), True, False) == [(0, 204), (0, 202), (0, 201)]
    assert m._pass_rows(400, slice(0, 400), True, True) == [(0, 400)] * 3
    assert m._pass_rows(208, slice(4, 204), False, False) == [(0, 208), (2, 206), (3, 205)]


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="core affinity is Linux-only")
def test_bench_core_speeds_visit_every_core_and_restore_the_affinity():
    """The bench's per-core speed line: one CPU-time figure per core this process may use,
    and the process's own affinity as it was afterwards."""
    from perception.tools.bench_stereo import _core_speeds

    before = os.sched_getaffinity(0)
    speeds = _core_speeds()
    assert os.sched_getaffinity(0) == before
    assert set(speeds) == before
    assert all(0.0 < v < 10_000.0 for v in speeds.values())
