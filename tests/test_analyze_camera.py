"""``stereotrav analyze --camera URL``: a frame straight from a camera source, its calibration."""

import json
from pathlib import Path

from robot.cli import main

REPLAY = Path(__file__).parent / "data" / "oakd-indoor-replay"


def test_analyze_a_replayed_frame_with_the_camera_calibration(tmp_path, capsys):
    rc = main(["analyze", "--camera", f"replay://{REPLAY}", "--frame", "1", "--json",
               "--disparity-range", "96", "-o", str(tmp_path)])
    assert rc == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["ground"]["found"] is True       # real OAK-D floor, calibration from the folder
    assert 0.0 < report["obstacle_fraction"] < 1.0
    assert (tmp_path / "frame_000001_fusion.png").is_file()


def test_analyze_needs_images_or_a_camera(capsys):
    assert main(["analyze"]) == 2
    assert "LEFT RIGHT" in capsys.readouterr().err


def test_analyze_refuses_both(capsys, tmp_path):
    assert main(["analyze", "a.png", "b.png", "--camera", f"replay://{REPLAY}"]) == 2
    assert "not both" in capsys.readouterr().err
