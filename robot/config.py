"""Robot configuration: one frozen dataclass, one precedence rule, errors that name the key.

Precedence (python-can's ``load_config``): explicit arguments > environment
(``STEREOTRAV_<KEY>``, upper case) > TOML file > defaults. Values are coerced to the field's
type once, here; an unknown key or a bad value raises :class:`~robot.errors.ConfigError`
naming the key and where it came from.

Only ``STEREOTRAV_<KEY>`` of a real key is configuration. The project's other variables
(:data:`OTHER_ENV`, e.g. ``STEREOTRAV_CACHE``) belong to other commands and are ignored here;
any other ``STEREOTRAV_*`` name is ignored with a warning (never a refusal to start), so a
stray variable in a shell cannot keep the robot from stopping or starting.
"""

from __future__ import annotations

import difflib
import logging
import os
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

from .errors import ConfigError

ENV_PREFIX = "STEREOTRAV_"

MISSIONS = ("expanding-square", "sector", "parallel-track")
#: Disparity sources for ``matcher`` (see robot.pipeline.make_host_matcher).
MATCHERS = ("kostavelis", "scanline", "sgbm", "bm", "device")
REARM_POLICIES = ("never", "healthy")

log = logging.getLogger(__name__)


def shipped_model_path() -> Path:
    """``models/traversability.onnx`` as installed with the package: the model when ``model`` is unset."""
    return Path(str(resources.files("models") / "traversability.onnx"))

#: ``STEREOTRAV_*`` variables that are not robot config keys, and who reads them.
OTHER_ENV = {
    "CONFIG": "the TOML config file for stereotrav run",
    "CACHE": "feature cache root (stereotrav models, terrain)",
    "EXTRAS": "optional dependency groups for tools/_venv.sh",
    "SERIAL_PORT": "a real base for the link conformance tests",
    "V4L2_DEVICE": "a V4L2 stereo camera for its device test",
    "V4L2_CALIB": "the calibration of that camera",
}

#: Keys that existed once and did nothing; a file naming one is told why it is gone.
REMOVED = {
    "disparity_range": "the pipeline searches the feature spec's disparity range",
    "ground_timeout": "a frame without a ground line already means STOP, frame by frame",
    "realtime": "real cameras run on wall time and the simulation on its own clock",
    "auto_rearm": "replaced by rearm = \"never\" | \"healthy\" and rearm_after_s",
}


