"""Every calibration format on real files: values, rectification maps, and the typed faults."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception.calibration import StereoCalibration
from perception.calibration_io import (
    apply_maps,
    from_depthai,
    load_calibration,
    save_opencv_stereo,
)
from perception.errors import CalibrationError

DATA = Path(__file__).parent / "data" / "oakd-indoor-replay"

# KITTI odometry sequence 00 calib.txt (published values)
KITTI_00 = """P0: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 0.000000000000e+00 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
P1: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 -3.861448000000e+02 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
P2: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 4.538225000000e+01 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 -1.130887000000e-01 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 3.779761000000e-03
P3: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 -3.372877000000e+02 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 2.369057000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 4.915215000000e-03
Tr: 4.276802385584e-04 -9.999672484946e-01 -8.084491683471e-03 -1.198459927713e-02 -7.210626507497e-03 8.081198471645e-03 -9.999413164504e-01 -5.403984729748e-02 9.999738645903e-01 4.859485810390e-04 -7.206933692422e-03 -2.921968648686e-01
"""

K1 = np.array([[452.0, 0, 318.5], [0, 451.0, 241.0], [0, 0, 1]])
K2 = np.array([[449.0, 0, 322.0], [0, 450.0, 238.5], [0, 0, 1]])
D1 = np.array([-0.12, 0.05, 0.001, -0.0005, 0.0])
D2 = np.array([-0.10, 0.04, -0.001, 0.0008, 0.0])
SIZE = (640, 480)
B = 0.075


# ------------------------------------------------------------------------------------------
# stereodemo, ours, sim


def test_stereodemo_json_from_the_real_data_set() -> None:
    c = load_calibration(DATA / "stereodemo_calibration.json")
    assert c.f == pytest.approx(451.0344543457031)
    assert (c.cx, c.cy) == pytest.approx((299.03839111328125, 255.16502380371094))
    assert c.baseline == pytest.approx(0.075)
    assert c.size == (640, 480)
    assert c.doffs == 0.0 and c.maps is None
    # depth of a 67.7 px disparity is the 0.5 m noted in the data set's SOURCE
    assert float(c.depth_m(67.655)) == pytest.approx(0.5, rel=1e-3)


def test_stereodemo_with_unequal_principal_points_sets_doffs(tmp_path: Path) -> None:
    doc = json.loads((DATA / "stereodemo_calibration.json").read_text())
    doc["cx1"] = doc["cx0"] + 12.5
    p = tmp_path / "s.json"
    p.write_text(json.dumps(doc))
    assert load_calibration(p).doffs == pytest.approx(12.5)


def test_our_json_round_trips_and_sim_dataset_json_is_read(tmp_path: Path) -> None:
    c = StereoCalibration(f=441.25, cx=320.5, cy=199.5, baseline=0.12, width=640, height=400, doffs=1.5)
    (tmp_path / "calibration.json").write_text(json.dumps(c.to_dict()))
    assert load_calibration(tmp_path / "calibration.json").to_dict() == c.to_dict()
    ds = {"format": "stereotrav-sim", "version": 1, "seed": 3, "calibration": c.to_dict()}
    (tmp_path / "dataset.json").write_text(json.dumps(ds))
    assert load_calibration(tmp_path / "dataset.json").to_dict() == c.to_dict()


# ------------------------------------------------------------------------------------------
# OpenCV stereo calibration (raw images -> rectification maps)


def _float_maps(calib: StereoCalibration) -> tuple[np.ndarray, ...]:
    lx, ly, rx, ry = calib.maps
    fl = cv2.convertMaps(lx, ly, cv2.CV_32FC1)
    fr = cv2.convertMaps(rx, ry, cv2.CV_32FC1)
    return (*fl, *fr)


def _bilinear(m: np.ndarray, u: float, v: float) -> float:
    x0, y0 = int(np.floor(u)), int(np.floor(v))
    a, b = u - x0, v - y0
    return float((1 - a) * (1 - b) * m[y0, x0] + a * (1 - b) * m[y0, x0 + 1]
                 + (1 - a) * b * m[y0 + 1, x0] + a * b * m[y0 + 1, x0 + 1])


def _check_rectified_geometry(calib: StereoCalibration, K1, D1, K2, D2) -> None:
    """3-D points seen through the raw cameras land where f, cx, cy, baseline predict.

    A point at rectified left pixel (u, v) and depth Z sits at X = (u - cx) Z / f, ...; projected
    through the raw, distorted cameras (cv2.projectPoints) it must be where the remap tables say
    the rectified pixels (u, v) and (u - f B / Z, v) come from.
    """
    lxf, lyf, rxf, ryf = _float_maps(calib)
    f, cx, cy, b = calib.f, calib.cx, calib.cy, calib.baseline
    for u, v, z in [(320, 240, 1.0), (120, 90, 2.5), (530, 400, 0.8), (400, 150, 4.0)]:
        X = np.array([[(u - cx) * z / f, (v - cy) * z / f, z]])
        raw_l, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K1, D1)
        raw_r, _ = cv2.projectPoints(X, np.zeros(3), np.array([-b, 0.0, 0.0]), K2, D2)
        assert lxf[v, u] == pytest.approx(raw_l[0, 0, 0], abs=0.1)
        assert lyf[v, u] == pytest.approx(raw_l[0, 0, 1], abs=0.1)
        ur = u - f * b / z - calib.doffs
        assert _bilinear(rxf, ur, v) == pytest.approx(raw_r[0, 0, 0], abs=0.1)
        assert _bilinear(ryf, ur, v) == pytest.approx(raw_r[0, 0, 1], abs=0.1)


def test_opencv_yaml_written_by_filestorage_rectifies_correctly(tmp_path: Path) -> None:
    p = save_opencv_stereo(tmp_path / "stereo.yaml", K1, D1, K2, D2, np.eye(3), [-B, 0, 0], SIZE)
    assert p.read_text().startswith("%YAML")
    c = load_calibration(p)
    assert c.size == SIZE and c.baseline == pytest.approx(B)
    assert c.maps is not None and c.maps[0].dtype == np.int16 and c.maps[0].shape == (480, 640, 2)
    _check_rectified_geometry(c, K1, D1, K2, D2)


def test_opencv_json_with_plain_lists_and_millimetres(tmp_path: Path) -> None:
    # no units key: |T| = 75 must mean millimetres
    doc = {"K1": K1.tolist(), "D1": D1.tolist(), "K2": K2.ravel().tolist(), "D2": [D2.tolist()],
           "R": np.eye(3).tolist(), "T": [-75.0, 0.0, 0.0], "image_width": 640, "image_height": 480}
    p = tmp_path / "stereo.json"
    p.write_text(json.dumps(doc))
    c = load_calibration(p)
    assert c.baseline == pytest.approx(0.075)  # |T| = 75 read as millimetres
    _check_rectified_geometry(c, K1, D1, K2, D2)
    yaml_c = load_calibration(save_opencv_stereo(tmp_path / "s.yaml", K1, D1, K2, D2, np.eye(3), [-B, 0, 0], SIZE))
    assert (c.f, c.cx, c.cy) == pytest.approx((yaml_c.f, yaml_c.cx, yaml_c.cy))


def test_opencv_sample_split_files_and_size_argument(tmp_path: Path) -> None:
    """OpenCV's stereo_calib sample writes intrinsics.yml (M1..) and extrinsics.yml (R, T ...)."""
    fs = cv2.FileStorage(str(tmp_path / "intrinsics.yml"), cv2.FILE_STORAGE_WRITE)
    for k, m in (("M1", K1), ("D1", D1.reshape(1, -1)), ("M2", K2), ("D2", D2.reshape(1, -1))):
        fs.write(k, m)
    fs.release()
    fs = cv2.FileStorage(str(tmp_path / "extrinsics.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("R", np.eye(3))
    fs.write("T", np.array([[-B], [0.0], [0.0]]))
    fs.release()
    paths = [tmp_path / "intrinsics.yml", tmp_path / "extrinsics.yml"]
    with pytest.raises(CalibrationError, match="no image size"):
        load_calibration(paths)
    c = load_calibration(paths, image_size=SIZE)
    assert c.size == SIZE
    _check_rectified_geometry(c, K1, D1, K2, D2)


def test_opencv_rectified_images_line_up_on_rows(tmp_path: Path) -> None:
    """A rotated rig: after apply_maps a 3-D point is on the same row in both images."""
    R, _ = cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))
    T = np.array([-B, 0.002, 0.001])
    c = load_calibration(save_opencv_stereo(tmp_path / "r.yaml", K1, D1, K2, D2, R, T, SIZE))
    pts = np.array([[0.1, 0.05, 1.2], [-0.3, -0.1, 2.0], [0.2, 0.15, 0.9]])
    left = np.zeros((480, 640), np.uint8)
    right = np.zeros_like(left)
    rvec, _ = cv2.Rodrigues(R)
    for X in pts:
        pl, _ = cv2.projectPoints(X[None], np.zeros(3), np.zeros(3), K1, D1)
        pr, _ = cv2.projectPoints(X[None], rvec, T, K2, D2)
        cv2.circle(left, tuple(round(x) for x in pl[0, 0]), 4, 255, -1)
        cv2.circle(right, tuple(round(x) for x in pr[0, 0]), 4, 255, -1)
    rl, rr = apply_maps(c, left, right)
    for img_l, img_r in [(rl, rr)]:
        nl, _, _, cen_l = cv2.connectedComponentsWithStats((img_l > 127).astype(np.uint8))
        nr, _, _, cen_r = cv2.connectedComponentsWithStats((img_r > 127).astype(np.uint8))
        assert nl == nr == 4
        rows_l = sorted(cen_l[1:, 1])
        rows_r = sorted(cen_r[1:, 1])
        assert np.allclose(rows_l, rows_r, atol=1.0)


