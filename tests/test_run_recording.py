"""Whole-run recording: a simulated mission recorded with ``run --record`` opens with the
official ``mcap`` reader, declares no empty channel, has strictly increasing log times per
channel, and its link bytes decode to the commands the loop decided (decisions.csv)."""

from __future__ import annotations

import csv
import json
import os
from collections import defaultdict
from pathlib import Path

import pytest

from firmware_link import protocol as P
from robot.cli import main

pytestmark = pytest.mark.slow

RUN_S = 4  # simulated seconds (lock-step: ~40 frames); the 60-s figure is from a manual run


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[Path, Path]:
    # STEREOTRAV_CHECK_RECORDING=run.mcap:REPORT_DIR checks a recording made by hand (the 60-s run)
    given = os.environ.get("STEREOTRAV_CHECK_RECORDING")
    if given:
        rec, _, report = given.partition(":")
        return Path(rec), Path(report)
    tmp = tmp_path_factory.mktemp("rec")
    mcap_path, out = tmp / "run.mcap", tmp / "report"
    rc = main(["run", "--duration", str(RUN_S), "--quiet", "--out", str(out),
               "--record", str(mcap_path)])
    assert rc == 0
    return mcap_path, out


def test_recording_opens_with_the_mcap_reader_and_every_channel_has_messages(recorded) -> None:
    from mcap.reader import make_reader

    path, out = recorded
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        counts = summary.statistics.channel_message_counts
        topics = {c.id: c.topic for c in summary.channels.values()}
        empty = [t for cid, t in topics.items() if counts.get(cid, 0) == 0]
        assert not empty, f"declared channels without messages: {empty}"
        for need in ("/stereo/left/image", "/stereo/right/image", "/perception/ground",
                     "/perception/features", "/perception/verdict", "/perception/fused_map",
                     "/loop/step", "/loop/decision", "/link/tx", "/link/rx", "/base/status"):
            assert need in topics.values(), need
        last: dict[str, int] = {}
        n = 0
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            assert message.log_time > last.get(channel.topic, 0), channel.topic
            last[channel.topic] = message.log_time
            n += 1
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert n == sum(counts.values())
    run_meta = meta["stereotrav.run"]
    assert json.loads(run_meta["config"])["mission"] == "expanding-square"  # JSON, not a repr
    # true timestamps: within the run's wall-clock span, not 0 or simulation time
    report = json.loads((out / "summary.json").read_text())
    assert min(last.values()) > 1.6e18
    assert report["frames_processed"] == counts[
        next(cid for cid, t in topics.items() if t == "/stereo/frame")]


def _steps_and_tx(path: Path):
    from mcap.reader import make_reader

    steps, tx = [], defaultdict(list)
    with open(path, "rb") as fh:
        for _s, ch, m in make_reader(fh).iter_messages(topics=["/loop/step", "/link/tx"],
                                                       log_time_order=False):
            d = json.loads(m.data)
            if ch.topic == "/loop/step":
                steps.append(d)
            elif d.get("from_loop"):
                # decode the raw bytes ourselves: the decoded field is not trusted here
                fr = P.decode_frame(bytes.fromhex(d["raw"]))
                if not tx[d["step"]] or tx[d["step"]][-1][0] != fr.seq:  # a resend: same seq
                    tx[d["step"]].append((fr.seq, fr.message()))
    return steps, tx


def test_link_bytes_decode_to_the_commands_in_decisions_csv(recorded) -> None:
    path, out = recorded
    rows = list(csv.DictReader(open(out / "decisions.csv")))
    steps, tx = _steps_and_tx(path)
    assert len(rows) == len(steps) > 5
    motion_seen = 0
    for i, (row, step) in enumerate(zip(rows, steps, strict=True)):
        assert step["step"] == i and str(step["record"]["seq"] or "") == row["seq"]
        polls = [m for _, m in tx[i] if isinstance(m, P.GetStatus)]
        msgs = [m for _, m in tx[i] if not isinstance(m, P.GetStatus)]
        assert len(polls) == sum(q.get("q") == "request_status" for q in step["status"])
        motion = [m for m in msgs if isinstance(m, (P.Go, P.Drive))]
        cmd = row["command"]
        if cmd == "drive":
            assert len(motion) == 1 and isinstance(motion[0], P.Drive), (i, msgs)
            assert motion[0].v_mm_s == round(float(row["v"]) * 1000)
            assert motion[0].w_mrad_s == round(float(row["w"]) * 1000)
        elif cmd == "go":
            assert len(motion) == 1 and isinstance(motion[0], P.Go), (i, msgs)
        else:
            assert not motion, (i, cmd, msgs)
            allowed = (P.Stop, P.Heartbeat) + ((P.Arm, P.Search) if cmd == "stop" else ()) + (
                (P.SetParam, P.GetParam) if i == 0 else ())
            assert all(isinstance(m, allowed) for m in msgs), (i, cmd, msgs)
        motion_seen += len(motion)
        odom = step["record"]["odom"]
        pose = [row["odom_x"], row["odom_y"], row["odom_heading"]]
        if odom is None:
            assert pose == ["", "", ""], (i, pose)
        else:
            assert [float(p) for p in pose] == pytest.approx(odom, abs=1e-4), (i, pose, odom)
        # what the loop asked the link for is what went on the wire, in order
        assert [m.TYPE.name for m in msgs] == [
            s["cmd"].upper().removeprefix("SEND_") for s in step["sent"]], (i, msgs, step["sent"])
    assert motion_seen > 0, "the robot never moved: nothing to compare"
    moved = [float(r["odom_x"]) for r in rows if r["odom_x"]]
    assert max(moved) - min(moved) > 0.05, "the odometry columns never changed"


