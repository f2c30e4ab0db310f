"""Computing a folder's feature matrix: cached vectors first, the rest in worker processes.

:func:`build_features` reads the folder, digests its inputs, takes what the feature cache holds
and computes the remaining scenes in this process or in spawned workers with a progress bar.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DatasetError
from .cache import (
    _canonical,
    _load_cached,
    _store,
    default_cache_dir,
    disparity_cache_dir,
    file_digest,
)
from .extract import DEFAULT_EXTRACTOR, _resolve
from .feature_dataset import FeatureDataset
from .folder import LabelledFolder, SceneRecord, read_folder, read_pair

#: This process's extractor: a spawned worker's own, or the caller's when computing in-process.
_WORKER: dict[str, Any] = {}


def _init_worker(factory: str, spec: Any, stereo: dict[str, Any] | None,
                 calibration: dict[str, Any] | None, disparity_cache: str | None = None) -> None:
    # One OpenCV thread per worker: the workers are the parallelism.
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:  # pragma: no cover
        pass
    ext = _resolve(factory)(spec, stereo, calibration)
    if disparity_cache is not None and hasattr(ext, "disparity_cache"):
        ext.disparity_cache = Path(disparity_cache)
    _WORKER["extractor"] = ext


def _compute(scene: SceneRecord) -> tuple[str, np.ndarray | str]:
    """Worker body: features of one scene, or an error message (raised in the parent)."""
    try:
        left, right = read_pair(scene)
        feats = np.asarray(_WORKER["extractor"](left, right), dtype=np.float32)
        if feats.ndim != 1:
            return scene.scene_id, f"extractor returned shape {feats.shape}, expected 1-D"
        return scene.scene_id, feats
    except Exception as exc:  # noqa: BLE001 - reported with the scene id in the parent
        return scene.scene_id, f"{type(exc).__name__}: {exc}"


def build_features(
    data: str | Path | LabelledFolder,
    spec: Any = None,
    *,
    stereo_params: dict[str, Any] | None = None,
    cache_dir: str | Path | None = None,
    use_cache: bool = True,
    workers: int | None = None,
    progress: bool = True,
    extractor: str = DEFAULT_EXTRACTOR,
) -> FeatureDataset:
    """Compute (or load from the cache) the feature vector of every scene of a labelled folder.

    Parameters
    ----------
    data : path or LabelledFolder
    spec : FeatureSpec or dict, optional
        Defaults to :data:`perception.terrain.DEFAULT_SPEC`.
    stereo_params : dict, optional
        :class:`~perception.stereo.StereoParams` fields; ``min_disparity`` and
        ``disparity_range`` default to the spec's.
    cache_dir : path, optional
        Root of the feature cache (default :func:`default_cache_dir`).
    use_cache : bool
        False computes everything and writes nothing.
    workers : int, optional
        Worker processes (default: CPU count, at most 4); 1 computes in this process.
    progress : bool
        Show a tqdm progress bar on stderr.
    extractor : str
        ``"module:function"`` factory of the extractor (default: our matcher + terrain).

    Raises
    ------
    DatasetError
        A scene cannot be read or its features computed (the message names the scene), or the
        feature vectors differ in length.
    """
    t0 = time.perf_counter()
    folder = data if isinstance(data, LabelledFolder) else read_folder(data)
    if spec is None:
        from perception.terrain import DEFAULT_SPEC

        spec = DEFAULT_SPEC
    spec_dict = spec.to_dict() if hasattr(spec, "to_dict") else dict(spec)
    local = _resolve(extractor)(spec, stereo_params, folder.calibration)
    key_digest = hashlib.sha256(local.key.encode()).hexdigest()[:20]
    cache_root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache = cache_root / key_digest
    disp_cache = disparity_cache_dir(cache_root) if use_cache else None
    if hasattr(local, "disparity_cache"):
        local.disparity_cache = disp_cache

    scene_keys, inputs_digest = _digest_inputs(folder)
    feats, todo = _read_cache(folder, cache, scene_keys, use_cache)
    hits = len(feats)
    if use_cache and todo:
        cache.mkdir(parents=True, exist_ok=True)
        (cache / "key.json").write_text(local.key + "\n")

    def store(sid: str, result: np.ndarray) -> None:
        _store(cache / f"{scene_keys[sid]}.npy", result)

    initargs = (extractor, spec_dict, stereo_params, folder.calibration,
                None if disp_cache is None else str(disp_cache))
    errors = _compute_scenes(folder, todo, feats, store if use_cache else None, local=local,
                             initargs=initargs, workers=workers, hits=hits, progress=progress)
    if errors:
        more = f" (and {len(errors) - 3} more)" if len(errors) > 3 else ""
        raise DatasetError(
            f"{folder.root}: features failed for {len(errors)} scene(s): {'; '.join(errors[:3])}{more}"
        )
    return _as_dataset(folder, feats, spec_dict, key_digest, inputs_digest,
                       hits=hits, computed=len(todo), t0=t0)


def _digest_inputs(folder: LabelledFolder) -> tuple[dict[str, str], str]:
    """Each scene's cache key (from the SHA-256 of its two images), and the digest of the
    labels, images and calibration together (identifies the input data)."""
    scene_keys: dict[str, str] = {}
    inputs = hashlib.sha256()
    for s in folder.scenes:
        dl, dr = file_digest(s.left), file_digest(s.right)
        scene_keys[s.scene_id] = hashlib.sha256(f"{dl}:{dr}".encode()).hexdigest()[:32]
        inputs.update(f"{s.scene_id},{s.label},{s.distance_m},{dl},{dr}\n".encode())
    inputs.update(_canonical(folder.calibration).encode())
    return scene_keys, inputs.hexdigest()[:16]


def _read_cache(folder: LabelledFolder, cache: Path, scene_keys: dict[str, str],
                use_cache: bool) -> tuple[dict[str, np.ndarray], list[SceneRecord]]:
    """The cached feature vectors (scene id -> vector) and the scenes still to compute."""
    feats: dict[str, np.ndarray] = {}
    todo: list[SceneRecord] = []
    for s in folder.scenes:
        cached = _load_cached(cache / f"{scene_keys[s.scene_id]}.npy") if use_cache else None
        if cached is not None:
            feats[s.scene_id] = cached
        else:
            todo.append(s)
    return feats, todo


def _compute_scenes(folder: LabelledFolder, todo: list[SceneRecord],
                    feats: dict[str, np.ndarray],
                    store: Callable[[str, np.ndarray], None] | None, *, local: Any,
                    initargs: tuple, workers: int | None, hits: int, progress: bool) -> list[str]:
    """Compute the ``todo`` scenes into ``feats`` (and ``store`` each), in this process with
    ``local`` when one worker is asked for, else in spawned workers built from ``initargs``;
    returns the scenes' error messages (``"scene: message"``)."""
    n_workers = workers if workers is not None else min(4, os.cpu_count() or 1)
    n_workers = max(1, min(int(n_workers), len(todo) or 1))
    from tqdm import tqdm

    bar = tqdm(total=len(folder.scenes), initial=hits, desc=f"features {folder.root.name}",
               unit="scene", disable=not progress, file=sys.stderr, dynamic_ncols=True)
    errors: list[str] = []

    def accept(sid: str, result: np.ndarray | str) -> None:
        if isinstance(result, str):
            errors.append(f"{sid}: {result}")
        else:
            feats[sid] = result
            if store is not None:
                store(sid, result)
        bar.update(1)

    try:
        if todo and n_workers == 1:
            _WORKER["extractor"] = local
            for s in todo:
                accept(*_compute(s))
        elif todo:
            _compute_in_workers(todo, accept, n_workers, initargs)
    finally:
        bar.close()
        _WORKER.pop("extractor", None)
    return errors


