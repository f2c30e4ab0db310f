"""Record stereo frames to MCAP and replay them bit-exactly (``replay://FILE.mcap``).

Layout of a recording (Foxglove opens it as is):

- ``/stereo/left/image``, ``/stereo/right/image``, ``/stereo/color/image``: ``foxglove.CompressedImage``
  (protobuf) holding lossless PNG (8-bit grey, or BGR for colour);
- ``/stereo/disparity``: the device disparity, ``foxglove.CompressedImage`` with a 16-bit PNG of the
  int16 fixed-point map reinterpreted as uint16 (channel metadata ``encoding=int16-dpp16``), so it
  round-trips exactly (Foxglove shows it, with wrapped negative values);
- ``/stereo/left/calibration``, ``/stereo/right/calibration``: ``foxglove.CameraCalibration`` of the
  rectified pair (right ``P`` carries ``-f * baseline``), written with the first frame;
- ``/stereo/frame``: JSON ``{seq, device_time, host_time, parts, meta}`` opening each frame;
- metadata ``stereotrav``: format version, camera URL, our calibration JSON.

All messages of one frame carry the frame's ``seq`` in the MCAP ``sequence`` field and are written
consecutively, so the reader groups them in file order. Images are stored as delivered (rectified,
so the stored calibration has no maps); a recording of raw frames (``calib=none``) is rectified
on replay with ``replay://FILE.mcap?calib=stereo.yaml``. The protobuf schemas are built at run time from descriptors (no generated
code, no extra package beyond ``protobuf``, which ``onnx`` already needs).
"""

from __future__ import annotations

import json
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

__all__ = ["FORMAT_VERSION", "McapRecorder", "McapReplay", "record"]

FORMAT_VERSION = "1"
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
        "host_time": {"type": "number"}, "parts": {"type": "array", "items": {"type": "string"}},
        "meta": {"type": "object"},
    },
}


def _need_mcap() -> None:
    try:
        import google.protobuf  # noqa: F401
        import mcap  # noqa: F401
    except ImportError as exc:
        raise CameraError(
            f"MCAP recording needs the 'mcap' and 'protobuf' packages (pip install 'stereotrav[tools]'): {exc}"
        ) from None


