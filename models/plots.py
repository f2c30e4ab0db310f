"""Pictures for the model card: learning curve and error breakdown (matplotlib, Agg, small PNGs).

``stereotrav learning-curve`` trains on growing subsets of a training folder and scores a
separate validation folder (never the test seed) to show whether more data would still help;
``stereotrav evaluate --plot`` draws the error rate by obstacle distance and by kind.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["learning_curve", "plot_errors", "plot_learning_curve"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def learning_curve(train_ds: Any, val_ds: Any, sizes: Sequence[int], *, classifier: str = "rbf",
                   scaler: str = "minmax", repeats: int = 3, seed: int = 0,
                   **overrides: Any) -> list[dict[str, Any]]:
    """Accuracy / false go / false stop on ``val_ds`` of ``classifier`` fitted on class-balanced
    random subsets of ``train_ds`` of each size (``repeats`` subsets each; mean and spread)."""
    from . import train

    rng = np.random.default_rng(seed)
    X, y = train_ds.X, train_ds.y
    idx0, idx1 = np.flatnonzero(y == 0), np.flatnonzero(y == 1)
    yv = val_ds.y.astype(np.int64)
    rows = []
    for n in sizes:
        n = int(min(n, len(y)))
        accs, fgs, fss = [], [], []
        for r in range(max(1, repeats)):
            if repeats <= 1 or n >= len(y):
                sel = np.arange(n)
            else:
                k0 = min(len(idx0), n // 2)
                sel = np.concatenate([rng.choice(idx0, k0, replace=False),
                                      rng.choice(idx1, min(len(idx1), n - k0), replace=False)])
            pipe = train.fit(classifier, X[sel], y[sel], scaler=scaler, **overrides)
            pred = (train.decision_values(pipe, val_ds.X.astype(np.float64)) > 0).astype(np.int64)
            accs.append(float((pred == yv).mean()))
            fgs.append(float(((pred == 1) & (yv == 0)).sum() / max(1, (yv == 0).sum())))
            fss.append(float(((pred == 0) & (yv == 1)).sum() / max(1, (yv == 1).sum())))
            if n >= len(y):
                break
        rows.append({"n": n, "accuracy": float(np.mean(accs)), "accuracy_std": float(np.std(accs)),
                     "false_go_rate": float(np.mean(fgs)), "false_stop_rate": float(np.mean(fss)),
                     "repeats": len(accs)})
    return rows


def plot_learning_curve(rows: list[dict[str, Any]], path: str | Path, *, title: str = "") -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.8, 3.4), dpi=90)
    n = [r["n"] for r in rows]
    acc = np.array([r["accuracy"] for r in rows]) * 100
    sd = np.array([r["accuracy_std"] for r in rows]) * 100
    ax.errorbar(n, acc, yerr=sd, marker="o", ms=3, lw=1.4, capsize=2, label="accuracy")
    ax.plot(n, [100 * r["false_go_rate"] for r in rows], marker="v", ms=3, lw=1, label="false GO")
    ax.plot(n, [100 * r["false_stop_rate"] for r in rows], marker="^", ms=3, lw=1, label="false STOP")
    ax.set_xscale("log")
    ax.set_xlabel("training scenes")
    ax.set_ylabel("% of validation scenes (per class for the rates)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return save_figure(fig, ax, path, title)


def _kind_family(kind: str) -> str:
    if kind.startswith("random") or kind in ("duck", "teddy", "table", "r2d2", "ball", "mug"):
        return "object"
    return kind or "(clear)"


def plot_errors(ds: Any, pred: np.ndarray, threshold_m: float, path: str | Path, *,
                title: str = "") -> Path:
    """Two panels: error rate by obstacle distance (false go / false stop stacked) and by the
    deciding obstacle's kind family."""
    from . import report

    plt = _pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(7.6, 3.2), dpi=90)
    rows = report.by_distance(ds.distance_m, ds.y, pred, threshold_m)
    names = [r["bin"].replace(" m", "") for r in rows]
    fg = np.array([r["false_go"] / r["n"] if r["n"] else 0 for r in rows]) * 100
    fs = np.array([r["false_stop"] / r["n"] if r["n"] else 0 for r in rows]) * 100
    x = np.arange(len(rows))
    a1.bar(x, fg, color="C3", label="false GO")
    a1.bar(x, fs, bottom=fg, color="C0", label="false STOP")
    for i, r in enumerate(rows):
        a1.text(i, fg[i] + fs[i] + 1, str(r["n"]), ha="center", fontsize=6)
    a1.set_xticks(x, names, rotation=45, ha="right", fontsize=6)
    a1.set_ylabel("% of scenes in the bin wrong")
    a1.set_title(f"by distance (label threshold {threshold_m:g} m)", fontsize=8)
    a1.legend(fontsize=6)
    kinds = [_kind_family(k) for k in ds.columns.get("obstacle_kind", [""] * len(ds))]
    fams = sorted(set(kinds))
    y = np.asarray(ds.y)
    pred = np.asarray(pred)
    err = [100 * float(np.mean(pred[np.array(kinds) == f] != y[np.array(kinds) == f])) for f in fams]
    cnt = [int((np.array(kinds) == f).sum()) for f in fams]
    a2.bar(np.arange(len(fams)), err, color="C1")
    for i, c in enumerate(cnt):
        a2.text(i, err[i] + 1, str(c), ha="center", fontsize=6)
    a2.set_xticks(np.arange(len(fams)), fams, rotation=45, ha="right", fontsize=6)
    a2.set_title("by deciding obstacle kind (n on top)", fontsize=8)
    top = max([10.0, *(fg + fs), *err]) * 1.2
    a1.set_ylim(0, top)
    a2.set_ylim(0, top)
    if title:
        fig.suptitle(title, fontsize=8)  # a figure title over both panels, so none for save_figure
    return save_figure(fig, a1, path)


def save_figure(fig: Any, ax: Any, path: str | Path, title: str | None = None) -> Path:
    """Title (small), tight layout, write ``path`` (folders made) and close the figure."""
    import matplotlib.pyplot as plt

    if title:
        ax.set_title(title, fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