def _compute_in_workers(todo: list[SceneRecord], accept: Callable[[str, np.ndarray | str], None],
                        n_workers: int, initargs: tuple) -> None:
    """``accept(scene_id, features or error)`` for every scene, computed in spawned workers."""
    ctx = get_context("spawn")  # no fork of a process with threads (tqdm, onnxruntime)
    chunk = max(1, len(todo) // (8 * n_workers))
    try:
        with ProcessPoolExecutor(
            max_workers=n_workers, mp_context=ctx, initializer=_init_worker, initargs=initargs,
        ) as pool:
            for sid, result in pool.map(_compute, todo, chunksize=chunk):
                accept(sid, result)
    except BrokenProcessPool as exc:
        raise DatasetError(
            "a feature worker process died (out of memory, or a script calling "
            "build_features without an `if __name__ == '__main__':` guard, which "
            "spawned workers need); retry with workers=1 to see the error"
        ) from exc


def _as_dataset(folder: LabelledFolder, feats: dict[str, np.ndarray], spec_dict: dict[str, Any],
                key_digest: str, inputs_digest: str, *, hits: int, computed: int,
                t0: float) -> FeatureDataset:
    """Stack the vectors in the folder's scene order into the :class:`FeatureDataset`."""
    lengths = {feats[s.scene_id].shape[0] for s in folder.scenes}
    if len(lengths) != 1:
        raise DatasetError(f"{folder.root}: feature vectors of different lengths {sorted(lengths)}")
    X = np.stack([feats[s.scene_id] for s in folder.scenes]).astype(np.float32)
    names = list(folder.scenes[0].columns)
    columns = {c: [s.columns.get(c, "") for s in folder.scenes] for c in names}
    return FeatureDataset(
        X=X,
        y=np.array([s.label for s in folder.scenes], dtype=np.int8),
        scene_ids=[s.scene_id for s in folder.scenes],
        distance_m=np.array([s.distance_m for s in folder.scenes], dtype=np.float64),
        columns=columns,
        spec=json.loads(json.dumps(spec_dict)),
        extractor_key=key_digest,
        inputs_digest=inputs_digest,
        root=str(folder.root),
        info=folder.info,
        threshold_m=folder.threshold_m,
        cache_hits=hits,
        computed=computed,
        elapsed_s=time.perf_counter() - t0,
    )
