"""Contact sheets of a dataset folder: colour views, mask outlines, label and distance."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from ..sim.dataset import read_labels
from ..sim.errors import DatasetError

#: Outline colours (BGR) per mask class: obstacle red, negative obstacle magenta.
_TINT = {1: (60, 170, 60), 2: (40, 40, 230), 3: (220, 40, 220)}


def tile(folder: Path, row: dict[str, str], width: int = 320) -> np.ndarray:
    """One labelled tile: colour view, obstacle/hole outlines from the mask, label, distance."""
    sid = row["scene_id"]
    color = cv2.imread(str(folder / "scenes" / f"{sid}_color.png"), cv2.IMREAD_COLOR)
    mask = cv2.imread(str(folder / "scenes" / f"{sid}_mask.png"), cv2.IMREAD_UNCHANGED)
    if color is None or mask is None:
        raise DatasetError(f"scene {sid}: colour or mask image missing in {folder}")
    scale = width / color.shape[1]
    size = (width, int(round(color.shape[0] * scale)))
    out = cv2.resize(color, size, interpolation=cv2.INTER_AREA)
    small = cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST)
    # Outlines only, so the picture itself stays visible.
    for cls in (2, 3):
        contours, _ = cv2.findContours((small == cls).astype(np.uint8), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, _TINT[cls], 1, cv2.LINE_AA)
    nontrav = row["label"] != "traversable"
    dist = f"{float(row['distance_m']):.2f} m" if row.get("distance_m") else "clear"
    text = f"{sid} {'STOP' if nontrav else 'GO'} {dist} {row.get('obstacle_kind', '')}"
    cv2.rectangle(out, (0, 0), (width - 1, 18), (0, 0, 0), -1)
    cv2.putText(out, text, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42,
                (80, 80, 255) if nontrav else (120, 255, 120), 1, cv2.LINE_AA)
    cv2.putText(out, row.get("ground_kind", ""), (4, out.shape[0] - 6), cv2.FONT_HERSHEY_SIMPLEX,
                0.38, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.rectangle(out, (0, 0), (width - 1, out.shape[0] - 1),
                  (0, 0, 255) if nontrav else (0, 200, 0), 2)
    return out


def contact_sheet(folder: str | os.PathLike[str], out: str | os.PathLike[str], count: int = 24,
                  columns: int = 4, tile_width: int = 320, every: int = 1) -> Path:
    """Write a PNG grid of ``count`` scenes (every ``every``-th) of a dataset; returns its path."""
    folder = Path(folder)
    rows = read_labels(folder)[:: max(1, int(every))][: max(1, int(count))]
    if not rows:
        raise DatasetError(f"{folder}/labels.csv lists no scenes")
    tiles = [tile(folder, r, tile_width) for r in rows]
    h, w = tiles[0].shape[:2]
    n_rows = (len(tiles) + columns - 1) // columns
    sheet = np.zeros((n_rows * h, columns * w, 3), np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, columns)
        sheet[r * h:(r + 1) * h, c * w:(c + 1) * w] = t
    outp = Path(out)
    outp.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(outp), sheet):
        raise DatasetError(f"cannot write {outp}")
    return outp
