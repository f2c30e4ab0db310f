"""The OAK's gyroscope through depthai 3.x: the IMU node and its messages as gyro samples.

:func:`add_imu` puts an IMU node sending ``GYROSCOPE_RAW`` (the report both the BMI270 and
the BNO08x boards give) into a device pipeline, batched so the host reads a few messages a
frame; :func:`gyro_from_imu` turns one ``dai.IMUData`` into samples ``(t, x, y, z)`` (the
device clock in s, rad/s), :func:`split_gyro` hands a frame those up to its own time.
"""

from __future__ import annotations

from datetime import timedelta
from typing import Any

import numpy as np

#: Reports per batch the device sends (at 200 Hz: one message every 50 ms) and the most in one.
IMU_BATCH = 10
IMU_MAX_BATCH = 40


def add_imu(dai: Any, pipeline: Any, rate_hz: int) -> Any:
    """An IMU node with the raw gyroscope at ``rate_hz`` (>= 100 Hz asked of the caller; BMI270
    boards round down to 25/50/100/200/250 Hz, BNO08x up to 100/200/400 Hz); its host queue."""
    imu = pipeline.create(dai.node.IMU)
    imu.enableIMUSensor(dai.IMUSensor.GYROSCOPE_RAW, int(rate_hz))
    imu.setBatchReportThreshold(IMU_BATCH)
    imu.setMaxBatchReports(IMU_MAX_BATCH)
    return imu.out.createOutputQueue(maxSize=50, blocking=False)


def _seconds(td: Any) -> float:
    return td.total_seconds() if isinstance(td, timedelta) else float(td)


def gyro_from_imu(msg: Any) -> np.ndarray:
    """The gyroscope reports of one ``dai.IMUData``: float64 ``(N, 4)``, device time and rates."""
    rows = []
    for pk in msg.packets:
        g = pk.gyroscope
        rows.append((_seconds(g.getTimestampDevice()), float(g.x), float(g.y), float(g.z)))
    return np.asarray(rows, np.float64).reshape(-1, 4)


def split_gyro(samples: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """``(up to t, after t)`` of ``samples`` (time order kept: batches can overlap a frame)."""
    samples = samples[np.argsort(samples[:, 0], kind="stable")]
    k = int(np.searchsorted(samples[:, 0], t, side="right"))
    return samples[:k], samples[k:]
