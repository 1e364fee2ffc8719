"""The cab's end of the link: state datagrams, command freshness and the cab watchdog.

Implements PROTOCOL.md, "Rules": "Freshness at the cab" and "Cab watchdog", and the state
side of "Keys common to both kinds" (seq +1 per message from 0). Used by the cab computer and
by the HIL emulator standing in for it. Sans-IO, aioquic-style: `now` is the cab's monotonic
clock, s, passed in; nothing here reads a clock. Everything that changes what the valves get
is in the table below.

The cab never depends on the controller being alive: whenever commands stop, the watchdog
brings the valves to neutral on its own.
"""

from __future__ import annotations

import math
from collections import Counter, OrderedDict, deque
from collections.abc import Iterable, Mapping
from enum import Enum, StrEnum
from types import MappingProxyType
from typing import Final

from revnm.protocol.codec import check_key, decode, encode
from revnm.protocol.errors import DecodeError, DecodeReason, LocalProtocolError
from revnm.protocol.events import (
    CabEvent,
    CommandApplied,
    Dropped,
    DropReason,
    WatchdogCleared,
    WatchdogTripped,
)
from revnm.protocol.messages import (
    SEQ_MAX,
    CommandMessage,
    CylinderPressures,
    Mode,
    PumpReading,
    StateMessage,
    StatusBits,
    check_duration,
    check_epoch,
    check_joint_names,
)

__all__ = ["CabLink", "CabMode"]

RECENT_STATES: Final = 3
"""A drive must ack one of this many most recent states (PROTOCOL.md)."""
_REMEMBERED_CONTROLLER_EPOCHS: Final = 16
"""Controller epochs whose last command seq is kept (bounded: restarts must not leak memory).
Forgetting an old epoch is harmless: its commands ack states the cab no longer accepts."""


class CabMode(StrEnum):
    """What the cab applies to its valves."""

    TRIPPED = "tripped"
    """Neutral, status bit 8 raised; drive refused until a hold arrives. Also the start mode:
    a cab that never heard a command is treated like one whose commands stopped."""
    HOLDING = "holding"
    """Neutral; the last applied command was a hold. A fresh drive is applied."""
    DRIVING = "driving"
    """Applying the last fresh drive's `u`."""


class _Input(Enum):
    HOLD = "hold"
    DRIVE = "drive"  # a drive that passed the freshness checks
    SILENCE = "silence"  # no command applied for the watchdog time


# (mode, input) -> next mode. A missing pair means the input is refused in that mode:
# (TRIPPED, DRIVE) is the "hold first after a trip" rule, (TRIPPED, SILENCE) has no effect.
_TRANSITIONS: Final[Mapping[tuple[CabMode, _Input], CabMode]] = {
    (CabMode.TRIPPED, _Input.HOLD): CabMode.HOLDING,
    (CabMode.HOLDING, _Input.HOLD): CabMode.HOLDING,
    (CabMode.DRIVING, _Input.HOLD): CabMode.HOLDING,
    (CabMode.HOLDING, _Input.DRIVE): CabMode.DRIVING,
    (CabMode.DRIVING, _Input.DRIVE): CabMode.DRIVING,
    (CabMode.HOLDING, _Input.SILENCE): CabMode.TRIPPED,
    (CabMode.DRIVING, _Input.SILENCE): CabMode.TRIPPED,
}


