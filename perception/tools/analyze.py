"""``stereotrav analyze``: matcher + terrain stages on one pair, with pictures and JSON.

Runs :class:`~perception.stereo.StereoMatcher` and :class:`~perception.terrain.TerrainAnalyzer`
on a rectified pair and writes the figures of Kostavelis et al. (Fig. 5/6) that a person reads
faster than numbers: the reference image with obstacle pixels in red (below-ground pixels in
magenta, ground in faint green), the sparse disparity map, the v-disparity image with the ground
line and its tolerance band, and the per-row feature histogram, plus a side-by-side summary.

With a model installed, the JSON also carries ``"verdict"``: what the robot loop would decide on
this pair alone, computed by the robot's own pipeline (found through the ``stereotrav.verdict``
entry point, so perception imports nothing from ``robot``; see ``robot/verdict.py`` for the rig
assumptions without a calibration).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..calibration import StereoCalibration
from ..errors import InputError, PerceptionError
from ..terrain import (
    LABEL_GROUND,
    LABEL_NEGATIVE,
    LABEL_OBSTACLE,
    FeatureSpec,
    TerrainAnalyzer,
    TerrainResult,
    compute_features,
    label_pixels,
)
from .images import preview_image, read_image

__all__ = ["PairAnalysis", "analyze_pair", "load_calibration_file", "pair_verdict", "register",
           "render_figures"]

VERDICT_ENTRY_POINT_GROUP = "stereotrav.verdict"


def pair_verdict(left: np.ndarray, right: np.ndarray, calibration: StereoCalibration | None,
                 **options: Any) -> dict[str, Any]:
    """The robot's single-frame verdict on a pair, from the installed ``stereotrav.verdict``
    provider: ``{"traversable", "classifier", "decision", "vetoes", ...}``.

    Raises :class:`InputError` when no provider is installed."""
    import importlib
    from importlib.metadata import entry_points

    eps = list(entry_points(group=VERDICT_ENTRY_POINT_GROUP))
    if not eps:
        raise InputError("no verdict provider installed (entry point group "
                         f"{VERDICT_ENTRY_POINT_GROUP!r}; the robot package provides one)")
    module, _, attr = eps[0].value.partition(":")
    fn = getattr(importlib.import_module(module), attr)
    return fn(left, right, calibration, **options)


def format_verdict(v: dict[str, Any]) -> str:
    """A verdict in one line."""
    why = f" (vetoes: {', '.join(v['vetoes'])})" if v.get("vetoes") else ""
    return (f"verdict: {'GO' if v['traversable'] else 'STOP'}{why}; classifier "
            f"{'go' if v['classifier'] else 'stop'} (decision {v['decision']:+.3f}); "
            f"rig {v.get('rig', '?')}, vetoes checked: {', '.join(v.get('vetoes_checked', []))}")


def load_calibration_file(
    path: str | Path, image_size: tuple[int, int] | None = None
) -> StereoCalibration:
    """Load a calibration in any format :mod:`perception.calibration_io` reads; ``path`` may be
    ``left.yaml,right.yaml`` (two ROS camera_info files). ``image_size`` (w, h) of the images
    fills in formats that do not store one (KITTI ``calib.txt``) and is checked against the rest."""
    from ..calibration_io import load_calibration

    return load_calibration(path, image_size=image_size)


@dataclass(frozen=True)
class PairAnalysis:
    """One pair's matcher output and terrain result."""

    left: np.ndarray
    disp: np.ndarray
    result: TerrainResult
    match_ms: float
    calibration: StereoCalibration | None
    confidence: np.ndarray | None = None  # certainty ratio as uint8 (StereoMatcher.match_with_confidence)

    def to_json(self) -> dict[str, Any]:
        r = self.result
        ground = r.ground.to_dict()
        if r.ground and self.calibration is not None:
            h, p = r.ground.camera_pose(_calib_for(self))
            ground["camera_height_m"] = round(h, 4)
            ground["camera_pitch_deg"] = round(math.degrees(p), 3)
        return {
            "ground": ground,
            "obstacle_fraction": r.obstacle_fraction,
            "valid_fraction": r.valid_fraction,
            "features": [float(x) for x in r.features],
            "feature_spec": {**r.spec.to_dict(), "digest": r.spec.digest()},
            "image_size": [int(self.disp.shape[1]), int(self.disp.shape[0])],
            "timings_ms": {"match": self.match_ms, **r.timings_ms},
        }


