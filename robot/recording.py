"""Whole-run recording: ``stereotrav run --record run.mcap``.

One MCAP file (written through foxglove-sdk, opens in Foxglove as is) holds everything the
loop saw, concluded and did, with true (Unix epoch) timestamps:

- the camera frames, lossless (``/stereo/...``, the layout of :mod:`perception.camera.mcap_io`,
  so ``replay://run.mcap`` replays them as a camera);
- per processed frame: ``/perception/ground`` (ground line), ``/perception/features``,
  ``/perception/verdict`` (traversable, classifier decision, vetoes' inputs, steering) and,
  when the fused map was computed, ``/perception/fused_map`` (``foxglove.Grid`` on the ground
  plane, robot frame);
- per loop step: ``/loop/step`` (JSON: the clock values the loop read, each camera read's
  outcome, each base STATUS it was given, each command it sent and whether the link took it,
  and the resulting decision) and ``/loop/decision`` (``foxglove.Log``: command and reason);
- every link frame in both directions: ``/link/tx`` and ``/link/rx`` (JSON: the raw bytes as
  on the wire, hex, and the decoded message), from a byte tap on the Link; each STATUS from
  the base also on ``/base/status``;
- metadata ``stereotrav.run``: the configuration, model, seed and format version.

``/loop/step`` is what ``stereotrav replay-check`` feeds back into the loop (camera, link and
clock injected), so a recording replays to the same commands. The recorder sees the loop only
through what run.py hands it: proxies around the camera, link and clock, and ``on_step``.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import threading
import time
from functools import partial
from pathlib import Path
from typing import Any

from firmware_link import protocol as P
from perception.camera.mcap_io import McapRecorder, McapSession, json_values
from perception.errors import PerceptionError

from .live import views

RUN_FORMAT = "1"
STEP_TOPIC = "/loop/step"
END_TOPIC = "/loop/end"
DECISION_TOPIC = "/loop/decision"
LINK_TOPICS = {"tx": "/link/tx", "rx": "/link/rx"}
STATUS_TOPIC = "/base/status"

_OBJ = {"type": "object"}
SCHEMAS = {
    STEP_TOPIC: {"title": "stereotrav.LoopStep", "type": "object",
                 "properties": {"step": {"type": "integer"}, "clock": {"type": "array"},
                                "reads": {"type": "array"}, "status": {"type": "array"},
                                "sent": {"type": "array"}, "record": _OBJ}},
    END_TOPIC: {"title": "stereotrav.LoopEnd", "type": "object"},
    "/perception/ground": {"title": "stereotrav.GroundLine", "type": "object"},
    "/perception/features": {"title": "stereotrav.Features", "type": "object"},
    "/perception/verdict": {"title": "stereotrav.Verdict", "type": "object"},
    "/link/tx": {"title": "stereotrav.LinkFrame", "type": "object",
                 "properties": {"raw": {"type": "string"}, "type": {"type": "string"},
                                "seq": {"type": "integer"}, "message": _OBJ}},
    "/link/rx": {"title": "stereotrav.LinkFrame", "type": "object"},
    STATUS_TOPIC: {"title": "stereotrav.BaseStatus", "type": "object"},
}


def message_dict(msg: P.Message) -> dict[str, Any]:
    """A protocol message's fields as plain JSON values (enums as ints)."""
    out = {}
    for f in dataclasses.fields(msg):
        v = getattr(msg, f.name)
        out[f.name] = int(v) if isinstance(v, (enum.Enum, int)) else v
    return out


def status_from_dict(d: dict[str, Any]) -> P.Status:
    return P.Status(**d)


class _Tape:
    """What the loop read and did since the last step, in call order."""

    def __init__(self) -> None:
        self.clock: list[float] = []
        self.wall: list[float] = []
        self.reads: list[dict[str, Any]] = []
        self.status: list[Any] = []  # what each STATUS query returned, in call order
        self.sent: list[dict[str, Any]] = []
        self.attrs: list[Any] = []  # link attributes the loop read (reboots, boot_id)

    def take(self) -> dict[str, Any]:
        out = {"clock": self.clock, "wall": self.wall, "reads": self.reads, "status": self.status,
               "sent": self.sent, "attrs": self.attrs}
        self.__init__()
        return out


class RecordingClock:
    """One of the loop's clocks, noting each value it returns on the loop's thread."""

    def __init__(self, clock, tape: _Tape, thread: int, which: str = "clock") -> None:
        self._clock, self._tape, self._thread, self._which = clock, tape, thread, which

    def __call__(self) -> float:
        t = self._clock()
        if threading.get_ident() == self._thread:
            getattr(self._tape, self._which).append(float(t))
        return t


