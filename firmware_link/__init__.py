"""firmware_link: the serial protocol between the host and the robot base.

The wire format (COBS frames with a CRC, ``PROTOCOL.md``), the host driver behind
``open_link(url)``, the simulated base that speaks the same protocol, the search-pattern
geometry, and the reference C firmware (``firmware/``). Imports nothing from `models` or `robot`.

``open_link`` picks a backend by URL scheme from :data:`LINK_BACKENDS` (``scheme ->
"module:factory"``), imported only when used, as cameras pick theirs in ``perception.camera``:
the real ``serial://`` (:mod:`.transports`) and the simulated base's ``pty://`` and ``loop://``
(:mod:`.sim_transports`) register here, so the host driver (:mod:`.link`) imports nothing
simulated. Other packages add schemes through the ``stereotrav.links`` entry-point group or
:func:`register_link_backend`.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import TYPE_CHECKING
from urllib.parse import urlsplit

from .errors import UnknownSchemeError

if TYPE_CHECKING:
    from .link import Link

__all__ = ["LINK_BACKENDS", "open_link", "register_link_backend"]

#: Built-in schemes: scheme -> "module:factory(url: SplitResult, **link_kwargs) -> Link".
LINK_BACKENDS: dict[str, str] = {
    "serial": "firmware_link.transports:open_serial",
    "pty": "firmware_link.sim_transports:open_pty",
    "loop": "firmware_link.sim_transports:open_loop",
}
ENTRY_POINT_GROUP = "stereotrav.links"


def register_link_backend(scheme: str, ref: str) -> None:
    """Add or replace the backend for ``scheme`` (``ref`` is ``"module:factory"``)."""
    LINK_BACKENDS[scheme] = ref


def open_link(url: str, **kwargs) -> "Link":
    """Open the link named by ``url``; keyword arguments go to :class:`~firmware_link.link.Link`.

    ``drivetrain=`` is passed to the simulated base for ``pty://`` and ``loop://``.
    """
    parts = urlsplit(url)
    ref = LINK_BACKENDS.get(parts.scheme)
    plugged = {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}
    if ref is None:
        ref = plugged.get(parts.scheme)
    if ref is None:
        known = [*LINK_BACKENDS, *(s for s in plugged if s not in LINK_BACKENDS)]
        raise UnknownSchemeError(
            f"no link backend for {url!r}; known: {', '.join(s + '://' for s in known)}"
        )
    module, _, factory = ref.partition(":")
    return getattr(importlib.import_module(module), factory)(parts, **kwargs)
