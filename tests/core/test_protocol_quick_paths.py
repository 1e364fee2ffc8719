"""The one-pass forms of the message checks (issue 13: the tick's decode and answer) accept
only what the constructors accept and build the very message the constructors build; for
anything else they return None, and the decoder's full path decides as it always did."""

from __future__ import annotations

import struct
from typing import Any

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from revnm.protocol import (
    EPOCH_MAX,
    SEQ_MAX,
    CommandMessage,
    DecodeError,
    DecodeReason,
    InvalidMessageError,
    StateMessage,
    codec,
    decode,
)
from revnm.protocol.messages import Mode, command_from_fields, state_from_fields

FAST = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
JOINTS = ("boom", "arm")

# values a field may carry on the wire or from a caller: valid and not
numbers = (
    st.floats(allow_nan=True, allow_infinity=True)
    | st.integers(-(2**65), 2**65)
    | st.booleans()
    | st.none()
    | st.text(max_size=3)
)
counts = st.integers(-2, 2**64 + 1) | st.sampled_from([0, 1, EPOCH_MAX, SEQ_MAX]) | numbers
names = st.sampled_from([*JOINTS, "bucket", ""]) | st.text(max_size=3)
pairs = st.lists(numbers, min_size=0, max_size=3) | st.tuples(st.floats(), st.floats())
joint_floats = st.tuples(*(st.floats(-3.0, 3.0) for _ in JOINTS)).map(
    lambda v: dict(zip(JOINTS, v, strict=True))
)
joint_pairs = st.lists(st.floats(0.0, 3e7), min_size=2, max_size=2)


def _with_some_wrong(draw: st.DrawFn, valid: dict[str, Any], wrong: dict[str, Any]) -> dict:
    """``valid`` with none, one or a few of its fields replaced by a draw of ``wrong``."""
    fields = dict(valid)
    for name in draw(st.lists(st.sampled_from(sorted(wrong)), max_size=3, unique=True)):
        fields[name] = draw(wrong[name])
    return fields


@st.composite
def state_fields(draw: st.DrawFn) -> dict[str, Any]:
    valid = {
        "epoch": draw(st.integers(0, EPOCH_MAX)),
        "seq": draw(st.integers(0, SEQ_MAX)),
        "t": draw(st.floats(allow_nan=False, allow_infinity=False)),
        "q": draw(joint_floats),
        "u": draw(joint_floats),
        "status": draw(st.integers(0, 2**64 - 1)),
        "p": draw(st.none() | st.dictionaries(st.sampled_from(JOINTS), joint_pairs)),
        "pump": draw(st.none() | st.tuples(st.floats(-1e9, 1e9), st.floats(-1e9, 1e9))),
        "v": 1,
    }
    wrong = {
        "epoch": counts,
        "seq": counts,
        "t": numbers,
        "q": st.dictionaries(names, numbers, max_size=3) | numbers,
        "u": st.dictionaries(names, numbers, max_size=3) | numbers,
        "status": counts,
        "p": st.dictionaries(names, pairs, max_size=3) | numbers,
        "pump": st.tuples(numbers, numbers) | st.lists(numbers, max_size=3) | numbers,
        "v": st.sampled_from([2, True, 1.0, 0]),
    }
    return _with_some_wrong(draw, valid, wrong)


def _constructed(kind: type, **fields: Any) -> object:
    try:
        return kind(**fields)
    except InvalidMessageError as error:
        return ("refused", error.reason, error.path)


@FAST
@given(fields=state_fields())
def test_the_state_form_builds_what_the_constructor_builds_or_nothing(fields: dict) -> None:
    quick = state_from_fields(**fields)
    slow = _constructed(StateMessage, **fields)
    if quick is None:
        return  # the caller then runs the constructor: slow is what it gets
    assert isinstance(slow, StateMessage), slow  # never accepts what the constructor refuses
    assert quick == slow
    for name in ("epoch", "seq", "t", "status", "v"):
        assert type(getattr(quick, name)) is type(getattr(slow, name))
    assert type(quick.q) is type(slow.q) and type(quick.u) is type(slow.u)
    assert all(type(x) is float for x in (*quick.q.values(), *quick.u.values()))
    assert (quick.p is None) == (slow.p is None)
    if quick.p is not None:
        assert type(quick.p) is type(slow.p)
        kinds = zip(quick.p.values(), slow.p.values(), strict=True)
        assert all(type(x) is type(y) for x, y in kinds)
    assert type(quick.pump) is type(slow.pump)


