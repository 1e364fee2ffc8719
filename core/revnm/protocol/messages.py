"""The two message kinds of the wire protocol, as validated frozen dataclasses.

Implements PROTOCOL.md, "Keys common to both kinds", "State (cab to controller)" and
"Command (controller to cab)". A message object that exists is valid: every constructor
checks types, ranges and finiteness and raises `InvalidMessageError` otherwise, so the
encoder can never put an invalid message on the wire and the decoder reuses the same checks
(turning them into `DecodeError`). Mappings are copied into read-only views, so a message
cannot change after it was checked.

Units: angles rad, pressures Pa, times s (each sender's own monotonic clock), valve commands
normalised spool positions (-1 .. 1, positive extends the cylinder).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from enum import IntFlag, StrEnum
from numbers import Integral, Real
from types import MappingProxyType
from typing import Final, NamedTuple, TypeVar

from revnm.protocol.errors import DecodeReason, InvalidMessageError, LocalProtocolError

__all__ = [
    "EPOCH_MAX",
    "MAX_DATAGRAM_BYTES",
    "MAX_JOINTS",
    "MAX_JOINT_NAME_BYTES",
    "MIN_KEY_BYTES",
    "PROTOCOL_VERSION",
    "SEQ_MAX",
    "TAG_BYTES",
    "CommandMessage",
    "CylinderPressures",
    "Message",
    "Mode",
    "PumpReading",
    "StateMessage",
    "StatusBits",
    "check_duration",
    "check_epoch",
    "check_joint_names",
]

PROTOCOL_VERSION: Final = 1
"""Value of `v`; any other version is dropped."""
MAX_DATAGRAM_BYTES: Final = 1200
"""Largest datagram either side sends or reads, tag included, bytes."""
TAG_BYTES: Final = 16
"""Length of the truncated HMAC-SHA256 tag, bytes."""
MIN_KEY_BYTES: Final = 16
"""Shortest accepted authentication key, bytes."""
EPOCH_MAX: Final = 2**63 - 1
"""Largest epoch (fits both int64 and uint64 encodings)."""
SEQ_MAX: Final = 2**32 - 1
"""Largest sequence number; a sender that reaches it must restart with a new epoch."""
# Not in PROTOCOL.md: bounds that keep every valid message far below 1200 bytes and inside
# the decoder's unpacker limits (so whatever the encoder accepts, the decoder accepts).
MAX_JOINTS: Final = 16
"""Most joints a message may name."""
MAX_JOINT_NAME_BYTES: Final = 64
"""Longest joint name, UTF-8 bytes."""


class StatusBits(IntFlag):
    """The state's `status` bit field. Unknown (future) bits are kept, not rejected."""

    OPERATOR_ENABLE = 1
    """Operator enable held."""
    EMERGENCY_STOP = 2
    """Emergency stop active."""
    SENSOR_FAULT = 4
    """Sensor fault."""
    CAB_WATCHDOG = 8
    """Cab watchdog tripped: valves neutral because commands stopped."""


class Mode(StrEnum):
    """A command's `mode`."""

    DRIVE = "drive"
    """Apply `u`."""
    HOLD = "hold"
    """All valves neutral."""


class CylinderPressures(NamedTuple):
    """Cylinder chamber pressures of one joint, Pa (the wire's `[cap, rod]` array)."""

    cap: float
    """Cap-side (piston-side) pressure, Pa."""
    rod: float
    """Rod-side pressure, Pa."""


class PumpReading(NamedTuple):
    """The state's `pump` map."""

    p: float
    """Supply pressure, Pa."""
    disp: float
    """Displacement fraction, nominally 0 .. 1 (not range-checked: a sensor reading)."""


# --- field checks shared by both message kinds ---

_T = TypeVar("_T")


def _fail(reason: DecodeReason, path: str, message: str) -> InvalidMessageError:
    return InvalidMessageError(reason, path, message)


def _integer(value: object, path: str, maximum: int) -> int:
    """An int in 0 .. maximum. Floats (even 1.0) and bools are refused: PROTOCOL.md, Encoding."""
    if type(value) is int and 0 <= value <= maximum:  # the fast path (no ABC check)
        return value
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise _fail(DecodeReason.WRONG_TYPE, path, f"expected an int, got {type(value).__name__}")
    result = int(value)
    if not 0 <= result <= maximum:
        raise _fail(DecodeReason.BAD_VALUE, path, f"{result} outside 0 .. {maximum}")
    return result


