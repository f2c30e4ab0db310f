"""Contact sheets of a dataset folder: colour views with the mask tinted in and the label."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from .dataset import read_labels
from .errors import DatasetError

#: Overlay colours (BGR) per mask class: ground green, obstacle red, negative magenta.
_TINT = {1: (60, 170, 60), 2: (40, 40, 230), 3: (220, 40, 220)}


def tile(folder: Path, row: dict[str, str], width: int = 320, overlay: float = 0.35) -> np.ndarray:
    """One labelled tile: colour view, mask tinted in, label and distance printed."""
    sid = row["scene_id"]
    color = cv2.imread(str(folder / "scenes" / f"{sid}_color.png"), cv2.IMREAD_COLOR)
    mask = cv2.imread(str(folder / "scenes" / f"{sid}_mask.png"), cv2.IMREAD_UNCHANGED)
    if color is None or mask is None:
        raise DatasetError(f"scene {sid}: colour or mask image missing in {folder}")
    out = color.astype(np.float32)
    for cls, bgr in _TINT.items():
        sel = mask == cls
        out[sel] = (1 - overlay) * out[sel] + overlay * np.array(bgr, np.float32)
    out = out.astype(np.uint8)
    scale = width / out.shape[1]
    out = cv2.resize(out, (width, int(round(out.shape[0] * scale))), interpolation=cv2.INTER_AREA)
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
                  columns: int = 4, tile_width: int = 320) -> Path:
    """Write a PNG grid of the first ``count`` scenes of a dataset; returns its path."""
    folder = Path(folder)
    rows = read_labels(folder)[: max(1, int(count))]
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
