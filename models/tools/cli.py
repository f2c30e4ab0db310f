"""``stereotrav train`` and ``stereotrav evaluate``: the classifier's command-line front end.

``train`` computes features for a labelled folder (cached), prints the paper's Table 1 for all
four classifiers beside ours (leave-one-out and stratified k-fold, confusion matrices, the
misclassified scenes), optionally a nested grid search, then fits the chosen classifier on the
whole folder and exports it to ONNX with its metadata. ``evaluate`` runs an exported model with
the runtime (onnxruntime) over another labelled folder: accuracy, confusion matrix, error rate
by obstacle distance around the labelling threshold and by scene attributes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ModelError
from ..runtime import SPEC_NAMES, load_spec


def _add_feature_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("features")
    g.add_argument("--data", required=True, type=Path, nargs="+",
                   help="labelled folder(s): labels.csv, calibration.json, "
                        "scenes/<id>_left|right.png; several are combined")
    g.add_argument("--limit", type=int, default=None,
                   help="use only the first N scenes (e.g. Table 1 on the paper's scale)")
    g.add_argument("--workers", type=int, default=None,
                   help="feature worker processes (default: CPU count, at most 4)")
    g.add_argument("--cache", type=Path, default=None,
                   help="feature cache root (default $STEREOTRAV_CACHE or ~/.cache/stereotrav)")
    g.add_argument("--no-cache", action="store_true", help="recompute features, write no cache")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")


def _features(args: argparse.Namespace, spec: Any, stereo_params: dict[str, Any] | None = None):
    from ..dataset import build_features, concat_datasets, subset

    ds = concat_datasets([build_features(
        d, spec, stereo_params=stereo_params, cache_dir=args.cache,
        use_cache=not args.no_cache, workers=args.workers, progress=not args.no_progress,
    ) for d in args.data])
    if args.limit:
        ds = subset(ds, int(args.limit))
    n_t = int((ds.y == 1).sum())
    print(
        f"features: {len(ds)} scenes ({n_t} traversable, {len(ds) - n_t} non-traversable) x "
        f"{ds.X.shape[1]} features from {ds.root}; {ds.cache_hits} cached, {ds.computed} computed "
        f"in {ds.elapsed_s:.1f} s"
    )
    return ds


def _analysis(ds: Any, pred: np.ndarray, decision: np.ndarray, threshold_m: float) -> list[str]:
    from .. import report

    out = [report.format_rows(
        f"errors by obstacle distance (label threshold {threshold_m:.2f} m)",
        report.by_distance(ds.distance_m, ds.y, pred, threshold_m),
    )]
    for col in ("obstacle_kind", "ground_kind", "texture"):
        if col in ds.columns and len(set(ds.columns[col])) > 1:
            out.append(report.format_rows(f"errors by {col}",
                                          report.by_column(ds.columns[col], ds.y, pred)))
    wrong = report.misclassified(ds.scene_ids, ds.y, pred, decision, ds.distance_m, ds.columns)
    out.append("misclassified scenes (nearest the boundary first):" if wrong
               else "misclassified scenes: none")
    out.extend(wrong)
    return out


def _weights(args: argparse.Namespace) -> dict[str, float]:
    """``--weight GROUP=W`` as ``{group: w}`` (later ones win)."""
    out: dict[str, float] = {}
    for item in getattr(args, "weight", None) or ():
        name, sep, value = item.partition("=")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise ModelError(f"--weight takes GROUP=W (e.g. mount_nearest=3), got {item!r}")
    return out


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The exported classifier's settings that differ from the paper's (``--C``, ``--gamma``)."""
    out: dict[str, Any] = {}
    if getattr(args, "C", None) is not None:
        out["C"] = float(args.C)
    if getattr(args, "gamma", None) is not None:
        out["gamma"] = float(args.gamma)
    return out


