"""Export a fitted traversability pipeline to ONNX with everything the runtime must check.

skl2onnx converts the scikit-learn pipeline; this module then adds the ``decision`` output the
runtime reads and writes the metadata (feature spec, label names, decision threshold,
training-set digest, library versions, validation figures). Three pitfalls are handled here
(see NOTES.md):

* a binary SVC exported without ``probability=True`` puts the decision value and its negation in
  the "probabilities" output -- which column holds ``+decision`` is found by evaluating the graph
  against scikit-learn's ``decision_function`` rather than assumed;
* k-NN must be converted with ``zipmap=False`` (a plain tensor, which also loads with float input);
* a linear-kernel SVC in its dual form (sum over support vectors) loses about 1e-3 of decision
  value in float32; it is exported in its exact primal form ``w . x + b`` instead (same labels,
  same decision values to float32 rounding).

After writing, the file is loaded back with :mod:`models.runtime` and checked against the
pipeline on the training features; a disagreement raises :class:`~models.errors.ExportError`.
"""

from __future__ import annotations

import copy
import hashlib
import json
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper
from sklearn.neighbors import KNeighborsClassifier
from sklearn.pipeline import Pipeline
from sklearn.svm import SVC, LinearSVC

from .errors import ExportError
from .runtime import LABELS, MODEL_FORMAT, MODEL_FORMAT_VERSION, TraversabilityClassifier, spec_to_dict
from .train import decision_values

__all__ = ["export_model", "to_onnx", "training_digest"]

#: Opsets the graph is written for (onnxruntime >= 1.18 runs them).
TARGET_OPSET = {"": 17, "ai.onnx.ml": 3}

#: Largest |ONNX - scikit-learn| decision difference accepted at export, relative to
#: max(1, max |decision|). The parity test holds the SVMs to 1e-4 absolute.
DECISION_TOLERANCE = 1e-4


def training_digest(X: np.ndarray, y: np.ndarray, spec: Any) -> str:
    """SHA-256 (hex, first 16) of the exact training matrix, labels and feature spec."""
    h = hashlib.sha256()
    h.update(json.dumps(spec_to_dict(spec), sort_keys=True).encode())
    x = np.ascontiguousarray(X, dtype=np.float32)
    h.update(np.asarray(x.shape, np.int64).tobytes())
    h.update(x.tobytes())
    h.update(np.ascontiguousarray(y, dtype=np.int8).tobytes())
    return h.hexdigest()[:16]


def _primal_linear(pipeline: Pipeline) -> Pipeline:
    """A copy of ``pipeline`` with a linear-kernel SVC replaced by its primal form (LinearSVC
    holding the same ``coef_`` and ``intercept_``), which skl2onnx exports as a matrix product."""
    svc = pipeline[-1]
    lin = LinearSVC()
    lin.coef_ = np.asarray(svc.coef_, dtype=np.float64).copy()
    lin.intercept_ = np.asarray(svc.intercept_, dtype=np.float64).copy()
    lin.classes_ = np.asarray(svc.classes_).copy()
    lin.n_features_in_ = svc.n_features_in_
    steps = [(name, copy.deepcopy(step)) for name, step in pipeline.steps[:-1]]
    return Pipeline([*steps, (pipeline.steps[-1][0], lin)])


def _append_decision(model: onnx.ModelProto, column: int, sign: float, offset: float) -> None:
    """Add output ``decision = sign * probabilities[:, column] + offset`` (float, shape (N,))."""
    graph = model.graph
    prob = next(o.name for o in graph.output if o.name != "label")
    idx = numpy_helper.from_array(np.array(column, dtype=np.int64), name="decision_column")
    scale = numpy_helper.from_array(np.array(sign, dtype=np.float32), name="decision_sign")
    shift = numpy_helper.from_array(np.array(offset, dtype=np.float32), name="decision_offset")
    graph.initializer.extend([idx, scale, shift])
    graph.node.extend([
        helper.make_node("Gather", [prob, "decision_column"], ["decision_raw"], axis=1,
                         name="decision_gather"),
        helper.make_node("Mul", ["decision_raw", "decision_sign"], ["decision_signed"],
                         name="decision_mul"),
        helper.make_node("Add", ["decision_signed", "decision_offset"], ["decision"],
                         name="decision_add"),
    ])
    graph.output.append(helper.make_tensor_value_info("decision", TensorProto.FLOAT, [None]))


