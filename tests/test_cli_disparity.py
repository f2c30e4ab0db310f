"""``stereotrav disparity`` end to end through the real entry point."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from perception import disparity as fmt
from robot.cli import main


@pytest.fixture()
def pair(tmp_path, motorcycle):
    left, right, _ = motorcycle
    lp, rp = tmp_path / "l.png", tmp_path / "r.jpg"
    cv2.imwrite(str(lp), left[:200, :400])
    cv2.imwrite(str(rp), right[:200, :400], [cv2.IMWRITE_JPEG_QUALITY, 98])
    return lp, rp


@pytest.mark.parametrize("method", ["kostavelis", "bm", "sgbm"])
def test_writes_npy_with_nan_for_missing(pair, tmp_path, method):
    out = tmp_path / f"d_{method}.npy"
    assert main(["disparity", str(pair[0]), str(pair[1]), "-o", str(out), "--method", method,
                 "--disparity-range", "64"]) == 0
    d = np.load(out)
    assert d.dtype == np.float32 and d.shape == (200, 400)
    assert np.isnan(d).any() and np.isfinite(d).mean() > 0.3
    assert np.nanmax(d) < 64


def test_writes_kitti_png_and_preview(pair, tmp_path):
    out = tmp_path / "d.png"
    assert main(["disparity", str(pair[0]), str(pair[1]), "-o", str(out), "--preview"]) == 0
    png = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16
    fx = fmt.from_kitti_png16(png)
    assert (fx == fmt.INVALID).any() and (png > 0).mean() > 0.3
    prev = cv2.imread(str(tmp_path / "d_preview.png"))
    assert prev.shape == (200, 400, 3)


def test_missing_file_is_a_clear_error(tmp_path, capsys):
    rc = main(["disparity", str(tmp_path / "nope.png"), str(tmp_path / "x.png"), "-o",
               str(tmp_path / "o.npy")])
    assert rc == 2
    assert "image not found" in capsys.readouterr().err


def test_bad_output_suffix_is_a_clear_error(pair, tmp_path, capsys):
    assert main(["disparity", str(pair[0]), str(pair[1]), "-o", str(tmp_path / "o.tif")]) == 2
    assert ".npy or .png" in capsys.readouterr().err


def test_demo_writes_pictures(tmp_path):
    assert main(["demo", "--out", str(tmp_path / "demo")]) == 0
    assert cv2.imread(str(tmp_path / "demo" / "disparity_preview.png")).shape == (480, 640, 3)
