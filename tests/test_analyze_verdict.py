"""``stereotrav analyze --json`` carries the robot's single-frame verdict (robot.verdict)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from perception.camera import Frame
from robot.cli import main
from robot.pipeline import PerceptionPipeline, VetoParams
from robot.verdict import ASSUMED_RIG, make_pipeline, verdict_of


@pytest.fixture(scope="module")
def box_pair(tmp_path_factory):
    """A PyBullet pair: a box 0.45 m ahead on gravel (the label says STOP)."""
    from robot.sim.rig import RigConfig
    from robot.sim.scene import ObstacleSpec, SceneSpec
    from robot.sim.world import SimWorld

    rig = RigConfig(noise_sigma=1.0)
    scene = SceneSpec(setting="outdoor", ground="gravel", obstacles=(
        ObstacleSpec("box", 0.60, 0.0, 0.0, (0.3, 0.4, 0.3), role="target"),))
    with SimWorld(scene, rig, rng=np.random.default_rng(5)) as w:
        r = w.render_stereo(rng=np.random.default_rng(5))
    d = tmp_path_factory.mktemp("pair")
    cv2.imwrite(str(d / "box_left.png"), r.left)
    cv2.imwrite(str(d / "box_right.png"), r.right)
    (d / "calib.json").write_text(json.dumps(rig.calibration().to_dict()))
    return d, r, rig


def _analyze(capsys, *argv) -> tuple[int, str]:
    rc = main(["analyze", *map(str, argv)])
    return rc, capsys.readouterr()


def test_verdict_is_the_pipelines_decision_on_that_pair(box_pair, capsys):
    d, r, rig = box_pair
    rc, out = _analyze(capsys, d / "box_left.png", d / "box_right.png", "--calib",
                       d / "calib.json", "--mount", "0.40,15", "--json")
    assert rc == 0, out.err
    lines = out.out.strip().splitlines()
    assert len(lines) == 1
    v = json.loads(lines[0])["verdict"]
    assert set(v) >= {"traversable", "classifier", "decision", "vetoes"}
    assert v["traversable"] == (v["classifier"] and not v["vetoes"])
    assert v["traversable"] is False and "obstacle-in-corridor" in v["vetoes"]
    # The same code path: a pipeline built the way the robot builds it decides the same.
    pipe = PerceptionPipeline(rig.calibration(), make_pipeline(rig.calibration(), (640, 400))[0].classifier,
                              fuse=False, vetoes=VetoParams(mount_height_m=0.40, mount_pitch_deg=15.0))
    mine = verdict_of(pipe.process(Frame(r.left, r.right, 0, 0.0, 0.0), fuse=False))
    assert {k: mine[k] for k in ("traversable", "classifier", "decision", "vetoes")} == \
        {k: v[k] for k in ("traversable", "classifier", "decision", "vetoes")}


def test_without_a_calibration_the_assumed_rig_is_named_and_a_line_is_printed(box_pair, capsys):
    d, _, _ = box_pair
    rc, out = _analyze(capsys, d / "box_left.png", d / "box_right.png", "--json")
    assert rc == 0, out.err
    v = json.loads(out.out)["verdict"]
    assert v["rig"] == "assumed" and v["rig_assumption"] == ASSUMED_RIG.describe()
    assert v["mount"] == [0.40, 15.0] and "negative-obstacle" in v["vetoes_checked"]
    rc, out = _analyze(capsys, d / "box_left.png", d / "box_right.png")
    lines = [ln for ln in out.out.splitlines() if ln.startswith("verdict: ")]
    assert rc == 0 and len(lines) == 1 and lines[0].startswith("verdict: STOP")


def test_a_bad_model_is_a_one_line_error(box_pair, capsys, tmp_path):
    d, _, _ = box_pair
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x08\x01garbage")
    rc, out = _analyze(capsys, d / "box_left.png", d / "box_right.png", "--model", bad)
    assert rc == 2 and "Traceback" not in out.err
    assert out.err.count("\n") == 1 and "bad.onnx" in out.err


@pytest.fixture(scope="module")
def ground2_model(tmp_path_factory):
    """A tiny RBF model on ``GROUND2_SPEC`` (not the default spec), random features."""
    from models import train
    from models.export import export_model
    from perception.terrain import GROUND2_SPEC

    rng = np.random.default_rng(3)
    X = rng.uniform(0, 1, (40, GROUND2_SPEC.n_features))
    y = (X[:, 0] > 0.5).astype(np.int64)
    path = tmp_path_factory.mktemp("g2") / "ground2.onnx"
    export_model(train.fit("rbf", X, y), path, spec=GROUND2_SPEC, X_train=X, y_train=y,
                 classifier="rbf")
    return path


def test_the_pipeline_runs_the_spec_the_model_names_and_refuses_another(ground2_model):
    from models.errors import ModelSpecMismatch
    from perception.terrain import DEFAULT_SPEC, GROUND2_SPEC

    assert DEFAULT_SPEC.digest() != GROUND2_SPEC.digest()
    calib = ASSUMED_RIG.calibration(640, 400)
    pipe, _ = make_pipeline(calib, (640, 400), model=ground2_model)
    assert pipe.spec.digest() == GROUND2_SPEC.digest()
    with pytest.raises(ModelSpecMismatch):
        make_pipeline(calib, (640, 400), model=ground2_model, spec=DEFAULT_SPEC)


def test_evaluate_robot_takes_a_spec_and_names_a_mismatch(ground2_model, tmp_path, capsys):
    from models_synth import make_folder

    folder = make_folder(tmp_path / "f", 4, seed=1)
    rc = main(["evaluate-robot", "--data", str(folder), "--model", str(ground2_model),
               "--spec", "ground3", "--no-progress", "--cache", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and "spec" in err.lower()
    rc = main(["evaluate-robot", "--data", str(folder), "--model", str(ground2_model),
               "--spec", "ground2", "--no-progress", "--cache", str(tmp_path / "c")])
    out = capsys.readouterr().out
    assert rc == 0 and out.startswith("4 scenes")
