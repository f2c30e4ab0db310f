"""``replay://PATH``: stereo pairs from a folder or an MCAP recording, as a camera.

Folder layouts recognised (first match wins):

==========================  ===================================================================
sim data set (contract 1)   ``scenes/<id>_left.png``, ``_right.png``, ``_color.png`` + ``calibration.json``
                            (``labels.csv`` rows go to ``frame.meta["labels"]``)
KITTI grey                  ``image_0/`` + ``image_1/`` (+ ``calib.txt``, ``times.txt``)
KITTI colour                ``image_2/`` + ``image_3/`` (``?pair=color``, or when no grey pair)
two folders                 ``left/`` + ``right/`` (files matched by name)
name pairs                  ``NAME_left.png`` + ``NAME_right.png`` (+ ``NAME_color.png``)
==========================  ===================================================================

The calibration is found beside the images (``calibration.json``, ``stereodemo_calibration.json``,
``calib.txt``, ``calib_cam_to_cam.txt``, ``calibration.yaml``/``stereo.yaml``, or ROS
``left.yaml`` + ``right.yaml``) or given with ``?calib=PATH[,PATH]``; when it carries rectification
maps (raw images) the pairs are rectified on the way out; ``?calib=none`` ignores any calibration
file and delivers the images as they are (``calibration`` None), e.g. for calibrating. A ``.mcap`` path replays a recording
made by ``stereotrav record`` bit-exactly (:mod:`perception.camera.mcap_io`).

Options: ``rate=`` (0 = as fast as possible, the default; 1 = real time by the recorded
timestamps, or ``fps=`` for folders without them), ``loop=1`` (start over at the end, sequence
numbers keep counting), ``start=`` (index or frame name), ``prefetch=`` (frames decoded ahead on
two worker threads, default 4; 0 decodes on the reader's thread). A missing, unreadable or mismatched
pair raises :class:`~perception.errors.FrameError` for that frame only; the next read moves on and
the gap shows in the sequence numbers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from urllib.parse import SplitResult

import cv2
import numpy as np

from ..calibration import StereoCalibration
from ..calibration_io import apply_maps, load_calibration
from ..errors import CalibrationError, CameraError, CameraNotFound, FrameError
from .base import (
    CameraInfo,
    CameraURLError,
    EndOfStream,
    Frame,
    Prefetcher,
    StereoSource,
    UrlOptions,
    now,
    url_path,
    url_string,
)

__all__ = ["FolderReplay", "ReplayItem", "open_replay", "scan_folder"]

FORM = "replay://PATH[?rate=0&loop=0&start=0&fps=10&pair=grey|color&calib=FILE[,FILE]|none&prefetch=4]"
IMAGE_EXTS = (".png", ".pgm", ".ppm", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
CALIB_NAMES = (
    "calibration.json", "stereodemo_calibration.json", "calib.txt", "calib_cam_to_cam.txt",
    "calibration.yaml", "calibration.yml", "stereo.yaml", "stereo.yml", "calib.yaml",
)


@dataclass(frozen=True)
class ReplayItem:
    """One pair in a folder: paths (None when missing) and the recorded time if known."""

    name: str
    left: Path | None
    right: Path | None
    color: Path | None = None
    time: float | None = None
    ground_truth: Path | None = None


def _images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTS and p.is_file())


def _by_suffix(folder: Path, sides: tuple[str, ...]) -> dict[str, dict[str, Path]]:
    found: dict[str, dict[str, Path]] = {}
    for p in _images(folder):
        for side in sides:
            if p.stem.endswith("_" + side):
                found.setdefault(p.stem[: -len(side) - 1], {})[side] = p
    return found


def _pairs_by_name(folder: Path) -> list[ReplayItem]:
    found = _by_suffix(folder, ("left", "right", "color", "disp"))
    return [
        ReplayItem(name, d.get("left"), d.get("right"), d.get("color"), ground_truth=d.get("disp"))
        for name, d in sorted(found.items()) if "left" in d or "right" in d
    ]


def _pairs_two_folders(left_dir: Path, right_dir: Path, times: list[float] | None) -> list[ReplayItem]:
    lefts = {p.stem: p for p in _images(left_dir)}
    rights = {p.stem: p for p in _images(right_dir)}
    if not set(lefts) & set(rights) and len(lefts) == len(rights):
        # left_0001.png / right_0001.png: pair by the name with the side word removed
        def key(stem: str) -> str:
            return stem.replace("left", "").replace("right", "").replace("Left", "").replace("Right", "")
        lefts = {key(k): v for k, v in lefts.items()}
        rights = {key(k): v for k, v in rights.items()}
    names = sorted(set(lefts) | set(rights))
    if times is not None and len(times) != len(names):
        times = None  # a times.txt for another sequence length is not trusted
    return [
        ReplayItem(n, lefts.get(n), rights.get(n), time=times[i] if times else None)
        for i, n in enumerate(names)
    ]


def _read_times(path: Path) -> list[float] | None:
    if not path.is_file():
        return None
    try:
        return [float(line.split()[0]) for line in path.read_text().splitlines() if line.strip()]
    except (ValueError, OSError):
        return None


def _read_labels(path: Path) -> dict[str, dict[str, str]]:
    """``labels.csv`` of a data set (contract 1) as scene_id -> row; empty when absent/unreadable."""
    import csv

    try:
        with open(path, newline="") as fh:
            return {row["scene_id"]: dict(row) for row in csv.DictReader(fh) if row.get("scene_id")}
    except (OSError, KeyError, csv.Error):
        return {}


def _find_calibration(folder: Path) -> list[Path] | None:
    for name in CALIB_NAMES:
        if (folder / name).is_file():
            return [folder / name]
    if (folder / "left.yaml").is_file() and (folder / "right.yaml").is_file():
        return [folder / "left.yaml", folder / "right.yaml"]
    return None


def scan_folder(folder: Path, pair: str | None = None) -> tuple[str, list[ReplayItem], list[Path] | None, str | None]:
    """Recognise a folder's layout.

    Returns
    -------
    (layout name, items in replay order, calibration file(s) or None, KITTI pair or None)
    """
    if (folder / "scenes").is_dir():
        items = _pairs_by_name(folder / "scenes")
        if items:
            return "stereotrav-sim", items, _find_calibration(folder), None
    times = _read_times(folder / "times.txt")
    grey = (folder / "image_0").is_dir() and (folder / "image_1").is_dir()
    colour = (folder / "image_2").is_dir() and (folder / "image_3").is_dir()
    if pair not in (None, "grey", "gray", "color", "colour"):
        raise CameraURLError(f"pair must be grey or color, got {pair!r}; expected {FORM}")
    want_colour = pair in ("color", "colour") or (pair is None and colour and not grey)
    if want_colour and colour:
        items = _pairs_two_folders(folder / "image_2", folder / "image_3", times)
        items = [ReplayItem(i.name, i.left, i.right, i.left, i.time) for i in items]
        return "kitti-color", items, _find_calibration(folder), "color"
    if grey and not want_colour:
        return "kitti-grey", _pairs_two_folders(folder / "image_0", folder / "image_1", times), \
            _find_calibration(folder), "grey"
    if pair is not None and (grey or colour):
        raise CameraNotFound(f"{folder} has no KITTI {pair} pair (image_0/1 grey, image_2/3 colour)")
    if (folder / "left").is_dir() and (folder / "right").is_dir():
        return "left-right", _pairs_two_folders(folder / "left", folder / "right", times), \
            _find_calibration(folder), None
    items = _pairs_by_name(folder)
    if items:
        return "name-pairs", items, _find_calibration(folder), None
    raise CameraNotFound(
        f"no stereo pairs in {folder}: expected NAME_left.png/NAME_right.png, left/ + right/, "
        "KITTI image_0/ + image_1/ (or image_2/ + image_3/), or a sim data set with scenes/"
    )


def _read(path: Path | None, what: str, name: str) -> np.ndarray:
    if path is None:
        raise FrameError(f"frame {name!r}: {what} image missing")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        if not path.exists():
            raise FrameError(f"frame {name!r}: {what} image disappeared: {path}")
        raise FrameError(f"frame {name!r}: cannot decode {what} image {path}")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise FrameError(f"frame {name!r}: {what} image {path} has unsupported type {img.dtype}")
    return img


def _grey(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        return img
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


class FolderReplay(StereoSource):
    """Pairs from a folder in one of the recognised layouts (see the module docstring)."""

    def __init__(
        self,
        folder: Path,
        *,
        rate: float = 0.0,
        loop: bool = False,
        start: int | str = 0,
        fps: float = 10.0,
        pair: str | None = None,
        calibration: StereoCalibration | None = None,
        calib_paths: list[Path] | None = None,
        prefetch: int = 4,
        url: str = "",
    ) -> None:
        super().__init__()
        if not folder.is_dir():
            raise CameraNotFound(f"replay folder not found: {folder}; expected {FORM}")
        self.folder = folder
        self.layout, self.items, found_calib, kitti_pair = scan_folder(folder, pair)
        self._labels = _read_labels(folder / "labels.csv") if self.layout == "stereotrav-sim" else {}
        self.rate, self.loop, self.fps = rate, loop, fps
        self._url = url or f"replay://{folder}"
        self._start = self._resolve_start(start)
        self._pending: Frame | None = None
        self._t0_wall: float | None = None
        self._t0_rec: float | None = None
        # calib_paths == [] means "none": raw frames, even if a calibration file lies beside them
        paths = found_calib if calib_paths is None else calib_paths
        first = self._first_complete()
        size = (int(first.shape[1]), int(first.shape[0]))
        if calibration is None and paths:
            # the first image's size fills in formats that lack one (KITTI) and is checked
            # against the others, so a mismatch fails here rather than frame by frame
            calibration = load_calibration(
                paths if len(paths) > 1 else paths[0], image_size=size, pair=kitti_pair
            )
        if calibration is not None:
            calibration.check_image_size(*size)  # CalibrationError names both sizes
        self.calibration = calibration
        self._prefetch = Prefetcher(self._jobs(), depth=prefetch, workers=2, end=self._end)
        self._info = CameraInfo(
            url=self._url, backend="replay", calibration=calibration,
            fps=None if rate == 0 else fps * rate,
            has_color=any(i.color is not None for i in self.items),
            extra={"layout": self.layout, "frames": len(self.items), "folder": str(folder),
                   "calibration_files": [str(p) for p in paths or []],
                   "incomplete": [i.name for i in self.items if i.left is None or i.right is None]},
        )

    def _resolve_start(self, start: int | str) -> int:
        if isinstance(start, int) or str(start).lstrip("-").isdigit():
            idx = int(start)
            if not 0 <= idx < len(self.items):
                raise CameraURLError(f"start={idx} is outside 0..{len(self.items) - 1}; expected {FORM}")
            return idx
        for i, item in enumerate(self.items):
            if item.name == start:
                return i
        raise CameraURLError(f"start={start!r}: no frame of that name in {self.folder}")

    def _first_complete(self) -> np.ndarray:
        for item in self.items[self._start:] + self.items[: self._start]:
            if item.left is not None and item.right is not None:
                img = cv2.imread(str(item.left), cv2.IMREAD_UNCHANGED)
                if img is not None:
                    return img
        raise CameraError(f"{self.folder}: no readable complete pair among {len(self.items)} frames")

    @property
    def camera_info(self) -> CameraInfo:
        return self._info

    def _recorded_time(self, index: int) -> float:
        t = self.items[index].time
        return float(t) if t is not None else index / self.fps

    def _pace(self, rec_time: float, timeout: float | None) -> bool:
        """Sleep until ``rec_time`` is due; False if that is beyond ``timeout``."""
        if self.rate <= 0:
            return True
        wall = time.monotonic()
        if self._t0_wall is None:
            self._t0_wall, self._t0_rec = wall, rec_time
            return True
        due = self._t0_wall + (rec_time - self._t0_rec) / self.rate
        wait = due - wall
        if wait > 0:
            if timeout is not None and wait > timeout:
                time.sleep(max(timeout, 0.0))
                return False
            time.sleep(wait)
        return True

    def _jobs(self):
        n = len(self.items)
        index, pass_ = self._start, 0
        while True:
            if index >= n:
                if not self.loop:
                    return
                index, pass_ = 0, pass_ + 1
            yield partial(self._load, index, pass_)
            index += 1

    def _read_internal(self, timeout: float | None) -> Frame | None:
        if self._pending is None:
            self._pending = self._prefetch.get(timeout)
            if self._pending is None:
                return None
        if not self._pace(self._pending.device_time, timeout):
            return None
        frame, self._pending = self._pending, None
        return replace(frame, host_time=now())

    def _end(self) -> EndOfStream:
        return EndOfStream(f"end of replay {self.folder} after {self.frames_read} frames")

    def _close_internal(self) -> None:
        self._prefetch.close()

    def _load(self, idx: int, pass_: int) -> Frame:
        """Decode pair ``idx`` of loop ``pass_`` (runs on a prefetch worker)."""
        n = len(self.items)
        item = self.items[idx]
        # recorded time keeps growing across loops so pacing and device_time stay monotonic
        span = self._recorded_time(n - 1) - self._recorded_time(0) + 1.0 / self.fps
        rec_time = self._recorded_time(idx) + pass_ * span
        seq = pass_ * n + idx
        left_raw = _read(item.left, "left", item.name)
        right_raw = _read(item.right, "right", item.name)
        if left_raw.shape[:2] != right_raw.shape[:2]:
            raise FrameError(
                f"frame {item.name!r}: left is {left_raw.shape[1]}x{left_raw.shape[0]} but right is "
                f"{right_raw.shape[1]}x{right_raw.shape[0]}"
            )
        calib = self.calibration
        if calib is not None and (left_raw.shape[1], left_raw.shape[0]) != calib.size:
            raise FrameError(
                f"frame {item.name!r} is {left_raw.shape[1]}x{left_raw.shape[0]}, calibration is "
                f"{calib.width}x{calib.height}"
            )
        color = None
        if item.color is not None:
            c = _read(item.color, "color", item.name)
            color = c if c.ndim == 3 else None
        elif left_raw.ndim == 3:
            color = np.ascontiguousarray(left_raw[:, :, :3])
        left, right = _grey(left_raw), _grey(right_raw)
        if calib is not None and calib.maps is not None:
            left, right = apply_maps(calib, left, right)
            if color is not None:
                color = cv2.remap(color, calib.maps[0], calib.maps[1], cv2.INTER_LINEAR)
        meta = {"name": item.name, "index": idx, "loop": pass_}
        if item.ground_truth is not None:
            meta["ground_truth_disparity"] = str(item.ground_truth)
        if item.name in self._labels:
            meta["labels"] = self._labels[item.name]
        return Frame(left=left, right=right, seq=seq, device_time=rec_time, host_time=now(),
                     color=color, meta=meta)


def open_replay(parts: SplitResult) -> StereoSource:
    """Factory for ``replay://`` (see the module docstring for paths and options)."""
    path_s = url_path(parts)
    if not path_s:
        raise CameraURLError(f"replay URL {url_string(parts)!r} has no path; expected {FORM}")
    opts = UrlOptions(parts, ("rate", "loop", "start", "fps", "pair", "calib", "prefetch"), FORM)
    prefetch = opts.int("prefetch", 4, minimum=0)
    rate = opts.float("rate", 0.0, minimum=0.0)
    loop = opts.bool("loop", False)
    start = opts.str("start", "0")
    fps = opts.float("fps", 10.0, minimum=1e-3)
    calib_arg = opts.str("calib")
    path = Path(path_s).expanduser()
    calibration = None
    calib_paths = None
    if calib_arg and calib_arg.lower() == "none":
        calib_paths = []
    elif calib_arg:
        calib_paths = [Path(p).expanduser() for p in calib_arg.split(",")]
        missing = [p for p in calib_paths if not p.is_file()]
        if missing:
            raise CalibrationError(f"calibration file not found: {missing[0]}")
    if path.suffix.lower() == ".mcap":
        from .mcap_io import McapReplay

        if not path.is_file():
            raise CameraNotFound(f"recording not found: {path}; expected {FORM}")
        if calib_paths:
            calibration = load_calibration(calib_paths if len(calib_paths) > 1 else calib_paths[0])
        if not start.isdigit():
            raise CameraURLError(f"start= of a recording must be a frame index, got {start!r}")
        return McapReplay(path, rate=rate, loop=loop, start=int(start), calibration=calibration,
                          use_stored_calibration=calib_paths is None, prefetch=prefetch,
                          url=url_string(parts))
    if not path.exists():
        raise CameraNotFound(f"replay path not found: {path}; expected {FORM}")
    return FolderReplay(
        path, rate=rate, loop=loop, start=start, fps=fps, pair=opts.str("pair"),
        calib_paths=calib_paths, prefetch=prefetch, url=url_string(parts),
    )
