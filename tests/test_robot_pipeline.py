"""The pipeline's geometric vetoes on the classifier's go."""

import numpy as np

from perception import disparity as fmt
from perception.calibration import StereoCalibration
from robot.pipeline import corridor_clearance

CAL = StereoCalibration(f=440.0, cx=320.0, cy=200.0, baseline=0.075, width=640, height=400)


def _disp_at(z_m: float) -> int:
    return int(round(CAL.f * CAL.baseline / z_m * fmt.DPP))


def test_corridor_clearance_sees_a_wall_on_the_path_not_beside_it():
    disp = np.full((400, 640), fmt.INVALID, np.int16)
    obstacle = np.zeros((400, 640), bool)
    disp[150:300, 300:340] = _disp_at(0.4)           # 40 px wide patch straight ahead at 0.4 m
    obstacle[150:300, 300:340] = True
    assert abs(corridor_clearance(disp, obstacle, CAL, 0.25) - 0.4) < 0.01
    side = np.zeros_like(obstacle)
    side[150:300, 0:40] = True                        # 0.4 m away but ~0.27 m to the left
    disp2 = np.where(side, _disp_at(0.4), fmt.INVALID).astype(np.int16)
    assert corridor_clearance(disp2, side, CAL, 0.25) == float("inf")


def test_corridor_clearance_ignores_speckle_and_needs_a_calibration():
    disp = np.full((400, 640), fmt.INVALID, np.int16)
    obstacle = np.zeros((400, 640), bool)
    disp[200:205, 318:322] = _disp_at(0.3)            # 20 pixels of noise
    obstacle[200:205, 318:322] = True
    assert corridor_clearance(disp, obstacle, CAL, 0.25) == float("inf")
    assert np.isnan(corridor_clearance(disp, obstacle, None, 0.25))
