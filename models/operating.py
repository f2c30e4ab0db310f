"""Cost-aware operating point: the decision threshold chosen for a false-go target.

A false GO (a blocked scene called traversable) can crash the robot; a false STOP costs a
detour. The SVM's own threshold (margin 0) weighs them equally. :func:`choose_threshold`
picks, on held-out decision values (cross-validation of the training set, never the test set),
the lowest threshold whose false-go rate is at most the target; :func:`det_curve` gives the
whole trade-off and :func:`plot_det` draws it (matplotlib, Agg) with the operating point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import TrainingError

__all__ = ["OperatingPoint", "choose_threshold", "det_curve", "plot_det", "rates"]


@dataclass(frozen=True)
class OperatingPoint:
    """A threshold and its rates on the data it was chosen on."""

    threshold: float
    false_go_rate: float
    false_stop_rate: float
    target: float
    n_blocked: int
    n_clear: int

    def to_dict(self) -> dict[str, float | int]:
        return {"threshold": self.threshold, "false_go_rate": self.false_go_rate,
                "false_stop_rate": self.false_stop_rate, "target": self.target,
                "n_blocked": self.n_blocked, "n_clear": self.n_clear}


def rates(decision: np.ndarray, y: np.ndarray, threshold: float) -> tuple[float, float]:
    """``(false_go_rate, false_stop_rate)`` of ``decision > threshold`` (1 = traversable)."""
    d = np.asarray(decision, np.float64)
    y = np.asarray(y).astype(np.int64)
    go = d > threshold
    nb, nc = int((y == 0).sum()), int((y == 1).sum())
    fg = float((go & (y == 0)).sum() / nb) if nb else math.nan
    fs = float((~go & (y == 1)).sum() / nc) if nc else math.nan
    return fg, fs


def choose_threshold(decision: np.ndarray, y: np.ndarray, target: float) -> OperatingPoint:
    """The lowest threshold whose false-go rate on ``(decision, y)`` is at most ``target``.

    ``decision`` must be held-out values (e.g. k-fold); the returned threshold sits on a
    blocked scene's decision, so that scene and all below it are STOP (``decision > t`` is GO).
    """
    d = np.asarray(decision, np.float64)
    y = np.asarray(y).astype(np.int64)
    if not 0 <= target < 1:
        raise TrainingError(f"false-go target must be in [0, 1), got {target!r}")
    blocked = np.sort(d[y == 0])[::-1]
    if blocked.size == 0 or (y == 1).sum() == 0:
        raise TrainingError("choosing a threshold needs blocked and clear scenes")
    allowed = int(math.floor(target * blocked.size + 1e-9))
    t = float(blocked[allowed]) if allowed < blocked.size else float(blocked[-1]) - 1e-6
    # Never below the classifier's own boundary: the target only ever makes it more cautious.
    t = max(t, 0.0)
    fg, fs = rates(d, y, t)
    return OperatingPoint(t, fg, fs, float(target), int(blocked.size), int((y == 1).sum()))


def det_curve(decision: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(thresholds, false_go_rate, false_stop_rate)`` over every distinct decision value."""
    d = np.asarray(decision, np.float64)
    ts = np.unique(np.concatenate([d, [d.min() - 1.0]]))
    fg = np.empty(ts.size)
    fs = np.empty(ts.size)
    for i, t in enumerate(ts):
        fg[i], fs[i] = rates(d, y, float(t))
    return ts, fg, fs


def plot_det(decision: np.ndarray, y: np.ndarray, point: OperatingPoint | None, path: str | Path,
             *, title: str = "", extra: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
             marks: dict[str, tuple[float, float]] | None = None,
             label: str = "held-out decisions") -> Path:
    """False-go rate against false-stop rate (a DET curve in linear axes) with the operating
    point; ``extra`` adds other curves (label -> (decision, y)), ``marks`` other points
    (label -> (false_stop_rate, false_go_rate)). A small PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.6, 3.8), dpi=90)
    curves = {label: (decision, y), **(extra or {})}
    for label, (dd, yy) in curves.items():
        _, fg, fs = det_curve(dd, yy)
        ax.step(100 * fs, 100 * fg, where="post", lw=1.4, label=label)
    if point is not None:
        ax.plot([100 * point.false_stop_rate], [100 * point.false_go_rate], "o", color="C3",
                label=f"operating point t={point.threshold:+.2f}")
        ax.axhline(100 * point.target, color="C3", lw=0.6, ls=":")
    for i, (label, (fs, fg)) in enumerate((marks or {}).items()):
        ax.plot([100 * fs], [100 * fg], "s^Dv"[i % 4], label=label)
    ax.set_xlabel("false STOP (% of clear scenes)")
    ax.set_ylabel("false GO (% of blocked scenes)")
    top = 40.0 if point is None else min(100.0, max(40.0, 110 * point.false_stop_rate))
    ax.set_xlim(0, top)
    ax.set_ylim(0, 40)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    from .plots import save_figure

    return save_figure(fig, ax, path, title)
