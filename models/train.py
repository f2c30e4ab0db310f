"""Training and validation of the paper's four traversability classifiers (scikit-learn).

Kostavelis et al. (TAROS 2011) feed the v-disparity features to LIBSVM with C = 100: a
second-order polynomial kernel, a linear kernel and a Gaussian (RBF) kernel with gamma = 0.1,
and check the features with a 5-nearest-neighbour classifier, all scored by leave-one-out
cross-validation on 33 scenes (their Table 1: 91.20 / 87.88 / 81.83 / 74.30 %). This module
builds those four as scikit-learn pipelines (optional feature scaling in front), validates them
with leave-one-out and stratified k-fold, prints the paper's Table 1 beside ours with confusion
matrices, and runs an optional nested grid search over C and gamma reported separately from the
paper's fixed settings.

Labels are integers: 1 = traversable, 0 = non-traversable (index into
:data:`models.runtime.LABELS`). Cross-validated predictions are the decision-function labels
(``decision > 0``), never ``argmax(predict_proba)`` (Platt scaling disagrees with ``predict``).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from sklearn.base import clone
from sklearn.model_selection import (
    GridSearchCV,
    LeaveOneOut,
    StratifiedKFold,
    cross_val_predict,
)
from sklearn.neighbors import KNeighborsClassifier
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import MinMaxScaler, StandardScaler
from sklearn.svm import SVC

from perception.terrain import FeatureSpec

from .errors import TrainingError

__all__ = [
    "CLASSIFIERS",
    "PAPER_TABLE1",
    "CVResult",
    "GridResult",
    "cross_validate",
    "WeightedMinMaxScaler",
    "decision_values",
    "feature_groups",
    "feature_weights",
    "format_grid",
    "format_table1",
    "grid_search",
    "make_classifier",
    "paper_params",
    "validate_all",
]

#: Classifier names in the paper's Table 1 order (best first as we print it).
CLASSIFIERS: tuple[str, ...] = ("poly", "linear", "rbf", "knn")

#: Leave-one-out classification rate (%) in Kostavelis et al. 2011, Table 1 (33 scene pairs).
PAPER_TABLE1: dict[str, float] = {"poly": 91.20, "linear": 87.88, "rbf": 81.83, "knn": 74.30}

DISPLAY_NAMES: dict[str, str] = {
    "poly": "Polynomial SVM (d=2, C=100, g=0.1)",
    "linear": "Linear SVM (C=100)",
    "rbf": "Gaussian SVM (C=100, g=0.1)",
    "knn": "k-NN (k=5)",
}

SCALERS = ("standard", "minmax", "none")


class WeightedMinMaxScaler(MinMaxScaler):
    """Min-max scaling to [0, 1], then feature ``j`` times ``weights[j]``.

    In an RBF kernel every scaled feature counts the same in the distance; a weight above 1
    makes a block of values (e.g. the nearest distances against the rig's mounting) count
    more, so that what it says carries over to scenes unlike the training scenes in the other
    values. It is still an affine map ``x * scale_ + min_``: the ONNX export folds it into
    the same two constants as plain min-max scaling.
    """

    def __init__(self, feature_range: tuple[float, float] = (0, 1), *, copy: bool = True,
                 clip: bool = False, weights: Any = None) -> None:
        super().__init__(feature_range=feature_range, copy=copy, clip=clip)
        self.weights = weights

    def fit(self, X: Any, y: Any = None) -> WeightedMinMaxScaler:
        super().fit(X, y)
        if self.weights is not None:
            w = np.asarray(self.weights, dtype=np.float64)
            if w.shape != self.scale_.shape or not (np.isfinite(w).all() and (w > 0).all()):
                raise TrainingError(f"feature weights must be {self.scale_.shape[0]} positive "
                                    f"values, got shape {w.shape}")
            self.scale_ = self.scale_ * w
            self.min_ = self.min_ * w
        return self


def feature_groups(spec: Any) -> dict[str, tuple[int, int]]:
    """The spec's blocks of values, ``name -> (start, stop)``
    (:meth:`perception.terrain.FeatureSpec.blocks`); ``spec``: a FeatureSpec or its dict."""
    if not hasattr(spec, "blocks"):
        spec = FeatureSpec.from_dict(dict(spec))
    return spec.blocks()


def feature_weights(spec: Any, n_features: int, weights: dict[str, float]) -> np.ndarray | None:
    """Per-feature weights from ``{group: weight}`` (see :func:`feature_groups`); None if empty."""
    if not weights:
        return None
    groups = feature_groups(spec)
    w = np.ones(n_features)
    for name, value in weights.items():
        if name not in groups:
            raise TrainingError(f"no feature group {name!r} in this spec; it has "
                                f"{', '.join(groups) or 'none'}")
        if not (value > 0 and np.isfinite(value)):
            raise TrainingError(f"weight of {name} must be > 0, got {value!r}")
        lo, hi = groups[name]
        w[lo:hi] = float(value)
    return w


def paper_params(name: str) -> dict[str, Any]:
    """The paper's settings for classifier ``name`` as scikit-learn keyword arguments."""
    table: dict[str, dict[str, Any]] = {
        # LIBSVM's polynomial kernel is (gamma <x, y> + coef0)^degree with coef0 = 0 by default.
        "poly": {"kernel": "poly", "degree": 2, "C": 100.0, "gamma": 0.1, "coef0": 0.0},
        "linear": {"kernel": "linear", "C": 100.0},
        "rbf": {"kernel": "rbf", "C": 100.0, "gamma": 0.1},
        "knn": {"n_neighbors": 5},
    }
    if name not in table:
        raise TrainingError(f"unknown classifier {name!r}; choose from {', '.join(CLASSIFIERS)}")
    return dict(table[name])


def make_classifier(name: str, *, scaler: str = "minmax", weights: Any = None,
                    **overrides: Any) -> Pipeline:
    """A scikit-learn pipeline ``scaler -> classifier`` with the paper's settings.

    Parameters
    ----------
    name : {"poly", "linear", "rbf", "knn"}
    scaler : {"minmax", "standard", "none"}
        Feature scaling in front of the classifier. Default ``minmax`` (each feature to [0, 1]
        on the training set), as LIBSVM's guide does and as the paper's gamma = 0.1 presumes.
        Standard scaling blows rarely-nonzero features up to large values; with C = 100 that
        made the linear SVC 10-50x slower to fit and the polynomial SVC markedly worse on the
        sim sets (MODEL_CARD.md).
    weights : array of float, optional
        Per-feature weights after min-max scaling (:class:`WeightedMinMaxScaler`; needs
        ``scaler="minmax"``).
    **overrides
        Replace individual classifier parameters (e.g. ``C=10`` for a grid search point).
    """
    params = paper_params(name)
    params.update(overrides)
    kind = KNeighborsClassifier if name == "knn" else SVC
    foreign = sorted(set(overrides) - set(kind().get_params()))
    if foreign:
        raise TrainingError(f"the {name} classifier takes no {', '.join(foreign)} "
                            f"(its settings: {', '.join(sorted(paper_params(name)))})")
    if name == "knn":
        clf: Any = KNeighborsClassifier(**params)
    else:
        # probability=False: decision values come from the margin (see NOTES on Platt scaling).
        clf = SVC(**params)
    steps: list[tuple[str, Any]] = []
    if weights is not None and scaler != "minmax":
        raise TrainingError("feature weights need the minmax scaler")
    if weights is not None:
        steps.append(("scale", WeightedMinMaxScaler(weights=weights)))
    elif scaler == "standard":
        steps.append(("scale", StandardScaler()))
    elif scaler == "minmax":
        steps.append(("scale", MinMaxScaler()))
    elif scaler != "none":
        raise TrainingError(f"unknown scaler {scaler!r}; choose from {', '.join(SCALERS)}")
    steps.append(("clf", clf))
    return Pipeline(steps)


def decision_values(pipeline: Pipeline, X: np.ndarray) -> np.ndarray:
    """Signed decision values of a fitted pipeline, positive = traversable, shape (N,).

    SVMs: the margin. k-NN: fraction of traversable neighbours minus 0.5 (the ONNX export
    computes the same, so runtime and training agree on what "decision" means).
    """
    clf = pipeline[-1]
    if isinstance(clf, KNeighborsClassifier):
        proba = pipeline.predict_proba(X)
        col = list(clf.classes_).index(1)
        return proba[:, col] - 0.5
    dec = pipeline.decision_function(X)
    if list(clf.classes_) != [0, 1]:
        raise TrainingError(f"expected classes [0, 1], got {list(clf.classes_)}")
    return np.asarray(dec, dtype=np.float64)


def check_training_set(X: np.ndarray, y: np.ndarray, *, min_per_class: int = 2) -> None:
    """Raise :class:`TrainingError` unless ``X`` (N, F) and ``y`` (N,) of 0/1 can be trained on."""
    if X.ndim != 2 or y.ndim != 1 or X.shape[0] != y.shape[0]:
        raise TrainingError(f"need X (N, F) and y (N,), got {X.shape} and {y.shape}")
    if not np.isfinite(X).all():
        raise TrainingError("feature matrix contains NaN or infinity")
    values = set(np.unique(y).tolist())
    if not values <= {0, 1}:
        raise TrainingError(f"labels must be 0 (non-traversable) / 1 (traversable), got {values}")
    counts = np.bincount(y.astype(np.int64), minlength=2)
    if counts.min() < min_per_class:
        raise TrainingError(
            f"need at least {min_per_class} scenes of each class, have {counts[1]} traversable "
            f"and {counts[0]} non-traversable"
        )


@dataclass
class CVResult:
    """Cross-validated accuracy of one classifier.

    Attributes
    ----------
    classifier : str
    scheme : str
        ``"loo"`` or ``"kfold-K"``.
    n : int
        Number of scenes.
    correct : int
    confusion : list of list of int
        2x2, rows = true (non-traversable, traversable), columns = predicted.
    fold_accuracies : list of float
        Per-fold accuracy (k-fold only).
    y_pred : ndarray, shape (N,)
        Held-out prediction for every scene (0/1).
    decision : ndarray, shape (N,)
        Held-out decision value for every scene.
    elapsed_s : float
    params : dict
    """

    classifier: str
    scheme: str
    n: int
    correct: int
    confusion: list[list[int]]
    fold_accuracies: list[float] = field(default_factory=list)
    y_pred: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8), repr=False)
    decision: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    elapsed_s: float = 0.0
    params: dict[str, Any] = field(default_factory=dict)
    scaler: str = "minmax"

    @property
    def accuracy(self) -> float:
        """Fraction correct, 0..1."""
        return self.correct / self.n if self.n else float("nan")

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures (no per-scene arrays)."""
        d = asdict(self)
        d.pop("y_pred")
        d.pop("decision")
        d["accuracy"] = round(self.accuracy, 6)
        d["elapsed_s"] = round(self.elapsed_s, 3)
        if self.fold_accuracies:
            d["fold_accuracies"] = [round(a, 6) for a in self.fold_accuracies]
            d["fold_std"] = round(float(np.std(self.fold_accuracies)), 6)
        return d


def _confusion(y: np.ndarray, y_pred: np.ndarray) -> list[list[int]]:
    m = np.zeros((2, 2), dtype=np.int64)
    np.add.at(m, (y.astype(np.int64), y_pred.astype(np.int64)), 1)
    return m.tolist()


def cross_validate(
    name: str,
    X: np.ndarray,
    y: np.ndarray,
    *,
    scheme: str = "loo",
    folds: int = 10,
    seed: int = 0,
    scaler: str = "minmax",
    n_jobs: int | None = 1,
    weights: Any = None,
    **overrides: Any,
) -> CVResult:
    """Leave-one-out or stratified k-fold accuracy of classifier ``name``.

    Parameters
    ----------
    name : {"poly", "linear", "rbf", "knn"}
    X : ndarray, shape (N, F)
    y : ndarray, shape (N,)
        1 = traversable, 0 = non-traversable.
    scheme : {"loo", "kfold"}
    folds : int
        Number of folds for ``"kfold"`` (shuffled with ``seed``).
    n_jobs : int or None
        Parallel fits (scikit-learn ``n_jobs``).
    """
    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y).astype(np.int64)
    check_training_set(X, y)
    pipe = make_classifier(name, scaler=scaler, weights=weights, **overrides)
    if scheme == "loo":
        cv: Any = LeaveOneOut()
        label = "loo"
    elif scheme == "kfold":
        k = int(min(folds, np.bincount(y).min()))
        if k < 2:
            raise TrainingError("k-fold needs at least 2 scenes per class")
        cv = StratifiedKFold(n_splits=k, shuffle=True, random_state=seed)
        label = f"kfold-{k}"
    else:
        raise TrainingError(f"unknown validation scheme {scheme!r} (loo or kfold)")
    t0 = time.perf_counter()
    if name == "knn":
        proba = cross_val_predict(pipe, X, y, cv=cv, method="predict_proba", n_jobs=n_jobs)
        decision = proba[:, 1] - 0.5
    else:
        decision = cross_val_predict(pipe, X, y, cv=cv, method="decision_function", n_jobs=n_jobs)
    elapsed = time.perf_counter() - t0
    y_pred = (decision > 0).astype(np.int8)
    folds_acc: list[float] = []
    if scheme == "kfold":
        for _, test in cv.split(X, y):
            folds_acc.append(float((y_pred[test] == y[test]).mean()))
    params = paper_params(name)
    params.update(overrides)
    return CVResult(
        classifier=name,
        scheme=label,
        n=len(y),
        correct=int((y_pred == y).sum()),
        confusion=_confusion(y, y_pred),
        fold_accuracies=folds_acc,
        y_pred=y_pred,
        decision=np.asarray(decision, dtype=np.float64),
        elapsed_s=elapsed,
        params=params,
        scaler=scaler,
    )


def validate_all(
    X: np.ndarray,
    y: np.ndarray,
    *,
    schemes: Sequence[str] = ("loo", "kfold"),
    classifiers: Sequence[str] = CLASSIFIERS,
    folds: int = 10,
    seed: int = 0,
    scaler: str = "minmax",
    n_jobs: int | None = 1,
) -> dict[str, dict[str, CVResult]]:
    """:func:`cross_validate` for every classifier and scheme: ``{classifier: {scheme: result}}``."""
    out: dict[str, dict[str, CVResult]] = {}
    for name in classifiers:
        out[name] = {}
        for scheme in schemes:
            out[name][scheme] = cross_validate(
                name, X, y, scheme=scheme, folds=folds, seed=seed, scaler=scaler, n_jobs=n_jobs
            )
    return out


def _cm(c: list[list[int]]) -> str:
    return f"[[{c[0][0]:>3} {c[0][1]:>3}] [{c[1][0]:>3} {c[1][1]:>3}]]"


def format_table1(results: dict[str, dict[str, CVResult]], y: np.ndarray,
                  title: str = "") -> str:
    """The paper's Table 1 with our figures beside it, plus confusion matrices.

    Confusion matrices are ``[[TN FP] [FN TP]]`` with traversable as the positive class:
    FP = a non-traversable scene called traversable (the dangerous error).
    """
    y = np.asarray(y).astype(np.int64)
    n_t = int((y == 1).sum())
    lines = []
    if title:
        lines.append(title)
    lines.append(
        f"Table 1 -- classification rate; paper: 33 indoor pairs (23 T / 10 NT); "
        f"ours: {len(y)} scenes ({n_t} T / {len(y) - n_t} NT)"
    )
    schemes = sorted({s for r in results.values() for s in r}, key=lambda s: s != "loo")
    head = f"{'classifier':<36} {'paper LOO':>9}"
    for s in schemes:
        lab = next(r[s].scheme for r in results.values() if s in r)
        head += f" {('ours ' + lab):>24}"
    head += "   confusion [[TN FP] [FN TP]]"
    lines.append(head)
    lines.append("-" * len(head))
    for name in CLASSIFIERS:
        if name not in results:
            continue
        row = f"{DISPLAY_NAMES[name]:<36} {PAPER_TABLE1[name]:>8.2f}%"
        cm = ""
        for s in schemes:
            r = results[name].get(s)
            if r is None:
                row += f" {'-':>24}"
                continue
            cell = f"{100 * r.accuracy:6.2f}% ({r.correct}/{r.n})"
            if r.fold_accuracies:
                cell = f"{100 * r.accuracy:6.2f}% +-{100 * np.std(r.fold_accuracies):4.1f}"
            row += f" {cell:>24}"
            if not cm:
                cm = _cm(r.confusion)
        lines.append(f"{row}   {cm}")
    if results:
        anyr = next(iter(next(iter(results.values())).values()))
        lines.append(f"(features scaled: {anyr.scaler}; LOO/k-fold labels from decision > 0)")
    return "\n".join(lines)


# -- grid search ------------------------------------------------------------------------------

GRIDS: dict[str, dict[str, list[Any]]] = {
    "poly": {"C": [0.1, 1, 10, 100, 1000], "gamma": [0.001, 0.01, 0.1, 1.0]},
    "linear": {"C": [0.01, 0.1, 1, 10, 100]},
    "rbf": {"C": [0.1, 1, 10, 100, 1000], "gamma": [0.001, 0.01, 0.1, 1.0]},
    "knn": {"n_neighbors": [1, 3, 5, 7, 9, 15]},
}


@dataclass
class GridResult:
    """Nested cross-validated accuracy of a grid-searched classifier.

    ``nested_accuracy`` is honest: each outer fold picks its own parameters on its training part
    only. ``best_params`` are chosen on the whole set (what a retrain would use).
    """

    classifier: str
    nested_accuracy: float
    outer_folds: int
    chosen_per_fold: list[dict[str, Any]]
    best_params: dict[str, Any]
    best_inner_accuracy: float
    elapsed_s: float

    def summary(self) -> dict[str, Any]:
        return asdict(self)


def grid_search(name: str, X: np.ndarray, y: np.ndarray, *, folds: int = 5, seed: int = 0,
                scaler: str = "minmax", n_jobs: int | None = 1) -> GridResult:
    """Nested grid search over C (and gamma / k) for classifier ``name``."""
    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y).astype(np.int64)
    check_training_set(X, y)
    k = int(min(folds, np.bincount(y).min()))
    if k < 2:
        raise TrainingError("grid search needs at least 2 scenes per class")
    grid = {f"clf__{key}": v for key, v in GRIDS[name].items()}
    base = make_classifier(name, scaler=scaler)
    t0 = time.perf_counter()
    outer = StratifiedKFold(n_splits=k, shuffle=True, random_state=seed)
    correct = 0
    chosen: list[dict[str, Any]] = []
    for train, test in outer.split(X, y):
        inner = StratifiedKFold(n_splits=k, shuffle=True, random_state=seed + 1)
        gs = GridSearchCV(clone(base), grid, cv=inner, n_jobs=n_jobs)
        gs.fit(X[train], y[train])
        correct += int((gs.predict(X[test]) == y[test]).sum())
        chosen.append({key.removeprefix("clf__"): v for key, v in gs.best_params_.items()})
    full = GridSearchCV(
        clone(base), grid, cv=StratifiedKFold(n_splits=k, shuffle=True, random_state=seed),
        n_jobs=n_jobs,
    ).fit(X, y)
    return GridResult(
        classifier=name,
        nested_accuracy=correct / len(y),
        outer_folds=k,
        chosen_per_fold=chosen,
        best_params={key.removeprefix("clf__"): v for key, v in full.best_params_.items()},
        best_inner_accuracy=float(full.best_score_),
        elapsed_s=time.perf_counter() - t0,
    )


def format_grid(results: Sequence[GridResult]) -> str:
    """Grid-search table, kept apart from Table 1 (the paper's fixed settings)."""
    lines = ["Grid search (NOT the paper's settings): nested stratified CV, outer accuracy"]
    for r in results:
        lines.append(
            f"  {DISPLAY_NAMES[r.classifier].split(' (')[0]:<16} nested {100 * r.nested_accuracy:6.2f}%"
            f" ({r.outer_folds}x{r.outer_folds}-fold)  best on all data: {r.best_params}"
            f" (inner {100 * r.best_inner_accuracy:.2f}%)"
        )
    return "\n".join(lines)


def fit(name: str, X: np.ndarray, y: np.ndarray, *, scaler: str = "minmax",
        weights: Any = None, **overrides: Any) -> Pipeline:
    """Fit classifier ``name`` on the whole set (``weights``: see :func:`make_classifier`)."""
    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y).astype(np.int64)
    check_training_set(X, y)
    return make_classifier(name, scaler=scaler, weights=weights, **overrides).fit(X, y)
