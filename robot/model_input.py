"""The classifier's input as the pipeline measures it (:meth:`robot.pipeline.PerceptionPipeline.
process`): the terrain stage's features, with the model's mount-frame nearest distances
(``FeatureSpec.mount_pose``, the block its missing-floor rule reads, ``models/rule.py``)
measured against the floor the robot has rather than the wheels' plane alone.

- ``VetoParams.tracked_features`` (opt-in): the whole block against the floor the vetoes
  track (:attr:`robot.pipeline.VetoResult.tracked`: the robot's floor followed by a fitted
  slope) where that is not the mounting's plane.
- else ``VetoParams.rule_blind_fall_m`` > 0: the missing-floor distances against the per-sector
  ground (:func:`robot.sector_ground.corridor_missing`), the blind zone falling linearly to the
  first ground each sector follows, up to that much (+ ``fit_tol_m``) below the wheels' plane.
  On a ridge crest the camera's first rows see ground 8-18 cm below the wheels' plane at
  0.49 m, and against the plane they read as missing floor at the label's 0.5 m.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from perception.terrain.features import floor_nearest

from .floor_pose import mount_frame
from .sector_ground import corridor_missing
from .view_floor import ViewParams


def model_features(features: np.ndarray, disp: np.ndarray, spec, calibration, vp, tracked
                   ) -> np.ndarray:
    """``features`` (the terrain stage's, not changed) with the block measured as the module
    docstring says: ``spec`` the model's feature spec, ``vp`` the pipeline's ``VetoParams``,
    ``tracked`` the vetoes' tracked floor (or None)."""
    block = spec.blocks().get("mount_nearest")
    feats = np.array(features, np.float32, copy=True)
    if not block:
        return feats
    if vp.tracked_features and tracked is not None:
        feats[block[0]:block[1]] = floor_nearest(disp, tracked.pieces(), spec)
    elif vp.rule_blind_fall_m > 0 and calibration is not None and vp.mount_height_m is not None:
        view = replace(ViewParams(), unseen_fall_m=vp.rule_blind_fall_m, blind_fill=True)
        feats[block[1] - len(spec.nearest_px):block[1]] = corridor_missing(
            disp, mount_frame(calibration, vp, disp.shape), spec, view)
    return feats
