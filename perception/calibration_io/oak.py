"""OAK-D geometry: the stereodemo JSON of the oak-d data set, an EEPROM dump, and a device's
``depthai.CalibrationHandler`` (depthai is imported only when one is read)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import StereoCalibration
from ..errors import CalibrationError


def from_stereodemo(doc: dict[str, Any], source: str = "") -> StereoCalibration:
    """The stereodemo JSON: ``fx``, ``fy``, ``cx0``, ``cx1``, ``cy``, ``baseline_meters``, size."""
    try:
        fx, fy = float(doc["fx"]), float(doc.get("fy", doc["fx"]))
        cx0 = float(doc["cx0"])
        cx1 = float(doc.get("cx1", cx0))
        calib = StereoCalibration(
            f=fx, cx=cx0, cy=float(doc["cy"]), baseline=float(doc["baseline_meters"]),
            width=int(doc["width"]), height=int(doc["height"]), doffs=cx1 - cx0, source=source,
        )
    except KeyError as exc:
        raise CalibrationError(f"stereodemo calibration {source} lacks {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"stereodemo calibration {source}: {exc}") from None
    if abs(fx - fy) > 1e-3 * fx:
        raise CalibrationError(f"{source}: fx {fx} != fy {fy}; rectified images need square pixels")
    return calib


def _from_depthai_json(path: Path, image_size: tuple[int, int] | None) -> StereoCalibration:
    """An OAK EEPROM dump (``CalibrationHandler.eepromToJsonFile``), read through depthai itself."""
    if image_size is None:
        raise CalibrationError(
            f"{path} is an OAK device calibration; pass image_size=(w, h) of the rectified output"
        )
    try:
        import depthai as dai
    except ImportError:  # pragma: no cover - depthai is a core dependency
        raise CalibrationError(f"{path} is an OAK calibration; reading it needs depthai") from None
    try:
        handler = dai.CalibrationHandler(str(path))
    except RuntimeError as exc:
        raise CalibrationError(f"depthai cannot read {path}: {exc}") from None
    return from_depthai(handler, image_size[0], image_size[1], source=str(path))


def from_depthai(
    handler: Any,
    width: int,
    height: int,
    *,
    left_socket: Any = None,
    right_socket: Any = None,
    source: str = "depthai",
) -> StereoCalibration:
    """Rectified geometry of an OAK device's stereo pair at ``width`` x ``height``.

    ``handler`` is a ``depthai.CalibrationHandler`` (``device.readCalibration()``). The device's
    StereoDepth node rectifies both views onto the right camera's intrinsics, so ``f``, ``cx``,
    ``cy`` come from the right camera scaled to the output size; the baseline is the calibrated
    (not the design) left-right translation. ``maps`` stays None: the device rectifies.
    """
    import depthai as dai  # only called with a depthai object in hand

    try:
        left = left_socket if left_socket is not None else handler.getStereoLeftCameraId()
        right = right_socket if right_socket is not None else handler.getStereoRightCameraId()
        if left == right:  # an unset EEPROM reports the same socket twice
            left, right = dai.CameraBoardSocket.CAM_B, dai.CameraBoardSocket.CAM_C
        K = np.asarray(handler.getCameraIntrinsics(right, int(width), int(height)), dtype=np.float64)
        b_cm = float(handler.getBaselineDistance(right, left, False))
    except RuntimeError as exc:
        raise CalibrationError(f"{source}: device calibration incomplete: {exc}") from None
    if K.shape != (3, 3):
        raise CalibrationError(f"{source}: unexpected intrinsics shape {K.shape}")
    return StereoCalibration(
        f=float(K[0, 0]), cx=float(K[0, 2]), cy=float(K[1, 2]), baseline=abs(b_cm) / 100.0,
        width=int(width), height=int(height), doffs=0.0, source=source,
    )
