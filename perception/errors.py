"""Typed errors for perception: one root, a subclass per kind of fault.

Bad input (wrong sizes, dtypes, parameters) is a :class:`InputError` (also a ``ValueError``);
camera faults derive from :class:`CameraError`. Callers that must stay up (the robot loop)
catch :class:`PerceptionError` and fail safe.
"""

from __future__ import annotations


class PerceptionError(Exception):
    """Root of every error raised on purpose by :mod:`perception`."""


class InputError(PerceptionError, ValueError):
    """Images, disparity maps or parameters that the stage cannot work with."""


class CalibrationError(PerceptionError, ValueError):
    """A calibration that is missing, malformed, or does not match the images."""


class CameraError(PerceptionError):
    """A stereo source failed (open, read, or configuration)."""


class CameraNotFound(CameraError):
    """The device, file or folder named by the camera URL does not exist."""


class CameraDisconnected(CameraError):
    """The source went away while in use (unplugged, closed, end of a non-looping replay)."""


class CameraTimeout(CameraError, TimeoutError):
    """A blocking camera operation did not complete in time (reads return None instead)."""


class FrameError(CameraError):
    """A frame that arrived but cannot be used (corrupt, wrong size, undecodable)."""


class UnknownSchemeError(CameraError, ValueError):
    """The camera URL names a scheme no backend is registered for."""