@lru_cache(maxsize=1)
def _schemas() -> tuple[bytes, type, type]:
    """(FileDescriptorSet bytes, CompressedImage class, CameraCalibration class)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2

    F = descriptor_pb2.FieldDescriptorProto
    ts = descriptor_pb2.FileDescriptorProto()
    timestamp_pb2.DESCRIPTOR.CopyToProto(ts)

    def file(name: str, msg_name: str, fields: list[tuple[str, int, int, int]]) -> Any:
        fdp = descriptor_pb2.FileDescriptorProto(
            name=f"foxglove/{name}.proto", package="foxglove", syntax="proto3",
            dependency=["google/protobuf/timestamp.proto"],
        )
        m = fdp.message_type.add(name=msg_name)
        for fname, number, ftype, label in fields:
            f = m.field.add(name=fname, number=number, type=ftype, label=label)
            if ftype == F.TYPE_MESSAGE:
                f.type_name = ".google.protobuf.Timestamp"
        return fdp

    opt, rep = F.LABEL_OPTIONAL, F.LABEL_REPEATED
    img = file("CompressedImage", "CompressedImage", [
        ("timestamp", 1, F.TYPE_MESSAGE, opt), ("frame_id", 4, F.TYPE_STRING, opt),
        ("data", 2, F.TYPE_BYTES, opt), ("format", 3, F.TYPE_STRING, opt),
    ])
    cal = file("CameraCalibration", "CameraCalibration", [
        ("timestamp", 1, F.TYPE_MESSAGE, opt), ("frame_id", 9, F.TYPE_STRING, opt),
        ("width", 2, F.TYPE_FIXED32, opt), ("height", 3, F.TYPE_FIXED32, opt),
        ("distortion_model", 4, F.TYPE_STRING, opt), ("D", 5, F.TYPE_DOUBLE, rep),
        ("K", 6, F.TYPE_DOUBLE, rep), ("R", 7, F.TYPE_DOUBLE, rep), ("P", 8, F.TYPE_DOUBLE, rep),
    ])
    pool = descriptor_pool.DescriptorPool()
    for fdp in (ts, img, cal):
        pool.Add(fdp)
    img_cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.CompressedImage"))
    cal_cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.CameraCalibration"))
    fds_img = descriptor_pb2.FileDescriptorSet(file=[ts, img]).SerializeToString()
    fds_cal = descriptor_pb2.FileDescriptorSet(file=[ts, cal]).SerializeToString()
    return (fds_img, fds_cal), img_cls, cal_cls  # type: ignore[return-value]


def _stamp(msg: Any, t: float) -> None:
    sec = int(np.floor(t))
    msg.timestamp.seconds = sec
    msg.timestamp.nanos = min(round((t - sec) * 1e9), 999_999_999)


def _json_safe(meta: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in meta.items():
        try:
            json.dumps(v)
            out[str(k)] = v
        except (TypeError, ValueError):
            out[str(k)] = repr(v)
    return out


class McapRecorder:
    """Write frames to an MCAP file; use as a context manager or call :meth:`close`.

    Parameters
    ----------
    path : output ``.mcap`` file (its folder is created)
    calibration : rectified calibration of the frames, stored as metadata and CameraCalibration
    camera_url : where the frames came from (metadata only)
    png_level : PNG compression 0-9; 1 keeps recording cheap at camera rate (still lossless)
    chunk_size : bytes per MCAP chunk; a recording cut short keeps its complete chunks
    """

    def __init__(
        self, path: str | Path, calibration: StereoCalibration | None, *, camera_url: str = "",
        png_level: int = 1, chunk_size: int = 1 << 20,
    ) -> None:
        _need_mcap()
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.calibration = calibration
        # Huffman-only deflate: lossless, smaller and quicker to write than the default strategy
        # on camera images (measured here: 119 KB vs 139 KB, 13 vs 18 ms per 640x400 view)
        self._png = [cv2.IMWRITE_PNG_COMPRESSION, int(png_level),
                     cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
        from concurrent.futures import ThreadPoolExecutor

        # the views are encoded concurrently (imencode releases the GIL)
        self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="mcap-encode")
        self._file: BinaryIO | None = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        # PNG payloads do not compress further; small chunks keep most of a killed recording
        self._writer = Writer(self._file, compression=CompressionType.NONE, chunk_size=chunk_size)
        self._writer.start(profile="", library="stereotrav")
        (fds_img, fds_cal), self._img_cls, self._cal_cls = _schemas()
        img_schema = self._writer.register_schema("foxglove.CompressedImage", "protobuf", fds_img)
        cal_schema = self._writer.register_schema("foxglove.CameraCalibration", "protobuf", fds_cal)
        frame_schema = self._writer.register_schema(
            "stereotrav.FrameInfo", "jsonschema", json.dumps(_FRAME_SCHEMA).encode()
        )
        self._ch = {
            part: self._writer.register_channel(
                topic, "protobuf", img_schema,
                metadata={"encoding": "int16-dpp16"} if part == "disparity" else {},
            )
            for part, topic in TOPICS.items()
        }
        self._frame_ch = self._writer.register_channel(FRAME_TOPIC, "json", frame_schema)
        self._cal_ch = [self._writer.register_channel(t, "protobuf", cal_schema) for t in CALIB_TOPICS]
        self._writer.add_metadata("stereotrav", {
            "format_version": FORMAT_VERSION,
            "camera_url": camera_url,
            "calibration": json.dumps(calibration.to_dict()) if calibration else "",
            "calibration_source": calibration.source if calibration else "",
        })
        self.frames_written = 0

    def _encode(self, img: np.ndarray, what: str) -> bytes:
        ok, buf = cv2.imencode(".png", img, self._png)
        if not ok:
            raise FrameError(f"cannot PNG-encode the {what} image ({img.dtype}, {img.shape})")
        return buf.tobytes()

    def _calibration_messages(self, log_time: int, device_time: float, seq: int) -> None:
        c = self.calibration
        if c is None:
            return
        for i, (ch, frame_id) in enumerate(zip(self._cal_ch, ("left", "right"), strict=True)):
            m = self._cal_cls()
            _stamp(m, device_time)
            m.frame_id = frame_id
            m.width, m.height = c.width, c.height
            m.distortion_model = "plumb_bob"
            m.D.extend([0.0] * 5)
            cx = c.cx + (c.doffs if i else 0.0)
            m.K.extend([c.f, 0, cx, 0, c.f, c.cy, 0, 0, 1])
            m.R.extend([1, 0, 0, 0, 1, 0, 0, 0, 1])
            m.P.extend([c.f, 0, cx, -c.f * c.baseline if i else 0.0, 0, c.f, c.cy, 0, 0, 0, 1, 0])
            self._writer.add_message(ch, log_time, m.SerializeToString(), log_time, sequence=seq)

    def write(self, frame: Frame) -> None:
        """Append one frame (left, right, and colour/disparity when present)."""
        if self._file is None:
            raise CameraError(f"recorder {self.path} is closed")
        parts = {"left": frame.left, "right": frame.right}
        if frame.color is not None:
            parts["color"] = frame.color
        if frame.disparity is not None:
            if frame.disparity.dtype != np.int16:
                raise FrameError(f"device disparity must be int16, got {frame.disparity.dtype}")
            parts["disparity"] = frame.disparity.view(np.uint16)
        log_time = time.time_ns()
        seq = int(frame.seq) & 0xFFFFFFFF
        if self.frames_written == 0:
            self._calibration_messages(log_time, frame.device_time, seq)
        info = {"seq": int(frame.seq), "device_time": float(frame.device_time),
                "host_time": float(frame.host_time), "parts": list(parts), "meta": _json_safe(frame.meta)}
        futures = {part: self._pool.submit(self._encode, img, part) for part, img in parts.items()}
        encoded = {part: fut.result() for part, fut in futures.items()}
        self._writer.add_message(self._frame_ch, log_time, json.dumps(info).encode(), log_time, sequence=seq)
        for part, data in encoded.items():
            m = self._img_cls()
            _stamp(m, frame.device_time)
            m.frame_id = part
            m.format = "png"
            m.data = data
            self._writer.add_message(self._ch[part], log_time, m.SerializeToString(), log_time, sequence=seq)
        self.frames_written += 1

    def close(self) -> None:
        if self._file is None:
            return
        self._pool.shutdown(wait=True)
        try:
            self._writer.finish()
        finally:
            self._file.close()
            self._file = None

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
    with McapRecorder(path, info.calibration, camera_url=info.url) as rec:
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
    then the stream ends.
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
        _, self._img_cls, _ = _schemas()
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
            extra={"recorded_from": meta.get("camera_url", ""), "format_version": meta.get("format_version")},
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

    def _next_group(self) -> tuple[dict[str, Any], dict[str, bytes]] | None:
        """(frame info, part -> PNG bytes) of the next frame, None at the end."""
        info = None
        parts: dict[str, bytes] = {}
        topic_part = {t: p for p, t in TOPICS.items()}
        try:
            for _schema, channel, message in self._it:
                if channel.topic == FRAME_TOPIC:
                    if info is not None:
                        raise FrameError(f"{self.path}: frame {info['seq']} lacks {set(info['parts']) - set(parts)}")
                    info = json.loads(message.data)
                    if not info["parts"]:
                        return info, parts
                    continue
                if info is None or message.sequence != (int(info["seq"]) & 0xFFFFFFFF):
                    raise FrameError(f"{self.path}: image on {channel.topic} outside its frame")
                m = self._img_cls()
                m.ParseFromString(message.data)
                parts[topic_part[channel.topic]] = m.data
                if set(parts) >= set(info["parts"]):
                    return info, parts
        except FrameError:
            raise
        except Exception as exc:  # noqa: BLE001 - truncated/corrupt file: report once, then end
            self._it = iter(())
            raise FrameError(
                f"{self.path}: recording damaged after {self.frames_read} frames: {type(exc).__name__} {exc}"
            ) from None
        if info is not None:
            raise FrameError(f"{self.path}: recording ends inside frame {info['seq']}")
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
