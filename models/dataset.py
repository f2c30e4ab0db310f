"""Feature datasets: labelled stereo folders turned into feature matrices, cached on disk.

A labelled folder is the simulator's dataset layout (contract 1) or any user folder in the same
shape, so recordings can be labelled by hand::

    DIR/labels.csv        scene_id,label,distance_m,... (label: traversable | non-traversable)
    DIR/calibration.json  StereoCalibration.to_dict()
    DIR/scenes/<scene_id>_left.png, DIR/scenes/<scene_id>_right.png   8-bit rectified pair
    DIR/dataset.json      optional: format, seed, threshold_m, ...

Features are computed the way the robot computes them -- the project's own matcher
(:class:`perception.stereo.StereoMatcher`) and terrain analysis
(:class:`perception.terrain.TerrainAnalyzer`), never the ground-truth disparity -- in parallel
worker processes with a progress bar. Each scene's feature vector is cached as a ``.npy`` file
(loaded with ``allow_pickle=False``) under a key made of the feature spec's digest, the matcher
parameters, the calibration, a digest of the perception source code that produced it, and the
SHA-256 of the two input images: change any of them and the scene is recomputed; add scenes and
only the new ones are. A damaged cache entry is recomputed, never trusted.

The matcher's output is cached apart (:func:`cached_disparity`, keyed on the matcher
parameters, the matcher's source and the two images, lossless 16-bit PNG), because it costs
most of a scene and does not change when only the feature code does: trying another feature
spec, or editing ``perception/terrain/``, re-runs the cheap stages only.
"""

from __future__ import annotations

import csv
import hashlib
import importlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from .errors import DatasetError

__all__ = [
    "FeatureDataset",
    "LabelledFolder",
    "SceneRecord",
    "build_features",
    "concat_datasets",
    "subset",
    "default_cache_dir",
    "read_folder",
]

LABEL_VALUES: dict[str, int] = {"traversable": 1, "non-traversable": 0}
REQUIRED_COLUMNS = ("scene_id", "label")

#: Bump when the way features are derived from a pair changes outside the hashed sources.
EXTRACTOR_VERSION = 1

#: Source files whose content is part of the cache key (the code that turns a pair into features).
_HASHED_MODULES = ("perception.disparity", "perception.stereo", "perception.terrain",
                   "perception.ground_frame")
#: ... and of the disparity cache key (the matcher alone).
_MATCHER_MODULES = ("perception.disparity", "perception.stereo")

#: ``"module:function"`` building the default extractor (see :func:`pipeline_extractor`).
DEFAULT_EXTRACTOR = "models.dataset:pipeline_extractor"


@dataclass(frozen=True)
class SceneRecord:
    """One labelled pair of a folder.

    Attributes
    ----------
    scene_id : str
    label : int
        1 = traversable, 0 = non-traversable.
    distance_m : float
        Distance of the nearest obstacle in the corridor, NaN when none.
    columns : dict
        Every column of the scene's ``labels.csv`` row, as text.
    left, right : Path
    """

    scene_id: str
    label: int
    distance_m: float
    columns: dict[str, str]
    left: Path
    right: Path


@dataclass(frozen=True)
class LabelledFolder:
    """A parsed labelled stereo folder (see the module docstring for the layout)."""

    root: Path
    scenes: tuple[SceneRecord, ...]
    calibration: dict[str, Any]
    info: dict[str, Any]

    @property
    def threshold_m(self) -> float | None:
        """Labelling distance threshold from ``dataset.json`` (None if not recorded)."""
        t = self.info.get("threshold_m")
        return float(t) if isinstance(t, (int, float)) else None

    def __len__(self) -> int:
        return len(self.scenes)


def _parse_distance(text: str, where: str) -> float:
    text = (text or "").strip()
    if text == "" or text.lower() in {"nan", "none", "inf"}:
        return math.nan
    try:
        value = float(text)
    except ValueError as exc:
        raise DatasetError(f"{where}: distance_m {text!r} is not a number") from exc
    if not math.isfinite(value) or value < 0:
        raise DatasetError(f"{where}: distance_m must be a non-negative number, got {text!r}")
    return value


