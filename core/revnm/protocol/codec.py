"""The MessagePack codec with the optional HMAC tag: two pure functions, apart from transport.

Implements PROTOCOL.md, "Encoding" (and the 1200-byte rule of "Transport"). The decoder is
hardened against hostile input, in this order, so that nothing is parsed that need not be:

1. size: more than 1200 bytes is dropped unread;
2. with a key: the last 16 bytes must equal HMAC-SHA256(key, m)[:16], compared in constant
   time before a single byte of `m` is unpacked;
3. unpacking with tight limits (strings, binaries, arrays, maps), no extension types
   (timestamps included), no duplicate map keys, no NaN or infinity, exactly one object and
   no trailing bytes: at every depth, unknown keys included (v1.1);
4. the structure and every value, through the message constructors (`messages.py`).

Every failure of the peer is a `DecodeError` with a `DecodeReason`; nothing else escapes.
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Mapping
from math import isfinite
from typing import Any, Final

import msgpack

from revnm.protocol.errors import DecodeError, DecodeReason, InvalidMessageError, LocalProtocolError
from revnm.protocol.messages import (
    MAX_DATAGRAM_BYTES,
    MIN_KEY_BYTES,
    TAG_BYTES,
    CommandMessage,
    Message,
    Mode,
    StateMessage,
    state_from_fields,
)

__all__ = ["check_key", "decode", "encode"]

# Unpacker limits. A valid message has about ten top-level keys, at most 16 joints, names of
# at most 64 bytes and arrays of two; the slack leaves room for unknown (future) keys.
_UNPACK_LIMITS: Final = {
    "max_str_len": 256,
    "max_bin_len": 256,
    "max_array_len": 32,
    "max_map_len": 32,
    "max_ext_len": 64,  # large enough to reach ext_hook (and be counted as ext_type)
}
_STATE: Final = "state"
_STATE_KEYS: Final = frozenset(("v", "type", "epoch", "seq", "t", "q", "u", "status", "p", "pump"))
_COMMAND: Final = "command"
_MODE_VALUES: Final = {mode: mode.value for mode in Mode}
# what follows the map header in a state of the canonical form (encode's key order)
_STATE_PREFIX: Final = b"".join(msgpack.packb(x) for x in ("v", 1, "type", _STATE))


class _ExtTypeRefusedError(Exception):
    """Raised from inside the unpacker's hooks: an extension type was found."""


class _DuplicateKeyError(Exception):
    """Raised from inside the unpacker's hooks: a map repeats a key."""


class _NonFiniteError(Exception):
    """Raised from inside the unpacker's hooks: a NaN or an infinity, in any key."""


def check_key(key: bytes | bytearray | None) -> bytes | None:
    """Return `key` as bytes, or None when authentication is off.

    Raises `LocalProtocolError` (a `ValueError`) for a key shorter than 16 bytes or not bytes:
    PROTOCOL.md requires at least 16 random bytes.
    """
    if key is None:
        return None
    if not isinstance(key, bytes | bytearray):
        raise LocalProtocolError(f"the key must be bytes, got {type(key).__name__}")
    if len(key) < MIN_KEY_BYTES:
        raise LocalProtocolError(f"the key has {len(key)} bytes, at least {MIN_KEY_BYTES} needed")
    return bytes(key)


def _tag(key: bytes, body: bytes) -> bytes:
    return hmac.new(key, body, hashlib.sha256).digest()[:TAG_BYTES]


# --- encoding ---


def _state_to_wire(message: StateMessage) -> dict[str, Any]:
    wire: dict[str, Any] = {
        "v": message.v,
        "type": _STATE,
        "epoch": message.epoch,
        "seq": message.seq,
        "t": message.t,
        "q": dict(message.q),
        "u": dict(message.u),
        "status": int(message.status),
    }
    if message.p is not None:
        wire["p"] = {joint: [cap, rod] for joint, (cap, rod) in message.p.items()}
    if message.pump is not None:
        wire["pump"] = {"p": message.pump.p, "disp": message.pump.disp}
    return wire


