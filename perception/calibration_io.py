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
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .calibration import StereoCalibration
from .errors import CalibrationError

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

_K1_KEYS = ("K1", "M1", "cameraMatrix1", "camera_matrix_left", "left_camera_matrix")
_K2_KEYS = ("K2", "M2", "cameraMatrix2", "camera_matrix_right", "right_camera_matrix")
_D1_KEYS = ("D1", "distCoeffs1", "dist_coeffs_left", "left_distortion")
_D2_KEYS = ("D2", "distCoeffs2", "dist_coeffs_right", "right_distortion")


# --------------------------------------------------------------------------------------------
# entry point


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


# --------------------------------------------------------------------------------------------
# reading documents (JSON, or YAML/XML via cv2.FileStorage) into plain Python


def _read_document(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise CalibrationError(f"calibration file not found: {path}")
    try:
        text = path.read_text(errors="strict")
    except UnicodeDecodeError:
        raise CalibrationError(f"cannot read calibration {path}: not a text file") from None
    except OSError as exc:
        raise CalibrationError(f"cannot read calibration {path}: {exc.strerror or exc}") from None
    stripped = text.lstrip()
    if stripped.startswith("{"):
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CalibrationError(f"calibration {path} is not valid JSON: {exc}") from None
    else:
        doc = _read_filestorage(path, text)
    if not isinstance(doc, dict) or not doc:
        raise CalibrationError(f"calibration {path} holds no mapping of keys")
    return doc


def _read_filestorage(path: Path, text: str) -> Any:
    # OpenCV's YAML parser wants the %YAML header only for its own files; ROS files lack it and
    # parse fine. Going through memory also sidesteps suffix-based format guessing.
    fmt = cv2.FILE_STORAGE_FORMAT_XML if text.lstrip().startswith("<") else cv2.FILE_STORAGE_FORMAT_YAML
    # OpenCV's parser reports some malformed text as a SystemError (a C++ exception that
    # escaped its Python binding) rather than cv2.error: any failure here means "not a file
    # we can read", so it becomes one CalibrationError naming the file.
    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY | fmt)
    except Exception as exc:  # noqa: BLE001 - cv2.error, SystemError, ...
        detail = str(exc).strip().splitlines()[-1][:160] if isinstance(exc, cv2.error) else ""
        raise CalibrationError(
            f"cannot parse calibration {path}: not JSON, KITTI text, or YAML/XML that OpenCV reads"
            + (f" ({detail})" if detail else "")
        ) from None
    try:
        if not fs.isOpened():
            raise CalibrationError(f"cannot parse calibration {path}")
        try:
            return _node_to_py(fs.root())
        except Exception as exc:  # noqa: BLE001
            raise CalibrationError(f"cannot parse calibration {path}: {type(exc).__name__}") from None
    finally:
        fs.release()


def _node_to_py(node: cv2.FileNode) -> Any:
    if node.isMap():
        keys = list(node.keys())
        if "dt" in keys and "data" in keys:  # !!opencv-matrix / !!opencv-nd-matrix
            mat = node.mat()
            if mat is not None:
                return np.asarray(mat, dtype=np.float64)
        return {k: _node_to_py(node.getNode(k)) for k in keys}
    if node.isSeq():
        return [_node_to_py(node.at(i)) for i in range(node.size())]
    if node.isInt():
        return int(node.real())
    if node.isReal():
        return float(node.real())
    if node.isString():
        return node.string()
    return None


def _has_any(doc: dict[str, Any], keys: Sequence[str]) -> bool:
    return any(k in doc for k in keys)


def _get(doc: dict[str, Any], keys: Sequence[str], name: str, src: str) -> Any:
    for k in keys:
        if k in doc and doc[k] is not None:
            return doc[k]
    raise CalibrationError(f"calibration {src} lacks {name} (looked for {', '.join(keys)})")


def _matrix(value: Any, shape: tuple[int, ...] | None, name: str, src: str) -> np.ndarray:
    """A matrix from an opencv-matrix, a ROS ``{rows, cols, data}`` map, or (nested) lists."""
    if isinstance(value, dict) and "data" in value:
        data = np.asarray(value["data"], dtype=np.float64)
        if "rows" in value and "cols" in value:
            try:
                data = data.reshape(int(value["rows"]), int(value["cols"]))
            except ValueError:
                raise CalibrationError(f"{src}: {name} data does not fit rows x cols") from None
        value = data
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"{src}: {name} is not a numeric matrix") from None
    if shape is not None:
        if arr.size != math.prod(shape):
            raise CalibrationError(f"{src}: {name} must have {math.prod(shape)} numbers, got {arr.size}")
        arr = arr.reshape(shape)
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(f"{src}: {name} holds non-finite numbers")
    return arr


def _size_from(doc: dict[str, Any], src: str, image_size: tuple[int, int] | None) -> tuple[int, int]:
    size: tuple[int, int] | None = None
    for key in ("size", "image_size", "imageSize", "img_size"):
        if key in doc:
            v = np.asarray(_matrix(doc[key], None, key, src)).ravel()
            if v.size != 2:
                raise CalibrationError(f"{src}: {key} must be [width, height]")
            size = (int(v[0]), int(v[1]))
            break
    if size is None:
        for wk, hk in (("image_width", "image_height"), ("width", "height")):
            if wk in doc and hk in doc:
                size = (int(doc[wk]), int(doc[hk]))
                break
    if size is None:
        if image_size is None:
            raise CalibrationError(f"calibration {src} has no image size; pass image_size=(w, h)")
        return (int(image_size[0]), int(image_size[1]))
    if image_size is not None and tuple(map(int, image_size)) != size:
        raise CalibrationError(
            f"calibration {src} is for {size[0]}x{size[1]} images, got {image_size[0]}x{image_size[1]}"
        )
    return size


# --------------------------------------------------------------------------------------------
# OpenCV stereo calibration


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


# --------------------------------------------------------------------------------------------
# ROS camera_info pair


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


# --------------------------------------------------------------------------------------------
# KITTI calib.txt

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


# --------------------------------------------------------------------------------------------
# stereodemo JSON and the OAK device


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
