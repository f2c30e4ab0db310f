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
        for scaler in ("minmax", "standard"):
            pipe = train.fit(name, Xtr, ytr, scaler=scaler)
            path = export_model(pipe, root / f"{name}-{scaler}.onnx", spec=SPEC, X_train=Xtr,
                                y_train=ytr, classifier=name,
                                validation={"loo": {"accuracy": 0.9}},
                                label_threshold_m=0.5, training_set={"seed": 3})
            out[name, scaler] = (pipe, path)
    return out


@pytest.mark.parametrize("scaler", ["minmax", "standard"])
@pytest.mark.parametrize("name", train.CLASSIFIERS)
def test_held_out_labels_and_decisions_match_sklearn(name, scaler, data, exported):
    _, _, Xte, _ = data
    pipe, path = exported[name, scaler]
    clf = TraversabilityClassifier.load(path, SPEC)
    sk_labels = pipe.predict(Xte.astype(np.float64))
    sk_dec = train.decision_values(pipe, Xte.astype(np.float64))
    # The graph's own label output and the runtime's decision-based label both equal predict.
    assert np.array_equal(clf.graph_labels(Xte), np.array(LABELS, dtype=object)[sk_labels])
    assert np.array_equal(clf.predict_labels(Xte), sk_labels == 1)
    dec = clf.decision_function(Xte).astype(np.float64)
    # Issue: 1e-4 for the SVMs. The float64 SVM graphs reach float32 output rounding.
    tol = 1e-5 if name != "knn" else 1e-6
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
    _, path = exported["poly", "minmax"]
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


def test_weighted_minmax_rbf_exports_with_its_weights(data, tmp_path):
    """Feature weights after min-max scaling fold into the graph's affine step: the runtime
    reproduces scikit-learn, and the weights really change the model (not a no-op)."""
    Xtr, ytr, Xte, _ = data
    w = np.ones(Xtr.shape[1])
    w[:6] = 3.0
    pipe = train.fit("rbf", Xtr, ytr, weights=w, C=10, gamma=0.3)
    plain = train.fit("rbf", Xtr, ytr, C=10, gamma=0.3)
    assert isinstance(pipe[0], train.WeightedMinMaxScaler)
    scaled = pipe[0].transform(Xte.astype(np.float64))
    assert np.allclose(scaled[:, :6], 3.0 * plain[0].transform(Xte.astype(np.float64))[:, :6])
    path = export_model(pipe, tmp_path / "w.onnx", spec=SPEC, X_train=Xtr, y_train=ytr,
                        classifier="rbf", extra={"feature_weights": {"first6": 3.0}})
    clf = TraversabilityClassifier.load(path, SPEC)
    sk_dec = train.decision_values(pipe, Xte.astype(np.float64))
    assert np.max(np.abs(clf.decision_function(Xte) - sk_dec)) < 1e-5
    assert np.max(np.abs(sk_dec - train.decision_values(plain, Xte.astype(np.float64)))) > 1e-2
    assert clf.info.metadata["feature_weights"] == {"first6": 3.0}


def test_missing_floor_rule_caps_the_decision_in_the_graph_as_in_python(data, tmp_path):
    """models.rule: where the rule's column is below its value the decision is capped below 0
    (STOP at any threshold the operating point may choose), elsewhere it is the SVM's; the
    exported graph does the same and records the rule."""
    from models.rule import RULE_CAP, MissingFloorRule

    Xtr, ytr, Xte, _ = data
    inner = train.fit("rbf", Xtr, ytr, C=10, gamma=0.3)
    col = 5
    least = float(np.median(Xte[:, col]))
    model = MissingFloorRule(inner, col, least, distance_m=0.5)
    fired = Xte[:, col] < least
    assert 0 < fired.sum() < len(fired)
    plain = train.decision_values(inner, Xte.astype(np.float64))
    dec = train.decision_values(model, Xte.astype(np.float64))
    assert np.array_equal(dec[~fired], plain[~fired])
    assert (dec[fired] <= RULE_CAP).all() and (model.predict(Xte)[fired] == 0).all()
    # Some scenes the SVM alone calls traversable are stopped by the rule: not a no-op.
    assert (plain[fired] > 0).any()
    path = export_model(model, tmp_path / "rule.onnx", spec=SPEC, X_train=Xtr, y_train=ytr,
                        classifier="rbf", decision_threshold=0.3)
    clf = TraversabilityClassifier.load(path, SPEC)
    assert np.max(np.abs(clf.decision_function(Xte) - dec)) < 1e-5
    assert not clf.predict_labels(Xte)[fired].any()
    assert clf.info.metadata["rule"] == {"kind": "missing_floor_mount", "feature_index": col,
                                         "min_value": least, "distance_m": 0.5, "cap": RULE_CAP}


def test_missing_floor_rule_reads_the_mount_frame_missing_floor_of_the_spec():
    from perception.terrain import GROUND2_SPEC, GROUND3_SPEC

    from models.errors import TrainingError
    from models.rule import missing_floor_column

    # GROUND3: mount_nearest = obstacle 20/100/400 (42-44), missing floor 20/100/400 (45-47).
    assert missing_floor_column(GROUND3_SPEC, 0.5) == (47, pytest.approx(0.5))
    assert missing_floor_column(GROUND3_SPEC, 0.45)[1] == pytest.approx(0.25)
    with pytest.raises(TrainingError, match="mount_pose"):
        missing_floor_column(GROUND2_SPEC, 0.5)
    with pytest.raises(TrainingError, match="nearest range"):
        missing_floor_column(GROUND3_SPEC, 0.7)
