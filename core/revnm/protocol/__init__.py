"""The sans-IO wire protocol between the controller and the cab computer (PROTOCOL.md, v1).

Shared by the controller daemon (`ControllerLink`) and the cab side or HIL (`CabLink`).
Nothing here imports asyncio or socket or reads a clock: time `now` (s, monotonic) is passed
in, bytes come in and go out, and the shells move them.

Modules, one job each:
    messages    the message dataclasses, status bits, limits (PROTOCOL.md, keys and kinds)
    codec       `encode` / `decode`: MessagePack and the HMAC tag (PROTOCOL.md, Encoding)
    errors      `LocalProtocolError` (our misuse) vs `DecodeError` (the peer's), reasons
    events      what the links report, drop reasons
    controller  `ControllerLink`: freshness, arming, controller watchdog (PROTOCOL.md, Rules)
    cab         `CabLink`: state building, command freshness, cab watchdog (PROTOCOL.md, Rules)
"""

from revnm.protocol.cab import RECENT_STATES, CabLink, CabMode
from revnm.protocol.codec import check_key, decode, encode
from revnm.protocol.controller import ControllerLink, StreamMode
from revnm.protocol.errors import (
    DecodeError,
    DecodeReason,
    InvalidMessageError,
    LocalProtocolError,
    ProtocolError,
)
from revnm.protocol.events import (
    Armed,
    CabEvent,
    CommandApplied,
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
    WatchdogCleared,
    WatchdogTripped,
)
from revnm.protocol.messages import (
    EPOCH_MAX,
    MAX_DATAGRAM_BYTES,
    MAX_JOINT_NAME_BYTES,
    MAX_JOINTS,
    MIN_KEY_BYTES,
    PROTOCOL_VERSION,
    SEQ_MAX,
    TAG_BYTES,
    CommandMessage,
    CylinderPressures,
    Message,
    Mode,
    PumpReading,
    StateMessage,
    StatusBits,
)

__all__ = [
    "EPOCH_MAX",
    "MAX_DATAGRAM_BYTES",
    "MAX_JOINTS",
    "MAX_JOINT_NAME_BYTES",
    "MIN_KEY_BYTES",
    "PROTOCOL_VERSION",
    "RECENT_STATES",
    "SEQ_MAX",
    "TAG_BYTES",
    "Armed",
    "CabEvent",
    "CabLink",
    "CabMode",
    "CommandApplied",
    "CommandMessage",
    "ControllerEvent",
    "ControllerLink",
    "CylinderPressures",
    "DecodeError",
    "DecodeReason",
    "DisarmCause",
    "Disarmed",
    "DropReason",
    "Dropped",
    "InvalidMessageError",
    "LinkLost",
    "LinkResumed",
    "LocalProtocolError",
    "Message",
    "Mode",
    "ProtocolError",
    "PumpReading",
    "SendHold",
    "StateAccepted",
    "StateMessage",
    "StatusBits",
    "StreamMode",
    "StreamStarted",
    "WatchdogCleared",
    "WatchdogTripped",
    "check_key",
    "decode",
    "encode",
]
