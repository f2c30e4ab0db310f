"""``stereotrav bench fusion``: one fusion step at 640x400 on one thread, against StereoBM.

The input is a synthetic textured ground plane with two coloured boxes; OpenCV's StereoBM on a
frame of the same size (the stereo baseline of the field notes) is measured in the same run.
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np

from .. import disparity as fmt
from ..calibration import StereoCalibration
from ..fusion import FusionParams, fuse
from .machine import cpu_model


def _machine() -> str:
    return (f"{cpu_model()}; {os.cpu_count()} logical cores; OpenCV {cv2.__version__}; "
            f"numpy {np.__version__}")


def _bench_scene(rows: int = 400, cols: int = 640, seed: int = 0):
    """A textured ground plane, rough by +-1.5 px, with two coloured boxes (a benchmark input)."""
    rng = np.random.default_rng(seed)
    cal = StereoCalibration(f=450.0, cx=cols / 2, cy=rows / 2 - 20, baseline=0.075,
                            width=cols, height=rows)
    h = 0.5
    slope, intercept = cal.baseline / h, -cal.baseline * cal.cy / h
    v = np.arange(rows, dtype=np.float64)[:, None]
    g = np.broadcast_to(slope * v + intercept, (rows, cols))
    bumps = cv2.resize(rng.normal(size=(rows // 20, cols // 20)), (cols, rows),
                       interpolation=cv2.INTER_CUBIC)
    d = np.where(g > 0.5, g + 1.5 * bumps, np.nan)
    img = np.empty((rows, cols, 3), np.float64)
    img[:] = (60, 110, 90)
    for u0, u1, z, bh, bgr in ((200, 300, 3.0, 0.25, (40, 40, 200)),
                               (420, 470, 5.0, 0.3, (180, 60, 60))):
        r0 = int(cal.cy + cal.f * (h - bh) / z)
        r1 = int(cal.cy + cal.f * h / z)
        d[r0:r1, u0:u1] = cal.f * cal.baseline / z
        img[r0:r1, u0:u1] = bgr
    img += rng.normal(0, 12, (rows, cols, 1))
    disp = fmt.from_float(d)
    dpx = fmt.to_float(disp)
    with np.errstate(invalid="ignore"):
        obstacle = np.isfinite(dpx) & (np.abs(dpx - g) > 1.0)

    class _Line:
        found, reason = True, ""

    line = _Line()
    line.slope, line.intercept = slope, intercept
    return np.clip(img, 0, 255).astype(np.uint8), disp, line, obstacle, cal


def bench_fusion(argv: list[str]) -> int:
    """``stereotrav bench fusion [--repeat N] [--image L.png --color C.png ...]``."""
    ap = argparse.ArgumentParser(prog="stereotrav bench fusion")
    ap.add_argument("--repeat", type=int, default=30, help="timed runs per variant (default 30)")
    ap.add_argument("--threads", type=int, default=1, help="cv2.setNumThreads (default 1)")
    args = ap.parse_args(argv)
    cv2.setNumThreads(args.threads)
    img, disp, line, obstacle, cal = _bench_scene()
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    right = np.roll(grey, -8, axis=1)
    bm = cv2.StereoBM_create(numDisparities=64, blockSize=15)

    def timed(fn) -> list[float]:
        fn()
        out = []
        for _ in range(max(args.repeat, 1)):
            t = time.perf_counter()
            fn()
            out.append((time.perf_counter() - t) * 1e3)
        return out

    print(f"machine: {_machine()}; cv2 threads {cv2.getNumThreads()}")
    print(f"input: synthetic 640x400 BGR + int16 disparity + obstacle image; {args.repeat} runs")
    base = float(np.median(timed(lambda: bm.compute(grey, right))))
    print(f"baseline StereoBM 640x400/64 block 15: median {base:.2f} ms")
    stages: dict[str, list[float]] = {}
    results = {}
    for name, params in (("watershed (default)", FusionParams()),
                         ("grid", FusionParams(segmentation="grid")),
                         ("slic", FusionParams(segmentation="slic")),
                         ("watershed, full resolution", FusionParams(downsample=1, cell_px=20))):
        reps = args.repeat if "slic" not in name and "full" not in name else max(args.repeat // 3, 3)
        ts = []
        fuse(img, disp, line, obstacle, cal, params)
        for _ in range(reps):
            r = fuse(img, disp, line, obstacle, cal, params)
            ts.append(r.timings_ms["total"])
            if name.startswith("watershed (default)"):
                for k, v in r.timings_ms.items():
                    stages.setdefault(k, []).append(v)
        med = float(np.median(ts))
        results[name] = med
        print(f"fusion step [{name}]: median {med:.2f} ms, p90 {np.percentile(ts, 90):.2f} ms, "
              f"ratio to StereoBM {med / base:.2f}")
    print("default stages (median ms): "
          + ", ".join(f"{k} {np.median(v):.2f}" for k, v in stages.items()))
    ok = results["watershed (default)"] <= 30.0
    print(f"budget 30 ms at 640x400 on one thread: {'met' if ok else 'NOT met'}")
    return 0
