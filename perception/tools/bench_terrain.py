"""``stereotrav bench terrain``: cost of v-disparity, ground line, obstacle image and features.

Times each terrain stage on a ray-cast 640x400 scene (floor, two boxes, a pit; 60 % of the
pixels textured, 0.2 px noise, 2 % outliers) with 64 disparities on one OpenCV thread (or on
the matcher's map of a real pair with ``--pair``), and,
in the same run, the baselines the numbers are read against: a per-row ``np.bincount`` loop
for the v-disparity, ``cv2.HoughLines`` on the binarised v-disparity for the line, and OpenCV's
StereoBM on a pair of that size (what one frame of matching costs).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import statistics
import time
from collections.abc import Callable, Sequence

import cv2
import numpy as np

from ..terrain import (
    DEFAULT_SPEC,
    FeatureSpec,
    TerrainAnalyzer,
    compute_features,
    fit_ground_line,
    ground_features,
    obstacle_mask,
    vdisparity,
)
from ..calibration import StereoCalibration
from .images import read_image
from .machine import cpu_model as _cpu_model
from .scenes import default_scene, render_scene


def _time(fn: Callable[[], object], repeat: int) -> list[float]:
    fn()  # warm caches and lazy imports
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def _row(name: str, ms: list[float], ref: float | None = None) -> str:
    med = statistics.median(ms)
    p90 = float(np.percentile(ms, 90))
    ratio = f"  x{med / ref:6.2f} of baseline" if ref else ""
    return f"  {name:<44s} median {med:7.3f} ms   min {min(ms):7.3f}   p90 {p90:7.3f} ms{ratio}"


def bench_terrain(argv: Sequence[str]) -> int:
    """Run the benchmark; prints absolute figures, ratios and the machine."""
    args = _parser().parse_args(list(argv))
    cv2.setNumThreads(1)
    scene = default_scene(args.width, args.height)
    disp = _input_disparity(args, scene)
    # the shipped spec at the benchmark's range (a spec rebuilt from a few of its fields lost
    # the ground form's distance bins and the benchmark failed)
    spec = dataclasses.replace(DEFAULT_SPEC, disparity_range=args.disparity_range,
                               bins_per_px=args.bins_per_px)
    calib = dataclasses.replace(scene.calibration, width=args.width, height=args.height)
    rng_px, bpp = spec.disparity_range, spec.bins_per_px
    vd = vdisparity(disp, rng_px, 0, bpp)
    ground = fit_ground_line(vd, bins_per_px=bpp, image_width=args.width)

    print(f"machine: {_cpu_model()}, {os.cpu_count()} cores; OpenCV threads {cv2.getNumThreads()}; "
          f"numpy {np.__version__}, OpenCV {cv2.__version__}, Python {platform.python_version()}")
    what = f"pair {args.pair[0]}" if args.pair else f"ray-cast scene (true slope {scene.true_line[0]:.4f})"
    print(f"input: {what}, {args.width}x{args.height}, {rng_px} disparities x {bpp} bins/px, "
          f"{(disp != -32768).mean():.0%} of pixels with a disparity; ground found: {bool(ground)} "
          f"(slope {ground.slope:.4f})")
    _report(_time_stages(args, disp, vd, ground, spec, calib), args.budget_ms)
    return 0


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="stereotrav bench terrain", description=__doc__)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=400)
    ap.add_argument("--disparity-range", type=int, default=64)
    ap.add_argument("--bins-per-px", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=60)
    ap.add_argument("--budget-ms", type=float, default=5.0, help="target for the four stages")
    ap.add_argument("--pair", nargs=2, metavar=("LEFT", "RIGHT"),
                    help="time on the matcher's map of a real rectified pair instead of the scene "
                         "(features placed with the scene's camera, scaled to the pair's size)")
    return ap


def _input_disparity(args: argparse.Namespace, scene) -> np.ndarray:
    """The map the stages are timed on: the matcher's on ``--pair`` (``args`` then takes its
    size), else the ray-cast scene with texture gaps, noise and outliers."""
    if args.pair:
        from ..stereo import StereoMatcher, StereoParams

        left_img, right_img = (read_image(p, cv2.IMREAD_GRAYSCALE) for p in args.pair)
        disp = StereoMatcher(StereoParams(disparity_range=args.disparity_range)).match(left_img, right_img)
        args.height, args.width = disp.shape
        return disp
    r = render_scene(scene, texture_fraction=0.6, noise_px=0.2, outlier_fraction=0.02, rng=0)
    return r.disp


def _time_stages(args: argparse.Namespace, disp: np.ndarray, vd: np.ndarray, ground,
                 spec: FeatureSpec, calib: StereoCalibration) -> dict[str, list[float]]:
    """Milliseconds per run of each baseline and stage, in the order they run."""
    rng_px, bpp = spec.disparity_range, spec.bins_per_px
    n = args.repeat

    def loop_vd() -> np.ndarray:
        out = np.zeros((disp.shape[0], rng_px * bpp), np.int64)
        for v in range(disp.shape[0]):
            row = disp[v]
            b = (row[row != -32768].astype(np.int32) * bpp + 8) // 16
            b = b[(b >= 0) & (b < rng_px * bpp)]
            out[v] = np.bincount(b, minlength=rng_px * bpp)
        return out

    def hough_cv() -> object:
        binary = (vd >= 2).astype(np.uint8) * 255
        return cv2.HoughLines(binary, 1, np.pi / 360, 30, min_theta=np.pi / 2, max_theta=np.pi * 0.99)

    right = np.random.default_rng(0).integers(0, 255, (args.height, args.width), np.uint8)
    left = np.roll(right, 16, axis=1)
    right = np.ascontiguousarray(right)
    bm = cv2.StereoBM_create(numDisparities=64, blockSize=15)

    analyzer = TerrainAnalyzer(spec, calib, track=False)
    tracking = TerrainAnalyzer(spec, calib, track=True)

    def features() -> np.ndarray:  # the "ground" form places pixels on the floor: map + camera
        if spec.form == "ground":
            return ground_features(disp, ground, spec, calib)
        return compute_features(vd, ground, spec, args.width)
    return {
        "loop": _time(loop_vd, n),
        "vd": _time(lambda: vdisparity(disp, rng_px, 0, bpp), n),
        "cvh": _time(hough_cv, n),
        "fit": _time(lambda: fit_ground_line(vd, bins_per_px=bpp, image_width=args.width), n),
        "obs": _time(lambda: obstacle_mask(disp, ground, spec.tolerance_px), n),
        "feat": _time(features, n),
        "all": _time(lambda: analyzer.analyze(disp), n),
        "trk": _time(lambda: tracking.analyze(disp), n),
        "bm": _time(lambda: bm.compute(left, right), max(5, n // 4)),
    }


def _report(t: dict[str, list[float]], budget_ms: float) -> None:
    ref_loop = statistics.median(t["loop"])
    ref_cvh = statistics.median(t["cvh"])
    ref_bm = statistics.median(t["bm"])
    print("baselines (same run):")
    print(_row("v-disparity, per-row bincount loop", t["loop"]))
    print(_row("cv2.HoughLines on binarised v-disparity", t["cvh"]))
    print(_row("cv2.StereoBM 64 disp, block 15 (one frame)", t["bm"]))
    print("terrain stages:")
    print(_row("vdisparity (one bincount)", t["vd"], ref_loop))
    print(_row("fit_ground_line (full search, no prior)", t["fit"], ref_cvh))
    print(_row("obstacle_mask", t["obs"]))
    print(_row("features (the shipped spec's form)", t["feat"]))
    print(_row("TerrainAnalyzer.analyze, all four stages", t["all"], ref_bm))
    print(_row("TerrainAnalyzer.analyze, tracking prior", t["trk"], ref_bm))
    med = statistics.median(t["all"])
    verdict = "within" if med <= budget_ms else "OVER"
    print(f"all four stages: median {med:.3f} ms, {verdict} the {budget_ms:g} ms budget "
          f"({med / ref_bm:.2f} of a StereoBM frame)")
