"""The rig's gyroscope in the simulator: the body's angular rate with a real MEMS gyro's errors.

The OAK-D's newer boards (OAK-D Pro, S2, Lite with IMU) carry a Bosch BMI270; the figures here
are its datasheet's typical ones, as Luxonis' BMI270 page quotes them:

- white noise: 0.007 deg/s/sqrt(Hz) (performance mode) -- :data:`BMI270_NOISE_DENSITY`;
- zero-rate offset: +-0.5 deg/s -- :data:`BMI270_ZERO_RATE_OFFSET`; the model draws one
  constant bias per axis, uniform within it, from the world's seed (a gyro that is not
  calibrated at start-up; the offset's drift with temperature is left out).

Samples are taken every physics step (the physics rate, 240 Hz by default, stands in for the
device's 200-250 Hz), as rates about the chassis' own axes (x forward, y left, z up: the rig is
fixed to the chassis, so the IMU turns with it). The per-sample noise is the density times
``sqrt(rate)`` (the discrete white noise of a density over the sample period, Kalibr's model).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

#: BMI270 gyroscope noise density, rad/s/sqrt(Hz) (0.007 deg/s/sqrt(Hz)).
BMI270_NOISE_DENSITY = math.radians(0.007)
#: BMI270 gyroscope zero-rate offset (typical bound), rad/s (0.5 deg/s).
BMI270_ZERO_RATE_OFFSET = math.radians(0.5)


@dataclass(frozen=True)
class GyroSpec:
    """A gyroscope's error figures: ``noise_density`` (rad/s/sqrt(Hz)) and the bound of its
    constant ``bias`` (rad/s); the defaults are the BMI270's (module docstring)."""

    noise_density: float = BMI270_NOISE_DENSITY
    bias_bound: float = BMI270_ZERO_RATE_OFFSET


class SimGyro:
    """Collects one sample per physics step; :meth:`take` hands over those since the last take."""

    def __init__(self, spec: GyroSpec, rng: np.random.Generator, sample_dt: float) -> None:
        self.spec = spec
        self.sample_dt = float(sample_dt)
        self._rng = rng
        self.bias = rng.uniform(-spec.bias_bound, spec.bias_bound, 3)
        self.sigma = spec.noise_density / math.sqrt(self.sample_dt)
        # (a world stepped for minutes with nobody taking them keeps the newest ~4.5 min)
        self._samples: deque[tuple[float, float, float, float]] = deque(maxlen=1 << 16)

    def sample(self, t: float, rotation: np.ndarray, omega_world) -> None:
        """Note the rate at time ``t``: ``omega_world`` (3,) in the world, ``rotation`` (3, 3)
        the chassis' axes (columns) in the world."""
        w = np.asarray(rotation, float).T @ np.asarray(omega_world, float)
        w = w + self.bias + self._rng.normal(0.0, self.sigma, 3)
        self._samples.append((float(t), float(w[0]), float(w[1]), float(w[2])))

    def take(self) -> np.ndarray:
        """The samples since the last call, float64 ``(N, 4)``: time, x, y, z rate."""
        out = np.asarray(self._samples, np.float64).reshape(-1, 4)
        self._samples.clear()
        return out
