"""The controller's end of the link: freshness, arming and the controller watchdog.

Implements PROTOCOL.md, "Rules": "Freshness at the controller", "Arming" and "Controller
watchdog" (plus the shutdown hold of the last rule). Sans-IO, aioquic-style: the shell feeds
`receive_datagram(data, now)`, sleeps until `get_timer()`, calls `handle_timer(now)`, and
sends whatever bytes it is handed. `now` is the controller's monotonic clock, s; nothing here
reads a clock. Everything that changes the stream mode is in the two tables below.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Mapping
from enum import Enum, StrEnum
from typing import Final

from revnm.protocol.codec import check_key, decode, encode
from revnm.protocol.errors import DecodeError, DecodeReason, LocalProtocolError
from revnm.protocol.events import (
    Armed,
    ControllerEvent,
    DisarmCause,
    Disarmed,
    Dropped,
    DropReason,
    LinkLost,
    LinkResumed,
    SendHold,
    StateAccepted,
    StreamStarted,
)
from revnm.protocol.messages import (
    SEQ_MAX,
    CommandMessage,
    Mode,
    StateMessage,
    StatusBits,
    check_duration,
    check_epoch,
    check_joint_names,
    command_from_fields,
)

__all__ = ["ControllerLink", "StreamMode"]


class StreamMode(StrEnum):
    """Where the controller stands with the cab's state stream."""

    WAITING = "waiting"
    """No state accepted yet."""
    LIVE = "live"
    """A state was accepted less than the watchdog time ago."""
    LOST = "lost"
    """Silent past the watchdog time: holds go out at the nominal period."""


class _Verdict(Enum):
    CHECK_SEQ = "check_seq"
    NEW_STREAM = "new_stream"
    FOREIGN = "foreign"


class _Input(StrEnum):  # (a str's hash: _TRANSITIONS is looked up every tick)
    ACCEPT = "accept"
    SILENCE = "silence"


# (mode, the state's epoch is the current stream's) -> what a decoded state is checked for.
_FRESHNESS: Final[Mapping[tuple[StreamMode, bool], _Verdict]] = {
    (StreamMode.WAITING, False): _Verdict.NEW_STREAM,
    (StreamMode.WAITING, True): _Verdict.NEW_STREAM,  # unreachable (no epoch yet): table total
    (StreamMode.LIVE, True): _Verdict.CHECK_SEQ,
    (StreamMode.LIVE, False): _Verdict.FOREIGN,  # another cab run while ours still talks
    (StreamMode.LOST, True): _Verdict.CHECK_SEQ,  # our cab resumes; old seqs still refused
    (StreamMode.LOST, False): _Verdict.NEW_STREAM,  # silent past the watchdog: follow the new run
}
# (mode, input) -> next mode. Absent pairs leave the mode unchanged.
_TRANSITIONS: Final[Mapping[tuple[StreamMode, _Input], StreamMode]] = {
    (StreamMode.WAITING, _Input.ACCEPT): StreamMode.LIVE,
    (StreamMode.LIVE, _Input.ACCEPT): StreamMode.LIVE,
    (StreamMode.LOST, _Input.ACCEPT): StreamMode.LIVE,
    (StreamMode.LIVE, _Input.SILENCE): StreamMode.LOST,
}

# A state counts towards arming when enable is held and no fault bit is set. Bit 8 (cab
# watchdog) is not in PROTOCOL.md's list: it is added because a tripped cab ignores drive
# until it gets a hold, so an armed controller that kept sending drive would never re-arm it.
_ARMING_REQUIRED: Final = StatusBits.OPERATOR_ENABLE
_ARMING_FORBIDDEN: Final = (
    StatusBits.EMERGENCY_STOP | StatusBits.SENSOR_FAULT | StatusBits.CAB_WATCHDOG
)
_REQUIRED_BITS: Final = int(_ARMING_REQUIRED)
_FORBIDDEN_BITS: Final = int(_ARMING_FORBIDDEN)
# The ack of a hold sent before any state was accepted (a hold is applied whatever it acks).
_NO_STATE_ACK: Final = (0, 0)


