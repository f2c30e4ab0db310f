"""Labelled stereo datasets from the simulator (contract 1: see ``DATASET.md``).

Each scene is drawn from ``(seed, index)`` alone, so datasets are reproducible byte for byte,
a larger set extends a smaller one with the same seed, and workers need no coordination.
Even indices are drawn as non-traversable, odd ones as traversable (balanced classes); the
label itself is always *measured* from the built world by the paper's rule (Kostavelis et al.
2011: non-traversable when the closest obstacle is nearer than the threshold, 50 cm), applied
to the corridor of the robot's width straight ahead, and a draw whose measured label differs
from the intended one, or whose deciding obstacle is not visible in the left image, is redrawn.
Distances are spread on both sides of the threshold so the classes are not trivially apart.
"""

from __future__ import annotations

import csv
import json
import math
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from perception import disparity as fmt

from .errors import DatasetError, SceneError
from .rig import RigConfig
from .scene import (
    OBSTACLE_KINDS,
    HillSpec,
    HoleSpec,
    ObstacleSpec,
    SceneSpec,
    random_ground,
    random_obstacle,
)
from .textures import GROUND_INDOOR, GROUND_OUTDOOR
from .world import MASK_NEGATIVE, CorridorHit, SimWorld

FORMAT = "stereotrav-sim"
VERSION = 1
LABEL_COLUMNS = ("scene_id", "label", "distance_m", "obstacle_kind", "ground_kind",
                 "setting", "terrain", "n_obstacles", "camera_height_m", "camera_pitch_deg",
                 "noise_sigma", "visible_px", "attempts")
TRAVERSABLE, NON_TRAVERSABLE = "traversable", "non-traversable"

#: Ground texture families a dataset can hold out (``--exclude-textures`` / ``--only-textures``).
GROUND_TEXTURES: tuple[str, ...] = tuple(dict.fromkeys(GROUND_INDOOR + GROUND_OUTDOOR))
#: Kinds of the deciding obstacle a dataset can hold out (``--exclude-kinds`` / ``--only-kinds``):
#: the positive kinds of :data:`robot.sim.scene.OBSTACLE_KINDS` and the negative ones.
NEGATIVE_KINDS: tuple[str, ...] = ("hole", "drop")
TARGET_KINDS: tuple[str, ...] = OBSTACLE_KINDS + NEGATIVE_KINDS
#: Draw weights of the deciding obstacle's kind: small objects and negative obstacles, the
#: failures of the first model, are drawn more often than boxes and walls.
_KIND_WEIGHTS: dict[str, float] = {"box": 0.2, "wall": 0.09, "curb": 0.09, "cylinder": 0.14,
                                   "object": 0.23, "hole": 0.125, "drop": 0.125}


def _names(values: Any, allowed: tuple[str, ...], what: str) -> frozenset[str] | None:
    if values is None:
        return None
    out = frozenset(str(v).strip() for v in values if str(v).strip())
    unknown = sorted(out - set(allowed))
    if unknown:
        raise DatasetError(f"unknown {what} {unknown}; choose from {', '.join(allowed)}")
    return out