@st.composite
def command_fields(draw: st.DrawFn) -> dict[str, Any]:
    mode = draw(st.sampled_from([Mode.DRIVE, Mode.HOLD]))
    valid = {
        "epoch": draw(st.integers(0, EPOCH_MAX)),
        "seq": draw(st.integers(0, SEQ_MAX)),
        "t": draw(st.floats(allow_nan=False, allow_infinity=False)),
        "ack": (draw(st.integers(0, EPOCH_MAX)), draw(st.integers(0, SEQ_MAX))),
        "mode": mode,
        "u": draw(joint_floats.map(lambda u: {j: x / 3.0 for j, x in u.items()}))
        if mode is Mode.DRIVE
        else draw(st.none() | st.just({})),
    }
    wrong = {
        "epoch": counts,
        "seq": counts,
        "t": numbers,
        "ack": st.tuples(counts, counts) | st.lists(counts, max_size=3) | st.none(),
        "mode": st.sampled_from([Mode.DRIVE, Mode.HOLD, "drive", "hold", "stop", 1]),
        "u": st.none() | st.just({}) | st.dictionaries(names, numbers, max_size=3) | joint_floats,
    }
    return _with_some_wrong(draw, valid, wrong)


@FAST
@given(fields=command_fields())
def test_the_command_form_builds_what_the_constructor_builds_or_nothing(fields: dict) -> None:
    quick = command_from_fields(**fields)
    slow = _constructed(CommandMessage, **fields)
    if quick is None:
        return
    assert isinstance(slow, CommandMessage), slow
    assert quick == slow
    assert type(quick.mode) is Mode and type(quick.u) is type(slow.u)
    assert type(quick.ack) is tuple and type(quick.t) is float


def _full_path(wire: object) -> object:
    """What the decoder made of ``wire`` before the one-pass form (its full path)."""
    original = codec._quick_state
    codec._quick_state = lambda wire: None  # type: ignore[assignment]
    try:
        return codec._message_from_wire(wire)
    except DecodeError as error:
        return ("dropped", error.reason, error.detail)
    finally:
        codec._quick_state = original  # type: ignore[assignment]


def _decoded(wire: object) -> object:
    try:
        return codec._message_from_wire(wire)
    except DecodeError as error:
        return ("dropped", error.reason, error.detail)


@st.composite
def state_wires(draw: st.DrawFn) -> dict[str, Any]:
    fields = draw(state_fields())
    wire: dict[str, Any] = {"v": fields.pop("v"), "type": "state", **fields}
    pump = wire.pop("pump")
    p = wire.pop("p")
    if p is not None and draw(st.booleans()):
        wire["p"] = p
    if isinstance(pump, tuple) and len(pump) == 2 and draw(st.booleans()):
        wire["pump"] = {"p": pump[0], "disp": pump[1]}
    for key in draw(st.lists(st.sampled_from(sorted(wire)), max_size=2, unique=True)):
        del wire[key]  # missing keys
    extra = {
        "type": st.sampled_from(["state", "command", 1]),
        "p": st.none() | numbers,
        "pump": st.none()
        | numbers
        | st.fixed_dictionaries({}, optional={"p": numbers, "disp": numbers, "x": numbers}),
        "future": numbers,
    }
    return _with_some_wrong(draw, wire, extra)


@FAST
@given(wire=state_wires())
def test_the_decoder_decides_every_state_map_as_its_full_path_does(wire: dict) -> None:
    assert _decoded(wire) == _full_path(wire)


def test_a_stream_state_takes_the_one_pass_form_and_bad_ones_do_not() -> None:
    wire = {
        "v": 1,
        "type": "state",
        "epoch": 7,
        "seq": 3,
        "t": 0.15,
        "q": {"boom": 0.1, "arm": -1.7},
        "u": {"boom": 0.0, "arm": 0.25},
        "status": 1,
        "p": {"boom": [8e6, 6e6], "arm": [7e6, 5e6]},
        "pump": {"p": 2.5e7, "disp": 0.5},
    }
    quick = codec._quick_state(wire)
    assert quick is not None and quick == _full_path(wire)
    assert decode(msgpack.packb(wire)) == quick
    for key, bad in [
        ("t", 0),  # an int: the constructor converts it
        ("p", None),  # an explicit nil: the full path names it
        ("pump", {"p": 2.5e7}),  # a missing key
        ("q", {"boom": 0.1, "arm": float("nan")}),
        ("seq", -1),
        ("status", True),
    ]:
        changed = {**wire, key: bad}
        assert codec._quick_state(changed) is None, key
    with pytest.raises(DecodeError) as info:
        codec._message_from_wire({**wire, "p": None})
    assert info.value.detail == "p is nil"


