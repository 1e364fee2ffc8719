"""CabLink fed hand-made command datagrams (PROTOCOL.md, Rules: freshness at the cab, cab
watchdog)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import pytest

from revnm.protocol import (
    CabEvent,
    CabLink,
    CabMode,
    CommandApplied,
    CommandMessage,
    Dropped,
    LocalProtocolError,
    StateMessage,
    StatusBits,
    WatchdogCleared,
    WatchdogTripped,
    decode,
    encode,
)

JOINTS = ("boom", "arm")
CAB_EPOCH = 4242
CONTROLLER_EPOCH = 31337
KEY = b"cab-link-test-key-0123"
NEUTRAL = {"boom": 0.0, "arm": 0.0}
DRIVE_U = {"boom": 0.5, "arm": -0.5}
OTHER_U = {"boom": -0.9, "arm": 0.9}


def command_bytes(
    seq: int,
    ack_seq: int,
    *,
    mode: str = "drive",
    epoch: int = CONTROLLER_EPOCH,
    ack_epoch: int = CAB_EPOCH,
    u: dict[str, float] | None = None,
    key: bytes | None = None,
) -> bytes:
    if u is None and mode == "drive":
        u = DRIVE_U
    message = CommandMessage(
        epoch=epoch, seq=seq, t=seq * 0.05, ack=(ack_epoch, ack_seq), mode=mode, u=u
    )
    return encode(message, key)


def hold_bytes(seq: int, ack_seq: int = 0, **kw: Any) -> bytes:
    return command_bytes(seq, ack_seq, mode="hold", **kw)


def send_state(
    cab: CabLink, now: float, status: int = StatusBits.OPERATOR_ENABLE, key: bytes | None = None
) -> StateMessage:
    """What a cab shell does each period: run the watchdog, apply, report."""
    cab.handle_timer(now)
    data = cab.state_datagram(
        t=now, q={"boom": 0.1, "arm": 0.2}, u=dict(cab.valve_command), status=status, now=now
    )
    state = decode(data, key)
    assert isinstance(state, StateMessage)
    return state


def of_type(events: Sequence[CabEvent], kind: type) -> list[Any]:
    return [event for event in events if isinstance(event, kind)]


def reasons(events: Sequence[CabEvent]) -> list[str]:
    return [event.reason for event in of_type(events, Dropped)]


def cab_driving(**options: Any) -> CabLink:
    """A cab that sent states 0..2, got a hold (seq 0) and a drive (seq 1) at t = 0.1."""
    cab = CabLink(JOINTS, CAB_EPOCH, **options)
    key = options.get("key")
    for seq in range(3):
        send_state(cab, seq * 0.05, key=key)
    cab.receive_datagram(hold_bytes(0, key=key), 0.1)
    cab.receive_datagram(command_bytes(1, 2, key=key), 0.1)
    assert cab.mode is CabMode.DRIVING
    return cab


# --- states ---


def test_states_count_from_zero_and_the_last_three_are_remembered() -> None:
    cab = CabLink(JOINTS, CAB_EPOCH)
    seqs = [send_state(cab, k * 0.05).seq for k in range(5)]
    assert seqs == [0, 1, 2, 3, 4]
    assert cab.recent_states == ((CAB_EPOCH, 2), (CAB_EPOCH, 3), (CAB_EPOCH, 4))
    assert cab.last_state is not None and cab.last_state.epoch == CAB_EPOCH


def test_state_carries_every_field_and_the_links_status_bit() -> None:
    cab = CabLink(JOINTS, CAB_EPOCH, key=KEY)
    data = cab.state_datagram(
        t=1.25,
        q={"boom": 0.1, "arm": 0.2},
        u=NEUTRAL,
        status=StatusBits.OPERATOR_ENABLE,
        now=7.0,
        p={"boom": (2e7, 1e6)},
        pump=(3.4e7, 0.25),
    )
    state = decode(data, KEY)
    assert isinstance(state, StateMessage)
    assert state.t == 1.25 and state.p == {"boom": (2e7, 1e6)} and state.pump == (3.4e7, 0.25)
    # A cab that never heard a command is tripped: bit 8 is raised on top of the sensor bits.
    assert state.status == StatusBits.OPERATOR_ENABLE | StatusBits.CAB_WATCHDOG


def test_state_datagram_refuses_misuse() -> None:
    cab = CabLink(JOINTS, CAB_EPOCH)
    good: dict[str, Any] = {"t": 0.0, "q": NEUTRAL, "u": NEUTRAL, "status": 1, "now": 0.0}
    for changes in [
        {"q": {"boom": 0.0}},
        {"u": {**NEUTRAL, "swing": 0.0}},
        {"p": {"swing": (1.0, 1.0)}},
        {"status": 1.0},
        {"status": True},
        {"status": -2},
        {"t": float("inf")},
    ]:
        with pytest.raises(LocalProtocolError):
            cab.state_datagram(**{**good, **changes})
    assert send_state(cab, 0.0).seq == 0  # refusals consumed no seq


# --- commands ---


def test_starts_tripped_and_needs_a_hold_before_drive() -> None:
    cab = CabLink(JOINTS, CAB_EPOCH)
    state = send_state(cab, 0.0)
    assert cab.tripped and cab.status_bits == StatusBits.CAB_WATCHDOG
    assert dict(cab.valve_command) == NEUTRAL
    assert reasons(cab.receive_datagram(command_bytes(0, state.seq), 0.01)) == ["awaiting_hold"]
    events = cab.receive_datagram(hold_bytes(1, state.seq), 0.02)
    assert [type(event) for event in events] == [WatchdogCleared, CommandApplied]
    assert not cab.tripped and cab.mode is CabMode.HOLDING and cab.status_bits == 0
    events = cab.receive_datagram(command_bytes(2, state.seq), 0.03)
    assert of_type(events, CommandApplied) and cab.mode is CabMode.DRIVING
    assert dict(cab.valve_command) == DRIVE_U
    assert cab.last_command is not None and cab.last_command.seq == 2


def test_drive_must_ack_one_of_the_three_most_recent_states() -> None:
    cab = cab_driving()
    for k in range(3, 6):
        send_state(cab, k * 0.05)  # recent: 3, 4, 5
    assert reasons(cab.receive_datagram(command_bytes(2, 2), 0.26)) == ["stale_ack"]
    assert reasons(cab.receive_datagram(command_bytes(3, 6), 0.26)) == ["stale_ack"]  # not sent
    assert of_type(cab.receive_datagram(command_bytes(4, 3), 0.26), CommandApplied)
    assert of_type(cab.receive_datagram(command_bytes(5, 5), 0.26), CommandApplied)
    assert cab.dropped == {"stale_ack": 2}


def test_drive_acking_another_cab_epoch_is_dropped() -> None:
    cab = cab_driving()
    events = cab.receive_datagram(command_bytes(2, 2, ack_epoch=CAB_EPOCH + 1), 0.11)
    assert reasons(events) == ["foreign_ack"]
    assert cab.mode is CabMode.DRIVING  # the last fresh drive stays until the watchdog


def test_drive_seq_must_grow_within_a_controller_epoch() -> None:
    cab = cab_driving()  # applied: hold 0, drive 1
    assert reasons(cab.receive_datagram(command_bytes(1, 2), 0.11)) == ["duplicate"]
    assert reasons(cab.receive_datagram(command_bytes(0, 2), 0.11)) == ["stale"]
    assert of_type(cab.receive_datagram(command_bytes(7, 2), 0.11), CommandApplied)
    assert reasons(cab.receive_datagram(command_bytes(6, 2), 0.11)) == ["stale"]  # reordered
    # A new controller epoch (a restarted daemon) starts its own count, once the one that
    # drove has been silent for the watchdog time (the cab tripped meanwhile: hold first).
    new = CONTROLLER_EPOCH + 1
    assert of_type(cab.receive_datagram(hold_bytes(0, 2, epoch=new), 0.40), CommandApplied)
    assert of_type(cab.receive_datagram(command_bytes(1, 2, epoch=new), 0.41), CommandApplied)
    # ...and the old epoch is still remembered.
    assert reasons(cab.receive_datagram(command_bytes(7, 2), 0.42)) == ["duplicate"]


def test_a_second_live_controller_never_takes_over_the_valves() -> None:
    cab = cab_driving()  # controller epoch E drove at t = 0.1
    other = CONTROLLER_EPOCH + 1
    events = cab.receive_datagram(command_bytes(0, 2, epoch=other, u=OTHER_U), 0.12)
    assert reasons(events) == ["foreign_controller"]
    assert dict(cab.valve_command) == DRIVE_U
    # E goes on driving; the other stays refused as long as E is heard within the watchdog
    for k in range(2, 12):
        now = 0.1 + 0.05 * k
        assert of_type(cab.receive_datagram(command_bytes(k, 2), now), CommandApplied)
        refused = cab.receive_datagram(command_bytes(k, 2, epoch=other, u=OTHER_U), now)
        assert reasons(refused) == ["foreign_controller"]
    # a hold of the other is still applied (neutral is always safe) but does not take over
    assert of_type(cab.receive_datagram(hold_bytes(20, 2, epoch=other), 0.70), CommandApplied)
    assert cab.mode is CabMode.HOLDING
    assert reasons(cab.receive_datagram(command_bytes(21, 2, epoch=other), 0.71)) == [
        "foreign_controller"
    ]
    assert of_type(cab.receive_datagram(command_bytes(12, 2), 0.72), CommandApplied)
    assert cab.dropped == {"foreign_controller": 12}


def test_a_hold_is_always_applied_but_never_lowers_the_bar_for_drives() -> None:
    cab = cab_driving()
    stale_hold = hold_bytes(0, ack_seq=999, ack_epoch=1)  # old seq, ack of nothing sent
    assert of_type(cab.receive_datagram(stale_hold, 0.12), CommandApplied)
    assert cab.mode is CabMode.HOLDING and dict(cab.valve_command) == NEUTRAL
    assert reasons(cab.receive_datagram(command_bytes(1, 2), 0.13)) == ["duplicate"]
    assert of_type(cab.receive_datagram(hold_bytes(10, epoch=5), 0.14), CommandApplied)
    assert cab.dropped == {"duplicate": 1}


def test_drive_naming_other_joints_is_dropped() -> None:
    cab = cab_driving()
    for u in [{"boom": 0.1}, {**DRIVE_U, "swing": 0.0}]:
        assert reasons(cab.receive_datagram(command_bytes(5, 2, u=u), 0.11)) == ["joint_mismatch"]
    # A hold's u is irrelevant: neutral whatever it names.
    assert of_type(
        cab.receive_datagram(command_bytes(6, 2, mode="hold", u={"x": 1}), 0.11), CommandApplied
    )


def test_states_garbage_and_forgeries_are_dropped() -> None:
    cab = cab_driving(key=KEY)
    other = CabLink(JOINTS, 1, key=KEY)
    cab.receive_datagram(other.state_datagram(t=0, q=NEUTRAL, u=NEUTRAL, status=0, now=0), 0.11)
    cab.receive_datagram(command_bytes(5, 2), 0.11)  # unsigned
    cab.receive_datagram(hold_bytes(6, key=b"wrong key but long enough"), 0.11)
    cab.receive_datagram(b"\x00" * 1201, 0.11)
    assert cab.dropped == {"unexpected_kind": 1, "bad_tag": 2, "oversize": 1}
    assert cab.mode is CabMode.DRIVING


# --- watchdog ---


def test_watchdog_trips_250_ms_after_the_last_applied_command() -> None:
    cab = cab_driving()  # last command applied at 0.1
    assert cab.get_timer() == pytest.approx(0.35)
    assert cab.handle_timer(0.3499) == [] and cab.mode is CabMode.DRIVING
    assert cab.handle_timer(0.35) == [WatchdogTripped(silent_since=0.1)]
    assert cab.tripped and dict(cab.valve_command) == NEUTRAL
    assert cab.get_timer() is None and cab.handle_timer(10.0) == []
    state = send_state(cab, 0.36)
    assert state.status & StatusBits.CAB_WATCHDOG
    assert state.u == NEUTRAL


def test_dropped_drives_do_not_feed_the_watchdog() -> None:
    cab = cab_driving()
    for k in range(1, 6):
        cab.receive_datagram(command_bytes(1, 2), 0.1 + k * 0.05)  # duplicates
    assert cab.tripped


def test_after_a_trip_drive_is_applied_only_after_a_hold() -> None:
    cab = cab_driving()
    cab.handle_timer(0.40)
    state = send_state(cab, 0.40)
    events = cab.receive_datagram(command_bytes(10, state.seq), 0.41)
    assert reasons(events) == ["awaiting_hold"] and cab.tripped
    events = cab.receive_datagram(hold_bytes(11, state.seq), 0.42)
    assert of_type(events, WatchdogCleared) and not cab.tripped
    assert send_state(cab, 0.45).status == StatusBits.OPERATOR_ENABLE
    # The refused drive did not raise the bar: seq 10 is still fresh... but older than the
    # hold (11), so only a newer drive is applied.
    assert reasons(cab.receive_datagram(command_bytes(10, state.seq), 0.46)) == ["stale"]
    assert of_type(cab.receive_datagram(command_bytes(12, state.seq), 0.46), CommandApplied)
    assert dict(cab.valve_command) == DRIVE_U


def test_a_late_drive_is_refused_even_if_the_shell_missed_the_timer() -> None:
    cab = cab_driving()
    send_state(cab, 0.15)
    events = cab.receive_datagram(command_bytes(2, 3), 0.36)
    assert [type(event) for event in events] == [WatchdogTripped, Dropped]
    assert reasons(events) == ["awaiting_hold"]


def test_a_trip_found_while_building_a_state_is_reported_next() -> None:
    cab = cab_driving()
    data = cab.state_datagram(t=0.5, q=NEUTRAL, u=NEUTRAL, status=1, now=0.5)
    assert decode(data).status & StatusBits.CAB_WATCHDOG  # type: ignore[union-attr]
    assert cab.handle_timer(0.5) == [WatchdogTripped(silent_since=0.1)]
    assert cab.handle_timer(0.6) == []


def test_holds_feed_the_watchdog() -> None:
    cab = cab_driving()
    for k in range(1, 20):
        cab.receive_datagram(hold_bytes(k + 1), 0.1 + k * 0.2)
    assert cab.mode is CabMode.HOLDING


def test_configurable_watchdog() -> None:
    cab = cab_driving(watchdog=0.5)
    assert cab.handle_timer(0.5999) == []
    assert of_type(cab.handle_timer(0.6), WatchdogTripped)


@pytest.mark.parametrize(
    "options",
    [{"key": b"0123456789abcde"}, {"watchdog": 0}, {"watchdog": float("inf")}],
    ids=repr,
)
def test_bad_configuration_is_local_misuse(options: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        CabLink(JOINTS, CAB_EPOCH, **options)
