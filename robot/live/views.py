"""Pictures and Foxglove messages made from one loop step, shared by the live view and the
whole-run recording: the fused map on the ground plane (``foxglove.Grid``), the v-disparity
with the ground line and band, false-colour disparity, the obstacle mask, the decision as a
``foxglove.Log``, and plain-JSON summaries of the perception output.

Everything here is a pure function of (StepRecord, PerceptionOutput, calibration), so the
recording and the viewer show the same thing.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from perception import disparity as fmt

#: the robot frame the ground grid and the scene are drawn in (REP-103: x ahead, y left)
ROBOT_FRAME = "base_link"
WORLD_FRAME = "odom"

CLASS_RGBA = {0: (0, 0, 0, 0), 1: (40, 200, 60, 170), 2: (230, 40, 40, 200)}


def ground_grid(disp: np.ndarray, classes: np.ndarray, calib, *, cell_m: float = 0.1,
                ahead_m: float = 4.0, half_width_m: float = 2.0) -> np.ndarray | None:
    """The fused map's classes (0 unknown, 1 traversable, 2 obstacle) binned onto the ground
    plane ahead of the robot: array ``[x cell, y cell]``, x ahead from the camera, y to the left,
    ``y = 0`` at the grid's right edge (``-half_width_m``). An obstacle anywhere in a cell wins.

    The ground distance is taken as the depth along the optical axis (the camera looks
    roughly level); None without a calibration.
    """
    if calib is None or disp is None or classes is None:
        return None
    rows, cols = disp.shape
    if calib.size != (cols, rows):
        calib = calib.scaled(cols, rows)
    if classes.shape != disp.shape:
        classes = cv2.resize(classes, (cols, rows), interpolation=cv2.INTER_NEAREST)
    step = 2  # every other pixel is plenty for 10 cm cells
    d = disp[::step, ::step].astype(np.float32)
    c = classes[::step, ::step]
    u = np.arange(0, cols, step, dtype=np.float32)[None, :]
    ok = (d > 0) & (c > 0)
    dd = d / fmt.DPP + calib.doffs
    ok &= dd > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        z = calib.f * calib.baseline / dd
        # from the rig's centre, half a baseline right of the left camera the map is from
        x_right = (u - calib.cx) * z / calib.f - 0.5 * calib.baseline
    nx = int(round(ahead_m / cell_m))
    ny = int(round(2 * half_width_m / cell_m))
    ix = np.floor(z / cell_m)
    iy = np.floor((-x_right + half_width_m) / cell_m)
    ok &= (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    grid = np.zeros((nx, ny), np.uint8)
    ix, iy, c = ix[ok].astype(np.intp), iy[ok].astype(np.intp), c[ok]
    for cls in (1, 2):  # obstacles written last: an obstacle anywhere in a cell wins
        sel = c == cls
        grid[ix[sel], iy[sel]] = cls
    return grid


def grid_message(grid: np.ndarray, t_epoch: float, *, cell_m: float = 0.1,
                 half_width_m: float = 2.0):
    """``foxglove.Grid`` of :func:`ground_grid` in the robot frame: RGBA for the 3D panel and
    the class value (field ``class``)."""
    from foxglove.messages import (
        Grid,
        PackedElementField,
        PackedElementFieldNumericType,
        Pose,
        Quaternion,
        Vector2,
        Vector3,
    )

    from perception.camera.mcap_io import timestamp

    nx, ny = grid.shape
    lut = np.array([CLASS_RGBA.get(i, (255, 255, 0, 255)) + (i,) for i in range(256)], np.uint8)
    # Grid rows run along the pose's y, columns along its x: row = y cell, column = x cell
    cells = lut[grid.T]  # (ny, nx, 5)
    u8 = PackedElementFieldNumericType.Uint8
    fields = [PackedElementField(name=n, offset=i, type=u8)
              for i, n in enumerate(("red", "green", "blue", "alpha", "class"))]
    return Grid(
        timestamp=timestamp(t_epoch), frame_id=ROBOT_FRAME,
        pose=Pose(position=Vector3(x=0.0, y=-half_width_m, z=0.0),
                  orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
        column_count=nx, cell_size=Vector2(x=cell_m, y=cell_m), row_stride=nx * 5, cell_stride=5,
        fields=fields, data=cells.tobytes(),
    )


def disparity_colour(disp: np.ndarray, max_disp: int = 96) -> np.ndarray:
    """False-colour disparity (BGR); invalid pixels black."""
    d = disp.astype(np.float32) / fmt.DPP
    v = np.clip(d * (255.0 / max(max_disp, 1)), 0, 255).astype(np.uint8)
    img = cv2.applyColorMap(v, cv2.COLORMAP_TURBO)
    img[disp <= 0] = 0
    return img


def vdisparity_image(terrain) -> np.ndarray:
    """The v-disparity (rows x disparities), log-scaled, with the ground line (green) and the
    ground band (yellow) drawn on it."""
    vd = np.asarray(terrain.vdisp, dtype=np.float32)
    img = np.log1p(vd)
    img = (img * (255.0 / max(float(img.max()), 1e-6))).astype(np.uint8)
    img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    g = terrain.ground
    rows, width = img.shape[:2]
    spec = terrain.spec
    bins = float(getattr(spec, "bins_per_px", 1) or 1)
    d0 = float(getattr(spec, "min_disparity", 0) or 0)

    def col(d):  # disparity (pixels) -> v-disparity column
        return (np.asarray(d, dtype=np.float64) - d0) * bins

    lo, hi = (np.asarray(x, dtype=np.float64) for x in terrain.band)
    if lo.size == rows and hi.size == rows:
        v = np.arange(rows)
        for edge in (col(lo), col(hi)):
            ok = np.isfinite(edge) & (edge >= 0) & (edge < width)
            img[v[ok], edge[ok].astype(np.intp)] = (0, 220, 255)
    if g:
        v = np.arange(rows, dtype=np.float64)
        pts = np.stack([col(g.slope * v + g.intercept), v], axis=1)
        pts = pts[(pts[:, 0] >= 0) & (pts[:, 0] < width)]
        if len(pts) > 1:
            cv2.polylines(img, [pts.astype(np.int32).reshape(-1, 1, 2)], False, (0, 255, 0), 1)
    return img


def mask_image(mask: np.ndarray) -> np.ndarray:
    return np.where(mask, 255, 0).astype(np.uint8)


def verdict(rec, out) -> dict[str, Any]:
    """What perception concluded for the step's frame (plain JSON values)."""
    t = out.terrain
    st = out.fusion.steering if out.fusion is not None else None
    return {
        "seq": rec.seq, "traversable": bool(out.traversable),
        "classifier_traversable": bool(out.classifier_traversable), "decision": float(out.decision),
        "label": str(out.label), "ground_found": bool(t.ground),
        "corridor_clear_m": _finite(out.corridor_clear_m), "valid_fraction": float(t.valid_fraction),
        "obstacle_fraction": float(t.obstacle_fraction), "disparity_source": out.disparity_source,
        "steering": None if st is None else {k: _jsonable(v) for k, v in st.to_dict().items()},
    }


