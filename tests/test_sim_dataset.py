"""Labelled datasets: the paper's label rule, the folder layout (contract 1), determinism."""

from __future__ import annotations

import csv
import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception import disparity as fmt
from perception.calibration import StereoCalibration
from robot.sim.dataset import (
    NON_TRAVERSABLE,
    TRAVERSABLE,
    DatasetConfig,
    generate,
    label_for,
    make_sample,
)
from robot.sim.errors import DatasetError
from robot.sim.rig import RigConfig
from robot.sim.scene import HoleSpec, ObstacleSpec, SceneSpec
from robot.sim.world import SimWorld

SMALL = RigConfig(width=160, height=100, noise_sigma=1.0)


def _box_at(front_m: float, y: float = 0.0, depth: float = 0.3) -> SceneSpec:
    box = ObstacleSpec("box", front_m + depth / 2, y, 0.0, (depth, 0.4, 0.3), role="target")
    return SceneSpec(setting="outdoor", ground="gravel", obstacles=(box,))


@pytest.mark.parametrize("front,label", [(0.40, NON_TRAVERSABLE), (0.48, NON_TRAVERSABLE),
                                         (0.53, TRAVERSABLE), (0.90, TRAVERSABLE)])
def test_box_at_known_distance_gets_label_and_distance(front, label):
    with SimWorld(_box_at(front), SMALL) as w:
        hit = w.corridor(0.40)
    assert hit.distance == pytest.approx(front, abs=0.005)
    assert hit.kind == "box" and hit.index == 0
    assert label_for(hit, 0.5) == label


def test_obstacle_beside_the_corridor_does_not_count_but_a_hole_in_it_does():
    with SimWorld(_box_at(0.3, y=0.45), SMALL) as w:  # box spans y 0.25..0.65: outside
        assert w.corridor(0.40).distance is None
        assert w.corridor(0.60).distance == pytest.approx(0.3, abs=0.005)  # a wider robot
    scene = SceneSpec(setting="outdoor", ground="grass",
                      holes=(HoleSpec(0.42, 1.0, -0.1, 0.5, 0.4),))
    with SimWorld(scene, SMALL) as w:
        hit = w.corridor(0.40)
    assert hit.negative and hit.kind == "hole"
    assert hit.distance == pytest.approx(0.42, abs=0.01)
    assert label_for(hit, 0.5) == NON_TRAVERSABLE


def test_tall_thing_above_the_robot_is_not_an_obstacle():
    beam = ObstacleSpec("box", 0.45, 0.0, 0.0, (0.3, 1.0, 0.3))
    # Raise it: a box whose bottom is 0.6 m up is not built by SceneSpec, so use a table model
    # (its top overhangs; only the legs are obstacles) scaled to 0.8 m: legs lie outside a
    # narrow corridor through its middle.
    table = ObstacleSpec("object", 1.0, 0.0, 0.0, (1.0, 1.0, 0.8), model="table/table.urdf")
    with SimWorld(SceneSpec(obstacles=(table,)), SMALL) as w:
        narrow = w.corridor(0.2, max_height=0.45)
    assert narrow.distance is None or narrow.distance > 0.6
    with SimWorld(SceneSpec(obstacles=(beam,)), SMALL) as w:
        assert w.corridor(0.2).distance == pytest.approx(0.30, abs=0.005)


def test_samples_follow_the_intended_class_and_spread_around_threshold():
    cfg = DatasetConfig(scenes=8, seed=11, rig=SMALL)
    dists = {NON_TRAVERSABLE: [], TRAVERSABLE: []}
    for i in range(8):
        s = make_sample(cfg, i)
        assert s.label == (NON_TRAVERSABLE if i % 2 == 0 else TRAVERSABLE)
        assert s.label == label_for(s.hit, cfg.threshold)
        if s.hit.distance is not None:
            dists[s.label].append(s.hit.distance)
            assert s.visible_px > 0
    assert all(d < 0.5 for d in dists[NON_TRAVERSABLE]) and dists[NON_TRAVERSABLE]
    assert all(d >= 0.5 for d in dists[TRAVERSABLE])


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_with_any_worker_count(tmp_path):
    cfg = DatasetConfig(scenes=4, seed=7, rig=SMALL)
    generate(tmp_path / "a", cfg, workers=1, progress=False)
    generate(tmp_path / "b", cfg, workers=2, progress=False)
    a, b = _digest(tmp_path / "a"), _digest(tmp_path / "b")
    assert len(a) == 4 * 5 + 4 and a == b
    generate(tmp_path / "c", DatasetConfig(scenes=4, seed=8, rig=SMALL), workers=1,
             progress=False)
    c = _digest(tmp_path / "c")
    assert c["scenes/000000_left.png"] != a["scenes/000000_left.png"]