def _disarm_cause(status: StatusBits) -> DisarmCause:
    """The most severe reason a status breaks arming (for the log)."""
    if status & StatusBits.EMERGENCY_STOP:
        return DisarmCause.EMERGENCY_STOP
    if status & StatusBits.SENSOR_FAULT:
        return DisarmCause.SENSOR_FAULT
    if status & StatusBits.CAB_WATCHDOG:
        return DisarmCause.CAB_WATCHDOG
    return DisarmCause.ENABLE_RELEASED


class ControllerLink:
    """The controller daemon's protocol state machine (sans-IO).

    Parameters (all times in seconds of the controller's monotonic clock):
        joints: the joint names every state must carry in `q` and `u` (and may in `p`).
        epoch: this controller run's epoch, 0 .. 2^63-1, drawn at random by the caller.
        watchdog: silence after which the link is lost (default 0.25 s).
        arming_count: consecutive good states before `drive` is permitted (default 20).
        period: nominal sampling period, the rate of watchdog holds (default 0.05 s).
        key: the shared authentication key (>= 16 bytes), or None for none.

    Attributes:
        dropped: count of dropped datagrams by reason (`DecodeReason`/`DropReason` values).
        downgraded_drives: drives `command_for` sent as hold because the link was not armed.
        last_command: the last command sent, or None.
    """

    def __init__(
        self,
        joints: Iterable[str],
        epoch: int,
        *,
        watchdog: float = 0.25,
        arming_count: int = 20,
        period: float = 0.05,
        key: bytes | None = None,
    ) -> None:
        self.joints: tuple[str, ...] = check_joint_names(joints)
        self.epoch: int = check_epoch(epoch)
        self.watchdog: float = check_duration(watchdog, "watchdog")
        self.period: float = check_duration(period, "period")
        if isinstance(arming_count, bool) or not isinstance(arming_count, int) or arming_count < 1:
            raise LocalProtocolError(f"arming_count must be an int >= 1, got {arming_count!r}")
        self.arming_count: int = arming_count
        self._key = check_key(key)
        self._joint_set = frozenset(self.joints)

        self.dropped: Counter[str] = Counter()
        self.downgraded_drives = 0
        self.last_command: CommandMessage | None = None

        self._mode = StreamMode.WAITING
        self._stream_epoch: int | None = None
        self._last_state: StateMessage | None = None
        self._last_accepted_at = -math.inf
        self._good_streak = 0
        self._answered_seq: int | None = None  # highest state seq answered in this stream
        self._next_seq = 0
        # Watchdog holds fall on the grid anchor + k * period (absolute deadlines).
        self._hold_anchor = 0.0
        self._hold_index = 0

    # --- read-only view for the shell ---

    @property
    def mode(self) -> StreamMode:
        """The stream mode as of the last call that was given `now`."""
        return self._mode

    @property
    def armed(self) -> bool:
        """True when `drive` is permitted: `arming_count` good states in a row, link live."""
        return self._mode is StreamMode.LIVE and self._good_streak >= self.arming_count

    @property
    def arming_progress(self) -> int:
        """Consecutive good states of the current stream so far (saturates at arming_count)."""
        return self._good_streak

    @property
    def stream_epoch(self) -> int | None:
        """The cab epoch being followed, None before the first accepted state."""
        return self._stream_epoch

    @property
    def last_state(self) -> StateMessage | None:
        """The last accepted state, None before the first."""
        return self._last_state

    # --- inputs ---

    def receive_datagram(self, data: bytes, now: float) -> list[ControllerEvent]:
        """Take one received datagram; return what happened, in order.

        Never raises for any `data`: invalid or unfresh datagrams yield `Dropped` and are
        counted in `dropped`. An accepted state yields `StateAccepted`, preceded by
        `StreamStarted`, `LinkResumed`, `Armed` or `Disarmed` when those apply. Runs every
        tick (real-time path).
        """
        events = self._advance(now)
        try:
            message = decode(data, self._key)
        except DecodeError as error:
            return self._drop(events, error.reason, error.detail)
        if not isinstance(message, StateMessage):
            return self._drop(events, DropReason.UNEXPECTED_KIND, "command")
        verdict = _FRESHNESS[(self._mode, message.epoch == self._stream_epoch)]
        refusal = self._state_refusal(message, verdict)
        if refusal is not None:
            return self._drop(events, *refusal)
        if verdict is _Verdict.NEW_STREAM:  # nothing of the old stream carries over
            events.append(StreamStarted(message.epoch, self._stream_epoch))
            self._stream_epoch = message.epoch
            self._good_streak = 0  # (never armed here anyway: arming needs LIVE)
            self._answered_seq = None
        if self._mode is StreamMode.LOST:
            events.append(LinkResumed(now - self._last_accepted_at))
        self._mode = _TRANSITIONS[(self._mode, _Input.ACCEPT)]
        self._last_state = message
        self._last_accepted_at = now
        events.extend(self._count_towards_arming(message.status))
        events.append(StateAccepted(message, self.armed))
        return events

    def get_timer(self) -> float | None:
        """The next deadline (controller clock, s) at which to call `handle_timer`, or None.

        Live: the instant the link would be lost. Lost: the next watchdog hold.
        """
        if self._mode is StreamMode.LIVE:
            return self._last_accepted_at + self.watchdog
        if self._mode is StreamMode.LOST:
            return self._hold_anchor + self._hold_index * self.period
        return None

    def handle_timer(self, now: float) -> list[ControllerEvent]:
        """Run the watchdog up to `now`; return `LinkLost` / `Disarmed` / `SendHold` events.

        While lost, at most one `SendHold` per call: holds fall on the absolute grid
        (loss instant + k * period, the first right at the loss); ticks missed by an overrun
        are skipped, never sent in a burst. Real-time path.
        """
        events = self._advance(now)
        if self._mode is StreamMode.LOST:
            deadline = self._hold_anchor + self._hold_index * self.period
            if now >= deadline:
                ack = self._hold_ack()
                events.append(SendHold(self._send(Mode.HOLD, ack, None, now), ack))
                self._skip_hold_ticks_until_after(now)
        return events

    # --- outputs ---

    def command_for(
        self,
        state: StateMessage,
        mode: Mode | str,
        u: Mapping[str, float] | None,
        now: float,
    ) -> bytes:
        """The command datagram answering `state` (the answer PROTOCOL.md asks for, once).

        `state` must be an accepted state of the current stream that was not answered yet
        (normally the one from the last `StateAccepted`). A `drive` while the link is not
        armed (or already silent at `now`) is downgraded to `hold` and counted in
        `downgraded_drives`, never raised: neutral is always safe, and the shell may have
        decided on drive before the state that disarmed arrived. For `hold`, `u` is ignored.

        Raises `LocalProtocolError` for a state not accepted or already answered, an unknown
        mode, or a drive `u` that does not name exactly the configured joints or is outside
        [-1, 1] or not finite (the shell should then answer the same state with hold).
        Real-time path.
        """
        if (
            self._last_state is None
            or state.epoch != self._stream_epoch
            or state.seq > self._last_state.seq
        ):
            raise LocalProtocolError("command_for() needs an accepted state of the current stream")
        if self._answered_seq is not None and state.seq <= self._answered_seq:
            raise LocalProtocolError(f"state seq {state.seq} was already answered (or superseded)")
        try:
            command_mode = mode if type(mode) is Mode else Mode(mode)
        except ValueError:
            raise LocalProtocolError(f"mode must be 'drive' or 'hold', got {mode!r}") from None

        if command_mode is Mode.DRIVE:
            if not self.armed or now >= self._last_accepted_at + self.watchdog:
                command_mode = Mode.HOLD
                self.downgraded_drives += 1
            elif u is None or set(u) != self._joint_set:
                raise LocalProtocolError(f"a drive needs u for exactly {self.joints}")
        datagram = self._send(
            command_mode, (state.epoch, state.seq), u if command_mode is Mode.DRIVE else None, now
        )
        self._answered_seq = state.seq
        return datagram

    def hold_datagram(self, now: float) -> bytes:
        """A hold acking the last accepted state (or (0, 0) before any), e.g. before exit.

        PROTOCOL.md: the controller sends hold before it exits on SIGTERM or SIGINT. Does not
        count as the answer to a state.
        """
        return self._send(Mode.HOLD, self._hold_ack(), None, now)

    # --- internals ---

    def _advance(self, now: float) -> list[ControllerEvent]:
        """Apply the silence transition if the watchdog has expired by `now`."""
        if self._mode is not StreamMode.LIVE or now < self._last_accepted_at + self.watchdog:
            return []
        assert self._last_state is not None  # LIVE implies an accepted state
        events: list[ControllerEvent] = [LinkLost(self._last_state, self._last_accepted_at)]
        if self.armed:
            events.append(Disarmed(DisarmCause.LINK_LOST))
        self._mode = _TRANSITIONS[(self._mode, _Input.SILENCE)]
        self._good_streak = 0  # re-arming needs arming_count good states again
        self._hold_anchor = self._last_accepted_at + self.watchdog
        self._hold_index = 0
        return events

    def _skip_hold_ticks_until_after(self, now: float) -> None:
        # The first grid point strictly after now; at least one tick ahead even if rounding
        # puts now a hair before the deadline just served.
        index = max(self._hold_index + 1, math.floor((now - self._hold_anchor) / self.period))
        while self._hold_anchor + index * self.period <= now:
            index += 1
        self._hold_index = index

    def _state_refusal(
        self, state: StateMessage, verdict: _Verdict
    ) -> tuple[DropReason, str] | None:
        """Why a decoded state must be dropped, or None to accept it (PROTOCOL.md, Freshness
        at the controller)."""
        if not self._names_configured_joints(state):
            return DropReason.JOINT_MISMATCH, f"q: {sorted(state.q)}"
        if verdict is _Verdict.FOREIGN:
            return DropReason.FOREIGN_EPOCH, f"epoch {state.epoch}"
        if verdict is _Verdict.CHECK_SEQ:
            assert self._last_state is not None  # CHECK_SEQ implies a current stream
            if state.seq == self._last_state.seq:
                return DropReason.DUPLICATE, f"seq {state.seq}"
            if state.seq < self._last_state.seq:
                return DropReason.STALE, f"seq {state.seq}"
        return None

    def _count_towards_arming(self, status: StatusBits) -> list[ControllerEvent]:
        was_armed = self.armed
        bits = int(status)  # int arithmetic: an IntFlag operation builds a flag object each
        good = (bits & _REQUIRED_BITS) == _REQUIRED_BITS and not bits & _FORBIDDEN_BITS
        if not good:
            self._good_streak = 0
            return [Disarmed(_disarm_cause(status))] if was_armed else []
        self._good_streak = min(self._good_streak + 1, self.arming_count)
        return [Armed()] if self.armed and not was_armed else []

    def _names_configured_joints(self, state: StateMessage) -> bool:
        return (
            state.q.keys() == self._joint_set
            and state.u.keys() == self._joint_set
            # Pressure sensors may be fitted on some joints only.
            and (state.p is None or state.p.keys() <= self._joint_set)
        )

    def _hold_ack(self) -> tuple[int, int]:
        if self._last_state is None:
            return _NO_STATE_ACK
        return (self._last_state.epoch, self._last_state.seq)

    def _send(
        self, mode: Mode, ack: tuple[int, int], u: Mapping[str, float] | None, now: float
    ) -> bytes:
        if self._next_seq > SEQ_MAX:
            raise LocalProtocolError("command seq exhausted: restart with a new epoch")
        # the constructor's checks in one pass for what a tick hands over, else the constructor
        message = command_from_fields(
            self.epoch, self._next_seq, now, ack, mode, u
        ) or CommandMessage(epoch=self.epoch, seq=self._next_seq, t=now, ack=ack, mode=mode, u=u)
        datagram = encode(message, self._key)
        self._next_seq += 1  # only once the datagram exists: seq counts messages sent
        self.last_command = message
        return datagram

    def _drop(
        self, events: list[ControllerEvent], reason: DecodeReason | DropReason, detail: str
    ) -> list[ControllerEvent]:
        self.dropped[reason.value] += 1
        events.append(Dropped(reason, detail))
        return events
