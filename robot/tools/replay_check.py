"""``stereotrav replay-check run.mcap``: re-run perception and the decision step on a whole-run
recording and check the loop sends exactly the commands it sent on the robot (openpilot's
process replay).

The recording's ``/loop/step`` messages hold, for every loop iteration, what the loop was given
(the clock values it read, each camera read's outcome, each base STATUS) and what it did (the
commands it sent and whether the link took them, and the StepRecord). Here the same
:class:`~robot.loop.RobotLoop`, with a fresh :class:`~robot.pipeline.PerceptionPipeline` and the
recorded model, runs on an injected camera (the recorded frames, bit-exact), link (the
recorded STATUS; commands are captured, the recorded link failures replayed) and clock. Each
step's commands and decision are compared with the recorded ones; the first difference is
printed with its step and frame, and the exit status is 1. ``--set KEY=VALUE`` changes a
perception parameter for the replay (``stop_distance_m=0.8``, ``stereo.certainty_threshold=0.4``)
to see what it would have changed.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import deque
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from firmware_link import protocol as P
from firmware_link.errors import LinkError
from perception.camera.base import EndOfStream
from perception.errors import FrameError

from ..errors import RobotError
from ..recording import END_TOPIC, STEP_TOPIC, status_from_dict


class ReplayError(RobotError):
    """The recording cannot be replayed (not a run recording, model missing, ...)."""


class _Exhausted(Exception):
    """The replayed loop asked for more than the recording holds: a divergence."""


@dataclass
class RunRecording:
    path: Path
    meta: dict[str, Any]
    steps: list[dict[str, Any]]
    end: dict[str, Any] | None
    damaged: str | None = None


def load_run(path: Path) -> RunRecording:
    """The run metadata and loop steps of a recording (up to any damage, which is noted)."""
    from mcap.reader import NonSeekingReader
    from mcap.records import Metadata
    from mcap.stream_reader import StreamReader

    if not path.is_file():
        raise ReplayError(f"recording not found: {path}")
    meta: dict[str, Any] | None = None
    try:
        with open(path, "rb") as fh:
            for rec in StreamReader(fh, emit_chunks=True).records:
                if isinstance(rec, Metadata) and rec.name == "stereotrav.run":
                    meta = {k: (json.loads(v) if k != "format_version" else v)
                            for k, v in rec.metadata.items()}
                    break
    except Exception as exc:  # noqa: BLE001 - mcap raises assorted errors on damaged files
        raise ReplayError(f"{path} is not a readable MCAP recording: {exc}") from None
    if meta is None:
        raise ReplayError(f"{path} is not a whole-run recording (no stereotrav.run metadata; "
                          "record one with 'stereotrav run --record FILE.mcap')")
    steps: list[dict[str, Any]] = []
    end = None
    damaged = None
    size = path.stat().st_size
    with open(path, "rb") as fh:
        try:
            for _s, ch, m in NonSeekingReader(fh).iter_messages(topics=[STEP_TOPIC, END_TOPIC],
                                                                 log_time_order=False):
                d = json.loads(m.data)
                if ch.topic == STEP_TOPIC:
                    steps.append(d)
                else:
                    end = d
        except Exception as exc:  # noqa: BLE001
            damaged = (f"{path}: recording damaged at byte {fh.tell()} of {size} "
                       f"({type(exc).__name__}: {exc}); {len(steps)} loop steps before it")
    if damaged is None and end is None:
        damaged = f"{path}: the recording has no end record (the run was killed?): {len(steps)} loop steps"
    return RunRecording(path, meta, steps, end, damaged)


class _Tapes:
    def __init__(self, steps: list[dict[str, Any]]) -> None:
        self.clock = deque(v for s in steps for v in s["clock"])
        self.wall = deque(v for s in steps for v in s.get("wall", []))
        self.attrs = deque(v for s in steps for v in s.get("attrs", []))
        self.reads = deque(r for s in steps for r in s["reads"])
        self.status = deque(st for s in steps for st in s["status"])
        self.sent_recorded = [c for s in steps for c in s["sent"]]
        self.sent: list[dict[str, Any]] = []


class ReplayClock:
    def __init__(self, tapes: _Tapes, which: str = "clock") -> None:
        self.tape: deque = getattr(tapes, which)
        self.which = which

    def __call__(self) -> float:
        if not self.tape:
            raise _Exhausted(f"the loop read its {self.which} clock more often than recorded")
        return self.tape.popleft()


class ReplayCamera:
    """The recorded frames, delivered where the loop got them (timeouts and errors too)."""

    def __init__(self, tapes: _Tapes, source) -> None:
        self.tapes, self.source = tapes, source
        self.camera_info = source.camera_info

    def read(self, timeout: float | None = None):  # noqa: ARG002 - the recording says
        if not self.tapes.reads:
            raise _Exhausted("the loop read the camera more often than recorded")
        r = self.tapes.reads.popleft()
        if "seq" in r:
            while True:
                try:
                    frame = self.source.read(timeout=None)
                except FrameError as exc:
                    raise ReplayError(str(exc)) from None
                except EndOfStream as exc:
                    raise ReplayError(f"frame {r['seq']} is missing from the recording: {exc}") from None
                if frame is None:
                    continue
                if frame.seq == r["seq"]:
                    return frame
                if frame.seq > r["seq"]:
                    raise ReplayError(f"frame {r['seq']} is missing from the recording")
        if r.get("timeout"):
            return None
        if "end" in r:
            raise EndOfStream(r["end"])
        raise FrameError(r.get("message", "recorded frame error"))

    def close(self) -> None:
        self.source.close()


class ReplayLink:
    """The recorded STATUS for the loop; the loop's commands are captured, not sent."""

    def __init__(self, tapes: _Tapes) -> None:
        self.tapes = tapes

    def _query(self, name: str):
        if not self.tapes.status:
            raise _Exhausted("the loop asked for STATUS more often than recorded")
        d = self.tapes.status.popleft()
        if d is None or "q" not in d:  # a bare STATUS (or None) from status()
            d = {"q": "status", "status": d}
        if d["q"] != name:
            raise _Exhausted(f"the loop asked for STATUS with {name}(), recorded {d['q']}()")
        if "error" in d:
            raise LinkError(f"(replayed) {d['error']}: {d.get('message')}")
        st = None if d["status"] is None else status_from_dict(d["status"])
        return (st, d.get("age")) if name == "status_age" else st

    def status(self, max_age_s: float | None = None):  # noqa: ARG002 - freshness was recorded
        return self._query("status")

    def request_status(self, timeout_s: float = 0.2):  # noqa: ARG002
        return self._query("request_status")

    def status_age(self):
        return self._query("status_age")

    def _attr(self, name: str):
        if not self.tapes.attrs:
            raise _Exhausted(f"the loop read link.{name} more often than recorded")
        return self.tapes.attrs.popleft()

    @property
    def reboots(self):
        return self._attr("reboots")

    @property
    def boot_id(self):
        return self._attr("boot_id")

    def set_param(self, param, value):
        self._command("set_param", param, value)
        return int(value)

    def get_param(self, param):
        self._command("get_param", param)
        rec = self.tapes.sent_recorded[len(self.tapes.sent) - 1] \
            if len(self.tapes.sent) <= len(self.tapes.sent_recorded) else {}
        return int(rec.get("value", 0))

    def _command(self, name: str, *args) -> P.Ack:
        entry: dict[str, Any] = {"cmd": name}
        if name == "search":
            from firmware_link.patterns import pattern_to_message

            from ..recording import message_dict

            entry["args"] = message_dict(pattern_to_message(args[0]))
        elif args:
            entry["args"] = [float(a) for a in args]
        i = len(self.tapes.sent)
        self.tapes.sent.append(entry)
        rec = self.tapes.sent_recorded[i] if i < len(self.tapes.sent_recorded) else None
        if rec is not None and not rec.get("ok", True) and rec["cmd"] == name:
            raise LinkError(f"(replayed) {rec.get('error')}: {rec.get('message')}")
        return P.Ack(0, 0, int(P.Result.OK), int(P.State.IDLE), 0)

    def stop(self, deadline_s: float | None = None):  # noqa: ARG002
        return self._command("stop")

    def go(self):
        return self._command("go")

    def arm(self):
        return self._command("arm")

    def heartbeat(self):
        return self._command("heartbeat")

    def send_heartbeat(self):
        self._command("send_heartbeat")

    def search(self, pattern):
        return self._command("search", pattern)

    def drive(self, v_mps: float, w_radps: float, ttl_s: float):
        return self._command("drive", v_mps, w_radps, ttl_s)