def test_folder_layout_is_contract_1(tmp_path):
    out = tmp_path / "ds"
    meta = generate(out, DatasetConfig(scenes=4, seed=3, rig=SMALL), progress=False)
    js = json.loads((out / "dataset.json").read_text())
    assert js["format"] == "stereotrav-sim" and js["version"] == 1 and js["seed"] == 3
    assert js["threshold_m"] == 0.5 and js["class_counts"] == meta["class_counts"]
    cal = StereoCalibration.load_json(out / "calibration.json")
    assert cal.to_dict() == js["calibration"] == SMALL.calibration().to_dict()
    assert cal.f == pytest.approx(80 / np.tan(np.radians(36)))
    with open(out / "labels.csv", newline="") as fh:
        reader = csv.DictReader(fh)
        assert reader.fieldnames[:5] == ["scene_id", "label", "distance_m", "obstacle_kind",
                                         "ground_kind"]
        rows = list(reader)
    assert [r["label"] for r in rows].count(NON_TRAVERSABLE) == 2
    for r in rows:
        sid = r["scene_id"]
        assert r["label"] in (TRAVERSABLE, NON_TRAVERSABLE)
        assert (r["distance_m"] == "") == (r["obstacle_kind"] == "")
        near = r["distance_m"] != "" and float(r["distance_m"]) < js["threshold_m"]
        assert r["label"] == (NON_TRAVERSABLE if near else TRAVERSABLE)  # rule holds on the file
        imgs = {k: cv2.imread(str(out / "scenes" / f"{sid}_{k}.png"), cv2.IMREAD_UNCHANGED)
                for k in ("left", "right", "color", "disp", "mask")}
        assert imgs["left"].shape == imgs["right"].shape == (100, 160)
        assert imgs["left"].dtype == np.uint8 and imgs["color"].shape == (100, 160, 3)
        assert imgs["disp"].dtype == np.uint16 and imgs["mask"].dtype == np.uint8
        assert set(np.unique(imgs["mask"])) <= {0, 1, 2, 3}
        disp = fmt.from_kitti_png16(imgs["disp"])
        ground = imgs["mask"] == 1
        assert np.all(disp[ground] != fmt.INVALID)  # every ground pixel has GT disparity
        assert np.all(imgs["disp"][imgs["mask"] == 0] == 0)


