"""One frame through perception: disparity -> terrain -> classifier -> fused map.

:class:`PerceptionPipeline` owns the per-camera state (matcher buffers, ground-line tracking,
ground-colour tracking) and times every stage. It takes the device's disparity when the frame
carries one (OAK-D ``disparity=device``) and runs the host matcher otherwise.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from perception.calibration import StereoCalibration
from perception.camera import Frame
from perception.fusion import FusionResult, TraversabilityFuser
from perception.stereo import StereoMatcher, StereoParams
from perception.terrain import DEFAULT_SPEC, FeatureSpec, TerrainAnalyzer, TerrainResult


@dataclass
class PerceptionOutput:
    """What the loop decides on for one frame."""

    disparity: np.ndarray
    terrain: TerrainResult
    traversable: bool
    decision: float
    label: str
    fusion: FusionResult | None
    disparity_source: str
    image: np.ndarray | None = None  # the reference image the maps refer to (colour or grey)
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def ground_found(self) -> bool:
        return bool(self.terrain.ground)


class PerceptionPipeline:
    """Perception for one camera.

    Parameters
    ----------
    calibration : StereoCalibration or None
        Rectified geometry (needed for metric steering).
    classifier : object with ``predict(features) -> Prediction`` and ``expected`` spec
        The ONNX runtime classifier; its feature spec must be ``spec``.
    spec : FeatureSpec
        Features the classifier was trained on.
    stereo : StereoParams, optional
        Host matcher parameters; defaults use ``spec.disparity_range``.
    fuse : bool
        Compute the colour/depth fused map (steering) every frame.
    """

    def __init__(
        self,
        calibration: StereoCalibration | None,
        classifier,
        spec: FeatureSpec = DEFAULT_SPEC,
        stereo: StereoParams | None = None,
        *,
        fuse: bool = True,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.calibration = calibration
        self.classifier = classifier
        self.spec = spec
        self.matcher = StereoMatcher(
            stereo or StereoParams(min_disparity=spec.min_disparity, disparity_range=spec.disparity_range)
        )
        self.terrain = TerrainAnalyzer(spec, calibration)
        self.fuser = TraversabilityFuser(calibration=calibration) if fuse else None
        self._clock = clock

    def reset(self) -> None:
        self.terrain.reset()
        if self.fuser is not None:
            self.fuser.reset()

    def process(self, frame: Frame) -> PerceptionOutput:
        t = self._clock
        times: dict[str, float] = {}
        t0 = t()
        if frame.disparity is not None:
            disp, source = frame.disparity, "device"
        else:
            disp, source = self.matcher.match(frame.left, frame.right), "host"
        t1 = t()
        times["disparity"] = (t1 - t0) * 1e3
        terrain = self.terrain.analyze(disp)
        t2 = t()
        times["terrain"] = (t2 - t1) * 1e3
        pred = self.classifier.predict(terrain.features)
        t3 = t()
        times["classifier"] = (t3 - t2) * 1e3
        fusion = None
        image = frame.color if frame.color is not None else frame.left
        if self.fuser is not None:
            fusion = self.fuser.fuse(image, disp, terrain.ground, terrain.obstacle)
            times["fusion"] = (t() - t3) * 1e3
        times["perception"] = (t() - t0) * 1e3
        # No ground line means the classifier's features describe no floor: never go on that.
        traversable = bool(pred.traversable) and bool(terrain.ground)
        return PerceptionOutput(disp, terrain, traversable, float(pred.decision), pred.label,
                                fusion, source, image, times)
