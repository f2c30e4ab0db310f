"""The field status page: ``http://ROBOT:8080/`` (no app, no internet).

Read-only except for one button, STOP. The page shows the latest overlay image, the decision
and its reason, mission progress, link and camera health. ``POST /stop`` sends STOP on the
link from this server's thread at once and latches the loop stopped (see
:class:`robot.live.StopLatch`); there is no endpoint that can arm or move the robot.
"""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>stereotrav</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>
body{font-family:sans-serif;margin:0;background:#111;color:#eee}
header{display:flex;align-items:center;gap:1em;padding:.5em 1em;background:#222}
#stop{font-size:2em;font-weight:bold;background:#c00;color:#fff;border:0;border-radius:.3em;
padding:.4em 1.2em;cursor:pointer}
#stop:disabled{background:#555}
main{display:flex;flex-wrap:wrap;gap:1em;padding:1em}
img{max-width:100%;width:640px;background:#000}
table{border-collapse:collapse}td{padding:.15em .6em;border-bottom:1px solid #333}
.bad{color:#f66}.ok{color:#6f6}
</style></head><body>
<header><button id="stop" type="button">STOP</button><span id="latched"></span></header>
<main><div><img id="frame" alt="latest overlay frame"></div>
<table id="info"><tbody>
<tr><td>decision</td><td id="decision">-</td></tr>
<tr><td>reason</td><td id="reason">-</td></tr>
<tr><td>mode</td><td id="mode">-</td></tr>
<tr><td>frame</td><td id="seq">-</td></tr>
<tr><td>mission</td><td id="progress">-</td></tr>
<tr><td>base</td><td id="base">-</td></tr>
<tr><td>link</td><td id="link">-</td></tr>
<tr><td>camera</td><td id="camera">-</td></tr>
</tbody></table></main>
<script>
const $ = (id) => document.getElementById(id);
let frameSeq = null;
async function poll() {
  try {
    const s = await (await fetch('/status.json', {cache: 'no-store'})).json();
    const st = s.step || {};
    $('decision').textContent = st.command || '-';
    $('reason').textContent = st.reason || '-';
    $('mode').textContent = st.mode || '-';
    $('seq').textContent = s.frame_seq == null ? '-' : s.frame_seq;
    const p = s.progress;
    $('progress').textContent = p ? `leg ${p.leg}/${p.legs}` : '-';
    $('base').textContent = p ? `${p.state} v=${p.v_mm_s} mm/s at (${p.x_m.toFixed(2)}, ${p.y_m.toFixed(2)}) m` : '-';
    const h = s.health || {};
    $('link').textContent = h.link_alive ? `ok, rtt ${h.rtt_ms.toFixed(1)} ms, crc ${h.crc_errors}` : 'DOWN';
    $('link').className = h.link_alive ? 'ok' : 'bad';
    $('camera').textContent = `${(h.camera_fps || 0).toFixed(1)} fps, dropped ${h.frames_dropped || 0}, errors ${h.frame_errors || 0}`;
    $('latched').textContent = s.stopped ? 'STOPPED: ' + s.stop_reason : '';
    if (s.frame_seq != null && s.frame_seq !== frameSeq) {
      frameSeq = s.frame_seq;
      $('frame').src = '/frame.jpg?seq=' + frameSeq;
    }
  } catch (e) { $('link').textContent = 'status page unreachable'; $('link').className = 'bad'; }
}
$('stop').addEventListener('click', async () => {
  $('stop').disabled = true;
  try {
    const r = await (await fetch('/stop', {method: 'POST'})).json();
    $('latched').textContent = r.stopped ? 'STOP sent' + (r.acked ? ' (acknowledged)' : ' (not acknowledged)') : 'STOP failed';
  } finally { $('stop').disabled = false; }
});
setInterval(poll, 400); poll();
</script></body></html>
"""


class StatusPage:
    """Serves :data:`PAGE`, ``/status.json``, ``/frame.jpg`` and ``POST /stop`` for a LiveView."""

    def __init__(self, view, host: str, port: int) -> None:
        self.view = view
        page = self

        class Handler(BaseHTTPRequestHandler):
            server_version = "stereotrav"

            def log_message(self, fmt: str, *args: Any) -> None:  # quiet: the loop prints status
                pass

            def _send(self, code: int, body: bytes, ctype: str) -> None:
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def do_GET(self) -> None:  # noqa: N802
                path = self.path.split("?", 1)[0]
                if path in ("/", "/index.html"):
                    self._send(200, PAGE.encode(), "text/html; charset=utf-8")
                elif path == "/status.json":
                    self._send(200, json.dumps(page.status()).encode(), "application/json")
                elif path == "/frame.jpg":
                    page.view.page_wants_frames()
                    jpeg = page.view.latest.get("jpeg")
                    if jpeg:
                        self._send(200, jpeg, "image/jpeg")
                    else:
                        self._send(404, b"no frame yet", "text/plain")
                else:
                    self._send(404, b"not found", "text/plain")

            def do_POST(self) -> None:  # noqa: N802
                if self.path.split("?", 1)[0] != "/stop":
                    self._send(404, b"not found", "text/plain")
                    return
                latch = page.view.latch
                if latch is None:
                    self._send(503, b'{"stopped": false, "error": "no link"}', "application/json")
                    return
                self._send(200, json.dumps(latch.stop()).encode(), "application/json")

        try:
            self.httpd = ThreadingHTTPServer((host, port), Handler)
        except OSError as exc:
            from ..errors import RobotError

            raise RobotError(f"status page: cannot listen on {host}:{port}: {exc}") from None
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self._thread = threading.Thread(target=self.httpd.serve_forever, name="status-page",
                                        kwargs={"poll_interval": 0.2}, daemon=True)
        self._thread.start()

    def status(self) -> dict[str, Any]:
        v = self.view
        self.view.page_wants_frames()
        latch = v.latch
        return {"step": v.latest.get("step"), "frame_seq": v.latest.get("seq"),
                "health": v.latest.get("health"), "progress": v.latest.get("progress"),
                "stopped": bool(latch and latch.latched),
                "stop_reason": latch.reason if latch else ""}

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
