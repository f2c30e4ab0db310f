"""The traversability classifier as the robot runs it: an ONNX file executed by onnxruntime.

This is the only part of :mod:`models` the robot imports. It depends on numpy, onnxruntime and
the standard library -- never on scikit-learn, joblib or pickle -- so the robot computer needs no
training stack and never unpickles anything (a test imports it in a fresh interpreter and
inspects ``sys.modules`` and pickle's audit events).

A model file written by :mod:`models.export` carries, as ONNX metadata, the feature spec it was
trained on, its label names and decision threshold, the training-set digest and its validation
figures. :meth:`TraversabilityClassifier.load` refuses a model whose feature spec differs from
the one perception is configured with (:class:`~models.errors.ModelSpecMismatch`, naming both),
and a file that is not such a model (:class:`~models.errors.ModelFileError`).

The graph has two outputs: ``label`` (int64 index into the label names, what scikit-learn's
``predict`` returns) and ``decision`` (float32, one value per sample, positive = traversable:
the SVM margin, or for k-NN the fraction of traversable neighbours minus one half). The label a
:class:`Prediction` reports is ``decision > decision_threshold``; at the default threshold 0 that
is the classifier's own label, and a larger threshold makes the robot more cautious.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import FeatureError, ModelError, ModelFileError, ModelNotFound, ModelSpecMismatch

__all__ = [
    "MODEL_FORMAT",
    "MODEL_FORMAT_VERSION",
    "ModelInfo",
    "Prediction",
    "SPEC_NAMES",
    "TraversabilityClassifier",
    "load_spec",
    "read_model_info",
    "spec_to_dict",
]

#: Value of the ``stereotrav.format`` metadata key of every model this package writes.
MODEL_FORMAT = "stereotrav-traversability"
#: Version of the metadata layout; :meth:`TraversabilityClassifier.load` refuses newer ones.
MODEL_FORMAT_VERSION = 1

#: Label names, indexed by the graph's integer label output.
LABELS: tuple[str, str] = ("non-traversable", "traversable")

# Metadata keys the runtime needs; the rest are informational.
_REQUIRED_KEYS = (
    "stereotrav.format",
    "stereotrav.format_version",
    "feature_spec",
    "n_features",
    "labels",
    "positive_label",
    "decision_threshold",
)

#: Largest model file the runtime will read (the shipped model is well under 1 MB).
MAX_MODEL_BYTES = 256 * 1024 * 1024


@dataclass(frozen=True)
class Prediction:
    """The classifier's verdict on one frame.

    Attributes
    ----------
    label : str
        ``"traversable"`` or ``"non-traversable"``.
    traversable : bool
        ``label == "traversable"``.
    decision : float
        Signed decision value, positive = traversable (SVM margin; k-NN vote fraction - 0.5).
    """

    label: str
    traversable: bool
    decision: float


@dataclass(frozen=True)
class ModelInfo:
    """What a model file says about itself (parsed ONNX metadata).

    Attributes
    ----------
    feature_spec : dict
        The ``FeatureSpec.to_dict()`` the training features were computed with.
    n_features : int
        Length of the feature vector the graph takes.
    labels : tuple of str
        Label names indexed by the graph's integer label output.
    positive_label : str
        The label a decision above the threshold means.
    decision_threshold : float
        Decision values above this are ``positive_label``.
    metadata : dict
        Every metadata entry, JSON values decoded (classifier, training-set digest, validation
        figures, library versions, ...).
    """

    feature_spec: dict[str, Any]
    n_features: int
    labels: tuple[str, ...]
    positive_label: str
    decision_threshold: float
    metadata: dict[str, Any] = field(repr=False)

    @property
    def feature_spec_digest(self) -> str | None:
        """The spec's digest as recorded at export (None if absent)."""
        return self.metadata.get("feature_spec_digest")

    @property
    def classifier(self) -> str | None:
        """Classifier name (``poly``, ``linear``, ``rbf``, ``knn``) as recorded at export."""
        return self.metadata.get("classifier")

    @property
    def validation(self) -> dict[str, Any]:
        """Validation figures recorded at export (empty if none)."""
        v = self.metadata.get("validation")
        return v if isinstance(v, dict) else {}


