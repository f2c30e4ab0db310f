"""stereotrav calibrate on rendered chessboard pairs of a rig with known geometry."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from perception.calibration_io import load_calibration
from perception.camera.calibrate import calibrate_folder
from perception.errors import CalibrationError
from robot.cli import main

W, H = 640, 400
K = np.array([[420.0, 0, 318.0], [0, 420.0, 203.0], [0, 0, 1]])
BASELINE = 0.09
BOARD = (8, 5)  # inner corners
SQUARE = 0.03
PX = 40  # texture pixels per square


def _texture() -> tuple[np.ndarray, np.ndarray]:
    cols, rows = BOARD[0] + 1, BOARD[1] + 1
    margin = PX
    tex = np.full((rows * PX + 2 * margin, cols * PX + 2 * margin), 255, np.uint8)
    for r in range(rows):
        for c in range(cols):
            if (r + c) % 2 == 0:
                tex[margin + r * PX: margin + (r + 1) * PX, margin + c * PX: margin + (c + 1) * PX] = 0
    # texture pixel -> board metres, origin at the first inner corner
    A = np.array([[SQUARE / PX, 0, -(margin + PX) * SQUARE / PX],
                  [0, SQUARE / PX, -(margin + PX) * SQUARE / PX], [0, 0, 1]])
    return tex, A


def _render(tex: np.ndarray, A: np.ndarray, rvec: np.ndarray, t: np.ndarray) -> np.ndarray:
    R, _ = cv2.Rodrigues(rvec)
    H_board = K @ np.column_stack([R[:, 0], R[:, 1], t])  # board metres (X, Y, 1) -> pixels
    img = cv2.warpPerspective(tex, H_board @ A, (W, H), flags=cv2.INTER_AREA, borderValue=180)
    return cv2.GaussianBlur(img, (3, 3), 0.6)


def _write_pairs(folder: Path, n: int) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    tex, A = _texture()
    rng = np.random.default_rng(3)
    for i in range(n):
        rvec = rng.uniform(-0.35, 0.35, 3) * np.array([1, 1, 0.3])
        t = np.array([rng.uniform(-0.12, 0.02), rng.uniform(-0.09, 0.0), rng.uniform(0.55, 0.8)])
        cv2.imwrite(str(folder / f"b{i:02d}_left.png"), _render(tex, A, rvec, t))
        # right camera sits BASELINE to the right: the board is BASELINE further left in its frame
        cv2.imwrite(str(folder / f"b{i:02d}_right.png"), _render(tex, A, rvec, t - [BASELINE, 0, 0]))


def test_calibrate_recovers_the_rig(tmp_path: Path) -> None:
    _write_pairs(tmp_path / "pairs", 10)
    res = calibrate_folder(tmp_path / "pairs", BOARD, SQUARE, tmp_path / "stereo.yaml")
    assert res.pairs_used >= 8 and res.rms < 0.5
    c = res.calibration
    assert c.baseline == pytest.approx(BASELINE, rel=0.02)
    assert c.f == pytest.approx(K[0, 0], rel=0.03)  # no zoom into a sliver of valid pixels
    assert abs(c.cy - K[1, 2]) < 10
    assert c.size == (W, H) and c.maps is not None
    # the written file is what the robot will load
    again = load_calibration(tmp_path / "stereo.yaml")
    assert again.to_dict() == c.to_dict()


def test_calibrate_cli_and_too_few_boards(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _write_pairs(tmp_path / "few", 3)
    with pytest.raises(CalibrationError, match="need at least"):
        calibrate_folder(tmp_path / "few", BOARD, SQUARE, tmp_path / "x.yaml")
    assert main(["calibrate", str(tmp_path / "few"), "--board", "8x5", "--square", "0.03",
                 "--out", str(tmp_path / "x.yaml")]) == 2
    assert "need at least" in capsys.readouterr().err
    assert not (tmp_path / "x.yaml").exists()


def test_calibrate_from_a_recording_through_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Record raw chessboard views, calibrate from the recording, then replay it rectified."""
    _write_pairs(tmp_path / "pairs", 8)
    rec = tmp_path / "boards.mcap"
    assert main(["record", "--camera", f"replay://{tmp_path / 'pairs'}?calib=none", "--out", str(rec)]) == 0
    yaml = tmp_path / "stereo.yaml"
    assert main(["calibrate", f"replay://{rec}?calib=none", "--board", "8x5", "--square", "0.03",
                 "--out", str(yaml)]) == 0
    assert "8/8 pairs" in capsys.readouterr().out
    c = load_calibration(yaml)
    assert c.baseline == pytest.approx(BASELINE, rel=0.02)
    from perception.calibration_io import apply_maps
    from perception.camera import open_camera

    raw = cv2.imread(str(tmp_path / "pairs" / "b00_left.png"), cv2.IMREAD_GRAYSCALE)
    raw_r = cv2.imread(str(tmp_path / "pairs" / "b00_right.png"), cv2.IMREAD_GRAYSCALE)
    with open_camera(f"replay://{rec}?calib={yaml}") as cam:
        f = cam.read()
    want_l, want_r = apply_maps(c, raw, raw_r)
    assert np.array_equal(f.left, want_l) and np.array_equal(f.right, want_r)
