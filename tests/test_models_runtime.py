"""The robot-side runtime: spec checks, bad files, bad features, no scikit-learn or pickle."""

from __future__ import annotations

import ast
import json
import pickle
import subprocess
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pytest
from sklearn.datasets import make_classification

from models import train
from models.errors import (
    FeatureError,
    ModelError,
    ModelFileError,
    ModelNotFound,
    ModelSpecMismatch,
)
from models.export import export_model
from models.runtime import Prediction, TraversabilityClassifier, read_model_info

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Spec:
    """FeatureSpec look-alike (to_dict / from_dict / digest / describe), so these tests do not
    depend on perception.terrain's exact fields."""

    form: str = "binned"
    bins: int = 16
    tolerance_px: float = 2.0
    disparity_range: int = 64

    def to_dict(self):
        return asdict(self)

    @classmethod
    def from_dict(cls, d):
        return cls(**d)

    def digest(self):
        return f"{self.form}{self.bins}t{self.tolerance_px:g}r{self.disparity_range}"

    def describe(self):
        return f"{self.form} x{self.bins}"


SPEC = Spec()


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    X, y = make_classification(120, 16, n_informative=6, random_state=1)
    X = np.abs(X).astype(np.float32)
    pipe = train.fit("poly", X, y)
    path = tmp_path_factory.mktemp("rt") / "poly.onnx"
    export_model(pipe, path, spec=SPEC, X_train=X, y_train=y, classifier="poly")
    return path


def test_load_and_predict(model_path):
    clf = TraversabilityClassifier.load(model_path, SPEC)
    p = clf.predict(np.zeros(16, np.float32))
    assert isinstance(p, Prediction)
    assert p.label in ("traversable", "non-traversable")
    assert p.traversable == (p.label == "traversable") == (p.decision > 0)
    assert clf.n_features == 16 and clf.info.classifier == "poly"
    # A dict spec (FeatureSpec.to_dict()) is accepted as well.
    TraversabilityClassifier.load(model_path, SPEC.to_dict())


def test_spec_mismatch_names_both_specs(model_path):
    other = Spec(bins=32, tolerance_px=3.0)
    with pytest.raises(ModelSpecMismatch) as exc:
        TraversabilityClassifier.load(model_path, other)
    msg = str(exc.value)
    assert SPEC.digest() in msg and other.digest() in msg
    assert "binned x16" in msg and "binned x32" in msg
    assert "bins: model 16 != configured 32" in msg
    assert "tolerance_px: model 2.0 != configured 3.0" in msg
    assert exc.value.model_spec["bins"] == 16 and exc.value.expected_spec["bins"] == 32
    assert isinstance(exc.value, ModelError)


def test_missing_key_in_spec_is_a_mismatch(model_path):
    d = SPEC.to_dict()
    d.pop("tolerance_px")
    with pytest.raises(ModelSpecMismatch, match="tolerance_px: model 2.0 != configured '<absent>'"):
        TraversabilityClassifier.load(model_path, d)


@dataclass(frozen=True)
class NewerSpec(Spec):
    """The spec class after gaining a field whose default is the old behaviour."""

    corridor_m: float | None = None


def test_field_added_later_with_default_still_matches(model_path):
    TraversabilityClassifier.load(model_path, NewerSpec())
    with pytest.raises(ModelSpecMismatch, match="corridor_m"):
        TraversabilityClassifier.load(model_path, NewerSpec(corridor_m=0.25))


def test_missing_file(tmp_path):
    with pytest.raises(ModelNotFound):
        TraversabilityClassifier.load(tmp_path / "nope.onnx", SPEC)


@pytest.mark.parametrize("content", [
    b"",
    b"\x89PNG\r\n\x1a\n" + bytes(200),
    pickle.dumps({"model": [1, 2, 3]}),
    b"not an onnx model at all, just text\n" * 10,
])
def test_non_onnx_file_is_a_clear_error(tmp_path, content):
    p = tmp_path / "bad.onnx"
    p.write_bytes(content)
    with pytest.raises(ModelFileError) as exc:
        TraversabilityClassifier.load(p, SPEC)
    assert str(p) in str(exc.value) or "empty" in str(exc.value)