@dataclass
class ReplayResult:
    steps: int
    frames: int
    identical: bool
    divergence: str | None = None
    damaged: str | None = None
    notes: list[str] = field(default_factory=list)


def _pipeline_kwargs(overrides: dict[str, str]):
    """``--set`` values: PerceptionPipeline keyword arguments and ``stereo.FIELD`` values."""
    import inspect

    from perception.stereo import StereoParams

    from ..pipeline import PerceptionPipeline

    allowed = {n for n, p in inspect.signature(PerceptionPipeline.__init__).parameters.items()
               if p.kind is p.KEYWORD_ONLY and n not in ("clock",)}
    stereo_fields = {f.name: f for f in fields(StereoParams)}
    kwargs: dict[str, Any] = {}
    stereo: dict[str, Any] = {}
    for key, text in overrides.items():
        value: Any = json.loads(text) if text.strip()[:1] in "-0123456789tfn[{\"" else text
        if key.startswith("stereo."):
            name = key[len("stereo."):]
            if name not in stereo_fields:
                raise ReplayError(f"--set {key}: StereoParams has no field {name!r}; "
                                  f"known: {', '.join(stereo_fields)}")
            stereo[name] = value
        elif key in allowed:
            kwargs[key] = value
        else:
            raise ReplayError(f"--set {key}: not a perception parameter; known: "
                              f"{', '.join(sorted(allowed))}, stereo.<{'|'.join(stereo_fields)}>")
    return kwargs, stereo


