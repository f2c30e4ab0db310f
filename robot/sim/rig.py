"""A stereo rig for PyBullet: exactly rectified left/right renders and their ground truth.

Both cameras share one intrinsic matrix and orientation and sit ``baseline`` apart along the
image x axis, so the pair is rectified by construction (no remapping, ``doffs = 0``) and a point
at depth ``Z`` appears ``d = f * B / Z`` pixels further left in the right image.

Principal point: PyBullet's Tiny renderer samples pixel ``(u, v)`` (OpenCV convention, row 0 at
the top) at normalised device coordinates that put the optical axis at ``cx = W / 2`` and
``cy = H / 2 - 1``; this was measured by fitting the depth of a flat ground plane rendered from a
known height and pitch (residual below 1e-5 relative) and is what :meth:`RigConfig.calibration`
reports. ``tests/test_sim_rig.py`` checks it again.

The depth buffer is non-linear: ``z = far * near / (far - (far - near) * buffer)`` gives the
eye-space depth along the optical axis, the ``Z`` of the pinhole model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pybullet as p

from perception.calibration import StereoCalibration

from .errors import SceneError


@dataclass(frozen=True)
class RigConfig:
    """Stereo rig geometry and sensor model (OAK-D-like defaults).

    Parameters
    ----------
    width, height : int
        Image size in pixels.
    hfov_deg : float
        Horizontal field of view; ``f = (width / 2) / tan(hfov / 2)`` (72 deg -> 440 px at 640).
    baseline : float
        Distance between the optical centres, metres.
    mount_height : float
        Height of the optical centres above the ground under the robot, metres.
    mount_x : float
        Forward offset of the rig from the robot's reference point, metres.
    pitch_deg : float
        Downward tilt of the optical axis (positive looks down).
    near, far : float
        Clipping planes in metres (depth beyond ``far`` is "none").
    noise_sigma : float
        Standard deviation of additive Gaussian noise on each grey image, grey levels.
    gain_right, offset_right : float
        Right camera response ``g * I + o`` relative to the left (exposure mismatch).
    """

    width: int = 640
    height: int = 400
    hfov_deg: float = 72.0
    baseline: float = 0.075
    mount_height: float = 0.40
    mount_x: float = 0.0
    pitch_deg: float = 15.0
    near: float = 0.05
    far: float = 60.0
    noise_sigma: float = 0.0
    gain_right: float = 1.0
    offset_right: float = 0.0

    def __post_init__(self) -> None:
        if int(self.width) < 16 or int(self.height) < 16:
            raise SceneError(f"rig image size must be at least 16x16, got {self.width}x{self.height}")
        if not (10.0 <= self.hfov_deg <= 150.0):
            raise SceneError(f"hfov_deg must be 10..150, got {self.hfov_deg!r}")
        if not (self.baseline > 0):
            raise SceneError(f"baseline must be positive metres, got {self.baseline!r}")
        if not (0 < self.near < self.far):
            raise SceneError(f"need 0 < near < far, got near={self.near!r} far={self.far!r}")
        if self.noise_sigma < 0:
            raise SceneError(f"noise_sigma must be >= 0, got {self.noise_sigma!r}")

    @property
    def f(self) -> float:
        """Focal length in pixels."""
        return (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan((self.height / 2.0) / self.f))

    def calibration(self) -> StereoCalibration:
        """The :class:`StereoCalibration` of the rendered pair (see module docstring for cx, cy)."""
        return StereoCalibration(
            f=self.f, cx=self.width / 2.0, cy=self.height / 2.0 - 1.0, baseline=self.baseline,
            width=int(self.width), height=int(self.height), doffs=0.0, source="robot.sim rig",
        )

    def lowest_ray_deg(self) -> float:
        """Angle below horizontal of the bottom image row on level ground."""
        return self.pitch_deg + math.degrees(math.atan((self.height - 1 - self.calibration().cy) / self.f))

    def nearest_ground_m(self) -> float:
        """Distance ahead of the rig where level ground enters the bottom of the image."""
        return self.mount_height / math.tan(math.radians(self.lowest_ray_deg()))

    def with_(self, **changes: Any) -> RigConfig:
        return replace(self, **changes)


@dataclass(frozen=True)
class CameraPose:
    """Pose of the rig: ``position`` (3,) of the point midway between the optical centres and
    ``rotation`` (3, 3) whose columns are the rig's forward, left and up axes in the world
    (the rig's own pitch is applied on top of this)."""

    position: np.ndarray
    rotation: np.ndarray


@dataclass
class RawView:
    """One camera's render: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 metres (inf = none),
    ``seg`` (H, W) int32 PyBullet body ids (-1 = background); ``eye``/``axes`` its pose."""

    rgb: np.ndarray
    depth: np.ndarray
    seg: np.ndarray
    eye: np.ndarray
    forward: np.ndarray
    right: np.ndarray
    down: np.ndarray


def camera_axes(cfg: RigConfig, pose: CameraPose) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit ``forward``, image-``right`` and image-``down`` axes of both cameras in the world."""
    fwd_r, left_r, up_r = (pose.rotation[:, k] for k in range(3))
    pt = math.radians(cfg.pitch_deg)
    forward = math.cos(pt) * fwd_r - math.sin(pt) * up_r
    up = math.sin(pt) * fwd_r + math.cos(pt) * up_r
    return forward, -left_r, -up


def render_view(client: int, cfg: RigConfig, eye: np.ndarray, pose: CameraPose,
                light: dict[str, Any], segmentation: bool = True) -> RawView:
    """Render one camera at ``eye`` with the rig's orientation (RGB, metric depth, and the
    segmentation unless ``segmentation`` is False; then ``seg`` only marks the background)."""
    forward, right, down = camera_axes(cfg, pose)
    view = p.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), (-down).tolist(),
                               physicsClientId=client)
    proj = p.computeProjectionMatrixFOV(cfg.vfov_deg, cfg.width / cfg.height, cfg.near, cfg.far,
                                        physicsClientId=client)
    _, _, rgba, buf, seg = p.getCameraImage(
        int(cfg.width), int(cfg.height), view, proj, renderer=p.ER_TINY_RENDERER,
        flags=0 if segmentation else p.ER_NO_SEGMENTATION_MASK, physicsClientId=client, **light,
    )
    rgba = np.asarray(rgba, np.uint8).reshape(cfg.height, cfg.width, 4)
    buf = np.asarray(buf, np.float64).reshape(cfg.height, cfg.width)
    if segmentation:
        seg = np.asarray(seg, np.int32).reshape(cfg.height, cfg.width)
    else:
        seg = np.where(buf >= 1.0, -1, 0).astype(np.int32)
    with np.errstate(divide="ignore"):
        depth = cfg.far * cfg.near / (cfg.far - (cfg.far - cfg.near) * buf)
    depth[(buf >= 1.0) | (seg < 0)] = np.inf
    return RawView(rgb=np.ascontiguousarray(rgba[..., :3]), depth=depth.astype(np.float32),
                   seg=seg, eye=eye, forward=forward, right=right, down=down)


def eyes(cfg: RigConfig, pose: CameraPose) -> tuple[np.ndarray, np.ndarray]:
    """World positions of the left and right optical centres."""
    left_axis = pose.rotation[:, 1]
    c = np.asarray(pose.position, float)
    return c + 0.5 * cfg.baseline * left_axis, c - 0.5 * cfg.baseline * left_axis


def backproject(cfg: RigConfig, view: RawView, select: np.ndarray | None = None) -> np.ndarray:
    """World points of the pixels of ``view``: ``(H, W, 3)``, or ``(K, 3)`` for the ``K``
    pixels where the boolean ``select`` (H, W) is true (non-finite where there is no depth)."""
    cal = cfg.calibration()
    if select is None:
        select = np.ones(view.depth.shape, bool)
        shape: tuple[int, ...] = (*view.depth.shape, 3)
    else:
        shape = (int(np.count_nonzero(select)), 3)
    v, u = np.nonzero(select)
    un = ((u - cal.cx) / cal.f)[:, None]
    vn = ((v - cal.cy) / cal.f)[:, None]
    rays = view.forward[None, :] + un * view.right[None, :] + vn * view.down[None, :]
    with np.errstate(invalid="ignore"):
        pts = view.eye[None, :] + view.depth[v, u][:, None] * rays
    return pts.reshape(shape)


def sensor_images(cfg: RigConfig, left_rgb: np.ndarray, right_rgb: np.ndarray,
                  exposure: float, rng: np.random.Generator | None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grey left/right (uint8) and BGR colour of the left view after exposure, gain and noise."""
    import cv2

    def expose(rgb: np.ndarray, gain: float, offset: float) -> np.ndarray:
        return np.clip(rgb.astype(np.float32) * gain + offset, 0, 255)

    color = expose(left_rgb, exposure, 0.0)
    grey_l = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY)
    grey_r = cv2.cvtColor(expose(right_rgb, exposure * cfg.gain_right, cfg.offset_right),
                          cv2.COLOR_RGB2GRAY)
    if cfg.noise_sigma > 0:
        if rng is None:
            raise SceneError("noise_sigma > 0 needs an rng (seed) for reproducible noise")
        grey_l = grey_l + rng.normal(0.0, cfg.noise_sigma, grey_l.shape).astype(np.float32)
        grey_r = grey_r + rng.normal(0.0, cfg.noise_sigma, grey_r.shape).astype(np.float32)
    to_u8 = lambda a: np.clip(np.rint(a), 0, 255).astype(np.uint8)  # noqa: E731
    bgr = cv2.cvtColor(to_u8(color), cv2.COLOR_RGB2BGR)
    return to_u8(grey_l), to_u8(grey_r), bgr