def analyze_pair(
    left: np.ndarray,
    right: np.ndarray,
    spec: FeatureSpec,
    calibration: StereoCalibration | None = None,
    *,
    min_disparity: int | None = None,
    height_m: tuple[float, float] = (0.05, 2.0),
    pitch_deg: tuple[float, float] = (-15.0, 40.0),
) -> PairAnalysis:
    """Match a rectified pair and analyse its terrain (one frame: no tracking prior).

    ``height_m`` and ``pitch_deg`` bound the camera pose the ground search allows when a
    calibration is given (see :meth:`perception.terrain.GroundParams.from_camera`).
    """
    from ..stereo import StereoMatcher, StereoParams, prepare_pair

    params = StereoParams(
        min_disparity=spec.min_disparity if min_disparity is None else min_disparity,
        disparity_range=spec.disparity_range,
    )
    left_g, right_g = prepare_pair(left, right, params)
    if calibration is not None:
        calibration.check_image_size(left_g.shape[1], left_g.shape[0])
    t0 = time.perf_counter()
    disp, confidence = StereoMatcher(params).match_with_confidence(left_g, right_g)
    match_ms = (time.perf_counter() - t0) * 1e3
    result = TerrainAnalyzer(
        spec, calibration, track=False, height_m=height_m, pitch_deg=pitch_deg
    ).analyze(disp)
    return PairAnalysis(left_g, disp, result, match_ms, calibration, confidence)


# ---------------------------------------------------------------------------------------------
# Pictures
# ---------------------------------------------------------------------------------------------

_RED, _MAGENTA, _GREEN, _YELLOW = (0, 0, 255), (255, 0, 255), (0, 200, 0), (0, 220, 255)


def _obstacle_picture(left: np.ndarray, labels: np.ndarray) -> np.ndarray:
    img = cv2.cvtColor(left, cv2.COLOR_GRAY2BGR)
    out = img.copy()
    for lab, colour, alpha in (
        (LABEL_GROUND, _GREEN, 0.25), (LABEL_OBSTACLE, _RED, 0.75), (LABEL_NEGATIVE, _MAGENTA, 0.75),
    ):
        sel = labels == lab
        if sel.any():
            out[sel] = (img[sel] * (1 - alpha) + np.array(colour) * alpha).astype(np.uint8)
    return out


def _vdisparity_picture(pa: PairAnalysis, scale: int) -> np.ndarray:
    r = pa.result
    vd = r.vdisp.astype(np.float32)
    rows, nb = vd.shape
    # Log counts, saturated at the 99.5th percentile of the occupied cells so faint lines show.
    lg = np.log1p(vd)
    occupied = lg[lg > 0]
    top = float(np.percentile(occupied, 99.5)) if occupied.size else 1.0
    grey = np.clip(lg / max(top, 1e-6) * 255, 0, 255).astype(np.uint8)
    img = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    img = cv2.resize(img, (nb * scale, rows), interpolation=cv2.INTER_NEAREST)
    if r.ground:
        spec = r.spec

        def x_of(d: np.ndarray) -> np.ndarray:
            return ((d - spec.min_disparity) * spec.bins_per_px + 0.5) * scale

        vs = np.arange(rows, dtype=np.float64)
        g = r.ground.disparity_at(vs)
        lo, hi = r.band
        # The band as a translucent green strip (the cells it holds are not features), the
        # line itself one pixel wide so the data under it stays visible.
        xs = np.arange(nb * scale, dtype=np.float64)[None, :]
        x_lo, x_hi = x_of(lo)[:, None], x_of(hi)[:, None]
        inside = (xs >= x_lo - scale / 2) & (xs <= x_hi + scale / 2)
        img[inside] = (0.65 * img[inside] + 0.35 * np.array(_GREEN)).astype(np.uint8)
        ok = np.isfinite(g) & (g >= spec.min_disparity - 1)
        pts = np.stack([x_of(g[ok]), vs[ok]], axis=1).round().astype(np.int32)
        if len(pts) >= 2:
            cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, (0, 255, 0), 1, cv2.LINE_AA)
    label = "v-disparity" + ("" if r.ground else " (no ground)")
    cv2.putText(img, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, _YELLOW, 1, cv2.LINE_AA)
    return img


