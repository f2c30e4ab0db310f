"""Traversability features: what a model was trained on (:class:`FeatureSpec` and the named
specs) and how each form is computed from the v-disparity, the map and the ground line."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from .. import disparity as fmt
from ..calibration import StereoCalibration
from ..errors import InputError
from .band import ground_band
from .ground import GroundLine
from .vdisp import _check_binning, _check_disparity

_FORMS = ("rows", "binned", "ground")
_TUPLE_FIELDS = ("distance_edges_m", "height_m", "nearest_px", "nearest_range_m", "mount_pose")
#: Fields added after models were shipped: left out of the digest at their defaults.
_LATER_FIELDS: dict[str, Any] = {"distance_edges_m": [], "height_m": [0.04, 0.45],
                                 "floor_tolerance": 0.15, "blind_strips": 0,
                                 "support_tolerance": 0.0, "nearest_px": [],
                                 "nearest_range_m": [0.4, 0.6], "mount_pose": []}
_NORMALISE = ("none", "width", "area")


@dataclass(frozen=True)
class FeatureSpec:
    """What a traversability feature vector is: stored with a model and checked on load.

    Attributes
    ----------
    form : str
        ``"rows"``: the paper's ``x = [x1 .. xM]``, one value per image row (``M`` = ``bins``
        must equal the map's rows). ``"binned"``: ``bins`` horizontal strips of equal height,
        independent of the resolution.
    bins : int
        Number of features per disparity band (rows for ``"rows"``, strips for ``"binned"``).
    tolerance_px : float
        Half-width of the ground band, pixels of disparity.
    disparity_range, min_disparity : int
        The v-disparity the features are computed on (whole pixels).
    normalise : str
        ``"none"`` raw counts (the paper), ``"width"`` counts divided by the image width,
        ``"area"`` counts divided by the pixels of the strip (width x its rows): the fraction of
        the strip off the ground. ``"binned"`` needs ``"area"`` or ``"width"``.
    bins_per_px : int
        Sub-pixel binning of the v-disparity.
    disparity_bins : int
        Split the off-band counts of each strip into this many equal disparity ranges (near vs
        far obstacles); 1 = the paper's per-row sums. Features are strip-major.
    roughness_m : float or None
        Metric band (see :func:`ground_band`); needs a calibration at run time.
    distance_edges_m : tuple of float
        ``"ground"`` form: edges of the forward-distance bins (metres along the ground from
        below the camera, see :mod:`perception.ground_frame`), dense around the label's 0.5 m.
    height_m : (float, float)
        ``"ground"`` form: points between these heights above the fitted floor are obstacles.
    floor_tolerance : float
        ``"ground"`` form: a pixel seen this much (relative disparity) farther than the floor is
        missing ground; within it on either side, floor.
    support_tolerance : float
        ``"ground"`` form, 0 = off: an obstacle point counts only when it stands on something --
        the pixels of its column where the floor below it would be seen carry at least
        ``1 - support_tolerance`` of the disparity that real geometry guarantees there (every
        surface on that ray is nearer than the floor), or none. A far wall of repeating texture
        mismatched to a near disparity floats above a visible floor and is dropped.
    nearest_px : tuple of int
        ``"ground"`` form: for each count ``k``, the forward distance (m, at most 3) at which the
        nearest ``k`` obstacle pixels of the corridor are reached, and the same for missing
        floor: the label's own quantity (distance to the nearest obstacle) as one value each.
    nearest_range_m : (float, float)
        The nearest distances are reported as ``(d - lo) / (hi - lo)`` clipped to 0..1: only
        the range around the label's threshold matters, and spread over the scaled feature's
        whole range a few centimetres there are far apart for the kernel (with 0.2-3 m
        spread out instead, 10-fold and validation accuracy were 2-4 points lower).
    mount_pose : (float, float) or ()
        ``"ground"`` form, () = off: the rig's nominal mounting (camera height in m, downward
        pitch in degrees). The nearest distances (``nearest_px``) are then also measured
        against the floor this mounting implies, not only the fitted one: when the fit takes a
        hole's floor or fails on rough ground, the robot's own floor still says where the
        ground is (the pose features tell the model which of the two to believe).
    blind_strips : int
        ``"ground"`` form: horizontal strips of the image's central half whose share of pixels
        without a disparity is reported (a surface nearer than the search range is blind).
    corridor_m : float or None
        Count only pixels inside a driving corridor of this half-width (metres) around the
        rig's centre: a pixel at column ``u`` with disparity ``d`` is ``(u - cx) * B / d - B / 2``
        metres to its right (the map is the left camera's). Whole-image sums cannot tell an obstacle beside the robot's path
        from one on it; the paper's label is about the path. Needs a calibration at run time.
    """

    form: str = "binned"
    bins: int = 32
    tolerance_px: float = 2.0
    disparity_range: int = 64
    min_disparity: int = 0
    normalise: str = "area"
    bins_per_px: int = 1
    disparity_bins: int = 1
    roughness_m: float | None = None
    corridor_m: float | None = None
    distance_edges_m: tuple[float, ...] = ()
    height_m: tuple[float, float] = (0.04, 0.45)
    floor_tolerance: float = 0.15
    blind_strips: int = 0
    support_tolerance: float = 0.0
    nearest_px: tuple[int, ...] = ()
    nearest_range_m: tuple[float, float] = (0.4, 0.6)
    mount_pose: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "distance_edges_m", tuple(float(e) for e in self.distance_edges_m))
        object.__setattr__(self, "height_m", tuple(float(e) for e in self.height_m))
        object.__setattr__(self, "nearest_px", tuple(int(k) for k in self.nearest_px))
        object.__setattr__(self, "nearest_range_m", tuple(float(e) for e in self.nearest_range_m))
        object.__setattr__(self, "mount_pose", tuple(float(e) for e in self.mount_pose))
        if self.mount_pose and (len(self.mount_pose) != 2 or not self.mount_pose[0] > 0
                                or not self.nearest_px):
            raise InputError("FeatureSpec.mount_pose must be (height_m, pitch_deg), height > 0, "
                             f"and needs nearest_px; got {self.mount_pose!r}")
        if len(self.nearest_range_m) != 2 or not 0 <= self.nearest_range_m[0] < self.nearest_range_m[1]:
            raise InputError(f"FeatureSpec.nearest_range_m must be (lo, hi), 0 <= lo < hi, got {self.nearest_range_m!r}")
        if any(k < 1 for k in self.nearest_px):
            raise InputError(f"FeatureSpec.nearest_px must be counts >= 1, got {self.nearest_px!r}")
        if not 0 <= self.support_tolerance < 1:
            raise InputError(f"FeatureSpec.support_tolerance must be in [0, 1), got {self.support_tolerance!r}")
        if self.form == "ground":
            e = self.distance_edges_m
            if len(e) < 1 or any(b <= a for a, b in zip(e, e[1:])) or e[0] <= 0:
                raise InputError(f"FeatureSpec.distance_edges_m must increase from > 0, got {e!r}")
            if self.corridor_m is None:
                raise InputError("FeatureSpec: the ground form needs corridor_m")
            if len(self.height_m) != 2 or not 0 <= self.height_m[0] < self.height_m[1]:
                raise InputError(f"FeatureSpec.height_m must be (lo, hi), 0 <= lo < hi, got {self.height_m!r}")
            if not 0 < self.floor_tolerance < 1:
                raise InputError(f"FeatureSpec.floor_tolerance must be in (0, 1), got {self.floor_tolerance!r}")
        if int(self.blind_strips) != self.blind_strips or self.blind_strips < 0:
            raise InputError(f"FeatureSpec.blind_strips must be an integer >= 0, got {self.blind_strips!r}")
        if self.form not in _FORMS:
            raise InputError(f"FeatureSpec.form must be one of {_FORMS}, got {self.form!r}")
        if self.normalise not in _NORMALISE:
            raise InputError(f"FeatureSpec.normalise must be one of {_NORMALISE}, got {self.normalise!r}")
        if int(self.bins) != self.bins or self.bins < 1:
            raise InputError(f"FeatureSpec.bins must be a positive integer, got {self.bins!r}")
        if not (self.tolerance_px >= 0 and math.isfinite(self.tolerance_px)):
            raise InputError(f"FeatureSpec.tolerance_px must be >= 0, got {self.tolerance_px!r}")
        if int(self.disparity_bins) != self.disparity_bins or not 1 <= self.disparity_bins <= self.disparity_range:
            raise InputError(f"FeatureSpec.disparity_bins must be in 1..disparity_range, got {self.disparity_bins!r}")
        if self.roughness_m is not None and not self.roughness_m >= 0:
            raise InputError(f"FeatureSpec.roughness_m must be >= 0 or None, got {self.roughness_m!r}")
        if self.corridor_m is not None and not (self.corridor_m > 0 and math.isfinite(self.corridor_m)):
            raise InputError(f"FeatureSpec.corridor_m must be > 0 or None, got {self.corridor_m!r}")
        if self.form == "binned" and self.normalise == "none":
            raise InputError("FeatureSpec: the binned form must be normalised ('area' or 'width')")
        _check_binning(self.disparity_range, self.min_disparity, self.bins_per_px)

    def blocks(self) -> dict[str, tuple[int, int]]:
        """The ``"ground"`` form's blocks of values, ``name -> (start, stop)``: ``bins``
        (obstacle / floor / missing shares per distance bin), ``pose`` (fitted height, pitch,
        support), ``nearest`` (obstacle then missing-floor nearest distances against the fitted
        floor), ``mount_nearest`` (the same against ``mount_pose``), ``blind``; empty blocks
        left out. ``{}`` for the other forms."""
        if self.form != "ground":
            return {}
        n_near = 2 * len(self.nearest_px)
        sizes = [("bins", 3 * (len(self.distance_edges_m) + 1)), ("pose", 3),
                 ("nearest", n_near), ("mount_nearest", n_near if self.mount_pose else 0),
                 ("blind", int(self.blind_strips))]
        out, start = {}, 0
        for name, n in sizes:
            if n:
                out[name] = (start, start + n)
            start += n
        return out

    @property
    def n_features(self) -> int:
        """Length of the feature vector."""
        if self.form == "ground":
            return max(stop for _, stop in self.blocks().values())
        return int(self.bins) * int(self.disparity_bins) + int(self.blind_strips)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k in _TUPLE_FIELDS:
            d[k] = list(d[k])
        return {"version": 1, **d}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FeatureSpec:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`InputError` naming them."""
        if not isinstance(data, dict):
            raise InputError(f"FeatureSpec.from_dict needs a mapping, got {type(data).__name__}")
        d = dict(data)
        version = d.pop("version", 1)
        if version != 1:
            raise InputError(f"FeatureSpec version {version!r} is not supported (expected 1)")
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InputError(f"FeatureSpec.from_dict: unknown keys {unknown}")
        return cls(**d)

    def digest(self) -> str:
        """Short stable hash of the spec (12 hex digits), equal for equal specs."""
        canon = self.to_dict()
        canon["tolerance_px"] = float(canon["tolerance_px"])
        for key in ("roughness_m", "corridor_m"):
            if canon[key] is not None:
                canon[key] = float(canon[key])
        if canon["corridor_m"] is None:
            del canon["corridor_m"]  # specs from before the option keep their digest
        for key, default in _LATER_FIELDS.items():
            if canon.get(key) == default:
                del canon[key]
        blob = json.dumps(canon, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:12]

    def describe(self) -> str:
        """One line for logs and error messages."""
        band = f"+-{self.tolerance_px:g} px" + (
            f" (or {self.roughness_m:g} m)" if self.roughness_m is not None else ""
        )
        if self.form == "ground":
            return (
                f"ground features: obstacle / floor / missing-floor shares in "
                f"{len(self.distance_edges_m) + 1} forward-distance bins (edges "
                f"{', '.join(f'{e:g}' for e in self.distance_edges_m)} m), heights "
                f"{self.height_m[0]:g}-{self.height_m[1]:g} m, corridor +-{self.corridor_m:g} m, floor "
                f"+-{self.floor_tolerance:.0%}, "
                + (f"support +-{self.support_tolerance:.0%}, " if self.support_tolerance else "")
                + (f"nearest {'/'.join(map(str, self.nearest_px))} px, " if self.nearest_px else "")
                + f"{self.blind_strips} blind strips, disparities "
                f"{self.min_disparity}..{self.min_disparity + self.disparity_range} [{self.digest()}]"
            )
        split = f" x {self.disparity_bins} disparity bins" if self.disparity_bins > 1 else ""
        if self.corridor_m is not None:
            split += f", corridor +-{self.corridor_m:g} m"
        return (
            f"{self.form} features: {self.bins} {'rows' if self.form == 'rows' else 'row strips'}"
            f"{split}, band {band}, disparities {self.min_disparity}..{self.min_disparity + self.disparity_range}"
            f" ({self.bins_per_px}/px), normalise={self.normalise} [{self.digest()}]"
        )


#: The first shipped model's spec (kept by name): 8 row strips x 3 disparity ranges (0-31, 32-63,
#: 64-95 px), area-normalised, +-2 px band, 96 disparities, counted inside a +-0.25 m driving
#: corridor. 96, not 64: on an OAK-D-like rig at 640x400 (f ~ 441 px, B = 75 mm) the paper's
#: 0.5 m threshold is a disparity of 66 px, and an obstacle nearer than 0.52 m would fall outside
#: a 64-disparity search and vanish from the v-disparity instead of standing out in it.
CORRIDOR_SPEC = FeatureSpec(disparity_range=96, bins=8, disparity_bins=3, corridor_m=0.25)


def paper_spec(rows: int = 400, disparity_range: int = 96) -> FeatureSpec:
    """Kostavelis et al.'s own features: per image row, the raw count of v-disparity pixels
    outside the +-2 px band, ``rows`` values (one per row of the map: resolution-bound)."""
    return FeatureSpec(form="rows", bins=int(rows), tolerance_px=2.0,
                       disparity_range=disparity_range, normalise="none")


#: The paper's per-row form at the robot's 640x400 and 96 disparities (Table 1 reproduction).
PAPER_SPEC = paper_spec(400, 96)

#: Features in the label's geometry (:func:`ground_features`): obstacle / floor / missing-floor
#: shares of the +-0.25 m corridor in 11 forward-distance bins, dense around 0.5 m, the fitted
#: floor's pose and support, and the blind share of 4 image strips: 40 values.
GROUND_SPEC = FeatureSpec(form="ground", bins=1, disparity_range=96, corridor_m=0.25,
                          distance_edges_m=(0.3, 0.4, 0.45, 0.5, 0.55, 0.6, 0.7, 0.85, 1.0, 1.5),
                          blind_strips=4)

#: GROUND_SPEC plus what the first ground model's errors asked for (models/MODEL_CARD.md):
#: obstacle points must stand on something (a far wall of repeating texture mismatched to a
#: near disparity floated in the 0.35-0.47 m bins) and the distance to the nearest 20 / 100 /
#: 400 obstacle and missing-floor pixels, 0 at 0.4 m .. 1 at 0.6 m and beyond: 46 values.
GROUND2_SPEC = FeatureSpec(form="ground", bins=1, disparity_range=96, corridor_m=0.25,
                           distance_edges_m=(0.3, 0.4, 0.45, 0.5, 0.55, 0.6, 0.7, 0.85, 1.0, 1.5),
                           blind_strips=4, support_tolerance=0.15, nearest_px=(20, 100, 400))

#: GROUND2_SPEC plus the nearest distances measured against the rig's nominal mounting (0.40 m,
#: 15 degrees down) as well as against the fitted floor (``mount_pose``): 52 values.
GROUND3_SPEC = FeatureSpec(form="ground", bins=1, disparity_range=96, corridor_m=0.25,
                           distance_edges_m=(0.3, 0.4, 0.45, 0.5, 0.55, 0.6, 0.7, 0.85, 1.0, 1.5),
                           blind_strips=4, support_tolerance=0.15, nearest_px=(20, 100, 400),
                           mount_pose=(0.40, 15.0))

#: The spec the shipped model uses: GROUND3_SPEC, chosen on the validation seed and 10-fold
#: (models/MODEL_CARD.md: 95.5 % against GROUND2_SPEC's 93.0 % on seed 9001, same data and settings).
DEFAULT_SPEC = GROUND3_SPEC


def offline_mask(
    vdisp_shape: tuple[int, int],
    ground: GroundLine,
    spec: FeatureSpec,
    calibration: StereoCalibration | None = None,
) -> np.ndarray:
    """(rows, bins) bool: v-disparity cells outside the ground band (all cells if no ground)."""
    rows, nb = vdisp_shape
    lo, hi = ground_band(
        ground, rows, spec.tolerance_px, roughness_m=spec.roughness_m, calibration=calibration
    )
    centres = spec.min_disparity + np.arange(nb, dtype=np.float64) / spec.bins_per_px
    return (centres[None, :] < lo[:, None]) | (centres[None, :] > hi[:, None])


def corridor_disparity(disp: np.ndarray, half_width_m: float,
                       calibration: StereoCalibration) -> np.ndarray:
    """``disp`` with every pixel outside the driving corridor set to INVALID.

    A pixel at column ``u`` with disparity ``d`` lies ``(u - cx) * B / D - B / 2`` metres to the
    right of the rig's centre (``D = d + doffs``; the map is the left camera's, half a baseline
    left of the centre: :mod:`perception.ground_frame`); it is kept when that is at most
    ``half_width_m`` either way.
    """
    disp = _check_disparity(disp, "disp")
    rows, cols = disp.shape
    calib = calibration if calibration.size == (cols, rows) else calibration.scaled(cols, rows)
    # |(u - cx) * DPP - D16 / 2| * B <= half_width * D16, with D16 = d16 + doffs * DPP
    d16 = disp.astype(np.float32) + np.float32(calib.doffs * fmt.DPP)
    du = (np.arange(cols, dtype=np.float32) - np.float32(calib.cx)) * np.float32(fmt.DPP)
    keep = ((np.abs(du[None, :] - 0.5 * d16) * np.float32(calib.baseline)
             <= np.float32(half_width_m) * d16) & (disp != fmt.INVALID))
    return np.where(keep, disp, np.int16(fmt.INVALID)).astype(fmt.DTYPE)


def compute_features(
    vdisp: np.ndarray,
    ground: GroundLine,
    spec: FeatureSpec,
    image_width: int,
    *,
    calibration: StereoCalibration | None = None,
) -> np.ndarray:
    """Traversability features: per row (or strip) the v-disparity counts outside the band.

    Parameters
    ----------
    vdisp : (rows, bins) integer
        Built with the spec's ``disparity_range``, ``min_disparity`` and ``bins_per_px``.
    ground : GroundLine
        When falsy the band is empty, so every counted pixel is off the ground: the features
        are then the rows' total counts (the scene looks maximally obstructed, which is the
        fail-safe reading of "no floor visible"). An empty map has zero features, which a
        classifier may read as free space: callers must also require ``bool(ground)`` before
        driving (the robot loop does).
    spec : FeatureSpec
    image_width : int
        Columns of the disparity map (normalisation).
    calibration : StereoCalibration, optional
        Needed when ``spec.roughness_m`` is set.

    Returns
    -------
    (spec.n_features,) float32
        Strip-major (then disparity bin) values; see :class:`FeatureSpec` for the scaling.
    """
    if spec.form == "ground":
        raise InputError("the 'ground' feature form needs the disparity map: use "
                         "TerrainAnalyzer.analyze or ground_features")
    vd = np.asarray(vdisp)
    if vd.ndim != 2:
        raise InputError(f"vdisp must be 2-D (rows, bins), got shape {vd.shape}")
    rows, nb = vd.shape
    if nb != spec.disparity_range * spec.bins_per_px:
        raise InputError(
            f"vdisp has {nb} bins but the spec wants {spec.disparity_range} x {spec.bins_per_px}"
        )
    if int(image_width) != image_width or image_width < 1:
        raise InputError(f"image_width must be a positive integer, got {image_width!r}")
    if spec.form == "rows" and rows != spec.bins:
        raise InputError(
            f"the 'rows' feature form was specified for {spec.bins} rows, the map has {rows} "
            "(use the 'binned' form to mix resolutions)"
        )
    if spec.form == "binned" and rows < spec.bins:
        raise InputError(f"cannot make {spec.bins} strips from {rows} rows")
    off = offline_mask(vd.shape, ground, spec, calibration)
    counts = np.where(off, vd, 0).astype(np.float64)
    # Disparity split: sum the bins of each of the spec's disparity ranges.
    if spec.disparity_bins > 1:
        edges = (np.arange(spec.disparity_bins + 1) * nb) // spec.disparity_bins
        per = np.add.reduceat(counts, edges[:-1], axis=1)
    else:
        per = counts.sum(axis=1, keepdims=True)
    if spec.form == "rows":
        strips, strip_rows = per, np.ones(rows)
    else:
        # Row r goes to strip floor(r * bins / rows): equal strips whatever the resolution.
        edges = (np.arange(spec.bins + 1) * rows) // spec.bins
        strips = np.add.reduceat(per, edges[:-1], axis=0)
        strip_rows = np.diff(edges).astype(np.float64)
    if spec.normalise == "width":
        strips = strips / float(image_width)
    elif spec.normalise == "area":
        strips = strips / (float(image_width) * strip_rows[:, None])
    return strips.ravel().astype(np.float32)


def blind_features(disp: np.ndarray, strips: int) -> np.ndarray:
    """Share of pixels without a disparity in ``strips`` horizontal strips (top first) of the
    image's central half of columns: what a surface nearer than the search range, a covered
    lens or a textureless view looks like -- "nothing seen", never "free space"."""
    rows, cols = disp.shape
    c0, c1 = cols // 4, cols - cols // 4
    invalid = (disp[:, c0:c1] == fmt.INVALID).sum(axis=1).astype(np.float64)
    edges = (np.arange(strips + 1) * rows) // strips
    per = np.add.reduceat(invalid, edges[:-1])
    return (per / (np.diff(edges) * float(c1 - c0))).astype(np.float32)


def ground_features(disp: np.ndarray, ground: GroundLine, spec: FeatureSpec,
                    calibration: StereoCalibration) -> np.ndarray:
    """The ``"ground"`` feature form: what the label asks, in the label's geometry.

    The label is "an obstacle standing in the robot's corridor, or missing ground there,
    nearer than 0.5 m along the ground". With the camera pose from the ground line, every
    pixel with a disparity inside the corridor (``spec.corridor_m``) is placed on the ground
    (:mod:`perception.ground_frame`) and counted, per forward-distance bin, as

    * obstacle: its 3-D point is ``spec.height_m`` above the floor (binned by its forward
      distance);
    * floor: within ``spec.floor_tolerance`` of the floor's disparity;
    * missing floor: farther than that (a hole, drop or stairs down), binned where its ray
      meets the floor -- where the floor should have been.

    Each count is a share of the image's pixels, square-rooted (a few pixels of a near object
    count, a wall does not drown everything). Three more values describe the fitted floor:
    the camera height (m) and pitch (rad) it implies and its support -- in front of a drop the
    line fits the lower floor, which reads as a camera mounted too high. Without a ground
    line the obstacle bins are 1 (the fail-safe reading: nothing is known to be floor) and the
    others 0.
    """
    from ..ground_frame import GroundFrame, ground_frame

    nb = len(spec.distance_edges_m) + 1
    n_near = 2 * len(spec.nearest_px) * (2 if spec.mount_pose else 1)
    frame = ground_frame(ground, calibration, disp.shape)
    if frame is None:
        out = np.zeros((3, nb), np.float64)
        out[0] = 1.0
        near = [0.0] * n_near  # fail-safe: nothing known free, all near
        return np.concatenate([out.ravel(), [0.0, 0.0, 0.0], near]).astype(np.float32)
    out, near = _frame_counts(disp, frame, spec)
    if spec.mount_pose:
        mount = GroundFrame(frame.calibration, spec.mount_pose[0], math.radians(spec.mount_pose[1]))
        near = np.concatenate([near, _frame_counts(disp, mount, spec)[1]])
    pose = [min(frame.height_m, 5.0), frame.pitch_rad, float(ground.score)]
    return np.concatenate([np.sqrt(out / float(disp.size)).ravel(), pose, near]).astype(np.float32)


def floor_nearest(disp: np.ndarray, pieces: Any, spec: FeatureSpec) -> np.ndarray:
    """The ``nearest_px`` distances of :func:`ground_features` (obstacles, then missing floor;
    scaled by ``nearest_range_m``) measured against a floor made of planes: ``pieces`` is a
    sequence of ``(GroundFrame, from_m, to_m)``, each plane holding the forward range (along
    the first plane) it names -- the robot's own floor up to where a slope meets it, the slope
    beyond. A pixel's row belongs to the piece where the first plane puts its central ray; an
    obstacle point to the piece its forward distance falls in. One piece over the whole range
    gives exactly what :func:`ground_features` gives for that frame. The robot measures its
    model's mount-frame block against the floor it tracks this way (``robot.pipeline``)."""
    return _frame_counts(disp, list(pieces), spec)[1]


def _frame_counts(disp: np.ndarray, frame: Any, spec: FeatureSpec) -> tuple[np.ndarray, np.ndarray]:
    """Obstacle / floor / missing-floor pixel counts per distance bin, (3, bins), and the
    scaled nearest distances of :func:`ground_features`, measured against ``frame``'s floor
    (or a list of pieces, see :func:`floor_nearest`). Long because the counts and the
    nearest distances share one pass over the corridor's pixels, per floor piece."""
    pieces = frame if isinstance(frame, list) else [(frame, -math.inf, math.inf)]
    frame = pieces[0][0]
    nb = len(spec.distance_edges_m) + 1
    out = np.zeros((3, nb), np.float64)
    edges = np.asarray(spec.distance_edges_m, np.float32)
    far = np.float32(max(3.0, 2 * float(edges[-1])))
    hw = np.float32(spec.corridor_m)
    # Only pixels that can fall in the corridor: their 3-D point (obstacles, floor) or the
    # point where their ray meets the floor (missing floor) within the half-width. Both tests
    # are per column / per row bounds, so the rest of the map is never converted.
    c = frame.calibration
    rows_n, cols_n = disp.shape
    # The corridor is about the rig's centre (GroundFrame's lateral), half a baseline right of
    # the columns' axis: the bounds take the wider side, hw + B/2, and the exact test follows.
    du = np.abs(np.arange(cols_n, dtype=np.float32) - np.float32(c.cx))
    wide = float(hw) + 0.5 * c.baseline
    need = du * np.float32(c.baseline * fmt.DPP / wide) - np.float32(c.doffs * fmt.DPP)
    half = np.zeros(rows_n, np.float32)
    for fr, _, _ in pieces:
        cp, sp = math.cos(fr.pitch_rad), math.sin(fr.pitch_rad)
        down = sp + (np.arange(rows_n, dtype=np.float64) - c.cy) / c.f * cp
        half = np.maximum(half, np.where(down > 1e-6, wide * c.f * down / fr.height_m,
                                         0.0).astype(np.float32))
    sel = (disp > 0) & ((disp.astype(np.float32) >= need[None, :]) | (du[None, :] <= half[:, None]))
    rows, cols = np.nonzero(sel)
    d = disp[rows, cols].astype(np.float32) / np.float32(fmt.DPP)
    fwd, lat, hgt = frame.points(rows, cols, d)
    # Floor / missing floor against the plane's disparity on each pixel's row.
    g, pf, pl = _plane_of_rows(frame, rows, cols)
    if len(pieces) > 1:
        reach = frame.plane_points(rows, np.full(rows.shape, int(round(c.cx))))[0]
        near_fwd = fwd.copy()
        for fr, lo_m, hi_m in pieces[1:]:
            on = (near_fwd >= lo_m) & (near_fwd < hi_m)
            f2, l2, h2 = fr.points(rows[on], cols[on], d[on])
            fwd[on], lat[on], hgt[on] = f2, l2, h2
            r_on = (reach >= lo_m) & (reach < hi_m)
            g2, pf2, pl2 = _plane_of_rows(fr, rows[r_on], cols[r_on])
            g[r_on], pf[r_on], pl[r_on] = g2, pf2, pl2
    lo, hi = spec.height_m
    obst = (np.abs(lat) <= hw) & (hgt >= lo) & (hgt <= hi) & (fwd > 0) & (fwd < far)
    if spec.support_tolerance:
        idx = np.flatnonzero(obst)
        obst[idx[~_supported(disp, frame, rows[idx], cols[idx], fwd[idx], spec.support_tolerance)]] = False
    out[0] = np.bincount(np.searchsorted(edges, fwd[obst]), minlength=nb)[:nb]
    ok = g > 0
    in_corr = ok & (np.abs(pl) <= hw) & (pf < far)
    tol = np.float32(spec.floor_tolerance)
    floor = in_corr & (np.abs(d - g) <= tol * g)
    missing = in_corr & (d < (1 - tol) * g)
    out[1] = np.bincount(np.searchsorted(edges, pf[floor]), minlength=nb)[:nb]
    out[2] = np.bincount(np.searchsorted(edges, pf[missing]), minlength=nb)[:nb]
    lo, hi = spec.nearest_range_m
    near = (np.clip((np.array(_nearest(fwd[obst], spec.nearest_px, hi)
                              + _nearest(pf[missing], spec.nearest_px, hi)) - lo) / (hi - lo), 0, 1)
            if spec.nearest_px else np.zeros(0))
    return out, near


def _plane_of_rows(frame: Any, rows: np.ndarray, cols: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The plane's disparity on each pixel's row (float32) and where each pixel's ray meets it."""
    c = frame.calibration
    p = frame.pitch_rad
    g = (c.baseline / frame.height_m * ((rows - c.cy) * math.cos(p) + c.f * math.sin(p))
         - c.doffs).astype(np.float32)
    pf, pl = frame.plane_points(rows, cols)
    return g, pf, pl


def _nearest(values: np.ndarray, counts: tuple[int, ...], cap: float) -> list[float]:
    """For each ``k`` of ``counts``, the ``k``-th smallest of ``values`` (at most ``cap``):
    how far ahead the nearest ``k`` pixels of a kind are reached."""
    out = []
    for k in counts:
        v = float(np.partition(values, k - 1)[k - 1]) if values.size >= k else cap
        out.append(min(v, cap))
    return out


def _supported(disp: np.ndarray, frame: Any, rows: np.ndarray, cols: np.ndarray,
               fwd: np.ndarray, tolerance: float) -> np.ndarray:
    """Which obstacle points stand on something (see ``FeatureSpec.support_tolerance``).

    A point ``fwd`` metres ahead is checked a quarter, half and three quarters down and at the
    row where the floor at
    ``fwd`` is seen (the image's last rows when that is below the view): on each of those rays
    every real surface is nearer than the point at ``fwd`` on it, so the map must show at least
    that disparity (less the tolerance) in the 9 rows above, or nothing (blind). A mismatch
    floating above the floor fails where the floor behind shows through.
    """
    c = frame.calibration
    n_rows = disp.shape[0]
    cp, sp, h = math.cos(frame.pitch_rad), math.sin(frame.pitch_rad), frame.height_m
    f = np.maximum(fwd.astype(np.float64), 1e-3)
    base = c.cy + c.f * (h * cp - f * sp) / (f * cp + h * sp)
    base = np.clip(base, rows, n_rows - 1)
    kernel = np.ones((9, 1), np.uint8)
    top = cv2.dilate(disp, kernel, anchor=(0, 8))  # max of the 9 rows ending at each row
    ok = np.ones(rows.shape, bool)
    for t in (0.25, 0.5, 0.75, 1.0):
        r = np.rint(rows + t * (base - rows)).astype(np.int64)
        ry = (r - c.cy) / c.f
        want = c.f * c.baseline * (cp - ry * sp) / f - c.doffs
        seen = top[r, cols]
        ok &= (seen == fmt.INVALID) | (seen >= (1.0 - tolerance) * want * fmt.DPP)
    return ok
