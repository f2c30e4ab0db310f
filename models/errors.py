"""Typed errors for :mod:`models`: one root, a subclass per kind of fault.

The robot loop catches :class:`ModelError` and fails safe (STOP). A model file that cannot be
used is a :class:`ModelFileError`; a model trained for another perception configuration is a
:class:`ModelSpecMismatch`; a feature vector the model cannot take is a :class:`FeatureError`;
a labelled folder that cannot be read is a :class:`DatasetError`. This module imports nothing
but the standard library, so the onnxruntime-only runtime can use it.
"""

from __future__ import annotations

from typing import Any


class ModelError(Exception):
    """Root of every error raised on purpose by :mod:`models`."""


class ModelFileError(ModelError):
    """A model file that is missing, unreadable, not ONNX, corrupt, or not a stereotrav model."""


class ModelNotFound(ModelFileError, FileNotFoundError):
    """The model path does not exist."""


class ModelSpecMismatch(ModelError, ValueError):
    """The model was trained on features from another :class:`~perception.terrain.FeatureSpec`.

    Attributes
    ----------
    model_spec, expected_spec : dict
        The two specs (``to_dict()`` form); the message names both and the keys that differ.
    """

    def __init__(self, message: str, model_spec: dict[str, Any], expected_spec: dict[str, Any]):
        super().__init__(message)
        self.model_spec = model_spec
        self.expected_spec = expected_spec


class FeatureError(ModelError, ValueError):
    """A feature vector of the wrong length, dtype or with non-finite values."""


class DatasetError(ModelError, ValueError):
    """A labelled stereo folder (``labels.csv`` + ``scenes/``) that cannot be used."""


class TrainingError(ModelError):
    """Training, validation or export cannot proceed (too few samples, one class, bad option)."""


class ExportError(TrainingError):
    """The exported ONNX graph does not reproduce the scikit-learn pipeline."""
