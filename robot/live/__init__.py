"""Watch the robot think while it runs: a Foxglove WebSocket server (through foxglove-sdk) and
a small read-only status page with one STOP button (:mod:`robot.live.web`).

Watching is not commanding: the WebSocket server advertises no capability (no client
publishing, parameters or services) and both servers bind to localhost unless a host is named.
The only thing a viewer can do is the status page's STOP, which is sent on the link at once
(from the web server's thread, not queued behind the loop) and latches the loop stopped: every
later motion command of the loop (GO, DRIVE, ARM, SEARCH) is refused before it reaches the wire.

The live view never slows the loop: :meth:`LiveView.on_step` (on the loop's thread) only logs
the decision and puts the step into a one-slot mailbox; a worker thread renders and encodes
the newest step and drops any it did not get to. The SDK's per-client queue is kept short and
drops the oldest message when a viewer falls behind. Nothing is rendered while no one watches.

Topics (layout: ``robot/live/stereotrav-layout.json``):

=========================  ==============================================================
``/live/overlay``          left image, fused map overlaid (green go, red obstacle);
                           frames without a fused map show the depth-only classes
``/live/disparity``        false-colour disparity (this and the next two: every other frame)
``/live/vdisparity``       v-disparity with the ground line (green) and band (yellow)
``/live/obstacle_mask``    the terrain stage's obstacle pixels
``/live/fused_map``        ``foxglove.Grid`` on the ground plane, frame ``base_link``
``/live/scene``            pose, driven path and search pattern (``SceneUpdate``, ``odom``)
``/tf``                    ``odom -> base_link`` from the base's odometry
``/live/decision``         every decision with its reason (``foxglove.Log``)
``/live/health``           link and camera health (plottable JSON)
``/live/latency``          per-stage latency, ms (plottable JSON)
=========================  ==============================================================
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from . import views

log = logging.getLogger(__name__)

__all__ = ["LiveOptions", "LiveView", "StopLatch"]


@dataclass(frozen=True)
class LiveOptions:
    """Where the live servers listen. ``host`` is localhost unless named (``--live-host``)."""

    port: int = 8765
    host: str = "127.0.0.1"
    web_port: int | None = 8080  # None: no status page
    jpeg_quality: int = 80
    backlog: int = 16  # messages queued per viewer before the oldest is dropped
    step: int = 2  # images to the viewer at 1/step resolution: a quarter of the pixels to encode


class StopLatch:
    """The status page's STOP: sends STOP on the link now and refuses every later motion
    command. Motion commands and the STOP share one lock, so a DRIVE the loop is sending at
    that moment goes out before the STOP, never after it."""

    MOTION = ("go", "drive", "arm", "search")

    def __init__(self, link) -> None:
        self._link = link
        self._lock = threading.Lock()
        self.latched = False
        self.latched_at: float | None = None
        self.reason = ""

    def stop(self, reason: str = "STOP from the status page") -> dict[str, Any]:
        with self._lock:
            first = not self.latched
            self.latched = True
            if first:
                self.latched_at = time.time()
                self.reason = reason
        try:
            ack = self._link.stop()
            return {"stopped": True, "acked": bool(getattr(ack, "ok", True)), "first": first}
        except Exception as exc:  # noqa: BLE001 - the latch holds even if this STOP was lost
            log.warning("status page STOP: %s", exc)
            return {"stopped": True, "acked": False, "error": str(exc), "first": first}

    def wrap(self, link):
        return _LatchedLink(link, self)


class _LatchedLink:
    def __init__(self, link, latch: StopLatch) -> None:
        self._link, self._latch = link, latch

    def __getattr__(self, name: str):
        attr = getattr(self._link, name)
        if name not in StopLatch.MOTION:
            return attr
        latch = self._latch

        def guarded(*args, **kwargs):
            with latch._lock:
                if latch.latched:
                    from firmware_link.errors import LinkError

                    raise LinkError(f"{name.upper()} refused: {latch.reason}")
                return attr(*args, **kwargs)

        return guarded


class LiveView:
    """The live servers for one run. ``on_step`` is the loop's hook; ``close`` stops them."""

    def __init__(self, options: LiveOptions, *, calibration=None, pattern=None, link=None,
                 camera=None) -> None:
        import foxglove

        self.options = options
        self.calibration = calibration
        self.pattern = None if pattern is None else np.asarray(pattern, dtype=float)
        self.link = link
        self.camera = camera
        self.ctx = foxglove.Context()
        self._make_channels()
        try:
            self.server = foxglove.start_server(
                name="stereotrav", host=options.host, port=options.port, capabilities=[],
                services=None, context=self.ctx, message_backlog_size=options.backlog)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types
            from ..errors import RobotError

            raise RobotError(f"live view: cannot listen on {options.host}:{options.port}: {exc}") from None
        self.port = self.server.port
        self.latch = StopLatch(link) if link is not None else None
        self._slot: tuple | None = None
        self._slot_lock = threading.Lock()
        self._wake = threading.Event()
        self._closing = False
        self.steps_seen = 0
        self.steps_rendered = 0
        self.steps_dropped = 0
        self.render_cpu_ms: list[float] = []  # the worker's CPU time per step it handled
        self._path: list[tuple[float, float]] = []
        self._loop = None
        self.latest: dict[str, Any] = {"jpeg": None, "step": None}
        self._page_wants_until = 0.0
        self._worker = threading.Thread(target=self._run, name="live-view", daemon=True)
        self._worker.start()
        self.web = None
        if options.web_port is not None:
            from .web import StatusPage

            self.web = StatusPage(self, options.host, options.web_port)

    # -- channels ---------------------------------------------------------------------------
    def _make_channels(self) -> None:
        import foxglove
        from foxglove.channels import (
            CompressedImageChannel,
            FrameTransformsChannel,
            GridChannel,
            LogChannel,
            SceneUpdateChannel,
        )

        c = self.ctx
        self.ch_overlay = CompressedImageChannel("/live/overlay", context=c)
        self.ch_disp = CompressedImageChannel("/live/disparity", context=c)
        self.ch_vdisp = CompressedImageChannel("/live/vdisparity", context=c)
        self.ch_mask = CompressedImageChannel("/live/obstacle_mask", context=c)
        self.ch_grid = GridChannel("/live/fused_map", context=c)
        self.ch_scene = SceneUpdateChannel("/live/scene", context=c)
        self.ch_tf = FrameTransformsChannel("/tf", context=c)
        self.ch_decision = LogChannel("/live/decision", context=c)
        self.ch_health = foxglove.Channel("/live/health", context=c, schema={
            "type": "object", "title": "stereotrav.Health", "properties": {
                "link_alive": {"type": "boolean"}, "rtt_ms": {"type": "number"},
                "crc_errors": {"type": "integer"}, "retries": {"type": "integer"},
                "timeouts": {"type": "integer"}, "camera_fps": {"type": "number"},
                "frames_dropped": {"type": "integer"}, "frame_errors": {"type": "integer"},
                "viewer_dropped": {"type": "integer"}}})
        self.ch_latency = foxglove.Channel("/live/latency", context=c, schema={
            "type": "object", "title": "stereotrav.Latency",
            "additionalProperties": {"type": "number"}})

    def attach(self, loop, *, link=None, camera=None, calibration=None, pattern=None) -> None:
        """Give the view the running loop (its link is wrapped by the STOP latch), the real
        link (health, and where the page's STOP goes), the camera, calibration and pattern.
        The servers run from construction on, so a viewer can connect while a mission starts."""
        self.link = link if link is not None else self.link
        self.camera = camera if camera is not None else self.camera
        self.calibration = calibration if calibration is not None else self.calibration
        if pattern is not None:
            self.pattern = np.asarray(pattern, dtype=float)
        if self.link is not None and self.latch is None:
            self.latch = StopLatch(self.link)
        self._loop = loop
        if self.latch is not None:
            loop.link = self.latch.wrap(loop.link)

    @property
    def stop_requested(self) -> bool:
        return self.latch is not None and self.latch.latched

    def _watched(self) -> bool:
        return self.ch_overlay.has_sinks() or time.monotonic() < self._page_wants_until

    def page_wants_frames(self) -> None:
        """The status page asked for a frame: render for it for the next few seconds."""
        self._page_wants_until = time.monotonic() + 5.0

    # -- the loop's hook (loop thread: cheap) -------------------------------------------------
    def on_step(self, rec, out) -> None:
        t = time.time()
        self.steps_seen += 1
        try:
            self.ch_decision.log(views.decision_log(rec, t), log_time=time.time_ns())
        except Exception as exc:  # noqa: BLE001 - the view must never stop the loop
            log.debug("live decision: %s", exc)
        if rec.odom is not None and (not self._path or math.hypot(
                rec.odom[0] - self._path[-1][0], rec.odom[1] - self._path[-1][1]) > 0.05):
            self._path.append((rec.odom[0], rec.odom[1]))
        with self._slot_lock:
            if self._slot is not None and self._slot[1] is not None:
                self.steps_dropped += 1
            # keep a step with a frame over a newer one without (the picture is what matters)
            if out is not None or self._slot is None or self._slot[1] is None:
                self._slot = (rec, out, t)
        self._wake.set()

    # -- worker ------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._closing:
            self._wake.wait(0.5)
            self._wake.clear()
            with self._slot_lock:
                item, self._slot = self._slot, None
            if item is None or self._closing:
                continue
            c0 = time.thread_time()
            try:
                self._render(*item)
            except Exception as exc:  # noqa: BLE001 - a bad frame must not end the viewer
                log.warning("live view: %s", exc)
            self.render_cpu_ms.append((time.thread_time() - c0) * 1e3)

    def _jpeg(self, img: np.ndarray) -> bytes:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.options.jpeg_quality])
        return buf.tobytes() if ok else b""

    def _image(self, ch, img: np.ndarray, t: float, fmt: str = "jpeg") -> bytes:
        from foxglove.messages import CompressedImage

        from perception.camera.mcap_io import timestamp

        if fmt == "png":
            data = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])[1].tobytes()
        else:
            data = self._jpeg(img)
        ch.log(CompressedImage(timestamp=timestamp(t), frame_id="camera", data=data, format=fmt),
               log_time=time.time_ns())
        return data

    def _render(self, rec, out, t: float) -> None:
        # time.sleep(0) between the stages hands the GIL back to the loop's thread at once
        self._health(rec, t)
        time.sleep(0)
        self._scene(rec, t)
        time.sleep(0)
        self.latest["step"] = views.step_json(rec)
        if out is None or not self._watched():
            return
        from perception.fusion import overlay

        k = max(int(self.options.step), 1)
        img = out.image if out.image is not None else out.disparity
        if out.fusion is not None:
            classes = out.fusion.classes
        else:  # depth-only classes: obstacle pixels red, the rest with a disparity green
            classes = np.where(out.terrain.obstacle, 2, np.where(out.disparity > 0, 1, 0)).astype(np.uint8)
        if classes.shape != img.shape[:2]:
            classes = cv2.resize(classes, (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST)
        small = cv2.resize(img, (img.shape[1] // k, img.shape[0] // k), interpolation=cv2.INTER_AREA)
        over = overlay(small, classes[::k, ::k][: small.shape[0], : small.shape[1]])
        cv2.putText(over, f"{rec.command} {rec.mode}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), 1)
        jpeg = self._image(self.ch_overlay, over, t)
        time.sleep(0)
        self.latest["jpeg"] = jpeg
        self.latest["seq"] = rec.seq
        # the three diagnostic views every other frame: they are for a person, and the picture
        # and map that matter go out with every frame
        if self.ch_disp.has_sinks() and self.steps_rendered % 2 == 0:
            self._image(self.ch_disp, views.disparity_colour(out.disparity[::k, ::k]), t)
            self._image(self.ch_vdisp, views.vdisparity_image(out.terrain), t, "png")
            self._image(self.ch_mask, views.mask_image(out.terrain.obstacle[::k, ::k]), t, "png")
        time.sleep(0)
        grid = views.ground_grid(out.disparity, classes, self.calibration)
        if grid is not None:
            self.ch_grid.log(views.grid_message(grid, t), log_time=time.time_ns())
        self.steps_rendered += 1

    def _health(self, rec, t: float) -> None:
        h = None
        if self.link is not None:
            hh = self.link.health
            h = hh() if callable(hh) else hh
        cam = self.camera.stats() if self.camera is not None else {}
        loop = self._loop
        fps = 0.0
        if loop is not None:
            frames = [r for r in loop.records[-30:] if r.seq is not None]
            if len(frames) > 1 and frames[-1].t > frames[0].t:
                fps = (len(frames) - 1) / (frames[-1].t - frames[0].t)
        health = {
            "link_alive": bool(h.alive) if h else False,
            "rtt_ms": (h.rtt_median_s * 1e3) if h and h.rtt_median_s else 0.0,
            "crc_errors": int(h.crc_errors) if h else 0, "retries": int(h.retries) if h else 0,
            "timeouts": int(h.timeouts) if h else 0, "camera_fps": fps,
            "frames_dropped": int(cam.get("frames_dropped", 0)),
            "frame_errors": int(cam.get("frame_errors", 0)), "viewer_dropped": self.steps_dropped,
        }
        self.latest["health"] = health
        now_ns = time.time_ns()
        self.ch_health.log(health, log_time=now_ns)
        if rec.timings_ms:
            self.ch_latency.log({k: float(v) for k, v in rec.timings_ms.items()}, log_time=now_ns)
        if self.link is not None:
            st = self.link.status()
            if st is not None:
                self.latest["progress"] = {"leg": int(st.leg), "legs": int(st.legs),
                                           "state": getattr(st.state, "name", str(st.state)),
                                           "v_mm_s": int(st.v_mm_s), "x_m": st.x_mm / 1e3,
                                           "y_m": st.y_mm / 1e3}

    def _scene(self, rec, t: float) -> None:
        if rec.odom is None or not self.ch_scene.has_sinks():
            return
        from foxglove.messages import (
            ArrowPrimitive,
            Color,
            FrameTransform,
            FrameTransforms,
            LinePrimitive,
            LinePrimitiveLineType,
            Point3,
            Pose,
            Quaternion,
            SceneEntity,
            SceneUpdate,
            Vector3,
        )

        from perception.camera.mcap_io import timestamp

        x, y, yaw = rec.odom
        q = Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        ident = Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(x=0, y=0, z=0, w=1))
        ts = timestamp(t)

        def line(pts, rgba, width):
            return LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=ident, thickness=width,
                                 scale_invariant=False,
                                 points=[Point3(x=float(a), y=float(b), z=0.01) for a, b in pts],
                                 color=Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]))

        entities = [SceneEntity(
            timestamp=ts, frame_id=views.WORLD_FRAME, id="robot", frame_locked=False,
            arrows=[ArrowPrimitive(pose=Pose(position=Vector3(x=x, y=y, z=0.05), orientation=q),
                                   shaft_length=0.3, shaft_diameter=0.06, head_length=0.12,
                                   head_diameter=0.14, color=Color(r=0.1, g=0.4, b=1.0, a=1.0))])]
        # the pattern never changes and the path grows slowly: both every 10th step (entities
        # with an id stay shown until replaced)
        self._scene_n = getattr(self, "_scene_n", -1) + 1
        if len(self._path) > 1 and self._scene_n % 10 == 0:
            entities.append(SceneEntity(timestamp=ts, frame_id=views.WORLD_FRAME, id="driven",
                                        lines=[line(self._path, (0.1, 0.5, 1.0, 1.0), 0.04)]))
        if self.pattern is not None and len(self.pattern) > 1 and self._scene_n % 10 == 0:
            entities.append(SceneEntity(timestamp=ts, frame_id=views.WORLD_FRAME, id="pattern",
                                        lines=[line(self.pattern[:, :2], (0.6, 0.6, 0.6, 0.8), 0.02)]))
        now_ns = time.time_ns()
        self.ch_scene.log(SceneUpdate(deletions=[], entities=entities), log_time=now_ns)
        self.ch_tf.log(FrameTransforms(transforms=[FrameTransform(
            timestamp=ts, parent_frame_id=views.WORLD_FRAME, child_frame_id=views.ROBOT_FRAME,
            translation=Vector3(x=x, y=y, z=0.0), rotation=q)]), log_time=now_ns)

    def stats(self) -> dict[str, Any]:
        """What the viewer cost and got: steps seen, rendered, dropped, worker CPU per step."""
        cpu = np.asarray(self.render_cpu_ms or [0.0])
        return {"steps_seen": self.steps_seen, "frames_rendered": self.steps_rendered,
                "steps_dropped": self.steps_dropped, "worker_cpu_ms_median": float(np.median(cpu)),
                "worker_cpu_ms_total": float(cpu.sum())}

    def close(self) -> None:
        if self._closing:
            return
        self._closing = True
        self._wake.set()
        self._worker.join(timeout=2.0)
        if self.web is not None:
            self.web.close()
        try:
            self.server.stop()
        except Exception:  # noqa: BLE001
            pass
