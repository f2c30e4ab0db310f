"""Export a fitted traversability pipeline to ONNX with everything the runtime must check.

The graph has outputs ``label`` (int64, 0/1) and ``decision`` (float32, positive = traversable)
and carries metadata: feature spec, label names, decision threshold, training-set digest,
library versions, validation figures. How each classifier is converted, and why (see NOTES.md):

* **k-NN**: skl2onnx, with ``zipmap=False`` (a plain tensor, which also loads with float input);
  ``decision`` = the traversable column of its vote fractions minus 0.5.
* **SVMs**: the decision function is written out as standard ONNX operators evaluated in
  float64 (scaling, kernel, dual sum; a linear kernel in its primal form ``w . x + b``), and
  ``label = decision > 0``. skl2onnx's SVC conversion was measured and rejected: it emits
  ai.onnx.ml ``SVMClassifier``, which works in float32 even for double input, so with C = 100
  the dual sum cancels and misses scikit-learn's decision by 1e-4 (RBF) to 4e-3 (linear) on
  held-out data; and its "probabilities" output holds +decision and -decision, not
  probabilities, without ``probability=True``.

After conversion, the model is loaded back with :mod:`models.runtime` and checked against the
pipeline on the training features; a disagreement raises :class:`~models.errors.ExportError`.
"""

from __future__ import annotations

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
from sklearn.preprocessing import MinMaxScaler, StandardScaler
from sklearn.svm import SVC

from .errors import ExportError
from .rule import RULE_CAP, MissingFloorRule
from .runtime import (
    LABELS,
    MODEL_FORMAT,
    MODEL_FORMAT_VERSION,
    TraversabilityClassifier,
    spec_to_dict,
)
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


def _affine_of(pipeline: Pipeline, n_features: int) -> tuple[np.ndarray, np.ndarray]:
    """The pipeline's scaling steps folded into ``x' = x * a + c`` (float64 vectors)."""
    a = np.ones(n_features)
    c = np.zeros(n_features)
    for name, step in pipeline.steps[:-1]:
        if isinstance(step, MinMaxScaler):
            a2, c2 = np.asarray(step.scale_, float), np.asarray(step.min_, float)
        elif isinstance(step, StandardScaler):
            scale = np.ones(n_features) if step.scale_ is None else np.asarray(step.scale_, float)
            mean = np.zeros(n_features) if step.mean_ is None else np.asarray(step.mean_, float)
            a2, c2 = 1.0 / scale, -mean / scale
        else:
            raise ExportError(f"cannot export pipeline step {name!r} ({type(step).__name__})")
        a, c = a * a2, c * a2 + c2
    return a, c


