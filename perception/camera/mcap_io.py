"""Record stereo frames to MCAP (through ``foxglove-sdk``) and replay them bit-exactly
(``replay://FILE.mcap``).

Layout of a recording (Foxglove opens it as is):

- ``/stereo/left/image``, ``/stereo/right/image``, ``/stereo/color/image``: ``foxglove.CompressedImage``
  holding lossless PNG (8-bit grey, or BGR for colour), stamped with the capture time (Unix epoch);
- ``/stereo/disparity``: the device disparity, ``foxglove.CompressedImage`` with a 16-bit PNG of the
  int16 fixed-point map reinterpreted as uint16 (channel metadata ``encoding=int16-dpp16``), so it
  round-trips exactly; written only by cameras that deliver one;
- ``/stereo/left/calibration``, ``/stereo/right/calibration``: ``foxglove.CameraCalibration`` of the
  rectified pair (right ``P`` carries ``-f * baseline``), written with the first frame;
- ``/stereo/frame``: JSON ``{seq, device_time, host_time, capture_time, parts, meta}`` opening each
  frame (``meta`` holds JSON values only: arrays become lists, anything else is left out and
  named in ``meta_dropped``);
- metadata ``stereotrav``: format version, camera URL, our calibration JSON.

All messages of one frame carry the same log time (the capture time, made strictly increasing)
and are written consecutively, so the reader groups them in file order. The foxglove-sdk writer
writes a channel with its first message, so a recording never declares a channel it has no
message on. Images are stored as delivered (rectified, so the stored calibration has no maps); a
recording of raw frames (``calib=none``) is rectified on replay with
``replay://FILE.mcap?calib=stereo.yaml``. The reader decodes the protobuf messages with the schemas
stored in the file itself (as Foxglove does), so older recordings replay too.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import replace
from functools import lru_cache, partial
from pathlib import Path
from typing import Any, BinaryIO

import cv2
import numpy as np

from ..calibration import StereoCalibration
from ..calibration_io import apply_maps
from ..errors import CameraError, FrameError
from .base import CameraInfo, EndOfStream, Frame, Prefetcher, StereoSource, now

__all__ = ["FORMAT_VERSION", "McapRecorder", "McapReplay", "McapSession", "json_values", "record",
           "RecordingDamaged"]

FORMAT_VERSION = "2"
TOPICS = {
    "left": "/stereo/left/image",
    "right": "/stereo/right/image",
    "color": "/stereo/color/image",
    "disparity": "/stereo/disparity",
}
FRAME_TOPIC = "/stereo/frame"
CALIB_TOPICS = ("/stereo/left/calibration", "/stereo/right/calibration")
_FRAME_SCHEMA = {
    "type": "object",
    "title": "stereotrav.FrameInfo",
    "properties": {
        "seq": {"type": "integer"}, "device_time": {"type": "number"},
        "host_time": {"type": "number"}, "capture_time": {"type": "number"},
        "parts": {"type": "array", "items": {"type": "string"}},
        "meta": {"type": "object"}, "meta_dropped": {"type": "array", "items": {"type": "string"}},
        "gyro": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
    },
}


@lru_cache(maxsize=16)
def _message_class(name: str, encoding: str, data: bytes) -> type:
    """The protobuf class of a schema stored in a recording (its FileDescriptorSet)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    if encoding != "protobuf":
        raise FrameError(f"schema {name} is {encoding}, expected protobuf")
    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(data).file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def decode_message(schema: Any, data: bytes) -> Any:
    """A protobuf message of a recording, decoded with the schema the file carries."""
    return _message_class(schema.name, schema.encoding, bytes(schema.data)).FromString(data)


def _decode_image(schema: Any, data: bytes) -> bytes:
    return decode_message(schema, data).data


class RecordingDamaged(EndOfStream):
    """The end of a damaged recording: what came before the damage was delivered."""


def _need_mcap() -> None:
    try:
        import foxglove  # noqa: F401
        import google.protobuf  # noqa: F401
        import mcap  # noqa: F401
    except ImportError as exc:
        raise CameraError(
            "MCAP recording needs the 'foxglove-sdk', 'mcap' and 'protobuf' packages "
            f"(pip install 'stereotrav[tools]'): {exc}"
        ) from None