def _full_decode(body: bytes) -> object:
    """What decode made of ``body`` before the one-pass forms (the hooked full path)."""
    original = codec._quick_decode
    codec._quick_decode = lambda body: None  # type: ignore[assignment]
    try:
        return _decoded_bytes(body)
    finally:
        codec._quick_decode = original  # type: ignore[assignment]


def _decoded_bytes(body: bytes) -> object:
    try:
        return decode(body)
    except DecodeError as error:
        return ("dropped", error.reason, error.detail)


@FAST
@given(wire=state_wires())
def test_decode_decides_every_packed_state_as_its_full_path_does(wire: dict) -> None:
    try:
        body = msgpack.packb(wire, use_bin_type=True)
    except (OverflowError, TypeError, ValueError):
        return  # (not packable: ints beyond 64 bits)
    assert _decoded_bytes(body) == _full_decode(body)


def _raw_map(pairs: list[tuple[bytes, bytes]]) -> bytes:
    """A msgpack map of already packed (key, value) pairs, repeated keys allowed."""
    assert len(pairs) < 16
    return bytes([0x80 | len(pairs)]) + b"".join(k + v for k, v in pairs)


def _state_pairs(**replace: bytes) -> list[tuple[bytes, bytes]]:
    pack = msgpack.packb
    fields = {
        "v": pack(1),
        "type": pack("state"),
        "epoch": pack(7),
        "seq": pack(3),
        "t": pack(0.15),
        "q": pack({"boom": 0.1, "arm": -1.7}),
        "u": pack({"boom": 0.0, "arm": 0.25}),
        "status": pack(1),
        "p": pack({"boom": [8e6, 6e6], "arm": [7e6, 5e6]}),
        "pump": pack({"p": 2.5e7, "disp": 0.5}),
    }
    fields.update(replace)
    return [(pack(k), v) for k, v in fields.items()]


def test_what_only_the_hooks_see_is_still_refused() -> None:
    """Repeated keys at any depth, a NaN in a key no check reads, a non-canonical encoding:
    the hook-free form takes none of them, the full path decides as before."""
    pack = msgpack.packb
    good = _raw_map(_state_pairs())
    quick = codec._quick_decode(good)  # the canonical datagram takes the hook-free form
    assert isinstance(quick, StateMessage) and quick == _full_decode(good) == decode(good)
    repeated_top = _raw_map([*_state_pairs(), (pack("seq"), pack(4))])
    repeated_q = _raw_map(
        _state_pairs(
            q=b"\x83"
            + pack("boom")
            + pack(0.1)
            + pack("arm")
            + pack(-1.7)
            + pack("boom")
            + pack(0.2)
        )
    )
    repeated_pump = _raw_map(
        _state_pairs(
            pump=b"\x83"
            + pack("p")
            + pack(2.5e7)
            + pack("disp")
            + pack(0.5)
            + pack("p")
            + pack(1.0)
        )
    )
    for body in (repeated_top, repeated_q, repeated_pump):
        result = _decoded_bytes(body)
        assert result == _full_decode(body)
        assert result[:2] == ("dropped", DecodeReason.DUPLICATE_KEY)
    nan_in_pump = _raw_map(_state_pairs(pump=pack({"p": 2.5e7, "disp": 0.5, "x": float("nan")})))
    result = _decoded_bytes(nan_in_pump)
    assert result == _full_decode(nan_in_pump) and result[1] is DecodeReason.NON_FINITE
    float32_t = _raw_map(_state_pairs(t=b"\xca" + struct.pack(">f", 0.25)))
    accepted = _decoded_bytes(float32_t)
    assert isinstance(accepted, StateMessage) and accepted.t == 0.25
    assert accepted == _full_decode(float32_t)
    trailing = good + b"\x00"
    assert _decoded_bytes(trailing) == ("dropped", DecodeReason.TRAILING_BYTES, "")