def _command_to_wire(message: CommandMessage) -> dict[str, Any]:
    wire: dict[str, Any] = {
        "v": message.v,
        "type": _COMMAND,
        "epoch": message.epoch,
        "seq": message.seq,
        "t": message.t,
        "ack": list(message.ack),
        "mode": _MODE_VALUES[message.mode],  # (Enum.value is a property: a Python call)
    }
    # A hold needs no u: leave it out when empty (decoders must accept that).
    if message.u:
        wire["u"] = dict(message.u)
    return wire


def encode(message: Message, key: bytes | bytearray | None = None) -> bytes:
    """Serialise `message` into one datagram, tagged when `key` is given.

    Raises `LocalProtocolError` when `message` is not a message, the key is too short, or the
    datagram would exceed 1200 bytes (senders never produce one larger: PROTOCOL.md,
    Transport). Runs every tick (real-time path); allocates only the datagram.
    """
    checked_key = check_key(key)
    if isinstance(message, StateMessage):
        wire = _state_to_wire(message)
    elif isinstance(message, CommandMessage):
        wire = _command_to_wire(message)
    else:
        raise LocalProtocolError(f"cannot encode {type(message).__name__}")
    body: bytes = msgpack.packb(wire, use_bin_type=True)
    if checked_key is not None:
        body += _tag(checked_key, body)
    if len(body) > MAX_DATAGRAM_BYTES:
        raise LocalProtocolError(
            f"the datagram would have {len(body)} bytes, at most {MAX_DATAGRAM_BYTES} allowed"
        )
    return body


# --- decoding ---


def _refuse_ext(code: int, data: bytes) -> object:
    raise _ExtTypeRefusedError(code)


def _check_value(value: object) -> None:
    """Refuse a NaN, an infinity or a timestamp wherever it sits (PROTOCOL.md, Encoding, v1.1:
    the rules hold for the whole datagram, unknown keys included).

    The unpacker calls the hooks below for every map and array at every depth, and a float
    or a timestamp can only sit inside one of them (a top-level one is not a map), so checking
    their members covers the whole datagram once.
    """
    kind = type(value)
    if kind is float:
        if not isfinite(value):  # type: ignore[arg-type]
            raise _NonFiniteError
    elif kind is msgpack.Timestamp:
        # The timestamp extension (-1) is decoded by msgpack itself, bypassing ext_hook.
        raise _ExtTypeRefusedError(-1)


_PLAIN_TYPES: frozenset[type] = frozenset({int, str, bytes, bool, dict, list, type(None)})
"""What msgpack decodes that :func:`_check_value` always passes (the hooks' fast path)."""


def _checked_map(pairs: list[tuple[Any, Any]]) -> dict[Any, Any]:
    result = dict(pairs)
    if len(result) != len(pairs):
        raise _DuplicateKeyError
    for _, value in pairs:  # finite floats and plain types: the fast path (no call)
        kind = type(value)
        if isfinite(value) if kind is float else kind in _PLAIN_TYPES:
            continue
        _check_value(value)
    return result


def _checked_list(items: list[Any]) -> list[Any]:
    for item in items:  # as _checked_map
        kind = type(item)
        if isfinite(item) if kind is float else kind in _PLAIN_TYPES:
            continue
        _check_value(item)
    return items


def _unpack(body: bytes) -> object:
    try:
        return msgpack.unpackb(
            body,
            raw=False,
            strict_map_key=True,
            use_list=True,
            ext_hook=_refuse_ext,
            object_pairs_hook=_checked_map,
            list_hook=_checked_list,
            **_UNPACK_LIMITS,
        )
    except _ExtTypeRefusedError:
        raise DecodeError(DecodeReason.EXT_TYPE) from None
    except _DuplicateKeyError:
        raise DecodeError(DecodeReason.DUPLICATE_KEY) from None
    except _NonFiniteError:
        raise DecodeError(DecodeReason.NON_FINITE, _non_finite_path(body)) from None
    except msgpack.ExtraData:
        raise DecodeError(DecodeReason.TRAILING_BYTES) from None
    except Exception as error:  # hostile bytes must never escape as a crash
        # The call only parses bytes, so no local bug can hide here; msgpack signals bad input
        # with ValueError and its subclasses (limits, format, depth, UTF-8), but a receiver
        # must not crash on any of it (PROTOCOL.md, Encoding).
        raise DecodeError(DecodeReason.NOT_MSGPACK, type(error).__name__) from None