def json_values(value: Any) -> tuple[Any, bool]:
    """``value`` as plain JSON values (numpy arrays and scalars, tuples, paths converted);
    returns ``(converted, ok)`` with ``ok`` False when something could not be (never a repr)."""
    if value is None or isinstance(value, (bool, str)):
        return value, True
    if isinstance(value, (int, np.integer)):
        return int(value), True
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return (v if math.isfinite(v) else None), True
    if isinstance(value, np.bool_):
        return bool(value), True
    if isinstance(value, np.ndarray):
        return json_values(value.tolist())
    if isinstance(value, Path):
        return str(value), True
    if isinstance(value, (list, tuple)):
        out, ok = [], True
        for v in value:
            c, good = json_values(v)
            out.append(c)
            ok &= good
        return out, ok
    if isinstance(value, dict):
        out_d, ok = {}, True
        for k, v in value.items():
            c, good = json_values(v)
            if good:
                out_d[str(k)] = c
            ok &= good
        return out_d, ok
    return None, False


def _json_meta(meta: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    out, dropped = {}, []
    for k, v in meta.items():
        c, ok = json_values(v)
        if ok:
            out[str(k)] = c
        else:
            dropped.append(str(k))
    return out, dropped


#: seconds to add to ``time.monotonic()`` (Frame.host_time) for the Unix epoch
_EPOCH_OFFSET = time.time() - time.monotonic()


def epoch_of(host_time: float) -> float:
    """A monotonic host timestamp (:func:`perception.camera.base.now`) as Unix epoch seconds."""
    return host_time + _EPOCH_OFFSET


def timestamp(t_epoch: float):
    from foxglove.messages import Timestamp

    sec = int(math.floor(t_epoch))
    return Timestamp(sec=sec, nsec=min(round((t_epoch - sec) * 1e9), 999_999_999))


class McapSession:
    """One MCAP file written with foxglove-sdk: its own logging context (so nothing else the
    process logs lands in it), named JSON channels, and log times strictly increasing per topic.

    Thread-safe: the robot recording logs link frames from the link's reader thread.
    """

    def __init__(self, path: str | Path, *, chunk_size: int = 1 << 20) -> None:
        _need_mcap()
        import foxglove
        from foxglove.mcap import MCAPWriteOptions

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.context = foxglove.Context()
        # PNG payloads do not compress further; small chunks keep most of a killed recording
        opts = MCAPWriteOptions(compression=None, chunk_size=chunk_size, profile="")
        try:
            self.writer = foxglove.open_mcap(str(self.path), allow_overwrite=True,
                                             context=self.context, writer_options=opts)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types
            raise CameraError(f"cannot write {self.path}: {exc}") from None
        self._lock = threading.Lock()
        self._last: dict[str, int] = {}
        self._channels: dict[str, Any] = {}
        self.closed = False

    def log_time(self, topic: str, t_ns: int | None = None) -> int:
        """A log time for ``topic``: ``t_ns`` (default now), moved 1 ns past the topic's last."""
        t = time.time_ns() if t_ns is None else int(t_ns)
        with self._lock:
            last = self._last.get(topic)
            if last is not None and t <= last:
                t = last + 1
            self._last[topic] = t
        return t

    def channel(self, topic: str, factory) -> Any:
        """The channel of ``topic``, made by ``factory(context=...)`` the first time."""
        with self._lock:
            ch = self._channels.get(topic)
            if ch is None:
                ch = self._channels[topic] = factory(context=self.context)
        return ch

    def json_channel(self, topic: str, schema: dict[str, Any], metadata: dict[str, str] | None = None):
        import foxglove

        def make(context):
            return foxglove.Channel(
                topic, message_encoding="json", context=context, metadata=metadata or {},
                schema=foxglove.Schema(name=schema.get("title", topic), encoding="jsonschema",
                                       data=json.dumps(schema).encode()))

        return self.channel(topic, make)

    def log_json(self, topic: str, schema: dict[str, Any], msg: dict[str, Any],
                 t_ns: int | None = None) -> int:
        t = self.log_time(topic, t_ns)
        if not self.closed:
            self.json_channel(topic, schema).log(json.dumps(msg).encode(), log_time=t)
        return t

    def log(self, topic: str, factory, msg: Any, t_ns: int | None = None) -> int:
        t = self.log_time(topic, t_ns)
        if not self.closed:
            self.channel(topic, factory).log(msg, log_time=t)
        return t

    def write_metadata(self, name: str, values: dict[str, str]) -> None:
        self.writer.write_metadata(name, {str(k): str(v) for k, v in values.items()})

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.writer.close()


class McapRecorder:
    """Write frames to an MCAP file; use as a context manager or call :meth:`close`.

    Parameters
    ----------
    path : output ``.mcap`` file (its folder is created); ignored when ``session`` is given
    calibration : rectified calibration of the frames, stored as metadata and CameraCalibration
    camera_url : where the frames came from (metadata only)
    png_level : PNG compression 0-9; 1 keeps recording cheap at camera rate (still lossless)
    chunk_size : bytes per MCAP chunk; a recording cut short keeps its complete chunks
    session : an open :class:`McapSession` to add the camera channels to (the whole-run
        recording); it is then closed by its owner, not by :meth:`close`
    gyro_up : the robot's up axis in the gyro's axes (``CameraInfo.extra["gyro_up"]``), stored
        as metadata; each frame's gyro samples go into its frame record (exact: JSON floats)
    mount : the camera's mounting ``[height_m, pitch_deg]`` (``CameraInfo.extra["mount"]``),
        stored as metadata: a replay without it runs with the mount vetoes off
    """

    def __init__(
        self, path: str | Path | None, calibration: StereoCalibration | None, *, camera_url: str = "",
        png_level: int = 1, chunk_size: int = 1 << 20, session: McapSession | None = None,
        gyro_up: list[float] | None = None, mount: list[float] | None = None,
    ) -> None:
        _need_mcap()
        self._own = session is None
        self.session = session or McapSession(path, chunk_size=chunk_size)  # type: ignore[arg-type]
        self.path = self.session.path
        self.calibration = calibration
        # Huffman-only deflate: lossless, smaller and quicker to write than the default strategy
        # on camera images (measured here: 119 KB vs 139 KB, 13 vs 18 ms per 640x400 view)
        self._png = [cv2.IMWRITE_PNG_COMPRESSION, int(png_level),
                     cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
        from concurrent.futures import ThreadPoolExecutor

        # the views are encoded concurrently (imencode releases the GIL)
        self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="mcap-encode")
        self.session.write_metadata("stereotrav", {
            "format_version": FORMAT_VERSION,
            "camera_url": camera_url,
            "calibration": json.dumps(calibration.to_dict()) if calibration else "",
            "calibration_source": calibration.source if calibration else "",
            "gyro_up": json.dumps(gyro_up) if gyro_up is not None else "",
            "mount": json.dumps([float(v) for v in mount]) if mount is not None else "",
        })
        self.frames_written = 0
        self._closed = False

    def _encode(self, img: np.ndarray, what: str) -> bytes:
        ok, buf = cv2.imencode(".png", img, self._png)
        if not ok:
            raise FrameError(f"cannot PNG-encode the {what} image ({img.dtype}, {img.shape})")
        return buf.tobytes()

    def _calibration_messages(self, t_ns: int, t_epoch: float) -> None:
        from foxglove.channels import CameraCalibrationChannel
        from foxglove.messages import CameraCalibration

        c = self.calibration
        if c is None:
            return
        for i, (topic, frame_id) in enumerate(zip(CALIB_TOPICS, ("left", "right"), strict=True)):
            cx = c.cx + (c.doffs if i else 0.0)
            m = CameraCalibration(
                timestamp=timestamp(t_epoch), frame_id=frame_id, width=c.width, height=c.height,
                distortion_model="plumb_bob", D=[0.0] * 5,
                K=[c.f, 0, cx, 0, c.f, c.cy, 0, 0, 1], R=[1, 0, 0, 0, 1, 0, 0, 0, 1],
                P=[c.f, 0, cx, -c.f * c.baseline if i else 0.0, 0, c.f, c.cy, 0, 0, 0, 1, 0],
            )
            self.session.log(topic, partial(CameraCalibrationChannel, topic), m, t_ns)

    def write(self, frame: Frame) -> int:
        """Append one frame (left, right, and colour/disparity when present); returns its log
        time (ns), shared by all its messages."""
        from foxglove.channels import CompressedImageChannel
        from foxglove.messages import CompressedImage

        if self._closed or self.session.closed:
            raise CameraError(f"recorder {self.path} is closed")
        parts = {"left": frame.left, "right": frame.right}
        if frame.color is not None:
            parts["color"] = frame.color
        if frame.disparity is not None:
            if frame.disparity.dtype != np.int16:
                raise FrameError(f"device disparity must be int16, got {frame.disparity.dtype}")
            parts["disparity"] = frame.disparity.view(np.uint16)
        futures = {part: self._pool.submit(self._encode, img, part) for part, img in parts.items()}
        t_epoch = epoch_of(frame.host_time)
        # one log time for the whole frame, past the last one on every topic it writes to
        t_ns = max(self.session.log_time(tp, round(t_epoch * 1e9))
                   for tp in (FRAME_TOPIC, *(TOPICS[p] for p in parts)))
        if self.frames_written == 0:
            self._calibration_messages(t_ns, t_epoch)
        meta, dropped = _json_meta(frame.meta)
        info = {"seq": int(frame.seq), "device_time": float(frame.device_time),
                "host_time": float(frame.host_time), "capture_time": t_epoch,
                "parts": list(parts), "meta": meta}
        if dropped:
            info["meta_dropped"] = dropped
        if frame.gyro is not None:
            info["gyro"] = np.asarray(frame.gyro, np.float64).reshape(-1, 4).tolist()
        encoded = {part: fut.result() for part, fut in futures.items()}
        self.session.log_json(FRAME_TOPIC, _FRAME_SCHEMA, info, t_ns)
        stamp = timestamp(t_epoch)
        for part, data in encoded.items():
            topic = TOPICS[part]
            meta_ch = {"encoding": "int16-dpp16"} if part == "disparity" else {}
            self.session.log(topic, partial(CompressedImageChannel, topic, metadata=meta_ch),
                             CompressedImage(timestamp=stamp, frame_id=part, data=data, format="png"),
                             t_ns)
        self.frames_written += 1
        return t_ns

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._pool.shutdown(wait=True)
        if self._own:
            self.session.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def record(source: StereoSource, path: str | Path, *, frames: int | None = None,
           duration_s: float | None = None, timeout: float = 2.0) -> int:
    """Record ``source`` into ``path`` until ``frames``, ``duration_s``, its end, or a stall.

    An unusable frame (:class:`FrameError`) is skipped -- the source counts it, and the gap in
    sequence numbers is recorded. A read that times out twice in a row (``2 * timeout`` without a frame) ends the recording
    with :class:`~perception.errors.CameraError` after closing the file, so what was recorded stays
    readable. Returns the number of frames written.
    """
    from ..errors import CameraDisconnected

    t_end = None if duration_s is None else time.monotonic() + duration_s
    info = source.camera_info
    with McapRecorder(path, info.calibration, camera_url=info.url,
                      gyro_up=(info.extra or {}).get("gyro_up"),
                      mount=(info.extra or {}).get("mount")) as rec:
        misses = 0
        while frames is None or rec.frames_written < frames:
            if t_end is not None and time.monotonic() >= t_end:
                break
            try:
                frame = source.read(timeout=timeout)
            except FrameError:
                continue  # counted by the source; its seq gap stays visible in the recording
            except EndOfStream:
                break
            except CameraDisconnected as exc:
                raise CameraError(f"camera lost after {rec.frames_written} frames: {exc}") from exc
            if frame is None:
                misses += 1
                if misses >= 2:
                    raise CameraError(
                        f"camera stalled: no frame for {2 * timeout:g} s after {rec.frames_written} frames"
                    )
                continue
            misses = 0
            rec.write(frame)
        return rec.frames_written


class McapReplay(StereoSource):
    """Frames of a recording made by :class:`McapRecorder`, identical to what was recorded.

    The file is read on the reader's thread; PNG decoding runs ahead on the prefetch workers.
    A damaged or truncated file raises :class:`FrameError` once (what came before is delivered),
    naming the byte offset and the number of frames before the damage; the stream then ends
    with :class:`RecordingDamaged` and :attr:`damaged` holds the message, so commands can exit
    non-zero.
    """

    def __init__(
        self, path: Path, *, rate: float = 0.0, loop: bool = False, start: int = 0,
        calibration: StereoCalibration | None = None, use_stored_calibration: bool = True,
        prefetch: int = 4, url: str = "",
    ) -> None:
        super().__init__()
        _need_mcap()
        self.path = path
        self.rate, self.loop, self.start = rate, loop, int(start)
        self.damaged: str | None = None
        self._groups = 0  # complete frames parsed from the file (the prefetcher runs ahead)
        self._size = path.stat().st_size if path.exists() else 0
        meta = self._read_metadata()
        if calibration is None and use_stored_calibration and meta.get("calibration"):
            try:
                calibration = StereoCalibration.from_dict(
                    json.loads(meta["calibration"]), source=f"{path} ({meta.get('calibration_source', '')})"
                )
            except json.JSONDecodeError as exc:
                raise CameraError(f"{path}: stored calibration is not JSON: {exc}") from None
        self.calibration = calibration
        self._info = CameraInfo(
            url=url or f"replay://{path}", backend="replay-mcap", calibration=calibration,
            extra={"recorded_from": meta.get("camera_url", ""), "format_version": meta.get("format_version"),
                   "gyro_up": json.loads(meta["gyro_up"]) if meta.get("gyro_up") else None}
            | ({"mount": json.loads(meta["mount"])} if meta.get("mount") else {}),  # (older: none)
        )
        self._file: BinaryIO | None = None
        self._it: Any = None
        self._t0: tuple[float, float] | None = None
        self._pending: Frame | None = None
        self._open_iter()
        for _ in range(self.start):
            if self._next_group() is None:
                raise CameraError(f"start={self.start} is beyond the end of {path}")
        first = self._next_group()
        if first is None:
            raise CameraError(f"{path} holds no frames")
        if calibration is not None and "left" in first[1]:
            img = cv2.imdecode(np.frombuffer(first[1]["left"], np.uint8), cv2.IMREAD_UNCHANGED)
            if img is not None:
                calibration.check_image_size(img.shape[1], img.shape[0])  # CalibrationError
        self._prefetch = Prefetcher(self._jobs(first), depth=prefetch, workers=2, end=self._end)

    def _end(self) -> EndOfStream:
        if self.damaged:
            return RecordingDamaged(self.damaged)
        return EndOfStream(f"end of recording {self.path} after {self.frames_read} frames")

    def _read_metadata(self) -> dict[str, str]:
        # Streamed from the start, not via the summary: a recording cut short (killed recorder)
        # has no footer but still opens with its metadata record.
        from mcap.records import Metadata
        from mcap.stream_reader import StreamReader

        try:
            with open(self.path, "rb") as f:
                for rec in StreamReader(f, emit_chunks=True).records:
                    if isinstance(rec, Metadata) and rec.name == "stereotrav":
                        return dict(rec.metadata)
        except Exception as exc:  # noqa: BLE001 - mcap raises assorted errors on damaged files
            raise CameraError(f"{self.path} is not a readable MCAP recording: {exc}") from None
        raise CameraError(f"{self.path} has no stereotrav metadata (not recorded by stereotrav record?)")

    def _open_iter(self) -> None:
        from mcap.reader import NonSeekingReader

        if self._file is not None:
            self._file.close()
        self._file = open(self.path, "rb")  # noqa: SIM115 - closed in _close_internal
        # file order (how frames were written), streaming: works on truncated files too
        reader = NonSeekingReader(self._file)
        self._it = reader.iter_messages(topics=[FRAME_TOPIC, *TOPICS.values()], log_time_order=False)

    def _damage(self, what: str) -> FrameError:
        offset = self._file.tell() if self._file is not None and not self._file.closed else -1
        self.damaged = (f"{self.path}: recording damaged at byte {offset} of {self._size} ({what}); "
                        f"replayed the {self._groups} frames before the damage")
        self._it = iter(())
        return FrameError(self.damaged)

    def _next_group(self) -> tuple[dict[str, Any], dict[str, bytes]] | None:
        """(frame info, part -> PNG bytes) of the next frame, None at the end."""
        info = None
        info_time = None
        parts: dict[str, bytes] = {}
        topic_part = {t: p for p, t in TOPICS.items()}
        try:
            for schema, channel, message in self._it:
                if channel.topic == FRAME_TOPIC:
                    if info is not None:
                        raise FrameError(f"{self.path}: frame {info['seq']} lacks {set(info['parts']) - set(parts)}")
                    info, info_time = json.loads(message.data), message.log_time
                    if not info["parts"]:
                        self._groups += 1
                        return info, parts
                    continue
                if info is None or message.log_time != info_time:
                    raise FrameError(f"{self.path}: image on {channel.topic} outside its frame")
                parts[topic_part[channel.topic]] = _decode_image(schema, message.data)
                if set(parts) >= set(info["parts"]):
                    self._groups += 1
                    return info, parts
        except FrameError:
            raise
        except Exception as exc:  # noqa: BLE001 - truncated/corrupt file: report once, then end
            raise self._damage(f"{type(exc).__name__}: {exc}") from None
        if info is not None:
            raise self._damage(f"it ends inside frame {info['seq']}")
        return None

    def _jobs(self, first: tuple[dict[str, Any], dict[str, bytes]]):
        """Decode jobs in file order; with ``loop`` the file is reopened and seq/time keep growing."""
        group: tuple[dict[str, Any], dict[str, bytes]] | None = first
        first_t = float(first[0]["device_time"])
        pass_, seq_offset, time_offset = 0, 0, 0.0
        last_seq, last_t, period = -1, first_t, 0.1
        while True:
            if group is None:
                if not self.loop or last_seq < 0:
                    return
                pass_ += 1
                seq_offset += last_seq + 1
                time_offset += last_t - first_t + period  # one frame period between passes
                self._open_iter()
                group = self._next_group()
                if group is None:
                    return
            info, parts = group
            t = float(info["device_time"])
            if last_seq >= 0 and t > last_t:
                period = t - last_t
            last_seq, last_t = int(info["seq"]), t
            yield partial(self._decode, info, parts, seq_offset, time_offset, pass_)
            group = self._next_group()

    def _decode(self, info: dict[str, Any], parts: dict[str, bytes], seq_offset: int,
                time_offset: float, pass_: int) -> Frame:
        seq = int(info["seq"])
        images = {}
        for part, data in parts.items():
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise FrameError(f"{self.path}: frame {seq} has an undecodable {part} image")
            images[part] = img
        if "left" not in images or "right" not in images:
            raise FrameError(f"{self.path}: frame {seq} lacks left or right")
        if self.calibration is not None and images["left"].shape[1::-1] != self.calibration.size:
            raise FrameError(f"{self.path}: frame {seq} is {images['left'].shape[1]}x"
                             f"{images['left'].shape[0]}, calibration {self.calibration.size}")
        disp = images.get("disparity")
        gyro = None if "gyro" not in info else \
            np.asarray(info["gyro"], np.float64).reshape(-1, 4) + [time_offset, 0.0, 0.0, 0.0]
        calib = self.calibration
        if calib is not None and calib.maps is not None:
            # raw frames recorded with calib=none, rectified now with the calibration given
            images["left"], images["right"] = apply_maps(calib, images["left"], images["right"])
            if "color" in images:
                images["color"] = cv2.remap(images["color"], calib.maps[0], calib.maps[1], cv2.INTER_LINEAR)
        return Frame(
            left=images["left"], right=images["right"], seq=seq + seq_offset,
            device_time=float(info["device_time"]) + time_offset, host_time=now(),
            color=images.get("color"), disparity=None if disp is None else disp.view(np.int16),
            meta={**info.get("meta", {}), "recorded_host_time": info["host_time"], "loop": pass_},
            gyro=gyro,
        )

    @property
    def camera_info(self) -> CameraInfo:
        return self._info

    def _read_internal(self, timeout: float | None) -> Frame | None:
        if self._pending is None:
            self._pending = self._prefetch.get(timeout)
            if self._pending is None:
                return None
        if self.rate > 0:
            wall = time.monotonic()
            t = self._pending.device_time
            if self._t0 is None:
                self._t0 = (wall, t)
            wait = self._t0[0] + (t - self._t0[1]) / self.rate - wall
            if wait > 0:
                if timeout is not None and wait > timeout:
                    time.sleep(max(timeout, 0.0))
                    return None  # not due yet: delivered by a later read
                time.sleep(wait)
        frame, self._pending = self._pending, None
        return replace(frame, host_time=now())

    def _close_internal(self) -> None:
        self._prefetch.close()
        if self._file is not None:
            self._file.close()
            self._file = None