def test_refuses_to_overwrite_and_validates_config(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    with pytest.raises(DatasetError):
        generate(tmp_path / "x", DatasetConfig(scenes=1, rig=SMALL), progress=False)
    assert (tmp_path / "x" / "keep.txt").read_text() == "mine"
    with pytest.raises(DatasetError):
        DatasetConfig(scenes=0)
    with pytest.raises(DatasetError):
        DatasetConfig(threshold=-1)


def test_cli_dataset_sim_and_sheet(tmp_path, capsys):
    from robot.cli import main

    out = tmp_path / "cli"
    rc = main(["dataset", "sim", "--out", str(out), "--scenes", "2", "--seed", "1",
               "--width", "160", "--height", "100", "--workers", "1", "--no-progress"])
    assert rc == 0 and (out / "labels.csv").is_file()
    assert "1 traversable, 1 non-traversable" in capsys.readouterr().out
    sheet = tmp_path / "sheet.png"
    assert main(["dataset", "sheet", str(out), "--out", str(sheet)]) == 0
    img = cv2.imread(str(sheet))
    assert img is not None and img.shape[1] == 4 * 320
    assert main(["dataset", "sim", "--out", str(out), "--scenes", "1", "--no-progress"]) == 2


def test_recorded_scene_spec_rebuilds_the_same_images(tmp_path):
    """scenes.jsonl holds everything needed: rebuilding scene 1 gives the same left image."""
    from dataclasses import fields

    from robot.sim.scene import SceneSpec as Spec

    out = tmp_path / "ds"
    generate(out, DatasetConfig(scenes=2, seed=5, rig=SMALL), progress=False)
    rec = json.loads((out / "scenes.jsonl").read_text().splitlines()[1])
    scene = Spec.from_dict(rec["scene"])
    rig = RigConfig(**{f.name: rec["rig"][f.name] for f in fields(RigConfig)})
    with SimWorld(scene, rig.with_(noise_sigma=0.0)) as w:
        r = w.render_stereo()
    left = cv2.imread(str(out / "scenes" / "000001_left.png"), cv2.IMREAD_UNCHANGED)
    # Same scene, same view: only the recorded sensor noise differs.
    diff = np.abs(left.astype(int) - r.left.astype(int))
    assert np.median(diff) <= 2 and diff.mean() < 3 * rig.noise_sigma + 1
    disp = cv2.imread(str(out / "scenes" / "000001_disp.png"), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(disp, fmt.to_kitti_png16(r.disparity))
    with pytest.raises(Exception) as err:
        Spec.from_dict({**rec["scene"], "terrain": "lava"})
    assert "terrain" in str(err.value)


def test_label_rule_uses_the_distance_as_written():
    from robot.sim.world import CorridorHit

    assert label_for(CorridorHit(0.4994), 0.5) == NON_TRAVERSABLE
    assert label_for(CorridorHit(0.4996), 0.5) == TRAVERSABLE  # written as 0.500
    assert label_for(CorridorHit(None), 0.5) == TRAVERSABLE


# -- hold-outs: texture families and obstacle kinds training never saw --------------------------

from robot.sim.dataset import NEGATIVE_KINDS, _rng, draw_scene  # noqa: E402


def _draws(cfg, n=60):
    out = []
    for i in range(n):
        scene, _, d = draw_scene(cfg, _rng(cfg.seed, i), i % 2 == 0)
        out.append((scene, d))
    return out


def _target_kind(scene):
    for o in scene.obstacles:
        if o.role == "target":
            return o.kind
    return scene.holes[0].kind if scene.holes else None


def test_excluded_textures_and_kinds_are_never_drawn():
    cfg = DatasetConfig(scenes=60, seed=21, rig=SMALL, exclude_textures=frozenset({"grass", "wood"}),
                        exclude_kinds=frozenset({"cylinder", "hole"}))
    kinds = set()
    for scene, _ in _draws(cfg):
        used = {scene.ground, scene.wall_texture} | {o.texture for o in scene.obstacles}
        assert not used & {"grass", "wood"}, used
        assert not {o.kind for o in scene.obstacles} & {"cylinder"}
        assert all(h.kind != "hole" for h in scene.holes)
        kinds.add(_target_kind(scene))
    assert "drop" in kinds and "box" in kinds  # the rest is still drawn


def test_only_textures_and_only_kinds_fix_the_ground_and_the_deciding_obstacle():
    cfg = DatasetConfig(scenes=40, seed=22, rig=SMALL, only_textures=frozenset({"grass"}),
                        only_kinds=frozenset({"hole", "cylinder"}))
    for scene, d in _draws(cfg, 40):
        assert scene.ground == "grass" and scene.setting == "outdoor"
        if d is not None:
            assert _target_kind(scene) in {"hole", "cylinder"}
    # Holes and drops are outdoor kinds: an indoor-only ground set falls back to positive kinds.
    cfg = DatasetConfig(scenes=20, seed=23, rig=SMALL, only_textures=frozenset({"wood"}))
    for scene, d in _draws(cfg, 20):
        assert scene.setting == "indoor" and _target_kind(scene) not in NEGATIVE_KINDS


def test_hold_outs_are_validated_and_recorded(tmp_path, capsys):
    with pytest.raises(DatasetError, match="unknown ground textures"):
        DatasetConfig(exclude_textures=frozenset({"lava"}))
    with pytest.raises(DatasetError, match="no obstacle kind"):
        DatasetConfig(only_kinds=frozenset({"box"}), exclude_kinds=frozenset({"box"}))
    from robot.cli import main

    out = tmp_path / "held"
    assert main(["dataset", "sim", "--out", str(out), "--scenes", "2", "--seed", "4",
                 "--width", "160", "--height", "100", "--only-kinds", "drop",
                 "--exclude-textures", "brick,dirt", "--no-progress"]) == 0
    js = json.loads((out / "dataset.json").read_text())
    assert js["holdout"]["only_kinds"] == ["drop"]
    assert js["holdout"]["exclude_textures"] == ["brick", "dirt"]
    rows = list(csv.DictReader(open(out / "labels.csv")))
    assert rows[0]["obstacle_kind"] == "drop"
    assert all(r["ground_kind"].split("-")[0] not in ("brick", "dirt") for r in rows)


def test_hills_come_from_their_own_stream_and_are_drivable_ground():
    import math
    from dataclasses import replace

    from robot.sim.dataset import _rng as rng_of
    from robot.sim.dataset import draw_scene

    with pytest.raises(DatasetError, match="hill fraction"):
        DatasetConfig(hill_fraction=1.5)
    plain = DatasetConfig(scenes=30, seed=31, rig=SMALL)
    hilly = replace(plain, hill_fraction=1.0)
    n_hills = 0
    for i in range(30):
        hr = np.random.default_rng(np.random.SeedSequence([31, i, 1]))
        a, _, da = draw_scene(plain, rng_of(31, i), i % 2 == 0)
        b, _, db = draw_scene(hilly, rng_of(31, i), i % 2 == 0, hr)
        # The scene's own draws are untouched: the sets without hills stay byte for byte.
        assert replace(b, hills=()) == a and da == db
        assert len(b.hills) == (0 if a.room is not None else 1)
        for h in b.hills:
            n_hills += 1
            assert 8.0 - 1e-9 <= h.max_slope_deg <= 15.0 + 1e-9 and 0.3 <= h.x <= 2.0
            assert abs(math.cos(h.yaw)) < 0.45  # the ridge runs across the way ahead
    assert n_hills >= 5
    # A clear corridor over a ridge is traversable by the label's rule (ground is no obstacle).
    ridge = SceneSpec(setting="outdoor", ground="gravel",
                      hills=(replace(b.hills[0] if b.hills else _a_hill(), x=0.8, height=0.2),))
    with SimWorld(ridge, SMALL) as w:
        assert label_for(w.corridor(0.4), 0.5) == TRAVERSABLE


def _a_hill():
    from robot.sim.scene import HillSpec

    return HillSpec(0.8, 0.0, 0.2, 0.5, length=4.0, yaw=1.57)
