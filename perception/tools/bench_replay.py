"""``stereotrav bench replay``: is replay fast enough to never be the bottleneck?

Writes 640x400 PNG pairs (crops of the real OAK-D pairs in ``tests/data/oakd-indoor-replay``, or
random texture when run outside a checkout), then measures, interleaved in rounds so machine noise
hits all figures alike: the PNG decode cost of one pair, ``replay://`` folder frames/s (with the
default prefetch and with serial decoding; frames decoded ahead while the benchmark was busy
elsewhere are read untimed first, so the figure is the steady-state rate),
``replay://FILE.mcap`` frames/s, and the consumer reference -- ``perception.stereo.StereoMatcher``
at 640x400 with 64 disparities, the first stage of the perception loop, alone (the headline
ratio, a lower bound on the real margin) and with ``TerrainAnalyzer`` on its output. Target: replay at least 10x the consumer's rate.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from .machine import cpu_model as _cpu

W, H = 640, 400
PREFETCH = 4


def _source_pairs() -> tuple[list[tuple[np.ndarray, np.ndarray]], str]:
    data = Path(__file__).resolve().parents[2] / "tests" / "data" / "oakd-indoor-replay"
    pairs = []
    for left in sorted(data.glob("*_left.png")):
        right = left.with_name(left.name.replace("_left", "_right"))
        a, b = cv2.imread(str(left), cv2.IMREAD_GRAYSCALE), cv2.imread(str(right), cv2.IMREAD_GRAYSCALE)
        if a is not None and b is not None and a.shape[0] >= H and a.shape[1] >= W:
            y0 = (a.shape[0] - H) // 2
            pairs.append((a[y0: y0 + H, :W].copy(), b[y0: y0 + H, :W].copy()))
    if pairs:
        return pairs, f"real OAK-D pairs from {data.name} (centre crop to {W}x{H})"
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.integers(0, 256, (H, W + 32), dtype=np.uint8), (5, 5), 1.5)
    return [(base[:, 16:16 + W].copy(), base[:, :W].copy())], "random texture (tests/data not found)"


def bench_replay(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="stereotrav bench replay")
    ap.add_argument("--pairs", type=int, default=20, help="distinct files written (default 20)")
    ap.add_argument("--rounds", type=int, default=5, help="measurement rounds (default 5)")
    ap.add_argument("--frames", type=int, default=20, help="frames replayed per round (default 20)")
    args = ap.parse_args(argv)

    from ..stereo import StereoMatcher, StereoParams
    from ..terrain import TerrainAnalyzer
    from ..camera import open_camera
    from ..camera.mcap_io import record

    pairs, what = _source_pairs()
    print(f"machine: {_cpu()}, {os.cpu_count()} cores, OpenCV {cv2.__version__} "
          f"({cv2.getNumThreads()} threads)")
    print(f"data: {args.pairs} pairs of {W}x{H} PNG, {what}")
    matcher = StereoMatcher(StereoParams(min_disparity=0, disparity_range=64))
    terrain = TerrainAnalyzer(track=False)
    with tempfile.TemporaryDirectory(prefix="bench_replay_") as tmp:
        folder = Path(tmp) / "pairs"
        folder.mkdir()
        for i in range(args.pairs):
            a, b = pairs[i % len(pairs)]
            cv2.imwrite(str(folder / f"f{i:04d}_left.png"), a)
            cv2.imwrite(str(folder / f"f{i:04d}_right.png"), b)
        png_kb = sum(p.stat().st_size for p in folder.iterdir()) / args.pairs / 1024
        mcap_path = Path(tmp) / "rec.mcap"
        with open_camera(f"replay://{folder}") as cam:
            t = time.perf_counter()
            n_rec = record(cam, mcap_path)
            rec_ms = (time.perf_counter() - t) / n_rec * 1e3
        mcap_kb = mcap_path.stat().st_size / n_rec / 1024
        left0 = folder / "f0000_left.png"
        right0 = folder / "f0000_right.png"
        img_l, img_r = pairs[0]
        decode, folder_ms, serial_ms, mcap_ms, match_ms, terrain_ms = [], [], [], [], [], []
        terrain.analyze(matcher.match(img_l, img_r))  # warm-up (allocations, OpenCV dispatch)
        with open_camera(f"replay://{folder}?loop=1&prefetch={PREFETCH}") as fcam, \
                open_camera(f"replay://{folder}?loop=1&prefetch=0") as scam, \
                open_camera(f"replay://{mcap_path}?loop=1&prefetch={PREFETCH}") as mcam:
            for _ in range(args.rounds):
                t = time.perf_counter()
                for _ in range(5):
                    cv2.imread(str(left0), cv2.IMREAD_UNCHANGED)
                    cv2.imread(str(right0), cv2.IMREAD_UNCHANGED)
                decode.append((time.perf_counter() - t) / 5 * 1e3)
                for cam, out in ((fcam, folder_ms), (scam, serial_ms), (mcam, mcap_ms)):
                    for _ in range(PREFETCH):  # frames decoded ahead while idle are not timed
                        cam.read(timeout=None)
                    t = time.perf_counter()
                    for _ in range(args.frames):
                        cam.read(timeout=None)
                    out.append((time.perf_counter() - t) / args.frames * 1e3)
                t = time.perf_counter()
                disp = matcher.match(img_l, img_r)
                match_ms.append((time.perf_counter() - t) * 1e3)
                t = time.perf_counter()
                terrain.analyze(disp)
                terrain_ms.append((time.perf_counter() - t) * 1e3)
            dropped = fcam.frames_dropped + scam.frames_dropped + mcam.frames_dropped
    med = statistics.median
    d, f, sf, m, c = med(decode), med(folder_ms), med(serial_ms), med(mcap_ms), med(match_ms)
    print(f"PNG decode of one pair (2 x cv2.imread): {d:7.2f} ms   ({png_kb:.0f} KiB per pair)")
    print(f"replay:// folder:     {f:7.2f} ms/frame = {1e3 / f:7.1f} frames/s  (prefetch={PREFETCH}, 2 workers)")
    print(f"replay:// folder:     {sf:7.2f} ms/frame = {1e3 / sf:7.1f} frames/s  (prefetch=0, serial decode)")
    print(f"replay:// .mcap:      {m:7.2f} ms/frame = {1e3 / m:7.1f} frames/s")
    tr = med(terrain_ms)
    print(f"consumer reference, StereoMatcher 640x400/64: {c:7.1f} ms/frame = {1e3 / c:5.1f} frames/s")
    print(f"  (+ TerrainAnalyzer on its output:  {tr:7.1f} ms -> matcher + terrain {c + tr:.1f} ms/frame)")
    print(f"ratio folder replay rate / consumer rate: {c / f:5.1f}x   (target >= 10x)")
    print(f"ratio serial folder replay / consumer:    {c / sf:5.1f}x")
    print(f"ratio mcap replay rate / consumer rate:   {c / m:5.1f}x")
    print(f"ratio folder replay / (matcher + terrain): {(c + tr) / f:5.1f}x")
    print(f"stereotrav record (folder -> .mcap, decode + PNG encode): {rec_ms:.1f} ms/frame = "
          f"{1e3 / rec_ms:.1f} frames/s, {mcap_kb:.0f} KiB per frame")
    print(f"decode share of the consumer's frame time: {d / c:.1%}; sequence gaps seen: {dropped}")
    print(f"medians of {args.rounds} interleaved rounds of {args.frames} frames")
    return 0 if c / f >= 10 else 1
