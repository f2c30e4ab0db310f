"""Measuring the colour/depth fusion: per-pixel scores against sim ground truth.

``stereotrav fusion-eval DIR`` runs matcher -> :class:`perception.terrain.TerrainAnalyzer` ->
:func:`perception.fusion.fuse` on every scene of a dataset in the sim layout (contract 1:
``labels.csv``, ``calibration.json``, ``scenes/<id>_{left,right,color,mask,disp}.png``) and
scores, per pixel, the obstacle class of the fused map and of the depth-only obstacle image
against ``_mask.png`` (obstacle = codes 2 and 3; only pixels whose code is 1, 2 or 3 count, so
sky and the void beyond the terrain are left out). Both maps come from the same disparity and
ground line, so the difference is the fusion alone. Scenes without a mask (a folder of real
``<name>_left.png``/``_right.png`` pairs) get overlays only. Its timing benchmark,
``stereotrav bench fusion``, is :mod:`perception.tools.bench_fusion`.
"""

from __future__ import annotations

import argparse
import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .. import disparity as fmt
from ..calibration import StereoCalibration
from ..errors import InputError
from ..fusion import FusionParams, Traversability, TraversabilityFuser, fuse, overlay

__all__ = ["Counts", "score", "depth_only_classes", "evaluate", "register", "fusion_report"]

MATCHERS = ("sgbm", "bm", "kostavelis", "gt")

#: Scene subsets of a sim dataset, read from its ``scenes.jsonl`` (the rendered scene specs).
#: ``rough-low``: rough terrain, and the obstacle in the robot's corridor (if any) at most
#: :data:`LOW_OBSTACLE_M` tall; ``flat-indoor``: indoor scenes on a flat floor.
SUBSETS = ("all", "rough-low", "flat-indoor")
LOW_OBSTACLE_M = 0.30


def _subset_ids(root: Path, subset: str) -> set[str] | None:
    """Scene ids in ``subset`` (None = all)."""
    if subset == "all":
        return None
    if subset not in SUBSETS:
        raise InputError(f"subset must be one of {', '.join(SUBSETS)}, got {subset!r}")
    specs = root / "scenes.jsonl"
    if not specs.is_file():
        raise InputError(f"subset {subset!r} needs {specs} (the sim's scene specs)")
    ids = set()
    for line in specs.read_text().splitlines():
        if not line.strip():
            continue
        rec = json.loads(line)
        sc = rec["scene"]
        targets = [o for o in sc.get("obstacles", []) if o.get("role") == "target"]
        if subset == "rough-low":
            ok = sc.get("terrain") == "rough" and all(
                float(o["size"][2]) <= LOW_OBSTACLE_M for o in targets)
        else:
            ok = sc.get("setting") == "indoor" and sc.get("terrain") == "flat"
        if ok:
            ids.add(str(rec["scene_id"]))
    return ids