@dataclass(frozen=True)
class DatasetConfig:
    """What to generate.

    ``corridor_width`` is the robot's width (m); ``lookahead`` how far ahead the corridor is
    searched (beyond it ``distance_m`` is empty); ``max_obstacle_height`` the robot's height
    (higher things it passes under); ``min_visible_px`` how many pixels of the deciding
    obstacle must be seen in the left image (scaled to the image area, given for 640x400).
    """

    scenes: int = 100
    seed: int = 0
    threshold: float = 0.5
    corridor_width: float = 0.40
    lookahead: float = 3.0
    max_obstacle_height: float = 0.45
    min_visible_px: int = 400
    clear_fraction: float = 0.25
    rig: RigConfig = RigConfig(noise_sigma=1.0)
    max_attempts: int = 40
    exclude_textures: frozenset[str] = frozenset()
    only_textures: frozenset[str] | None = None
    exclude_kinds: frozenset[str] = frozenset()
    only_kinds: frozenset[str] | None = None
    hill_fraction: float = 0.0

    def __post_init__(self) -> None:
        for name, allowed, what in (("exclude_textures", GROUND_TEXTURES, "ground textures"),
                                    ("only_textures", GROUND_TEXTURES, "ground textures"),
                                    ("exclude_kinds", TARGET_KINDS, "obstacle kinds"),
                                    ("only_kinds", TARGET_KINDS, "obstacle kinds")):
            val = getattr(self, name)
            if val is not None:
                object.__setattr__(self, name, _names(val, allowed, what))
        if not self.grounds():
            raise DatasetError("the texture hold-outs leave no ground texture to draw")
        if not self.target_kinds():
            raise DatasetError("the kind hold-outs leave no obstacle kind to draw")
        if not 0.0 <= float(self.hill_fraction) <= 1.0:
            raise DatasetError(f"hill fraction must be 0..1, got {self.hill_fraction!r}")
        if int(self.scenes) < 1:
            raise DatasetError(f"scenes must be >= 1, got {self.scenes!r}")
        if not (0.2 <= self.threshold <= 2.5):
            raise DatasetError(f"threshold must be 0.2..2.5 m, got {self.threshold!r}")
        if not (0.1 <= self.corridor_width <= 2.0):
            raise DatasetError(f"corridor width must be 0.1..2 m, got {self.corridor_width!r}")
        if self.lookahead <= self.threshold:
            raise DatasetError("lookahead must exceed the threshold")

    def grounds(self) -> frozenset[str]:
        """Ground textures this set may draw."""
        base = self.only_textures if self.only_textures is not None else frozenset(GROUND_TEXTURES)
        return frozenset(base - self.exclude_textures)

    def target_kinds(self) -> tuple[str, ...]:
        """Kinds the deciding obstacle may be (in :data:`TARGET_KINDS` order)."""
        keep = self.only_kinds if self.only_kinds is not None else frozenset(TARGET_KINDS)
        return tuple(k for k in TARGET_KINDS if k in keep and k not in self.exclude_kinds)

    def distractor_kinds(self) -> tuple[str, ...]:
        """Positive kinds for obstacles beside or beyond the corridor: never an excluded kind;
        with ``only_kinds`` the allowed positive ones (none when only negative kinds are)."""
        return tuple(k for k in self.target_kinds() if k in OBSTACLE_KINDS)

    def holdout(self) -> dict[str, Any]:
        """The hold-out settings as recorded in ``dataset.json``."""
        def lst(v: frozenset[str] | None) -> list[str] | None:
            return None if v is None else sorted(v)
        return {"exclude_textures": lst(self.exclude_textures), "only_textures": lst(self.only_textures),
                "exclude_kinds": lst(self.exclude_kinds), "only_kinds": lst(self.only_kinds)}


@dataclass(frozen=True)
class Sample:
    """One accepted scene: the spec, the per-scene rig, the measured label and the render."""

    index: int
    scene: SceneSpec
    rig: RigConfig
    hit: CorridorHit
    label: str
    visible_px: int
    attempts: int
    render: Any


def scene_id(index: int) -> str:
    return f"{index:06d}"


def label_for(hit: CorridorHit, threshold: float) -> str:
    """The paper's rule: non-traversable when the nearest obstacle in the corridor is closer
    than ``threshold`` metres. The distance is taken to the millimetre, as labels.csv writes
    it, so the rule applied to the file gives the same label."""
    if hit.distance is None:
        return TRAVERSABLE
    return NON_TRAVERSABLE if round(hit.distance, 3) < threshold else TRAVERSABLE


def _rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(index)]))


def _place_beside(rng: np.random.Generator, o: ObstacleSpec, width: float) -> ObstacleSpec:
    """Move ``o`` sideways so its whole footprint stays outside the corridor."""
    r = 0.5 * math.hypot(o.size[0], o.size[1])
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    return replace(o, y=side * (width / 2 + r + 0.05 + float(rng.exponential(0.6))))


def _distance(rng: np.random.Generator, cfg: DatasetConfig, nontrav: bool) -> float | None:
    """Intended distance of the deciding obstacle; None = clear corridor.

    Non-traversable: a third just under the threshold (0.8 t .. t), a fifth very near
    (0.4 t .. 0.6 t: 0.2-0.3 m, where surfaces leave the disparity search), the rest anywhere
    in [0.4 t, t). Traversable: a quarter clear, a third just beyond (t .. 1.2 t), the rest
    out to t + 2 m with more mass near t. The first model failed exactly there.
    """
    thr = cfg.threshold
    if nontrav:
        r = rng.uniform()
        lo = max(0.15, 0.4 * thr)
        if r < 0.33:
            return float(rng.uniform(0.8 * thr, thr))
        if r < 0.53:
            return float(rng.uniform(lo, max(lo + 0.01, 0.6 * thr)))
        return float(rng.uniform(lo, thr))
    if rng.uniform() < cfg.clear_fraction:
        return None
    if rng.uniform() < 0.35:
        return float(rng.uniform(thr, 1.2 * thr))
    return float(thr + (min(cfg.lookahead, thr + 2.0) - thr) * rng.uniform() ** 1.7)


