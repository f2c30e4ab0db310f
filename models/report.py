"""Error analysis shared by ``stereotrav train`` and ``stereotrav evaluate``.

Accuracy alone hides where a traversability classifier fails; the paper labels a scene by the
distance of its nearest obstacle against a threshold (0.5 m), so errors concentrate near it.
These helpers tabulate errors by obstacle distance around the threshold and by any categorical
column of ``labels.csv`` (obstacle kind, ground texture), and list the misclassified scenes.
Pure numpy; no scikit-learn.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import pairwise
from typing import Any

import numpy as np

__all__ = ["by_column", "by_distance", "confusion", "format_rows", "misclassified"]


def confusion(y: np.ndarray, pred: np.ndarray) -> list[list[int]]:
    """2x2 counts, rows = true (non-traversable, traversable), columns = predicted."""
    m = np.zeros((2, 2), dtype=np.int64)
    np.add.at(m, (np.asarray(y, np.int64), np.asarray(pred, np.int64)), 1)
    return m.tolist()


def format_confusion(m: list[list[int]]) -> str:
    """Confusion matrix as text, with the dangerous cell named."""
    return (
        f"                     predicted NT  predicted T\n"
        f"  true non-traversable {m[0][0]:>10}  {m[0][1]:>11}   <- false 'go' (dangerous)\n"
        f"  true traversable     {m[1][0]:>10}  {m[1][1]:>11}   <- false 'stop'"
    )


def _row(name: str, mask: np.ndarray, y: np.ndarray, pred: np.ndarray) -> dict[str, Any]:
    n = int(mask.sum())
    wrong = mask & (y != pred)
    return {
        "bin": name,
        "n": n,
        "errors": int(wrong.sum()),
        "error_rate": float(wrong.sum() / n) if n else math.nan,
        "false_go": int((wrong & (y == 0)).sum()),
        "false_stop": int((wrong & (y == 1)).sum()),
    }


def by_distance(distance_m: np.ndarray, y: np.ndarray, pred: np.ndarray,
                threshold_m: float = 0.5,
                offsets: Sequence[float] = (-0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3)) -> list[dict[str, Any]]:
    """Error rate per obstacle-distance bin around the labelling threshold.

    Parameters
    ----------
    distance_m : ndarray, shape (N,)
        Nearest obstacle distance; NaN = no obstacle in the corridor.
    y, pred : ndarray, shape (N,)
        True and predicted labels (1 = traversable).
    threshold_m : float
        Labelling threshold; bin edges are ``threshold_m + offsets`` (clipped at 0).
    """
    d = np.asarray(distance_m, dtype=np.float64)
    y = np.asarray(y, np.int64)
    pred = np.asarray(pred, np.int64)
    edges = sorted({max(0.0, threshold_m + o) for o in offsets})
    edges = [0.0, *[e for e in edges if e > 0], math.inf]
    rows = []
    finite = np.isfinite(d)
    for lo, hi in pairwise(edges):
        mask = finite & (d >= lo) & (d < hi)
        label = f"{lo:.2f}-{hi:.2f} m" if math.isfinite(hi) else f">= {lo:.2f} m"
        rows.append(_row(label, mask, y, pred))
    rows.append(_row("no obstacle", ~finite, y, pred))
    return rows


def by_column(values: Sequence[str], y: np.ndarray, pred: np.ndarray) -> list[dict[str, Any]]:
    """Error rate per distinct value of a categorical column (e.g. ``obstacle_kind``)."""
    vals = np.asarray([v if v else "-" for v in values], dtype=object)
    y = np.asarray(y, np.int64)
    pred = np.asarray(pred, np.int64)
    return [_row(str(v), vals == v, y, pred) for v in sorted(set(vals.tolist()))]


def format_rows(title: str, rows: list[dict[str, Any]]) -> str:
    """A small fixed-width table of :func:`by_distance` / :func:`by_column` rows."""
    lines = [title, f"  {'bin':<18} {'n':>5} {'errors':>7} {'rate':>7} {'false go':>9} {'false stop':>10}"]
    for r in rows:
        if r["n"] == 0:
            continue
        lines.append(
            f"  {r['bin']:<18} {r['n']:>5} {r['errors']:>7} {100 * r['error_rate']:>6.1f}% "
            f"{r['false_go']:>9} {r['false_stop']:>10}"
        )
    return "\n".join(lines)


def misclassified(scene_ids: Sequence[str], y: np.ndarray, pred: np.ndarray,
                  decision: np.ndarray, distance_m: np.ndarray,
                  columns: dict[str, Sequence[str]] | None = None,
                  limit: int = 20) -> list[str]:
    """One line per misclassified scene (closest to the decision boundary first)."""
    y = np.asarray(y, np.int64)
    pred = np.asarray(pred, np.int64)
    idx = np.flatnonzero(y != pred)
    idx = idx[np.argsort(np.abs(np.asarray(decision)[idx]))]
    extra_cols = [c for c in (columns or {}) if c not in {"scene_id", "label", "distance_m"}]
    out = []
    for i in idx[:limit]:
        d = distance_m[i]
        dist = f"{d:.2f} m" if np.isfinite(d) else "none"
        extra = " ".join(f"{c}={columns[c][i]}" for c in extra_cols) if columns else ""
        out.append(
            f"  {scene_ids[i]:<16} true={'T' if y[i] else 'NT':<2} decision={decision[i]:+.3f} "
            f"distance={dist:<8} {extra}".rstrip()
        )
    if len(idx) > limit:
        out.append(f"  ... and {len(idx) - limit} more")
    return out
