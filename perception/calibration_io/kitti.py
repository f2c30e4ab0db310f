"""KITTI ``calib.txt`` (odometry or raw labels, or bare rows of 12 numbers)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..calibration import StereoCalibration
from ..errors import CalibrationError

PathLike = str | Path

_KITTI_LABEL = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*:\s*(.*)$")


def _looks_like_kitti(path: Path) -> bool:
    if not path.is_file() or path.suffix.lower() in (".json", ".yaml", ".yml", ".xml"):
        return False
    try:
        head = path.read_text(errors="replace")[:4096]
    except OSError:
        return False
    for line in head.splitlines():
        if not line.strip():
            continue
        m = _KITTI_LABEL.match(line)
        if m:
            return m.group(1).startswith(("P", "S_", "K_", "R_", "T_", "calib_time", "Tr", "corner"))
        return len(line.split()) == 12
    return False


def parse_kitti(text: str, source: str = "") -> dict[str, np.ndarray]:
    """Rows of a KITTI calibration text as arrays by label; bare 12-number rows become P0, P1, ..."""
    out: dict[str, np.ndarray] = {}
    bare = 0
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        m = _KITTI_LABEL.match(line)
        label, rest = (m.group(1), m.group(2)) if m else (None, line)
        if label == "calib_time":
            continue
        try:
            values = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError:
            raise CalibrationError(f"{source}: line {n} is not numbers: {line.strip()[:60]!r}") from None
        if label is None:
            if values.size != 12:
                raise CalibrationError(f"{source}: unlabelled line {n} must hold 12 numbers (a 3x4 P)")
            label = f"P{bare}"
            bare += 1
        out[label] = values
    return out


def load_kitti(
    path: PathLike, *, image_size: tuple[int, int] | None = None, pair: str | None = None
) -> StereoCalibration:
    """KITTI calibration: ``P0``/``P1`` (grey) or ``P2``/``P3`` (colour), odometry or raw labels.

    The image size comes from ``S_rect_0X`` when present, else from ``image_size`` (KITTI's
    odometry ``calib.txt`` does not store it).
    """
    p = Path(path)
    if not p.is_file():
        raise CalibrationError(f"calibration file not found: {p}")
    try:
        rows = parse_kitti(p.read_text(), str(p))
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"cannot read calibration {p}: {exc}") from None
    cams = {"grey": (0, 1), "gray": (0, 1), "color": (2, 3), "colour": (2, 3)}
    if pair is not None and pair not in cams:
        raise CalibrationError(f"pair must be 'grey' or 'color', got {pair!r}")

    def proj(i: int) -> np.ndarray | None:
        for key in (f"P{i}", f"P_rect_0{i}", f"P_rect_{i:02d}"):
            if key in rows:
                if rows[key].size != 12:
                    raise CalibrationError(f"{p}: {key} must hold 12 numbers")
                return rows[key].reshape(3, 4)
        return None

    order = [cams[pair]] if pair else [(0, 1), (2, 3)]
    for li, ri in order:
        Pl, Pr = proj(li), proj(ri)
        if Pl is not None and Pr is not None:
            break
    else:
        raise CalibrationError(f"{p}: no P{order[0][0]}/P{order[0][1]} projection rows found")
    size = None
    if f"S_rect_0{li}" in rows:
        s = rows[f"S_rect_0{li}"]
        size = (round(s[0]), round(s[1]))
    if size is None:
        if image_size is None:
            raise CalibrationError(f"{p} carries no image size; pass image_size=(width, height)")
        size = (int(image_size[0]), int(image_size[1]))
    elif image_size is not None and tuple(map(int, image_size)) != size:
        raise CalibrationError(f"{p} is for {size[0]}x{size[1]} images, got {image_size[0]}x{image_size[1]}")
    if abs(Pl[0, 0] - Pr[0, 0]) > 1e-6 * Pl[0, 0]:
        raise CalibrationError(f"{p}: P{li} and P{ri} have different focal lengths (not rectified)")
    # P = K [I | t]: camera centre offsets are K^-1 P[:, 3]; the baseline is their x difference.
    Kl = Pl[:, :3]
    tl = np.linalg.solve(Kl, Pl[:, 3])
    tr = np.linalg.solve(Pr[:, :3], Pr[:, 3])
    baseline = float(tl[0] - tr[0])
    if baseline <= 0:
        raise CalibrationError(f"{p}: P{ri} is not to the right of P{li} (baseline {baseline:g})")
    return StereoCalibration(
        f=float(Pl[0, 0]), cx=float(Pl[0, 2]), cy=float(Pl[1, 2]), baseline=baseline,
        width=size[0], height=size[1], doffs=float(Pr[0, 2] - Pl[0, 2]), source=f"{p} P{li}/P{ri}",
    )
