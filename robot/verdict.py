"""The robot's stop/go verdict on single frames, outside the robot loop.

Two uses of the same :class:`~robot.pipeline.PerceptionPipeline` code path the loop runs:

* :func:`pair_verdict`: one rectified pair, for ``stereotrav analyze --json`` (perception
  imports nothing from ``robot``: the analyze command finds this function through the
  ``stereotrav.verdict`` entry point);
* :func:`evaluate_folder` / ``stereotrav evaluate-robot``: a labelled folder, classifier alone
  and classifier + vetoes, false go / false stop, which veto fired on what.

Rig assumptions: a calibration gives the intrinsics and baseline; the vetoes that need the
camera's *mounting* (the floor the robot stands on, see :class:`~robot.pipeline.VetoParams`)
run only when ``mount`` is given. Without a calibration the verdict assumes the simulator's
OAK-D-like rig (:data:`ASSUMED_RIG`: 72 degree horizontal field of view, 7.5 cm baseline,
principal point at the image centre, scaled to the image; mounted 0.40 m up, pitched 15 degrees
down) and says so (``"rig": "assumed"``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from perception.calibration import StereoCalibration

from .pipeline import PerceptionOutput, PerceptionPipeline, VetoParams

__all__ = ["ASSUMED_RIG", "AssumedRig", "evaluate_folder", "pair_verdict", "verdict_of"]


@dataclass(frozen=True)
class AssumedRig:
    """The rig a verdict assumes when it is given no calibration."""

    hfov_deg: float = 72.0
    baseline_m: float = 0.075
    mount_height_m: float = 0.40
    mount_pitch_deg: float = 15.0

    def calibration(self, width: int, height: int) -> StereoCalibration:
        f = (width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)
        return StereoCalibration(f=f, cx=width / 2.0, cy=height / 2.0 - 1.0,
                                 baseline=self.baseline_m, width=int(width), height=int(height),
                                 source="assumed rig (stereotrav verdict)")

    def describe(self) -> str:
        return (f"assumed rig: hfov {self.hfov_deg:g} deg, baseline {self.baseline_m:g} m, "
                f"principal point at the centre; mounted {self.mount_height_m:g} m up, "
                f"pitched {self.mount_pitch_deg:g} deg down")


ASSUMED_RIG = AssumedRig()


def verdict_of(out: PerceptionOutput) -> dict[str, Any]:
    """The ``verdict`` object of one frame's output: ``traversable == classifier and not
    vetoes``."""
    def num(x: float) -> float | None:
        return round(float(x), 4) if math.isfinite(x) else None

    return {
        "traversable": bool(out.traversable),
        "classifier": bool(out.classifier_traversable),
        "decision": round(float(out.decision), 6),
        "vetoes": list(out.vetoes),
        "vetoes_checked": list(out.vetoes_checked),
        "obstacle_m": num(out.corridor_clear_m),
        "missing_ground_m": num(out.negative_clear_m),
    }


def make_pipeline(calibration: StereoCalibration | None, size: tuple[int, int], *,
                  model: str | Path | None = None,
                  mount: tuple[float, float] | None = None,
                  spec: Any = None) -> tuple[PerceptionPipeline, str]:
    """A single-frame pipeline (no fusion) and a word saying where its rig came from.

    ``spec`` is the feature spec perception runs with; by default the one the model file names
    (the shipped model's is ``DEFAULT_SPEC``). A model whose spec differs is refused
    (:class:`models.errors.ModelSpecMismatch`)."""
    from models.runtime import TraversabilityClassifier, read_model_info
    from perception.terrain import FeatureSpec

    from .config import shipped_model_path

    rig = "calibration"
    if calibration is None:
        calibration = ASSUMED_RIG.calibration(*size)
        mount = mount or (ASSUMED_RIG.mount_height_m, ASSUMED_RIG.mount_pitch_deg)
        rig = "assumed"
    path = Path(model) if model else shipped_model_path()
    if spec is None:
        spec = FeatureSpec.from_dict(read_model_info(path).feature_spec)
    clf = TraversabilityClassifier.load(path, spec)
    vp = VetoParams(mount_height_m=mount[0], mount_pitch_deg=mount[1]) if mount else VetoParams()
    return PerceptionPipeline(calibration, clf, spec, fuse=False, vetoes=vp), rig


def pair_verdict(left: np.ndarray, right: np.ndarray, calibration: StereoCalibration | None,
                 *, model: str | Path | None = None,
                 mount: tuple[float, float] | None = None) -> dict[str, Any]:
    """What the robot loop would decide on this pair alone (a fresh pipeline: no tracking)."""
    from perception.camera import Frame

    pipe, rig = make_pipeline(calibration, (left.shape[1], left.shape[0]), model=model,
                              mount=mount)
    out = pipe.process(Frame(left, right, 0, 0.0, 0.0), fuse=False)
    v = verdict_of(out)
    v["rig"] = rig
    if rig == "assumed":
        v["rig_assumption"] = ASSUMED_RIG.describe()
    v["mount"] = None if pipe.veto_params.mount_height_m is None else [
        pipe.veto_params.mount_height_m, pipe.veto_params.mount_pitch_deg]
    return v


# ---------------------------------------------------------------------------------------------
# A labelled folder
# ---------------------------------------------------------------------------------------------


def evaluate_folder(data: str | Path, *, model: str | Path | None = None,
                    mount: tuple[float, float] | None = None, cache: str | Path | None = None,
                    progress: bool = True, veto_params: VetoParams | None = None,
                    spec: Any = None) -> dict[str, Any]:
    """Run the single-frame pipeline over every pair of a labelled folder.

    The matcher's output is read from / written to the disparity cache
    (:func:`models.dataset.cached_disparity`), then handed to the pipeline as the frame's
    disparity: the terrain, classifier and veto stages are exactly the loop's.
    """
    from models.dataset import cached_disparity, disparity_cache_dir, read_folder, read_pair
    from perception.camera import Frame

    folder = read_folder(data)
    calib = StereoCalibration.from_dict(folder.calibration)
    pipe, rig = make_pipeline(calib, calib.size, model=model, mount=mount, spec=spec)
    if veto_params is not None:
        pipe.veto_params = veto_params
    disp_cache = disparity_cache_dir(cache)
    rows: list[dict[str, Any]] = []
    scenes = folder.scenes
    it: Any = scenes
    if progress:
        from tqdm import tqdm

        it = tqdm(scenes, desc=f"verdicts {folder.root.name}", unit="scene", file=sys.stderr)
    for s in it:
        left, right = read_pair(s)
        disp = cached_disparity(pipe.matcher, left, right, disp_cache)
        pipe.reset()
        out = pipe.process(Frame(left, right, 0, 0.0, 0.0, disparity=disp), fuse=False)
        rows.append({"scene_id": s.scene_id, "label": int(s.label), "distance_m": s.distance_m,
                     "kind": s.columns.get("obstacle_kind", ""),
                     "ground_kind": s.columns.get("ground_kind", ""), **verdict_of(out)})
    return {"data": str(folder.root), "n": len(rows), "rig": rig,
            "mount": list(mount) if mount else None, "scenes": rows}


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Accuracy, false go (GO on a blocked scene) and false stop, classifier and verdict."""
    y = np.array([r["label"] for r in rows])
    out: dict[str, Any] = {"n": len(rows), "blocked": int((y == 0).sum()), "clear": int((y == 1).sum())}
    for key in ("classifier", "traversable"):
        p = np.array([r[key] for r in rows], dtype=bool)
        fg = int((p & (y == 0)).sum())
        fs = int((~p & (y == 1)).sum())
        out[key] = {"accuracy": float((p == (y == 1)).mean()), "false_go": fg,
                    "false_go_rate": fg / max(1, int((y == 0).sum())), "false_stop": fs,
                    "false_stop_rate": fs / max(1, int((y == 1).sum()))}
    fired: dict[str, list[int]] = {}
    for r in rows:
        for v in r["vetoes"]:
            fired.setdefault(v, [0, 0])[r["label"]] += 1
    out["vetoes_fired"] = {k: {"blocked": a, "clear": b} for k, (a, b) in sorted(fired.items())}
    return out


def _cmd_evaluate_robot(args: argparse.Namespace) -> int:
    try:  # typed errors (a missing model, an unreadable scene) end in robot.cli.main
        from models.runtime import load_spec

        mount = tuple(args.mount) if args.mount else None
        spec = None if args.spec is None else load_spec(args.spec)
        res = evaluate_folder(args.data, model=args.model, mount=mount, cache=args.cache,
                              progress=not args.no_progress, spec=spec)
    except ValueError as exc:  # a bad label or folder layout: not a typed error
        print(f"stereotrav evaluate-robot: {exc}", file=sys.stderr)
        return 2
    s = summarise(res["scenes"])
    print(f"{s['n']} scenes ({s['blocked']} blocked, {s['clear']} clear) from {res['data']}; "
          f"mount {res['mount'] or 'not given: mount vetoes off'}")
    for key, name in (("classifier", "classifier alone"), ("traversable", "classifier + vetoes")):
        r = s[key]
        print(f"{name}: accuracy {100 * r['accuracy']:.2f} %")
        print(f"{name}: false go {100 * r['false_go_rate']:.2f} % ({r['false_go']}/{s['blocked']})")
        print(f"{name}: false stop {100 * r['false_stop_rate']:.2f} % ({r['false_stop']}/{s['clear']})")
    for k, v in s["vetoes_fired"].items():
        print(f"veto {k}: fired on {v['blocked']} blocked, {v['clear']} clear scenes")
    wrong = [r for r in res["scenes"] if r["traversable"] and r["label"] == 0]
    for r in wrong:
        print(f"  false go {r['scene_id']}: {r['kind'] or '-'} at {r['distance_m']:.3f} m on "
              f"{r['ground_kind']}, decision {r['decision']:+.3f}, obstacle_m {r['obstacle_m']}, "
              f"missing_ground_m {r['missing_ground_m']}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({**res, "summary": s}, indent=1, default=str) + "\n")
        print(f"wrote {args.json}")
    return 0


def _pair(text: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HEIGHT_M,PITCH_DEG, got {text!r}") from None
    if not a > 0:
        raise argparse.ArgumentTypeError(f"mount height must be > 0, got {a}")
    return (a, b)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate-robot",
                       help="the robot's single-frame verdict (classifier + vetoes) over a labelled folder")
    p.add_argument("--data", required=True, type=Path, help="labelled folder")
    p.add_argument("--model", type=Path, default=None, help="MODEL.onnx (default: the shipped model)")
    p.add_argument("--mount", type=_pair, default=None, metavar="HEIGHT_M,PITCH_DEG",
                   help="camera mounting (enables the floor-below-the-robot veto), e.g. 0.40,15")
    p.add_argument("--spec", default=None,
                   help="feature spec perception runs with: a name (ground3, ground2, ...) or a "
                        "FeatureSpec JSON file (default: the one the model file names)")
    p.add_argument("--cache", type=Path, default=None,
                   help="cache root (default $STEREOTRAV_CACHE or ~/.cache/stereotrav)")
    p.add_argument("--json", type=Path, default=None, help="also write per-scene verdicts as JSON")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_evaluate_robot)
