"""``sim://`` camera backend: the stereo rig of a simulated world as a :class:`StereoSource`.

URL: ``sim://?seed=0&world=indoor&width=640&height=400&fps=10&noise=1`` (all optional).
``world`` is any of :data:`robot.sim.worlds.WORLD_KINDS` (see :func:`robot.sim.worlds.build_world`).
Each :meth:`read` renders the rig where the robot now stands; a closed-loop caller drives the
robot through :attr:`SimCamera.world` (``world.step(dt, v, w)``). With ``advance=1`` every read
first advances the world by one frame period at the last commanded velocity, so a plain
camera consumer sees time pass. ``realtime=1`` paces reads to ``fps`` on the host clock.
Registered in ``pyproject.toml`` under the ``stereotrav.cameras`` entry-point group.
"""

from __future__ import annotations

import time
from urllib.parse import SplitResult, parse_qs

from perception.camera.base import CameraInfo, Frame, StereoSource, now
from perception.errors import CameraError

from .errors import SimError
from .rig import RigConfig
from .world import SimWorld

URL_FORM = ("sim://?seed=<int>&world=indoor|outdoor|arena|obstacle-course|hills|rough|holes|terrain|stairs"
            "&width=<px>&height=<px>&fps=<hz>&noise=<sigma>")
_KEYS = {"seed", "world", "width", "height", "fps", "noise", "advance", "realtime"}


class SimCamera(StereoSource):
    """Renders frames from a :class:`~robot.sim.world.SimWorld` (owned unless ``own=False``)."""

    def __init__(self, world: SimWorld, url: str = "sim://", fps: float = 10.0,
                 advance: bool = False, realtime: bool = False, own: bool = True) -> None:
        super().__init__()
        if not (fps > 0):
            raise CameraError(f"fps must be positive, got {fps!r} (expected {URL_FORM})")
        self.world = world
        self._own = own
        self._fps = float(fps)
        self._advance = advance
        self._realtime = realtime
        self._seq = 0
        self._next_due = now()
        self._info = CameraInfo(url=url, backend="sim", calibration=world.rig.calibration(),
                                fps=self._fps, has_color=True, has_device_disparity=False,
                                extra={"world": world.scene.setting,
                                       # the vetoes' floor-below-the-robot check (robot.pipeline)
                                       "mount": [world.rig.mount_height, world.rig.pitch_deg],
                                       # the gyro's rates are about the chassis' axes (z up)
                                       "gyro_up": [0.0, 0.0, 1.0]})

    @property
    def camera_info(self) -> CameraInfo:
        return self._info

    def _read_internal(self, timeout: float | None) -> Frame | None:
        if self._realtime:
            wait = self._next_due - now()
            if wait > 0:
                if timeout is not None and wait > timeout:
                    time.sleep(max(timeout, 0.0))
                    return None
                time.sleep(wait)
            self._next_due = max(self._next_due + 1.0 / self._fps, now())
        if self._advance and self.world.body is not None:
            v, w = self.world.body.cmd
            self.world.step(1.0 / self._fps, v, w)
        r = self.world.render_stereo()
        self._seq += 1
        pose = self.world.pose()
        return Frame(left=r.left, right=r.right, seq=self._seq, device_time=r.time,
                     host_time=now(), color=r.color, disparity=None, gyro=self.world.take_gyro(),
                     meta={"gt_disparity": r.disparity, "gt_mask": r.mask,
                           "pose": (pose.x, pose.y, pose.yaw)})

    def _close_internal(self) -> None:
        if self._own:
            self.world.close()


def _param(q: dict[str, list[str]], key: str, cast: type, default: object) -> object:
    if key not in q:
        return default
    raw = q[key][-1]
    try:
        return cast(raw)
    except ValueError:
        raise CameraError(f"sim:// parameter {key}={raw!r} is not a {cast.__name__} "
                          f"(expected {URL_FORM})") from None


def open_sim_camera(url: SplitResult) -> SimCamera:
    """Factory for ``open_camera("sim://...")`` (``url`` is the parsed URL)."""
    from .worlds import build_world

    q = parse_qs(url.query, keep_blank_values=True)
    unknown = set(q) - _KEYS
    if unknown or (url.netloc or url.path.strip("/")):
        bad = ", ".join(sorted(unknown)) or (url.netloc + url.path)
        raise CameraError(f"sim:// does not understand {bad!r}; expected {URL_FORM}")
    seed = _param(q, "seed", int, 0)
    kind = _param(q, "world", str, "indoor")
    rig = RigConfig(width=_param(q, "width", int, 640), height=_param(q, "height", int, 400),
                    noise_sigma=_param(q, "noise", float, 0.0))
    try:
        world = build_world(int(seed), str(kind), rig=rig)
    except SimError as exc:
        raise CameraError(f"sim:// cannot build world: {exc} (expected {URL_FORM})") from exc
    return SimCamera(world, url.geturl(), fps=float(_param(q, "fps", float, 10.0)),
                     advance=bool(_param(q, "advance", int, 0)),
                     realtime=bool(_param(q, "realtime", int, 0)))