@dataclass(frozen=True)
class RobotConfig:
    """Everything ``stereotrav run`` needs. Defaults run the embedded simulation."""

    camera: str = "sim://?seed=1&world=obstacle-course"
    link: str = "pty://"
    model: str = ""                       # empty: the shipped models/traversability.onnx
    mission: str = "expanding-square"
    spacing: float = 2.0                  # m, track spacing / first leg length
    legs: int = 6
    speed: float = 0.3                    # m/s along the pattern
    start_heading: float = 0.0            # rad, odometry frame
    area_width: float = 6.0               # m, parallel track
    area_length: float = 8.0              # m, parallel track
    duration: float = 0.0                 # s, 0 = until the pattern is done
    matcher: str = "kostavelis"           # the features the shipped classifier was trained on
    resume_frames: int = 3
    blocked_timeout: float = 1.5          # s blocked before a detour
    camera_timeout: float = 0.2           # s without a frame -> STOP
    link_timeout: float = 0.5             # s without base status -> STOP
    deadman_ms: int = 400                 # set on the base (SET_PARAM, verified) at start
    out: str = "out/run"
    report_frames: int = 4                # sample overlay frames kept in the report
    fuse_every: int = 5                   # fused map every Nth frame while the pattern runs
    # A base in FAILSAFE (deadman, reboot) is re-armed by the host only when asked:
    # "never" (PROTOCOL.md section 6: an operator re-arms) or "healthy" (after rearm_after_s
    # of healthy camera and link, then the mission is handed back and GO follows good frames).
    rearm: str = "never"
    rearm_after_s: float = 3.0

    def __post_init__(self) -> None:
        checks = [
            (self.mission in MISSIONS, "mission", f"must be one of {', '.join(MISSIONS)}"),
            (self.matcher in MATCHERS, "matcher", f"must be one of {', '.join(MATCHERS)}"),
            (self.spacing > 0, "spacing", "must be > 0"),
            (1 <= self.legs <= 64, "legs", "must be in 1..64"),
            (0 < self.speed <= 2.0, "speed", "must be in (0, 2] m/s"),
            (self.duration >= 0, "duration", "must be >= 0"),
            (self.resume_frames >= 1, "resume_frames", "must be >= 1"),
            (self.camera_timeout > 0, "camera_timeout", "must be > 0"),
            (self.rearm in REARM_POLICIES, "rearm", f"must be one of {', '.join(REARM_POLICIES)}"),
            (self.rearm_after_s >= 0, "rearm_after_s", "must be >= 0"),
            (self.report_frames >= 0, "report_frames", "must be >= 0"),
            (self.fuse_every >= 1, "fuse_every", "must be >= 1"),
            (self.link_timeout > 0, "link_timeout", "must be > 0"),
            (100 <= self.deadman_ms <= 5000, "deadman_ms", "must be in 100..5000"),
            ("://" in self.camera, "camera", "must be a URL such as oak:// or replay://PATH"),
            ("://" in self.link, "link", "must be a URL such as serial:///dev/ttyUSB0 or pty://"),
        ]
        for ok, key, msg in checks:
            if not ok:
                raise ConfigError(f"config key {key!r} = {getattr(self, key)!r}: {msg}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


_FIELDS = {f.name: f for f in fields(RobotConfig)}


def _coerce(key: str, value: Any, origin: str) -> Any:
    kind = _FIELDS[key].type
    try:
        if kind in ("bool", bool):
            if isinstance(value, bool):
                return value
            text = str(value).strip().lower()
            if text in ("1", "true", "yes", "on"):
                return True
            if text in ("0", "false", "no", "off"):
                return False
            raise ValueError(f"not a boolean: {value!r}")
        if kind in ("int", int):
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError(f"not an integer: {value!r}")
            return int(value)
        if kind in ("float", float):
            if isinstance(value, bool):
                raise ValueError(f"not a number: {value!r}")
            return float(value)
        return str(value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"config key {key!r} from {origin}: {exc}") from None


def _normalise(key: str) -> str:
    return key.strip().replace("-", "_").lower()


def load_config(
    args: Mapping[str, Any] | None = None,
    env: Mapping[str, str] | None = None,
    file: str | Path | None = None,
) -> RobotConfig:
    """Build the configuration: ``args`` > ``env`` > ``file`` > defaults.

    ``args`` entries whose value is None are treated as not given. ``env`` defaults to
    ``os.environ``: ``STEREOTRAV_<KEY>`` of a real key is read, ``STEREOTRAV_CONFIG`` names the
    file when ``file`` is None, every other name is ignored (see :data:`OTHER_ENV`).
    """
    env = os.environ if env is None else env
    merged: dict[str, Any] = {}
    origins: dict[str, str] = {}

    path = file or env.get(ENV_PREFIX + "CONFIG")
    if path:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except FileNotFoundError:
            raise ConfigError(f"config file not found: {p}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {p} is not valid TOML: {exc}") from None
        table = data.get("stereotrav", data)
        for key, value in table.items():
            k = _normalise(key)
            if k in REMOVED:
                raise ConfigError(f"config key {key!r} in {p} was removed: {REMOVED[k]}")
            if k not in _FIELDS:
                raise ConfigError(f"unknown config key {key!r} in {p}; known: {', '.join(_FIELDS)}")
            merged[k] = _coerce(k, value, str(p))
            origins[k] = str(p)
    for name, value in env.items():
        if not name.startswith(ENV_PREFIX):
            continue
        rest = name[len(ENV_PREFIX):]
        if rest in OTHER_ENV:
            continue
        k = _normalise(rest)
        if k not in _FIELDS:
            close = difflib.get_close_matches(k, list(_FIELDS), n=1)
            hint = f" (did you mean {ENV_PREFIX}{close[0].upper()}?)" if close else ""
            why = f": {REMOVED[k]}" if k in REMOVED else ""
            log.warning("environment variable %s is not a config key%s%s; ignored", name, why, hint)
            continue
        merged[k] = _coerce(k, value, f"environment {name}")
    for key, value in (args or {}).items():
        if value is None:
            continue
        k = _normalise(key)
        if k not in _FIELDS:
            raise ConfigError(f"unknown config key {key!r} in arguments")
        merged[k] = _coerce(k, value, "arguments")
    return RobotConfig(**merged)