def _kind(rng: np.random.Generator, kinds: tuple[str, ...]) -> str:
    w = np.array([_KIND_WEIGHTS[k] for k in kinds], dtype=np.float64)
    return str(kinds[int(rng.choice(len(kinds), p=w / w.sum()))])


def _hill(rng: np.random.Generator) -> HillSpec:
    """A ridge (7 in 10) or a ditch across the way ahead, 8-15 degrees at its steepest (the
    mission worlds' drivable hills go to 15), its crest 0.3-2 m ahead: ground, never an
    obstacle by the label's rule (the corridor's rays ignore the ground), so a clear corridor
    over a crest or up a slope's foot is drivable and a blocked one stays blocked."""
    sigma = float(rng.uniform(0.35, 0.8))
    slope = float(rng.uniform(8.0, 15.0))
    h = math.tan(math.radians(slope)) * sigma / math.exp(-0.5)
    return HillSpec(float(rng.uniform(0.3, 2.0)), float(rng.uniform(-0.5, 0.5)),
                    h * (1.0 if rng.uniform() < 0.7 else -1.0), sigma,
                    length=float(rng.uniform(3.0, 5.0)),
                    yaw=math.pi / 2 + float(rng.uniform(-0.45, 0.45)))


def draw_scene(cfg: DatasetConfig, rng: np.random.Generator, nontrav: bool,
               hill_rng: np.random.Generator | None = None
               ) -> tuple[SceneSpec, RigConfig, float | None]:
    """One random scene intended to be non-traversable (or not), and the intended distance.

    The deciding obstacle's kind is drawn first (holes and drops only outdoors: the terrain
    model cuts them into the ground), then a ground the hold-outs allow, so a hold-out set
    (``only_kinds``/``only_textures``) holds nothing else and an excluding set nothing of it.
    """
    d = _distance(rng, cfg, nontrav)
    kinds = cfg.target_kinds()
    kind = _kind(rng, kinds) if d is not None else None
    grounds, ex_tex = cfg.grounds(), cfg.exclude_textures
    outdoor_ok = any(t in grounds for t in GROUND_OUTDOOR)
    indoor_ok = any(t in grounds for t in GROUND_INDOOR)
    if kind in NEGATIVE_KINDS and not outdoor_ok:
        positive = tuple(k for k in kinds if k not in NEGATIVE_KINDS)
        if not positive:
            raise DatasetError("holes and drops are outdoor kinds: the texture hold-outs "
                               "leave no outdoor ground for them")
        kind = _kind(rng, positive)
    setting = "outdoor" if kind in NEGATIVE_KINDS else None
    if setting is None and not (indoor_ok and outdoor_ok):
        setting = "indoor" if indoor_ok else "outdoor"
    base = random_ground(rng, setting, grounds=grounds, exclude_textures=ex_tex)
    rig = cfg.rig.with_(
        mount_height=cfg.rig.mount_height + float(rng.uniform(-0.02, 0.02)),
        pitch_deg=cfg.rig.pitch_deg + float(rng.uniform(-1.5, 1.5)),
        noise_sigma=float(rng.uniform(0.5, 2.0)) * (cfg.rig.noise_sigma > 0),
        gain_right=float(rng.uniform(0.94, 1.06)), offset_right=float(rng.uniform(-3, 3)),
    )
    width = cfg.corridor_width
    obstacles: list[ObstacleSpec] = []
    holes: list[HoleSpec] = []
    if d is not None and kind == "hole":
        y0 = float(rng.uniform(-width, 0.0))
        holes.append(HoleSpec(d, d + float(rng.uniform(0.4, 1.2)), y0,
                              y0 + width + float(rng.uniform(0.2, 1.0)),
                              float(rng.uniform(0.25, 0.6)), "hole"))
    elif d is not None and kind == "drop":
        holes.append(HoleSpec(d, 60.0, -60.0, 60.0, float(rng.uniform(0.3, 1.0)), "drop"))
    elif d is not None:
        # Tall enough that part of it shows above the bottom edge of the image.
        low = math.radians(rig.lowest_ray_deg())
        h_min = max(0.04, rig.mount_height - d * math.tan(low) + 0.06)
        obstacles.append(random_obstacle(
            rng, d, float(rng.uniform(-0.35, 0.35) * width), kind=kind, min_height=h_min,
            max_height=max(1.5, h_min + 0.2), role="target", exclude_textures=ex_tex))
    side = cfg.distractor_kinds()
    for _ in range(int(rng.integers(0, 5)) if side else 0):
        o = random_obstacle(rng, float(rng.uniform(0.3, 5.0)), 0.0, kind=_kind(rng, side),
                            exclude_textures=ex_tex)
        obstacles.append(_place_beside(rng, o, width))
    if side and base.room is None and rng.uniform() < 0.6:  # things far off, in or out of the corridor
        for _ in range(int(rng.integers(1, 3))):
            obstacles.append(random_obstacle(rng, float(rng.uniform(cfg.lookahead + 0.5, 9.0)),
                                             float(rng.uniform(-3, 3)), kind=_kind(rng, side),
                                             exclude_textures=ex_tex))
    scene = replace(base, obstacles=tuple(obstacles), holes=tuple(holes))
    # Hills come from their own stream: with hill_fraction 0 every set is the same as before.
    if hill_rng is not None and base.room is None and hill_rng.uniform() < cfg.hill_fraction:
        scene = replace(scene, hills=(_hill(hill_rng),))
    return scene, rig, d


