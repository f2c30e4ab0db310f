"""Training and validation: the paper's four classifiers, LOO / k-fold, Table 1, grid search."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.datasets import make_classification

from models import train
from models.errors import TrainingError


@pytest.fixture(scope="module")
def separable():
    X, y = make_classification(80, 12, n_informative=5, class_sep=2.0, flip_y=0.0,
                               random_state=3)
    return ((X + 6.0) * 10).astype(np.float32), y


def test_paper_settings():
    poly = train.make_classifier("poly")[-1]
    assert (poly.kernel, poly.degree, poly.C, poly.gamma, poly.coef0) == ("poly", 2, 100.0, 0.1, 0.0)
    assert train.make_classifier("linear")[-1].kernel == "linear"
    rbf = train.make_classifier("rbf")[-1]
    assert (rbf.kernel, rbf.C, rbf.gamma) == ("rbf", 100.0, 0.1)
    assert train.make_classifier("knn")[-1].n_neighbors == 5
    assert [n for n, _ in train.make_classifier("poly", scaler="none").steps] == ["clf"]
    with pytest.raises(TrainingError):
        train.make_classifier("tree")
    with pytest.raises(TrainingError):
        train.make_classifier("poly", scaler="log")


@pytest.mark.parametrize("name", ["poly", "knn"])
def test_loo_equals_a_hand_written_leave_one_out(name, separable):
    X, y = separable
    X, y = X[:40], y[:40]
    r = train.cross_validate(name, X, y, scheme="loo")
    manual = []
    for i in range(len(y)):
        keep = np.arange(len(y)) != i
        pipe = train.make_classifier(name).fit(X[keep].astype(np.float64), y[keep])
        manual.append(train.decision_values(pipe, X[i:i + 1].astype(np.float64))[0])
    manual = np.array(manual)
    assert np.allclose(r.decision, manual, atol=1e-8)
    assert r.correct == int(((manual > 0) == (y == 1)).sum())
    assert r.n == 40 and r.scheme == "loo"
    assert sum(map(sum, r.confusion)) == 40 and r.confusion[0][0] + r.confusion[1][1] == r.correct


def test_separable_is_learned_and_shuffled_labels_are_not(separable):
    X, y = separable
    good = train.cross_validate("poly", X, y, scheme="kfold", folds=5)
    assert good.accuracy > 0.85
    assert len(good.fold_accuracies) == 5 and good.scheme == "kfold-5"
    y_shuffled = np.random.default_rng(0).permutation(y)
    bad = train.cross_validate("poly", X, y_shuffled, scheme="kfold", folds=5)
    assert bad.accuracy < 0.75


def test_table1_shows_paper_figures_beside_ours(separable):
    X, y = separable
    res = train.validate_all(X, y, schemes=("loo", "kfold"), folds=5)
    text = train.format_table1(res, y)
    for name, fig in train.PAPER_TABLE1.items():
        line = next(l for l in text.splitlines() if l.startswith(train.DISPLAY_NAMES[name]))
        assert f"{fig:.2f}%" in line
        assert f"{100 * res[name]['loo'].accuracy:6.2f}%" in line
        assert f"({res[name]['loo'].correct}/80)" in line
    assert "kfold-5" in text and "[[TN FP] [FN TP]]" in text
    s = res["poly"]["loo"].summary()
    assert s["accuracy"] == pytest.approx(res["poly"]["loo"].accuracy, abs=1e-6)
    assert "y_pred" not in s


def test_training_set_checks():
    X = np.zeros((10, 3), np.float32)
    with pytest.raises(TrainingError, match="each class"):
        train.cross_validate("poly", X, np.ones(10, int))
    with pytest.raises(TrainingError, match="0 .*1"):
        train.fit("poly", X, np.arange(10) % 3)
    with pytest.raises(TrainingError, match="NaN"):
        bad = X.copy()
        bad[0, 0] = np.nan
        train.fit("poly", bad, np.arange(10) % 2)
    with pytest.raises(TrainingError, match="scheme"):
        train.cross_validate("poly", X + np.arange(10)[:, None], np.arange(10) % 2, scheme="boot")


def test_grid_search_is_nested_and_in_grid(separable):
    X, y = separable
    g = train.grid_search("rbf", X, y, folds=3)
    assert g.outer_folds == 3 and len(g.chosen_per_fold) == 3
    assert g.best_params["C"] in train.GRIDS["rbf"]["C"]
    assert g.best_params["gamma"] in train.GRIDS["rbf"]["gamma"]
    assert 0.5 < g.nested_accuracy <= 1.0
    assert "NOT the paper's settings" in train.format_grid([g])


def test_a_setting_the_classifier_does_not_take_is_a_training_error() -> None:
    # `stereotrav train --classifier knn --C 10` ended in a TypeError traceback from scikit-learn
    with pytest.raises(TrainingError, match="knn classifier takes no C"):
        train.make_classifier("knn", C=10.0)
    assert train.make_classifier("knn", n_neighbors=3)[-1].n_neighbors == 3  # its own settings go through
    assert train.make_classifier("rbf", C=10.0, gamma=1.0)[-1].C == 10.0


def test_feature_groups_follow_the_ground_spec_layout() -> None:
    from perception.terrain import GROUND2_SPEC, GROUND3_SPEC, PAPER_SPEC

    g3 = train.feature_groups(GROUND3_SPEC)
    assert g3 == {"bins": (0, 33), "pose": (33, 36), "nearest": (36, 42),
                  "mount_nearest": (42, 48), "blind": (48, 52)}
    assert max(hi for _, hi in g3.values()) == GROUND3_SPEC.n_features
    assert "mount_nearest" not in train.feature_groups(GROUND2_SPEC)
    assert max(hi for _, hi in train.feature_groups(GROUND2_SPEC).values()) == GROUND2_SPEC.n_features
    assert train.feature_groups(PAPER_SPEC) == {}
    w = train.feature_weights(GROUND3_SPEC, 52, {"mount_nearest": 3.0})
    assert w is not None and (w[42:48] == 3).all() and (np.delete(w, range(42, 48)) == 1).all()
    assert train.feature_weights(GROUND3_SPEC, 52, {}) is None
    with pytest.raises(TrainingError, match="no feature group"):
        train.feature_weights(GROUND2_SPEC, 46, {"mount_nearest": 3.0})
    with pytest.raises(TrainingError, match="minmax"):
        train.make_classifier("rbf", scaler="standard", weights=w)
