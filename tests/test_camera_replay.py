"""replay:// over real OAK-D pairs and the other folder layouts; options; faults."""

from __future__ import annotations

import itertools
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception.calibration import StereoCalibration
from perception.calibration_io import apply_maps, load_calibration, save_opencv_stereo
from perception.camera import BACKENDS, CameraURLError, EndOfStream, open_camera
from perception.errors import CalibrationError, CameraNotFound, FrameError, UnknownSchemeError

DATA = Path(__file__).parent / "data" / "oakd-indoor-replay"
NAMES = ["corridor", "cycles", "desk"]


def _grey(path: Path) -> np.ndarray:
    return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)


@pytest.fixture()
def pairs(tmp_path: Path) -> Path:
    """A writable copy of the real pairs (tests below damage it)."""
    dst = tmp_path / "oak"
    shutil.copytree(DATA, dst)
    return dst


@pytest.mark.parametrize("prefetch", [0, 4])
def test_name_pairs_replay_real_images_bit_exact(prefetch: int) -> None:
    with open_camera(f"replay://{DATA}?prefetch={prefetch}") as cam:
        info = cam.camera_info
        assert info.backend == "replay" and info.extra["layout"] == "name-pairs"
        assert info.calibration.f == pytest.approx(451.0344543457031)
        frames = list(cam)
        assert cam.stats() == {"frames_read": 3, "frames_dropped": 0, "frame_errors": 0}
    assert [f.meta["name"] for f in frames] == NAMES
    assert [f.seq for f in frames] == [0, 1, 2]
    for f, name in zip(frames, NAMES, strict=True):
        assert f.left.dtype == np.uint8 and f.left.shape == (480, 640)
        assert np.array_equal(f.left, _grey(DATA / f"{name}_left.png"))
        assert np.array_equal(f.right, _grey(DATA / f"{name}_right.png"))
        assert f.color is None and f.disparity is None
    assert frames[0].host_time <= frames[1].host_time <= frames[2].host_time


def test_end_of_stream_then_closed(tmp_path: Path) -> None:
    cam = open_camera(f"replay://{DATA}")
    for _ in NAMES:
        assert cam.read() is not None
    with pytest.raises(EndOfStream, match="after 3 frames"):
        cam.read()
    cam.close()
    cam.close()  # twice is fine
    with pytest.raises(Exception, match="closed"):
        cam.read()


def test_loop_start_and_relative_url(monkeypatch: pytest.MonkeyPatch) -> None:
    with open_camera(f"replay://{DATA}?loop=1&start=cycles") as cam:
        frames = [cam.read() for _ in range(7)]
    assert [f.meta["name"] for f in frames] == ["cycles", "desk", "corridor", "cycles", "desk", "corridor", "cycles"]
    seqs = [f.seq for f in frames]
    assert seqs == sorted(seqs) and len(set(seqs)) == 7
    assert all(b.device_time > a.device_time for a, b in itertools.pairwise(frames))
    monkeypatch.chdir(DATA.parent)
    with open_camera("replay://oakd-indoor-replay?start=2") as cam:
        assert cam.read().meta["name"] == "desk"


def test_rate_paces_by_recorded_time_and_timeout_returns_none() -> None:
    # fps=20, rate=2 -> frames due every 25 ms
    with open_camera(f"replay://{DATA}?fps=20&rate=2&loop=1") as cam:
        t0 = time.monotonic()
        for _ in range(5):
            assert cam.read(timeout=1.0) is not None
        elapsed = time.monotonic() - t0
        assert 0.09 <= elapsed < 0.6  # 4 intervals of 25 ms after the first frame
    with open_camera(f"replay://{DATA}?fps=1&rate=1&loop=1") as cam:
        assert cam.read(timeout=1.0) is not None
        t = time.monotonic()
        assert cam.read(timeout=0.05) is None  # next frame is due in 1 s
        assert time.monotonic() - t < 0.5
        assert cam.read(timeout=2.0) is not None  # the held frame is delivered, not skipped
        assert cam.frames_dropped == 0


def test_left_right_folders_with_times(tmp_path: Path) -> None:
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        for i, name in enumerate(NAMES):
            shutil.copy(DATA / f"{name}_{side}.png", tmp_path / side / f"{i:06d}.png")
    shutil.copy(DATA / "stereodemo_calibration.json", tmp_path)
    (tmp_path / "times.txt").write_text("0.0\n0.5\n1.5\n")
    with open_camera(f"replay://{tmp_path}") as cam:
        assert cam.camera_info.extra["layout"] == "left-right"
        frames = list(cam)
    assert [f.device_time for f in frames] == [0.0, 0.5, 1.5]
    assert np.array_equal(frames[2].right, _grey(DATA / "desk_right.png"))


