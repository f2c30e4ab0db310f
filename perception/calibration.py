"""Stereo calibration as the perception stages need it: one rectified pinhole pair.

:class:`StereoCalibration` holds the focal length ``f`` (px), principal point ``cx``/``cy`` (px),
``baseline`` (m) and image size of the *rectified* pair, plus optional rectification maps when
the source delivers raw images. Loaders for the file formats (OpenCV YAML/JSON, ROS camera_info,
KITTI calib.txt, stereodemo JSON, the OAK device) live in :mod:`perception.calibration_io`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .errors import CalibrationError


@dataclass(frozen=True)
class StereoCalibration:
    """Rectified stereo geometry.

    Parameters
    ----------
    f : float
        Focal length of the rectified images in pixels (``fx == fy`` after rectification).
    cx, cy : float
        Principal point of the rectified left image, pixels.
    baseline : float
        Distance between the optical centres in metres (positive).
    width, height : int
        Size of the rectified images the numbers refer to.
    doffs : float
        ``cx_right - cx_left`` (Middlebury convention); disparity ``d`` maps to depth
        ``f * baseline / (d + doffs)``. Zero for a rectified pair sharing one principal point.
    maps : optional
        ``(map_left_x, map_left_y, map_right_x, map_right_y)`` for ``cv2.remap`` when the
        images arrive unrectified; None when the source already rectifies.
    """

    f: float
    cx: float
    cy: float
    baseline: float
    width: int
    height: int
    doffs: float = 0.0
    source: str = ""
    maps: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = field(
        default=None, compare=False, repr=False
    )

    def __post_init__(self) -> None:
        if not (self.f > 0 and np.isfinite(self.f)):
            raise CalibrationError(f"focal length f must be positive, got {self.f!r}")
        if not (self.baseline > 0 and np.isfinite(self.baseline)):
            raise CalibrationError(f"baseline must be positive (metres), got {self.baseline!r}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise CalibrationError(f"image size must be positive, got {self.width}x{self.height}")

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return (int(self.width), int(self.height))

    def check_image_size(self, width: int, height: int) -> None:
        """Raise :class:`CalibrationError` unless the images are the calibrated size."""
        if (int(width), int(height)) != self.size:
            raise CalibrationError(
                f"calibration{' ' + self.source if self.source else ''} is for "
                f"{self.width}x{self.height} images, got {width}x{height}"
            )

    def scaled(self, width: int, height: int) -> StereoCalibration:
        """The same rig at another resolution (pure scaling, no crop)."""
        sx, sy = width / self.width, height / self.height
        if abs(sx - sy) > 1e-3:
            raise CalibrationError(
                f"cannot scale {self.width}x{self.height} calibration to {width}x{height}: "
                "aspect ratio differs"
            )
        return replace(
            self, f=self.f * sx, cx=self.cx * sx, cy=self.cy * sy, doffs=self.doffs * sx,
            width=int(width), height=int(height), maps=None,
        )

    def disparity_px(self, depth_m: float | np.ndarray) -> float | np.ndarray:
        """Disparity in pixels of a point at ``depth_m`` metres."""
        return self.f * self.baseline / np.asarray(depth_m) - self.doffs

    def depth_m(self, disparity_px: float | np.ndarray) -> float | np.ndarray:
        """Depth in metres of a disparity in pixels (inf where ``d + doffs <= 0``)."""
        d = np.asarray(disparity_px, dtype=np.float64) + self.doffs
        with np.errstate(divide="ignore"):
            return np.where(d > 0, self.f * self.baseline / np.where(d > 0, d, 1.0), np.inf)

    def to_dict(self) -> dict[str, Any]:
        return {
            "f": self.f, "cx": self.cx, "cy": self.cy, "baseline": self.baseline,
            "width": self.width, "height": self.height, "doffs": self.doffs,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "") -> StereoCalibration:
        """From a plain mapping with ``f`` (or ``fx``), ``cx``, ``cy``, ``baseline``, size."""
        try:
            f = float(data["f"] if "f" in data else data["fx"])
            return cls(
                f=f, cx=float(data["cx"]), cy=float(data["cy"]),
                baseline=float(data["baseline"]), width=int(data["width"]),
                height=int(data["height"]), doffs=float(data.get("doffs", 0.0)), source=source,
            )
        except KeyError as exc:
            raise CalibrationError(f"calibration {source or ''} lacks key {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise CalibrationError(f"calibration {source or ''}: {exc}") from None

    @classmethod
    def load_json(cls, path: str | Path) -> StereoCalibration:
        """Our own minimal JSON (``f``/``fx``, ``cx``, ``cy``, ``baseline``, ``width``, ``height``)."""
        p = Path(path)
        try:
            data = json.loads(p.read_text())
        except FileNotFoundError:
            raise CalibrationError(f"calibration file not found: {p}") from None
        except (OSError, json.JSONDecodeError) as exc:
            raise CalibrationError(f"cannot read calibration {p}: {exc}") from None
        if not isinstance(data, dict):
            raise CalibrationError(f"calibration {p} must be a JSON object")
        return cls.from_dict(data, source=str(p))