def make_sample(cfg: DatasetConfig, index: int) -> Sample:
    """Draw, build, measure and render scene ``index`` until it has the intended label."""
    rng = _rng(cfg.seed, index)
    hill_rng = (np.random.default_rng(np.random.SeedSequence([int(cfg.seed) & 0xFFFFFFFF, int(index), 1]))
                if cfg.hill_fraction > 0 else None)
    nontrav = index % 2 == 0
    for attempt in range(1, cfg.max_attempts + 1):
        scene, rig, _ = draw_scene(cfg, rng, nontrav, hill_rng)
        with SimWorld(scene, rig, rng=rng) as world:
            hit = world.corridor(cfg.corridor_width, cfg.lookahead, cfg.max_obstacle_height)
            label = label_for(hit, cfg.threshold)
            if (label == NON_TRAVERSABLE) != nontrav:
                continue
            render = world.render_stereo(rng=rng)
            visible = _visible_px(world, hit, render)
            need = cfg.min_visible_px * (rig.width * rig.height) / (640 * 400)
            if hit.distance is not None and visible < need:
                continue
            return Sample(index, scene, rig, hit, label, visible, attempt, render)
    raise DatasetError(f"scene {index}: no acceptable draw in {cfg.max_attempts} attempts")


def _visible_px(world: SimWorld, hit: CorridorHit, render: Any) -> int:
    if hit.distance is None:
        return 0
    if hit.negative:
        return int(np.count_nonzero(render.mask == MASK_NEGATIVE))
    return int(np.count_nonzero(render.seg == hit.body))


def write_sample(out: Path, sample: Sample) -> dict[str, str]:
    """Write the five images of ``sample`` into ``out/scenes`` and return its labels.csv row."""
    sid = scene_id(sample.index)
    r = sample.render
    d = out / "scenes"
    for suffix, img in (("left", r.left), ("right", r.right), ("color", r.color),
                        ("disp", fmt.to_kitti_png16(r.disparity)), ("mask", r.mask)):
        path = d / f"{sid}_{suffix}.png"
        if not cv2.imwrite(str(path), img):
            raise DatasetError(f"cannot write {path}")
    hit = sample.hit
    return {
        "scene_id": sid, "label": sample.label,
        "distance_m": "" if hit.distance is None else f"{hit.distance:.3f}",
        "obstacle_kind": hit.kind if hit.distance is not None else "",
        "ground_kind": sample.scene.ground_kind, "setting": sample.scene.setting,
        "terrain": sample.scene.terrain, "n_obstacles": str(len(sample.scene.obstacles)),
        "camera_height_m": f"{sample.rig.mount_height:.3f}",
        "camera_pitch_deg": f"{sample.rig.pitch_deg:.2f}",
        "noise_sigma": f"{sample.rig.noise_sigma:.2f}", "visible_px": str(sample.visible_px),
        "attempts": str(sample.attempts),
    }