def ground_line(rec, out) -> dict[str, Any]:
    g = out.terrain.ground
    return {"seq": rec.seq, "found": bool(g.found), "slope": _finite(g.slope),
            "intercept": _finite(g.intercept), "score": float(g.score),
            "rows": [int(g.rows[0]), int(g.rows[1])], "source": g.source, "reason": g.reason}


def features(rec, out) -> dict[str, Any]:
    f = np.asarray(out.terrain.features, dtype=np.float64).ravel()
    return {"seq": rec.seq, "values": [_finite(v) for v in f]}


def step_json(rec) -> dict[str, Any]:
    """The StepRecord as JSON values."""
    return {
        "t": rec.t, "seq": rec.seq, "healthy": bool(rec.healthy),
        "traversable": None if rec.traversable is None else bool(rec.traversable),
        "ground": None if rec.ground is None else bool(rec.ground),
        "decision": None if rec.decision is None else float(rec.decision),
        "command": rec.command, "v": float(rec.v), "w": float(rec.w), "mode": rec.mode,
        "reason": rec.reason, "odom": None if rec.odom is None else [float(x) for x in rec.odom],
    }


def decision_log(rec, t_epoch: float):
    from foxglove.messages import Log, LogLevel

    from perception.camera.mcap_io import timestamp

    level = LogLevel.Warning if rec.command == "stop" or not rec.healthy else LogLevel.Info
    frame = "-" if rec.seq is None else str(rec.seq)
    text = (f"frame {frame}: {rec.command} v={rec.v:.2f} w={rec.w:.2f} [{rec.mode}] "
            f"{rec.reason}")
    return Log(timestamp=timestamp(t_epoch), level=level, message=text, name="stereotrav.loop",
               file="", line=0)


def _finite(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def _jsonable(v):
    if isinstance(v, (tuple, list)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return _finite(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    return v
