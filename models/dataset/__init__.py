"""Feature datasets: labelled stereo folders turned into feature matrices, cached on disk.

A labelled folder (:mod:`.folder`) is the simulator's dataset layout (contract 1) or any user
folder in the same shape, so recordings can be labelled by hand::

    DIR/labels.csv        scene_id,label,distance_m,... (label: traversable | non-traversable)
    DIR/calibration.json  StereoCalibration.to_dict()
    DIR/scenes/<scene_id>_left.png, DIR/scenes/<scene_id>_right.png   8-bit rectified pair
    DIR/dataset.json      optional: format, seed, threshold_m, ...

Features are computed the way the robot computes them (:mod:`.extract`) -- the project's own
matcher (:class:`perception.stereo.StereoMatcher`) and terrain analysis
(:class:`perception.terrain.TerrainAnalyzer`), never the ground-truth disparity -- in parallel
worker processes with a progress bar (:mod:`.build`). Each scene's feature vector is cached as a
``.npy`` file (:mod:`.cache`; loaded with ``allow_pickle=False``) under a key made of the feature
spec's digest, the matcher parameters, the calibration, a digest of the perception source code
that produced it, and the SHA-256 of the two input images: change any of them and the scene is
recomputed; add scenes and only the new ones are. A damaged cache entry is recomputed, never
trusted. The result is a :class:`FeatureDataset` (:mod:`.feature_dataset`).

The matcher's output is cached apart (:func:`cached_disparity`, keyed on the matcher
parameters, the matcher's source and the two images, lossless 16-bit PNG), because it costs
most of a scene and does not change when only the feature code does: trying another feature
spec, or editing ``perception/terrain/``, re-runs the cheap stages only.
"""

from __future__ import annotations

from .build import build_features
from .cache import cached_disparity, default_cache_dir, disparity_cache_dir
from .extract import PipelineExtractor
from .feature_dataset import FeatureDataset, concat_datasets, subset
from .folder import LabelledFolder, SceneRecord, read_folder, read_pair

__all__ = [
    "FeatureDataset",
    "LabelledFolder",
    "PipelineExtractor",
    "SceneRecord",
    "build_features",
    "cached_disparity",
    "concat_datasets",
    "default_cache_dir",
    "disparity_cache_dir",
    "read_folder",
    "read_pair",
    "subset",
]