def _number(value: object, path: str) -> float:
    """A finite float; ints are accepted (encoders write 0.0 as 0), bools are not."""
    if type(value) is float and math.isfinite(value):  # the fast path (no ABC check)
        return value
    if isinstance(value, bool) or not isinstance(value, Real):
        raise _fail(DecodeReason.WRONG_TYPE, path, f"expected a number, got {type(value).__name__}")
    try:
        result = float(value)
    except OverflowError:  # a Python int too large for a double is not finite either
        raise _fail(DecodeReason.NON_FINITE, path, "number too large") from None
    if not math.isfinite(result):
        raise _fail(DecodeReason.NON_FINITE, path, f"{result} is not finite")
    return result


def _unit_interval(value: object, path: str) -> float:
    """A normalised spool command in [-1, 1]."""
    result = _number(value, path)
    if not -1.0 <= result <= 1.0:
        raise _fail(DecodeReason.BAD_VALUE, path, f"{result} outside [-1, 1]")
    return result


def _pair(value: object, path: str) -> tuple[object, object]:
    """A two-element array (list or tuple; strings are sequences but never pairs)."""
    if not isinstance(value, tuple | list):
        raise _fail(DecodeReason.WRONG_TYPE, path, f"expected [a, b], got {type(value).__name__}")
    if len(value) != 2:
        raise _fail(DecodeReason.WRONG_TYPE, path, f"expected 2 elements, got {len(value)}")
    return value[0], value[1]


_KNOWN_NAMES: set[str] = set()
"""Joint names that passed :func:`_joint_name` (at most :data:`_KNOWN_NAMES_MAX`): the
per-tick names are checked once, a hostile stream of new names cannot grow the set."""
_KNOWN_NAMES_MAX: Final = 256


def _joint_name(name: object, path: str) -> str:
    if type(name) is str and name in _KNOWN_NAMES:  # the fast path: checked before
        return name
    if not isinstance(name, str):
        raise _fail(DecodeReason.WRONG_TYPE, path, "joint names must be str")
    try:
        size = len(name.encode("utf-8"))
    except UnicodeEncodeError:  # lone surrogates: msgpack could not encode the name
        raise _fail(DecodeReason.BAD_VALUE, path, "joint name is not valid UTF-8") from None
    if not 0 < size <= MAX_JOINT_NAME_BYTES:
        raise _fail(DecodeReason.BAD_VALUE, path, f"joint name of {size} bytes")
    if type(name) is str and len(_KNOWN_NAMES) < _KNOWN_NAMES_MAX:
        _KNOWN_NAMES.add(name)
    return name


def _joint_map(value: object, path: str, convert: Callable[[object, str], _T]) -> Mapping[str, _T]:
    """A read-only copy of a map joint name -> converted value."""
    if type(value) is not dict and not isinstance(value, Mapping):
        raise _fail(DecodeReason.WRONG_TYPE, path, f"expected a map, got {type(value).__name__}")
    if len(value) > MAX_JOINTS:
        raise _fail(DecodeReason.BAD_VALUE, path, f"{len(value)} joints, at most {MAX_JOINTS}")
    result: dict[str, _T] = {}
    quick = _QUICK.get(convert)
    for name, item in value.items():
        # the fast path: a name checked before and a value the quick form accepts as is (no
        # error path strings built); anything else through the full checks
        if type(name) is str and name in _KNOWN_NAMES:
            joint = name
        else:
            joint = _joint_name(name, f"{path} key")
        converted = None if quick is None else quick(item)
        result[joint] = converted if converted is not None else convert(item, f"{path}[{joint!r}]")
    return MappingProxyType(result)


def _pressures(value: object, path: str) -> CylinderPressures:
    cap, rod = _pair(value, path)
    return CylinderPressures(_number(cap, f"{path}[0]"), _number(rod, f"{path}[1]"))


def _quick_number(value: object) -> float | None:
    """:func:`_number`'s result when ``value`` is a finite float (returned as is), else None."""
    return value if type(value) is float and math.isfinite(value) else None


def _quick_unit_interval(value: object) -> float | None:
    """:func:`_unit_interval`'s result for a float in [-1, 1] (finite), else None."""
    return value if type(value) is float and -1.0 <= value <= 1.0 else None


def _quick_pressures(value: object) -> CylinderPressures | None:
    """:func:`_pressures`' result for a list of two finite floats (off the wire), else None."""
    if type(value) is list and len(value) == 2:
        cap, rod = value
        if type(cap) is float and type(rod) is float and math.isfinite(cap) and math.isfinite(rod):
            return CylinderPressures(cap, rod)
    return None