def test_base_status_decodes_from_the_rx_bytes(recorded) -> None:
    from mcap.reader import make_reader

    path, _ = recorded
    statuses, from_bytes = [], []
    with open(path, "rb") as fh:
        for _s, ch, m in make_reader(fh).iter_messages(topics=["/base/status", "/link/rx"],
                                                       log_time_order=False):
            d = json.loads(m.data)
            if ch.topic == "/base/status":
                statuses.append(d["uptime_ms"])
            elif d["type"] == "STATUS":
                from_bytes.append(P.decode_frame(bytes.fromhex(d["raw"])).message().uptime_ms)
    assert statuses == from_bytes and len(statuses) > 5  # the base reports at 10-20 Hz
    assert statuses == sorted(statuses)


def test_replay_check_replays_the_recording_to_identical_commands(recorded, capsys) -> None:
    path, out = recorded
    rows = list(csv.DictReader(open(out / "decisions.csv")))
    assert main(["replay-check", str(path)]) == 0
    text = capsys.readouterr().out
    assert f"identical: {len(rows)} steps" in text, text


@pytest.mark.parametrize("change", ["min_valid_fraction=0.99", "stereo.disparity_range=32"])
def test_replay_check_diverges_when_a_perception_parameter_changes(recorded, capsys, change) -> None:
    path, _ = recorded
    assert main(["replay-check", str(path), "--set", change]) == 1
    text = capsys.readouterr().out
    assert "DIFFERENT" in text and "first divergence at step" in text and "frame" in text, text


def test_replay_check_of_a_damaged_recording_says_where_and_exits_non_zero(recorded, tmp_path, capsys) -> None:
    path, _ = recorded
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    assert main(["replay-check", str(cut)]) == 2
    cap = capsys.readouterr()
    assert f"damaged at byte {len(data) // 2} of {len(data) // 2}" in cap.err
    assert "identical:" in cap.out and "up to the damage" in cap.out


def test_the_run_recording_replays_the_frames_gyro_with_its_up_axis(recorded) -> None:
    # Without the up axis a replay of the run keeps the samples but runs with the slip check off.
    from perception.camera import open_camera

    path, out = recorded
    if not os.environ.get("STEREOTRAV_CHECK_RECORDING"):   # (a flat run: the check never fires)
        summary = json.loads((out / "summary.json").read_text())
        assert summary["slip_check"]["state"] == "on" and summary["slip_check"]["fired"] is None
        assert summary["slip_recovery"]["recoveries"] == []
    with open_camera(f"replay://{path}") as rep:
        assert rep.camera_info.extra["gyro_up"] == [0.0, 0.0, 1.0]
        frames = [rep.read(timeout=5) for _ in range(5)]
    assert all(f.gyro is not None and f.gyro.shape[1] == 4 and len(f.gyro) > 0 for f in frames)


def test_a_terrain_run_replays_to_identical_commands_with_its_mounting(tmp_path, capsys) -> None:
    # The terrain worlds' decisions stand on the mount vetoes: a recording that lost the rig's
    # mounting (or a replay that built its vetoes without it) diverged at step 0 ("clear 1/3"
    # recorded, "obstacle ahead" replayed on seed 23).
    from perception.camera import open_camera

    mcap_path, out = tmp_path / "t.mcap", tmp_path / "report"
    assert main(["run", "--world", "terrain", "--seed", "23", "--duration", "3", "--quiet",
                 "--out", str(out), "--record", str(mcap_path)]) == 0
    with open_camera(f"replay://{mcap_path}") as rep:
        mount = rep.camera_info.extra["mount"]
    assert len(mount) == 2 and 0.1 < mount[0] < 2.0 and 0.0 < mount[1] < 60.0, mount
    rows = list(csv.DictReader(open(out / "decisions.csv")))
    assert len(rows) > 5
    assert main(["replay-check", str(mcap_path)]) == 0
    text = capsys.readouterr().out
    assert f"identical: {len(rows)} steps" in text, text
