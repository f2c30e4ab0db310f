"""The slip check: the heading change the base's odometry reports against the camera's gyro.

The hazard memory and the motion guard stand on the base's wheel odometry. A wheel that slips
(or a body held by the ground while the wheels spin: seed 22 turned its odometry -1.41 rad in
place while the body turned +0.05) makes every later pose wrong. The camera's gyroscope sees
the body's real rotation, so over the same interval the two must agree within a bound made of
the gyro's and the odometry's own errors:

``bound = sigmas * noise_density * sqrt(T) + bias_bound * T + resolution + rough
+ scale * |turned| + unseen``

- ``noise_density`` and ``bias_bound``: the gyro's white noise and its uncalibrated zero-rate
  offset (the BMI270's datasheet figures, :mod:`robot.sim.gyro`), ``sigmas`` times the noise;
- ``resolution``: STATUS carries the heading in whole milliradians (the two readings' rounding);
- ``rough`` and ``scale``: how far a sound wheel odometry's heading is off the body's on rough
  ground within a window -- a bump yaws the body by a few hundredths of a radian the wheels do
  not see, and a turn in place skids by a few per cent of its angle. Not sensor figures:
  measured on turns and short drives at the terrain worlds' pattern poses (``SlipParams``);
- ``unseen``: the two streams are compared on one clock: each STATUS at its own time, the gyro's
  integral read at that time (the camera's clock put on the loop's by the least latency a frame
  showed). What the gyro has not covered yet (a STATUS newer than the last sample), plus
  ``skew_s`` at each end for that clock offset's error, is allowed at the fastest rate the gyro
  saw. In lock-step simulation STATUS and the frame's last gyro sample are taken at the same
  simulated instant: nothing is unseen and ``skew_s`` is 0.

Run in the decision loop itself (no thread), once per step, on the STATUS heading and the
frame's gyro samples (:attr:`perception.camera.base.Frame.gyro`). A disagreement beyond the
bound returns the reason, naming both figures; the loop then ends the mission (STOP for good).
No gyro on the frames (v4l2, old recordings) or no known up axis: the check is off, and says so.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .sim.gyro import BMI270_NOISE_DENSITY, BMI270_ZERO_RATE_OFFSET


@dataclass(frozen=True)
class SlipParams:
    """Figures of the bound (module docstring); ``window_s`` the interval compared, a gap
    longer than ``max_gap_s`` between two readings starts the comparison again."""

    window_s: float = 1.0
    sigmas: float = 5.0
    noise_density: float = BMI270_NOISE_DENSITY
    bias_bound: float = BMI270_ZERO_RATE_OFFSET
    resolution_rad: float = 0.001
    rough_rad: float = 0.06
    scale: float = 0.05
    skew_s: float = 0.0
    max_gap_s: float = 0.5

    def bound(self, span_s: float, turned_rad: float, unseen_rad: float = 0.0) -> float:
        """The largest disagreement sound sensors give over ``span_s`` seconds."""
        return (self.sigmas * self.noise_density * math.sqrt(max(span_s, 0.0))
                + self.bias_bound * span_s + self.resolution_rad + self.rough_rad
                + self.scale * abs(turned_rad) + unseen_rad)


def _wrap(a: float) -> float:
    return math.remainder(a, 2.0 * math.pi)


class SlipCheck:
    """Compares the odometry's heading change with the gyro's over the last ``window_s``."""

    def __init__(self, up, params: SlipParams | None = None) -> None:
        self.params = params or SlipParams()
        self.up = None if up is None else np.asarray(up, float) / np.linalg.norm(up)
        self.on = False              # at least one frame carried gyro samples
        self.gyro_missing = 0        # steps whose frame came without samples after it had some
        self.steps = 0               # comparisons made
        self.fired: str | None = None
        self.fired_at: float | None = None
        # the worst comparison that did not fire: (|disagreement| / bound, at, odometry, gyro)
        self.worst = (0.0, 0.0, 0.0, 0.0)
        self._g = 0.0                # the gyro's integral about up, rad
        self._t_last: float | None = None   # the last sample's time (camera clock)
        self._gcum: deque = deque(maxlen=4096)  # (t, integral up to t) per sample, camera clock
        self._rate = deque(maxlen=64)       # (t, |rate|) of the recent samples
        self._lag = deque(maxlen=100)       # loop clock at a frame's arrival minus its device time
        # (loop time, odometry heading unwrapped, gyro integral then, heading, rate allowance)
        self._hist: deque = deque()
        self._boot = None
        self.restarts = 0            # headings set after a slip (restart)

    @classmethod
    def for_loop(cls, camera, lockstep: bool) -> SlipCheck:
        """The check for ``camera`` (its ``gyro_up``); real time allows 0.05 s of clock skew."""
        info = getattr(camera, "camera_info", None)
        up = (getattr(info, "extra", None) or {}).get("gyro_up")
        return cls(up, SlipParams(skew_s=0.0 if lockstep else 0.05))

    def _integrate(self, samples: np.ndarray) -> None:
        if samples.size == 0:
            return
        t = samples[:, 0]
        rate = samples[:, 1:4] @ self.up
        prev = self._t_last if self._t_last is not None else t[0] - (
            float(np.median(np.diff(t))) if t.size > 1 else 0.0)
        dt = np.diff(np.concatenate(([prev], t)))
        cum = self._g + np.cumsum(rate * np.clip(dt, 0.0, self.params.max_gap_s))
        self._gcum.extend(zip(t.tolist(), cum.tolist()))
        self._g = float(cum[-1])
        self._t_last = float(t[-1])
        self._rate.append((float(t[-1]), float(np.max(np.abs(rate)))))

    def _gyro_at(self, t_loop: float) -> tuple[float, float] | None:
        """The gyro's integral at loop time ``t_loop`` and what may be missing from it (rad);
        None when the kept samples do not reach back that far."""
        t_dev = t_loop - (min(self._lag) if self._lag else 0.0)
        ts, gs = np.asarray(self._gcum, float).reshape(-1, 2).T
        if ts.size == 0 or t_dev < ts[0]:
            return None
        rate = max((r for _, r in self._rate), default=0.0)
        unseen = max(0.0, t_dev - ts[-1]) + self.params.skew_s
        return float(np.interp(t_dev, ts, gs)), unseen * rate

    def update(self, now: float, odom, gyro, boot=None, odom_time: float | None = None,
               frame_time: tuple[float, float] | None = None) -> str | None:
        """One step: ``odom`` ``(x, y, heading)`` from STATUS (None: none fresh) and its time
        ``odom_time`` on the loop clock (default ``now``), ``gyro`` the frame's samples (None:
        no frame, or a camera without a gyro) and ``frame_time`` the frame's ``(arrival on the
        loop clock, device time)``, ``boot`` the base's boot id (a new one restarts its
        odometry). Returns the reason once it has fired, else None."""
        if gyro is None:
            if self.on:
                self.gyro_missing += 1
            return self.fired
        self.on = True
        if self.up is None:
            return None
        self._integrate(np.asarray(gyro, np.float64).reshape(-1, 4))
        if frame_time is not None:
            self._lag.append(float(frame_time[0]) - float(frame_time[1]))
        if self.fired is not None:
            return self.fired                # the gyro integrates on (heading_at), no window
        t_odom = now if odom_time is None else float(odom_time)
        g = None if odom is None else self._gyro_at(t_odom)
        if g is None:
            return None
        h = float(odom[2])
        hist = self._hist
        if boot != self._boot or (hist and t_odom - hist[-1][0] > self.params.max_gap_s):
            hist.clear()
            self._boot = boot
        if hist and t_odom <= hist[-1][0]:
            return None                      # the same STATUS again: nothing new to compare
        unwrapped = h if not hist else hist[-1][1] + _wrap(h - hist[-1][3])
        hist.append((t_odom, unwrapped, g[0], h, g[1]))
        while len(hist) > 2 and t_odom - hist[1][0] >= self.params.window_s:
            hist.popleft()
        return self._compare(now)

    def _compare(self, now: float) -> str | None:
        t0, h0, g0, _, a0 = self._hist[0]
        t1, h1, g1, _, a1 = self._hist[-1]
        if t1 <= t0:
            return None
        self.steps += 1
        odom_turn, gyro_turn = h1 - h0, g1 - g0
        bound = self.params.bound(t1 - t0, max(abs(odom_turn), abs(gyro_turn)), a0 + a1)
        ratio = abs(odom_turn - gyro_turn) / bound
        if ratio <= 1.0:
            if ratio > self.worst[0]:
                self.worst = (ratio, now, odom_turn, gyro_turn)
            return None
        self.fired_at = now
        self.fired = (f"slip: the odometry turned {odom_turn:+.3f} rad in {t1 - t0:.2f} s, "
                      f"the gyro {gyro_turn:+.3f} rad (bound {bound:.3f} rad)")
        return self.fired

    def heading_at(self, t_loop: float) -> float | None:
        """After firing: the heading the gyro says at loop time ``t_loop`` -- the odometry's at
        the start of the window that fired plus the gyro's integral since (None: the samples do
        not cover ``t_loop`` yet, or there is no window)."""
        if not self._hist or not self._gcum:
            return None
        t_dev = t_loop - (min(self._lag) if self._lag else 0.0)
        if t_dev > self._gcum[-1][0] + 1e-9:
            return None
        g = self._gyro_at(t_loop)
        if g is None:
            return None
        _, h0, g0, _, _ = self._hist[0]
        return _wrap(h0 + g[0] - g0)

    def restart(self) -> None:
        """The base's heading was set (robot/slip_recovery.py): compare afresh from it."""
        self._hist.clear()
        self.fired = self.fired_at = None
        self.restarts += 1

    def summary(self) -> dict:
        """For the run's report: on or off (and why), the worst disagreement against its bound
        that did not fire, and the one that did."""
        state = "on" if self.on and self.up is not None else (
            "off: no gyro axis known" if self.on else "off: no gyro on the frames")
        ratio, at, odom_turn, gyro_turn = self.worst
        return {"state": state, "comparisons": self.steps, "gyro_missing_steps": self.gyro_missing,
                "worst_ratio": round(ratio, 3), "worst_at_s": round(at, 3),
                "worst_odometry_rad": round(odom_turn, 4), "worst_gyro_rad": round(gyro_turn, 4),
                "fired": self.fired, "fired_at_s": self.fired_at, "restarts": self.restarts}
