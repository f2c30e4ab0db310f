"""``stereotrav train`` / ``evaluate`` end to end with the real matcher and terrain pipeline on
small synthetic labelled folders (rendered by tests/models_synth.py)."""

from __future__ import annotations

import json
import re

import numpy as np
import onnx
import pytest

pytest.importorskip("perception.terrain")

from models_synth import make_folder

from robot.cli import main


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    return make_folder(root / "train", 24, seed=11), make_folder(root / "test", 12, seed=12), root


@pytest.fixture(scope="module")
def trained(folders):
    train_dir, _, root = folders
    model = root / "m.onnx"
    report = root / "report.json"
    rc = main(["train", "--data", str(train_dir), "--out", str(model), "--cache", str(root / "c"),
               "--workers", "1", "--no-progress", "--validate", "both", "--folds", "4",
               "--report", str(report)])
    return rc, model, report


def test_train_prints_table1_and_exports(trained, capsys):
    rc, model, report = trained
    assert rc == 0 and model.is_file()
    from perception.terrain import DEFAULT_SPEC

    meta = {p.key: p.value for p in onnx.load(str(model)).metadata_props}
    assert json.loads(meta["feature_spec"]) == json.loads(json.dumps(DEFAULT_SPEC.to_dict()))
    assert json.loads(meta["training_set"])["n"] == 24
    val = json.loads(meta["validation"])
    assert set(val["table1"]) == {"poly", "linear", "rbf", "knn"}
    assert val["chosen"]["loo"]["n"] == 24
    doc = json.loads(report.read_text())
    assert doc["validation"]["poly"]["loo"]["n"] == 24


def test_evaluate_on_another_seed(trained, folders, tmp_path, capsys):
    _, model, _ = trained
    _, test_dir, root = folders
    out = tmp_path / "eval.json"
    rc = main(["evaluate", "--model", str(model), "--data", str(test_dir), "--cache",
               str(root / "c"), "--workers", "1", "--no-progress", "--json", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    m = re.search(r"accuracy on .*: ([\d.]+) % \((\d+)/12\)", text)
    assert m, text
    doc = json.loads(out.read_text())
    assert doc["accuracy"] == pytest.approx(float(m.group(1)) / 100, abs=1e-4)
    # Near box vs no/far box is easy for v-disparity features: a broken pipeline would fail.
    assert doc["accuracy"] >= 0.75
    assert sum(map(sum, doc["confusion"])) == 12
    assert "errors by obstacle distance" in text and "false 'go'" in text
    rows = {r["bin"]: r for r in doc["by_distance"]}
    assert sum(r["n"] for r in rows.values()) == 12


def test_evaluate_with_other_spec_is_refused(trained, folders, tmp_path, capsys):
    from perception.terrain import DEFAULT_SPEC, FeatureSpec

    _, model, _ = trained
    other = FeatureSpec(bins=16)
    spec_file = tmp_path / "spec.json"
    spec_file.write_text(json.dumps(other.to_dict()))
    rc = main(["evaluate", "--model", str(model), "--data", str(folders[1]), "--spec",
               str(spec_file), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2
    assert other.digest() in err and DEFAULT_SPEC.digest() in err


def test_train_on_bad_folder_is_a_clean_error(tmp_path, capsys):
    rc = main(["train", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "m.onnx"),
               "--no-progress"])
    assert rc == 2
    assert "dataset folder not found" in capsys.readouterr().err
    assert not (tmp_path / "m.onnx").exists()


def test_shipped_model_loads_with_its_spec_and_classifies():
    """The shipped models/traversability.onnx: loads with the runtime and gives finite decisions."""
    from pathlib import Path

    from models.runtime import TraversabilityClassifier, read_model_info
    from perception.terrain import FeatureSpec

    path = Path(__file__).resolve().parents[1] / "models" / "traversability.onnx"
    if not path.is_file():
        pytest.skip("models/traversability.onnx not built yet")
    info = read_model_info(path)
    clf = TraversabilityClassifier.load(path, FeatureSpec.from_dict(info.feature_spec))
    assert info.classifier in {"poly", "linear", "rbf", "knn"}
    assert info.metadata["training_set"]["n"] >= 400
    assert np.isfinite(clf.predict(np.zeros(clf.n_features, np.float32)).decision)


def test_threshold_chosen_on_validation_folders_is_stored(folders, tmp_path, capsys):
    from models.dataset import build_features
    from models.runtime import TraversabilityClassifier, read_model_info
    from perception.terrain import DEFAULT_SPEC

    train_dir, test_dir, root = folders
    model = tmp_path / "v.onnx"
    common = ["--data", str(train_dir), "--cache", str(root / "c"), "--workers", "1",
              "--no-progress", "--validate", "none", "--classifier", "rbf"]
    rc = main(["train", *common, "--out", str(model), "--threshold-data", str(test_dir)])
    assert rc != 0 and not model.exists()  # a validation set without a target is refused
    capsys.readouterr()
    rc = main(["train", *common, "--out", str(model), "--false-go-target", "0",
               "--threshold-data", str(test_dir), str(test_dir)])
    text = capsys.readouterr().out
    assert rc == 0 and "24 validation scenes" in text
    op = read_model_info(model).metadata["validation"]["operating_point"]
    assert op["scheme"] == "validation sets" and op["n_blocked"] == 12 and op["false_go_rate"] == 0
    clf = TraversabilityClassifier.load(model, DEFAULT_SPEC)
    assert clf.decision_threshold == pytest.approx(op["threshold"]) and op["threshold"] >= 0
    ds = build_features(test_dir, DEFAULT_SPEC, cache_dir=root / "c", workers=1, progress=False)
    go = clf.predict_labels(ds.X)
    assert not (go & (ds.y == 0)).any()  # target 0 on these scenes: none of them a false go
    dec = clf.decision_function(ds.X)
    assert (dec[ds.y == 0] <= op["threshold"]).all()


def test_train_with_the_missing_floor_rule_and_weights_records_them(folders, capsys):
    """``train --missing-floor-rule 0.5 --weight mount_nearest=2``: the file records both, its
    k-fold threshold is chosen, and where the rule's value is near the decision is capped."""
    from models.rule import RULE_CAP
    from models.runtime import TraversabilityClassifier
    from perception.terrain import DEFAULT_SPEC

    train_dir, _, root = folders
    model = root / "rule.onnx"
    rc = main(["train", "--data", str(train_dir), "--out", str(model), "--cache", str(root / "c"),
               "--workers", "1", "--no-progress", "--validate", "none", "--classifier", "rbf",
               "--folds", "4", "--false-go-target", "0.1", "--missing-floor-rule", "0.5",
               "--weight", "mount_nearest=2"])
    assert rc == 0
    clf = TraversabilityClassifier.load(model, DEFAULT_SPEC)
    meta = clf.info.metadata
    assert meta["rule"]["feature_index"] == 47 and meta["rule"]["min_value"] == pytest.approx(0.5)
    assert meta["feature_weights"] == {"mount_nearest": 2.0}
    x = np.full((2, DEFAULT_SPEC.n_features), 0.5, np.float32)
    x[0, 47] = 0.2  # missing floor at 0.44 m against the mounting: the rule fires
    dec = clf.decision_function(x)
    assert dec[0] <= RULE_CAP + 1e-6 and not clf.predict_labels(x)[0]
    rc = main(["train", "--data", str(train_dir), "--out", str(root / "bad.onnx"),
               "--no-progress", "--cache", str(root / "c"), "--workers", "1",
               "--validate", "none", "--weight", "mount_nearest"])
    assert rc == 2 and "GROUP=W" in capsys.readouterr().err