def _cmd_train(args: argparse.Namespace) -> int:
    from .. import train
    from ..export import export_model

    spec = load_spec(args.spec)
    ds = _features(args, spec)
    train.check_training_set(ds.X, ds.y)
    threshold_m = ds.threshold_m if ds.threshold_m is not None else 0.5
    schemes = {"auto": ("loo", "kfold") if len(ds) <= 2000 else ("kfold",),
               "both": ("loo", "kfold"), "loo": ("loo",), "kfold": ("kfold",),
               "none": ()}[args.validate]
    report_doc: dict[str, Any] = {"dataset": ds.provenance(), "spec": ds.spec}
    validation = _validate(args, ds, schemes, threshold_m, report_doc) if schemes else {}
    if args.grid:
        _grid_search(args, ds, validation, report_doc)
    threshold = args.decision_threshold
    if args.threshold_data and args.false_go_target is None:
        raise ModelError("--threshold-data needs --false-go-target")
    if args.false_go_target is not None and not args.threshold_data:
        threshold = _operating_point(args, ds, validation)
    pipe = train.fit(args.classifier, ds.X, ds.y, scaler=args.scaler,
                     weights=train.feature_weights(spec, ds.X.shape[1], _weights(args)),
                     **_overrides(args))
    if args.missing_floor_rule is not None:
        from ..rule import MissingFloorRule, missing_floor_column

        pipe = MissingFloorRule(pipe, *missing_floor_column(spec, args.missing_floor_rule),
                                distance_m=args.missing_floor_rule)
    if args.threshold_data:
        threshold = _validation_operating_point(args, spec, pipe, validation)
    out = export_model(
        pipe, args.out, spec=spec, X_train=ds.X, y_train=ds.y, classifier=args.classifier,
        validation=validation, decision_threshold=threshold,
        label_threshold_m=threshold_m, stereo_params=_stereo_params(spec),
        training_set=ds.provenance(),
        extra={"feature_weights": _weights(args)} if _weights(args) else None,
    )
    print(f"\nwrote {out} ({out.stat().st_size} bytes): {args.classifier}, "
          f"trained on all {len(ds)} scenes, checked against scikit-learn")
    if args.report:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(report_doc, indent=2, default=str) + "\n")
        print(f"wrote {args.report}")
    return 0


def _validate(args: argparse.Namespace, ds: Any, schemes: tuple[str, ...], threshold_m: float,
              report_doc: dict[str, Any]) -> dict[str, Any]:
    """Table 1 for the four classifiers and the chosen one's held-out errors, printed; returns
    the validation figures the model records (the report gets every classifier's)."""
    from .. import train

    results = train.validate_all(ds.X, ds.y, schemes=schemes, folds=args.folds,
                                 seed=args.seed, scaler=args.scaler, n_jobs=args.jobs)
    # Table 1 keeps the paper's settings (unweighted); the held-out figures below are the
    # paper's classifier too, --C/--gamma/--weight apply to the exported model.
    print()
    print(train.format_table1(results, ds.y, title=f"validation on {ds.root}"))
    chosen = results[args.classifier]
    first = chosen[schemes[0]]
    print(f"\n{args.classifier} {first.scheme}: held-out predictions")
    print("\n".join(_analysis(ds, first.y_pred, first.decision, threshold_m)))
    validation = {
        "dataset": ds.provenance(),
        "scaler": args.scaler,
        "chosen": {s: r.summary() for s, r in chosen.items()},
        "table1": {name: {r.scheme: round(100 * r.accuracy, 2) for r in res.values()}
                   for name, res in results.items()},
        "paper_table1": train.PAPER_TABLE1,
    }
    report_doc["validation"] = {n: {s: r.summary() for s, r in res.items()}
                                for n, res in results.items()}
    report_doc["misclassified"] = {
        n: [ds.scene_ids[i] for i in np.flatnonzero(res[schemes[0]].y_pred != ds.y)]
        for n, res in results.items()
    }
    return validation


def _grid_search(args: argparse.Namespace, ds: Any, validation: dict[str, Any],
                 report_doc: dict[str, Any]) -> None:
    """The nested grid search of every classifier, printed and added to both records."""
    from .. import train

    grid = [train.grid_search(n, ds.X, ds.y, seed=args.seed, scaler=args.scaler,
                              n_jobs=args.jobs) for n in train.CLASSIFIERS]
    print()
    print(train.format_grid(grid))
    validation["grid_search"] = {g.classifier: {"nested_accuracy": round(g.nested_accuracy, 4),
                                                "best_params": g.best_params} for g in grid}
    report_doc["grid_search"] = [g.summary() for g in grid]


