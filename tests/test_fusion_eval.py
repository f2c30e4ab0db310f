"""Scoring and the fusion-eval tool on a tiny dataset written in the sim layout (contract 1)."""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest

from perception import disparity as fmt
from perception.errors import InputError
from perception.tools.fusion_eval import Counts, evaluate, format_table, score

from fusion_scenes import scene


def test_score_counts_only_ground_and_obstacle_pixels():
    mask = np.array([[0, 1, 1, 2, 2, 3]], np.uint8)
    pred = np.array([[True, True, False, True, False, True]])
    c = score(pred, mask)
    assert (c.tp, c.fp, c.fn, c.tn) == (2, 1, 1, 1)
    assert c.precision == pytest.approx(2 / 3) and c.recall == pytest.approx(2 / 3)
    assert c.f1 == pytest.approx(2 / 3)
    with pytest.raises(InputError):
        score(pred[:, :3], mask)


def test_counts_add_and_empty_are_zero_not_nan():
    total = Counts()
    assert total.f1 == 0.0 and total.precision == 0.0
    total += Counts(tp=3, fp=1)
    total += Counts(fn=3)
    assert total.to_dict()["precision"] == 0.75 and total.recall == 0.5


def _write_dataset(root, scenes):
    (root / "scenes").mkdir(parents=True)
    rows = []
    cal = None
    for i, kw in enumerate(scenes):
        img, disp, _, gt, cal = scene(**kw, seed=i)
        sid = f"s{i:03d}"
        grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        cv2.imwrite(str(root / "scenes" / f"{sid}_left.png"), grey)
        cv2.imwrite(str(root / "scenes" / f"{sid}_right.png"), grey)  # unused with matcher gt
        cv2.imwrite(str(root / "scenes" / f"{sid}_color.png"), img)
        cv2.imwrite(str(root / "scenes" / f"{sid}_disp.png"), fmt.to_kitti_png16(disp))
        mask = np.where(fmt.valid_mask(disp), 1, 0).astype(np.uint8)
        mask[gt] = 2
        cv2.imwrite(str(root / "scenes" / f"{sid}_mask.png"), mask)
        rows.append({"scene_id": sid, "label": "non-traversable", "distance_m": "3.0",
                     "obstacle_kind": "box", "ground_kind": "rough" if kw.get("rough_px") else "flat"})
    (root / "calibration.json").write_text(json.dumps(cal.to_dict()))
    specs = [{"scene_id": r["scene_id"],
              "scene": {"setting": "outdoor" if r["ground_kind"] == "rough" else "indoor",
                        "terrain": r["ground_kind"],
                        "obstacles": [{"role": "target", "size": [0.3, 0.3, 0.25]}]}}
             for r in rows]
    (root / "scenes.jsonl").write_text("".join(json.dumps(x) + "\n" for x in specs))
    with (root / "labels.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def test_evaluate_on_sim_layout_fused_beats_depth_on_rough_ground(tmp_path):
    pytest.importorskip("perception.terrain")
    box = (200, 300, 3.0, 0.25, (40, 40, 200))
    _write_dataset(tmp_path, [dict(boxes=[box], rough_px=1.5), dict(boxes=[box])])
    report = evaluate(tmp_path, matcher="gt", overlay_dir=tmp_path / "ov", tolerance_px=1.0,
                      group_by="ground_kind")
    groups = report["groups"]
    assert set(groups) == {"rough", "flat", "ALL"} and groups["ALL"]["n"] == 2
    assert groups["rough"]["fused"]["f1"] > groups["rough"]["depth"]["f1"] + 0.2
    assert groups["flat"]["fused"]["f1"] >= groups["flat"]["depth"]["f1"] - 0.05
    assert (tmp_path / "ov" / "s000_fusion.png").is_file()
    table = format_table(report)
    assert "| rough | 1 (0) |" in table
    json.dumps(report)


def test_evaluate_rejects_unknown_matcher(tmp_path):
    pytest.importorskip("perception.terrain")
    with pytest.raises(InputError, match="matcher"):
        evaluate(tmp_path, matcher="magic")


def test_fusion_report_writes_overlay_and_json_summary(tmp_path):
    from types import SimpleNamespace

    from fusion_scenes import depth_obstacles
    from perception.tools.fusion_eval import fusion_report

    img, disp, line, gt, cal = scene(boxes=[(200, 300, 3.0, 0.25, (40, 40, 200))])
    tr = SimpleNamespace(ground=line, obstacle=depth_obstacles(disp, line, 1.0))
    summary, files = fusion_report(img, disp, tr, cal, tmp_path, "x")
    pic = cv2.imread(str(files["fusion"]))
    assert pic.shape == img.shape
    assert pic[gt].mean(axis=0)[2] > pic[gt].mean(axis=0)[1] + 60  # red over the box
    back = json.loads(json.dumps(summary))
    assert back["fractions"]["obstacle"] > 0 and back["steering"]["free_ahead_m"] > 0


def test_subsets_select_scenes_and_no_ground_scenes_are_counted_apart(tmp_path):
    pytest.importorskip("perception.terrain")
    box = (200, 300, 3.0, 0.25, (40, 40, 200))
    _write_dataset(tmp_path, [dict(boxes=[box], rough_px=1.5), dict(boxes=[box])])
    rough = evaluate(tmp_path, matcher="gt", subset="rough-low", group_by="ground_kind")
    assert [r["scene_id"] for r in rough["scenes"]] == ["s000"]
    flat = evaluate(tmp_path, matcher="gt", subset="flat-indoor", group_by="ground_kind")
    assert [r["scene_id"] for r in flat["scenes"]] == ["s001"]
    # A scene whose disparity is all gone has no ground: scored for neither map.
    png = tmp_path / "scenes" / "s001_disp.png"
    cv2.imwrite(str(png), np.zeros((400, 640), np.uint16))
    flat = evaluate(tmp_path, matcher="gt", subset="flat-indoor", group_by="ground_kind")
    g = flat["groups"]["flat"]
    assert g["n"] == 0 and g["no_ground"] == 1 and g["fused"]["tp"] == 0
    with pytest.raises(InputError, match="subset"):
        evaluate(tmp_path, matcher="gt", subset="steep")


def test_analyze_writes_fusion_overlay_and_summary(tmp_path, capsys):
    from pathlib import Path

    import perception
    from robot.cli import main

    data = Path(perception.__file__).parent / "data"
    left = data / "living_room_left.png"
    # A colour reference registered to the left image (false colour: exercises the Lab path).
    colour = tmp_path / "living_room_color.png"
    cv2.imwrite(str(colour), cv2.applyColorMap(cv2.imread(str(left), 0), cv2.COLORMAP_JET))
    rc = main(["analyze", str(left), str(data / "living_room_right.png"),
               "--calib", str(data / "calibration.json"), "--disparity-range", "96",
               "--color", str(colour), "-o", str(tmp_path)])
    assert rc == 0
    assert "fusion:" in capsys.readouterr().out
    report = json.loads((tmp_path / "living_room.json").read_text())
    fu = report["fusion"]
    assert sum(fu["fractions"].values()) == pytest.approx(1.0, abs=1e-3)
    assert (fu["steering"] is None) == (not report["ground"]["found"])
    if report["ground"]["found"]:
        assert fu["ground_colour"]["channels"] == "Lab" and fu["fractions"]["traversable"] > 0
    pic = cv2.imread(str(tmp_path / "living_room_fusion.png"))
    assert pic is not None and pic.shape[:2] == (480, 640)