def to_onnx(pipeline: Pipeline, X_check: np.ndarray) -> onnx.ModelProto:
    """Convert a fitted pipeline to an ONNX graph with outputs ``label`` and ``decision``.

    Parameters
    ----------
    pipeline : Pipeline
        Fitted by :func:`models.train.fit` (classes 0/1).
    X_check : ndarray, shape (N, F)
        Features used to locate the decision column and verify the graph (the training set).
    """
    import onnxruntime as ort
    from skl2onnx import convert_sklearn
    from skl2onnx.common.data_types import FloatTensorType

    clf = pipeline[-1]
    if list(getattr(clf, "classes_", [])) != [0, 1]:
        raise ExportError(f"pipeline classes must be [0, 1], got {getattr(clf, 'classes_', None)}")
    X_check = np.ascontiguousarray(X_check, dtype=np.float32)
    n_features = int(X_check.shape[1])
    convertible = pipeline
    if isinstance(clf, SVC) and clf.kernel == "linear":
        convertible = _primal_linear(pipeline)
    final = convertible[-1]
    options: dict[Any, Any] = {}
    if isinstance(final, (KNeighborsClassifier, SVC)):
        options[id(final)] = {"zipmap": False}
    elif isinstance(final, LinearSVC):
        # LinearSVC has no zipmap option (its scores are already a tensor); raw_scores keeps
        # them as w . x + b rather than a squashed transform.
        options[id(final)] = {"raw_scores": True}
    with warnings.catch_warnings():
        # skl2onnx reads SVC.probA_/probB_, deprecated in scikit-learn 1.9 (harmless here).
        warnings.filterwarnings("ignore", category=FutureWarning)
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        model = convert_sklearn(
            convertible,
            initial_types=[("features", FloatTensorType([None, n_features]))],
            options=options,
            target_opset=TARGET_OPSET,
        )
    if {o.name for o in model.graph.output} != {"label", "probabilities"}:
        raise ExportError(f"unexpected skl2onnx outputs {[o.name for o in model.graph.output]}")
    for out in model.graph.output:
        if out.name == "probabilities":
            # skl2onnx declares (N, 1) for a binary LinearClassifier that yields (N, 2); leave
            # the column count unstated rather than have onnxruntime warn on every load.
            dims = out.type.tensor_type.shape.dim
            if len(dims) == 2:
                dims[1].ClearField("dim_value")

    expected = decision_values(pipeline, X_check.astype(np.float64))
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    _, prob = sess.run(None, {"features": X_check})
    prob = np.asarray(prob, dtype=np.float64)
    if isinstance(clf, KNeighborsClassifier):
        column, sign, offset = 1, 1.0, -0.5
    else:
        # Which column is +decision is a skl2onnx convention; measure it.
        best = None
        for col in range(prob.shape[1]):
            for s in (1.0, -1.0):
                err = float(np.max(np.abs(s * prob[:, col] - expected)))
                if best is None or err < best[0]:
                    best = (err, col, s)
        assert best is not None
        _, column, sign = best
        offset = 0.0
    _append_decision(model, column, sign, offset)
    onnx.checker.check_model(model)
    return model


def _versions() -> dict[str, str]:
    import onnxruntime
    import skl2onnx
    import sklearn

    return {
        "sklearn_version": sklearn.__version__,
        "skl2onnx_version": skl2onnx.__version__,
        "onnx_version": onnx.__version__,
        "onnxruntime_version": onnxruntime.__version__,
    }


