"""Camera sources behind one interface: ``open_camera(url)``.

The URL scheme picks the backend; backends are imported only when their scheme is used
(depthai only for ``oak://``). Built-in schemes are listed in :data:`BACKENDS` as
``scheme -> "module:factory"``; other packages add schemes through the ``stereotrav.cameras``
entry-point group (this is how ``robot`` contributes ``sim://`` without perception importing it)
or at run time with :func:`register_backend`. A factory takes the parsed URL and returns a
:class:`~perception.camera.base.StereoSource`.

Built in: ``replay://`` (folders and MCAP recordings, :mod:`.replay`, :mod:`.mcap_io`),
``v4l2://`` (USB stereo cameras through OpenCV, :mod:`.v4l2`), ``oak://`` (Luxonis OAK through
depthai 3, :mod:`.oak`). ``stereotrav record``/``camera``/``calibrate`` live in :mod:`.cli`.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from urllib.parse import SplitResult, urlsplit

from ..errors import UnknownSchemeError
from .base import CameraInfo, CameraURLError, EndOfStream, Frame, StereoSource

__all__ = [
    "BACKENDS", "CameraInfo", "CameraURLError", "EndOfStream", "Frame", "StereoSource",
    "open_camera", "register_backend",
]

#: Built-in schemes: scheme -> "module:factory(url: SplitResult) -> StereoSource".
BACKENDS: dict[str, str] = {
    "replay": "perception.camera.replay:open_replay",
    "v4l2": "perception.camera.v4l2:open_v4l2",
    "oak": "perception.camera.oak:open_oak",
}

ENTRY_POINT_GROUP = "stereotrav.cameras"


def register_backend(scheme: str, ref: str) -> None:
    """Add or replace the backend for ``scheme`` (``ref`` is ``"module:factory"``)."""
    BACKENDS[scheme] = ref


def _resolve(scheme: str) -> str:
    if scheme in BACKENDS:
        return BACKENDS[scheme]
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == scheme:
            return ep.value
    known = sorted({*BACKENDS, *(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP))})
    raise UnknownSchemeError(
        f"no camera backend for scheme {scheme!r}; known: {', '.join(s + '://' for s in known)}"
    )


def open_camera(url: str) -> StereoSource:
    """Open the stereo source named by ``url`` (e.g. ``replay:///data/run1?rate=1``)."""
    parts: SplitResult = urlsplit(url)
    if not parts.scheme:
        raise UnknownSchemeError(f"camera URL {url!r} has no scheme (e.g. replay://PATH)")
    module, _, factory = _resolve(parts.scheme).partition(":")
    return getattr(importlib.import_module(module), factory)(parts)