def test_opencv_units_and_geometry_errors(tmp_path: Path) -> None:
    amb = save_opencv_stereo(tmp_path / "a.yaml", K1, D1, K2, D2, np.eye(3), [-7.5, 0, 0], SIZE, units=None)
    with pytest.raises(CalibrationError, match="ambiguous"):
        load_calibration(amb)
    assert load_calibration(amb, units="cm").baseline == pytest.approx(0.075)
    swapped = save_opencv_stereo(tmp_path / "s.yaml", K1, D1, K2, D2, np.eye(3), [B, 0, 0], SIZE)
    with pytest.raises(CalibrationError, match="left of camera 1"):
        load_calibration(swapped)
    ok = save_opencv_stereo(tmp_path / "ok.yaml", K1, D1, K2, D2, np.eye(3), [-B, 0, 0], SIZE)
    with pytest.raises(CalibrationError, match="640x480"):
        load_calibration(ok, image_size=(1280, 720))


# ------------------------------------------------------------------------------------------
# ROS camera_info pair


def _ros_yaml(name: str, K, D, R, P, size=SIZE) -> str:
    def block(key: str, m: np.ndarray) -> str:
        m = np.atleast_2d(m)
        data = ", ".join(f"{x:.10g}" for x in m.ravel())
        return f"{key}:\n  rows: {m.shape[0]}\n  cols: {m.shape[1]}\n  data: [{data}]\n"

    return (f"image_width: {size[0]}\nimage_height: {size[1]}\ncamera_name: {name}\n"
            + block("camera_matrix", K) + "distortion_model: plumb_bob\n"
            + block("distortion_coefficients", D) + block("rectification_matrix", R)
            + block("projection_matrix", P))


