"""Evidence in CI: the shipped model on scenes rendered fresh with a seed nothing was tuned on.

60 PyBullet scenes (seed 4242, never used for training, threshold choice or tuning) are
rendered, run through our matcher and terrain features, and classified by the shipped ONNX
model through onnxruntime, alone and with the pipeline's vetoes. Rendering and features are
deterministic for a seed, so the figures are exact, not timings. About a minute on two free
cores.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "models" / "traversability.onnx"
SEED = 4242
SCENES = 60

#: The issue's goals, at this set's granularity (30 blocked, 30 clear), tightened to what the
#: shipped model measured (MODEL_CARD.md): GROUND3_SPEC with the missing-floor rule, accuracy
#: 58/60, false go 0/30, verdict false go 0/30, false stop 2/30. The rule stops one more clear
#: scene than the same SVM without it (59/60; a drop 2.0 m ahead on rough grass whose missing
#: floor the rig reads at 0.49 m: the negative-obstacle veto stops it too, as before). The
#: GROUND2_SPEC model before: 58/60, 0/30, 0/30, 2/30.
#: The test fails if a change to the matcher, features, vetoes or model is worse.
MIN_ACCURACY = 58 / 60  # >= 95 %
MAX_FALSE_GO = 0.0  # <= 3 %: no blocked scene called traversable
MAX_VERDICT_FALSE_GO = 0.0  # <= 1 % of 30 blocked scenes: none
MAX_VERDICT_FALSE_STOP = 0.10


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    from robot.sim.dataset import DatasetConfig, generate

    root = tmp_path_factory.mktemp("fresh")
    out = root / f"seed{SEED}"
    generate(out, DatasetConfig(scenes=SCENES, seed=SEED), workers=2, progress=False)
    return out, root / "cache"  # one cache: the matcher runs once per scene


@pytest.mark.slow
def test_shipped_model_accuracy_and_false_go_on_fresh_scenes(fresh):
    from models.dataset import build_features
    from models.runtime import TraversabilityClassifier
    from perception.terrain import DEFAULT_SPEC

    clf = TraversabilityClassifier.load(SHIPPED, DEFAULT_SPEC)
    folder, cache = fresh
    ds = build_features(folder, DEFAULT_SPEC, cache_dir=cache, workers=2, progress=False)
    go = clf.predict_labels(ds.X)
    y = ds.y.astype(bool)
    accuracy = float((go == y).mean())
    false_go = float((go & ~y).sum() / (~y).sum())
    print(f"seed {SEED}, {len(y)} scenes: accuracy {accuracy:.3f}, false go {false_go:.3f}")
    assert (~y).sum() == SCENES // 2
    assert accuracy >= MIN_ACCURACY - 1e-9
    assert false_go <= MAX_FALSE_GO


@pytest.mark.slow
def test_robot_verdict_false_go_on_fresh_scenes(fresh):
    from robot.verdict import evaluate_folder, summarise

    folder, cache = fresh
    res = evaluate_folder(folder, model=SHIPPED, mount=(0.40, 15.0), cache=cache, progress=False)
    s = summarise(res["scenes"])["traversable"]
    print(f"verdict: false go {s['false_go']}/30, false stop {s['false_stop']}/30")
    assert s["false_go_rate"] <= MAX_VERDICT_FALSE_GO
    assert s["false_stop_rate"] <= MAX_VERDICT_FALSE_STOP
    assert np.isclose(s["accuracy"], 1 - (s["false_go"] + s["false_stop"]) / SCENES)
