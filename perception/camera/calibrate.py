"""Stereo calibration from chessboard image pairs with OpenCV (``stereotrav calibrate``).

Pairs are found with the replay folder layouts (``NAME_left.png``/``NAME_right.png``, ``left/`` +
``right/``, ...); each camera is calibrated alone, then ``cv2.stereoCalibrate`` with the intrinsics
fixed gives ``R``/``T``. The result is written as an OpenCV stereo YAML (``T`` in metres) and read
back through :func:`perception.calibration_io.load_calibration`, so what the robot later loads is
exactly what was checked here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..calibration import StereoCalibration
from ..calibration_io import load_calibration, save_opencv_stereo
from ..errors import CalibrationError, CameraNotFound
from .replay import scan_folder

__all__ = ["CalibrationResult", "calibrate_folder", "find_corners"]

MIN_PAIRS = 4


@dataclass(frozen=True)
class CalibrationResult:
    """What :func:`calibrate_folder` found and wrote."""

    calibration: StereoCalibration
    rms: float
    pairs_used: int
    pairs_total: int
    rejected: tuple[str, ...]
    path: Path


def find_corners(grey: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel inner corners ``(N, 1, 2)`` float32 of a ``board`` = (cols, rows) chessboard, or None."""
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(grey, board, flags=flags)
    if not ok:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    return cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1), crit)


def calibrate_folder(
    folder: str | Path, board: tuple[int, int], square_m: float, out: str | Path
) -> CalibrationResult:
    """Calibrate a stereo rig from chessboard pairs in ``folder`` and write ``out`` (YAML).

    Parameters
    ----------
    board : (cols, rows) inner corners of the chessboard
    square_m : side of one square in metres (sets the unit of the baseline)
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise CameraNotFound(f"calibration folder not found: {folder}")
    if square_m <= 0:
        raise CalibrationError(f"square size must be positive metres, got {square_m}")
    _layout, items, _calib, _pair = scan_folder(folder)
    obj = np.zeros((board[0] * board[1], 3), np.float32)
    obj[:, :2] = np.mgrid[0: board[0], 0: board[1]].T.reshape(-1, 2) * square_m
    pts_l, pts_r, rejected = [], [], []
    size = None
    for item in items:
        if item.left is None or item.right is None:
            rejected.append(item.name)
            continue
        left = cv2.imread(str(item.left), cv2.IMREAD_GRAYSCALE)
        right = cv2.imread(str(item.right), cv2.IMREAD_GRAYSCALE)
        if left is None or right is None or left.shape != right.shape:
            rejected.append(item.name)
            continue
        if size is None:
            size = (left.shape[1], left.shape[0])
        elif size != (left.shape[1], left.shape[0]):
            raise CalibrationError(f"{item.name} is {left.shape[1]}x{left.shape[0]}, others {size[0]}x{size[1]}")
        cl, cr = find_corners(left, board), find_corners(right, board)
        if cl is None or cr is None:
            rejected.append(item.name)
            continue
        pts_l.append(cl)
        pts_r.append(cr)
    if len(pts_l) < MIN_PAIRS or size is None:
        raise CalibrationError(
            f"only {len(pts_l)} of {len(items)} pairs show the whole {board[0]}x{board[1]} board in "
            f"both images; need at least {MIN_PAIRS}"
        )
    objs = [obj] * len(pts_l)
    try:
        _, K1, D1, _, _ = cv2.calibrateCamera(objs, pts_l, size, None, None)
        _, K2, D2, _, _ = cv2.calibrateCamera(objs, pts_r, size, None, None)
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-6)
        rms, K1, D1, K2, D2, R, T, _E, _F = cv2.stereoCalibrate(
            objs, pts_l, pts_r, K1, D1, K2, D2, size, criteria=crit, flags=cv2.CALIB_FIX_INTRINSIC
        )
    except cv2.error as exc:
        raise CalibrationError(f"OpenCV calibration failed: {str(exc).strip()[:200]}") from None
    path = save_opencv_stereo(out, K1, D1, K2, D2, R, T, size, extra={"rms": float(rms)})
    return CalibrationResult(
        calibration=load_calibration(path), rms=float(rms), pairs_used=len(pts_l),
        pairs_total=len(items), rejected=tuple(rejected), path=path,
    )
