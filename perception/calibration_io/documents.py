"""Calibration files as plain Python: JSON, or YAML/XML through ``cv2.FileStorage``, and the
checked matrix and image-size readers every format's reader shares."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..errors import CalibrationError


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
