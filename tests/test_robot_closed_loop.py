"""Closed loop in the simulated world: the whole robot (simulated camera, real perception, the
shipped ONNX model, the simulated base in its own process on a real pty) runs an
expanding-square search over seeded worlds with obstacles standing on the pattern."""

from __future__ import annotations

import pytest

from robot.config import RobotConfig
from robot.run import run_mission


@pytest.mark.slow
@pytest.mark.parametrize("seed", [11, 12, 13])
def test_expanding_square_with_obstacles_on_the_pattern(seed, tmp_path):
    cfg = RobotConfig(spacing=1.2, legs=4, speed=0.3, out=str(tmp_path / "run"), report_frames=2)
    summary = run_mission(cfg, seed=seed, quiet=True, obstacles_on_path=1, max_wall_s=420)
    # Assertions come from the simulator's own record (contacts, true path), not the loop.
    assert summary["collisions"] == 0, summary.get("collision_log")
    assert summary["result"] == "completed", summary["result"]
    # coverage: pattern points within half the track spacing (the sweep width) of the true path
    assert summary["coverage"] >= 0.90, (summary["coverage"], summary["coverage_strict"])
    assert summary["stops"] >= 1  # the obstacle on the pattern really was in the way
    assert (tmp_path / "run" / "path.png").is_file()
