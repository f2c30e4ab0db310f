"""OpenCV stereo calibrations (``K1``/``D1``/``K2``/``D2``/``R``/``T``): rectify a raw rig into
remap tables, write the YAML that ``stereotrav calibrate`` produces, apply the tables."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..calibration import StereoCalibration
from ..errors import CalibrationError
from .documents import _get, _matrix, _size_from

PathLike = str | Path

_K1_KEYS = ("K1", "M1", "cameraMatrix1", "camera_matrix_left", "left_camera_matrix")
_K2_KEYS = ("K2", "M2", "cameraMatrix2", "camera_matrix_right", "right_camera_matrix")
_D1_KEYS = ("D1", "distCoeffs1", "dist_coeffs_left", "left_distortion")
_D2_KEYS = ("D2", "distCoeffs2", "dist_coeffs_right", "right_distortion")


def _baseline_scale(T: np.ndarray, declared: str | None, units: str, src: str) -> float:
    unit = (declared or units or "auto").lower()
    table = {"m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0,
             "cm": 0.01, "mm": 0.001, "millimeter": 0.001, "millimeters": 0.001}
    if unit in table:
        return table[unit]
    if unit != "auto":
        raise CalibrationError(f"{src}: unknown unit {unit!r} for T (use m, cm or mm)")
    b = float(np.linalg.norm(T))
    if b < 1.0:
        return 1.0
    if 10.0 <= b <= 2000.0:
        return 0.001
    raise CalibrationError(
        f"{src}: |T| = {b:g} is ambiguous (centimetres? metres?); pass units='m'|'cm'|'mm' "
        "or add a 'units' key to the file"
    )


def _from_opencv_doc(
    doc: dict[str, Any], src: str, image_size: tuple[int, int] | None, units: str
) -> StereoCalibration:
    K1 = _matrix(_get(doc, _K1_KEYS, "K1", src), (3, 3), "K1", src)
    K2 = _matrix(_get(doc, _K2_KEYS, "K2", src), (3, 3), "K2", src)
    D1 = _matrix(_get(doc, _D1_KEYS, "D1", src), None, "D1", src).ravel()
    D2 = _matrix(_get(doc, _D2_KEYS, "D2", src), None, "D2", src).ravel()
    R = _matrix(_get(doc, ("R",), "R", src), (3, 3), "R", src)
    T = _matrix(_get(doc, ("T",), "T", src), (3,), "T", src)
    size = _size_from(doc, src, image_size)
    declared = doc.get("units") or doc.get("unit") or doc.get("T_units")
    scale = _baseline_scale(T, declared if isinstance(declared, str) else None, units, src)
    model = str(doc.get("distortion_model", doc.get("model", "pinhole"))).lower()
    stored = None
    if all(k in doc for k in ("R1", "R2", "P1", "P2")):
        stored = tuple(_matrix(doc[k], s, k, src) for k, s in
                       (("R1", (3, 3)), ("R2", (3, 3)), ("P1", (3, 4)), ("P2", (3, 4))))
    return from_opencv_stereo(
        K1, D1, K2, D2, R, T * scale, size, fisheye=model in ("fisheye", "equidistant"),
        rectification=stored, source=src,
    )


def from_opencv_stereo(
    K1: np.ndarray,
    D1: np.ndarray,
    K2: np.ndarray,
    D2: np.ndarray,
    R: np.ndarray,
    T: np.ndarray,
    size: tuple[int, int],
    *,
    alpha: float = 0.0,
    fisheye: bool = False,
    rectification: tuple[np.ndarray, ...] | None = None,
    source: str = "",
) -> StereoCalibration:
    """Rectify a raw stereo rig (OpenCV conventions, ``T`` in metres) into a StereoCalibration.

    Parameters
    ----------
    K1, K2 : (3, 3) camera matrices; D1, D2 : distortion coefficients (4, 5, 8, 12 or 14)
    R : (3, 3), T : (3,)
        Pose of camera 2 relative to camera 1 (``X2 = R X1 + T``); camera 2 must be on the right.
    size : (width, height) of the raw images (the rectified images have the same size).
    alpha : free scaling of ``cv2.stereoRectify`` (0 = only valid pixels, 1 = all pixels).
    rectification : (R1, R2, P1, P2), optional
        Use these instead of computing them.

    Returns
    -------
    StereoCalibration with ``maps`` = fixed-point (``CV_16SC2`` + ``CV_16UC1``) remap tables
    ``(left_xy, left_frac, right_xy, right_frac)`` for :func:`apply_maps`.
    """
    w, h = int(size[0]), int(size[1])
    K1, K2, R = (np.asarray(m, np.float64).reshape(3, 3) for m in (K1, K2, R))
    D1, D2 = (np.asarray(d, np.float64).reshape(1, -1) for d in (D1, D2))
    T = np.asarray(T, np.float64).reshape(3, 1)
    if T[0, 0] >= 0:
        raise CalibrationError(
            f"calibration {source}: T = {T.ravel().tolist()} puts camera 2 left of camera 1 (T.x must be "
            "negative for a left/right pair); swap the cameras or check the file"
        )
    if abs(T[1, 0]) > abs(T[0, 0]):
        raise CalibrationError(f"calibration {source}: vertical stereo rigs are not supported")
    try:
        if rectification is not None:
            R1, R2, P1, P2 = (np.asarray(m, np.float64) for m in rectification)
        elif fisheye:
            R1, R2, P1, P2, _Q = cv2.fisheye.stereoRectify(
                K1, D1[:, :4], K2, D2[:, :4], (w, h), R, T, flags=cv2.CALIB_ZERO_DISPARITY,
                balance=alpha,
            )
        else:
            R1, R2, P1, P2, _Q, _r1, _r2 = cv2.stereoRectify(
                K1, D1, K2, D2, (w, h), R, T, flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha
            )
        init = cv2.fisheye.initUndistortRectifyMap if fisheye else cv2.initUndistortRectifyMap
        d1 = D1[:, :4] if fisheye else D1
        d2 = D2[:, :4] if fisheye else D2
        lx, ly = init(K1, d1, R1, P1[:, :3], (w, h), cv2.CV_16SC2)
        rx, ry = init(K2, d2, R2, P2[:, :3], (w, h), cv2.CV_16SC2)
    except cv2.error as exc:
        raise CalibrationError(f"calibration {source}: OpenCV rejected it: {str(exc).strip()[:200]}") from None
    f = float(P1[0, 0])
    return StereoCalibration(
        f=f, cx=float(P1[0, 2]), cy=float(P1[1, 2]), baseline=float(-P2[0, 3] / P2[0, 0]),
        width=w, height=h, doffs=float(P2[0, 2] - P1[0, 2]), source=source, maps=(lx, ly, rx, ry),
    )


def save_opencv_stereo(
    path: PathLike, K1: np.ndarray, D1: np.ndarray, K2: np.ndarray, D2: np.ndarray,
    R: np.ndarray, T: np.ndarray, size: tuple[int, int], *, extra: dict[str, float] | None = None,
    units: str | None = "m",
) -> Path:
    """Write an OpenCV stereo calibration YAML that :func:`load_calibration` reads.

    ``units`` names the unit of ``T`` in the file (None writes no ``units`` key, as most tools).
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    try:
        fs.write("image_width", int(size[0]))
        fs.write("image_height", int(size[1]))
        if units:
            fs.write("units", units)
        for name, m, shape in (("K1", K1, (3, 3)), ("D1", D1, (1, -1)), ("K2", K2, (3, 3)),
                               ("D2", D2, (1, -1)), ("R", R, (3, 3)), ("T", T, (3, 1))):
            fs.write(name, np.asarray(m, np.float64).reshape(shape))
        for key, value in (extra or {}).items():
            fs.write(key, float(value))
    finally:
        fs.release()
    return p


def apply_maps(calib: StereoCalibration, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rectify a raw pair with ``calib.maps`` (bilinear, fixed-point tables); identity if None."""
    if calib.maps is None:
        return left, right
    lx, ly, rx, ry = calib.maps
    return (cv2.remap(left, lx, ly, cv2.INTER_LINEAR), cv2.remap(right, rx, ry, cv2.INTER_LINEAR))
