"""oak:// gyroscope: the IMU node's messages as Frame.gyro, on real host-built depthai objects.

``dai.IMUData`` / ``dai.IMUPacket`` / ``dai.IMUReportGyroscope`` and a host ``dai.MessageQueue``
behave as the device pipeline's IMU output does. The IMU node itself is a device node: a
host-only ``dai.Pipeline(False)`` refuses it ("cannot create device node") and a device pipeline
blocks ~11 s without a device, so :func:`add_imu` is checked against a stand-in pipeline that
records the calls, with depthai's own ``IMUSensor`` values.
"""

from __future__ import annotations

from datetime import timedelta

import numpy as np
import pytest

dai = pytest.importorskip("depthai")

from perception.camera.oak import OakStereo, add_imu, gyro_from_imu  # noqa: E402
from perception.camera.oak_imu import IMU_BATCH, split_gyro  # noqa: E402
from perception.errors import CameraError  # noqa: E402

T = dai.ImgFrame.Type


def _ts(t: float):
    ts = dai.Timestamp()
    ts.sec, ts.nsec = int(t), int(round((t - int(t)) * 1e9))
    return ts


def _imu(samples) -> "dai.IMUData":
    """One IMUData message holding a gyroscope report per ``(t, x, y, z)``."""
    msg, packets = dai.IMUData(), []
    for k, (t, x, y, z) in enumerate(samples):
        g = dai.IMUReportGyroscope()
        g.x, g.y, g.z, g.sequence, g.tsDevice = x, y, z, k, _ts(t)
        pk = dai.IMUPacket()
        pk.gyroscope = g
        packets.append(pk)
    msg.packets = packets
    return msg


def _group(seq: int, t: float):
    g = dai.MessageGroup()
    for name in ("left", "right"):
        f = dai.ImgFrame()
        f.setCvFrame(np.full((40, 64), 100, np.uint8), T.GRAY8)
        f.setSequenceNum(seq)
        f.setTimestampDevice(timedelta(seconds=t))
        g[name] = f
    return g


def test_imu_data_to_samples_keeps_time_and_axes() -> None:
    out = gyro_from_imu(_imu([(1.0, 0.1, -0.2, 0.3), (1.005, 0.0, 0.0, -0.6)]))
    assert out.shape == (2, 4) and out.dtype == np.float64
    assert np.allclose(out[:, 0], [1.0, 1.005]) and np.allclose(out[1, 1:], [0, 0, -0.6])
    assert gyro_from_imu(dai.IMUData()).shape == (0, 4)


def test_each_frame_gets_the_gyro_samples_up_to_its_own_time() -> None:
    frames, imu = dai.MessageQueue("stereo", 8, False), dai.MessageQueue("imu", 50, False)
    src = OakStereo(frames, None, imu_queue=imu)
    t = np.arange(1, 41) / 200.0          # 200 Hz for 0.2 s, in batches of 10 (50 ms)
    for b in range(4):
        imu.send(_imu([(ti, 0.0, 0.0, -0.6) for ti in t[10 * b:10 * b + 10]]))
    frames.send(_group(1, 0.1))
    frames.send(_group(2, 0.2))
    f1 = src.read(timeout=0.5)
    assert f1.gyro.shape == (20, 4) and f1.gyro[-1, 0] <= 0.1 and np.all(f1.gyro[:, 3] == pytest.approx(-0.6))
    f2 = src.read(timeout=0.5)            # the rest, none twice, none lost
    assert f2.gyro.shape == (20, 4) and f2.gyro[0, 0] > 0.1
    assert np.array_equal(np.concatenate([f1.gyro, f2.gyro])[:, 0], t)
    src.close()
    plain = OakStereo(frames, None)       # no IMU queue: no gyro (the slip check is off)
    frames.send(_group(3, 0.3))
    assert plain.read(timeout=0.5).gyro is None


def test_split_keeps_time_order_across_overlapping_batches() -> None:
    s = np.array([[0.3, 0, 0, 1], [0.1, 0, 0, 2], [0.2, 0, 0, 3]], float)
    a, b = split_gyro(s, 0.2)
    assert a[:, 0].tolist() == [0.1, 0.2] and b[:, 0].tolist() == [0.3]


class _Recorder:
    """Stands in for a device ``dai.Pipeline`` (cannot be built without one): records calls."""

    def __init__(self) -> None:
        self.calls: list = []

    def __getattr__(self, name):
        def call(*args, **kwargs):
            self.calls.append((name, args, kwargs))
            return self
        return call

    @property
    def out(self):
        return self


def test_add_imu_asks_for_the_raw_gyroscope_batched() -> None:
    rec = _Recorder()
    add_imu(dai, rec, 200)
    names = [c[0] for c in rec.calls]
    assert names[0] == "create" and rec.calls[0][1] == (dai.node.IMU,)
    assert ("enableIMUSensor", (dai.IMUSensor.GYROSCOPE_RAW, 200), {}) in rec.calls
    assert ("setBatchReportThreshold", (IMU_BATCH,), {}) in rec.calls
    assert "setMaxBatchReports" in names and names[-1] == "createOutputQueue"


def test_host_only_pipeline_refuses_the_imu_node() -> None:
    # why the test above uses a stand-in: depthai itself
    with pytest.raises(RuntimeError, match="device node"):
        dai.Pipeline(False).create(dai.node.IMU)


@pytest.mark.parametrize("query", ["imu=50", "imu_up=1,2", "imu_up=0,0,0", "imu_up=a,b,c"])
def test_bad_imu_options_are_refused_before_any_device_is_looked_for(query: str) -> None:
    from perception.camera import open_camera

    with pytest.raises(CameraError, match="imu"):
        open_camera(f"oak://?{query}")
