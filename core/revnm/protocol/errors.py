"""Errors of the protocol core, split h11-style by who is to blame.

PROTOCOL.md, "Encoding": "Every invalid or dropped datagram is counted (by reason) and never
crashes or stalls the receiver." The receiving side therefore only ever sees `DecodeError`
(the peer misbehaved; drop and count by `reason`), while `LocalProtocolError` means this
program misused the API (a bug or a configuration error; it should surface, not be counted).
"""

from __future__ import annotations

from enum import StrEnum

__all__ = [
    "DecodeError",
    "DecodeReason",
    "InvalidMessageError",
    "LocalProtocolError",
    "ProtocolError",
]


class DecodeReason(StrEnum):
    """Why a datagram was rejected by the codec (machine-readable, stable across releases).

    The values are the keys of the links' `dropped` counters, so they are short snake_case.
    """

    OVERSIZE = "oversize"
    """More than 1200 bytes: dropped unread."""
    MISSING_TAG = "missing_tag"
    """A key is configured but the datagram is too short to hold a 16-byte tag."""
    BAD_TAG = "bad_tag"
    """The HMAC tag does not match (tampered, truncated, unsigned, or another key)."""
    NOT_MSGPACK = "not_msgpack"
    """Not well-formed MessagePack, or a size limit of the unpacker was exceeded."""
    EXT_TYPE = "ext_type"
    """A MessagePack extension type (timestamps included) appears anywhere."""
    DUPLICATE_KEY = "duplicate_key"
    """A map repeats a key (decoders disagree on which copy wins, so it is refused)."""
    TRAILING_BYTES = "trailing_bytes"
    """Bytes after the top-level map (without a key, a tag counts as trailing bytes)."""
    NOT_A_MAP = "not_a_map"
    """The top-level object is not a map."""
    BAD_VERSION = "bad_version"
    """`v` is not 1."""
    UNKNOWN_KIND = "unknown_kind"
    """`type` is neither "state" nor "command"."""
    MISSING_KEY = "missing_key"
    """A required key is absent."""
    WRONG_TYPE = "wrong_type"
    """A value has the wrong MessagePack type (a bool or a float for an int, nil for a map)."""
    BAD_VALUE = "bad_value"
    """A value of the right type is out of its range (epoch, seq, u in [-1, 1], mode)."""
    NON_FINITE = "non_finite"
    """NaN or infinity in a number field."""


class ProtocolError(Exception):
    """Base of every error raised by `revnm.protocol`."""


class LocalProtocolError(ProtocolError, ValueError):
    """This program misused the protocol API: a bug or a configuration error, never the peer.

    Examples: a key shorter than 16 bytes, a command for a state that was never accepted, an
    encoder asked to produce more than 1200 bytes. It subclasses `ValueError` because every
    case is a bad argument value.
    """


class InvalidMessageError(LocalProtocolError):
    """A message built locally violates PROTOCOL.md (a field out of range, NaN, wrong type).

    `reason` uses the same vocabulary as `DecodeError`; the decoder turns this error into a
    `DecodeError` when the offending values came from the wire, since the peer is then to blame.
    """

    def __init__(self, reason: DecodeReason, path: str, message: str) -> None:
        super().__init__(f"{path}: {message} ({reason})")
        self.reason = reason
        self.path = path


class DecodeError(ProtocolError):
    """The peer sent an invalid datagram: drop it and count it under `reason`.

    `detail` names the offending field (e.g. "q['boom']") for logs; it never echoes
    more than a short, bounded piece of the datagram.
    """

    def __init__(self, reason: DecodeReason, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else str(reason))
        self.reason = reason
        self.detail = detail