def test_ros_camera_info_pair(tmp_path: Path) -> None:
    # the rectification ROS's camera_calibration would write: OpenCV's stereoRectify output
    R1, R2, P1, P2, *_ = cv2.stereoRectify(K1, D1[None], K2, D2[None], SIZE, np.eye(3),
                                           np.array([[-B], [0.0], [0.0]]),
                                           flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    (tmp_path / "left.yaml").write_text(_ros_yaml("left", K1, D1, R1, P1))
    (tmp_path / "right.yaml").write_text(_ros_yaml("right", K2, D2, R2, P2))
    c = load_calibration([tmp_path / "left.yaml", tmp_path / "right.yaml"])
    assert c.f == pytest.approx(P1[0, 0]) and c.baseline == pytest.approx(B)
    _check_rectified_geometry(c, K1, D1, K2, D2)
    with pytest.raises(CalibrationError, match="left and right files"):
        load_calibration(tmp_path / "left.yaml")
    with pytest.raises(CalibrationError, match="swapped"):
        load_calibration([tmp_path / "right.yaml", tmp_path / "left.yaml"])


def test_ros_pair_of_already_rectified_cameras_needs_no_maps(tmp_path: Path) -> None:
    K = np.array([[441.0, 0, 320.0], [0, 441.0, 200.0], [0, 0, 1]])
    Pl = np.hstack([K, np.zeros((3, 1))])
    Pr = Pl.copy()
    Pr[0, 3] = -441.0 * 0.12
    (tmp_path / "l.yaml").write_text(_ros_yaml("l", K, np.zeros(5), np.eye(3), Pl, (640, 400)))
    (tmp_path / "r.yaml").write_text(_ros_yaml("r", K, np.zeros(5), np.eye(3), Pr, (640, 400)))
    c = load_calibration((tmp_path / "l.yaml", tmp_path / "r.yaml"))
    assert c.maps is None and c.baseline == pytest.approx(0.12) and c.size == (640, 400)


# ------------------------------------------------------------------------------------------
# KITTI


def test_kitti_odometry_calib_grey_and_colour(tmp_path: Path) -> None:
    p = tmp_path / "calib.txt"
    p.write_text(KITTI_00)
    with pytest.raises(CalibrationError, match="image size"):
        load_calibration(p)
    grey = load_calibration(p, image_size=(1241, 376))
    assert grey.f == pytest.approx(718.856) and (grey.cx, grey.cy) == pytest.approx((607.1928, 185.2157))
    assert grey.baseline == pytest.approx(386.1448 / 718.856)  # 0.537 m, KITTI's grey baseline
    colour = load_calibration(p, image_size=(1241, 376), pair="color")
    # P = K [I | t]: t_x = (P[0,3] - cx t_z) / f for cameras 2 and 3, read off the rows above
    t2 = (4.538225e01 - 6.071928e02 * 3.779761e-03) / 7.18856e02
    t3 = (-3.372877e02 - 6.071928e02 * 4.915215e-03) / 7.18856e02
    assert colour.baseline == pytest.approx(t2 - t3, rel=1e-9)
    assert 0.53 < colour.baseline < 0.54
    assert colour.maps is None


def test_kitti_unlabelled_rows_and_raw_labels(tmp_path: Path) -> None:
    rows = [line.split(":", 1)[1].strip() for line in KITTI_00.splitlines()[:4]]
    bare = tmp_path / "bare.txt"
    bare.write_text("\n".join(rows) + "\n")
    assert load_calibration(bare, image_size=(1241, 376)).baseline == pytest.approx(0.53716, abs=1e-4)
    raw = tmp_path / "calib_cam_to_cam.txt"
    raw.write_text(
        "calib_time: 09-Jan-2012 13:57:47\n"
        "S_rect_00: 1.242000e+03 3.750000e+02\n"
        f"P_rect_00: {rows[0]}\nS_rect_01: 1.242000e+03 3.750000e+02\nP_rect_01: {rows[1]}\n"
    )
    c = load_calibration(raw)
    assert c.size == (1242, 375)
    with pytest.raises(CalibrationError, match="1242x375"):
        load_calibration(raw, image_size=(1241, 376))
    bad = tmp_path / "bad.txt"
    bad.write_text("P0: 1 2 3\n")
    with pytest.raises(CalibrationError):
        load_calibration(bad, image_size=(10, 10))


# ------------------------------------------------------------------------------------------
# OAK device calibration (host-side depthai objects)


def _oak_handler():
    dai = pytest.importorskip("depthai")
    S = dai.CameraBoardSocket
    h = dai.CalibrationHandler()
    h.setCameraIntrinsics(S.CAM_B, [[880.0, 0, 642.0], [0, 880.0, 398.0], [0, 0, 1]], 1280, 800)
    h.setCameraIntrinsics(S.CAM_C, [[882.5, 0, 640.0], [0, 882.5, 400.0], [0, 0, 1]], 1280, 800)
    for s in (S.CAM_B, S.CAM_C):
        h.setDistortionCoefficients(s, [0.0] * 14)
    h.setCameraExtrinsics(S.CAM_B, S.CAM_C, np.eye(3).tolist(), [-7.48, 0, 0], [-7.5, 0, 0])
    h.setStereoLeft(S.CAM_B, np.eye(3).tolist())
    h.setStereoRight(S.CAM_C, np.eye(3).tolist())
    return h


def test_depthai_calibration_handler_scaled_to_400p() -> None:
    c = from_depthai(_oak_handler(), 640, 400)
    # right camera intrinsics at half resolution; measured (not design) baseline in metres
    assert c.f == pytest.approx(441.25) and (c.cx, c.cy) == pytest.approx((320.0, 200.0))
    assert c.baseline == pytest.approx(0.0748, abs=1e-6)
    assert c.size == (640, 400) and c.maps is None


def test_depthai_eeprom_json_dump(tmp_path: Path) -> None:
    h = _oak_handler()
    p = tmp_path / "oak_calib.json"
    h.eepromToJsonFile(str(p))
    with pytest.raises(CalibrationError, match="image_size"):
        load_calibration(p)
    assert load_calibration(p, image_size=(640, 400)).to_dict() == from_depthai(h, 640, 400).to_dict()


def test_depthai_handler_without_calibration_is_a_typed_error() -> None:
    dai = pytest.importorskip("depthai")
    with pytest.raises(CalibrationError, match="incomplete"):
        from_depthai(dai.CalibrationHandler(), 640, 400)


# ------------------------------------------------------------------------------------------
# faults


def test_missing_garbage_and_unknown_files(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="not found"):
        load_calibration(tmp_path / "nope.yaml")
    (tmp_path / "g.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="not valid JSON"):
        load_calibration(tmp_path / "g.json")
    (tmp_path / "u.json").write_text(json.dumps({"hello": 1}))
    with pytest.raises(CalibrationError, match="unrecognised"):
        load_calibration(tmp_path / "u.json")
    (tmp_path / "bin.yaml").write_bytes(b"\x00\xff\xfe garbage")
    with pytest.raises(CalibrationError):
        load_calibration(tmp_path / "bin.yaml")
    with pytest.raises(CalibrationError, match="folder"):
        load_calibration(tmp_path)
    (tmp_path / "neg.json").write_text(json.dumps({"f": 400, "cx": 1, "cy": 1, "baseline": -0.1,
                                                   "width": 10, "height": 10}))
    with pytest.raises(CalibrationError, match="baseline"):
        load_calibration(tmp_path / "neg.json")



# ------------------------------------------------------------------------------------------
# --calib on the command line: KITTI size from the images, ROS pairs, unreadable files

KITTI_DIR = Path(__file__).parent / "data" / "kitti"


def _analyze(capsys, *argv: str) -> tuple[int, str, str]:
    from robot.cli import main

    rc = main(["analyze", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def _small_kitti_pair(tmp_path: Path) -> tuple[str, str]:
    # the bottom-left of a real KITTI frame: road and parked cars, quick to match
    paths = []
    for side in ("left", "right"):
        img = cv2.imread(str(KITTI_DIR / f"raw_0060_{side}.png"), 0)
        p = tmp_path / f"k_{side}.png"
        cv2.imwrite(str(p), img)
        paths.append(str(p))
    return paths[0], paths[1]


def test_kitti_odometry_calib_takes_the_image_size_from_the_images(tmp_path: Path, capsys) -> None:
    left, right = _small_kitti_pair(tmp_path)
    rc, out, err = _analyze(capsys, left, right, "--calib", str(KITTI_DIR / "raw_calib_odometry_style.txt"),
                            "--json")
    assert rc == 0, err
    report = json.loads(out)
    assert report["image_size"] == [1242, 375]
    assert report["ground"]["found"]


def test_calib_accepts_a_pair_of_ros_camera_info_files(tmp_path: Path) -> None:
    K = np.array([[721.5377, 0, 609.5593], [0, 721.5377, 172.854], [0, 0, 1]])
    Pl = np.hstack([K, np.zeros((3, 1))])
    Pr = Pl.copy()
    Pr[0, 3] = -387.5744
    (tmp_path / "l.yaml").write_text(_ros_yaml("l", K, np.zeros(5), np.eye(3), Pl, (1242, 375)))
    (tmp_path / "r.yaml").write_text(_ros_yaml("r", K, np.zeros(5), np.eye(3), Pr, (1242, 375)))
    from perception.tools.analyze import load_calibration_file

    arg = f"{tmp_path / 'l.yaml'},{tmp_path / 'r.yaml'}"
    c = load_calibration_file(arg, (1242, 375))
    assert c.baseline == pytest.approx(387.5744 / 721.5377) and c.size == (1242, 375)
    # the same string through the generic loader (camera URLs, fusion-eval --calibration)
    assert load_calibration(arg).to_dict() == c.to_dict()


@pytest.mark.parametrize("kind", ["text", "png", "missing", "pair_missing", "yaml_garbage"])
def test_unreadable_calibration_is_one_line_naming_the_file_exit_2(tmp_path: Path, capsys, kind) -> None:
    left, right = _small_kitti_pair(tmp_path)
    bad = {
        "text": tmp_path / "notes.txt",
        "png": Path(left),
        "missing": tmp_path / "nope.yaml",
        "pair_missing": tmp_path / "l.yaml",
        "yaml_garbage": tmp_path / "g.yaml",
    }[kind]
    (tmp_path / "notes.txt").write_text("# field notes\nThis is not: a calibration [\n  at all }\n")
    (tmp_path / "g.yaml").write_text("%YAML:1.0\n---\nK1: !!opencv-matrix\n   rows: [\n")
    arg = f"{bad},{tmp_path / 'r.yaml'}" if kind == "pair_missing" else str(bad)
    rc, _out, err = _analyze(capsys, left, right, "--calib", arg)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert str(bad) in lines[0]