def spec_to_dict(spec: Any) -> dict[str, Any]:
    """Plain-JSON dict of a feature spec (a ``FeatureSpec`` or anything with ``to_dict()``, or a
    mapping), normalised by a JSON round trip so tuples and lists compare equal."""
    if hasattr(spec, "to_dict"):
        raw = spec.to_dict()
    elif isinstance(spec, Mapping):
        raw = dict(spec)
    else:
        raise TypeError(
            f"expected_spec must be a FeatureSpec (or a dict from FeatureSpec.to_dict()), "
            f"got {type(spec).__name__}"
        )
    try:
        return json.loads(json.dumps(raw, sort_keys=True))
    except (TypeError, ValueError) as exc:
        raise TypeError(f"feature spec is not JSON-serialisable: {exc}") from exc


def _describe(spec_dict: dict[str, Any], like: Any = None) -> str:
    """Human description of a spec: ``describe()`` of the caller's spec class if it can rebuild
    one from the dict, else compact JSON."""
    text = json.dumps(spec_dict, sort_keys=True, separators=(",", ":"))
    builder = getattr(type(like), "from_dict", None) if like is not None else None
    if builder is not None and hasattr(like, "describe"):
        try:
            return f"{builder(spec_dict).describe()} {text}"
        except Exception:  # noqa: BLE001, S110 - a spec from another version may not rebuild
            pass
    return text


def _spec_digest(spec: Any) -> str | None:
    digest = getattr(spec, "digest", None)
    if callable(digest):
        try:
            return str(digest())
        except Exception:  # noqa: BLE001
            return None
    return None


def _parse_metadata(raw: Mapping[str, str], source: str) -> ModelInfo:
    missing = [k for k in _REQUIRED_KEYS if k not in raw]
    if missing:
        raise ModelFileError(
            f"{source} is an ONNX model but not a stereotrav traversability model "
            f"(metadata keys missing: {', '.join(missing)})"
        )
    if raw["stereotrav.format"] != MODEL_FORMAT:
        raise ModelFileError(
            f"{source}: metadata stereotrav.format is {raw['stereotrav.format']!r}, "
            f"expected {MODEL_FORMAT!r}"
        )
    decoded: dict[str, Any] = {}
    for key, value in raw.items():
        try:
            decoded[key] = json.loads(value)
        except ValueError:
            decoded[key] = value
    try:
        version = int(decoded["stereotrav.format_version"])
        spec = decoded["feature_spec"]
        n_features = int(decoded["n_features"])
        labels = tuple(str(x) for x in decoded["labels"])
        positive = str(decoded["positive_label"])
        threshold = float(decoded["decision_threshold"])
    except (TypeError, ValueError, KeyError) as exc:
        raise ModelFileError(f"{source}: malformed stereotrav metadata ({exc})") from exc
    if version > MODEL_FORMAT_VERSION:
        raise ModelFileError(
            f"{source}: model format version {version} is newer than this runtime "
            f"understands ({MODEL_FORMAT_VERSION}); upgrade stereotrav"
        )
    if not isinstance(spec, dict):
        raise ModelFileError(f"{source}: metadata feature_spec is not a JSON object")
    if n_features <= 0 or len(labels) != 2 or positive not in labels or not np.isfinite(threshold):
        raise ModelFileError(
            f"{source}: inconsistent metadata (n_features={n_features}, labels={labels}, "
            f"positive_label={positive!r}, decision_threshold={threshold})"
        )
    return ModelInfo(spec, n_features, labels, positive, threshold, decoded)