def _kitti(tmp_path: Path, grey: bool, colour: bool) -> Path:
    seq = tmp_path / "sequences" / "00"
    calib = StereoCalibration(f=451.0344543457031, cx=299.0, cy=255.0, baseline=0.075, width=640, height=480)
    rows = []
    for i, tx in enumerate([0.0, -calib.f * calib.baseline] * 2):
        P = np.array([[calib.f, 0, calib.cx, tx], [0, calib.f, calib.cy, 0], [0, 0, 1, 0]])
        rows.append(f"P{i}: " + " ".join(f"{v:.12e}" for v in P.ravel()))
    seq.mkdir(parents=True)
    (seq / "calib.txt").write_text("\n".join(rows) + "\n")
    for cam_i, side in ((0, "left"), (1, "right")):
        if grey:
            (seq / f"image_{cam_i}").mkdir()
        if colour:
            (seq / f"image_{cam_i + 2}").mkdir()
        for i, name in enumerate(NAMES):
            g = _grey(DATA / f"{name}_{side}.png")
            if grey:
                cv2.imwrite(str(seq / f"image_{cam_i}" / f"{i:06d}.png"), g)
            if colour:  # a colour view whose grey conversion is the original grey image
                cv2.imwrite(str(seq / f"image_{cam_i + 2}" / f"{i:06d}.png"), cv2.merge([g, g, g]))
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(3)))
    return seq


def test_kitti_grey_and_colour_layouts(tmp_path: Path) -> None:
    seq = _kitti(tmp_path, grey=True, colour=True)
    with open_camera(f"replay://{seq}") as cam:
        assert cam.camera_info.extra["layout"] == "kitti-grey"
        assert cam.camera_info.calibration.baseline == pytest.approx(0.075)
        assert cam.camera_info.calibration.size == (640, 480)  # from the images
        f = cam.read()
        assert f.color is None and np.array_equal(f.left, _grey(DATA / "corridor_left.png"))
    with open_camera(f"replay://{seq}?pair=color") as cam:
        assert cam.camera_info.extra["layout"] == "kitti-color" and cam.camera_info.has_color
        f = cam.read()
        assert f.color.shape == (480, 640, 3)
        assert np.array_equal(f.left, _grey(DATA / "corridor_left.png"))
    with pytest.raises(CameraURLError, match="pair"):
        open_camera(f"replay://{seq}?pair=infrared")


def test_sim_dataset_layout_with_colour(tmp_path: Path) -> None:
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    rng = np.random.default_rng(0)
    calib = StereoCalibration(f=300.0, cx=80.0, cy=50.0, baseline=0.1, width=160, height=100)
    (tmp_path / "calibration.json").write_text(json.dumps(calib.to_dict()))
    (tmp_path / "dataset.json").write_text(json.dumps({"format": "stereotrav-sim", "version": 1,
                                                       "calibration": calib.to_dict()}))
    (tmp_path / "labels.csv").write_text("scene_id,label,distance_m,obstacle_kind,ground_kind\n"
                                         "s0002,non-traversable,1.25,box,grass\n")
    imgs = {}
    for sid in ("s0001", "s0002"):
        imgs[sid] = {k: rng.integers(0, 256, (100, 160), dtype=np.uint8) for k in ("left", "right")}
        imgs[sid]["color"] = rng.integers(0, 256, (100, 160, 3), dtype=np.uint8)
        for k, v in imgs[sid].items():
            cv2.imwrite(str(scenes / f"{sid}_{k}.png"), v)
        cv2.imwrite(str(scenes / f"{sid}_disp.png"), np.zeros((100, 160), np.uint16))
    with open_camera(f"replay://{tmp_path}") as cam:
        assert cam.camera_info.extra["layout"] == "stereotrav-sim"
        assert cam.camera_info.calibration.to_dict() == calib.to_dict()
        frames = list(cam)
    assert [f.meta["name"] for f in frames] == ["s0001", "s0002"]
    for f in frames:
        src = imgs[f.meta["name"]]
        assert np.array_equal(f.left, src["left"]) and np.array_equal(f.right, src["right"])
        assert np.array_equal(f.color, src["color"])
        assert f.meta["ground_truth_disparity"].endswith("_disp.png")
    assert "labels" not in frames[0].meta
    assert frames[1].meta["labels"]["label"] == "non-traversable"
    assert frames[1].meta["labels"]["distance_m"] == "1.25"