def _non_finite_path(body: bytes) -> str:
    """Where the first NaN or infinity of `body` sits, e.g. "q['boom']" (for the log only).

    Runs only for a datagram already refused: it unpacks `body` again without the finiteness
    check and walks it. Keys are shortened so that the detail stays bounded.
    """
    try:
        wire = msgpack.unpackb(body, raw=False, strict_map_key=True, **_UNPACK_LIMITS)
    except Exception:  # refused anyway; only the path is unavailable
        return "NaN or infinity"
    stack: list[tuple[str, object]] = [("", wire)]
    while stack:
        path, value = stack.pop()
        if isinstance(value, float) and not isfinite(value):
            return f"{path}: {value}"
        if isinstance(value, dict):
            members = [(repr(key)[:34], item) for key, item in value.items()]
            stack.extend(
                (f"{path}[{key}]" if path else str(key).strip("'"), item)
                for key, item in reversed(members)
            )
        elif isinstance(value, list):
            stack.extend((f"{path}[{i}]", item) for i, item in reversed(list(enumerate(value))))
    return "NaN or infinity"


def _required(wire: Mapping[str, Any], key: str) -> Any:
    try:
        return wire[key]
    except KeyError:
        raise DecodeError(DecodeReason.MISSING_KEY, key) from None


def _optional(wire: Mapping[str, Any], key: str) -> Any:
    """The value of an optional key, None when absent. An explicit nil is the wrong type."""
    if key in wire and wire[key] is None:
        raise DecodeError(DecodeReason.WRONG_TYPE, f"{key} is nil")
    return wire.get(key)


_STATE_REQUIRED: Final = ("epoch", "seq", "t", "q", "u", "status")


def _state_from_wire(wire: Mapping[str, Any], version: object) -> StateMessage:
    pump = _optional(wire, "pump")
    if pump is not None:
        if not isinstance(pump, dict):
            raise DecodeError(DecodeReason.WRONG_TYPE, "pump")
        pump = (_required(pump, "p"), _required(pump, "disp"))
    try:  # the fast path: every required key there (one lookup each, no call)
        epoch, seq, t, q, u = wire["epoch"], wire["seq"], wire["t"], wire["q"], wire["u"]
        status = wire["status"]
    except KeyError:  # the first missing one, in this order, named as _required names it
        epoch, seq, t, q, u, status = (_required(wire, key) for key in _STATE_REQUIRED)
    return StateMessage(
        v=version,
        epoch=epoch,
        seq=seq,
        t=t,
        q=q,
        u=u,
        status=status,
        p=_optional(wire, "p"),
        pump=pump,
    )


def _command_from_wire(wire: Mapping[str, Any], version: object) -> CommandMessage:
    mode = _required(wire, "mode")
    u = _required(wire, "u") if mode == Mode.DRIVE.value else _optional(wire, "u")
    return CommandMessage(
        v=version,
        epoch=_required(wire, "epoch"),
        seq=_required(wire, "seq"),
        t=_required(wire, "t"),
        ack=_required(wire, "ack"),
        mode=mode,
        u=u,
    )


def _quick_state(wire: dict[Any, Any]) -> StateMessage | None:
    """The state of a `wire` map of a state's keys only, in one pass
    (:func:`~revnm.protocol.messages.state_from_fields`), or None: then the full path below
    decodes it or names what is wrong, as without this one. Real-time path."""
    get = wire.get
    p, pump = get("p"), get("pump")
    if (p is None and "p" in wire) or (pump is None and "pump" in wire):
        return None  # an explicit nil: the full path names it
    if type(pump) is dict and len(pump) == 2:  # (p and disp only: nothing left unchecked)
        pump = (pump.get("p"), pump.get("disp"))  # (a missing one fails the float check)
    elif pump is not None:
        return None
    return state_from_fields(
        get("epoch"), get("seq"), get("t"), get("q"), get("u"), get("status"), p, pump, get("v")
    )


