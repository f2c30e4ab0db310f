"""Stereo calibration from chessboard image pairs with OpenCV (``stereotrav calibrate``).

Views come from any stereo source delivering raw frames: a folder in a replay layout
(``NAME_left.png``/``NAME_right.png``, ``left/`` + ``right/``, ...), a recording, or a live camera
opened with ``calib=none``. Each camera is calibrated alone, then ``cv2.stereoCalibrate`` with the intrinsics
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
from ..errors import CalibrationError, CameraNotFound, FrameError
from .base import EndOfStream, StereoSource
from .replay import FolderReplay

__all__ = ["CalibrationResult", "calibrate_folder", "calibrate_source", "find_corners"]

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
    """Calibrate from chessboard pairs in a folder (any replay layout); see :func:`calibrate_source`."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CameraNotFound(f"calibration folder not found: {folder}")
    with FolderReplay(folder, calib_paths=[]) as source:  # raw images, whatever lies beside them
        return calibrate_source(source, board, square_m, out)


def calibrate_source(
    source: StereoSource, board: tuple[int, int], square_m: float, out: str | Path, *,
    max_pairs: int = 40, max_frames: int | None = None, timeout: float = 2.0,
) -> CalibrationResult:
    """Calibrate a stereo rig from chessboard views delivered by ``source`` and write ``out`` (YAML).

    Parameters
    ----------
    source : an open stereo source delivering *raw* frames (``calib=none``): a replay folder, a
        recording, or a live camera while someone moves the board around
    board : (cols, rows) inner corners of the chessboard
    square_m : side of one square in metres (sets the unit of the baseline)
    max_pairs : stop once this many views show the board in both images
    max_frames : stop after this many frames (a live camera never ends by itself)
    """
    if square_m <= 0:
        raise CalibrationError(f"square size must be positive metres, got {square_m}")
    if source.camera_info.calibration is not None and source.camera_info.calibration.maps is not None:
        raise CalibrationError("the source already rectifies its frames; open it with calib=none")
    obj = np.zeros((board[0] * board[1], 3), np.float32)
    obj[:, :2] = np.mgrid[0: board[0], 0: board[1]].T.reshape(-1, 2) * square_m
    pts_l, pts_r, rejected = [], [], []
    size = None
    seen = 0
    while len(pts_l) < max_pairs and (max_frames is None or seen < max_frames):
        try:
            frame = source.read(timeout=timeout)
        except FrameError as exc:
            rejected.append(str(exc))
            seen += 1
            continue
        except EndOfStream:
            break
        if frame is None:
            continue
        seen += 1
        name = str(frame.meta.get("name", frame.seq))
        if size is None:
            size = frame.size
        elif size != frame.size:
            raise CalibrationError(f"frame {name} is {frame.size[0]}x{frame.size[1]}, others {size[0]}x{size[1]}")
        cl, cr = find_corners(frame.left, board), find_corners(frame.right, board)
        if cl is None or cr is None:
            rejected.append(name)
            continue
        pts_l.append(cl)
        pts_r.append(cr)
    if len(pts_l) < MIN_PAIRS or size is None:
        raise CalibrationError(
            f"only {len(pts_l)} of {seen} pairs show the whole {board[0]}x{board[1]} board in "
            f"both images; need at least {MIN_PAIRS}"
        )
    objs = [obj] * len(pts_l)
    # k3 stays 0: with boards that rarely reach the image corners it overfits wildly (k3 ~ 10)
    # and the rectification then zooms into a tiny valid region
    flags = cv2.CALIB_FIX_K3
    try:
        _, K1, D1, _, _ = cv2.calibrateCamera(objs, pts_l, size, None, None, flags=flags)
        _, K2, D2, _, _ = cv2.calibrateCamera(objs, pts_r, size, None, None, flags=flags)
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-6)
        # joint refinement from the per-camera estimates
        rms, K1, D1, K2, D2, R, T, _E, _F = cv2.stereoCalibrate(
            objs, pts_l, pts_r, K1, D1, K2, D2, size, criteria=crit,
            flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS,
        )
    except cv2.error as exc:
        raise CalibrationError(f"OpenCV calibration failed: {str(exc).strip()[:200]}") from None
    path = save_opencv_stereo(out, K1, D1, K2, D2, R, T, size, extra={"rms": float(rms)})
    return CalibrationResult(
        calibration=load_calibration(path), rms=float(rms), pairs_used=len(pts_l),
        pairs_total=seen, rejected=tuple(rejected), path=path,
    )
