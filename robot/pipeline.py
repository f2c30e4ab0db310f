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

from perception import disparity as fmt
from perception.calibration import StereoCalibration
from perception.camera import Frame
from perception.fusion import FusionResult, TraversabilityFuser
from perception.stereo import StereoMatcher, StereoParams, preset
from perception.terrain import DEFAULT_SPEC, FeatureSpec, TerrainAnalyzer, TerrainResult


def corridor_clearance(disp: np.ndarray, obstacle: np.ndarray, calib: StereoCalibration | None,
                       half_width_m: float, max_range_m: float = 3.0,
                       min_pixels: int = 150) -> float:
    """Distance (m) to the nearest obstacle inside the robot's driving corridor.

    Obstacle pixels (the terrain stage's mask, with a disparity) are back-projected with the
    calibration; those within ``half_width_m`` of the optical axis count, and the distance is
    the ``min_pixels``-th nearest, so a few speckles never stop the robot but a real surface
    does. ``inf`` when fewer than ``min_pixels`` pixels are in the corridor within
    ``max_range_m``; ``nan`` without a calibration.
    """
    if calib is None:
        return float("nan")
    if calib.size != (disp.shape[1], disp.shape[0]):
        calib = calib.scaled(disp.shape[1], disp.shape[0])
    rows, cols = np.nonzero(obstacle & (disp > 0))
    if rows.size < min_pixels:
        return float("inf")
    d = disp[rows, cols].astype(np.float32) / fmt.DPP + calib.doffs
    z = calib.f * calib.baseline / d
    lateral = np.abs(cols - calib.cx) * z / calib.f
    zc = z[(lateral <= half_width_m) & (z <= max_range_m)]
    if zc.size < min_pixels:
        return float("inf")
    return float(np.partition(zc, min_pixels - 1)[min_pixels - 1])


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
    classifier_traversable: bool = False
    corridor_clear_m: float = float("nan")  # nearest obstacle in the driving corridor (m)

    @property
    def ground_found(self) -> bool:
        return bool(self.terrain.ground)


def make_host_matcher(name: str, spec: FeatureSpec) -> Callable[[np.ndarray, np.ndarray], np.ndarray] | None:
    """The host disparity for the robot's ``matcher`` key: ``kostavelis`` (the paper's matcher,
    what the shipped classifier was trained on), ``scanline`` (the preset tuned on real road
    frames), OpenCV's ``sgbm`` / ``bm``, or ``device`` (None: the camera must supply it)."""
    from perception.errors import InputError

    kw = {"min_disparity": spec.min_disparity, "disparity_range": spec.disparity_range}
    if name == "kostavelis":
        return StereoMatcher(StereoParams(**kw)).match
    if name == "scanline":
        return StereoMatcher(preset("scanline", **kw)).match
    if name in ("sgbm", "bm"):
        from perception.baselines import make_opencv_matcher, match_opencv

        m = make_opencv_matcher(name, spec.disparity_range, spec.min_disparity)
        return lambda left, right: match_opencv(left, right, name, spec.disparity_range,
                                                spec.min_disparity, matcher=m)
    if name == "device":
        return None
    raise InputError(f"unknown matcher {name!r}; expected kostavelis, scanline, sgbm, bm or device")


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
    matcher : str
        Host disparity source (:func:`make_host_matcher`; ignored when ``stereo`` is given). A
        frame that carries a device disparity uses it whatever this says; with ``"device"`` a
        frame without one gets no disparity at all (so no ground, so STOP).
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
        matcher: str = "kostavelis",
        stop_distance_m: float = 0.5,
        corridor_half_width_m: float = 0.25,
        min_valid_fraction: float = 0.05,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.calibration = calibration
        self.classifier = classifier
        self.spec = spec
        self.matcher_name = matcher if stereo is None else "custom"
        if stereo is not None:
            self.matcher = StereoMatcher(stereo)
            self._host = self.matcher.match
        else:
            self._host = make_host_matcher(matcher, spec)
            self.matcher = getattr(self._host, "__self__", None)
        self.terrain = TerrainAnalyzer(spec, calibration)
        self.fuser = TraversabilityFuser(calibration=calibration) if fuse else None
        self._clock = clock
        self.stop_distance_m = stop_distance_m
        self.corridor_half_width_m = corridor_half_width_m
        self.min_valid_fraction = min_valid_fraction

    def reset(self) -> None:
        self.terrain.reset()
        if self.fuser is not None:
            self.fuser.reset()

    def process(self, frame: Frame, fuse: bool = True) -> PerceptionOutput:
        """Run the stages on one frame; ``fuse=False`` skips the colour/depth map (the loop
        needs it for steering, not for stop/go)."""
        t = self._clock
        times: dict[str, float] = {}
        t0 = t()
        if frame.disparity is not None:
            disp, source = frame.disparity, "device"
        else:
            if self._host is None:  # matcher = device, and this frame has none
                disp, source = np.full(frame.left.shape[:2], fmt.INVALID, fmt.DTYPE), "none"
            else:
                disp, source = self._host(frame.left, frame.right), "host"
        t1 = t()
        times["disparity"] = (t1 - t0) * 1e3
        terrain = self.terrain.analyze(disp)
        t2 = t()
        times["terrain"] = (t2 - t1) * 1e3
        pred = self.classifier.predict(terrain.features)
        t3 = t()
        clear_m = corridor_clearance(disp, terrain.obstacle, self.calibration,
                                     self.corridor_half_width_m)
        t3 = t()
        times["classifier"] = (t3 - t2) * 1e3
        fusion = None
        image = frame.color if frame.color is not None else frame.left
        if self.fuser is not None and fuse:
            fusion = self.fuser.fuse(image, disp, terrain.ground, terrain.obstacle)
            times["fusion"] = (t() - t3) * 1e3
        times["perception"] = (t() - t0) * 1e3
        # The classifier says go; three checks can veto it (fail safe): no ground line means the
        # features describe no floor; obstacle pixels nearer than the stop distance inside the
        # corridor mean something is in the way whatever the scene looks like; and a map with
        # almost no disparity means the camera is blind -- also what a surface closer than the
        # search range looks like (its disparities are out of range, so it vanishes).
        traversable = (bool(pred.traversable) and bool(terrain.ground)
                       and not (clear_m < self.stop_distance_m)
                       and terrain.valid_fraction >= self.min_valid_fraction)
        return PerceptionOutput(disp, terrain, traversable, float(pred.decision), pred.label,
                                fusion, source, image, times,
                                classifier_traversable=bool(pred.traversable),
                                corridor_clear_m=clear_m)