def _pump(value: object, path: str) -> PumpReading:
    pressure, displacement = _pair(value, path)
    return PumpReading(_number(pressure, f"{path}.p"), _number(displacement, f"{path}.disp"))


def _version(value: object) -> int:
    if type(value) is int and value == PROTOCOL_VERSION:  # the fast path (no ABC check)
        return PROTOCOL_VERSION
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise _fail(DecodeReason.WRONG_TYPE, "v", "expected an int")
    if value != PROTOCOL_VERSION:
        raise _fail(DecodeReason.BAD_VERSION, "v", f"version {int(value)}, expected 1")
    return PROTOCOL_VERSION


_MODES: Final[Mapping[str, Mode]] = {m.value: m for m in Mode}
_QUICK: Final[Mapping[Callable[[object, str], object], Callable[[object], object]]] = {
    _number: _quick_number,
    _unit_interval: _quick_unit_interval,
    _pressures: _quick_pressures,
}
"""The fast forms of the value checks of :func:`_joint_map` (same result or None)."""
_STATUS_CACHE: dict[int, StatusBits] = {}
_STATUS_CACHE_MAX: Final = 256


def _status_bits(value: int) -> StatusBits:
    """StatusBits(value), the flag objects of the few values a stream carries kept (an
    IntFlag call costs about a microsecond; the cache is bounded against hostile streams)."""
    bits = _STATUS_CACHE.get(value)
    if bits is None:
        bits = StatusBits(value)
        if len(_STATUS_CACHE) < _STATUS_CACHE_MAX:
            _STATUS_CACHE[value] = bits
    return bits


def _set(message: object, name: str, value: object) -> None:
    # Frozen dataclasses normalise their own fields in __post_init__ this way.
    object.__setattr__(message, name, value)


# --- the messages ---


@dataclass(frozen=True, kw_only=True, slots=True)
class StateMessage:
    """A state datagram, cab to controller, sent every sampling period (nominally 50 ms).

    | field  | type                            | unit / range                                  |
    | ------ | ------------------------------- | --------------------------------------------- |
    | epoch  | int                             | 0 .. 2^63-1, the cab's run                    |
    | seq    | int                             | 0 .. 2^32-1, +1 per state in the epoch        |
    | t      | float                           | s, cab monotonic clock, sample instant        |
    | q      | joint -> float                  | joint angle, rad                              |
    | u      | joint -> float                  | valve command the cab applies now (finite)    |
    | status | StatusBits                      | bit field, see `StatusBits` (>= 0)            |
    | p      | joint -> CylinderPressures/None | [cap, rod] chamber pressures, Pa (optional)   |
    | pump   | PumpReading / None              | supply pressure Pa, displacement 0..1 (opt.)  |
    | v      | int                             | protocol version, always 1                    |

    Ints are accepted for the float fields and stored as floats; tuples for `p` values and
    `pump` become `CylinderPressures` / `PumpReading`. Sensor values are only checked to be
    finite: plausibility (a displacement of 1.01, a negative gauge pressure) is for the
    supervisor to judge, not a reason to drop the whole state.
    """

    epoch: int
    seq: int
    t: float
    q: Mapping[str, float]
    u: Mapping[str, float]
    status: StatusBits
    p: Mapping[str, CylinderPressures] | None = None
    pump: PumpReading | None = None
    v: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        _set = object.__setattr__  # (a local: this runs for every message)
        _set(self, "v", _version(self.v))
        _set(self, "epoch", _integer(self.epoch, "epoch", EPOCH_MAX))
        _set(self, "seq", _integer(self.seq, "seq", SEQ_MAX))
        _set(self, "t", _number(self.t, "t"))
        _set(self, "q", _joint_map(self.q, "q", _number))
        _set(self, "u", _joint_map(self.u, "u", _number))
        # Status bits beyond 8 are reserved: kept for forward compatibility, any size.
        _set(self, "status", _status_bits(_integer(self.status, "status", 2**64 - 1)))
        if self.p is not None:
            _set(self, "p", _joint_map(self.p, "p", _pressures))
        if self.pump is not None:
            _set(self, "pump", _pump(self.pump, "pump"))


