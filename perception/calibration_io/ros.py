"""A pair of ROS ``camera_info`` documents (left, right) as one stereo geometry."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from ..calibration import StereoCalibration
from ..errors import CalibrationError
from .documents import _matrix


def _is_ros_camera_info(doc: dict[str, Any]) -> bool:
    return "camera_matrix" in doc and "projection_matrix" in doc


def from_ros_camera_info(left: dict[str, Any], right: dict[str, Any], source: str = "") -> StereoCalibration:
    """Stereo geometry from two parsed ROS ``camera_info`` documents (left, right)."""
    sides = []
    for name, doc in (("left", left), ("right", right)):
        s = f"{source} ({name})"
        K = _matrix(doc["camera_matrix"], (3, 3), "camera_matrix", s)
        D = _matrix(doc.get("distortion_coefficients", {"data": []}), None, "distortion_coefficients", s).ravel()
        R = _matrix(doc.get("rectification_matrix", {"data": np.eye(3).ravel().tolist()}), (3, 3),
                    "rectification_matrix", s)
        P = _matrix(doc["projection_matrix"], (3, 4), "projection_matrix", s)
        size = (int(doc.get("image_width", 0)), int(doc.get("image_height", 0)))
        model = str(doc.get("distortion_model", "plumb_bob")).lower()
        if model not in ("plumb_bob", "rational_polynomial", "equidistant", "fisheye", ""):
            raise CalibrationError(f"{s}: distortion model {model!r} is not supported")
        sides.append((K, D, R, P, size, model in ("equidistant", "fisheye")))
    (Kl, Dl, Rl, Pl, sl, fl), (Kr, Dr, Rr, Pr, sr, fr) = sides
    if sl != sr:
        raise CalibrationError(f"{source}: left is {sl[0]}x{sl[1]} but right is {sr[0]}x{sr[1]}")
    if min(sl) <= 0:
        raise CalibrationError(f"{source}: image_width/image_height missing")
    if abs(Pl[0, 0] - Pr[0, 0]) > 1e-6 * Pl[0, 0] or abs(Pl[1, 2] - Pr[1, 2]) > 1e-3:
        raise CalibrationError(f"{source}: left and right projection matrices are not a rectified pair")
    baseline = float(-(Pr[0, 3] - Pl[0, 3]) / Pr[0, 0])
    if baseline <= 0:
        raise CalibrationError(
            f"{source}: right projection has Tx = {Pr[0, 3]:g}; expected negative (-fx * baseline). "
            "Are left and right swapped?"
        )

    def needs_map(K, D, R, P) -> bool:
        return bool(np.any(D != 0) or not np.allclose(R, np.eye(3)) or not np.allclose(K, P[:, :3]))

    maps = None
    if needs_map(Kl, Dl, Rl, Pl) or needs_map(Kr, Dr, Rr, Pr):
        out = []
        for K, D, R, P, fish in ((Kl, Dl, Rl, Pl, fl), (Kr, Dr, Rr, Pr, fr)):
            init = cv2.fisheye.initUndistortRectifyMap if fish else cv2.initUndistortRectifyMap
            out.extend(init(K, D[:4] if fish else D, R, P[:, :3], sl, cv2.CV_16SC2))
        maps = tuple(out)
    return StereoCalibration(
        f=float(Pl[0, 0]), cx=float(Pl[0, 2]), cy=float(Pl[1, 2]), baseline=baseline,
        width=sl[0], height=sl[1], doffs=float(Pr[0, 2] - Pl[0, 2]), source=source, maps=maps,
    )
