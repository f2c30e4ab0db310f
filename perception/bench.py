"""``stereotrav bench stereo``: our matcher against OpenCV's StereoBM and SGBM_3WAY.

Speed on real images at 640x400 with 64 disparities, one thread, runs interleaved so that the
ratios come from the same conditions; accuracy (coverage, bad1, bad2) on Middlebury 2014
Motorcycle from scikit-image. Prints absolute medians, the two ratios, peak extra memory of
ours, and the machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
import tracemalloc
from importlib import resources

import cv2
import numpy as np

from . import disparity as fmt
from .baselines import make_opencv_matcher, match_opencv
from .stereo import StereoMatcher, StereoParams


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), or what ``platform`` knows."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_description() -> str:
    """CPU model and core count, for benchmark reports."""
    return (f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"OpenCV {cv2.__version__}")


def load_motorcycle() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Middlebury 2014 Motorcycle (741x500) grey pair and ground truth (NaN = unknown)."""
    from skimage import data  # offline: shipped in the scikit-image wheel

    left, right, gt = data.stereo_motorcycle()
    gt = np.where(np.isfinite(gt), gt, np.nan).astype(np.float32)
    return (cv2.cvtColor(left, cv2.COLOR_RGB2GRAY), cv2.cvtColor(right, cv2.COLOR_RGB2GRAY), gt)


def accuracy(disp: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """``coverage`` = share of GT pixels with a disparity; ``bad1``/``bad2`` = share of those off
    by more than 1 / 2 px."""
    d = fmt.to_float(disp)
    has_gt = np.isfinite(gt)
    both = has_gt & np.isfinite(d)
    err = np.abs(d[both] - gt[both])
    return {
        "coverage": float(both.sum() / max(has_gt.sum(), 1)),
        "bad1": float((err > 1).mean()) if err.size else float("nan"),
        "bad2": float((err > 2).mean()) if err.size else float("nan"),
    }


def demo_pair(size: tuple[int, int] = (640, 400)) -> tuple[np.ndarray, np.ndarray]:
    """A bundled real OAK-D indoor pair resized to ``size`` (w, h)."""
    base = resources.files("perception") / "data"
    left = cv2.imdecode(np.frombuffer((base / "living_room_left.png").read_bytes(), np.uint8), 0)
    right = cv2.imdecode(np.frombuffer((base / "living_room_right.png").read_bytes(), np.uint8), 0)
    return (cv2.resize(left, size, interpolation=cv2.INTER_AREA),
            cv2.resize(right, size, interpolation=cv2.INTER_AREA))


def bench_stereo(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="stereotrav bench stereo")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--disparity-range", type=int, default=64)
    args = ap.parse_args(argv or [])
    cv2.setNumThreads(1)
    n = args.disparity_range
    left, right = demo_pair()
    ours = StereoMatcher(StereoParams(disparity_range=n))
    bm = make_opencv_matcher("bm", n)
    sgbm = make_opencv_matcher("sgbm", n)
    runs = {
        "ours": lambda: ours.match(left, right),
        "StereoBM(15)": lambda: bm.compute(left, right),
        "SGBM_3WAY(5)": lambda: sgbm.compute(left, right),
    }
    times: dict[str, list[float]] = {k: [] for k in runs}
    for fn in runs.values():
        fn()  # warm-up: buffers, code paths
    for _ in range(args.repeats):
        for name, fn in runs.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    med = {k: float(np.median(v)) * 1e3 for k, v in times.items()}
    tracemalloc.start()
    StereoMatcher(StereoParams(disparity_range=n)).match(left, right)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()

    print(f"machine: {machine_description()}")
    print(f"speed: 640x400, {n} disparities, 1 thread, {args.repeats} interleaved runs (median ms)")
    for k, v in med.items():
        print(f"  {k:14s} {v:7.2f} ms")
    print(f"  ours / StereoBM   = {med['ours'] / med['StereoBM(15)']:.2f}x  (goal <= 2.5)")
    print(f"  ours / SGBM_3WAY  = {med['ours'] / med['SGBM_3WAY(5)']:.2f}x  (goal < 1)")
    print(f"  peak extra memory of ours (fresh matcher, tracemalloc): {peak / 2**20:.1f} MiB")

    ml, mr, gt = load_motorcycle()
    print(f"accuracy: Middlebury 2014 Motorcycle {ml.shape[1]}x{ml.shape[0]}, {n} disparities")
    res = {
        "ours": StereoMatcher(StereoParams(disparity_range=n)).match(ml, mr),
        "StereoBM(15)": match_opencv(ml, mr, "bm", n),
        "SGBM_3WAY(5)": match_opencv(ml, mr, "sgbm", n),
    }
    for k, d in res.items():
        a = accuracy(d, gt)
        print(f"  {k:14s} coverage {a['coverage']:.3f}  bad2 {a['bad2']:.4f}  bad1 {a['bad1']:.4f}")
    return 0