def _pipeline_for(camera_info, classifier, spec, cfg, overrides: dict[str, str]):
    """The replay's pipeline, built as ``run`` builds it (the run's matcher, the camera's
    mounting, which the recording keeps) with the ``--set`` overrides on top."""
    from perception.stereo import StereoParams

    from ..pipeline import PerceptionPipeline, veto_params_for

    kwargs, stereo = _pipeline_kwargs(overrides)
    stereo_params = None
    if stereo:
        stereo_params = replace(StereoParams(min_disparity=spec.min_disparity,
                                             disparity_range=spec.disparity_range), **stereo)
    kwargs.setdefault("matcher", cfg.matcher)
    if "vetoes" not in kwargs:  # the pipeline takes these three from `vetoes` when it is given
        kwargs["vetoes"] = veto_params_for(camera_info, **{
            k: kwargs.pop(k) for k in ("stop_distance_m", "corridor_half_width_m",
                                       "min_valid_fraction") if k in kwargs})
    return PerceptionPipeline(camera_info.calibration, classifier, spec, stereo_params, **kwargs)


def _key(rec: dict[str, Any]) -> tuple:
    return (rec["seq"], rec["healthy"], rec["traversable"], rec["ground"], rec["command"],
            round(rec["v"], 3), round(rec["w"], 3), rec["mode"])


