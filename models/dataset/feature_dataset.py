"""The feature matrix of a labelled folder (:class:`FeatureDataset`), and folders combined or cut."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DatasetError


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
