"""The on-disk caches and what their keys are made of.

Each scene's feature vector is a ``.npy`` file (loaded with ``allow_pickle=False``; a damaged
entry reads as absent and is recomputed, never trusted) under a folder named by the extractor's
key. The matcher's output is cached apart (:func:`cached_disparity`, keyed on the matcher
parameters, the matcher's source and the two images, lossless 16-bit PNG), because it costs most
of a scene and does not change when only the feature code does. Both key on the source of the
perception modules that produce them (:func:`_source_digest`).
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

#: Source files whose content is part of the disparity cache key (the matcher alone).
_MATCHER_MODULES = ("perception.disparity", "perception.stereo")


def default_cache_dir() -> Path:
    """``$STEREOTRAV_CACHE`` or ``$XDG_CACHE_HOME/stereotrav`` or ``~/.cache/stereotrav``,
    plus ``/features``."""
    env = os.environ.get("STEREOTRAV_CACHE")
    if env:
        return Path(env) / "features"
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "stereotrav" / "features"


def file_digest(path: Path) -> str:
    """SHA-256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def disparity_cache_dir(cache_root: str | Path | None = None) -> Path:
    """Root of the disparity cache: a sibling ``disparity/`` of the feature cache."""
    root = Path(cache_root) if cache_root is not None else default_cache_dir()
    return root.parent / "disparity" if root.name == "features" else root / "disparity"


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def _source_digest(modules: Sequence[str]) -> str:
    h = hashlib.sha256()
    for name in modules:
        try:
            mod = importlib.import_module(name)
        except ImportError:
            h.update(f"{name}:absent".encode())
            continue
        src = getattr(mod, "__file__", None)
        h.update(name.encode())
        if src and Path(src).is_file():
            # A package is all of its modules, not its __init__ alone: perception.terrain's
            # stages live in its submodules.
            files = (sorted(Path(src).parent.rglob("*.py")) if hasattr(mod, "__path__")
                     else [Path(src)])
            for f in files:
                h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _matcher_key(params: Any) -> str:
    blob = _canonical({"stereo": {k: getattr(params, k) for k in sorted(vars(params))},
                       "code": _source_digest(_MATCHER_MODULES)})
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def cached_disparity(matcher: Any, left: np.ndarray, right: np.ndarray,
                     cache: Path | None) -> np.ndarray:
    """``matcher.match(left, right)``, read from / written to the disparity cache ``cache``
    (a folder, see :func:`disparity_cache_dir`; None = no cache). A damaged entry is
    recomputed."""
    import cv2

    from perception import disparity as fmt

    if cache is None:
        return matcher.match(left, right)
    folder = cache / _matcher_key(matcher.params)
    h = hashlib.sha256(np.ascontiguousarray(left).tobytes())
    h.update(np.ascontiguousarray(right).tobytes())
    h.update(repr((left.shape, right.shape)).encode())
    path = folder / f"{h.hexdigest()[:32]}.png"
    if path.is_file():
        png = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if png is not None and png.dtype == np.uint16 and png.shape == left.shape[:2]:
            return png.view(np.int16)
    disp = matcher.match(left, right)
    if disp.dtype == fmt.DTYPE:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".{path.stem}.{os.getpid()}.png"
        if cv2.imwrite(str(tmp), np.ascontiguousarray(disp).view(np.uint16)):
            tmp.replace(path)
    return disp


def _load_cached(path: Path) -> np.ndarray | None:
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError):
        return None
    if arr.ndim != 1 or arr.dtype != np.float32 or not np.isfinite(arr).all():
        return None
    return arr


def _store(path: Path, feats: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with tmp.open("wb") as fh:
        np.save(fh, np.ascontiguousarray(feats, dtype=np.float32), allow_pickle=False)
    tmp.replace(path)