def _message_from_wire(wire: object) -> Message:
    if not isinstance(wire, dict):
        raise DecodeError(DecodeReason.NOT_A_MAP, type(wire).__name__)
    if wire.get("type") == _STATE and wire.keys() <= _STATE_KEYS:  # (the tick's case)
        state = _quick_state(wire)
        if state is not None:
            return state
    # (the keys of a state without unknown keys pass at C speed; the rest key by key)
    if not wire.keys() <= _STATE_KEYS and not all(isinstance(key, str) for key in wire):
        raise DecodeError(DecodeReason.WRONG_TYPE, "top-level keys must be str")
    try:
        # The version first: a future version may change everything else, so a v2 datagram
        # counts as bad_version rather than as whatever else it happens to break.
        version = _required(wire, "v")
        if isinstance(version, bool) or not isinstance(version, int):
            raise DecodeError(DecodeReason.WRONG_TYPE, "v")
        if version != 1:
            raise DecodeError(DecodeReason.BAD_VERSION, f"v={version}")
        kind = _required(wire, "type")
        if not isinstance(kind, str):
            raise DecodeError(DecodeReason.WRONG_TYPE, "type")
        if kind == _STATE:
            return _state_from_wire(wire, version)
        if kind == _COMMAND:
            return _command_from_wire(wire, version)
        raise DecodeError(DecodeReason.UNKNOWN_KIND, repr(kind[:16]))
    except InvalidMessageError as error:
        # The constructors' checks failed on values from the wire: the peer is to blame.
        raise DecodeError(error.reason, error.path) from None


def decode(data: bytes | bytearray | memoryview, key: bytes | bytearray | None = None) -> Message:
    """Parse one datagram into a `StateMessage` or `CommandMessage`.

    Raises `DecodeError` (with `.reason`) for anything the peer got wrong, and nothing else
    for any `data` of a bytes-like type; raises `LocalProtocolError` for a short key or
    `data` that is not bytes-like. Runs every tick (real-time path).
    """
    checked_key = check_key(key)
    if type(data) is bytes:  # the fast path (what a socket hands over): no view, no copy
        if len(data) > MAX_DATAGRAM_BYTES:
            raise DecodeError(DecodeReason.OVERSIZE, f"{len(data)} bytes")
        datagram = data
    else:
        if not isinstance(data, bytes | bytearray | memoryview):
            raise LocalProtocolError(f"a datagram is bytes, got {type(data).__name__}")
        if memoryview(data).nbytes > MAX_DATAGRAM_BYTES:
            raise DecodeError(DecodeReason.OVERSIZE, f"{memoryview(data).nbytes} bytes")
        datagram = bytes(data)
    if checked_key is None:
        body = datagram
    else:
        if len(datagram) <= TAG_BYTES:
            raise DecodeError(DecodeReason.MISSING_TAG, f"{len(datagram)} bytes")
        body, tag = datagram[:-TAG_BYTES], datagram[-TAG_BYTES:]
        if not hmac.compare_digest(tag, _tag(checked_key, body)):
            raise DecodeError(DecodeReason.BAD_TAG)
    return _quick_decode(body) or _message_from_wire(_unpack(body))


def _quick_decode(body: bytes) -> StateMessage | None:
    """The state in `body` without the unpacker's hooks, or None: then the full path decides.

    Real-time path (the tick's datagram, issue 13). Taken only when every rule the hooks and
    the message checks enforce is seen to hold here: the map is a state's keys only and
    :func:`_quick_state` checks every value in it (exact types, finite floats, known joint
    names, a pump of p and disp only), and packing the result again gives `body` byte for
    byte, which no map with a repeated key can (the unpacked map has fewer entries). So a
    datagram from an encoder of the canonical form (this module's, the HIL's) is accepted
    here, and anything else, valid or not, takes the full path (the unpacker's limits and
    its refusal of trailing bytes hold here too)."""
    if body[1:15] != _STATE_PREFIX:  # (the canonical form's first keys: not a state's)
        return None
    try:
        wire = msgpack.unpackb(
            body,
            raw=False,
            strict_map_key=True,
            use_list=True,
            ext_hook=_refuse_ext,
            **_UNPACK_LIMITS,
        )
    except Exception:  # (whatever it is, the full path names it)
        return None
    if type(wire) is not dict or wire.get("type") != _STATE or not wire.keys() <= _STATE_KEYS:
        return None
    state = _quick_state(wire)
    if state is None or msgpack.packb(wire, use_bin_type=True) != body:
        return None
    return state
