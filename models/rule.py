"""A rule inside the model: no GO while the floor the rig's mounting implies is missing nearer
than the label's threshold.

The label calls a scene blocked when missing ground (a hole, a drop) is nearer than 0.5 m in
the corridor. ``GROUND3_SPEC`` measures that directly: the distance to the nearest 400
corridor pixels whose disparity is below the floor the nominal mounting implies (the
``mount_nearest`` block, mapped 0 at 0.4 m .. 1 at 0.6 m). An RBF kernel weighs it as one
value among 52, so a model trained without holes calls holes GO although this value puts them
as near as the drops it was trained on (MODEL_CARD.md). :class:`MissingFloorRule` wraps a
fitted classifier and caps its decision at :data:`RULE_CAP` (below any threshold the operating
point may choose, which is never below 0) when that value says "nearer than ``distance_m``".
The ONNX export writes the same cap into the graph (``models.export``); the runtime needs
nothing new.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import TrainingError

__all__ = ["RULE_CAP", "MissingFloorRule", "missing_floor_column"]

#: Decision of a scene the rule stops (negative: STOP at every threshold >= 0).
RULE_CAP = -1.0


def missing_floor_column(spec: Any, distance_m: float) -> tuple[int, float]:
    """``(feature index, minimum value)``: the mount-frame nearest-missing-floor value of the
    largest pixel count in ``spec`` and the mapped value of ``distance_m`` (GO needs at least
    it). Raises :class:`TrainingError` if the spec has no mount-frame nearest distances."""
    from .train import feature_groups

    d = spec.to_dict() if hasattr(spec, "to_dict") else dict(spec)
    groups = feature_groups(d)
    if "mount_nearest" not in groups:
        raise TrainingError("the missing-floor rule needs a ground spec with mount_pose "
                            "(e.g. ground3)")
    lo, hi = (float(v) for v in d.get("nearest_range_m") or (0.4, 0.6))
    if not lo <= distance_m <= hi:
        raise TrainingError(f"the rule's distance must be within the spec's nearest range "
                            f"{lo:g}..{hi:g} m, got {distance_m:g}")
    # The block is obstacle distances then missing-floor distances, each over nearest_px in
    # order: the last value is the missing floor's largest count.
    return groups["mount_nearest"][1] - 1, (distance_m - lo) / (hi - lo)


class MissingFloorRule:
    """``decision = min(inner decision, RULE_CAP)`` where ``X[:, column] < min_value``.

    ``inner`` is a fitted scikit-learn pipeline (``models.train.fit``); indexing and ``steps``
    reach it, so the export and reports see the classifier inside.
    """

    def __init__(self, inner: Any, column: int, min_value: float, distance_m: float) -> None:
        self.inner = inner
        self.column = int(column)
        self.min_value = float(min_value)
        self.distance_m = float(distance_m)
        self.classes_ = np.array([0, 1])

    def __getitem__(self, key: Any) -> Any:
        return self.inner[key]

    @property
    def steps(self) -> list[tuple[str, Any]]:
        return self.inner.steps

    def fired(self, X: np.ndarray) -> np.ndarray:
        """Where the rule stops the scene, shape (N,)."""
        return np.asarray(X)[:, self.column] < self.min_value

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        dec = np.asarray(self.inner.decision_function(X), dtype=np.float64)
        return np.where(self.fired(X), np.minimum(dec, RULE_CAP), dec)

    def predict(self, X: np.ndarray) -> np.ndarray:
        return (self.decision_function(X) > 0).astype(np.int64)

    def describe(self) -> dict[str, Any]:
        """What the model file records about the rule."""
        return {"kind": "missing_floor_mount", "feature_index": self.column,
                "min_value": self.min_value, "distance_m": self.distance_m, "cap": RULE_CAP}
