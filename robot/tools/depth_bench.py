"""``stereotrav bench depth``: depth error against distance on simulated scenes with ground truth.

Renders scenes of the simulation's dataset generator (PyBullet, textured ground and obstacles,
sensor noise) with their true depth, runs each matcher, converts its fixed-point disparity to
metres with the rig's calibration, and reports the median and 90th-percentile absolute depth
error per distance bin -- the curve camera makers publish for their depth sensors. Writes a
PNG and a CSV table, and prints the table.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from perception import disparity as fmt

MATCHER_CHOICES = ("kostavelis", "scanline", "sgbm", "bm")


def depth_errors(disp: np.ndarray, depth_true: np.ndarray, f_px: float, baseline_m: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``(true depth, |error|)`` in metres over the pixels with both a disparity and a truth."""
    z = fmt.disparity_to_depth(disp, f_px, baseline_m)
    ok = np.isfinite(z) & np.isfinite(depth_true) & (depth_true > 0)
    return depth_true[ok].astype(np.float64), np.abs(z[ok] - depth_true[ok]).astype(np.float64)


def error_curve(true_m: np.ndarray, err_m: np.ndarray, edges: np.ndarray, min_count: int = 50
                ) -> list[dict[str, float]]:
    """Per distance bin: centre, count, median and 90th percentile of the absolute error
    (NaN where fewer than ``min_count`` pixels fall in the bin)."""
    rows = []
    which = np.digitize(true_m, edges) - 1
    for b in range(len(edges) - 1):
        e = err_m[which == b]
        enough = e.size >= min_count
        rows.append({
            "lo_m": float(edges[b]), "hi_m": float(edges[b + 1]), "count": int(e.size),
            "median_m": float(np.median(e)) if enough else float("nan"),
            "p90_m": float(np.percentile(e, 90)) if enough else float("nan"),
        })
    return rows


def bench_depth(argv: Sequence[str] | None = None) -> int:
    """The steps: render the scenes and pool each matcher's depth errors, bin them, write the
    CSV and the plot, print the table."""
    ap = argparse.ArgumentParser(prog="stereotrav bench depth")
    ap.add_argument("--scenes", type=int, default=6, help="simulated scenes (default 6)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--matchers", default="kostavelis,scanline,sgbm",
                    help=f"comma-separated, from {', '.join(MATCHER_CHOICES)}")
    ap.add_argument("--max-distance", type=float, default=6.0, help="last bin edge, m")
    ap.add_argument("--bin", type=float, default=0.5, help="bin width, m")
    ap.add_argument("--out", default="out/bench_depth", help="folder for depth_error.png/.csv")
    args = ap.parse_args(list(argv or []))
    names = [m.strip() for m in args.matchers.split(",") if m.strip()]
    bad = [m for m in names if m not in MATCHER_CHOICES]
    if bad or not names or args.scenes < 1 or args.bin <= 0 or args.max_distance <= args.bin:
        print(f"stereotrav bench depth: bad arguments (matchers {bad or names}, scenes "
              f"{args.scenes}, bin {args.bin}, max distance {args.max_distance})", file=sys.stderr)
        return 2
    pooled, cal = _pooled_errors(names, args.scenes, args.seed)
    edges = np.arange(0.0, args.max_distance + 1e-9, args.bin)
    curves = {m: error_curve(np.concatenate(t), np.concatenate(e), edges) for m, (t, e) in pooled.items()}

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    _write_csv(out / "depth_error.csv", curves)
    _plot(out / "depth_error.png", curves, cal, args.scenes, args.bin, args.max_distance)
    print(f"depth error vs distance: {args.scenes} simulated scenes (seed {args.seed}), "
          f"calibration f={cal.f:.1f} px B={cal.baseline:.3f} m, {os.cpu_count()} cores")
    print("  " + f"{'bin (m)':>11s} " + " ".join(f"{m + ' med/p90 (m)':>26s}" for m in names))
    for b in range(len(edges) - 1):
        cells = []
        for m in names:
            row = curves[m][b]
            cells.append(f"{row['median_m']:8.3f} / {row['p90_m']:6.3f} (n={row['count']:6d})")
        print(f"  {edges[b]:4.1f}-{edges[b + 1]:4.1f} m  " + "  ".join(cells))
    print(f"wrote {out / 'depth_error.png'} and {out / 'depth_error.csv'}")
    return 0


def _pooled_errors(names: list[str], scenes: int, seed: int):
    """``({matcher: (true depths, errors) per scene}, calibration)`` over ``scenes`` rendered
    scenes of the dataset generator."""
    import cv2

    from perception.terrain import DEFAULT_SPEC
    from robot.pipeline import make_host_matcher
    from robot.sim.dataset import DatasetConfig, make_sample

    cv2.setNumThreads(1)
    cfg = DatasetConfig(scenes=scenes, seed=seed)
    hosts = {m: make_host_matcher(m, DEFAULT_SPEC) for m in names}
    pooled: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {m: ([], []) for m in names}
    cal = None
    for i in range(scenes):
        sample = make_sample(cfg, i)
        r = sample.render
        cal = r.calibration
        for m, host in hosts.items():
            t, e = depth_errors(host(r.left, r.right), r.depth, cal.f, cal.baseline)
            pooled[m][0].append(t)
            pooled[m][1].append(e)
    return pooled, cal


def _write_csv(path: Path, curves: dict[str, list[dict[str, float]]]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["matcher", "lo_m", "hi_m", "count", "median_m", "p90_m"])
        for m, rows in curves.items():
            for row in rows:
                w.writerow([m, row["lo_m"], row["hi_m"], row["count"],
                            f"{row['median_m']:.4f}", f"{row['p90_m']:.4f}"])


def _plot(path: Path, curves: dict[str, list[dict[str, float]]], cal, scenes: int,
          bin_m: float, max_distance: float) -> None:
    """Median and 90th percentile per matcher against distance, over the quantisation floor."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for m, rows in curves.items():
        c = [(r["lo_m"] + r["hi_m"]) / 2 for r in rows]
        line, = ax.plot(c, [r["median_m"] for r in rows], "-o", ms=3, label=f"{m} median")
        ax.plot(c, [r["p90_m"] for r in rows], "--", color=line.get_color(), label=f"{m} 90th pct")
    if cal is not None:  # one disparity step of the fixed-point format, as a floor
        zs = np.linspace(max(bin_m / 2, 0.2), max_distance, 50)
        ax.plot(zs, zs ** 2 / (cal.f * cal.baseline) / fmt.DPP, ":", color="grey",
                label="1/16 px quantisation")
    ax.set_xlabel("true distance (m)")
    ax.set_ylabel("absolute depth error (m)")
    ax.set_title(f"depth error vs distance: {scenes} simulated scenes"
                 + (f", f={cal.f:.0f} px, B={cal.baseline:.3f} m" if cal else ""))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