def _svm_graph(pipeline: Pipeline, n_features: int,
               rule: MissingFloorRule | None = None) -> onnx.ModelProto:
    """The SVC's decision function as standard ONNX operators evaluated in float64.

    ``decision = sum_i dual_coef_i K(sv_i, x') + intercept`` with ``x'`` the scaled input;
    ``label = decision > 0``. (ai.onnx.ml's SVMClassifier, which skl2onnx emits, works in
    float32 even for double input; with C = 100 the dual sum cancels and misses scikit-learn by
    more than 1e-4.) A linear kernel is evaluated in its primal form ``w . x' + b``. With a
    ``rule`` (:class:`models.rule.MissingFloorRule`) the decision is capped where it fires.
    """
    svc = pipeline[-1]
    a, c = _affine_of(pipeline, n_features)
    init: list[Any] = []

    def const(name: str, value: Any, dtype: Any = np.float64) -> str:
        init.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name=name))
        return name

    nodes = [
        helper.make_node("Cast", ["features"], ["x64"], to=TensorProto.DOUBLE),
        helper.make_node("Mul", ["x64", const("scale_a", a)], ["xa"]),
        helper.make_node("Add", ["xa", const("scale_c", c)], ["xs"]),
    ]
    kernel = svc.kernel
    if kernel == "linear":
        nodes.append(helper.make_node("MatMul", ["xs", const("w", np.asarray(svc.coef_, float).T)],
                                      ["margin"]))
    else:
        sv = np.asarray(svc.support_vectors_, dtype=np.float64)
        gamma = float(svc._gamma)
        nodes.append(helper.make_node("MatMul", ["xs", const("sv_t", sv.T)], ["dot"]))
        if kernel == "poly":
            nodes += [
                helper.make_node("Mul", ["dot", const("gamma", gamma)], ["gdot"]),
                helper.make_node("Add", ["gdot", const("coef0", float(svc.coef0))], ["base"]),
                helper.make_node("Pow", ["base", const("degree", float(svc.degree))], ["kern"]),
            ]
        elif kernel == "rbf":
            nodes += [
                helper.make_node("ReduceSumSquare", ["xs"], ["xsq"], axes=[1], keepdims=1),
                helper.make_node("Mul", ["dot", const("minus_two", -2.0)], ["m2dot"]),
                helper.make_node("Add", ["m2dot", "xsq"], ["d1"]),
                helper.make_node("Add", ["d1", const("sv_sq", (sv ** 2).sum(axis=1)[None, :])],
                                 ["d2"]),
                helper.make_node("Max", ["d2", const("zero", 0.0)], ["dist2"]),
                helper.make_node("Mul", ["dist2", const("neg_gamma", -gamma)], ["arg"]),
                helper.make_node("Exp", ["arg"], ["kern"]),
            ]
        else:
            raise ExportError(f"cannot export SVC kernel {kernel!r} (poly, rbf, linear only)")
        nodes.append(helper.make_node(
            "MatMul", ["kern", const("dual_coef_t", np.asarray(svc.dual_coef_, float).T)],
            ["margin"]))
    nodes += [
        helper.make_node("Add", ["margin", const("intercept", np.asarray(svc.intercept_, float))],
                         ["dec2d"]),
        helper.make_node("Reshape", ["dec2d", const("flat", [-1], np.int64)],
                         ["dec64" if rule is None else "svm64"]),
    ]
    if rule is not None:
        nodes += _rule_nodes(rule, const)
    nodes += [
        helper.make_node("Cast", ["dec64"], ["decision"], to=TensorProto.FLOAT),
        helper.make_node("Greater", ["dec64", const("threshold0", 0.0)], ["is_pos"]),
        helper.make_node("Cast", ["is_pos"], ["label"], to=TensorProto.INT64),
    ]
    graph = helper.make_graph(
        nodes, "stereotrav_svm_decision",
        [helper.make_tensor_value_info("features", TensorProto.FLOAT, [None, n_features])],
        [helper.make_tensor_value_info("label", TensorProto.INT64, [None]),
         helper.make_tensor_value_info("decision", TensorProto.FLOAT, [None])],
        init,
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", TARGET_OPSET[""])],
                             ir_version=8)