def _operating_point(args: argparse.Namespace, ds: Any, validation: dict[str, Any]) -> float:
    """The decision threshold for ``--false-go-target`` on k-fold held-out decisions (printed,
    recorded in ``validation``, DET curve with ``--det-plot``)."""
    from .. import operating, train

    held = train.cross_validate(args.classifier, ds.X, ds.y, scheme="kfold",
                                folds=args.folds, seed=args.seed, scaler=args.scaler,
                                n_jobs=args.jobs,
                                weights=train.feature_weights(ds.spec, ds.X.shape[1], _weights(args)),
                                **_overrides(args))
    if args.missing_floor_rule is not None:  # the rule is a function of X: cap as the model will
        from ..rule import RULE_CAP, missing_floor_column

        col, least = missing_floor_column(ds.spec, args.missing_floor_rule)
        held.decision = np.where(ds.X[:, col] < least, np.minimum(held.decision, RULE_CAP),
                                 held.decision)
    op = operating.choose_threshold(held.decision, ds.y, args.false_go_target)
    fg0, fs0 = operating.rates(held.decision, ds.y, 0.0)
    print(f"\noperating point ({held.scheme} held-out decisions of {args.classifier}): "
          f"false-go target {100 * op.target:.1f} % -> threshold {op.threshold:+.3f}: "
          f"false go {100 * op.false_go_rate:.2f} %, false stop {100 * op.false_stop_rate:.2f} % "
          f"(at 0: false go {100 * fg0:.2f} %, false stop {100 * fs0:.2f} %)")
    validation["operating_point"] = {**op.to_dict(), "scheme": held.scheme}
    if args.det_plot:
        operating.plot_det(held.decision, ds.y, op, args.det_plot,
                           title=f"{args.classifier} on {Path(ds.root).name} ({held.scheme})")
        print(f"wrote {args.det_plot}")
    return op.threshold


def _validation_operating_point(args: argparse.Namespace, spec: Any, pipe: Any,
                                validation: dict[str, Any]) -> float:
    """The decision threshold for ``--false-go-target`` on the fitted model's decisions over
    the ``--threshold-data`` folders (validation sets, not the training set; printed, recorded
    in ``validation``, DET curve with ``--det-plot``)."""
    from .. import operating, train
    from ..dataset import concat_datasets

    parts = [_features_of(args, d, spec) for d in args.threshold_data]
    val = concat_datasets(parts) if len(parts) > 1 else parts[0]
    dec = train.decision_values(pipe, val.X)
    op = operating.choose_threshold(dec, val.y, args.false_go_target)
    fg0, fs0 = operating.rates(dec, val.y, 0.0)
    names = ", ".join(Path(p.root).name for p in parts)
    print(f"\noperating point (the fitted {args.classifier} on {len(val)} validation scenes: "
          f"{names}): false-go target {100 * op.target:.1f} % -> threshold {op.threshold:+.3f}: "
          f"false go {100 * op.false_go_rate:.2f} %, false stop {100 * op.false_stop_rate:.2f} % "
          f"(at 0: false go {100 * fg0:.2f} %, false stop {100 * fs0:.2f} %)")
    validation["operating_point"] = {**op.to_dict(), "scheme": "validation sets",
                                     "validation_sets": [p.provenance() for p in parts]}
    if args.det_plot:
        operating.plot_det(dec, val.y, op, args.det_plot,
                           title=f"{args.classifier}: validation seeds ({len(val)} scenes)",
                           label="decisions on the validation seeds")
        print(f"wrote {args.det_plot}")
    return op.threshold


def _features_of(args: argparse.Namespace, data: Path, spec: Any) -> Any:
    from ..dataset import build_features

    return build_features(data, spec, cache_dir=args.cache, use_cache=not args.no_cache,
                          workers=args.workers, progress=not args.no_progress)