def _job(args: tuple[DatasetConfig, str, int]) -> tuple[int, dict[str, str], str]:
    cfg, out, index = args
    sample = make_sample(cfg, index)
    row = write_sample(Path(out), sample)
    spec = json.dumps({"scene_id": row["scene_id"], "scene": sample.scene.to_dict(),
                       "rig": asdict(sample.rig)}, sort_keys=True)
    return index, row, spec


def dataset_meta(cfg: DatasetConfig, counts: dict[str, int]) -> dict[str, Any]:
    cal = cfg.rig.calibration()
    return {
        "format": FORMAT, "version": VERSION, "seed": int(cfg.seed),
        "threshold_m": float(cfg.threshold), "calibration": cal.to_dict(),
        "scenes": int(cfg.scenes), "class_counts": counts,
        "corridor_width_m": cfg.corridor_width, "lookahead_m": cfg.lookahead,
        "max_obstacle_height_m": cfg.max_obstacle_height,
        "label_rule": ("non-traversable when the nearest obstacle or hole inside the corridor of "
                       "corridor_width_m straight ahead is closer than threshold_m, measured "
                       "forward from the point below the camera"),
        "mask_classes": {"0": "none/sky", "1": "ground", "2": "obstacle",
                         "3": "negative obstacle"},
        "disparity_png": "KITTI uint16, disparity x 256, 0 = none; left view",
        "rig": asdict(cfg.rig), "generator": "robot.sim.dataset",
        "holdout": cfg.holdout(),
        **({"hill_fraction": float(cfg.hill_fraction)} if cfg.hill_fraction > 0 else {}),
    }


def generate(out: str | os.PathLike[str], cfg: DatasetConfig, *, workers: int = 1,
             progress: bool | Callable[[Iterable[Any], int], Iterable[Any]] = True) -> dict[str, Any]:
    """Write a dataset of ``cfg.scenes`` scenes into the new or empty folder ``out``.

    ``labels.csv`` is written last, so an interrupted run leaves no valid dataset behind.
    Returns the ``dataset.json`` contents (plus ``elapsed_s``, not stored).
    """
    outp = Path(out)
    if outp.exists() and (not outp.is_dir() or any(outp.iterdir())):
        raise DatasetError(f"output folder {outp} exists and is not empty; refusing to overwrite")
    (outp / "scenes").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    jobs = [(cfg, str(outp), i) for i in range(int(cfg.scenes))]
    rows: list[dict[str, str] | None] = [None] * len(jobs)
    specs: list[str] = [""] * len(jobs)
    wrap = _progress_wrapper(progress)
    workers = max(1, int(workers))
    try:
        if workers == 1:
            results: Iterable[Any] = map(_job, jobs)
            for index, row, spec in wrap(results, len(jobs)):
                rows[index], specs[index] = row, spec
        else:
            ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
            with ctx.Pool(workers) as pool:
                for index, row, spec in wrap(pool.imap_unordered(_job, jobs, chunksize=2),
                                             len(jobs)):
                    rows[index], specs[index] = row, spec
    except SceneError as exc:
        raise DatasetError(f"scene generation failed: {exc}") from exc
    counts = {TRAVERSABLE: 0, NON_TRAVERSABLE: 0}
    for row in rows:
        assert row is not None
        counts[row["label"]] += 1
    meta = dataset_meta(cfg, counts)
    (outp / "calibration.json").write_text(json.dumps(cfg.rig.calibration().to_dict(), indent=2)
                                           + "\n")
    (outp / "dataset.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    (outp / "scenes.jsonl").write_text("".join(s + "\n" for s in specs))
    with open(outp / "labels.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(LABEL_COLUMNS), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)  # type: ignore[arg-type]
    return {**meta, "elapsed_s": time.perf_counter() - t0}


def _progress_wrapper(progress: Any) -> Callable[[Iterable[Any], int], Iterable[Any]]:
    if callable(progress):
        return progress
    if not progress:
        return lambda it, n: it
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is in the tools extra
        return lambda it, n: it
    return lambda it, n: tqdm(it, total=n, unit="scene", file=sys.stderr, dynamic_ncols=True)


def read_labels(folder: str | os.PathLike[str]) -> list[dict[str, str]]:
    """Rows of ``labels.csv`` in a dataset folder (raises :class:`DatasetError` if missing)."""
    path = Path(folder) / "labels.csv"
    if not path.is_file():
        raise DatasetError(f"no labels.csv in {folder}")
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))
