"""Camera subcommands: ``stereotrav record``, ``stereotrav camera``, ``stereotrav calibrate``.

Also :func:`add_camera_arguments`, the ``--camera URL`` option (falling back to
``$STEREOTRAV_CAMERA``) of ``record`` and ``camera``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from ..camera.base import EndOfStream
from ..errors import FrameError, InputError, PerceptionError

ENV_CAMERA = "STEREOTRAV_CAMERA"
CAMERA_HELP = (
    "camera URL: oak://[ID][?resolution=400p&disparity=device], "
    "v4l2:///dev/video0?layout=sbs&calib=stereo.yaml, replay://FOLDER_OR_FILE.mcap[?rate=1&loop=1], "
    "sim://  (default: $" + ENV_CAMERA + ")"
)


def add_camera_arguments(parser: argparse.ArgumentParser, *, required: bool = True) -> None:
    """Add ``--camera URL`` (falling back to ``$STEREOTRAV_CAMERA``) and ``--camera-timeout``."""
    default = os.environ.get(ENV_CAMERA)
    parser.add_argument("--camera", default=default, required=required and default is None,
                        metavar="URL", help=CAMERA_HELP)
    parser.add_argument("--camera-timeout", type=float, default=2.0, metavar="S",
                        help="seconds to wait for a frame before counting a timeout (default 2)")


def _cmd_record(args: argparse.Namespace) -> int:
    from ..camera import open_camera
    from ..camera.mcap_io import record

    t0 = time.monotonic()
    if args.frames is not None and args.frames < 1:
        raise InputError(f"--frames must be >= 1, got {args.frames}")
    with open_camera(args.camera) as cam:
        n = record(cam, args.out, frames=args.frames, duration_s=args.duration,
                   timeout=args.camera_timeout)
        stats = cam.stats()
        damaged = getattr(cam, "damaged", None)
    dt = time.monotonic() - t0
    size = Path(args.out).stat().st_size
    print(f"wrote {args.out}: {n} frames in {dt:.1f} s ({size / 1e6:.1f} MB); "
          f"dropped {stats['frames_dropped']}, unusable {stats['frame_errors']}")
    rc = 0
    if damaged:
        print(f"stereotrav record: warning: {damaged}", file=sys.stderr)
        rc = 1
    if args.frames is not None and n < args.frames:
        print(f"stereotrav record: only {n} of the {args.frames} frames asked for: the camera "
              f"{args.camera} ended after {n}", file=sys.stderr)
        rc = 1
    return rc


def _save_frame(folder: Path, frame, calibration) -> None:
    """Write one frame as ``<seq>_left.png``/``_right.png`` (+ ``_color.png``, ``_disp.png``)."""
    import json

    import cv2

    from .. import disparity as fmt

    folder.mkdir(parents=True, exist_ok=True)
    stem = folder / f"{frame.seq:06d}"
    cv2.imwrite(f"{stem}_left.png", frame.left)
    cv2.imwrite(f"{stem}_right.png", frame.right)
    if frame.color is not None:
        cv2.imwrite(f"{stem}_color.png", frame.color)
    if frame.disparity is not None:  # device disparity, KITTI uint16 like the sim data sets
        cv2.imwrite(f"{stem}_disp.png", fmt.to_kitti_png16(frame.disparity))
    if calibration is not None:  # frames are rectified: the map-less geometry describes them
        (folder / "calibration.json").write_text(json.dumps(calibration.to_dict(), indent=1))


def _cmd_camera(args: argparse.Namespace) -> int:
    """Open a camera, print what it says about itself, read a few frames and report health."""
    from ..camera import open_camera

    with open_camera(args.camera) as cam:
        info = cam.camera_info
        print(f"backend     {info.backend}")
        print(f"url         {info.url}")
        print(f"calibration {info.calibration}")
        for k, v in info.extra.items():
            print(f"{k:<11} {v}")
        t0 = time.monotonic()
        got = 0
        while got < args.frames:
            try:
                frame = cam.read(timeout=args.camera_timeout)
            except EndOfStream:
                print(f"the camera ended after {got} frames")
                break
            except PerceptionError as exc:
                print(f"frame error: {exc}")
                if not isinstance(exc, FrameError):
                    break
                continue
            if frame is None:
                print(f"no frame within {args.camera_timeout:g} s")
                continue
            got += 1
            if args.save:
                _save_frame(Path(args.save), frame, info.calibration if got == 1 else None)
            if got == 1:
                print(f"frame       {frame.size[0]}x{frame.size[1]} colour={frame.color is not None} "
                      f"device disparity={frame.disparity is not None}")
        dt = time.monotonic() - t0
        print(f"read {got} frames in {dt:.2f} s ({got / max(dt, 1e-9):.1f} fps); {cam.stats()}")
        damaged = getattr(cam, "damaged", None)
        if args.save:
            print(f"saved {got} pairs to {args.save} (NAME_left.png / NAME_right.png + calibration.json)")
    if damaged:
        print(f"stereotrav camera: warning: {damaged}", file=sys.stderr)
        return 1
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from ..camera import open_camera
    from ..camera.calibrate import calibrate_folder, calibrate_source

    try:
        cols, rows = (int(v) for v in args.board.lower().split("x"))
    except ValueError:
        raise InputError(f"--board must be COLSxROWS inner corners, got {args.board!r}") from None
    if "://" in args.source:
        with open_camera(args.source) as cam:
            result = calibrate_source(cam, (cols, rows), args.square, args.out,
                                      max_pairs=args.max_pairs, max_frames=args.max_frames)
    else:
        result = calibrate_folder(args.source, (cols, rows), args.square, args.out)
    c = result.calibration
    print(f"wrote {args.out}: {result.pairs_used}/{result.pairs_total} pairs, RMS {result.rms:.3f} px; "
          f"rectified f {c.f:.1f} px, baseline {c.baseline * 1000:.1f} mm, {c.width}x{c.height}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="record a camera to an MCAP file (lossless, Foxglove-viewable)")
    add_camera_arguments(p)
    p.add_argument("--out", required=True, metavar="FILE.mcap", help="output recording")
    p.add_argument("--frames", type=int, default=None, metavar="N", help="stop after N frames")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.set_defaults(func=_cmd_record)

    p = sub.add_parser("camera", help="open a camera URL, show its calibration and read a few frames")
    add_camera_arguments(p)
    p.add_argument("--frames", type=int, default=10, metavar="N", help="frames to read (default 10)")
    p.add_argument("--save", metavar="DIR", help="also write the frames as NAME_left/right.png pairs "
                   "with calibration.json (a folder replay://, analyze and training read)")
    p.set_defaults(func=_cmd_camera)

    p = sub.add_parser("calibrate", help="stereo calibration from chessboard pairs, written as OpenCV YAML")
    p.add_argument("source", help="folder of chessboard pairs (NAME_left/right.png, left/ + right/ ...) "
                   "or a camera URL delivering raw frames, e.g. 'v4l2:///dev/video0?calib=none'")
    p.add_argument("--board", default="9x6", help="inner corners COLSxROWS (default 9x6)")
    p.add_argument("--square", type=float, required=True, help="square size in metres")
    p.add_argument("--out", required=True, help="output YAML (read by calib=... and load_calibration)")
    p.add_argument("--max-pairs", type=int, default=40, help="views with the board to use (default 40)")
    p.add_argument("--max-frames", type=int, default=None, help="give up after N frames (live cameras)")
    p.set_defaults(func=_cmd_calibrate)


__all__ = ["ENV_CAMERA", "add_camera_arguments", "register"]