class TraversabilityClassifier:
    """An exported traversability model, run with onnxruntime.

    Build with :meth:`load` (a file) or :meth:`from_bytes`; both check the feature spec.

    Attributes
    ----------
    info : ModelInfo
        The model's metadata.
    source : str
        Where the model came from (path or a caller-given name), for messages.
    """

    def __init__(self, model_bytes: bytes, expected_spec: Any, *, source: str = "<bytes>",
                 threads: int = 1) -> None:
        import onnxruntime as ort  # imported here so `import models.runtime` stays cheap

        self.source = source
        if not isinstance(model_bytes, (bytes, bytearray, memoryview)) or len(model_bytes) == 0:
            raise ModelFileError(f"{source}: empty model")
        opts = ort.SessionOptions()
        # One thread: a 1x64 SVM evaluation is microseconds and the robot's cores are busy with
        # stereo; thread hand-off would cost more than it saves.
        opts.intra_op_num_threads = max(1, int(threads))
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            self._session = ort.InferenceSession(
                bytes(model_bytes), sess_options=opts, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own pybind types (InvalidProtobuf, Fail)
            raise ModelFileError(
                f"{source} is not a loadable ONNX model ({type(exc).__name__}: "
                f"{str(exc).strip()[:300]})"
            ) from exc
        meta = self._session.get_modelmeta().custom_metadata_map
        self.info = _parse_metadata(meta, source)
        inputs = self._session.get_inputs()
        outputs = {o.name for o in self._session.get_outputs()}
        if len(inputs) != 1 or "decision" not in outputs or "label" not in outputs:
            raise ModelFileError(
                f"{source}: graph must have one input and outputs 'label' and 'decision' "
                f"(has inputs {[i.name for i in inputs]}, outputs {sorted(outputs)})"
            )
        if inputs[0].type != "tensor(float)":
            raise ModelFileError(f"{source}: input must be a float tensor, is {inputs[0].type}")
        width = inputs[0].shape[-1] if inputs[0].shape else None
        if isinstance(width, int) and width != self.info.n_features:
            raise ModelFileError(
                f"{source}: graph takes {width} features but metadata says {self.info.n_features}"
            )
        self._input = inputs[0].name
        self._positive = self.info.labels.index(self.info.positive_label)
        self._negative_label = self.info.labels[1 - self._positive]
        self.check_spec(expected_spec)

    # -- construction -------------------------------------------------------------------------

    @classmethod
    def load(cls, path: str | Path, expected_spec: Any, *, threads: int = 1
             ) -> TraversabilityClassifier:
        """Load an exported model and check it was trained on ``expected_spec``'s features.

        Parameters
        ----------
        path : str or Path
            The ``.onnx`` file.
        expected_spec : FeatureSpec or dict
            The feature spec perception is configured with (``to_dict()`` form accepted).
        threads : int
            onnxruntime intra-op threads (default 1).

        Raises
        ------
        ModelNotFound
            ``path`` does not exist.
        ModelFileError
            Not ONNX, corrupt, or not a stereotrav traversability model.
        ModelSpecMismatch
            The model's feature spec differs from ``expected_spec`` (the message names both).
        """
        p = Path(path)
        if not p.is_file():
            raise ModelNotFound(f"model file not found: {p}")
        size = p.stat().st_size
        if size > MAX_MODEL_BYTES:
            raise ModelFileError(f"{p}: {size} bytes is too large for a traversability model")
        try:
            data = p.read_bytes()
        except OSError as exc:
            raise ModelFileError(f"cannot read model file {p}: {exc}") from exc
        return cls(data, expected_spec, source=str(p), threads=threads)

    @classmethod
    def from_bytes(cls, data: bytes, expected_spec: Any, *, source: str = "<bytes>",
                   threads: int = 1) -> TraversabilityClassifier:
        """Like :meth:`load`, from the serialised model in memory."""
        return cls(data, expected_spec, source=source, threads=threads)

    def check_spec(self, expected_spec: Any) -> None:
        """Raise :class:`ModelSpecMismatch` unless the model's spec equals ``expected_spec``."""
        expected = spec_to_dict(expected_spec)
        model = self.info.feature_spec
        if expected == model:
            return
        # A spec class that gained a field since the model was written fills in its default
        # (the behaviour the model was trained with): compare through the caller's class.
        builder = getattr(type(expected_spec), "from_dict", None)
        if builder is not None:
            try:
                if spec_to_dict(builder(model)) == expected:
                    return
            except Exception:  # noqa: BLE001, S110 - unknown keys etc.: a genuine mismatch
                pass
        keys = sorted(set(expected) | set(model))
        diffs = [
            f"{k}: model {model.get(k, '<absent>')!r} != configured {expected.get(k, '<absent>')!r}"
            for k in keys
            if model.get(k, "<absent>") != expected.get(k, "<absent>")
        ]
        model_digest = self.info.feature_spec_digest or "?"
        expected_digest = _spec_digest(expected_spec) or "?"
        raise ModelSpecMismatch(
            f"{self.source} was trained on features of spec {model_digest} "
            f"[{_describe(model, expected_spec)}] but perception is configured with spec "
            f"{expected_digest} [{_describe(expected, expected_spec)}]; differences: "
            f"{'; '.join(diffs)}. Retrain the model for this spec or configure perception "
            f"with the model's spec.",
            model_spec=model,
            expected_spec=expected,
        )

    # -- inference ----------------------------------------------------------------------------

    @property
    def n_features(self) -> int:
        """Length of the feature vector :meth:`predict` takes."""
        return self.info.n_features

    @property
    def decision_threshold(self) -> float:
        """Decisions above this are traversable."""
        return self.info.decision_threshold

    def _as_matrix(self, features: np.ndarray) -> np.ndarray:
        x = np.asarray(features)
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != self.info.n_features:
            raise FeatureError(
                f"{self.source} takes feature vectors of length {self.info.n_features}, got "
                f"shape {np.shape(features)}"
            )
        if not (np.issubdtype(x.dtype, np.floating) or np.issubdtype(x.dtype, np.integer)):
            raise FeatureError(f"features must be numeric, got dtype {x.dtype}")
        x = np.ascontiguousarray(x, dtype=np.float32)
        if not np.isfinite(x).all():
            raise FeatureError("features contain NaN or infinity; refusing to classify")
        return x

    def decision_function(self, features: np.ndarray) -> np.ndarray:
        """Decision values, positive = traversable.

        Parameters
        ----------
        features : ndarray, shape (n_features,) or (N, n_features)

        Returns
        -------
        ndarray of float32, shape (N,)
        """
        x = self._as_matrix(features)
        (decision,) = self._session.run(["decision"], {self._input: x})
        return np.asarray(decision, dtype=np.float32).reshape(-1)

    def predict_labels(self, features: np.ndarray) -> np.ndarray:
        """Boolean traversable flags for a batch, shape (N,), ``decision > decision_threshold``."""
        return self.decision_function(features) > self.info.decision_threshold

    def predict(self, features: np.ndarray) -> Prediction:
        """Classify one frame's feature vector.

        Parameters
        ----------
        features : ndarray, shape (n_features,)
            ``TerrainResult.features`` computed with the model's feature spec.

        Raises
        ------
        FeatureError
            Wrong length, non-numeric, or non-finite values (the caller should STOP).
        """
        x = np.asarray(features)
        if x.ndim == 2 and x.shape[0] != 1:
            raise FeatureError(f"predict takes one feature vector, got shape {x.shape}")
        decision = float(self.decision_function(x)[0])
        traversable = decision > self.info.decision_threshold
        label = self.info.positive_label if traversable else self._negative_label
        return Prediction(label=label, traversable=traversable, decision=decision)

    def graph_labels(self, features: np.ndarray) -> np.ndarray:
        """The graph's own ``label`` output mapped to names (what scikit-learn's ``predict``
        gave); used by parity checks. Shape (N,), dtype object."""
        x = self._as_matrix(features)
        (labels,) = self._session.run(["label"], {self._input: x})
        names = np.array(self.info.labels, dtype=object)
        return names[np.asarray(labels, dtype=np.int64).reshape(-1)]

    def __repr__(self) -> str:
        return (
            f"TraversabilityClassifier({self.source!r}, classifier={self.info.classifier!r}, "
            f"n_features={self.info.n_features}, threshold={self.info.decision_threshold})"
        )


def read_model_info(path: str | Path) -> ModelInfo:
    """The metadata of a model file without a spec check (to learn which spec it needs).

    Raises the same :class:`ModelFileError` / :class:`ModelNotFound` as
    :meth:`TraversabilityClassifier.load`.
    """
    p = Path(path)
    if not p.is_file():
        raise ModelNotFound(f"model file not found: {p}")
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    try:
        sess = ort.InferenceSession(str(p), sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as exc:
        raise ModelFileError(
            f"{p} is not a loadable ONNX model ({type(exc).__name__}: {str(exc).strip()[:300]})"
        ) from exc
    return _parse_metadata(sess.get_modelmeta().custom_metadata_map, str(p))


#: ``--spec`` names: the named specs of perception.terrain.
SPEC_NAMES = ("default", "ground", "ground2", "ground3", "corridor", "paper")


def load_spec(path: Path | str | None) -> Any:
    """A ``--spec`` value: ``None`` (the default spec), one of :data:`SPEC_NAMES`, or a
    FeatureSpec JSON file (:class:`ModelError` if it cannot be read)."""
    from perception import terrain
    from perception.terrain import DEFAULT_SPEC, FeatureSpec

    if path is None:
        return DEFAULT_SPEC
    name = str(path)
    if name in SPEC_NAMES:
        return {"default": DEFAULT_SPEC, "ground": terrain.GROUND_SPEC, "ground2": terrain.GROUND2_SPEC,
                "ground3": terrain.GROUND3_SPEC,
                "corridor": terrain.CORRIDOR_SPEC, "paper": terrain.PAPER_SPEC}[name]
    try:
        return FeatureSpec.from_dict(json.loads(Path(path).read_text()))
    except (OSError, ValueError) as exc:
        raise ModelError(f"cannot read feature spec {path}: {exc}") from exc
