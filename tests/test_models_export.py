"""ONNX export parity: exported graphs reproduce scikit-learn on held-out features."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest
from sklearn.datasets import make_classification

from models import train
from models.errors import ExportError
from models.export import export_model, to_onnx, training_digest
from models.runtime import LABELS, TraversabilityClassifier

SPEC = {"form": "binned", "bins": 24, "tolerance_px": 2.0, "disparity_range": 64,
        "min_disparity": 0, "normalise": True}


@pytest.fixture(scope="module")
def data():
    # Count-like non-negative features, like v-disparity off-line sums; 300 train / 300 held out.
    X, y = make_classification(600, 24, n_informative=10, n_redundant=4, flip_y=0.03,
                               class_sep=0.8, random_state=7)
    X = (np.abs(X) * 37.0).astype(np.float32)
    return X[:300], y[:300], X[300:], y[300:]


@pytest.fixture(scope="module")
def exported(data, tmp_path_factory):
    Xtr, ytr, _, _ = data
    out = {}
    root = tmp_path_factory.mktemp("onnx")
    for name in train.CLASSIFIERS:
        pipe = train.fit(name, Xtr, ytr)
        path = export_model(pipe, root / f"{name}.onnx", spec=SPEC, X_train=Xtr, y_train=ytr,
                            classifier=name, validation={"loo": {"accuracy": 0.9}},
                            label_threshold_m=0.5, training_set={"seed": 3})
        out[name] = (pipe, path)
    return out


@pytest.mark.parametrize("name", train.CLASSIFIERS)
def test_held_out_labels_and_decisions_match_sklearn(name, data, exported):
    _, _, Xte, _ = data
    pipe, path = exported[name]
    clf = TraversabilityClassifier.load(path, SPEC)
    sk_labels = pipe.predict(Xte.astype(np.float64))
    sk_dec = train.decision_values(pipe, Xte.astype(np.float64))
    # The graph's own label output and the runtime's decision-based label both equal predict.
    assert np.array_equal(clf.graph_labels(Xte), np.array(LABELS, dtype=object)[sk_labels])
    assert np.array_equal(clf.predict_labels(Xte), sk_labels == 1)
    dec = clf.decision_function(Xte).astype(np.float64)
    tol = 1e-4 if name != "knn" else 1e-6
    assert np.max(np.abs(dec - sk_dec)) < tol
    # Not trivially constant: both classes are predicted on the held-out set.
    assert 0 < sk_labels.sum() < len(sk_labels)
    one = clf.predict(Xte[3])
    assert one.label == LABELS[sk_labels[3]] and one.traversable == bool(sk_labels[3])
    assert one.decision == pytest.approx(sk_dec[3], abs=tol)


def test_metadata_records_spec_labels_threshold_digest_versions(data, exported):
    import skl2onnx
    import sklearn

    Xtr, ytr, _, _ = data
    _, path = exported["poly"]
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert json.loads(meta["feature_spec"]) == SPEC
    assert json.loads(meta["labels"]) == ["non-traversable", "traversable"]
    assert float(meta["decision_threshold"]) == 0.0
    assert json.loads(meta["label_threshold_m"]) == 0.5
    assert meta["training_set_digest"] == training_digest(Xtr, ytr, SPEC)
    assert meta["sklearn_version"] == sklearn.__version__
    assert meta["skl2onnx_version"] == skl2onnx.__version__
    assert json.loads(meta["validation"]) == {"loo": {"accuracy": 0.9}}
    ts = json.loads(meta["training_set"])
    assert ts["n"] == 300 and ts["seed"] == 3 and ts["n_traversable"] == int(ytr.sum())
    params = json.loads(meta["classifier_params"])
    assert params["kernel"] == "poly" and params["degree"] == 2 and params["C"] == 100.0
    assert params["gamma"] == 0.1
    assert path.stat().st_size < 200_000


def test_training_digest_changes_with_one_label(data):
    Xtr, ytr, _, _ = data
    y2 = ytr.copy()
    y2[0] = 1 - y2[0]
    assert training_digest(Xtr, ytr, SPEC) != training_digest(Xtr, y2, SPEC)
    assert training_digest(Xtr, ytr, SPEC) != training_digest(Xtr, ytr, {**SPEC, "bins": 25})


@pytest.mark.filterwarnings("ignore:Attribute `prob:FutureWarning")
def test_linear_svc_dual_form_would_lose_precision(data):
    """Why export.py converts the linear SVC in primal form: the dual (support-vector) form
    evaluated in float32 misses scikit-learn's decision values by far more than 1e-4."""
    import onnxruntime as ort
    from skl2onnx import convert_sklearn
    from skl2onnx.common.data_types import FloatTensorType

    Xtr, ytr, Xte, _ = data
    pipe = train.fit("linear", Xtr, ytr)
    svc = pipe[-1]
    dual = convert_sklearn(pipe, initial_types=[("x", FloatTensorType([None, Xtr.shape[1]]))],
                           options={id(svc): {"zipmap": False}}, target_opset={"": 17, "ai.onnx.ml": 3})
    sess = ort.InferenceSession(dual.SerializeToString(), providers=["CPUExecutionProvider"])
    prob = sess.run(None, {"x": Xte})[1]
    sk = pipe.decision_function(Xte.astype(np.float64))
    dual_err = min(np.max(np.abs(s * prob[:, c] - sk)) for c in (0, 1) for s in (1, -1))
    primal = to_onnx(pipe, Xtr)
    sess2 = ort.InferenceSession(primal.SerializeToString(), providers=["CPUExecutionProvider"])
    primal_err = np.max(np.abs(sess2.run(["decision"], {"features": Xte})[0] - sk))
    assert primal_err < 1e-4 < dual_err


def test_export_refuses_pipeline_with_other_classes(data, tmp_path):
    Xtr, ytr, _, _ = data
    pipe = train.make_classifier("poly").fit(Xtr, ytr + 1)  # classes 1, 2
    with pytest.raises(ExportError, match="classes"):
        export_model(pipe, tmp_path / "m.onnx", spec=SPEC, X_train=Xtr, y_train=ytr,
                     classifier="poly")
    assert not (tmp_path / "m.onnx").exists()


def test_decision_threshold_is_applied_by_runtime(data, tmp_path):
    Xtr, ytr, Xte, _ = data
    pipe = train.fit("rbf", Xtr, ytr)
    dec = train.decision_values(pipe, Xte)
    thr = float(np.quantile(dec, 0.75))  # a cautious robot: only clearly free scenes are "go"
    path = export_model(pipe, tmp_path / "m.onnx", spec=SPEC, X_train=Xtr, y_train=ytr,
                        classifier="rbf", decision_threshold=thr)
    clf = TraversabilityClassifier.load(path, SPEC)
    got = clf.predict_labels(Xte)
    assert np.array_equal(got, dec > thr)
    assert got.sum() < (pipe.predict(Xte) == 1).sum()
