"""Feature extractors: what turns one rectified pair into a feature vector.

The default is the robot's own pipeline -- the project's matcher
(:class:`perception.stereo.StereoMatcher`) and terrain analysis
(:class:`perception.terrain.TerrainAnalyzer`), never the ground-truth disparity. An extractor is
named by a ``"module:function"`` factory so that spawned worker processes can build their own;
its ``key`` (the feature spec, matcher parameters, calibration and a digest of the perception
source code) names the feature cache it fills.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DatasetError
from .cache import _canonical, _source_digest, cached_disparity

#: Bump when the way features are derived from a pair changes outside the hashed sources.
EXTRACTOR_VERSION = 1

#: Source files whose content is part of the cache key (the code that turns a pair into features).
_HASHED_MODULES = ("perception.disparity", "perception.stereo", "perception.terrain",
                   "perception.ground_frame")

#: ``"module:function"`` building the default extractor (see :func:`pipeline_extractor`).
DEFAULT_EXTRACTOR = "models.dataset.extract:pipeline_extractor"


class Extractor:
    """Turns one rectified pair into a feature vector; ``key`` names what it computes.

    Subclasses (or any object with ``key`` and ``__call__``) are built in each worker process by
    a factory ``"module:function"`` taking ``(spec, stereo_params, calibration)``.
    """

    key: str = ""

    def __call__(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError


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
