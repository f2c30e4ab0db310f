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
    # (simulated time: a slow machine takes longer, the wall limit only guards against a hang)
    summary = run_mission(cfg, seed=seed, quiet=True, obstacles_on_path=1, max_wall_s=1500)
    # Assertions come from the simulator's own record (contacts, true path), not the loop.
    assert summary["collisions"] == 0, summary.get("collision_log")
    assert summary["result"] == "completed", summary["result"]
    # coverage: pattern points within half the track spacing (the sweep width) of the true path
    assert summary["coverage"] >= 0.90, (summary["coverage"], summary["coverage_strict"])
    assert summary["stops"] >= 1  # the obstacle on the pattern really was in the way
    assert (tmp_path / "run" / "path.png").is_file()
    assert not summary["failsafe_events"], summary["failsafe_events"]
    # Against the robot's width (0.35 m): outside the detours the robot drove the whole pattern,
    # i.e. each detour rejoined its leg just past the obstacle (no shortcut down the leg).
    assert summary["coverage_strict_beyond_detours"] >= 0.98, summary["coverage_strict_beyond_detours"]
    # The goal: a detour passes beside the obstacle (farther than 0.35 m from the leg: the robot
    # is 0.34 m wide) only from just before it to just behind it, then turns square back onto
    # the leg. (Measured 90.3 % on each seed: one 5 cm sample of margin.)
    assert summary["coverage_strict"] >= 0.90, (
        f"strict coverage {summary['coverage_strict']:.1%} < 90 % (seed {seed})")