class CabLink:
    """The cab computer's (or HIL's) protocol state machine (sans-IO).

    Parameters:
        joints: the machine's actuated joint names; every state and drive names exactly these.
        epoch: this cab run's epoch, 0 .. 2^63-1, drawn at random by the caller.
        watchdog: time without an applied command after which the valves go neutral and
            status bit 8 is raised, s (default 0.25 s = 5 periods).
        key: the shared authentication key (>= 16 bytes), or None for none.

    Shell loop, each sampling period: `handle_timer(now)`, apply `valve_command`, send
    `state_datagram(...)`; on each received datagram: `receive_datagram(data, now)`.

    Attributes:
        dropped: count of dropped datagrams by reason (`DecodeReason`/`DropReason` values).
        last_command: the last command applied, or None.
        last_state: the last state built, or None.
    """

    def __init__(
        self,
        joints: Iterable[str],
        epoch: int,
        *,
        watchdog: float = 0.25,
        key: bytes | None = None,
    ) -> None:
        self.joints: tuple[str, ...] = check_joint_names(joints)
        self.epoch: int = check_epoch(epoch)
        self.watchdog: float = check_duration(watchdog, "watchdog")
        self._key = check_key(key)
        self._joint_set = frozenset(self.joints)
        self._neutral: Mapping[str, float] = MappingProxyType(dict.fromkeys(self.joints, 0.0))

        self.dropped: Counter[str] = Counter()
        self.last_command: CommandMessage | None = None
        self.last_state: StateMessage | None = None

        self._mode = CabMode.TRIPPED
        self._drive_u: Mapping[str, float] = self._neutral
        self._last_applied_at = -math.inf
        self._next_seq = 0
        self._recent_seqs: deque[int] = deque(maxlen=RECENT_STATES)
        self._command_seq_by_epoch: OrderedDict[int, int] = OrderedDict()
        self._driver_epoch: int | None = None  # the controller epoch whose drive was applied
        self._driver_heard_at = -math.inf  # when a command of that epoch was last applied
        self._pending: list[CabEvent] = []  # events raised by state_datagram, delivered later

    # --- read-only view for the shell ---

    @property
    def mode(self) -> CabMode:
        """The valve mode as of the last call that was given `now`."""
        return self._mode

    @property
    def tripped(self) -> bool:
        """True while the watchdog is tripped (valves neutral, bit 8, drive needs a hold)."""
        return self._mode is CabMode.TRIPPED

    @property
    def status_bits(self) -> StatusBits:
        """The status bits this link contributes: CAB_WATCHDOG while tripped."""
        return StatusBits.CAB_WATCHDOG if self._mode is CabMode.TRIPPED else StatusBits(0)

    @property
    def valve_command(self) -> Mapping[str, float]:
        """Normalised spool command per joint to apply now, -1 .. 1 (all 0.0 unless driving).

        Reflects the last call given `now`: call `handle_timer(now)` before reading it.
        """
        return self._drive_u if self._mode is CabMode.DRIVING else self._neutral

    @property
    def recent_states(self) -> tuple[tuple[int, int], ...]:
        """(epoch, seq) of the states a drive may ack, oldest first (at most 3)."""
        return tuple((self.epoch, seq) for seq in self._recent_seqs)

    # --- inputs ---

    def receive_datagram(self, data: bytes, now: float) -> list[CabEvent]:
        """Take one received datagram; return what happened, in order.

        Never raises for any `data`. A hold is always applied once authenticated and decoded;
        a drive only when it names exactly the joints, acks this epoch and one of the 3 most
        recent states, has a seq above the last applied command's of its controller epoch,
        the watchdog is not tripped, and it comes from the controller epoch that drives, or
        that one has been silent for the watchdog time (a second live controller, e.g. a
        daemon started twice, never takes over the valves). Real-time path.
        """
        events = self._take_pending()
        events.extend(self._advance(now))
        try:
            message = decode(data, self._key)
        except DecodeError as error:
            return self._drop(events, error.reason, error.detail)
        if not isinstance(message, CommandMessage):
            return self._drop(events, DropReason.UNEXPECTED_KIND, "state")
        if message.mode is Mode.HOLD:
            return self._apply(events, message, _Input.HOLD, now)
        refusal = self._drive_refusal(message, now)
        if refusal is not None:
            return self._drop(events, *refusal)
        return self._apply(events, message, _Input.DRIVE, now)

    def get_timer(self) -> float | None:
        """The instant (cab clock, s) the watchdog trips unless a command is applied first.

        None while tripped (nothing left to time out).
        """
        if self._mode is CabMode.TRIPPED:
            return None
        return self._last_applied_at + self.watchdog

    def handle_timer(self, now: float) -> list[CabEvent]:
        """Run the watchdog up to `now`; returns `WatchdogTripped` when it trips. Real-time path."""
        events = self._take_pending()
        events.extend(self._advance(now))
        return events

    # --- outputs ---

    def state_datagram(
        self,
        *,
        t: float,
        q: Mapping[str, float],
        u: Mapping[str, float],
        status: int,
        now: float,
        p: Mapping[str, CylinderPressures | tuple[float, float]] | None = None,
        pump: PumpReading | tuple[float, float] | None = None,
    ) -> bytes:
        """Build the next state datagram (seq +1 from 0) and remember it for acks.

        `t` is the sample instant (s, cab clock; may be simulated time in a lockstep HIL),
        `now` the cab's monotonic clock (s) for the watchdog, `q` joint angles (rad), `u` the
        valve command applied now, `status` the sensor bits (1, 2, 4); the link ORs in bit 8
        while tripped. `p` per joint (cap Pa, rod Pa), `pump` (supply Pa, displacement 0..1).
        Should the watchdog trip here, its event is returned by the next `handle_timer` or
        `receive_datagram`. Raises `LocalProtocolError` for values PROTOCOL.md forbids, joints
        other than the configured ones, or an exhausted seq. Real-time path.
        """
        self._pending.extend(self._advance(now))
        if self._next_seq > SEQ_MAX:
            raise LocalProtocolError("state seq exhausted: restart with a new epoch")
        if q.keys() != self._joint_set or u.keys() != self._joint_set:
            raise LocalProtocolError(f"q and u must name exactly {self.joints}")
        if p is not None and not p.keys() <= self._joint_set:
            raise LocalProtocolError(f"p names joints outside {self.joints}")
        if isinstance(status, bool) or not isinstance(status, int) or status < 0:
            raise LocalProtocolError(f"status must be an int >= 0, got {status!r}")
        message = StateMessage(
            epoch=self.epoch,
            seq=self._next_seq,
            t=t,
            q=q,
            u=u,
            status=int(status) | int(self.status_bits),  # ints: IntFlag would wrap negatives
            p=p,
            pump=pump,
        )
        datagram = encode(message, self._key)
        self._next_seq += 1  # only once the datagram exists: seq counts messages sent
        self._recent_seqs.append(message.seq)
        self.last_state = message
        return datagram

    # --- internals ---

    def _advance(self, now: float) -> list[CabEvent]:
        """Apply the silence transition if no command was applied for the watchdog time."""
        if self._mode is CabMode.TRIPPED or now < self._last_applied_at + self.watchdog:
            return []
        self._mode = _TRANSITIONS[(self._mode, _Input.SILENCE)]
        self._drive_u = self._neutral
        return [WatchdogTripped(self._last_applied_at)]

    def _drive_refusal(self, drive: CommandMessage, now: float) -> tuple[DropReason, str] | None:
        """Why a decoded drive must not be applied now, or None when it may (PROTOCOL.md,
        Freshness at the cab and Cab watchdog; the second live controller: see
        `receive_datagram`)."""
        ack_epoch, ack_seq = drive.ack
        if drive.u.keys() != self._joint_set:
            return DropReason.JOINT_MISMATCH, f"u: {sorted(drive.u)}"
        if ack_epoch != self.epoch:
            return DropReason.FOREIGN_ACK, f"ack epoch {ack_epoch}"
        if ack_seq not in self._recent_seqs:
            return DropReason.STALE_ACK, f"ack seq {ack_seq}"
        last_seq = self._command_seq_by_epoch.get(drive.epoch)
        if last_seq is not None and drive.seq <= last_seq:
            reason = DropReason.DUPLICATE if drive.seq == last_seq else DropReason.STALE
            return reason, f"seq {drive.seq}"
        if (self._mode, _Input.DRIVE) not in _TRANSITIONS:
            return DropReason.AWAITING_HOLD, f"seq {drive.seq}"
        return self._second_controller(drive, now)

    def _second_controller(
        self, drive: CommandMessage, now: float
    ) -> tuple[DropReason, str] | None:
        """A drive of another controller epoch while the one that drives is live."""
        driver = self._driver_epoch
        if driver not in (None, drive.epoch) and now < self._driver_heard_at + self.watchdog:
            return DropReason.FOREIGN_CONTROLLER, f"epoch {drive.epoch} while {driver} drives"
        return None

    def _apply(
        self, events: list[CabEvent], command: CommandMessage, kind: _Input, now: float
    ) -> list[CabEvent]:
        previous = self._mode
        self._mode = _TRANSITIONS[(previous, kind)]
        self._drive_u = command.u if kind is _Input.DRIVE else self._neutral
        self._last_applied_at = now
        self.last_command = command
        self._remember_command_seq(command.epoch, command.seq)
        if kind is _Input.DRIVE:
            self._driver_epoch = command.epoch
        if command.epoch == self._driver_epoch:
            self._driver_heard_at = now
        if previous is CabMode.TRIPPED:
            events.append(WatchdogCleared(command))
        events.append(CommandApplied(command))
        return events

    def _remember_command_seq(self, controller_epoch: int, seq: int) -> None:
        # max(): a hold is applied even when reordered, but must not lower the bar for drives.
        previous = self._command_seq_by_epoch.pop(controller_epoch, seq)
        self._command_seq_by_epoch[controller_epoch] = max(previous, seq)
        if len(self._command_seq_by_epoch) > _REMEMBERED_CONTROLLER_EPOCHS:
            self._command_seq_by_epoch.popitem(last=False)

    def _take_pending(self) -> list[CabEvent]:
        events, self._pending = self._pending, []
        return events

    def _drop(
        self, events: list[CabEvent], reason: DecodeReason | DropReason, detail: str
    ) -> list[CabEvent]:
        self.dropped[reason.value] += 1
        events.append(Dropped(reason, detail))
        return events
