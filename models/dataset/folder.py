"""A labelled stereo folder: its layout, its parsing and checks, and reading one scene's pair.

The layout is the simulator's dataset layout (contract 1), or any user folder in the same shape,
so recordings can be labelled by hand::

    DIR/labels.csv        scene_id,label,distance_m,... (label: traversable | non-traversable)
    DIR/calibration.json  StereoCalibration.to_dict()
    DIR/scenes/<scene_id>_left.png, DIR/scenes/<scene_id>_right.png   8-bit rectified pair
    DIR/dataset.json      optional: format, seed, threshold_m, ...
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DatasetError

LABEL_VALUES: dict[str, int] = {"traversable": 1, "non-traversable": 0}
REQUIRED_COLUMNS = ("scene_id", "label")


@dataclass(frozen=True)
class SceneRecord:
    """One labelled pair of a folder.

    Attributes
    ----------
    scene_id : str
    label : int
        1 = traversable, 0 = non-traversable.
    distance_m : float
        Distance of the nearest obstacle in the corridor, NaN when none.
    columns : dict
        Every column of the scene's ``labels.csv`` row, as text.
    left, right : Path
    """

    scene_id: str
    label: int
    distance_m: float
    columns: dict[str, str]
    left: Path
    right: Path


@dataclass(frozen=True)
class LabelledFolder:
    """A parsed labelled stereo folder (see the module docstring for the layout)."""

    root: Path
    scenes: tuple[SceneRecord, ...]
    calibration: dict[str, Any]
    info: dict[str, Any]

    @property
    def threshold_m(self) -> float | None:
        """Labelling distance threshold from ``dataset.json`` (None if not recorded)."""
        t = self.info.get("threshold_m")
        return float(t) if isinstance(t, (int, float)) else None

    def __len__(self) -> int:
        return len(self.scenes)


def _parse_distance(text: str, where: str) -> float:
    text = (text or "").strip()
    if text == "" or text.lower() in {"nan", "none", "inf"}:
        return math.nan
    try:
        value = float(text)
    except ValueError as exc:
        raise DatasetError(f"{where}: distance_m {text!r} is not a number") from exc
    if not math.isfinite(value) or value < 0:
        raise DatasetError(f"{where}: distance_m must be a non-negative number, got {text!r}")
    return value


def read_folder(path: str | Path) -> LabelledFolder:
    """Parse and check a labelled folder.

    Raises
    ------
    DatasetError
        Missing ``labels.csv``/``calibration.json``, bad header, unknown label, duplicate or
        unsafe scene id, or missing images (the message names the first offenders).
    """
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"dataset folder not found: {root}")
    labels = root / "labels.csv"
    if not labels.is_file():
        raise DatasetError(f"{root} has no labels.csv (header: scene_id,label,distance_m,...)")
    calib_path = root / "calibration.json"
    if not calib_path.is_file():
        raise DatasetError(f"{root} has no calibration.json (StereoCalibration.to_dict())")
    try:
        calibration = json.loads(calib_path.read_text())
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{calib_path}: not readable JSON ({exc})") from exc
    if not isinstance(calibration, dict):
        raise DatasetError(f"{calib_path}: expected a JSON object")
    info: dict[str, Any] = {}
    info_path = root / "dataset.json"
    if info_path.is_file():
        try:
            info = json.loads(info_path.read_text())
        except (OSError, ValueError) as exc:
            raise DatasetError(f"{info_path}: not readable JSON ({exc})") from exc
    scenes: list[SceneRecord] = []
    seen: set[str] = set()
    missing: list[str] = []
    try:
        with labels.open(newline="") as fh:
            reader = csv.DictReader(fh)
            header = [h.strip() for h in (reader.fieldnames or [])]
            absent = [c for c in REQUIRED_COLUMNS if c not in header]
            if absent:
                raise DatasetError(
                    f"{labels}: header {header} lacks column(s) {absent} "
                    f"(expected scene_id,label,distance_m,...)"
                )
            for lineno, row in enumerate(reader, start=2):
                row = {(k or "").strip(): (v or "").strip() for k, v in row.items()}
                where = f"{labels}:{lineno}"
                sid = row["scene_id"]
                if not sid or "/" in sid or "\\" in sid or sid in {".", ".."}:
                    raise DatasetError(f"{where}: invalid scene_id {sid!r}")
                if sid in seen:
                    raise DatasetError(f"{where}: duplicate scene_id {sid!r}")
                seen.add(sid)
                lab = row["label"].lower()
                if lab not in LABEL_VALUES:
                    raise DatasetError(
                        f"{where}: label {row['label']!r} is not 'traversable' or 'non-traversable'"
                    )
                left = root / "scenes" / f"{sid}_left.png"
                right = root / "scenes" / f"{sid}_right.png"
                for p in (left, right):
                    if not p.is_file():
                        missing.append(str(p.relative_to(root)))
                scenes.append(SceneRecord(
                    scene_id=sid,
                    label=LABEL_VALUES[lab],
                    distance_m=_parse_distance(row.get("distance_m", ""), where),
                    columns=row,
                    left=left,
                    right=right,
                ))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DatasetError(f"{labels}: cannot read ({exc})") from exc
    if missing:
        more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        raise DatasetError(f"{root}: missing image files {missing[:5]}{more}")
    if not scenes:
        raise DatasetError(f"{labels} lists no scenes")
    return LabelledFolder(root=root, scenes=tuple(scenes), calibration=calibration, info=info)


def read_pair(scene: SceneRecord) -> tuple[np.ndarray, np.ndarray]:
    """A scene's left and right images as 8-bit grey arrays of one size (:class:`DatasetError`
    if one cannot be decoded, is not 8-bit after reduction, or the sizes differ)."""
    import cv2

    imgs = []
    for p in (scene.left, scene.right):
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DatasetError(f"scene {scene.scene_id}: OpenCV cannot decode {p}")
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        if img.dtype != np.uint8:
            raise DatasetError(f"scene {scene.scene_id}: {p} is {img.dtype}, expected 8-bit")
        imgs.append(img)
    if imgs[0].shape != imgs[1].shape:
        raise DatasetError(
            f"scene {scene.scene_id}: left {imgs[0].shape} and right {imgs[1].shape} differ in size"
        )
    return imgs[0], imgs[1]