@dataclass(frozen=True, kw_only=True, slots=True)
class CommandMessage:
    """A command datagram, controller to cab, answering one accepted state.

    | field | type                 | unit / range                                           |
    | ----- | -------------------- | ------------------------------------------------------ |
    | epoch | int                  | 0 .. 2^63-1, the controller's run                      |
    | seq   | int                  | 0 .. 2^32-1, +1 per command in the epoch               |
    | t     | float                | s, controller monotonic clock, send instant            |
    | ack   | (int, int)           | (epoch, seq) of the state this command answers         |
    | mode  | Mode                 | "drive": apply u; "hold": all valves neutral           |
    | u     | joint -> float       | normalised spool command in [-1, 1], + extends         |
    | v     | int                  | protocol version, always 1                             |

    `u` is required (non-empty) for drive; for hold it is optional, stored as an empty map
    when absent, and still validated when given (PROTOCOL.md: wrong types are invalid).
    """

    epoch: int
    seq: int
    t: float
    ack: tuple[int, int]
    mode: Mode
    u: Mapping[str, float] | None = None
    v: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        _set = object.__setattr__  # (a local: this runs for every message)
        _set(self, "v", _version(self.v))
        _set(self, "epoch", _integer(self.epoch, "epoch", EPOCH_MAX))
        _set(self, "seq", _integer(self.seq, "seq", SEQ_MAX))
        _set(self, "t", _number(self.t, "t"))
        ack_epoch, ack_seq = _pair(self.ack, "ack")
        _set(
            self,
            "ack",
            (_integer(ack_epoch, "ack[0]", EPOCH_MAX), _integer(ack_seq, "ack[1]", SEQ_MAX)),
        )
        if not isinstance(self.mode, str):
            raise _fail(DecodeReason.WRONG_TYPE, "mode", "expected a str")
        try:
            mode = _MODES.get(self.mode) or Mode(self.mode)  # (the dict: no enum call)
        except ValueError:
            raise _fail(DecodeReason.BAD_VALUE, "mode", "expected 'drive' or 'hold'") from None
        _set(self, "mode", mode)
        if self.u is None:
            if mode is Mode.DRIVE:
                raise _fail(DecodeReason.MISSING_KEY, "u", "a drive command needs u")
            _set(self, "u", MappingProxyType({}))
        else:
            _set(self, "u", _joint_map(self.u, "u", _unit_interval))
            if mode is Mode.DRIVE and not self.u:
                raise _fail(DecodeReason.BAD_VALUE, "u", "a drive command needs joints")


Message = StateMessage | CommandMessage
"""Either message kind, as returned by `decode`."""


# --- one-pass forms of the constructors' checks (real-time path, issue 13) ---
#
# Each returns the message its class's constructor would build, for arguments of the types
# a stream carries (exact ints, floats, dicts of joint names checked before), checked in one
# pass without the calls and the error paths of the field checks; or None for anything else,
# and the caller then calls the constructor, which builds the same message or raises its
# error. So these accept a subset of what the constructors accept (tested) and never decide
# an error themselves.


def _quick_floats(value: object, low: float, high: float) -> MappingProxyType | None:
    """:func:`_joint_map` of a dict joint -> float in [low, high] (finite), or None."""
    if type(value) is not dict or len(value) > MAX_JOINTS:
        return None
    for name, item in value.items():
        if not (type(name) is str and name in _KNOWN_NAMES and type(item) is float):
            return None
        if not low <= item <= high:  # (NaN fails, infinities fail the finite bounds)
            return None
    return MappingProxyType(dict(value))


_FLOAT_MAX: Final = 1.7976931348623157e308


def state_from_fields(  # noqa: PLR0911 (one pass: every refusal returns at once)
    epoch: object,
    seq: object,
    t: object,
    q: object,
    u: object,
    status: object,
    p: object,
    pump: object,
    v: object,
) -> StateMessage | None:
    """``StateMessage(...)`` of these fields in one pass when they are of a stream's types
    (``pump`` a (p, disp) tuple or None, ``p`` a dict joint -> [cap, rod] list or None),
    else None (then call the constructor). Real-time path (the decoder's)."""
    if not (
        type(v) is int
        and v == PROTOCOL_VERSION
        and type(epoch) is int
        and 0 <= epoch <= EPOCH_MAX
        and type(seq) is int
        and 0 <= seq <= SEQ_MAX
        and type(t) is float
        and -_FLOAT_MAX <= t <= _FLOAT_MAX
        and type(status) is int
        and 0 <= status <= 2**64 - 1
    ):
        return None
    q_map = _quick_floats(q, -_FLOAT_MAX, _FLOAT_MAX)
    u_map = _quick_floats(u, -_FLOAT_MAX, _FLOAT_MAX)
    if q_map is None or u_map is None:
        return None
    p_map = None
    if p is not None:
        if type(p) is not dict or len(p) > MAX_JOINTS:
            return None
        pressures = {}
        for name, item in p.items():
            if not (type(name) is str and name in _KNOWN_NAMES):
                return None
            found = _quick_pressures(item)
            if found is None:
                return None
            pressures[name] = found
        p_map = MappingProxyType(pressures)
    reading = None
    if pump is not None:
        if type(pump) is not tuple or len(pump) != 2:
            return None
        pressure, displacement = pump
        if not (
            type(pressure) is float
            and type(displacement) is float
            and math.isfinite(pressure)
            and math.isfinite(displacement)
        ):
            return None
        reading = PumpReading(pressure, displacement)
    message = _NEW(StateMessage)
    # (through the slots' descriptors: a frozen dataclass refuses plain assignment)
    s = _STATE_SLOTS
    s["epoch"](message, epoch)
    s["seq"](message, seq)
    s["t"](message, t)
    s["q"](message, q_map)
    s["u"](message, u_map)
    s["status"](message, _status_bits(status))
    s["p"](message, p_map)
    s["pump"](message, reading)
    s["v"](message, PROTOCOL_VERSION)
    return message