def _calib_for(pa: PairAnalysis) -> StereoCalibration | None:
    """The analysis's calibration at the size of its disparity map (None without one)."""
    cal = pa.calibration
    if cal is not None and cal.size != (pa.disp.shape[1], pa.disp.shape[0]):
        cal = cal.scaled(pa.disp.shape[1], pa.disp.shape[0])
    return cal


def _feature_picture(pa: PairAnalysis, width: int = 200) -> np.ndarray:
    r = pa.result
    rows = r.vdisp.shape[0]
    # The paper's per-row histogram (counts outside the band per scanline), whatever the spec.
    per_row_spec = FeatureSpec(
        form="rows", bins=rows, tolerance_px=r.spec.tolerance_px,
        disparity_range=r.spec.disparity_range, min_disparity=r.spec.min_disparity,
        normalise="none", bins_per_px=r.spec.bins_per_px, roughness_m=r.spec.roughness_m,
    )
    x = compute_features(r.vdisp, r.ground, per_row_spec, pa.disp.shape[1], calibration=_calib_for(pa))
    img = np.full((rows, width, 3), 255, np.uint8)
    top = max(float(x.max()), 1.0)
    lengths = np.round(x / top * (width - 1)).astype(int)
    for v in np.flatnonzero(lengths):
        img[v, : lengths[v]] = (60, 60, 200)
    cv2.putText(img, f"off-band per row (max {int(top)})", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.38,
                (0, 0, 0), 1, cv2.LINE_AA)
    return img


def render_figures(pa: PairAnalysis, out_dir: str | Path, stem: str) -> dict[str, Path]:
    """Write the pictures of one analysis; returns ``name -> path``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    r = pa.result
    labels = label_pixels(
        pa.disp, r.ground, r.spec.tolerance_px, roughness_m=r.spec.roughness_m,
        calibration=_calib_for(pa),
    )
    pics = {
        "obstacles": _obstacle_picture(pa.left, labels),
        "disparity": preview_image(pa.disp, r.spec.min_disparity + r.spec.disparity_range),
        "vdisparity": _vdisparity_picture(pa, scale=4),
        "features": _feature_picture(pa),
    }
    pics["summary"] = np.hstack([pics["obstacles"], pics["disparity"], pics["vdisparity"], pics["features"]])
    if pa.confidence is not None:
        pics["confidence"] = pa.confidence  # grey: 64 = certainty ratio 1, 255 = 4 or more
    paths = {}
    for name, img in pics.items():
        p = out / f"{stem}_{name}.png"
        if not cv2.imwrite(str(p), img):
            raise InputError(f"cannot write {p}")
        paths[name] = p
    return paths


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------


def _stem(path: str) -> str:
    name = Path(path).stem
    for suffix in ("_left", "-left", "_l", "left"):
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)].rstrip("_-")
    return name


def _range(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO,HI (two numbers), got {text!r}") from None
    if not lo < hi:
        raise argparse.ArgumentTypeError(f"expected LO < HI, got {text!r}")
    return (lo, hi)


def _frame_from_camera(url: str, index: int, timeout: float):
    """The ``index``-th frame of a camera (0 = the first), with the camera's calibration."""
    from .. import camera as cam
    from ..errors import CameraTimeout

    with cam.open_camera(url) as source:
        frame = None
        for _ in range(index + 1):
            frame = source.read(timeout=timeout)
            if frame is None:
                raise CameraTimeout(f"no frame from {url} within {timeout:.1f} s")
        return frame, source.camera_info.calibration


#: ``analyze --camera URL --live`` is served by the robot package (the live view needs the
#: classifier and the loop's views); it registers ``fn(args) -> int`` here when its commands
#: are loaded, so perception imports nothing from robot.
LIVE_HOOK = None