def _rule_nodes(rule: MissingFloorRule, const: Any) -> list[Any]:
    """``dec64`` = ``svm64`` capped at RULE_CAP where feature ``rule.column`` (of ``x64``, the
    unscaled input) is below ``rule.min_value`` (:mod:`models.rule`)."""
    return [
        helper.make_node("Gather", ["x64", const("rule_column", [rule.column], np.int64)],
                         ["rule_x2d"], axis=1),
        helper.make_node("Reshape", ["rule_x2d", "flat"], ["rule_x"]),
        helper.make_node("Less", ["rule_x", const("rule_min", rule.min_value)], ["rule_fired"]),
        helper.make_node("Min", ["svm64", const("rule_cap", RULE_CAP)], ["svm_capped"]),
        helper.make_node("Where", ["rule_fired", "svm_capped", "svm64"], ["dec64"]),
    ]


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
        Training features (their width sets the input shape; :func:`export_model` verifies the
        graph on them).
    """
    from skl2onnx import convert_sklearn
    from skl2onnx.common.data_types import FloatTensorType

    clf = pipeline[-1]
    if list(getattr(clf, "classes_", [])) != [0, 1]:
        raise ExportError(f"pipeline classes must be [0, 1], got {getattr(clf, 'classes_', None)}")
    X_check = np.ascontiguousarray(X_check, dtype=np.float32)
    n_features = int(X_check.shape[1])
    if isinstance(clf, SVC):
        model = _svm_graph(pipeline, n_features,
                           pipeline if isinstance(pipeline, MissingFloorRule) else None)
        onnx.checker.check_model(model)
        return model
    if not isinstance(clf, KNeighborsClassifier) or isinstance(pipeline, MissingFloorRule):
        raise ExportError(f"cannot export classifier {type(clf).__name__}"
                          + (" with a rule (SVMs only)" if isinstance(pipeline, MissingFloorRule) else ""))
    convertible = pipeline
    final = convertible[-1]
    options: dict[Any, Any] = {}
    options[id(final)] = {"zipmap": False}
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
    # k-NN: probabilities[:, 1] is the fraction of traversable neighbours (classes are [0, 1]).
    column, sign, offset = 1, 1.0, -0.5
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
    meta = _metadata(
        pipeline, spec, spec_dict, X_train, y_train, classifier=classifier,
        validation=validation, decision_threshold=decision_threshold,
        label_threshold_m=label_threshold_m, stereo_params=stereo_params,
        training_set=training_set, extra=extra,
    )
    data = _serialise(model, meta, classifier)
    _verify(data, pipeline, spec_dict, X_train, classifier, path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return path


def _metadata(pipeline: Pipeline, spec: Any, spec_dict: dict[str, Any], X_train: np.ndarray,
              y_train: np.ndarray, *, classifier: str, validation: Mapping[str, Any] | None,
              decision_threshold: float, label_threshold_m: float | None,
              stereo_params: Mapping[str, Any] | None, training_set: Mapping[str, Any] | None,
              extra: Mapping[str, Any] | None) -> dict[str, Any]:
    """Everything the model file records besides the graph (see :func:`export_model`)."""
    digest_fn = getattr(spec, "digest", None)
    clf = pipeline[-1]
    clf_params = {k: v for k, v in clf.get_params().items() if isinstance(v, (int, float, str, bool))}
    return {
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
        "rule": pipeline.describe() if isinstance(pipeline, MissingFloorRule) else None,
        "training_set_digest": training_digest(X_train, y_train, spec),
        "training_set": dict(training_set or {})
        | {"n": len(y_train), "n_traversable": int((y_train == 1).sum())},
        "stereo_params": dict(stereo_params) if stereo_params is not None else None,
        "validation": dict(validation or {}),
        **_versions(),
        **dict(extra or {}),
    }


def _serialise(model: onnx.ModelProto, meta: Mapping[str, Any], classifier: str) -> bytes:
    """The model file's bytes: ``meta`` as metadata properties (JSON unless a string; None
    left out), producer and description."""
    for key, value in meta.items():
        if value is None:
            continue
        entry = model.metadata_props.add()
        entry.key = key
        entry.value = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
    model.producer_name = "stereotrav.models.export"
    model.doc_string = f"stereotrav traversability classifier ({classifier})"
    return model.SerializeToString()


def _verify(data: bytes, pipeline: Pipeline, spec_dict: dict[str, Any], X_train: np.ndarray,
            classifier: str, path: Path) -> None:
    """Load ``data`` through the runtime exactly as the robot will and check its decisions and
    labels against the pipeline's on the training features; raises :class:`ExportError`."""
    clf = pipeline[-1]
    runtime = TraversabilityClassifier.from_bytes(data, spec_dict, source=str(path))
    expected = decision_values(pipeline, X_train.astype(np.float64))
    got = runtime.decision_function(X_train).astype(np.float64)
    err = float(np.max(np.abs(got - expected))) if len(expected) else 0.0
    scale = max(1.0, float(np.max(np.abs(expected))) if len(expected) else 1.0)
    if err > DECISION_TOLERANCE * scale:
        hint = ""
        if isinstance(clf, KNeighborsClassifier):
            # Seen on real features (many zeros): onnxruntime ranks neighbours by float32
            # distances, scikit-learn by float64, and equal or near-equal distances come out in
            # a different order, so the k-th neighbour differs.
            n_unique = len(np.unique(X_train, axis=0))
            hint = (f" (k-NN with tied or near-tied neighbour distances, {len(X_train) - n_unique}"
                    f" duplicate training vectors: the two rank them differently)")
        raise ExportError(
            f"exported {classifier} decision values differ from scikit-learn by up to "
            f"{err:.3g}{hint}"
        )
    sk_labels = pipeline.predict(X_train.astype(np.float64))
    graph = runtime.graph_labels(X_train)
    if not np.array_equal(graph, np.array(LABELS, dtype=object)[sk_labels]):
        raise ExportError(f"exported {classifier} labels differ from scikit-learn's predict")