def replay_check(path: str | Path, *, overrides: dict[str, str] | None = None,
                 model: str | None = None) -> ReplayResult:
    """Replay ``path`` and compare; see the module docstring."""
    from models.runtime import TraversabilityClassifier
    from perception.camera.mcap_io import McapReplay
    from perception.terrain import DEFAULT_SPEC

    from ..config import RobotConfig
    from ..loop import RobotLoop
    from ..mission import pattern_from_config

    path = Path(path)
    run = load_run(path)
    known = {f.name for f in fields(RobotConfig)}
    cfg = RobotConfig(**{k: v for k, v in run.meta["config"].items() if k in known})
    model_path = Path(model or run.meta.get("model") or "")
    if not model_path.is_file():
        raise ReplayError(f"model {model_path} of the recording not found (give --model)")
    spec = DEFAULT_SPEC
    classifier = TraversabilityClassifier.load(model_path, expected_spec=spec)
    _pipeline_kwargs(overrides or {})  # a bad --set is refused before the file is opened
    source = McapReplay(path, prefetch=2)
    try:
        pipeline = _pipeline_for(source.camera_info, classifier, spec, cfg, overrides or {})
    except BaseException:
        source.close()
        raise
    tapes = _Tapes(run.steps)
    camera = ReplayCamera(tapes, source)
    loop_kw = dict(run.meta.get("loop") or {})
    loop = RobotLoop(camera, ReplayLink(tapes), pipeline, cfg, clock=ReplayClock(tapes),
                     wall=ReplayClock(tapes, "wall"), **loop_kw)
    result = ReplayResult(steps=0, frames=0, identical=True, damaged=run.damaged)
    recorded_sent = tapes.sent_recorded

    def diverged(i: int, seq, what: str) -> ReplayResult:
        result.identical = False
        frame = "no frame" if seq is None else f"frame {seq}"
        result.divergence = f"first divergence at step {i} ({frame}): {what}"
        return result

    try:
        loop.start(pattern_from_config(cfg))
        n_sent = 0
        for i, step in enumerate(run.steps):
            rec_r = step["record"]
            n_sent += len(step["sent"])
            try:
                got = loop.step()
            except ReplayError as exc:
                result.damaged = result.damaged or str(exc)
                result.notes.append(f"stopped at step {i}: {exc}")
                break
            if got.t != rec_r["t"]:
                return diverged(i, rec_r["seq"], f"the loop's clock read {got.t!r}, recorded "
                                f"{rec_r['t']!r} (the recording's clock tape does not fit this loop)")
            if tuple(got.key()) != _key(rec_r):
                names = ("seq", "healthy", "traversable", "ground", "command", "v", "w", "mode")
                diff = ", ".join(f"{n} {a!r} -> {b!r}" for n, a, b in
                                 zip(names, _key(rec_r), got.key(), strict=True) if a != b)
                return diverged(i, rec_r["seq"], f"recorded {rec_r['command']} v={rec_r['v']:.3f} "
                                f"w={rec_r['w']:.3f} [{rec_r['mode']}] ({rec_r['reason']}), replayed "
                                f"{got.command} v={got.v:.3f} w={got.w:.3f} [{got.mode}] ({got.reason}); "
                                f"{diff}")
            if tapes.sent[:n_sent] != [{k: c[k] for k in c if k in ("cmd", "args")}
                                       for c in recorded_sent[:n_sent]] or len(tapes.sent) != n_sent:
                want = [c["cmd"] for c in step["sent"]]
                return diverged(i, rec_r["seq"], f"recorded commands {step['sent']}, replayed "
                                f"{tapes.sent[n_sent - len(want):]}")
            result.steps += 1
            result.frames += got.seq is not None
    except _Exhausted as exc:
        return diverged(result.steps, None, str(exc))
    finally:
        camera.close()
    return result


def _cmd_replay_check(args: argparse.Namespace) -> int:
    import logging

    # the replayed loop repeats the run's warnings (a lost ACK, a bad frame): they are the
    # recording's, not news
    logging.basicConfig(level=logging.ERROR, format="%(levelname)s %(name)s: %(message)s")
    overrides: dict[str, str] = {}
    for item in args.set or []:
        key, sep, value = item.partition("=")
        if not sep:
            print(f"stereotrav replay-check: --set takes KEY=VALUE, got {item!r}", file=sys.stderr)
            return 2
        overrides[key.strip()] = value.strip()
    # a typed error (a damaged header, a missing model) ends in robot.cli.main: one line, exit 2
    res = replay_check(args.recording, overrides=overrides, model=args.model)
    for n in res.notes:
        print(f"replay-check: {n}")
    if res.damaged:
        print(f"stereotrav replay-check: warning: {res.damaged}", file=sys.stderr)
    if not res.identical:
        print(f"replay-check: DIFFERENT after {res.steps} identical steps ({res.frames} frames): "
              f"{res.divergence}")
        return 1
    print(f"replay-check: identical: {res.steps} steps, {res.frames} frames, the same commands"
          + (" (up to the damage)" if res.damaged else ""))
    return 2 if res.damaged else 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay-check", help="re-run perception and decisions on a run recording "
                       "and check the commands are identical")
    p.add_argument("recording", help="a recording made by 'stereotrav run --record FILE.mcap'")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="change a perception parameter for the replay (repeatable), e.g. "
                        "stop_distance_m=0.8 or stereo.certainty_threshold=0.4")
    p.add_argument("--model", help="ONNX model (default: the one the run used)")
    p.set_defaults(func=_cmd_replay_check)