class RecordingCamera:
    """The camera as the loop sees it; each read's outcome is noted and each frame recorded."""

    def __init__(self, camera, recorder: RunRecorder) -> None:
        self._camera, self._rec = camera, recorder

    def read(self, timeout: float | None = 1.0):
        from perception.camera.base import EndOfStream

        tape = self._rec.tape
        try:
            frame = self._camera.read(timeout=timeout)
        except EndOfStream as exc:
            tape.reads.append({"end": str(exc)})
            raise
        except PerceptionError as exc:
            tape.reads.append({"error": type(exc).__name__, "message": str(exc)})
            raise
        if frame is None:
            tape.reads.append({"timeout": True})
            return None
        t_ns = self._rec.camera.write(frame)
        tape.reads.append({"seq": int(frame.seq), "log_time": t_ns})
        return frame

    def __getattr__(self, name: str):
        return getattr(self._camera, name)


def _status_entry(st) -> dict[str, Any] | None:
    return None if st is None else message_dict(st)


class RecordingLink:
    """The link as the loop sees it: the STATUS handed to the loop, the link attributes it
    read and the commands it sent (with their outcome) are noted; setting an attribute (the
    loop switches the link's own heartbeat off) goes to the real link."""

    COMMANDS = ("stop", "go", "arm", "heartbeat", "send_heartbeat", "search", "drive",
                "set_param", "get_param")
    ATTRS = ("reboots", "boot_id")

    def __init__(self, link, tape: _Tape) -> None:
        object.__setattr__(self, "_link", link)
        object.__setattr__(self, "_tape", tape)

    def __setattr__(self, name: str, value) -> None:
        setattr(self._link, name, value)

    def _query(self, name: str, fn, *args, **kwargs):
        try:
            res = fn(*args, **kwargs)
        except Exception as exc:
            self._tape.status.append({"q": name, "error": type(exc).__name__, "message": str(exc)})
            raise
        if name == "status_age":
            st, age = res
            self._tape.status.append({"q": name, "status": _status_entry(st), "age": age})
        else:
            self._tape.status.append({"q": name, "status": _status_entry(res)})
        return res

    def status(self, max_age_s: float | None = None):
        return self._query("status", self._link.status, max_age_s=max_age_s)

    def request_status(self, *args, **kwargs):
        return self._query("request_status", self._link.request_status, *args, **kwargs)

    @property
    def status_age(self):
        fn = self._link.status_age  # AttributeError (no such method) is what hasattr() sees
        return partial(self._query, "status_age", fn)

    def _command(self, name: str, *args):
        entry: dict[str, Any] = {"cmd": name}
        if name == "search":
            from firmware_link.patterns import pattern_to_message

            entry["args"] = message_dict(pattern_to_message(args[0]))
        elif args:
            entry["args"] = [float(a) for a in args]
        try:
            ack = getattr(self._link, name)(*args)
        except Exception as exc:
            entry.update(ok=False, error=type(exc).__name__, message=str(exc))
            self._tape.sent.append(entry)
            raise
        entry["ok"] = True
        if name == "get_param":
            entry["value"] = int(ack)
        self._tape.sent.append(entry)
        return ack

    def __getattr__(self, name: str):
        if name in self.COMMANDS:
            getattr(self._link, name)  # hasattr() must see what the real link has
            return partial(self._command, name)
        value = getattr(self._link, name)
        if name in self.ATTRS:
            self._tape.attrs.append(value)
        return value


