"""``stereotrav analyze --camera URL --live``: perception on every frame of a camera, shown in the
live view and on the status page, without a base (no link: the page has no STOP to send)."""

from __future__ import annotations

import argparse
import sys
import time


def analyze_live(args: argparse.Namespace) -> int:
    from models.runtime import TraversabilityClassifier
    from perception.camera import open_camera
    from perception.camera.base import EndOfStream
    from perception.errors import FrameError
    from perception.terrain import DEFAULT_SPEC

    from ..loop import StepRecord
    from ..pipeline import PerceptionPipeline
    from ..config import shipped_model_path
    from . import LiveOptions, LiveView

    opts = LiveOptions(port=args.live_port, host=args.live_host or "127.0.0.1",
                       web_port=args.web_port)
    frames = 0
    # a typed error (a port in use, a camera that will not open) ends in robot.cli.main
    view = LiveView(opts)
    try:
        with open_camera(args.camera) as cam:
            calib = cam.camera_info.calibration
            classifier = TraversabilityClassifier.load(shipped_model_path(), expected_spec=DEFAULT_SPEC)
            pipeline = PerceptionPipeline(calib, classifier, DEFAULT_SPEC)
            view.attach(type("NoLoop", (), {"records": [], "link": None})(), camera=cam,
                        calibration=calib)
            print(f"live: Foxglove WebSocket ws://{opts.host}:{view.port}"
                  + (f", status page http://{opts.host}:{view.web.port}/" if view.web else ""),
                  flush=True)
            t0 = time.monotonic()
            while args.live_frames is None or frames < args.live_frames:
                try:
                    frame = cam.read(timeout=args.camera_timeout)
                except EndOfStream:
                    break
                except FrameError as exc:
                    print(f"frame error: {exc}", file=sys.stderr)
                    continue
                if frame is None:
                    continue
                out = pipeline.process(frame, fuse=True)
                go = bool(out.traversable)
                rec = StepRecord(t=time.monotonic() - t0, seq=frame.seq, healthy=True,
                                 traversable=go, ground=out.ground_found, decision=out.decision,
                                 command="go" if go else "stop", v=0.0, w=0.0, mode="analyze",
                                 reason="clear" if go else "not traversable", odom=None,
                                 timings_ms=out.timings_ms)
                view.on_step(rec, out)
                frames += 1
    except KeyboardInterrupt:
        pass
    finally:
        view.close()
    print(f"analyze --live: {frames} frames")
    return 0
