"""``stereotrav bench stereo``: our matchers against OpenCV's StereoBM and SGBM_3WAY.

Speed on the bundled real OAK-D pair at 640x400/64 and 1242x375/128 (KITTI's size), the
default (``kostavelis``) and the ``scanline`` preset on one thread and on all cores, all runs
interleaved so that the ratios come from the same conditions, with the load average (the
machine may be shared). ``--accuracy``: coverage and bad-2px on Middlebury 2014 Motorcycle
(from scikit-image) and on real KITTI frames with ground truth (``--real-dev DIR``).
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from .. import disparity as fmt
from ..baselines import make_opencv_matcher, match_opencv
from ..errors import InputError
from ..stereo import StereoMatcher, StereoParams, preset
from .images import bundled_pair
from .machine import machine_description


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
    left, right = bundled_pair()
    return (cv2.resize(left, size, interpolation=cv2.INTER_AREA),
            cv2.resize(right, size, interpolation=cv2.INTER_AREA))


def _size(text: str) -> tuple[int, int, int]:
    try:
        w, h, n = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxHxN (e.g. 640x400x64), got {text!r}") from None
    return w, h, n


def find_gt_frames(root: str | Path) -> list[tuple[str, Path, Path, Path]]:
    """``(name, left, right, disp)`` for every ``*_left.png`` under ``root`` with a
    ``*_right.png`` and a KITTI ``*_disp.png`` (uint16, x 256, 0 = none) beside it."""
    out = []
    for left in sorted(Path(root).rglob("*_left.png")):
        stem = left.name[: -len("_left.png")]
        right, disp = left.with_name(stem + "_right.png"), left.with_name(stem + "_disp.png")
        if right.is_file() and disp.is_file():
            out.append((f"{left.parent.name}/{stem}", left, right, disp))
    return out


def _load_gt(disp: Path) -> np.ndarray:
    png = cv2.imread(str(disp), cv2.IMREAD_UNCHANGED)
    if png is None or png.dtype != np.uint16:
        raise InputError(f"{disp}: not a KITTI 16-bit disparity PNG")
    gt = png.astype(np.float32) / 256.0
    gt[png == 0] = np.nan
    return gt


def _matchers(n: int, threads: int = 1) -> dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]]:
    ours = StereoMatcher(StereoParams(disparity_range=n), threads=threads)
    tri = StereoMatcher(StereoParams(disparity_range=n, aggregation="triangle"), threads=threads)
    scan = StereoMatcher(preset("scanline", disparity_range=n), threads=threads)
    return {
        "kostavelis": ours.match,
        "kostavelis-triangle": tri.match,
        "scanline": scan.match,
        "StereoBM(15)": lambda l, r: match_opencv(l, r, "bm", n),
        "SGBM_3WAY(5)": lambda l, r: match_opencv(l, r, "sgbm", n),
    }


def _load() -> str:
    try:
        one, five, fifteen = os.getloadavg()
        return f"load average {one:.2f} {five:.2f} {fifteen:.2f}"
    except OSError:  # pragma: no cover
        return "load average unknown"


def _thread_control(cores: int) -> float:
    """Wall-clock scaling of ``cores`` threads of plain ``cv2.blur`` calls (which release the
    GIL and share nothing) over one thread doing the same per-thread work: what this machine
    can show at this moment. Below the goal, the matcher's scaling cannot be judged either.
    Some 40 ms of work per thread: with 150 calls (~4 ms) the wake-up of an idle core decided
    the ratio (1.02-3.49x in six tries on an idle machine; 1,500 calls: 1.80-2.06x)."""
    img = np.zeros((400, 640), np.uint8)

    def work() -> None:
        out = np.empty_like(img)
        for _ in range(1500):
            cv2.blur(img, (5, 5), dst=out, borderType=cv2.BORDER_REPLICATE)

    walls = []
    for n in (1, cores):
        threads = [threading.Thread(target=work) for _ in range(n)]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        walls.append(time.perf_counter() - t0)
    return cores * walls[0] / walls[1]


def _core_speeds() -> dict[int, float] | None:
    """CPU ms (thread time: other processes on the core do not count) of the same loop of
    bare ``cv2.blur`` calls (~5-9 ms) pinned to each core in turn, median of 3; None where
    affinity cannot be set. On a shared host the cores' speeds differ by up to 1.8x at
    times (measured here: 4.8 against 8.6 ms), and then so does the processes' CPU time
    per row, whatever the split does."""
    if not hasattr(os, "sched_setaffinity"):  # pragma: no cover - not Linux
        return None
    img = np.zeros((400, 640), np.uint8)
    out = np.empty_like(img)
    mine = os.sched_getaffinity(0)
    speeds = {}
    try:
        for core in sorted(mine):
            os.sched_setaffinity(0, {core})
            cpu = []
            for _ in range(3):
                t0 = time.thread_time()
                for _ in range(150):
                    cv2.blur(img, (5, 5), dst=out, borderType=cv2.BORDER_REPLICATE)
                cpu.append(time.thread_time() - t0)
            speeds[core] = 1e3 * sorted(cpu)[1]
    finally:
        os.sched_setaffinity(0, mine)
    return speeds


def _busy(cores: int) -> str:
    """A warning when other work holds the cores: thread scaling cannot be judged then (the
    extra threads only take turns with it), the one-thread ratios still can."""
    try:
        one = os.getloadavg()[0]
    except OSError:  # pragma: no cover
        return ""
    return f" -- NOT JUDGED: load {one:.1f} > {cores} cores" if one > cores else ""


def _speed(size: tuple[int, int, int], repeats: int) -> dict[str, float]:
    w, h, n = size
    left, right = demo_pair((w, h))
    cores = os.cpu_count() or 1
    mats = {
        "kostavelis 1 thread": StereoMatcher(StereoParams(disparity_range=n)),
        f"kostavelis {cores} threads": StereoMatcher(StereoParams(disparity_range=n), threads=cores),
        f"kostavelis {cores} processes": StereoMatcher(StereoParams(disparity_range=n), threads=cores,
                                                       processes=True),
        "kostavelis-triangle 1 thread": StereoMatcher(StereoParams(disparity_range=n,
                                                                   aggregation="triangle")),
        "scanline 1 thread": StereoMatcher(preset("scanline", disparity_range=n)),
        f"scanline {cores} threads": StereoMatcher(preset("scanline", disparity_range=n), threads=cores),
    }
    bm = make_opencv_matcher("bm", n)
    sgbm = make_opencv_matcher("sgbm", n)
    runs: dict[str, Callable[[], object]] = {k: (lambda m=m: m.match(left, right)) for k, m in mats.items()}
    runs["StereoBM(15)"] = lambda: bm.compute(left, right)
    runs["SGBM_3WAY(5)"] = lambda: sgbm.compute(left, right)
    times: dict[str, list[float]] = {k: [] for k in runs}
    cpu: dict[str, list[float]] = {k: [] for k in runs}
    for fn in runs.values():
        fn()  # warm-up: buffers, thread pools, code paths
    proc_key = f"kostavelis {cores} processes"
    for _ in range(4):  # and the processes' split of rows, which follows their CPU times
        runs[proc_key]()
    worker_cpu: list[float] = []
    split: list[int] = []  # the rows the calling process matched (the split follows CPU time)
    controls = []  # the machine control, once per round (the load moves during the run)
    speeds: list = []  # and each core's speed on the same loop
    logs: list[list] = []  # the processes' wall-clock events per match (where the caller waits)
    for _ in range(repeats):
        controls.append(_thread_control(cores))
        speeds.append(_core_speeds())
        for name, fn in runs.items():
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
            if name == proc_key:
                worker_cpu.append(max(mats[name].worker_cpu_s, default=0.0))
                split.append(mats[name].caller_rows)
                cpu[name][-1] -= mats[name]._procs.spun_s  # polling for answers is not work
                logs.append(list(getattr(mats[name]._procs, "log", [])))
    for m in mats.values():
        m.close()
    med = {k: float(np.median(v)) * 1e3 for k, v in times.items()}
    cpu_med = {k: float(np.median(v)) * 1e3 for k, v in cpu.items()}
    _report(size, repeats, cores, med, cpu_med, controls, worker_cpu, split)
    if speeds and all(speeds) and all(sp.keys() == speeds[0].keys() for sp in speeds):
        per = {c: float(np.median([sp[c] for sp in speeds])) for c in speeds[0]}
        print("    core speeds (CPU ms of the same bare cv2.blur loop pinned to each core, median of "
              f"{len(speeds)} rounds): " + ", ".join(f"cpu{c} {v:.2f}" for c, v in per.items())
              + f"; slowest {max(per.values()) / min(per.values()):.2f}x the fastest (the processes' "
              "CPU per row differs as much)")
    line = _timeline(logs)
    if line:
        print(line)
    return med


def _timeline(logs: list[list]) -> str | None:
    """The 2-process match's wall-clock timeline (medians, ms from sending the worker its
    match): when the worker starts and ends its match and its speckle rows, when the caller's
    own parts end and how long it waits at each of its two waits."""
    rows = []
    for log in logs:
        kinds = [e[0] for e in log]
        if kinds != ["start", "start", "wait", "wait"] or len(log[2][3]) != 1 or len(log[3][3]) != 1:
            return None  # (another shape: more workers, no speckle filter)
        t0, c_match = log[0][2], log[1][2]  # the speckle job goes out when the caller's match ends
        _, called, mid, ((w_in, w_out),) = log[2]
        _, c_spk, end, ((_, s_out),) = log[3]
        rows.append([w_in - t0, c_match - t0, w_out - t0, mid - called, c_spk - t0, s_out - t0,
                     end - c_spk, end - t0])
    if not rows:
        return None
    m = 1e3 * np.median(np.array(rows), axis=0)
    return (f"    wall timeline of a 2-process match (medians, ms from sending the worker its rows): "
            f"worker starts {m[0]:.3f}; match ends: caller {m[1]:.2f}, worker {m[2]:.2f}; caller "
            f"waits {m[3]:.3f}; speckle rows end: caller {m[4]:.2f}, worker {m[5]:.2f}; caller waits "
            f"{m[6]:.3f}; done {m[7]:.2f}")


def _report(size: tuple[int, int, int], repeats: int, cores: int, med: dict[str, float],
            cpu_med: dict[str, float], controls: list[float], worker_cpu: list[float],
            split: list[int]) -> None:
    """Print one size's table, the goals' ratios and the machine control."""
    w, h, n = size
    proc_key = f"kostavelis {cores} processes"
    bm_ms, sg_ms = med["StereoBM(15)"], med["SGBM_3WAY(5)"]
    print(f"speed: {w}x{h}, {n} disparities, {repeats} interleaved runs (median ms); OpenCV on one "
          f"thread; {_load()} on {cores} cores (shared machine: compare the ratios of one run)")
    bm_cpu, sg_cpu = cpu_med["StereoBM(15)"], cpu_med["SGBM_3WAY(5)"]
    print("  (wall clock; in brackets the process CPU time, which a loaded machine disturbs less --"
          " for one-thread runs the better figure, for several threads the sum over them, for"
          " processes the calling process's share only)")
    for k, v in med.items():
        c = cpu_med[k]
        print(f"  {k:28s} {v:8.2f} ms   {v / bm_ms:5.2f}x StereoBM  {v / sg_ms:5.2f}x SGBM_3WAY"
              f"   [cpu {c:8.2f} ms  {c / bm_cpu:5.2f}x  {c / sg_cpu:5.2f}x]")
    one, many = med["kostavelis 1 thread"], med[f"kostavelis {cores} threads"]
    one_cpu = cpu_med["kostavelis 1 thread"]
    control = float(np.median(controls))
    busy = _busy(cores) or (f" -- NOT JUDGED: {cores} threads of bare cv2.blur scale only "
                            f"{control:.2f}x here now" if control < 1.7 else "")
    print(f"  machine control: {cores} threads of bare cv2.blur {control:.2f}x one (what the cores "
          f"can show now; median of {len(controls)}, one before each round, range "
          f"{min(controls):.2f}-{max(controls):.2f})")
    print(f"  kostavelis 1 thread: {one / bm_ms:.2f}x StereoBM (goal <= 2.5), "
          f"{one / sg_ms:.2f}x SGBM_3WAY (goal < 1) [cpu {one_cpu / bm_cpu:.2f}x, "
          f"{one_cpu / sg_cpu:.2f}x]; all cores {one / many:.2f}x faster (goal >= 1.7){busy}")
    procs = med[proc_key]
    print(f"  kostavelis {cores} processes (processes=True: the first rows here, the others in "
          f"{cores - 1} worker process(es)): all cores {one / procs:.2f}x faster (goal >= 1.7; the "
          f"latency of one match, wall clock){busy}")
    if worker_cpu:
        path = max(cpu_med[proc_key], float(np.median(worker_cpu)) * 1e3)
        print(f"    CPU per process: caller {cpu_med[proc_key]:.2f} ms (matching rows 0-"
              f"{int(np.median(split))} of {h}), busiest worker {float(np.median(worker_cpu)) * 1e3:.2f}"
              f" ms, one thread {one_cpu:.2f} ms: on free cores at best {one_cpu / path:.2f}x (an "
              "estimate from CPU time, not the goal's measure)")
    verdict = "met" if one / procs >= 1.7 else "MISSED"
    print(f"  SCALING {w}x{h}/{n}: kostavelis {cores} processes {one / procs:.2f}x one thread "
          f"(wall, median latency of one match; goal >= 1.7: {verdict}{busy}); machine control "
          f"{control:.2f}x; {_load()}")
    t1, t1_cpu = med["kostavelis-triangle 1 thread"], cpu_med["kostavelis-triangle 1 thread"]
    print(f"  kostavelis-triangle 1 thread (aggregation='triangle', an option, not the default): "
          f"{t1 / bm_ms:.2f}x StereoBM, {t1 / sg_ms:.2f}x SGBM_3WAY [cpu {t1_cpu / bm_cpu:.2f}x, "
          f"{t1_cpu / sg_cpu:.2f}x]; {t1 / one:.3f}x the default [cpu {t1_cpu / one_cpu:.3f}x]")
    s1, sn = med["scanline 1 thread"], med[f"scanline {cores} threads"]
    print(f"  scanline 1 thread: {s1 / bm_ms:.2f}x StereoBM, {s1 / sg_ms:.2f}x SGBM_3WAY; "
          f"all cores {s1 / sn:.2f}x faster{busy}")


def cpu_ab(size: tuple[int, int, int], rounds: int, base_dir: str) -> dict[str, float]:
    """Interleaved A/B on CPU time (which a busy machine disturbs less than the wall clock) of
    the one-thread and the 2-process matcher: a base copy of the package, importable as
    ``perception_base`` from ``base_dir`` (e.g. ``git archive main perception | tar -x -C
    DIR/perception_base --strip-components=1``), against this one. Per round both, in
    alternating order; prints the medians and the CPU estimate of the scaling (one thread over
    the busier process, the caller's polling for answers not counted). Returns new / base of
    the busier process's CPU (median of the per-round ratios)."""
    import importlib

    sys.path.insert(0, str(base_dir))
    w, h, n = size
    left, right = demo_pair((w, h))
    mats = {}
    for tag, pkg in (("base", "perception_base"), ("new", "perception")):
        st = importlib.import_module(pkg + ".stereo")
        p = st.StereoParams(disparity_range=n)
        mats[tag] = (st.StereoMatcher(p), st.StereoMatcher(p, threads=2, processes=True))
    want = mats["base"][0].match(left, right)
    for one, two in mats.values():
        for _ in range(8):  # warm-up, the split settles; both give the same bits
            if not (np.array_equal(two.match(left, right), want) and np.array_equal(one.match(left, right), want)):
                raise RuntimeError("base and new disagree: not an A/B of the same output")
    rec = {t: {k: [] for k in ("one", "caller", "worker", "rows")} for t in mats}
    for i in range(rounds):
        for tag, (one, two) in (list(mats.items()) if i % 2 == 0 else list(mats.items())[::-1]):
            c0 = time.thread_time()
            one.match(left, right)
            c1 = time.thread_time()
            two.match(left, right)
            rec[tag]["one"].append(c1 - c0)
            rec[tag]["caller"].append(time.thread_time() - c1 - getattr(two._procs, "spun_s", 0.0))
            rec[tag]["worker"].append(max(two.worker_cpu_s))
            rec[tag]["rows"].append(two.caller_rows)
    print(f"CPU A/B {w}x{h}/{n}, {rounds} interleaved rounds, base from {base_dir}; {_load()}")
    busy = {}
    for tag, r in rec.items():
        a = {k: np.array(v) for k, v in r.items()}
        busy[tag] = np.maximum(a["caller"], a["worker"])
        print(f"  {tag:4s} one thread {1e3 * np.median(a['one']):.3f} ms, caller {1e3 * np.median(a['caller']):.3f}"
              f" (rows 0-{np.median(a['rows']):.0f}), worker {1e3 * np.median(a['worker']):.3f}: CPU "
              f"estimate {np.median(a['one'] / busy[tag]):.3f}x")
    ratio = float(np.median(busy["new"] / busy["base"]))
    one = float(np.median(np.array(rec["new"]["one"]) / np.array(rec["base"]["one"])))
    print(f"  new / base: busier process {ratio:.3f}, one thread {one:.3f}")
    for _, two in mats.values():
        two.close()
    return {"busier": ratio, "one": one}


def _accuracy_table(title: str, frames, n: int) -> dict[str, dict[str, float]]:
    """Per frame and mean coverage / bad2 of each matcher; returns the means."""
    mats = _matchers(n)
    rows: dict[str, list[dict[str, float]]] = {k: [] for k in mats}
    print(title)
    for name, left, right, gt in frames:
        line = [f"  {name:24s}"]
        for k, fn in mats.items():
            a = accuracy(fn(left, right), gt)
            rows[k].append(a)
            line.append(f"{k} {a['coverage']:.3f}/{a['bad2']:.4f}")
        print("  ".join(line))
    means = {}
    for k, v in rows.items():
        means[k] = {m: float(np.mean([a[m] for a in v])) for m in ("coverage", "bad2", "bad1")}
        print(f"  mean {k:14s} coverage {means[k]['coverage']:.3f}  bad2 {means[k]['bad2']:.4f}  "
              f"bad1 {means[k]['bad1']:.4f}")
    return means


def bench_stereo(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="stereotrav bench stereo")
    ap.add_argument("--repeats", type=int, default=9, help="interleaved timed runs per size")
    ap.add_argument("--sizes", type=_size, nargs="+", default=[(640, 400, 64), (1242, 375, 128)],
                    metavar="WxHxN", help="image sizes and disparity counts (default 640x400x64 "
                    "1242x375x128)")
    ap.add_argument("--no-speed", action="store_true", help="skip the timing runs")
    ap.add_argument("--accuracy", action="store_true",
                    help="coverage and bad-2px on Middlebury Motorcycle and on the real KITTI "
                         "frames of --real-dev")
    ap.add_argument("--real-dev", metavar="DIR",
                    help="folder with real frames *_left.png, *_right.png, *_disp.png (KITTI "
                         "uint16 GT), searched recursively")
    ap.add_argument("--kitti-disparities", type=int, default=128)
    ap.add_argument("--cpu-ab", metavar="DIR",
                    help="instead: interleaved CPU-time A/B of the 2-process matcher against a base "
                         "copy of the package importable as perception_base from DIR")
    args = ap.parse_args(argv or [])
    cv2.setNumThreads(1)
    print(f"machine: {machine_description()}")
    if args.cpu_ab:
        for size in args.sizes:
            cpu_ab(size, args.repeats, args.cpu_ab)
        return 0
    if not args.no_speed:
        for size in args.sizes:
            _speed(size, args.repeats if size[0] * size[2] <= 640 * 64 else max(3, args.repeats // 2))
    if not args.accuracy:
        return 0
    ml, mr, gt = load_motorcycle()
    mid = _accuracy_table(f"accuracy: Middlebury 2014 Motorcycle {ml.shape[1]}x{ml.shape[0]}, 64 "
                          "disparities (coverage/bad2)", [("motorcycle", ml, mr, gt)], 64)
    sg = mid["SGBM_3WAY(5)"]["bad2"]
    for k in ("kostavelis", "kostavelis-triangle", "scanline"):
        verdict = "met" if mid[k]["bad2"] <= sg else "missed"
        print(f"  Middlebury {k}: bad2 {mid[k]['bad2']:.4f} vs SGBM_3WAY {sg:.4f} (goal <=): {verdict}")
    if not args.real_dev:
        print("KITTI real frames: skipped (pass --real-dev DIR)")
        return 0
    found = find_gt_frames(args.real_dev)
    if not found:
        print(f"stereotrav bench stereo: no *_left/_right/_disp.png frames under {args.real_dev}",
              file=sys.stderr)
        return 2
    frames = []
    for name, lp, rp, dp in found:
        frames.append((name, cv2.imread(str(lp), cv2.IMREAD_GRAYSCALE),
                       cv2.imread(str(rp), cv2.IMREAD_GRAYSCALE), _load_gt(dp)))
    n = args.kitti_disparities
    res = _accuracy_table(f"accuracy: {len(frames)} real KITTI frames under {args.real_dev}, {n} "
                          "disparities (coverage/bad2 on pixels with ground truth)", frames, n)
    sg = res["SGBM_3WAY(5)"]["bad2"]
    for k in ("kostavelis", "kostavelis-triangle", "scanline"):
        cov, b2 = res[k]["coverage"], res[k]["bad2"]
        verdict = "met" if cov >= 0.80 and b2 <= sg + 0.01 else "missed"
        print(f"  KITTI {k}: coverage {cov:.3f} (goal >= 0.80), bad2 {b2:.4f} vs SGBM_3WAY "
              f"{sg:.4f} + 0.01 (goal <=): {verdict}")
    return 0
