"""``stereotrav bench depth`` on a real PyBullet render: the table, the CSV and the PNG, and a
curve that behaves like stereo (error grows with distance)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from robot.tools.depth_bench import bench_depth, error_curve


def test_error_curve_bins_median_and_p90():
    true = np.repeat([0.5, 1.5], 100)
    err = np.concatenate([np.linspace(0, 1, 100), np.linspace(0, 2, 100)])
    rows = error_curve(true, err, np.array([0.0, 1.0, 2.0, 3.0]))
    assert [r["count"] for r in rows] == [100, 100, 0]
    assert rows[0]["median_m"] == pytest.approx(0.5) and rows[1]["p90_m"] == pytest.approx(1.8)
    assert np.isnan(rows[2]["median_m"])


def test_bench_depth_on_a_rendered_scene(tmp_path, capsys):
    pytest.importorskip("pybullet")
    rc = bench_depth(["--scenes", "1", "--matchers", "kostavelis", "--out", str(tmp_path)])
    assert rc == 0
    assert (tmp_path / "depth_error.png").stat().st_size > 10_000
    with open(tmp_path / "depth_error.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if r["count"] != "0"]
    med = {float(r["lo_m"]): float(r["median_m"]) for r in rows if r["median_m"] != "nan"}
    assert len(med) >= 4
    near, far = min(med), max(med)
    assert med[far] > 3 * med[near]  # depth error of stereo grows with distance
    assert "kostavelis med/p90" in capsys.readouterr().out


def test_bench_depth_refuses_an_unknown_matcher(capsys):
    assert bench_depth(["--matchers", "magic"]) == 2
    assert "magic" in capsys.readouterr().err