def read_folder(path: str | Path) -> LabelledFolder:
    """Parse and check a labelled folder.

    Raises
    ------
    DatasetError
        Missing ``labels.csv``/``calibration.json``, bad header, unknown label, duplicate or
        unsafe scene id, or missing images (the message names the first offenders).
    """
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"dataset folder not found: {root}")
    labels = root / "labels.csv"
    if not labels.is_file():
        raise DatasetError(f"{root} has no labels.csv (header: scene_id,label,distance_m,...)")
    calib_path = root / "calibration.json"
    if not calib_path.is_file():
        raise DatasetError(f"{root} has no calibration.json (StereoCalibration.to_dict())")
    try:
        calibration = json.loads(calib_path.read_text())
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{calib_path}: not readable JSON ({exc})") from exc
    if not isinstance(calibration, dict):
        raise DatasetError(f"{calib_path}: expected a JSON object")
    info: dict[str, Any] = {}
    info_path = root / "dataset.json"
    if info_path.is_file():
        try:
            info = json.loads(info_path.read_text())
        except (OSError, ValueError) as exc:
            raise DatasetError(f"{info_path}: not readable JSON ({exc})") from exc
    scenes: list[SceneRecord] = []
    seen: set[str] = set()
    missing: list[str] = []
    try:
        with labels.open(newline="") as fh:
            reader = csv.DictReader(fh)
            header = [h.strip() for h in (reader.fieldnames or [])]
            absent = [c for c in REQUIRED_COLUMNS if c not in header]
            if absent:
                raise DatasetError(
                    f"{labels}: header {header} lacks column(s) {absent} "
                    f"(expected scene_id,label,distance_m,...)"
                )
            for lineno, row in enumerate(reader, start=2):
                row = {(k or "").strip(): (v or "").strip() for k, v in row.items()}
                where = f"{labels}:{lineno}"
                sid = row["scene_id"]
                if not sid or "/" in sid or "\\" in sid or sid in {".", ".."}:
                    raise DatasetError(f"{where}: invalid scene_id {sid!r}")
                if sid in seen:
                    raise DatasetError(f"{where}: duplicate scene_id {sid!r}")
                seen.add(sid)
                lab = row["label"].lower()
                if lab not in LABEL_VALUES:
                    raise DatasetError(
                        f"{where}: label {row['label']!r} is not 'traversable' or 'non-traversable'"
                    )
                left = root / "scenes" / f"{sid}_left.png"
                right = root / "scenes" / f"{sid}_right.png"
                for p in (left, right):
                    if not p.is_file():
                        missing.append(str(p.relative_to(root)))
                scenes.append(SceneRecord(
                    scene_id=sid,
                    label=LABEL_VALUES[lab],
                    distance_m=_parse_distance(row.get("distance_m", ""), where),
                    columns=row,
                    left=left,
                    right=right,
                ))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DatasetError(f"{labels}: cannot read ({exc})") from exc
    if missing:
        more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        raise DatasetError(f"{root}: missing image files {missing[:5]}{more}")
    if not scenes:
        raise DatasetError(f"{labels} lists no scenes")
    return LabelledFolder(root=root, scenes=tuple(scenes), calibration=calibration, info=info)


# -- extractors ---------------------------------------------------------------------------------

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
            # A package is all of its modules, not its __init__ alone: the stages of
            # perception.stereo and perception.terrain live in their submodules.
            files = (sorted(Path(src).parent.rglob("*.py")) if hasattr(mod, "__path__")
                     else [Path(src)])
            for f in files:
                h.update(f.read_bytes())
    return h.hexdigest()[:16]


