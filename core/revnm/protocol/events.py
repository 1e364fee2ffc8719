"""Events the two link state machines hand to their shells, and the links' drop reasons.

Implements the reporting side of PROTOCOL.md, "Rules" (freshness, arming, watchdogs) and
"Encoding" ("every invalid or dropped datagram is counted (by reason)"). Events are frozen
dataclasses, h11-style: the shell matches on their type and never mutates them.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from revnm.protocol.errors import DecodeReason
from revnm.protocol.messages import CommandMessage, StateMessage

__all__ = [
    "Armed",
    "CabEvent",
    "CommandApplied",
    "ControllerEvent",
    "DisarmCause",
    "Disarmed",
    "DropReason",
    "Dropped",
    "LinkLost",
    "LinkResumed",
    "SendHold",
    "StateAccepted",
    "StreamStarted",
    "WatchdogCleared",
    "WatchdogTripped",
]


class DropReason(StrEnum):
    """Why a link dropped a datagram that decoded fine (the codec's reasons are `DecodeReason`).

    Values are the keys of the links' `dropped` counters, next to the `DecodeReason` values.
    """

    UNEXPECTED_KIND = "unexpected_kind"
    """A command reached the controller, or a state reached the cab."""
    JOINT_MISMATCH = "joint_mismatch"
    """`q`/`u` do not name exactly the configured joints (or `p` names an unknown one)."""
    DUPLICATE = "duplicate"
    """Same epoch and the same seq as the last accepted message."""
    STALE = "stale"
    """Same epoch and a lower seq than the last accepted message (reordered or replayed)."""
    FOREIGN_EPOCH = "foreign_epoch"
    """Controller: a state of another epoch while the current stream is live."""
    FOREIGN_ACK = "foreign_ack"
    """Cab: a drive whose ack names another cab epoch (an earlier run of the cab)."""
    STALE_ACK = "stale_ack"
    """Cab: a drive whose ack is not one of the 3 most recent states sent."""
    AWAITING_HOLD = "awaiting_hold"
    """Cab: a fresh drive refused because the watchdog tripped and no hold came since."""
    FOREIGN_CONTROLLER = "foreign_controller"
    """Cab: a drive of another controller epoch while the one that drives is live (its last
    command applied within the watchdog time)."""


class DisarmCause(StrEnum):
    """Why the controller's arming count was reset while it was armed."""

    ENABLE_RELEASED = "enable_released"
    EMERGENCY_STOP = "emergency_stop"
    SENSOR_FAULT = "sensor_fault"
    CAB_WATCHDOG = "cab_watchdog"
    LINK_LOST = "link_lost"


@dataclass(frozen=True, slots=True)
class Dropped:
    """A datagram was dropped and counted; `detail` is short text for a debug log."""

    reason: DecodeReason | DropReason
    detail: str = ""


# --- controller side ---


@dataclass(frozen=True, slots=True)
class StreamStarted:
    """The controller follows a new cab epoch (first contact, or after the old one fell silent).

    PROTOCOL.md asks for this to be logged.
    """

    epoch: int
    previous_epoch: int | None


@dataclass(frozen=True, slots=True)
class StateAccepted:
    """A fresh state of the current stream; answer it with exactly one `command_for`.

    `armed` says whether `drive` is permitted now (20 consecutive good states, link live).
    """

    state: StateMessage
    armed: bool


@dataclass(frozen=True, slots=True)
class Armed:
    """The arming count was reached: `drive` is permitted from this state on."""


@dataclass(frozen=True, slots=True)
class Disarmed:
    """The controller was armed and no longer is: answer with `hold` until armed again."""

    cause: DisarmCause


@dataclass(frozen=True, slots=True)
class LinkLost:
    """No valid state for the watchdog time: stop the trajectory clock; holds follow.

    `silent_since` is the controller-clock time (s) the last state was accepted.
    """

    last_state: StateMessage
    silent_since: float


@dataclass(frozen=True, slots=True)
class LinkResumed:
    """States arrive again after `LinkLost`; `silent_for` is the gap, s (controller clock)."""

    silent_for: float


@dataclass(frozen=True, slots=True)
class SendHold:
    """A watchdog hold is due: send `datagram` (it acks `ack`, the last accepted state)."""

    datagram: bytes
    ack: tuple[int, int]


# --- cab side ---


@dataclass(frozen=True, slots=True)
class CommandApplied:
    """A command is now in force: a hold (always) or a fresh drive."""

    command: CommandMessage


@dataclass(frozen=True, slots=True)
class WatchdogTripped:
    """No command applied for the watchdog time: valves neutral, status bit 8 raised.

    `silent_since` is the cab-clock time (s) the last command was applied.
    """

    silent_since: float


@dataclass(frozen=True, slots=True)
class WatchdogCleared:
    """A hold arrived after a trip: bit 8 is cleared and `drive` may be applied again."""

    command: CommandMessage


ControllerEvent = (
    StreamStarted | StateAccepted | Armed | Disarmed | LinkLost | LinkResumed | SendHold | Dropped
)
"""Every event `ControllerLink` returns."""
CabEvent = CommandApplied | WatchdogTripped | WatchdogCleared | Dropped
"""Every event `CabLink` returns."""
