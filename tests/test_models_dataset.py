"""Labelled folders and the feature cache (keyed by spec and inputs), serial and parallel."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from models_synth import make_folder

from models.dataset import build_features, read_folder
from models.errors import DatasetError

TOY = "models_synth:toy_extractor"
SPEC = {"form": "binned", "bins": 6}


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return make_folder(tmp_path_factory.mktemp("ds") / "set", 8, seed=1, width=64, height=48)


def _rewrite_labels(root, rows, header=("scene_id", "label", "distance_m")):
    with (root / "labels.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)


def test_read_folder(folder):
    lf = read_folder(folder)
    assert len(lf) == 8 and lf.threshold_m == 0.5
    s0, s1 = lf.scenes[0], lf.scenes[1]
    assert s0.label == 0 and 0.3 <= s0.distance_m <= 0.45
    assert s1.label == 1
    assert s0.columns["obstacle_kind"] == "box" and s0.left.name.endswith("_left.png")
    assert lf.calibration["f"] == 100.0


@pytest.mark.parametrize("rows, header, match", [
    ([["a", "maybe", ""]], ("scene_id", "label", "distance_m"), "label 'maybe'"),
    ([["s01_0000", "traversable", ""], ["s01_0000", "traversable", ""]],
     ("scene_id", "label", "distance_m"), "duplicate"),
    ([["../etc", "traversable", ""]], ("scene_id", "label", "distance_m"), "invalid scene_id"),
    ([["s01_0000", "traversable", "-1"]], ("scene_id", "label", "distance_m"), "non-negative"),
    ([["s01_0000", "traversable", "far"]], ("scene_id", "label", "distance_m"), "not a number"),
    ([["s01_0000", "traversable"]], ("scene_id", "verdict"), "lacks column"),
    ([["ghost", "traversable", ""]], ("scene_id", "label", "distance_m"), "missing image"),
    ([], ("scene_id", "label", "distance_m"), "no scenes"),
])
def test_bad_labels_are_typed_errors(tmp_path, rows, header, match):
    root = make_folder(tmp_path / "bad", 2, seed=1, width=32, height=24)
    _rewrite_labels(root, rows, header)
    with pytest.raises(DatasetError, match=match):
        read_folder(root)


def test_missing_files_are_typed_errors(tmp_path):
    with pytest.raises(DatasetError, match="not found"):
        read_folder(tmp_path / "nowhere")
    root = make_folder(tmp_path / "nocal", 2, seed=1, width=32, height=24, with_calibration=False)
    with pytest.raises(DatasetError, match="calibration.json"):
        read_folder(root)
    (root / "labels.csv").unlink()
    with pytest.raises(DatasetError, match="labels.csv"):
        read_folder(root)


def test_cache_hits_and_invalidation(folder, tmp_path):
    cache = tmp_path / "cache"
    first = build_features(folder, SPEC, cache_dir=cache, workers=1, progress=False, extractor=TOY)
    assert (first.computed, first.cache_hits) == (8, 0)
    assert first.X.shape == (8, 6) and first.X.dtype == np.float32
    assert first.y.tolist() == [0, 1] * 4
    again = build_features(folder, SPEC, cache_dir=cache, workers=1, progress=False, extractor=TOY)
    assert (again.computed, again.cache_hits) == (0, 8)
    assert np.array_equal(first.X, again.X) and again.inputs_digest == first.inputs_digest
    # Another spec is another key: everything recomputed, old entries untouched.
    other = build_features(folder, {**SPEC, "bins": 4}, cache_dir=cache, workers=1,
                           progress=False, extractor=TOY)
    assert (other.computed, other.X.shape) == (8, (8, 4))
    assert other.extractor_key != first.extractor_key


def test_changed_image_recomputes_only_that_scene(tmp_path):
    root = make_folder(tmp_path / "set", 4, seed=2, width=64, height=48)
    cache = tmp_path / "cache"
    a = build_features(root, SPEC, cache_dir=cache, workers=1, progress=False, extractor=TOY)
    import cv2

    p = root / "scenes" / f"{a.scene_ids[2]}_right.png"
    img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(p), 255 - img)
    b = build_features(root, SPEC, cache_dir=cache, workers=1, progress=False, extractor=TOY)
    assert (b.computed, b.cache_hits) == (1, 3)
    assert not np.array_equal(a.X[2], b.X[2]) and np.array_equal(a.X[[0, 1, 3]], b.X[[0, 1, 3]])
    assert a.inputs_digest != b.inputs_digest


def test_damaged_cache_entry_is_recomputed(folder, tmp_path):
    cache = tmp_path / "cache"
    a = build_features(folder, SPEC, cache_dir=cache, workers=1, progress=False, extractor=TOY)
    entries = sorted((cache / a.extractor_key).glob("*.npy"))
    assert len(entries) == 8
    entries[0].write_bytes(b"garbage")
    np.save(entries[1], np.array([np.nan] * 6, np.float32))
    b = build_features(folder, SPEC, cache_dir=cache, workers=1, progress=False, extractor=TOY)
    assert (b.computed, b.cache_hits) == (2, 6)
    assert np.array_equal(a.X, b.X)


def test_parallel_workers_give_the_same_features(folder, tmp_path):
    serial = build_features(folder, SPEC, use_cache=False, workers=1, progress=False, extractor=TOY)
    par = build_features(folder, SPEC, cache_dir=tmp_path / "c", workers=2, progress=False,
                         extractor=TOY)
    assert par.computed == 8
    assert np.array_equal(serial.X, par.X) and serial.scene_ids == par.scene_ids
    assert len(list((tmp_path / "c" / par.extractor_key).glob("*.npy"))) == 8


def test_undecodable_image_names_the_scene(tmp_path):
    root = make_folder(tmp_path / "set", 4, seed=3, width=64, height=48)
    sid = read_folder(root).scenes[1].scene_id
    (root / "scenes" / f"{sid}_left.png").write_bytes(b"\x89PNG broken")
    with pytest.raises(DatasetError, match=sid):
        build_features(root, SPEC, use_cache=False, workers=1, progress=False, extractor=TOY)


def test_provenance(folder):
    ds = build_features(folder, SPEC, use_cache=False, workers=1, progress=False, extractor=TOY)
    prov = ds.provenance()
    assert prov["seed"] == 1 and prov["n"] == 8 and prov["n_traversable"] == 4
    assert json.loads(json.dumps(prov)) == prov