def _stereo_params(spec: Any) -> dict[str, Any] | None:
    """The matcher settings the features were computed with (informational; None if unknown)."""
    try:
        from ..dataset import PipelineExtractor

        ext = PipelineExtractor(spec, None, None)
        return {k: getattr(ext.stereo_params, k) for k in sorted(vars(ext.stereo_params))}
    except Exception:  # noqa: BLE001 - informational only
        return None


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from .. import report
    from ..runtime import TraversabilityClassifier, read_model_info

    info = read_model_info(args.model)
    if args.spec is not None:
        spec: Any = load_spec(args.spec)
    else:
        from perception.terrain import FeatureSpec

        spec = FeatureSpec.from_dict(info.feature_spec)
    clf = TraversabilityClassifier.load(args.model, spec)
    stereo = info.metadata.get("stereo_params")
    ds = _features(args, spec, stereo if isinstance(stereo, dict) else None)
    decision = clf.decision_function(ds.X)
    threshold = clf.decision_threshold if args.decision_threshold is None else args.decision_threshold
    pred = (decision > threshold).astype(np.int64)
    acc = float((pred == ds.y).mean())
    threshold_m = ds.threshold_m if ds.threshold_m is not None else (
        info.metadata.get("label_threshold_m") or 0.5)
    print(f"\nmodel {args.model}: {info.classifier}, trained on "
          f"{info.metadata.get('training_set', {}).get('n', '?')} scenes "
          f"(digest {info.metadata.get('training_set_digest', '?')})")
    print(f"accuracy on {ds.root}: {100 * acc:.2f} % ({int((pred == ds.y).sum())}/{len(ds)}), "
          f"decision threshold {threshold:+.3f}")
    cm = report.confusion(ds.y, pred)
    n_blocked, n_clear = cm[0][0] + cm[0][1], cm[1][0] + cm[1][1]
    print(f"false-go rate: {100 * cm[0][1] / max(1, n_blocked):.2f} % ({cm[0][1]}/{n_blocked} blocked scenes called traversable)")
    print(f"false-stop rate: {100 * cm[1][0] / max(1, n_clear):.2f} % ({cm[1][0]}/{n_clear} clear scenes called blocked)")
    print(report.format_confusion(cm))
    print("\n".join(_analysis(ds, pred, decision, float(threshold_m))))
    if args.json:
        doc = {
            "model": str(args.model), "data": ds.provenance(), "accuracy": acc,
            "false_go_rate": cm[0][1] / max(1, n_blocked),
            "false_stop_rate": cm[1][0] / max(1, n_clear),
            "confusion": cm, "decision_threshold": threshold,
            "by_distance": report.by_distance(ds.distance_m, ds.y, pred, float(threshold_m)),
            "misclassified": [ds.scene_ids[i] for i in np.flatnonzero(pred != ds.y)],
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=2, default=str) + "\n")
        print(f"wrote {args.json}")
    if args.plot:
        from ..plots import plot_errors

        plot_errors(ds, pred, float(threshold_m), args.plot,
                    title=f"{Path(args.model).name} on {Path(ds.root).name}")
        print(f"wrote {args.plot}")
    return 0


def _cmd_learning_curve(args: argparse.Namespace) -> int:
    from ..dataset import build_features
    from ..plots import learning_curve, plot_learning_curve

    spec = load_spec(args.spec)
    ds = _features(args, spec)
    val = build_features(args.val, spec, cache_dir=args.cache, use_cache=not args.no_cache,
                         workers=args.workers, progress=not args.no_progress)
    sizes = [int(x) for x in args.sizes.split(",") if x.strip()]
    from ..train import feature_weights

    rows = learning_curve(ds, val, sizes, classifier=args.classifier, scaler=args.scaler,
                          repeats=args.repeats,
                          weights=feature_weights(spec, ds.X.shape[1], _weights(args)),
                          **_overrides(args))
    for r in rows:
        print(f"n={r['n']:>5}: accuracy {100 * r['accuracy']:.2f} % +- {100 * r['accuracy_std']:.2f}, "
              f"false go {100 * r['false_go_rate']:.2f} %, false stop {100 * r['false_stop_rate']:.2f} %")
    plot_learning_curve(rows, args.out, title=f"{args.classifier}, {getattr(spec, 'form', '?')} "
                        f"features; validation {Path(val.root).name} ({len(val)} scenes)")
    print(f"wrote {args.out}")
    return 0