def _verdict(left: np.ndarray, right: np.ndarray, calib: StereoCalibration | None,
             args: argparse.Namespace) -> dict[str, Any]:
    """The verdict on the pair as given (the robot's own matcher and feature spec, not this
    command's analysis options). A model that cannot be loaded is a one-line error."""
    options: dict[str, Any] = {}
    if args.model:
        options["model"] = args.model
    if args.mount:
        options["mount"] = args.mount
    try:
        return pair_verdict(left, right, calib, **options)
    except PerceptionError:
        raise
    except Exception as exc:  # the model's own typed errors (models.errors) name the problem
        if type(exc).__module__.startswith("models"):
            raise InputError(f"verdict: {exc}") from None
        raise


def _mount(text: str) -> tuple[float, float]:
    h, p = _range_pair(text)
    if not h > 0:
        raise argparse.ArgumentTypeError(f"mount height must be > 0 m, got {h}")
    return (h, p)


def _range_pair(text: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two numbers A,B, got {text!r}") from None
    return (a, b)


def _cmd_analyze(args: argparse.Namespace) -> int:
    if getattr(args, "live", False):
        if not args.camera:
            raise InputError("--live needs --camera URL")
        if LIVE_HOOK is None:
            raise InputError("--live needs the robot package (stereotrav's robot/)")
        return int(LIVE_HOOK(args))
    left, right, color, camera_calib = _read_pair(args)
    spec = _spec_from_args(args, left)
    size = (int(left.shape[1]), int(left.shape[0]))
    calib = load_calibration_file(args.calib, size) if args.calib else camera_calib
    if spec.roughness_m is not None and calib is None:
        raise InputError("--roughness needs --calib (metres are converted with the calibration)")
    if calib is None and (args.camera_height or args.pitch):
        raise InputError("--camera-height and --pitch need --calib")
    pa = analyze_pair(
        left, right, spec, calib,
        height_m=args.camera_height or (0.05, 2.0), pitch_deg=args.pitch or (-15.0, 40.0),
    )
    report = pa.to_json()
    if not args.no_verdict:
        report["verdict"] = _verdict(left, right, calib, args)
    # Colour + depth fusion map (perception.fusion): summary in the JSON, overlay picture.
    from .fusion_eval import fusion_report

    reference = (read_image(args.color, cv2.IMREAD_COLOR) if args.color
                 else color if color is not None else pa.left)
    report["fusion"], fusion_files = fusion_report(
        reference, pa.disp, pa.result, calib, args.output, _stem(args.left))
    if args.output:
        paths = render_figures(pa, args.output, _stem(args.left))
        paths.update(fusion_files)
        jpath = Path(args.output) / f"{_stem(args.left)}.json"
        jpath.write_text(json.dumps(report, indent=1))
        report["files"] = {k: str(v) for k, v in paths.items()}
    if args.json:
        print(json.dumps(report))
    else:
        _print_summary(pa, report)
    return 0


def _read_pair(args: argparse.Namespace):
    """``(left, right, colour or None, the camera's calibration or None)`` from the image files
    or from ``--camera`` (whose frame then names the outputs, ``args.left``)."""
    if args.camera:
        if args.left or args.right:
            raise InputError("give either LEFT RIGHT or --camera URL, not both")
        frame, camera_calib = _frame_from_camera(args.camera, args.frame, args.camera_timeout)
        args.left = f"frame_{frame.seq:06d}"
        return frame.left, frame.right, frame.color, camera_calib
    if args.left and args.right:
        return read_image(args.left), read_image(args.right), None, None
    raise InputError("analyze needs LEFT RIGHT image files or --camera URL")


def _spec_from_args(args: argparse.Namespace, left: np.ndarray) -> FeatureSpec:
    """The feature spec of the analysis (``--form rows``: one bin per image row, raw counts)."""
    rows_form = args.form == "rows"
    return FeatureSpec(
        form=args.form,
        bins=left.shape[0] if rows_form else (args.bins or 32),
        tolerance_px=args.tolerance, disparity_range=args.disparity_range,
        min_disparity=args.min_disparity, normalise="none" if rows_form else "area",
        bins_per_px=args.bins_per_px, roughness_m=args.roughness,
    )


def _print_summary(pa: PairAnalysis, report: dict[str, Any]) -> None:
    """The analysis in a few lines (without ``--json``)."""
    g = pa.result.ground
    line = (f"ground d = {g.slope:.4f} * v + {g.intercept:.2f} (score {g.score:.2f})"
            if g else f"no ground: {g.reason}")
    print(f"{line}; obstacles {report['obstacle_fraction']:.1%} of pixels with a disparity;"
          f" terrain {pa.result.timings_ms['total']:.1f} ms, match {pa.match_ms:.0f} ms")
    fu = report["fusion"]
    st = fu["steering"]
    print(f"fusion: {fu['fractions']['obstacle']:.1%} obstacle, "
          f"{fu['fractions']['traversable']:.1%} traversable, "
          f"{fu['fractions']['unknown']:.1%} unknown"
          + (f"; best heading {st['best_heading_rad']:+.2f} rad "
             f"({st['best_free_m']:.2f} m free), {st['free_ahead_m']:.2f} m free ahead"
             if st else (f" ({fu['reason']})" if fu["reason"] else "")))
    if "verdict" in report:
        print(format_verdict(report["verdict"]))
    for k, p in report.get("files", {}).items():
        print(f"wrote {p}")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "analyze", help="v-disparity terrain analysis of one rectified pair (pictures + JSON)"
    )
    p.add_argument("left", nargs="?", help="left (reference) rectified image")
    p.add_argument("right", nargs="?", help="right rectified image")
    p.add_argument("--camera", metavar="URL",
                   help="analyze a frame from a camera instead (oak://, v4l2://, replay://, sim://);"
                        " its calibration is used unless --calib is given")
    p.add_argument("--frame", type=int, default=0, help="with --camera: which frame (default 0)")
    p.add_argument("--camera-timeout", type=float, default=5.0, help="with --camera: seconds per frame")
    p.add_argument("--live", action="store_true",
                   help="with --camera: analyze every frame and serve the live view and status "
                        "page (as 'run --live') until the camera ends or Ctrl-C")
    p.add_argument("--live-port", type=int, default=8765, help="Foxglove WebSocket port (default 8765)")
    p.add_argument("--live-host", metavar="ADDR", help="interface to listen on (default 127.0.0.1)")
    p.add_argument("--web-port", type=int, default=8080, help="status page port (default 8080)")
    p.add_argument("--live-frames", type=int, default=None, metavar="N",
                   help="with --live: stop after N frames")
    p.add_argument("--calib", help="calibration: any format perception.calibration_io reads "
                   "(KITTI calib.txt takes the size from the images), or LEFT.yaml,RIGHT.yaml "
                   "(two ROS camera_info files)")
    p.add_argument("-o", "--output", metavar="DIR", help="write the pictures and JSON here")
    p.add_argument("--color", help="colour left image (BGR, registered to LEFT) for the fusion map;"
                   " default: the grey left image")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--disparity-range", type=int, default=64, help="number of disparities (default 64)")
    p.add_argument("--min-disparity", type=int, default=0, help="smallest disparity (default 0)")
    p.add_argument("--tolerance", type=float, default=2.0, help="band half-width, px of disparity (default 2)")
    p.add_argument("--roughness", type=float, default=None,
                   help="also allow steps up/down of this many metres (needs --calib)")
    p.add_argument("--form", choices=("binned", "rows"), default="binned",
                   help="feature form in the JSON (default binned: 32 strips, area-normalised)")
    p.add_argument("--bins", type=int, default=0, help="strips for the binned form (default 32)")
    p.add_argument("--bins-per-px", type=int, default=1, choices=(1, 2, 4, 8, 16),
                   help="sub-pixel v-disparity bins per pixel of disparity (default 1)")
    p.add_argument("--camera-height", type=_range, metavar="LO,HI",
                   help="camera height above the ground, metres (with --calib; default 0.05,2)")
    p.add_argument("--pitch", type=_range, metavar="LO,HI",
                   help="downward camera pitch, degrees (with --calib; default -15,40)")
    v = p.add_argument_group("verdict (the robot's single-frame stop/go on this pair)")
    v.add_argument("--model", default=None,
                   help="traversability model for the verdict (default: the shipped one)")
    v.add_argument("--mount", type=_mount, default=None, metavar="HEIGHT_M,PITCH_DEG",
                   help="camera mounting on the robot: enables the floor-below-the-robot check "
                        "(without --calib the assumed rig's 0.40,15 is used)")
    v.add_argument("--no-verdict", action="store_true", help="skip the verdict")
    p.set_defaults(func=_cmd_analyze)
