"""Typed errors of the robot package."""

from __future__ import annotations


class RobotError(Exception):
    """Root of the errors raised on purpose by :mod:`robot`."""


class ConfigError(RobotError, ValueError):
    """A configuration key that is unknown, or a value that is malformed or out of range."""
