"""Test helpers for the models tests: tiny labelled stereo folders and a toy feature extractor.

The folders follow the simulator's layout (contract 1) and are rendered here from first
principles -- a random texture on a ground plane whose disparity grows linearly below the
horizon, with an optional fronto-parallel box obstacle standing on it -- so the dataset and CLI
tests need neither PyBullet nor /work/shared. The right image is the left forward-warped by the
per-pixel disparity with a z-buffer (nearer surfaces win), occlusions filled with fresh noise.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np

F_PX = 100.0
BASELINE_M = 0.1
THRESHOLD_M = 0.5


def render_scene(rng: np.random.Generator, width: int = 160, height: int = 120,
                 obstacle_distance_m: float | None = None,
                 horizon: int = 40, slope: float = 0.4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left, right (uint8) and the true disparity (float32, px) of one synthetic scene."""
    v = np.arange(height, dtype=np.float32)[:, None]
    disp = np.broadcast_to(np.clip((v - horizon) * slope, 0.0, None), (height, width)).copy()
    if obstacle_distance_m is not None:
        d_obs = F_PX * BASELINE_M / obstacle_distance_m
        base = round(horizon + d_obs / slope)  # ground row with the obstacle's disparity
        base = min(base, height - 1)
        top = max(0, base - int(1.2 * d_obs) - 10)
        x0 = int(rng.integers(width // 5, width // 2))
        x1 = min(width - 1, x0 + int(rng.integers(width // 4, width // 2)))
        disp[top:base, x0:x1] = d_obs
    noise = rng.integers(0, 256, (height, width + 64), dtype=np.uint8)
    texture = cv2.GaussianBlur(noise, (3, 3), 0.8)
    left = texture[:, :width].copy()
    right = rng.integers(0, 256, (height, width), dtype=np.uint8)
    di = np.rint(disp).astype(np.int64)
    xs = np.arange(width)
    for row in range(height):
        order = np.argsort(di[row], kind="stable")  # far first, near overwrite
        xr = xs[order] - di[row, order]
        ok = xr >= 0
        right[row, xr[ok]] = left[row, xs[order][ok]]
    return left, right, disp


def make_folder(root: Path, n: int, seed: int = 0, width: int = 160, height: int = 120,
                with_calibration: bool = True) -> Path:
    """Write a balanced labelled folder of ``n`` scenes; returns ``root``.

    Even scenes have an obstacle nearer than the threshold (non-traversable), odd scenes have
    none or one beyond 1 m (traversable).
    """
    rng = np.random.default_rng(seed)
    scenes = root / "scenes"
    scenes.mkdir(parents=True, exist_ok=True)
    calib = {"f": F_PX, "cx": width / 2, "cy": height / 2, "baseline": BASELINE_M,
             "width": width, "height": height, "doffs": 0.0}
    rows = []
    for i in range(n):
        sid = f"s{seed:02d}_{i:04d}"
        if i % 2 == 0:
            dist: float | None = float(rng.uniform(0.3, 0.45))
            kind = "box"
        elif rng.random() < 0.5:
            dist, kind = None, ""
        else:
            dist, kind = float(rng.uniform(1.2, 2.0)), "box"
        left, right, _ = render_scene(rng, width, height, dist)
        cv2.imwrite(str(scenes / f"{sid}_left.png"), left)
        cv2.imwrite(str(scenes / f"{sid}_right.png"), right)
        label = "non-traversable" if dist is not None and dist < THRESHOLD_M else "traversable"
        rows.append([sid, label, "" if dist is None else f"{dist:.3f}", kind, "noise"])
    with (root / "labels.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["scene_id", "label", "distance_m", "obstacle_kind", "ground_kind"])
        w.writerows(rows)
    if with_calibration:
        (root / "calibration.json").write_text(json.dumps(calib))
    (root / "dataset.json").write_text(json.dumps(
        {"format": "stereotrav-sim", "version": 1, "seed": seed, "threshold_m": THRESHOLD_M,
         "calibration": calib}))
    return root


class ToyExtractor:
    """Cheap stand-in for the matcher + terrain pipeline, used only to test the caching and
    parallel machinery (not the features): mean |left - right| over ``bins`` row bands."""

    def __init__(self, spec, stereo_params, calibration):
        self.bins = int(dict(spec).get("bins", 8))
        self.key = json.dumps({"toy": 1, "spec": dict(spec), "calibration": calibration},
                              sort_keys=True)

    def __call__(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        diff = np.abs(left.astype(np.int16) - right.astype(np.int16)).astype(np.float32)
        bands = np.array_split(diff, self.bins, axis=0)
        return np.array([b.mean() for b in bands], dtype=np.float32)


def toy_extractor(spec, stereo_params, calibration) -> ToyExtractor:
    return ToyExtractor(spec, stereo_params, calibration)