class RunRecorder:
    """Records one run into ``path``; see the module docstring for what goes where.

    ``wrap(camera, link, clock)`` gives the proxies to hand the loop; :meth:`on_step` is the
    loop's hook; :meth:`close` finishes the file (safe to call twice).
    """

    def __init__(self, path: str | Path, *, calibration, camera_url: str,
                 run_meta: dict[str, Any], gyro_up: list[float] | None = None,
                 mount: list[float] | None = None) -> None:
        self.path = Path(path)
        self.session = McapSession(self.path)
        # (without gyro_up a replay of this run has the frames' gyro but no slip check; without
        # the mount it runs with the mount vetoes off, so its decisions differ from the run's)
        self.camera = McapRecorder(None, calibration, camera_url=camera_url, session=self.session,
                                   gyro_up=gyro_up, mount=mount)
        self.calibration = calibration
        meta, _ok = json_values(run_meta)
        self.session.write_metadata("stereotrav.run", {
            "format_version": RUN_FORMAT,
            **{k: json.dumps(v) for k, v in meta.items()},
        })
        self.tape = _Tape()
        self.steps = 0
        self._thread = threading.get_ident()
        self._split: dict[str, bytearray] = {"tx": bytearray(), "rx": bytearray()}
        self._split_lock = threading.Lock()
        self._link = None
        self.link_frames = {"tx": 0, "rx": 0}
        self.closed = False

    # -- wiring -----------------------------------------------------------------------------
    def wrap(self, camera, link, clock=time.monotonic, wall=time.monotonic):
        """(camera, link, clock, wall clock) for the loop; also taps the link's bytes."""
        if hasattr(link, "add_tap"):
            link.add_tap(self._on_bytes)
            self._link = link
        return (RecordingCamera(camera, self), RecordingLink(link, self.tape),
                RecordingClock(clock, self.tape, self._thread),
                RecordingClock(wall, self.tape, self._thread, "wall"))

    # -- link bytes (writer or reader thread) ---------------------------------------------
    def _on_bytes(self, direction: str, data: bytes, t: float) -> None:  # noqa: ARG002
        if self.closed:
            return
        from_loop = threading.get_ident() == self._thread
        with self._split_lock:
            buf = self._split[direction]
            buf += data
            frames = []
            while True:
                z = buf.find(0)
                if z < 0:
                    break
                raw = bytes(buf[: z + 1])
                del buf[: z + 1]
                if len(raw) > 1:
                    frames.append(raw)
            step = self.steps
        for raw in frames:
            self._log_link_frame(direction, raw, from_loop, step)

    def _log_link_frame(self, direction: str, raw: bytes, from_loop: bool, step: int) -> None:
        entry: dict[str, Any] = {"raw": raw.hex(), "step": step}
        if direction == "tx":
            entry["from_loop"] = from_loop
        try:
            fr = P.decode_frame(raw)
            msg = fr.message()
            entry.update(type=msg.TYPE.name, seq=fr.seq, message=message_dict(msg))
        except Exception as exc:  # noqa: BLE001 - a damaged frame on the wire is recorded as such
            entry.update(type="invalid", error=f"{type(exc).__name__}: {exc}")
            msg = None
        t_ns = self.session.log_json(LINK_TOPICS[direction], SCHEMAS[LINK_TOPICS[direction]], entry)
        self.link_frames[direction] += 1
        if isinstance(msg, P.Status):
            self.session.log_json(STATUS_TOPIC, SCHEMAS[STATUS_TOPIC], message_dict(msg), t_ns)

    # -- the loop's hook ------------------------------------------------------------------
    def on_step(self, rec, out) -> None:
        if self.closed:
            return
        t_epoch = time.time()
        inputs = self.tape.take()
        step = {"step": self.steps, **inputs, "record": views.step_json(rec),
                "timings_ms": {k: float(v) for k, v in rec.timings_ms.items()}}
        self.session.log_json(STEP_TOPIC, SCHEMAS[STEP_TOPIC], step)
        from foxglove.channels import LogChannel

        self.session.log(DECISION_TOPIC, partial(LogChannel, DECISION_TOPIC),
                         views.decision_log(rec, t_epoch))
        if out is not None:
            for topic, fn in (("/perception/ground", views.ground_line),
                              ("/perception/features", views.features),
                              ("/perception/verdict", views.verdict)):
                self.session.log_json(topic, SCHEMAS[topic], fn(rec, out))
            if out.fusion is not None:
                grid = views.ground_grid(out.disparity, out.fusion.classes, self.calibration)
                if grid is not None:
                    from foxglove.channels import GridChannel

                    self.session.log("/perception/fused_map", partial(GridChannel, "/perception/fused_map"),
                                     views.grid_message(grid, t_epoch))
        self.steps += 1

    def close(self, summary: dict[str, Any] | None = None) -> None:
        """Note what happened after the last step (the exit STOP), then finish the file."""
        if self.closed:
            return
        if self._link is not None:
            self._link.remove_tap(self._on_bytes)
        end = {"steps": self.steps, **self.tape.take()}
        if summary:
            end["summary"], _ = json_values(summary)
        self.session.log_json(END_TOPIC, SCHEMAS[END_TOPIC], end)
        self.closed = True
        self.camera.close()
        self.session.close()
