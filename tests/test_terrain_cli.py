"""``stereotrav analyze`` end to end on a real OAK-D pair: JSON fields and the pictures."""

from __future__ import annotations

import json
from pathlib import Path

import cv2

from robot.cli import main

DATA = Path(__file__).parent / "data" / "oakd-indoor"


def test_analyze_writes_json_and_pictures(tmp_path, capsys):
    left, right = DATA / "donkey_toy_left.png", DATA / "donkey_toy_right.png"
    rc = main([
        "analyze", str(left), str(right), "--calib", str(DATA / "calibration.json"),
        "-o", str(tmp_path), "--json", "--disparity-range", "96",
    ])
    assert rc == 0
    report = json.loads(capsys.readouterr().out)
    g = report["ground"]
    assert g["found"] is True and g["reason"] == ""
    assert 0.02 < g["slope"] < 0.5 and isinstance(g["intercept"], float)
    assert 0.3 < g["camera_height_m"] < 2.0
    assert 0.0 < report["obstacle_fraction"] < 1.0
    assert len(report["features"]) == 32 and max(report["features"]) > 0
    assert report["feature_spec"]["disparity_range"] == 96
    assert {"match", "vdisparity", "ground", "obstacle", "features"} <= set(report["timings_ms"])
    for name in ("obstacles", "disparity", "vdisparity", "features", "summary"):
        img = cv2.imread(report["files"][name])
        assert img is not None and img.shape[0] == 480, name
    assert cv2.imread(report["files"]["obstacles"]).shape[1] == 640
    # The obstacle picture marks the toy red: pure-ish red pixels exist where the toy is.
    pic = cv2.imread(report["files"]["obstacles"]).astype(int)
    toy = pic[190:300, 180:330]
    reddish = (toy[..., 2] > 150) & (toy[..., 1] < 100) & (toy[..., 0] < 100)
    assert reddish.mean() > 0.3
    assert json.loads((tmp_path / "donkey_toy.json").read_text())["ground"] == g


def test_analyze_rows_form_has_one_feature_per_row(capsys):
    rc = main([
        "analyze", str(DATA / "toy_left.png"), str(DATA / "toy_right.png"),
        "--json", "--disparity-range", "96", "--form", "rows",
    ])
    assert rc == 0
    report = json.loads(capsys.readouterr().out)
    assert len(report["features"]) == 480
    assert report["feature_spec"]["form"] == "rows"


def test_analyze_reports_bad_input_without_a_traceback(tmp_path, capsys):
    rc = main(["analyze", str(tmp_path / "missing.png"), str(DATA / "toy_right.png")])
    assert rc == 2
    assert "not found" in capsys.readouterr().err
    rc = main([
        "analyze", str(DATA / "toy_left.png"), str(DATA / "toy_right.png"), "--roughness", "0.05",
    ])
    assert rc == 2
    assert "--calib" in capsys.readouterr().err
    bad = tmp_path / "calib.json"
    bad.write_text(json.dumps({"f": 400, "cx": 1, "cy": 1, "baseline": 0.1, "width": 320, "height": 240}))
    rc = main(["analyze", str(DATA / "toy_left.png"), str(DATA / "toy_right.png"), "--calib", str(bad)])
    assert rc == 2
    assert "320x240" in capsys.readouterr().err


def test_bench_terrain_times_every_stage_of_the_shipped_spec(capsys) -> None:
    # it once failed outright: a spec rebuilt from a few of DEFAULT_SPEC's fields lost the
    # ground form's distance bins
    rc = main(["bench", "terrain", "--repeat", "2"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "ground found: True" in out
    for stage in ("vdisparity", "fit_ground_line", "obstacle_mask", "features (the shipped spec's form)",
                  "all four stages", "tracking prior"):
        assert stage in out, stage