#: The choices of models.train, spelled out here so that building the CLI never imports
#: scikit-learn (a robot computer runs `stereotrav run` without it); a test keeps them equal.
CLASSIFIERS = ("poly", "linear", "rbf", "knn")
SCALERS = ("standard", "minmax", "none")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="validate the four classifiers and export one to ONNX")
    _add_feature_arguments(p)
    p.add_argument("--classifier", choices=CLASSIFIERS, default="poly",
                   help="classifier to export (default poly: degree 2, C=100, gamma=0.1)")
    p.add_argument("--out", required=True, type=Path, help="MODEL.onnx to write")
    p.add_argument("--spec", default=None,
                   help=f"feature spec: one of {', '.join(SPEC_NAMES)} or a FeatureSpec JSON file "
                        "(default: perception.terrain.DEFAULT_SPEC)")
    p.add_argument("--validate", choices=("auto", "both", "loo", "kfold", "none"), default="auto",
                   help="validation schemes (auto: LOO and k-fold up to 2000 scenes, else k-fold)")
    p.add_argument("--folds", type=int, default=10, help="k of stratified k-fold (default 10)")
    p.add_argument("--scaler", choices=SCALERS, default="minmax",
                   help="feature scaling in front of the classifier (default minmax, as LIBSVM's guide)")
    p.add_argument("--grid", action="store_true",
                   help="also run a nested grid search over C/gamma/k (reported separately)")
    p.add_argument("--decision-threshold", type=float, default=0.0,
                   help="decision above which the runtime says traversable (default 0)")
    p.add_argument("--false-go-target", type=float, default=None, metavar="RATE",
                   help="choose the decision threshold on k-fold held-out decisions (or on --threshold-data) so that at most "
                        "this share of blocked scenes is called traversable (e.g. 0.02); stored "
                        "in the model file")
    p.add_argument("--threshold-data", type=Path, nargs="+", default=None, metavar="DIR",
                   help="with --false-go-target: choose the threshold on the fitted model's "
                        "decisions over these labelled validation folders (default: k-fold "
                        "held-out decisions of the training set)")
    p.add_argument("--C", type=float, default=None,
                   help="the exported classifier's C (default: the paper's 100; Table 1 keeps the paper's)")
    p.add_argument("--gamma", type=float, default=None,
                   help="the exported classifier's gamma (poly/rbf; default: the paper's 0.1)")
    p.add_argument("--weight", action="append", default=None, metavar="GROUP=W",
                   help="weight a block of features after min-max scaling (RBF/poly: it counts "
                        "W times in the kernel), e.g. mount_nearest=3; groups of the ground "
                        "form: bins, pose, nearest, mount_nearest, blind; repeatable")
    p.add_argument("--missing-floor-rule", type=float, default=None, metavar="M",
                   help="a rule inside the model (models/rule.py): no GO while the floor the "
                        "spec's mount_pose implies is missing nearer than M metres (the label's "
                        "threshold, 0.5); needs a spec with mount_pose and an SVM")
    p.add_argument("--det-plot", type=Path, default=None, metavar="PNG",
                   help="with --false-go-target: write the DET curve with the operating point")
    p.add_argument("--seed", type=int, default=0, help="seed of the k-fold shuffles")
    p.add_argument("--jobs", type=int, default=1, help="parallel fits during validation")
    p.add_argument("--report", type=Path, default=None, help="also write figures as JSON")
    p.set_defaults(func=_cmd_train)

    e = sub.add_parser("evaluate", help="run an exported model (onnxruntime) over a labelled folder")
    e.add_argument("--model", required=True, type=Path, help="MODEL.onnx")
    _add_feature_arguments(e)
    e.add_argument("--spec", default=None,
                   help="feature spec perception is configured with: a name "
                        f"({', '.join(SPEC_NAMES)}) or JSON file (default: the model's own)")
    e.add_argument("--decision-threshold", type=float, default=None,
                   help="override the model's decision threshold")
    e.add_argument("--json", type=Path, default=None, help="also write figures as JSON")
    e.add_argument("--plot", type=Path, default=None, metavar="PNG",
                   help="also draw the error rate by obstacle distance and by kind")
    e.set_defaults(func=_cmd_evaluate)

    lc = sub.add_parser("learning-curve",
                        help="accuracy and false go on a validation folder against training-set size")
    _add_feature_arguments(lc)
    lc.add_argument("--val", required=True, type=Path, help="labelled validation folder")
    lc.add_argument("--spec", default=None, help=f"feature spec ({', '.join(SPEC_NAMES)} or JSON)")
    lc.add_argument("--classifier", choices=CLASSIFIERS, default="rbf")
    lc.add_argument("--scaler", choices=SCALERS, default="minmax")
    lc.add_argument("--sizes", default="50,100,200,400,700,1000,1400,1900",
                    help="training-set sizes (first N scenes, balanced by construction)")
    lc.add_argument("--C", type=float, default=None, help="classifier C (default the paper's)")
    lc.add_argument("--gamma", type=float, default=None, help="classifier gamma (default the paper's)")
    lc.add_argument("--weight", action="append", default=None, metavar="GROUP=W",
                   help="weight a block of features after min-max scaling (RBF/poly: it counts "
                        "W times in the kernel), e.g. mount_nearest=3; groups of the ground "
                        "form: bins, pose, nearest, mount_nearest, blind; repeatable")
    lc.add_argument("--repeats", type=int, default=3,
                    help="random subsets per size (the first N when 1)")
    lc.add_argument("--out", required=True, type=Path, help="PNG to write")
    lc.set_defaults(func=_cmd_learning_curve)
