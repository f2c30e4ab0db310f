"""Shared pytest fixtures: project paths, small real data sets, and the robot loop tests' camera
folder and classifier."""

from __future__ import annotations

import signal
from pathlib import Path

import cv2
import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(autouse=True, scope="session")
def _one_opencv_thread():
    # Results must not depend on OpenCV's thread pool, and two cores are shared.
    cv2.setNumThreads(1)
    yield


@pytest.fixture(autouse=True)
def _signal_handlers_left_as_found(request):
    # A test that leaves SIGINT ignored makes every later Ctrl-C test fail (a child inherits
    # SIG_IGN): name the test that did it, and put the handlers back for the rest.
    sigs = (signal.SIGINT, signal.SIGTERM)
    before = {s: signal.getsignal(s) for s in sigs}
    yield
    after = {s: signal.getsignal(s) for s in sigs}
    if after != before:
        for s, h in before.items():
            signal.signal(s, h)
        pytest.fail(f"{request.node.nodeid} left the signal handlers changed: {before} -> {after}")


@pytest.fixture(scope="session")
def motorcycle():
    """Middlebury 2014 Motorcycle (grey left, grey right, float GT with NaN = unknown)."""
    from perception.tools.bench_stereo import load_motorcycle

    return load_motorcycle()


@pytest.fixture(scope="module")
def approach(tmp_path_factory) -> Path:
    """A replay folder of the simulated robot approaching a box, one frame per known distance
    (:func:`robot_fixtures.render_approach`): the robot loop tests' camera."""
    from robot_fixtures import render_approach

    folder = tmp_path_factory.mktemp("approach")
    render_approach(folder)
    return folder


@pytest.fixture(scope="module")
def classifier():
    """The shipped ONNX classifier, loaded with the default feature spec."""
    from models.runtime import TraversabilityClassifier
    from perception.terrain import DEFAULT_SPEC
    from robot.config import shipped_model_path

    return TraversabilityClassifier.load(shipped_model_path(), expected_spec=DEFAULT_SPEC)
