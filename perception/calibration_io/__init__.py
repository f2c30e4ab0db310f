"""Read stereo calibrations from the file formats in the wild into one :class:`StereoCalibration`.

``load_calibration(path_or_paths)`` recognises, by content rather than by name:

- an OpenCV stereo calibration (YAML/XML through ``cv2.FileStorage``, or JSON) holding ``K1``,
  ``D1``, ``K2``, ``D2``, ``R``, ``T`` and the image size (``M1``/``M2`` accepted for ``K1``/``K2``,
  as OpenCV's ``stereo_calib`` sample writes them); the images are raw, so the rectification is
  computed with ``cv2.stereoRectify`` (or taken from ``R1``/``R2``/``P1``/``P2`` when the file has
  them) and fixed-point remap tables are stored in :attr:`StereoCalibration.maps`;
- a pair of ROS ``camera_info`` YAML files (left, right);
- KITTI ``calib.txt`` (``P0``..``P3`` or ``P_rect_00``..; labelled or bare rows of 12 numbers);
- the stereodemo JSON (``fx``, ``cx0``, ``cx1``, ``baseline_meters`` ...) of the oak-d data set;
- our own JSON (:meth:`StereoCalibration.to_dict`), alone or nested under ``"calibration"``
  (a sim ``dataset.json``);
- an OAK EEPROM dump (``CalibrationHandler.eepromToJsonFile``; needs ``image_size``).

:func:`from_depthai` converts a ``depthai.CalibrationHandler`` (an OAK device's EEPROM) without
importing depthai itself. Rectified geometry convention everywhere: left is the reference,
``x_right = x_left - d``; ``baseline`` in metres.

One module per format: :mod:`.opencv` (also :func:`save_opencv_stereo`, :func:`apply_maps`),
:mod:`.ros`, :mod:`.kitti`, :mod:`.oak` (stereodemo JSON, EEPROM dumps, the device), on the
shared document readers of :mod:`.documents`; this module recognises the format.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..calibration import StereoCalibration
from ..errors import CalibrationError
from .documents import _has_any, _read_document
from .kitti import _looks_like_kitti, load_kitti, parse_kitti
from .oak import _from_depthai_json, from_depthai, from_stereodemo
from .opencv import _K1_KEYS, _from_opencv_doc, apply_maps, from_opencv_stereo, save_opencv_stereo
from .ros import _is_ros_camera_info, from_ros_camera_info

__all__ = [
    "apply_maps",
    "from_depthai",
    "from_opencv_stereo",
    "load_calibration",
    "load_kitti",
    "parse_kitti",
    "save_opencv_stereo",
    "split_calibration_arg",
]

PathLike = str | Path


def split_calibration_arg(text: PathLike | Sequence[PathLike]) -> Path | list[Path]:
    """A ``--calib`` / ``calib=`` value as one path or a left/right pair (``L.yaml,R.yaml``).

    A comma only separates files when the whole text is not itself an existing file.
    """
    if isinstance(text, (list, tuple)):
        return [Path(p) for p in text]
    s = str(text)
    if "," in s and not Path(s).exists():
        parts = [Path(p.strip()) for p in s.split(",") if p.strip()]
        return parts if len(parts) > 1 else parts[0]
    return Path(s)


def load_calibration(
    path_or_paths: PathLike | Sequence[PathLike],
    *,
    image_size: tuple[int, int] | None = None,
    pair: str | None = None,
    units: str = "auto",
) -> StereoCalibration:
    """Load a stereo calibration from one file (or a left/right pair of ROS files).

    Parameters
    ----------
    path_or_paths : path or (left, right) paths
        A calibration file in one of the formats listed in the module docstring, or two ROS
        ``camera_info`` YAML files (left first).
    image_size : (width, height), optional
        Size of the images, for formats that do not store it (KITTI ``calib.txt`` without
        ``S_rect``, OpenCV files without ``size``). When the file has a size and this is given,
        they must agree.
    pair : {"grey", "color"}, optional
        KITTI only: ``P0``/``P1`` (grey cameras) or ``P2``/``P3`` (colour cameras). Default: grey
        when present.
    units : {"auto", "m", "cm", "mm"}
        OpenCV files only: the unit of ``T`` (the chessboard square size's unit). ``"auto"``
        reads a ``units`` key when present, else takes ``|T| < 1`` as metres and
        ``10 <= |T| <= 2000`` as millimetres, and refuses the ambiguous range in between.

    Returns
    -------
    StereoCalibration
        Rectified geometry; ``maps`` is set when the images must be remapped first.

    Raises
    ------
    CalibrationError
        Missing, unreadable or unrecognised file, or inconsistent contents.
    """
    path_or_paths = split_calibration_arg(path_or_paths)
    if isinstance(path_or_paths, (list, tuple)):
        paths = [Path(p) for p in path_or_paths]
        if len(paths) == 1:
            return load_calibration(paths[0], image_size=image_size, pair=pair, units=units)
        if len(paths) != 2:
            raise CalibrationError(f"expected one calibration file or a left/right pair, got {len(paths)}")
        docs = [_read_document(p) for p in paths]
        if all(_is_ros_camera_info(d) for d in docs):
            calib = from_ros_camera_info(docs[0], docs[1], source=f"{paths[0]}+{paths[1]}")
        else:  # OpenCV's stereo_calib sample splits intrinsics.yml and extrinsics.yml
            merged = {**docs[0], **docs[1]}
            calib = _from_opencv_doc(merged, f"{paths[0]}+{paths[1]}", image_size, units)
        return _check_size(calib, image_size)

    path = Path(path_or_paths)
    if path.is_dir():
        raise CalibrationError(f"{path} is a folder; name the calibration file in it")
    if _looks_like_kitti(path):
        return load_kitti(path, image_size=image_size, pair=pair)
    doc = _read_document(path)
    src = str(path)
    if "calibration" in doc and isinstance(doc["calibration"], dict):
        doc = doc["calibration"]  # a sim dataset.json
    if _has_any(doc, _K1_KEYS):
        calib = _from_opencv_doc(doc, src, image_size, units)
    elif "baseline_meters" in doc and "fx" in doc:
        calib = from_stereodemo(doc, source=src)
    elif ("f" in doc or "fx" in doc) and "baseline" in doc:
        calib = StereoCalibration.from_dict(doc, source=src)
    elif "cameraData" in doc and "stereoRectificationData" in doc:
        calib = _from_depthai_json(path, image_size)
    elif _is_ros_camera_info(doc):
        raise CalibrationError(
            f"{path} is a ROS camera_info for one camera; pass the left and right files together"
        )
    else:
        raise CalibrationError(
            f"{path}: unrecognised calibration (expected OpenCV K1/D1/K2/D2/R/T, ROS camera_info "
            "pair, KITTI calib.txt, stereodemo JSON, or stereotrav JSON with f/cx/cy/baseline); "
            f"top-level keys: {sorted(doc)[:12]}"
        )
    return _check_size(calib, image_size)


def _check_size(calib: StereoCalibration, image_size: tuple[int, int] | None) -> StereoCalibration:
    if image_size is not None:
        calib.check_image_size(*image_size)
    return calib
