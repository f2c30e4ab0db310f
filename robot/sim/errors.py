"""Typed errors of the simulator: one root, :class:`SimError`, so callers can fail safe on it."""

from __future__ import annotations

from ..errors import RobotError


class SimError(RobotError):
    """Root of every error raised on purpose by :mod:`robot.sim` (a :class:`RobotError`)."""


class SceneError(SimError, ValueError):
    """A scene description or rig configuration that cannot be built (bad size, kind, value)."""


class WorldClosedError(SimError):
    """The world (its private PyBullet client) was closed and cannot be used any more."""


class DatasetError(SimError):
    """A dataset cannot be written (output folder not empty, impossible request, worker failure)."""