def test_truncated_model_is_a_clear_error(model_path, tmp_path):
    data = model_path.read_bytes()
    p = tmp_path / "cut.onnx"
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match="not a loadable ONNX model"):
        TraversabilityClassifier.load(p, SPEC)


def test_onnx_without_our_metadata_is_refused(tmp_path):
    from skl2onnx import to_onnx
    from sklearn.neighbors import KNeighborsClassifier

    X, y = make_classification(40, 4, random_state=0)
    knn = KNeighborsClassifier(3).fit(X.astype(np.float32), y)
    p = tmp_path / "plain.onnx"
    p.write_bytes(to_onnx(knn, X[:1].astype(np.float32),
                          options={id(knn): {"zipmap": False}}).SerializeToString())
    with pytest.raises(ModelFileError, match="not a stereotrav traversability model"):
        TraversabilityClassifier.load(p, SPEC)


def test_newer_format_version_is_refused(model_path, tmp_path):
    import onnx

    m = onnx.load(str(model_path))
    for prop in m.metadata_props:
        if prop.key == "stereotrav.format_version":
            prop.value = "99"
    p = tmp_path / "future.onnx"
    onnx.save(m, str(p))
    with pytest.raises(ModelFileError, match="newer"):
        TraversabilityClassifier.load(p, SPEC)


@pytest.mark.parametrize("bad", [
    np.zeros(15, np.float32),
    np.zeros((2, 16), np.float32),
    np.array([np.nan] + [0.0] * 15),
    np.array([np.inf] * 16),
    np.array(["a"] * 16),
])
def test_bad_features_raise_feature_error(model_path, bad):
    clf = TraversabilityClassifier.load(model_path, SPEC)
    with pytest.raises(FeatureError):
        clf.predict(bad)


def test_read_model_info_without_spec(model_path):
    info = read_model_info(model_path)
    assert info.feature_spec == SPEC.to_dict()
    assert info.n_features == 16 and info.positive_label == "traversable"
    assert info.decision_threshold == 0.0 and info.feature_spec_digest == SPEC.digest()


def test_runtime_source_imports_no_training_stack():
    """Static check: runtime.py and errors.py import nothing from sklearn/skl2onnx/pickle."""
    banned = {"sklearn", "skl2onnx", "joblib", "pickle", "cloudpickle", "dill", "onnx", "scipy"}
    for name in ("runtime.py", "errors.py", "__init__.py"):
        tree = ast.parse((REPO / "models" / name).read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                mods = [node.module or ""]
            else:
                continue
            for m in mods:
                assert m.split(".")[0] not in banned, f"{name} imports {m}"


def test_runtime_in_fresh_interpreter_loads_no_sklearn_and_unpickles_nothing(model_path):
    """Import the runtime in a subprocess, load and run the model, then inspect sys.modules and
    the interpreter's pickle audit events (numpy itself imports the pickle *module*, so the
    check is that nothing is ever unpickled, with pickle's entry points booby-trapped)."""
    code = r"""
import json, sys
events = []
sys.addaudithook(lambda ev, args: events.append(ev) if ev.startswith("pickle.") else None)
import pickle
def _refuse(*a, **k):
    raise AssertionError("pickle used at run time")
pickle.load = pickle.loads = _refuse
import numpy as np
from models.runtime import TraversabilityClassifier
clf = TraversabilityClassifier.load(sys.argv[1], json.loads(sys.argv[2]))
p = clf.predict(np.ones(clf.n_features, np.float32))
banned = ("sklearn", "skl2onnx", "joblib", "onnx", "scipy", "cloudpickle", "dill", "models.train",
          "models.export", "models.dataset")
loaded = sorted(m for m in sys.modules if m in banned or m.split(".")[0] in banned[:7])
print(json.dumps({"loaded": loaded, "events": events, "label": p.label,
                  "onnxruntime": "onnxruntime" in sys.modules}))
"""
    env = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", code, str(model_path), json.dumps(SPEC.to_dict())],
                         capture_output=True, text=True, env=env, timeout=120, check=True)
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    assert doc["loaded"] == []
    assert doc["events"] == []
    assert doc["onnxruntime"] is True
    assert doc["label"] in ("traversable", "non-traversable")
