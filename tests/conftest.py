"""Shared pytest fixtures: project paths and small real data sets."""

from __future__ import annotations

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


@pytest.fixture(scope="session")
def motorcycle():
    """Middlebury 2014 Motorcycle (grey left, grey right, float GT with NaN = unknown)."""
    from perception.tools.bench_stereo import load_motorcycle

    return load_motorcycle()
