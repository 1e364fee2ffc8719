"""ControllerLink fed hand-made state datagrams (PROTOCOL.md, Rules: freshness at the
controller, arming, controller watchdog)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import pytest

from revnm.protocol import (
    Armed,
    CommandMessage,
    ControllerEvent,
    ControllerLink,
    DisarmCause,
    Disarmed,
    Dropped,
    InvalidMessageError,
    LinkLost,
    LinkResumed,
    LocalProtocolError,
    Mode,
    SendHold,
    StateAccepted,
    StateMessage,
    StatusBits,
    StreamMode,
    StreamStarted,
    decode,
    encode,
)

JOINTS = ("boom", "arm", "bucket")
CAB_EPOCH = 0x1234_5678_9ABC
CONTROLLER_EPOCH = 0x0FED_CBA9
KEY = b"controller-link-test-key"
ENABLED = StatusBits.OPERATOR_ENABLE
DRIVE_U = {"boom": 0.5, "arm": -0.25, "bucket": 0.0}


def state_bytes(
    seq: int,
    *,
    epoch: int = CAB_EPOCH,
    status: int = ENABLED,
    key: bytes | None = None,
    **changes: Any,
) -> bytes:
    fields: dict[str, Any] = {
        "epoch": epoch,
        "seq": seq,
        "t": seq * 0.05,
        "q": dict.fromkeys(JOINTS, 0.1),
        "u": dict.fromkeys(JOINTS, 0.0),
        "status": status,
    }
    fields.update(changes)
    return encode(StateMessage(**fields), key)


def link(**options: Any) -> ControllerLink:
    return ControllerLink(JOINTS, CONTROLLER_EPOCH, **options)


def of_type(events: Sequence[ControllerEvent], kind: type) -> list[Any]:
    return [event for event in events if isinstance(event, kind)]


def accepted(events: Sequence[ControllerEvent]) -> StateAccepted:
    (event,) = of_type(events, StateAccepted)
    return event


def feed(controller: ControllerLink, seqs: range, start: float = 0.0, **kw: Any) -> list[Any]:
    """States at the nominal period, each answered; returns all events."""
    events: list[Any] = []
    for seq in seqs:
        now = start + (seq - seqs.start) * 0.05
        new = controller.receive_datagram(state_bytes(seq, **kw), now)
        events.extend(new)
        for event in of_type(new, StateAccepted):
            controller.command_for(event.state, "drive", DRIVE_U, now)
    return events


# --- streams and freshness ---


def test_first_state_starts_a_stream() -> None:
    controller = link()
    events = controller.receive_datagram(state_bytes(5), now=10.0)
    assert events[0] == StreamStarted(epoch=CAB_EPOCH, previous_epoch=None)
    assert accepted(events).state.seq == 5 and not accepted(events).armed
    assert controller.mode is StreamMode.LIVE
    assert controller.stream_epoch == CAB_EPOCH


def test_duplicate_and_stale_states_are_dropped_and_counted() -> None:
    controller = link()
    controller.receive_datagram(state_bytes(10), 0.0)
    assert controller.receive_datagram(state_bytes(10), 0.01) == [
        Dropped(reason="duplicate", detail="seq 10")  # type: ignore[arg-type]
    ]
    assert of_type(controller.receive_datagram(state_bytes(9), 0.02), Dropped)[0].reason == "stale"
    assert of_type(controller.receive_datagram(state_bytes(12), 0.03), StateAccepted)
    assert of_type(controller.receive_datagram(state_bytes(11), 0.04), Dropped)  # reordered
    assert controller.dropped == {"duplicate": 1, "stale": 2}
    assert controller.last_state is not None and controller.last_state.seq == 12


def test_foreign_epoch_is_dropped_while_live_and_followed_after_silence() -> None:
    controller = link()
    controller.receive_datagram(state_bytes(3), 0.0)
    assert of_type(controller.receive_datagram(state_bytes(0, epoch=77), 0.1), Dropped)
    assert of_type(controller.receive_datagram(state_bytes(0, epoch=77), 0.2499), Dropped)
    assert controller.dropped["foreign_epoch"] == 2
    events = controller.receive_datagram(state_bytes(0, epoch=77), 0.25)
    # The lost link is reported even though the shell never called handle_timer.
    assert [type(event) for event in events] == [
        LinkLost,
        StreamStarted,
        LinkResumed,
        StateAccepted,
    ]
    assert events[1] == StreamStarted(epoch=77, previous_epoch=CAB_EPOCH)
    assert events[2] == LinkResumed(silent_for=0.25)
    assert controller.stream_epoch == 77


def test_old_seq_of_the_current_epoch_stays_dropped_after_silence() -> None:
    controller = link()
    controller.receive_datagram(state_bytes(8), 0.0)
    assert of_type(controller.receive_datagram(state_bytes(8), 5.0), Dropped)[0].reason == (
        "duplicate"
    )
    events = controller.receive_datagram(state_bytes(9), 5.1)
    assert of_type(events, LinkResumed) and of_type(events, StateAccepted)
    assert not of_type(events, StreamStarted)


def test_commands_joint_mismatches_and_garbage_are_dropped() -> None:
    controller = link()
    hold = CommandMessage(epoch=1, seq=0, t=0.0, ack=(1, 1), mode="hold")
    controller.receive_datagram(encode(hold), 0.0)
    controller.receive_datagram(state_bytes(0, q={"boom": 0.0, "arm": 0.0}), 0.0)
    controller.receive_datagram(
        state_bytes(0, u={"boom": 0.0, "arm": 0.0, "bucket": 0.0, "swing": 0.0}), 0.0
    )
    controller.receive_datagram(state_bytes(0, p={"swing": (1.0, 2.0)}), 0.0)
    controller.receive_datagram(b"\xc1garbage", 0.0)
    controller.receive_datagram(b"", 0.0)
    assert controller.dropped == {"unexpected_kind": 1, "joint_mismatch": 3, "not_msgpack": 2}
    assert controller.mode is StreamMode.WAITING
    # Pressures on some joints only are fine.
    assert of_type(
        controller.receive_datagram(state_bytes(0, p={"boom": (1, 2)}), 0.0), StateAccepted
    )


def test_with_a_key_unsigned_and_forged_states_are_dropped() -> None:
    controller = link(key=KEY)
    controller.receive_datagram(state_bytes(0), 0.0)
    controller.receive_datagram(state_bytes(1, key=b"another key, 16+ bytes"), 0.0)
    assert controller.dropped == {"bad_tag": 2}
    assert of_type(controller.receive_datagram(state_bytes(2, key=KEY), 0.0), StateAccepted)
    assert decode(controller.hold_datagram(0.0), KEY).mode is Mode.HOLD


# --- arming ---


def test_arms_after_exactly_20_good_states() -> None:
    controller = link()
    events = feed(controller, range(19))
    assert not controller.armed and controller.arming_progress == 19
    assert not of_type(events, Armed)
    events = controller.receive_datagram(state_bytes(19), 0.95)
    assert [type(event) for event in events] == [Armed, StateAccepted]
    assert accepted(events).armed and controller.armed
    datagram = controller.command_for(accepted(events).state, "drive", DRIVE_U, 0.95)
    command = decode(datagram)
    assert isinstance(command, CommandMessage)
    assert command.mode is Mode.DRIVE and dict(command.u) == DRIVE_U
    # 19 drives were asked for before arming: each went out as hold.
    assert controller.downgraded_drives == 19


@pytest.mark.parametrize(
    ("status", "cause"),
    [
        (0, DisarmCause.ENABLE_RELEASED),
        (ENABLED | StatusBits.EMERGENCY_STOP, DisarmCause.EMERGENCY_STOP),
        (ENABLED | StatusBits.SENSOR_FAULT, DisarmCause.SENSOR_FAULT),
        (ENABLED | StatusBits.CAB_WATCHDOG, DisarmCause.CAB_WATCHDOG),
        (StatusBits.EMERGENCY_STOP, DisarmCause.EMERGENCY_STOP),
    ],
)
def test_a_bad_state_disarms_and_rearming_needs_20_again(status: int, cause: DisarmCause) -> None:
    controller = link()
    feed(controller, range(25))
    assert controller.armed
    events = controller.receive_datagram(state_bytes(25, status=status), 1.25)
    assert events[0] == Disarmed(cause) and not accepted(events).armed
    hold = decode(controller.command_for(accepted(events).state, "drive", DRIVE_U, 1.25))
    assert isinstance(hold, CommandMessage) and hold.mode is Mode.HOLD
    feed(controller, range(26, 45), start=1.3)
    assert not controller.armed  # 19 good states
    feed(controller, range(45, 46), start=2.25)
    assert controller.armed


def test_reserved_status_bits_do_not_affect_arming() -> None:
    controller = link()
    feed(controller, range(20), status=ENABLED | 0x100)
    assert controller.armed


def test_a_bad_state_before_arming_restarts_the_count() -> None:
    controller = link()
    feed(controller, range(19))
    feed(controller, range(19, 20), status=ENABLED | StatusBits.SENSOR_FAULT)
    feed(controller, range(20, 39))
    assert not controller.armed and controller.arming_progress == 19
    feed(controller, range(39, 40))
    assert controller.armed


def test_dropped_datagrams_do_not_break_the_count() -> None:
    controller = link()
    for seq in range(20):
        controller.receive_datagram(b"noise", seq * 0.05)
        controller.receive_datagram(state_bytes(seq), seq * 0.05)
        controller.receive_datagram(state_bytes(seq), seq * 0.05)  # duplicate
    assert controller.armed


def test_a_new_stream_starts_unarmed() -> None:
    controller = link()
    feed(controller, range(30))
    events = controller.receive_datagram(state_bytes(0, epoch=99), 1.45 + 0.25 + 1e-9)
    assert of_type(events, StreamStarted) and not accepted(events).armed
    assert controller.arming_progress == 1


# --- commands ---


def test_commands_carry_own_epoch_seq_and_ack() -> None:
    controller = link(key=KEY)
    first = accepted(controller.receive_datagram(state_bytes(7, key=KEY), 0.0)).state
    one = decode(controller.command_for(first, "hold", None, 0.001), KEY)
    second = accepted(controller.receive_datagram(state_bytes(8, key=KEY), 0.05)).state
    two = decode(controller.command_for(second, Mode.HOLD, DRIVE_U, 0.051), KEY)
    assert isinstance(one, CommandMessage) and isinstance(two, CommandMessage)
    assert (one.epoch, one.seq, one.ack, one.t) == (CONTROLLER_EPOCH, 0, (CAB_EPOCH, 7), 0.001)
    assert (two.epoch, two.seq, two.ack) == (CONTROLLER_EPOCH, 1, (CAB_EPOCH, 8))
    assert dict(two.u) == {}  # a hold carries no command
    assert controller.last_command == two


def test_command_for_refuses_misuse() -> None:
    controller = link()
    never = StateMessage(
        epoch=CAB_EPOCH,
        seq=0,
        t=0,
        q=dict.fromkeys(JOINTS, 0),
        u=dict.fromkeys(JOINTS, 0),
        status=1,
    )
    with pytest.raises(LocalProtocolError, match="accepted"):
        controller.command_for(never, "hold", None, 0.0)
    feed(controller, range(20))
    state = controller.last_state
    assert state is not None
    with pytest.raises(LocalProtocolError, match="already answered"):
        controller.command_for(state, "hold", None, 1.0)
    newer = accepted(controller.receive_datagram(state_bytes(20), 1.0)).state
    with pytest.raises(LocalProtocolError, match="mode"):
        controller.command_for(newer, "park", None, 1.0)
    with pytest.raises(LocalProtocolError, match="exactly"):
        controller.command_for(newer, "drive", {"boom": 0.1}, 1.0)
    with pytest.raises(LocalProtocolError, match="exactly"):
        controller.command_for(newer, "drive", None, 1.0)
    with pytest.raises(InvalidMessageError):
        controller.command_for(newer, "drive", {**DRIVE_U, "boom": float("nan")}, 1.0)
    with pytest.raises(InvalidMessageError):
        controller.command_for(newer, "drive", {**DRIVE_U, "boom": 1.5}, 1.0)
    # After the refusals the state can still be answered, and seq did not skip.
    command = decode(controller.command_for(newer, "drive", DRIVE_U, 1.0))
    assert isinstance(command, CommandMessage)
    assert command.mode is Mode.DRIVE and command.seq == 20


def test_an_older_unanswered_state_may_be_answered_but_not_after_a_newer_one() -> None:
    controller = link()
    first = accepted(controller.receive_datagram(state_bytes(0), 0.0)).state
    second = accepted(controller.receive_datagram(state_bytes(1), 0.01)).state
    controller.command_for(first, "hold", None, 0.02)
    controller.command_for(second, "hold", None, 0.03)
    with pytest.raises(LocalProtocolError):
        controller.command_for(first, "hold", None, 0.04)


def test_drive_is_downgraded_once_the_link_is_silent_at_now() -> None:
    controller = link()
    feed(controller, range(19))
    state = accepted(controller.receive_datagram(state_bytes(19), 0.95)).state
    command = decode(controller.command_for(state, "drive", DRIVE_U, 0.95 + 0.25))
    assert isinstance(command, CommandMessage) and command.mode is Mode.HOLD


def test_hold_datagram_before_any_state_acks_zero() -> None:
    controller = link()
    hold = decode(controller.hold_datagram(3.0))
    assert isinstance(hold, CommandMessage)
    assert hold.mode is Mode.HOLD and hold.ack == (0, 0) and hold.seq == 0


# --- controller watchdog ---


def holds(events: Sequence[ControllerEvent]) -> list[SendHold]:
    return of_type(events, SendHold)


def test_link_lost_after_the_watchdog_then_holds_at_the_nominal_period() -> None:
    controller = link()
    feed(controller, range(30))  # armed; last state at 1.45
    last_seq = 29
    lost_at = controller.get_timer()
    assert lost_at == pytest.approx(1.45 + 0.25)
    assert controller.handle_timer(lost_at - 1e-6) == []
    events = controller.handle_timer(lost_at)
    assert [type(event) for event in events] == [LinkLost, Disarmed, SendHold]
    assert events[0].last_state.seq == last_seq and events[0].silent_since == pytest.approx(1.45)
    assert events[1] == Disarmed(DisarmCause.LINK_LOST)
    assert not controller.armed and controller.mode is StreamMode.LOST
    sent_at = [lost_at]
    for _ in range(10):
        deadline = controller.get_timer()
        assert deadline is not None
        assert controller.handle_timer(deadline - 1e-6) == []
        (hold,) = holds(controller.handle_timer(deadline))
        sent_at.append(deadline)
        command = decode(hold.datagram)
        assert isinstance(command, CommandMessage)
        assert command.mode is Mode.HOLD and command.ack == (CAB_EPOCH, last_seq) == hold.ack
    # Absolute deadlines: the loss instant plus k periods, no drift.
    assert sent_at == pytest.approx([1.70 + k * 0.05 for k in range(11)])


def test_an_overrun_skips_ticks_and_never_bursts() -> None:
    controller = link()
    feed(controller, range(5))  # last state at 0.20: lost at 0.45
    assert len(holds(controller.handle_timer(0.45))) == 1
    # The shell stalls for 0.32 s, past six deadlines: one hold, then back on the grid.
    assert len(holds(controller.handle_timer(0.77))) == 1
    assert controller.handle_timer(0.77) == []
    assert controller.get_timer() == pytest.approx(0.80)
    assert controller.handle_timer(0.7999) == []
    assert len(holds(controller.handle_timer(0.80))) == 1
    assert controller.get_timer() == pytest.approx(0.85)


def test_holds_stop_and_rearming_restarts_when_states_resume() -> None:
    controller = link()
    feed(controller, range(25))  # armed, last state at 1.20
    controller.handle_timer(1.45)
    controller.handle_timer(1.50)
    events = controller.receive_datagram(state_bytes(40), 2.0)
    assert events[0] == LinkResumed(silent_for=pytest.approx(0.80))
    assert not accepted(events).armed and controller.arming_progress == 1
    assert controller.get_timer() == pytest.approx(2.25)
    assert holds(controller.handle_timer(2.1)) == []
    feed(controller, range(41, 60), start=2.05)
    assert controller.armed


def test_no_timer_before_the_first_state() -> None:
    controller = link()
    assert controller.get_timer() is None
    assert controller.handle_timer(100.0) == []


def test_configurable_watchdog_period_and_arming_count() -> None:
    controller = link(watchdog=0.5, period=0.1, arming_count=3)
    feed(controller, range(3))
    assert controller.armed
    assert controller.handle_timer(0.10 + 0.499) == []
    assert len(holds(controller.handle_timer(0.60))) == 1
    assert controller.get_timer() == pytest.approx(0.70)


@pytest.mark.parametrize(
    "options",
    [
        {"key": b"too short"},
        {"watchdog": 0.0},
        {"period": -0.05},
        {"watchdog": float("nan")},
        {"arming_count": 0},
        {"arming_count": 2.0},
    ],
    ids=repr,
)
def test_bad_configuration_is_local_misuse(options: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        link(**options)


@pytest.mark.parametrize(
    ("joints", "epoch"),
    [((), 1), (("boom", "boom"), 1), ("boom", 1), (("boom", 2), 1), (JOINTS, -1), (JOINTS, 2**63)],
    ids=repr,
)
def test_bad_joints_or_epoch_is_local_misuse(joints: Any, epoch: int) -> None:
    with pytest.raises(LocalProtocolError):
        ControllerLink(joints, epoch)
