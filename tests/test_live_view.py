"""Live view: a plain Foxglove WebSocket client watches ``run --live`` on the simulated mission
and receives image, grid and decision messages for >= 90 % of the loop's frames; a viewer can
only watch (no publishing, services or parameters, and trying changes nothing)."""

from __future__ import annotations

import asyncio
import csv
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from robot.live.client import watch

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_run(tmp: Path, *args: str) -> tuple[subprocess.Popen, int, int]:
    ws, web = free_port(), free_port()
    cmd = [sys.executable, "-m", "robot.cli", "run", "--live", "--live-port", str(ws),
           "--web-port", str(web), "--quiet", "--out", str(tmp / "report"), *args]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"}, text=True)
    return proc, ws, web


def watch_to_the_end(proc: subprocess.Popen, ws: int):
    """Watch the process's live view until it exits (killed if anything fails first); it
    must exit 0. Returns ``(what the viewer got, stdout, stderr)``."""
    try:
        got = asyncio.run(watch(f"ws://127.0.0.1:{ws}", until=lambda: proc.poll() is not None))
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    return got, out, err


@pytest.mark.slow
def test_a_plain_websocket_client_sees_images_grids_and_decisions_for_90_percent_of_frames(tmp_path):
    proc, ws, _web = start_run(tmp_path, "--duration", "5")
    got, out, err = watch_to_the_end(proc, ws)
    info = got.server_info
    assert info is not None and info["capabilities"] == [], info
    report = json.loads((tmp_path / "report" / "summary.json").read_text())
    frames = report["frames_processed"]
    seqs = {r["seq"] for r in csv.DictReader(open(tmp_path / "report" / "decisions.csv")) if r["seq"]}
    assert frames == len(seqs) > 5
    logged = {m.message.split(":")[0].removeprefix("frame ") for m in got.messages["/live/decision"]}
    share = {"overlay": got.counts["/live/overlay"] / frames,
             "grid": got.counts["/live/fused_map"] / frames,
             "decision": len(seqs & logged) / frames}
    print(f"live view: {frames} loop frames; received {dict(got.counts)}; shares {share}")
    assert all(v >= 0.9 for v in share.values()), share
    assert got.counts["/live/overlay"] <= frames and got.counts["/live/fused_map"] <= frames
    for topic in ("/live/disparity", "/live/vdisparity", "/live/obstacle_mask", "/live/scene",
                  "/tf", "/live/health", "/live/latency"):
        assert got.counts[topic] > 0, topic


def test_a_viewer_can_only_watch(tmp_path):
    """Client publishing, service calls and parameter requests are refused and change nothing:
    no frame goes out on the link and the base stays as it was."""
    from firmware_link.link import Link
    from firmware_link.simbase import SimBase
    from firmware_link.transports import SerialTransport
    from robot.live import LiveOptions, LiveView

    base = SimBase.on_pty().start()
    # no automatic heartbeat: any frame on the wire would come from the viewer
    link = Link(SerialTransport(base.port_path, 115200), auto_heartbeat_s=None)
    view = LiveView(LiveOptions(port=0, web_port=None))
    try:
        view.attach(type("L", (), {"link": link, "records": []})(), link=link)
        tx: list[bytes] = []
        link.add_tap(lambda d, data, t: tx.append(data) if d == "tx" else None)
        before = (base.core.state, base.core.armed if hasattr(base.core, "armed") else None)

        async def misbehave(wsock, got):
            await wsock.send(json.dumps({"op": "advertise", "channels": [
                {"id": 1, "topic": "/cmd_vel", "encoding": "json", "schemaName": "x"}]}))
            await wsock.send(b"\x01" + (1).to_bytes(4, "little") + b'{"linear": 1.0}')
            await wsock.send(b"\x02" + (1).to_bytes(4, "little") + (1).to_bytes(4, "little")
                             + (4).to_bytes(4, "little") + b"json" + b"{}")
            await wsock.send(json.dumps({"op": "getParameters", "parameterNames": ["x"], "id": "a"}))
            await wsock.send(json.dumps({"op": "setParameters", "parameters": [
                {"name": "speed", "value": 2.0}], "id": "b"}))
            await wsock.send(json.dumps({"op": "subscribeParameterUpdates", "parameterNames": ["speed"]}))

        t_end = time.monotonic() + 3.0
        got = asyncio.run(watch(f"ws://127.0.0.1:{view.port}", until=lambda: time.monotonic() > t_end,
                                extra=misbehave, connect_timeout=10))
        assert got.server_info["capabilities"] == []
        assert not got.server_info.get("supportedEncodings")
        # nothing answered with parameter values or a service response; the server said no
        assert not [o for o in got.other if o.get("op") in ("parameterValues", "serviceCallResponse")]
        assert got.status and all(s.get("level") in (1, 2) for s in got.status), got.status
        print("server refused with:", [s.get("message") for s in got.status])
        assert "/cmd_vel" not in {c["topic"] for c in got.channels.values()}
        assert tx == []
        assert (base.core.state, base.core.armed if hasattr(base.core, "armed") else None) == before
    finally:
        view.close()
        link.close()
        base.close()


@pytest.mark.slow
def test_analyze_camera_live_serves_every_frame(tmp_path):
    """``analyze --camera URL --live`` on a real recorded pair (OAK-D indoor), paced at 5 fps."""
    ws, web = free_port(), free_port()
    data = ROOT / "tests" / "data" / "oakd-indoor-replay"
    cmd = [sys.executable, "-m", "robot.cli", "analyze", "--camera", f"replay://{data}?loop=1&rate=1&fps=5",
           "--live", "--live-port", str(ws), "--web-port", str(web), "--live-frames", "15"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    got, out, err = watch_to_the_end(proc, ws)
    assert "15 frames" in out
    # the first frames may go out before the client has subscribed; most must arrive
    assert 10 <= got.counts["/live/overlay"] <= 15, dict(got.counts)
    assert 10 <= got.counts["/live/fused_map"] <= 15 and got.counts["/live/decision"] >= 10
