"""The simulated world's record of how far the base's wheel odometry is off the true pose
(robot/simulation.py), as the run's summary reports it: what every decision stood on."""

import math

import numpy as np
import pytest

from robot.config import RobotConfig
from robot.sim.body import Pose2D
from robot.simulation import _odometry_error


def test_the_record_keeps_the_worst_of_each_and_one_sample_a_second():
    rec = {"max_m": 0.0, "max_m_t": 0.0, "max_rad": 0.0, "max_rad_t": 0.0, "samples": []}
    true = Pose2D(1.0, 2.0, 3.1)
    for t, odom in [(0.0, Pose2D(1.0, 2.0, 3.1)), (0.5, Pose2D(1.3, 2.4, 3.1)),
                    (1.0, Pose2D(1.1, 2.0, -3.1)), (2.5, Pose2D(1.0, 2.1, 3.05))]:
        _odometry_error(rec, true, odom, t)
    assert rec["max_m"] == pytest.approx(0.5) and rec["max_m_t"] == 0.5
    # 3.1 and -3.1 rad are 0.083 rad apart across +-pi, not 6.2
    assert rec["max_rad"] == pytest.approx(2 * math.pi - 6.2) and rec["max_rad_t"] == 1.0
    assert [s[0] for s in rec["samples"]] == [0.0, 1.0, 2.5]


@pytest.mark.slow
def test_a_short_flat_mission_reports_its_odometry_error(tmp_path):
    from robot.run import run_mission

    cfg = RobotConfig(duration=6.0, out=str(tmp_path), report_frames=0)
    s = run_mission(cfg, seed=3, quiet=True)
    log = np.asarray(s["odometry_error_log"], float)
    assert len(log) >= 5 and np.all(np.diff(log[:, 0]) >= 1.0 - 1e-9)
    assert s["odometry_error_max_m"] >= log[:, 1].max() - 1e-3
    assert s["odometry_error_max_deg"] >= math.degrees(log[:, 2].max()) - 0.1
    # the last decision's odometry against the last true point: no worse than the worst
    odom = next(r.odom for r in reversed(s["records"]) if r.odom is not None)
    end = np.asarray(s["true_path"][-1], float)
    assert math.dist(odom[:2], end) <= s["odometry_error_max_m"] + 0.05
    # on flat ground the wheels grip: the odometry stays within a few cm and degrees
    assert s["odometry_error_max_m"] < 0.05 and s["odometry_error_max_deg"] < 3.0, s["odometry_error_max_m"]
    assert "odometry_error_max_m" in (tmp_path / "summary.md").read_text()
