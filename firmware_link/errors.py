"""Typed errors for the serial link: one root, a subclass per kind of fault.

Codec faults (a frame that cannot be decoded) derive from :class:`FrameError`; a frame that
decodes but carries a message we cannot use is a :class:`MessageError`. Driver faults are
:class:`LinkTimeout` (also a ``TimeoutError``), :class:`CommandRefused` (the base answered with a
non-OK result) and :class:`LinkDisconnected`. Callers that must stay up catch :class:`LinkError`
and fail safe (send STOP, or rely on the base's deadman).
"""

from __future__ import annotations


class LinkError(Exception):
    """Root of every error raised on purpose by :mod:`firmware_link`."""


class FrameError(LinkError, ValueError):
    """Bytes that do not form a valid frame (COBS, length or CRC)."""

    #: short machine-readable reason, also used in decoder error records
    reason = "frame"


class CobsError(FrameError):
    """The COBS encoding is broken (a code byte points past the end, or a zero inside)."""

    reason = "cobs"


class FrameLengthError(FrameError):
    """The decoded body is shorter than type+seq+CRC or longer than the maximum."""

    reason = "length"


class CrcError(FrameError):
    """The CRC-16 over type, seq and payload does not match."""

    reason = "crc"


class MessageError(LinkError, ValueError):
    """A CRC-valid frame whose type is unknown or whose payload is malformed."""

    reason = "message"


class UnknownTypeError(MessageError):
    """The message type byte is not defined by the protocol."""

    reason = "unknown_type"


class PayloadError(MessageError):
    """The payload has the wrong length for its type, or a field is out of range."""

    reason = "payload"


class PatternError(LinkError, ValueError):
    """A search pattern whose parameters are invalid (spacing, legs, area)."""


class LinkTimeout(LinkError, TimeoutError):
    """A command got no ACK within its deadline, retries included."""


class LinkWriteTimeout(LinkTimeout):
    """The port did not take a frame within the link's write timeout (a base that stopped
    reading, a flow-controlled adapter): no write may block the caller longer than that."""


class CommandRefused(LinkError):
    """The base acknowledged a command with a non-OK result (e.g. NOT_ARMED)."""

    def __init__(self, ack) -> None:  # ack: protocol.Ack
        self.ack = ack
        super().__init__(
            f"{ack.acked_type.name} refused by base: {ack.result.name} (state {ack.state.name})"
        )


class LinkDisconnected(LinkError):
    """The port went away (adapter unplugged, pty closed) and has not come back yet."""


class LinkClosed(LinkError):
    """The link was closed by the caller."""


class UnknownSchemeError(LinkError, ValueError):
    """The link URL names a scheme no backend is registered for, or is malformed."""