@dataclass
class Counts:
    """Pixel confusion counts for the obstacle class."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0

    def __iadd__(self, other: Counts) -> Counts:
        self.tp += other.tp
        self.fp += other.fp
        self.fn += other.fn
        self.tn += other.tn
        return self

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else 0.0

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else 0.0

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"tp": self.tp, "fp": self.fp, "fn": self.fn, "tn": self.tn,
                "precision": round(self.precision, 4), "recall": round(self.recall, 4),
                "f1": round(self.f1, 4)}


def score(pred_obstacle: np.ndarray, gt_mask: np.ndarray) -> Counts:
    """Per-pixel obstacle counts.

    Parameters
    ----------
    pred_obstacle : ndarray, bool, shape (rows, cols)
    gt_mask : ndarray, uint8, shape (rows, cols)
        Sim codes: 0 none/sky (ignored), 1 ground, 2 obstacle, 3 negative obstacle.
    """
    if pred_obstacle.shape != gt_mask.shape:
        raise InputError(f"prediction {pred_obstacle.shape} and mask {gt_mask.shape} differ")
    considered = (gt_mask >= 1) & (gt_mask <= 3)
    gt = (gt_mask == 2) | (gt_mask == 3)
    p = pred_obstacle & considered
    return Counts(tp=int((p & gt).sum()), fp=int((p & ~gt).sum()),
                  fn=int((~p & gt & considered).sum()), tn=int((~p & ~gt & considered).sum()))


def depth_only_classes(disp: np.ndarray, obstacle: np.ndarray) -> np.ndarray:
    """The depth-only obstacle image as a class map (no disparity = UNKNOWN)."""
    out = np.full(disp.shape, Traversability.TRAVERSABLE, np.uint8)
    out[obstacle] = Traversability.OBSTACLE
    out[~fmt.valid_mask(disp)] = Traversability.UNKNOWN
    return out


def fusion_report(reference: np.ndarray, disp: np.ndarray, terrain_result: Any,
                  calibration: StereoCalibration | None = None, out_dir: str | Path | None = None,
                  stem: str = "pair", params: FusionParams | None = None,
                  ) -> tuple[dict[str, Any], dict[str, Path]]:
    """Fuse one analysed frame and (optionally) write its overlay: the hook ``analyze`` calls.

    Parameters
    ----------
    reference : ndarray, uint8, shape (rows, cols, 3) or (rows, cols)
        Colour (or grey) left image registered to ``disp``.
    disp : ndarray, int16, shape (rows, cols)
    terrain_result : perception.terrain.TerrainResult
        Supplies ``ground`` and ``obstacle``.
    calibration : StereoCalibration, optional
    out_dir : path, optional
        Where ``<stem>_fusion.png`` (the overlay) goes.
    stem : str
    params : FusionParams, optional

    Returns
    -------
    summary : dict
        :meth:`FusionResult.to_dict` (JSON-able).
    files : dict
        ``"fusion" -> path`` when written.
    """
    res = fuse(reference, disp, terrain_result.ground, terrain_result.obstacle, calibration, params)
    files: dict[str, Path] = {}
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        path = out / f"{stem}_fusion.png"
        if not cv2.imwrite(str(path), overlay(reference, res.classes)):
            raise InputError(f"cannot write {path}")
        files["fusion"] = path
    return res.to_dict(), files


def _label(img: np.ndarray, text: str) -> np.ndarray:
    img = img.copy()
    cv2.putText(img, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def _read(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    img = cv2.imread(str(path), flags)
    if img is None:
        raise InputError(f"cannot read image {path}")
    return img


def _disparity(method: str, left: np.ndarray, right: np.ndarray, disparity_range: int,
               gt_path: Path | None) -> np.ndarray:
    if method == "gt":
        if gt_path is None or not gt_path.is_file():
            raise InputError("matcher 'gt' needs <id>_disp.png ground truth")
        return fmt.from_kitti_png16(_read(gt_path))
    if method == "kostavelis":
        from ..stereo import StereoMatcher, StereoParams

        return StereoMatcher(StereoParams(disparity_range=disparity_range)).match(left, right)
    from ..baselines import match_opencv

    return match_opencv(left, right, method, disparity_range)


def _scenes(root: Path) -> list[tuple[str, dict[str, str]]]:
    """(scene id, labels.csv row or {}) for a sim dataset or a folder of pairs."""
    labels = root / "labels.csv"
    if labels.is_file():
        with labels.open(newline="") as fh:
            return [(row["scene_id"], row) for row in csv.DictReader(fh)]
    folder = root / "scenes" if (root / "scenes").is_dir() else root
    ids = sorted(p.name[: -len("_left.png")] for p in folder.glob("*_left.png"))
    if not ids:
        raise InputError(f"{root}: no labels.csv and no *_left.png pairs")
    return [(i, {}) for i in ids]


def evaluate(root: str | Path, *, calibration: StereoCalibration | None = None,
             matcher: str = "sgbm", disparity_range: int | None = None,
             params: FusionParams | None = None, tolerance_px: float | None = None,
             overlay_dir: str | Path | None = None, limit: int | None = None,
             group_by: str = "setting,terrain", subset: str = "all") -> dict[str, Any]:
    """Score fused vs depth-only on every scene of ``root``.

    Parameters
    ----------
    root : path
        Sim dataset (contract 1) or a folder of ``<name>_left.png``/``_right.png`` pairs.
    calibration : StereoCalibration, optional
        Defaults to ``root/calibration.json``.
    matcher : str
        ``"sgbm"``, ``"bm"``, ``"kostavelis"`` or ``"gt"`` (the dataset's true disparity).
    disparity_range : int, optional
        Defaults to the terrain spec's range.
    params : FusionParams, optional
    tolerance_px : float, optional
        Ground band of the depth-only obstacle image (default: the terrain spec's).
    overlay_dir : path, optional
        Write ``<id>_fusion.png`` (fused | depth-only | truth) there.
    limit : int, optional
        Only the first ``limit`` scenes.
    group_by : str
        ``labels.csv`` column(s) the table is grouped by, comma-separated
        (e.g. ``"setting,terrain"``).
    subset : str
        One of :data:`SUBSETS`.

    Scenes where no ground line was found are left out of the scores of both maps (the
    fused map is all UNKNOWN there by design, the depth-only image all obstacle) and counted
    in ``no_ground`` per group.

    Returns
    -------
    dict
        ``{"groups": {name: {"n": scenes, "fused": Counts, "depth": Counts, ...}}, "scenes": [...]}``
        with Counts as dicts.
    """
    root = Path(root)
    if matcher not in MATCHERS:
        raise InputError(f"matcher must be one of {', '.join(MATCHERS)}, got {matcher!r}")
    if calibration is None:
        calibration = StereoCalibration.load_json(root / "calibration.json")
    spec = _eval_spec(disparity_range, tolerance_px)
    folder = root / "scenes" if (root / "scenes").is_dir() else root
    out_dir = Path(overlay_dir) if overlay_dir else None
    if out_dir:
        out_dir.mkdir(parents=True, exist_ok=True)
    groups: dict[str, dict[str, Any]] = {}
    rows: list[dict[str, Any]] = []
    fusion_ms: list[float] = []
    wanted = _subset_ids(root, subset)
    scenes = [(sid, meta) for sid, meta in _scenes(root) if wanted is None or sid in wanted]
    for n, (sid, meta) in enumerate(scenes):
        if limit is not None and n >= limit:
            break
        row, panels, step_ms = _evaluate_scene(folder, sid, meta, matcher, spec, calibration,
                                               params, group_by, groups)
        if step_ms is not None:
            fusion_ms.append(step_ms)
        rows.append(row)
        if out_dir:
            cv2.imwrite(str(out_dir / f"{sid}_fusion.png"), np.hstack(panels))
    if groups:
        groups["ALL"] = _total(groups)
    return {
        "matcher": matcher, "spec": spec.describe(), "subset": subset,
        "params": (params or FusionParams()).to_dict(),
        # The first call pays OpenCV's one-off table set-up: leave it out when there are more.
        "fusion_ms_median": (round(float(np.median(fusion_ms[1:] if len(fusion_ms) > 1
                                                   else fusion_ms)), 2) if fusion_ms else None),
        "groups": {k: {"n": v["n"], "no_ground": v["no_ground"], "fused": v["fused"].to_dict(),
                       "depth": v["depth"].to_dict()} for k, v in groups.items()},
        "scenes": rows,
    }


def _eval_spec(disparity_range: int | None, tolerance_px: float | None):
    """The terrain spec of the evaluation: the default one with the given range and band."""
    from dataclasses import replace

    from ..terrain import DEFAULT_SPEC

    spec = DEFAULT_SPEC
    if disparity_range is not None:
        spec = replace(spec, disparity_range=int(disparity_range))
    if tolerance_px is not None:
        spec = replace(spec, tolerance_px=float(tolerance_px))
    return spec


def _new_group() -> dict[str, Any]:
    return {"n": 0, "no_ground": 0, "fused": Counts(), "depth": Counts()}


def _evaluate_scene(folder: Path, sid: str, meta: dict[str, str], matcher: str, spec: Any,
                    calibration: StereoCalibration, params: FusionParams | None, group_by: str,
                    groups: dict[str, dict[str, Any]],
                    ) -> tuple[dict[str, Any], list[np.ndarray], float | None]:
    """One scene: match, terrain, fuse, and (with a mask) score into ``groups``.

    Returns the scene's row, its overlay panels and the fusion step's time (None without a
    ground line: the step then returns at once, not a timing)."""
    from ..terrain import TerrainAnalyzer

    left = _read(folder / f"{sid}_left.png", cv2.IMREAD_GRAYSCALE)
    right = _read(folder / f"{sid}_right.png", cv2.IMREAD_GRAYSCALE)
    cpath = folder / f"{sid}_color.png"
    ref = _read(cpath, cv2.IMREAD_COLOR) if cpath.is_file() else left
    disp = _disparity(matcher, left, right, spec.disparity_range, folder / f"{sid}_disp.png")
    # Each scene is an independent frame: no tracking across scenes.
    terrain = TerrainAnalyzer(spec, calibration, track=False).analyze(disp)
    fuser = TraversabilityFuser(params, calibration)
    res = fuser.fuse(ref, disp, terrain.ground, terrain.obstacle)
    step_ms = res.timings_ms.get("total", 0.0) if terrain.ground else None
    depth_cls = depth_only_classes(disp, terrain.obstacle)
    mpath = folder / f"{sid}_mask.png"
    row: dict[str, Any] = {"scene_id": sid, "ground": bool(terrain.ground),
                           "colour": res.ground_colour.source,
                           "unknown": round(res.fractions()["unknown"], 4)}
    if res.steering is not None:
        row["best_heading_rad"] = round(res.steering.best_heading_rad, 3)
        row["free_ahead_m"] = round(res.steering.free_ahead_m, 2)
    panels = [_label(overlay(ref, res.classes), f"fused  {sid}"),
              _label(overlay(ref, depth_cls), "depth only")]
    if mpath.is_file():
        mask = _read(mpath, cv2.IMREAD_UNCHANGED)
        if mask.ndim == 3:
            mask = mask[..., 0]
        cf, cd = score(res.obstacle, mask), score(terrain.obstacle, mask)
        key = "/".join(meta.get(c.strip(), "") for c in group_by.split(",")).strip("/") or "all"
        g = groups.setdefault(key, _new_group())
        if terrain.ground:
            g["n"] += 1
            g["fused"] += cf
            g["depth"] += cd
        else:
            g["no_ground"] += 1
        row.update({"group": key, "fused_f1": round(cf.f1, 4), "depth_f1": round(cd.f1, 4),
                    "fused_p": round(cf.precision, 4), "fused_r": round(cf.recall, 4),
                    "depth_p": round(cd.precision, 4), "depth_r": round(cd.recall, 4)})
        panels.append(_label(overlay(ref, _truth_classes(mask)), "truth"))
    return row, panels, step_ms


def _truth_classes(mask: np.ndarray) -> np.ndarray:
    """The sim mask as a class map (ground TRAVERSABLE, obstacle and hole OBSTACLE)."""
    return np.where((mask == 2) | (mask == 3), Traversability.OBSTACLE,
                    np.where(mask == 1, Traversability.TRAVERSABLE,
                             Traversability.UNKNOWN)).astype(np.uint8)


def _total(groups: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """All groups summed."""
    total = _new_group()
    for g in groups.values():
        total["n"] += g["n"]
        total["no_ground"] += g["no_ground"]
        total["fused"] += g["fused"]
        total["depth"] += g["depth"]
    return total


def format_table(report: dict[str, Any]) -> str:
    """Markdown table of the groups: precision / recall / F1, fused vs depth-only."""
    lines = ["| group | scenes (no ground) | depth P | depth R | depth F1 | fused P | fused R "
             "| fused F1 | dF1 |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, g in report["groups"].items():
        d, f = g["depth"], g["fused"]
        lines.append(
            f"| {name} | {g['n']} ({g['no_ground']}) | {d['precision']:.3f} | {d['recall']:.3f} | {d['f1']:.3f} | "
            f"{f['precision']:.3f} | {f['recall']:.3f} | {f['f1']:.3f} | "
            f"{(f['f1'] - d['f1']) * 100:+.1f} |")
    return "\n".join(lines)


# --------------------------------------------------------------------------- CLI


def _cmd_fusion_eval(args: argparse.Namespace) -> int:
    from ..calibration_io import load_calibration

    cal = load_calibration(args.calibration) if args.calibration else None
    try:
        params = FusionParams.from_dict(json.loads(args.params)) if args.params else None
    except json.JSONDecodeError as exc:
        raise InputError(str(exc)) from None
    report = evaluate(args.dataset, calibration=cal, matcher=args.matcher,
                      disparity_range=args.disparity_range, params=params,
                      tolerance_px=args.tolerance_px, overlay_dir=args.overlays,
                      limit=args.limit, group_by=args.group_by, subset=args.subset)
    if report["groups"]:
        print(format_table(report))
    else:
        for row in report["scenes"]:
            print(json.dumps(row))
    print(f"fusion step median {report['fusion_ms_median']} ms; matcher {report['matcher']}; "
          f"{report['spec']}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
        print(f"wrote {args.json}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fusion-eval",
                       help="score the colour/depth fusion map against sim ground truth")
    p.add_argument("dataset", help="sim dataset folder (labels.csv, scenes/) or folder of pairs")
    p.add_argument("--calibration", help="calibration file, any format perception.calibration_io "
                   "reads (default DATASET/calibration.json)")
    p.add_argument("--matcher", choices=MATCHERS, default="sgbm",
                   help="disparity source (default sgbm; gt = the dataset's true disparity)")
    p.add_argument("--disparity-range", type=int, default=None)
    p.add_argument("--tolerance-px", type=float, default=None,
                   help="ground band of the depth-only obstacle image (default: terrain spec)")
    p.add_argument("--params", help="FusionParams overrides as JSON, e.g. '{\"colour_floor\": 0.3}'")
    p.add_argument("--overlays", help="write <id>_fusion.png panels into this folder")
    p.add_argument("--limit", type=int, default=None, help="only the first N scenes")
    p.add_argument("--group-by", default="setting,terrain",
                   help="labels.csv column(s) for the table, comma-separated (default setting,terrain)")
    p.add_argument("--subset", choices=SUBSETS, default="all",
                   help="rough-low: rough terrain, corridor obstacle <= 0.30 m; flat-indoor")
    p.add_argument("--json", help="write the full report here")
    p.set_defaults(func=_cmd_fusion_eval)