def test_raw_images_with_opencv_calibration_are_rectified(tmp_path: Path) -> None:
    K = np.array([[450.0, 0, 320], [0, 450, 240], [0, 0, 1]])
    D = [-0.1, 0.03, 0, 0, 0]
    for name in NAMES:
        for side in ("left", "right"):
            shutil.copy(DATA / f"{name}_{side}.png", tmp_path)
    yaml = save_opencv_stereo(tmp_path / "stereo.yaml", K, D, K, D, np.eye(3), [-0.075, 0, 0], (640, 480))
    with open_camera(f"replay://{tmp_path}?calib={yaml}") as cam:
        calib = cam.camera_info.calibration
        assert calib.maps is not None
        f = cam.read()
    ref = load_calibration(yaml)
    want_l, want_r = apply_maps(ref, _grey(DATA / "corridor_left.png"), _grey(DATA / "corridor_right.png"))
    assert np.array_equal(f.left, want_l) and np.array_equal(f.right, want_r)
    assert not np.array_equal(f.left, _grey(DATA / "corridor_left.png"))  # really remapped


# ------------------------------------------------------------------------------------------
# faults


def test_missing_right_image_is_one_frame_error_and_a_counted_gap(pairs: Path) -> None:
    (pairs / "cycles_right.png").unlink()
    with open_camera(f"replay://{pairs}") as cam:
        assert cam.camera_info.extra["incomplete"] == ["cycles"]
        assert cam.read().meta["name"] == "corridor"
        with pytest.raises(FrameError, match="cycles.*right image missing"):
            cam.read()
        last = cam.read()
        assert last.meta["name"] == "desk" and last.seq == 2
        assert cam.stats() == {"frames_read": 2, "frames_dropped": 1, "frame_errors": 1}


def test_corrupt_and_vanished_files(pairs: Path) -> None:
    (pairs / "corridor_left.png").write_bytes(b"\x89PNG\r\n\x1a\n not really")
    with open_camera(f"replay://{pairs}?prefetch=0") as cam:
        with pytest.raises(FrameError, match="cannot decode left"):
            cam.read()
        (pairs / "cycles_right.png").unlink()  # disappears during the replay
        with pytest.raises(FrameError, match="right"):
            cam.read()
        assert cam.read().meta["name"] == "desk"


def test_left_and_right_of_different_sizes(pairs: Path) -> None:
    img = _grey(pairs / "desk_right.png")
    cv2.imwrite(str(pairs / "desk_right.png"), img[:, :600])
    with open_camera(f"replay://{pairs}") as cam:
        cam.read(), cam.read()
        with pytest.raises(FrameError, match="640x480 but right is 600x480"):
            cam.read()


def test_calibration_that_does_not_match_the_images(pairs: Path) -> None:
    doc = json.loads((pairs / "stereodemo_calibration.json").read_text())
    doc["height"] = 400
    (pairs / "stereodemo_calibration.json").write_text(json.dumps(doc))
    with pytest.raises(CalibrationError, match="640x400.*640x480"):
        open_camera(f"replay://{pairs}")


def test_bad_urls(tmp_path: Path) -> None:
    with pytest.raises(CameraNotFound):
        open_camera(f"replay://{tmp_path}/nothing-here")
    with pytest.raises(CameraNotFound, match="no stereo pairs"):
        open_camera(f"replay://{tmp_path}")
    with pytest.raises(CameraURLError, match="unknown option 'speed'"):
        open_camera(f"replay://{DATA}?speed=2")
    with pytest.raises(CameraURLError, match="rate"):
        open_camera(f"replay://{DATA}?rate=-1")
    with pytest.raises(CameraURLError, match="start"):
        open_camera(f"replay://{DATA}?start=nope")
    with pytest.raises(CalibrationError, match="not found"):
        open_camera(f"replay://{DATA}?calib={tmp_path}/none.yaml")
    with pytest.raises(UnknownSchemeError, match="replay://"):
        open_camera("gopro://x")
    assert {"replay", "v4l2", "oak"} <= set(BACKENDS)


def test_replay_never_imports_depthai() -> None:
    code = ("import sys; from perception.camera import open_camera;"
            f"c = open_camera('replay://{DATA}'); c.read(); c.close();"
            "print('depthai' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).parents[1])
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_calib_none_ignores_the_calibration_beside_the_images() -> None:
    with open_camera(f"replay://{DATA}?calib=none") as cam:
        assert cam.camera_info.calibration is None
        assert np.array_equal(cam.read().left, _grey(DATA / "corridor_left.png"))