class Extractor:
    """Turns one rectified pair into a feature vector; ``key`` names what it computes.

    Subclasses (or any object with ``key`` and ``__call__``) are built in each worker process by
    a factory ``"module:function"`` taking ``(spec, stereo_params, calibration)``.
    """

    key: str = ""

    def __call__(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError


def disparity_cache_dir(cache_root: str | Path | None = None) -> Path:
    """Root of the disparity cache: a sibling ``disparity/`` of the feature cache."""
    root = Path(cache_root) if cache_root is not None else default_cache_dir()
    return root.parent / "disparity" if root.name == "features" else root / "disparity"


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


class PipelineExtractor(Extractor):
    """The robot's own pipeline: :class:`~perception.stereo.StereoMatcher` then a fresh
    :class:`~perception.terrain.TerrainAnalyzer` per scene (scenes are independent, so no
    ground-line prior is carried from one to the next)."""

    def __init__(self, spec: Any, stereo_params: dict[str, Any] | None,
                 calibration: dict[str, Any] | None) -> None:
        from perception.calibration import StereoCalibration
        from perception.stereo import StereoMatcher, StereoParams
        from perception.terrain import FeatureSpec, TerrainAnalyzer

        self.spec = spec if isinstance(spec, FeatureSpec) else FeatureSpec.from_dict(spec)
        params = dict(stereo_params or {})
        params.setdefault("min_disparity", int(getattr(self.spec, "min_disparity", 0)))
        params.setdefault("disparity_range", int(getattr(self.spec, "disparity_range", 64)))
        self.stereo_params = StereoParams(**params)
        self.calibration = (
            StereoCalibration.from_dict(calibration) if calibration is not None else None
        )
        self._matcher = StereoMatcher(self.stereo_params)
        self._analyzer_cls = TerrainAnalyzer
        #: Folder of the disparity cache (set by :func:`build_features`; None = no cache).
        self.disparity_cache: Path | None = None
        self.key = _canonical({
            "extractor": "pipeline",
            "version": EXTRACTOR_VERSION,
            "spec": self.spec.to_dict(),
            "spec_digest": self.spec.digest(),
            "stereo": {k: getattr(self.stereo_params, k) for k in sorted(vars(self.stereo_params))},
            "calibration": calibration,
            "code": _source_digest(_HASHED_MODULES),
        })

    def __call__(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        if self.calibration is not None:
            self.calibration.check_image_size(left.shape[1], left.shape[0])
        disp = cached_disparity(self._matcher, left, right, self.disparity_cache)
        analyzer = self._analyzer_cls(self.spec, calibration=self.calibration)
        return np.asarray(analyzer.analyze(disp).features, dtype=np.float32)


def pipeline_extractor(spec: Any, stereo_params: dict[str, Any] | None,
                       calibration: dict[str, Any] | None) -> PipelineExtractor:
    """Factory of the default extractor (our matcher + terrain features)."""
    return PipelineExtractor(spec, stereo_params, calibration)


def _resolve(ref: str) -> Callable[..., Extractor]:
    module, _, attr = ref.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise DatasetError(f"cannot load feature extractor {ref!r}: {exc}") from exc


# -- computing with a cache ---------------------------------------------------------------------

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


def _read_pair(scene: SceneRecord) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    imgs = []
    for p in (scene.left, scene.right):
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DatasetError(f"scene {scene.scene_id}: OpenCV cannot decode {p}")
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        if img.dtype != np.uint8:
            raise DatasetError(f"scene {scene.scene_id}: {p} is {img.dtype}, expected 8-bit")
        imgs.append(img)
    if imgs[0].shape != imgs[1].shape:
        raise DatasetError(
            f"scene {scene.scene_id}: left {imgs[0].shape} and right {imgs[1].shape} differ in size"
        )
    return imgs[0], imgs[1]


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
        left, right = _read_pair(scene)
        feats = np.asarray(_WORKER["extractor"](left, right), dtype=np.float32)
        if feats.ndim != 1:
            return scene.scene_id, f"extractor returned shape {feats.shape}, expected 1-D"
        return scene.scene_id, feats
    except Exception as exc:  # noqa: BLE001 - reported with the scene id in the parent
        return scene.scene_id, f"{type(exc).__name__}: {exc}"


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


@dataclass
class FeatureDataset:
    """Feature matrix of a labelled folder.

    Attributes
    ----------
    X : ndarray of float32, shape (N, F)
    y : ndarray of int8, shape (N,)
        1 = traversable, 0 = non-traversable.
    scene_ids : list of str
    distance_m : ndarray of float64, shape (N,)
        Nearest obstacle distance (NaN = none).
    columns : dict of str -> list of str
        Every labels.csv column, per scene.
    spec : dict
        ``FeatureSpec.to_dict()`` of the features.
    extractor_key : str
        Digest of everything the features depend on besides the images.
    inputs_digest : str
        Digest of the labels and the image files (identifies the input data).
    """

    X: np.ndarray
    y: np.ndarray
    scene_ids: list[str]
    distance_m: np.ndarray
    columns: dict[str, list[str]]
    spec: dict[str, Any]
    extractor_key: str
    inputs_digest: str
    root: str
    info: dict[str, Any] = field(default_factory=dict)
    threshold_m: float | None = None
    cache_hits: int = 0
    computed: int = 0
    elapsed_s: float = 0.0

    def __len__(self) -> int:
        return int(self.y.shape[0])

    def provenance(self) -> dict[str, Any]:
        """JSON-ready description for model metadata and reports."""
        return {
            "folder": Path(self.root).name,
            "seed": self.info.get("seed"),
            "format": self.info.get("format"),
            "inputs_digest": self.inputs_digest,
            "n": len(self),
            "n_traversable": int((self.y == 1).sum()),
            "threshold_m": self.threshold_m,
        }


def concat_datasets(parts: Sequence[FeatureDataset]) -> FeatureDataset:
    """Several folders' features as one set; scene ids become ``<folder>/<id>``."""
    if len(parts) == 1:
        return parts[0]
    if len({p.extractor_key for p in parts}) != 1:
        raise DatasetError("cannot combine folders whose features were computed differently")
    names = list(dict.fromkeys(c for p in parts for c in p.columns))
    h = hashlib.sha256("".join(p.inputs_digest for p in parts).encode()).hexdigest()[:16]
    return FeatureDataset(
        X=np.concatenate([p.X for p in parts]), y=np.concatenate([p.y for p in parts]),
        scene_ids=[f"{Path(p.root).name}/{s}" for p in parts for s in p.scene_ids],
        distance_m=np.concatenate([p.distance_m for p in parts]),
        columns={c: [v for p in parts for v in p.columns.get(c, [""] * len(p))] for c in names},
        spec=parts[0].spec, extractor_key=parts[0].extractor_key, inputs_digest=h,
        root="+".join(Path(p.root).name for p in parts),
        info={"parts": [p.provenance() for p in parts]},
        threshold_m=parts[0].threshold_m,
        cache_hits=sum(p.cache_hits for p in parts), computed=sum(p.computed for p in parts),
        elapsed_s=sum(p.elapsed_s for p in parts),
    )


def subset(ds: FeatureDataset, n: int) -> FeatureDataset:
    """The first ``n`` scenes (the sim draws alternate classes, so they stay balanced)."""
    if n >= len(ds):
        return ds
    return FeatureDataset(
        X=ds.X[:n], y=ds.y[:n], scene_ids=ds.scene_ids[:n], distance_m=ds.distance_m[:n],
        columns={c: v[:n] for c, v in ds.columns.items()}, spec=ds.spec,
        extractor_key=ds.extractor_key, inputs_digest=f"{ds.inputs_digest}:first{n}",
        root=f"{ds.root}[:{n}]", info=ds.info, threshold_m=ds.threshold_m,
        cache_hits=ds.cache_hits, computed=ds.computed, elapsed_s=ds.elapsed_s)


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
    factory = _resolve(extractor)
    local = factory(spec, stereo_params, folder.calibration)
    key_digest = hashlib.sha256(local.key.encode()).hexdigest()[:20]
    cache_root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache = cache_root / key_digest
    disp_cache = disparity_cache_dir(cache_root) if use_cache else None
    if hasattr(local, "disparity_cache"):
        local.disparity_cache = disp_cache

    scene_keys: dict[str, str] = {}
    inputs = hashlib.sha256()
    for s in folder.scenes:
        dl, dr = file_digest(s.left), file_digest(s.right)
        scene_keys[s.scene_id] = hashlib.sha256(f"{dl}:{dr}".encode()).hexdigest()[:32]
        inputs.update(f"{s.scene_id},{s.label},{s.distance_m},{dl},{dr}\n".encode())
    inputs.update(_canonical(folder.calibration).encode())

    feats: dict[str, np.ndarray] = {}
    todo: list[SceneRecord] = []
    for s in folder.scenes:
        cached = _load_cached(cache / f"{scene_keys[s.scene_id]}.npy") if use_cache else None
        if cached is not None:
            feats[s.scene_id] = cached
        else:
            todo.append(s)
    hits = len(feats)
    if use_cache and todo:
        cache.mkdir(parents=True, exist_ok=True)
        (cache / "key.json").write_text(local.key + "\n")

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
            if use_cache:
                _store(cache / f"{scene_keys[sid]}.npy", result)
        bar.update(1)

    try:
        if todo and n_workers == 1:
            _WORKER["extractor"] = local
            for s in todo:
                accept(*_compute(s))
        elif todo:
            ctx = get_context("spawn")  # no fork of a process with threads (tqdm, onnxruntime)
            chunk = max(1, len(todo) // (8 * n_workers))
            try:
                with ProcessPoolExecutor(
                    max_workers=n_workers, mp_context=ctx, initializer=_init_worker,
                    initargs=(extractor, spec_dict, stereo_params, folder.calibration,
                              None if disp_cache is None else str(disp_cache)),
                ) as pool:
                    for sid, result in pool.map(_compute, todo, chunksize=chunk):
                        accept(sid, result)
            except BrokenProcessPool as exc:
                raise DatasetError(
                    "a feature worker process died (out of memory, or a script calling "
                    "build_features without an `if __name__ == '__main__':` guard, which "
                    "spawned workers need); retry with workers=1 to see the error"
                ) from exc
    finally:
        bar.close()
        _WORKER.pop("extractor", None)
    if errors:
        more = f" (and {len(errors) - 3} more)" if len(errors) > 3 else ""
        raise DatasetError(
            f"{folder.root}: features failed for {len(errors)} scene(s): {'; '.join(errors[:3])}{more}"
        )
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
        inputs_digest=inputs.hexdigest()[:16],
        root=str(folder.root),
        info=folder.info,
        threshold_m=folder.threshold_m,
        cache_hits=hits,
        computed=len(todo),
        elapsed_s=time.perf_counter() - t0,
    )