def command_from_fields(
    epoch: object, seq: object, t: object, ack: object, mode: object, u: object
) -> CommandMessage | None:
    """``CommandMessage(epoch=..., ..., u=u)`` in one pass when the fields are of the types
    a link sends (``ack`` a tuple of two ints, ``mode`` a Mode, ``u`` a dict joint -> float
    or None), else None (then call the constructor). Real-time path (the link's answer)."""
    if not (
        type(epoch) is int
        and 0 <= epoch <= EPOCH_MAX
        and type(seq) is int
        and 0 <= seq <= SEQ_MAX
        and type(t) is float
        and -_FLOAT_MAX <= t <= _FLOAT_MAX
        and type(ack) is tuple
        and len(ack) == 2
        and type(mode) is Mode
    ):
        return None
    ack_epoch, ack_seq = ack
    if not (
        type(ack_epoch) is int
        and 0 <= ack_epoch <= EPOCH_MAX
        and type(ack_seq) is int
        and 0 <= ack_seq <= SEQ_MAX
    ):
        return None
    if u is None:
        if mode is Mode.DRIVE:
            return None
        u_map = MappingProxyType({})
    else:
        u_map = _quick_floats(u, -1.0, 1.0)
        if u_map is None or (mode is Mode.DRIVE and not u_map):
            return None
    message = _NEW(CommandMessage)
    s = _COMMAND_SLOTS
    s["epoch"](message, epoch)
    s["seq"](message, seq)
    s["t"](message, t)
    s["ack"](message, ack)
    s["mode"](message, mode)
    s["u"](message, u_map)
    s["v"](message, PROTOCOL_VERSION)
    return message


_NEW: Final = object.__new__
_STATE_SLOTS: Final = {f: StateMessage.__dict__[f].__set__ for f in StateMessage.__slots__}
_COMMAND_SLOTS: Final = {f: CommandMessage.__dict__[f].__set__ for f in CommandMessage.__slots__}


def check_joint_names(joints: object) -> tuple[str, ...]:
    """Validate a link's configured joint names: a non-empty iterable of distinct names.

    Raises `LocalProtocolError` (a configuration error). Order is kept (for neutral maps).
    """
    if isinstance(joints, str | bytes) or not isinstance(joints, Iterable):
        raise LocalProtocolError("joints must be an iterable of joint names")
    names = tuple(joints)
    try:
        checked = tuple(_joint_name(name, "joints") for name in names)
    except InvalidMessageError as error:
        raise LocalProtocolError(str(error)) from None
    if not checked or len(set(checked)) != len(checked) or len(checked) > MAX_JOINTS:
        raise LocalProtocolError(f"joints must be 1 .. {MAX_JOINTS} distinct names: {checked}")
    return checked


def check_epoch(epoch: object) -> int:
    """Validate an epoch given to a link (int in 0 .. 2^63-1); raises `LocalProtocolError`."""
    try:
        return _integer(epoch, "epoch", EPOCH_MAX)
    except InvalidMessageError as error:
        raise LocalProtocolError(str(error)) from None


def check_duration(value: object, name: str) -> float:
    """Validate a configured duration (s): finite and > 0; raises `LocalProtocolError`."""
    try:
        result = _number(value, name)
    except InvalidMessageError as error:
        raise LocalProtocolError(str(error)) from None
    if result <= 0.0:
        raise LocalProtocolError(f"{name} must be > 0 s, got {result}")
    return result
