"""``stereotrav bench model``: per-frame classifier latency, onnxruntime versus scikit-learn.

The robot classifies one feature vector per frame, so what matters is the latency of a single
call. For each of the four classifiers this fits the scikit-learn pipeline, exports it, and
times, in the same run and interleaved: scikit-learn ``predict`` on one sample (the baseline),
``decision_function``, a bare onnxruntime ``session.run`` and the full runtime
``TraversabilityClassifier.predict`` (input checks included). Features are a cached labelled
folder's (``--data``) or a synthetic matrix of the default spec's width.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from perception.tools.machine import cpu_model as _cpu


def _time_us(fn, x_rows: np.ndarray, repeats: int) -> np.ndarray:
    out = np.empty(repeats)
    n = len(x_rows)
    for i in range(repeats):
        row = x_rows[i % n]
        t0 = time.perf_counter_ns()
        fn(row)
        out[i] = (time.perf_counter_ns() - t0) / 1e3
    return out


def bench_model(argv: list[str]) -> int:
    """Run the benchmark; ``argv``: ``[--data DIR [--spec JSON] [--cache DIR]] [--repeats N] [--samples N]``."""
    args = _parse_args(argv)

    import onnxruntime as ort
    import sklearn

    from .. import train

    X, y, spec, source = _load_features(args)
    rng = np.random.default_rng(args.seed)
    probe = X[rng.integers(0, len(X), 64)].astype(np.float32)
    probe64 = probe.astype(np.float64)
    print(f"machine: {_cpu()}, {os.cpu_count()} logical cores; onnxruntime {ort.__version__}, "
          f"scikit-learn {sklearn.__version__}; onnxruntime threads: 1")
    print(f"features: {source}; {args.repeats} single-frame calls per method, median / p90 in us")
    print(f"{'classifier':<8} {'sklearn predict':>16} {'sklearn decision':>17} {'ort run':>13} "
          f"{'runtime.predict':>16} {'predict/runtime':>16}")
    with tempfile.TemporaryDirectory() as tmp:
        for name in train.CLASSIFIERS:
            _bench_classifier(name, X, y, spec, probe, probe64, Path(tmp), args.repeats)
    print("ratio = sklearn predict median / runtime.predict median (same run, interleaved)")
    return 0


def _parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="stereotrav bench model", description=__doc__)
    p.add_argument("--data", type=Path, default=None, help="labelled folder (features cached)")
    p.add_argument("--spec", type=Path, default=None, help="FeatureSpec JSON for --data")
    p.add_argument("--cache", type=Path, default=None, help="feature cache root for --data")
    p.add_argument("--samples", type=int, default=400, help="synthetic training scenes")
    p.add_argument("--features", type=int, default=None, help="synthetic feature count")
    p.add_argument("--repeats", type=int, default=2000, help="timed calls per method")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def _load_features(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray, Any, str]:
    """``(X, y, spec, description)``: a labelled folder's features (``--data``, cached) or a
    synthetic matrix of the default spec's width."""
    if args.data is not None:
        import json

        from ..dataset import build_features

        spec_obj = None
        if args.spec is not None:
            from perception.terrain import FeatureSpec

            spec_obj = FeatureSpec.from_dict(json.loads(args.spec.read_text()))
        ds = build_features(args.data, spec_obj, cache_dir=args.cache, progress=False)
        return ds.X, ds.y.astype(np.int64), ds.spec, f"{ds.root} ({len(ds)} scenes)"
    from sklearn.datasets import make_classification

    width = args.features
    spec: dict = {"bench": "synthetic"}
    if width is None:
        try:
            from perception.terrain import DEFAULT_SPEC

            spec = DEFAULT_SPEC.to_dict()
            width = int(DEFAULT_SPEC.n_features) if hasattr(DEFAULT_SPEC, "n_features") else None
        except ImportError:
            width = None
        width = width or 64
    X, y = make_classification(args.samples, width, n_informative=min(12, width),
                               random_state=args.seed)
    X = np.abs(X * 20).astype(np.float32)
    return X, y, spec, f"synthetic make_classification ({args.samples} x {width})"


def _bench_classifier(name: str, X: np.ndarray, y: np.ndarray, spec: Any, probe: np.ndarray,
                      probe64: np.ndarray, tmp: Path, repeats: int) -> None:
    """Fit and export ``name``, time its four ways of deciding one frame, print the row."""
    from .. import train
    from ..errors import ExportError
    from ..export import export_model
    from ..runtime import TraversabilityClassifier

    pipe = train.fit(name, X, y)
    try:
        path = export_model(pipe, tmp / f"{name}.onnx", spec=spec, X_train=X,
                            y_train=y, classifier=name)
    except ExportError as exc:
        print(f"{name:<8} not exportable with parity on these features: {exc}")
        return
    clf = TraversabilityClassifier.load(path, spec)
    sess = clf._session  # the bare session: the runtime's own overhead shown separately
    decide = (pipe.decision_function if name != "knn" else pipe.predict_proba)
    methods = {
        "sk_predict": lambda r, pipe=pipe: pipe.predict(r[None, :]),
        "sk_decision": lambda r, decide=decide: decide(r[None, :]),
        "ort": lambda r, sess=sess: sess.run(["decision"], {"features": r[None, :]}),
        "runtime": clf.predict,
    }
    rows = {"sk_predict": probe64, "sk_decision": probe64, "ort": probe, "runtime": probe}
    for key, fn in methods.items():  # warm-up
        _time_us(fn, rows[key], 50)
    times: dict[str, list[np.ndarray]] = {k: [] for k in methods}
    chunk = max(1, repeats // 10)
    for _ in range(10):  # interleave so machine load hits all methods alike
        for key, fn in methods.items():
            times[key].append(_time_us(fn, rows[key], chunk))
    med = {k: float(np.median(np.concatenate(v))) for k, v in times.items()}
    p90 = {k: float(np.percentile(np.concatenate(v), 90)) for k, v in times.items()}
    cell = {k: f"{med[k]:.1f} / {p90[k]:.1f}" for k in methods}
    print(f"{name:<8} {cell['sk_predict']:>16} {cell['sk_decision']:>17} {cell['ort']:>13} "
          f"{cell['runtime']:>16} {med['sk_predict'] / med['runtime']:>15.1f}x")