def export_model(
    pipeline: Pipeline,
    path: str | Path,
    *,
    spec: Any,
    X_train: np.ndarray,
    y_train: np.ndarray,
    classifier: str,
    validation: Mapping[str, Any] | None = None,
    decision_threshold: float = 0.0,
    label_threshold_m: float | None = None,
    stereo_params: Mapping[str, Any] | None = None,
    training_set: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``pipeline`` to ``path`` as a stereotrav traversability model and verify it.

    Parameters
    ----------
    pipeline : Pipeline
        Fitted on ``X_train`` / ``y_train``.
    path : str or Path
        Output ``.onnx`` file (parent folders are created).
    spec : FeatureSpec or dict
        The feature spec ``X_train`` was computed with (stored; the runtime checks it).
    X_train : ndarray, shape (N, F)
    y_train : ndarray, shape (N,)
        1 = traversable, 0 = non-traversable.
    classifier : str
        ``poly`` / ``linear`` / ``rbf`` / ``knn``.
    validation : mapping, optional
        Validation figures to record (JSON-serialisable).
    decision_threshold : float
        Decision values above this are traversable at run time (0 = the classifier's own label).
    label_threshold_m : float, optional
        Obstacle distance below which a scene was labelled non-traversable (the dataset's).
    stereo_params : mapping, optional
        Matcher settings the features were computed with (informational).
    training_set : mapping, optional
        Provenance of the training set (folder, seed, counts, input digest).

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    ExportError
        The written model does not reproduce the pipeline's labels and decision values.
    """
    path = Path(path)
    X_train = np.ascontiguousarray(X_train, dtype=np.float32)
    y_train = np.asarray(y_train).astype(np.int8)
    model = to_onnx(pipeline, X_train)
    spec_dict = spec_to_dict(spec)
    digest_fn = getattr(spec, "digest", None)
    clf = pipeline[-1]
    clf_params = {k: v for k, v in clf.get_params().items() if isinstance(v, (int, float, str, bool))}
    meta: dict[str, Any] = {
        "stereotrav.format": MODEL_FORMAT,
        "stereotrav.format_version": MODEL_FORMAT_VERSION,
        "feature_spec": spec_dict,
        "feature_spec_digest": str(digest_fn()) if callable(digest_fn) else None,
        "n_features": int(X_train.shape[1]),
        "labels": list(LABELS),
        "positive_label": LABELS[1],
        "decision_threshold": float(decision_threshold),
        "decision_kind": "knn_vote_fraction_minus_half"
        if isinstance(clf, KNeighborsClassifier) else "svm_margin",
        "label_threshold_m": label_threshold_m,
        "classifier": classifier,
        "classifier_params": clf_params,
        "pipeline": [name for name, _ in pipeline.steps],
        "training_set_digest": training_digest(X_train, y_train, spec),
        "training_set": dict(training_set or {})
        | {"n": int(len(y_train)), "n_traversable": int((y_train == 1).sum())},
        "stereo_params": dict(stereo_params) if stereo_params is not None else None,
        "validation": dict(validation or {}),
        **_versions(),
        **dict(extra or {}),
    }
    for key, value in meta.items():
        if value is None:
            continue
        entry = model.metadata_props.add()
        entry.key = key
        entry.value = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
    model.producer_name = "stereotrav.models.export"
    model.doc_string = f"stereotrav traversability classifier ({classifier})"
    data = model.SerializeToString()

    # Verify through the runtime exactly as the robot will load it.
    runtime = TraversabilityClassifier.from_bytes(data, spec_dict, source=str(path))
    expected = decision_values(pipeline, X_train.astype(np.float64))
    got = runtime.decision_function(X_train).astype(np.float64)
    err = float(np.max(np.abs(got - expected))) if len(expected) else 0.0
    scale = max(1.0, float(np.max(np.abs(expected))) if len(expected) else 1.0)
    if err > DECISION_TOLERANCE * scale:
        raise ExportError(
            f"exported {classifier} decision values differ from scikit-learn by up to {err:.3g}"
        )
    sk_labels = pipeline.predict(X_train.astype(np.float64))
    graph = runtime.graph_labels(X_train)
    if not np.array_equal(graph, np.array(LABELS, dtype=object)[sk_labels]):
        raise ExportError(f"exported {classifier} labels differ from scikit-learn's predict")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return path
