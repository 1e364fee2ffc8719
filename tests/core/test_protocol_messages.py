"""Message dataclasses: normalisation and local validation (PROTOCOL.md, keys and kinds)."""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest

import revnm.protocol
from revnm.protocol import (
    EPOCH_MAX,
    SEQ_MAX,
    CommandMessage,
    CylinderPressures,
    DecodeReason,
    InvalidMessageError,
    LocalProtocolError,
    Mode,
    PumpReading,
    StateMessage,
    StatusBits,
)


def state(**changes: Any) -> StateMessage:
    fields: dict[str, Any] = {
        "epoch": 7,
        "seq": 3,
        "t": 1.5,
        "q": {"boom": 0.1, "arm": -0.2},
        "u": {"boom": 0.0, "arm": 0.0},
        "status": StatusBits.OPERATOR_ENABLE,
    }
    fields.update(changes)
    return StateMessage(**fields)


def command(**changes: Any) -> CommandMessage:
    fields: dict[str, Any] = {
        "epoch": 9,
        "seq": 0,
        "t": 2.0,
        "ack": (7, 3),
        "mode": "drive",
        "u": {"boom": 0.5, "arm": -1.0},
    }
    fields.update(changes)
    return CommandMessage(**fields)


def test_status_bits_have_the_protocol_values() -> None:
    assert StatusBits.OPERATOR_ENABLE == 1
    assert StatusBits.EMERGENCY_STOP == 2
    assert StatusBits.SENSOR_FAULT == 4
    assert StatusBits.CAB_WATCHDOG == 8
    # Reserved bits survive (forward compatibility).
    assert int(StatusBits(0x101)) == 0x101


def test_state_normalises_ints_tuples_and_status() -> None:
    message = state(t=2, q={"boom": 0, "arm": 1}, p={"boom": (1, 2)}, pump=(3, 1), status=5)
    assert message.t == 2.0 and isinstance(message.t, float)
    assert all(isinstance(value, float) for value in message.q.values())
    assert message.p is not None and message.p["boom"] == CylinderPressures(cap=1.0, rod=2.0)
    assert message.pump == PumpReading(p=3.0, disp=1.0)
    assert isinstance(message.status, StatusBits)
    assert message.status == StatusBits.OPERATOR_ENABLE | StatusBits.SENSOR_FAULT


def test_messages_are_immutable_and_copy_their_mappings() -> None:
    q = {"boom": 0.1, "arm": 0.2}
    message = state(q=q)
    q["boom"] = 99.0
    assert message.q["boom"] == 0.1
    with pytest.raises(TypeError):
        message.q["boom"] = 1.0  # type: ignore[index]
    with pytest.raises(dataclasses.FrozenInstanceError):
        message.seq = 4  # type: ignore[misc]


def test_command_mode_and_hold_without_u() -> None:
    hold = command(mode="hold", u=None)
    assert hold.mode is Mode.HOLD
    assert dict(hold.u) == {}
    assert command().mode is Mode.DRIVE


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"epoch": -1}, DecodeReason.BAD_VALUE),
        ({"epoch": EPOCH_MAX + 1}, DecodeReason.BAD_VALUE),
        ({"seq": SEQ_MAX + 1}, DecodeReason.BAD_VALUE),
        ({"seq": 1.0}, DecodeReason.WRONG_TYPE),
        ({"seq": True}, DecodeReason.WRONG_TYPE),
        ({"t": math.nan}, DecodeReason.NON_FINITE),
        ({"t": True}, DecodeReason.WRONG_TYPE),
        ({"t": "1.0"}, DecodeReason.WRONG_TYPE),
        ({"t": 10**400}, DecodeReason.NON_FINITE),
        ({"q": {"boom": math.inf}}, DecodeReason.NON_FINITE),
        ({"q": [("boom", 1.0)]}, DecodeReason.WRONG_TYPE),
        ({"q": {1: 1.0}}, DecodeReason.WRONG_TYPE),
        ({"q": {"": 1.0}}, DecodeReason.BAD_VALUE),
        ({"q": {"x" * 65: 1.0}}, DecodeReason.BAD_VALUE),
        ({"q": {"\ud800": 1.0}}, DecodeReason.BAD_VALUE),
        ({"q": {f"j{i}": 0.0 for i in range(17)}}, DecodeReason.BAD_VALUE),
        ({"status": -1}, DecodeReason.BAD_VALUE),
        ({"p": {"boom": (1.0,)}}, DecodeReason.WRONG_TYPE),
        ({"p": {"boom": "ab"}}, DecodeReason.WRONG_TYPE),
        ({"pump": (1.0, math.nan)}, DecodeReason.NON_FINITE),
        ({"v": 2}, DecodeReason.BAD_VERSION),
    ],
)
def test_invalid_state_is_refused_locally(changes: dict[str, Any], reason: DecodeReason) -> None:
    with pytest.raises(InvalidMessageError) as caught:
        state(**changes)
    assert caught.value.reason is reason
    assert isinstance(caught.value, LocalProtocolError)
    assert isinstance(caught.value, ValueError)


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"ack": (1, 2, 3)}, DecodeReason.WRONG_TYPE),
        ({"ack": (1.0, 2)}, DecodeReason.WRONG_TYPE),
        ({"ack": (1, -2)}, DecodeReason.BAD_VALUE),
        ({"mode": "park"}, DecodeReason.BAD_VALUE),
        ({"mode": 1}, DecodeReason.WRONG_TYPE),
        ({"u": None}, DecodeReason.MISSING_KEY),
        ({"u": {}}, DecodeReason.BAD_VALUE),
        ({"u": {"boom": 1.0000001}}, DecodeReason.BAD_VALUE),
        ({"u": {"boom": -math.inf}}, DecodeReason.NON_FINITE),
        ({"mode": "hold", "u": {"boom": 2.0}}, DecodeReason.BAD_VALUE),
    ],
)
def test_invalid_command_is_refused_locally(changes: dict[str, Any], reason: DecodeReason) -> None:
    with pytest.raises(InvalidMessageError) as caught:
        command(**changes)
    assert caught.value.reason is reason


def test_unit_interval_bounds_are_inclusive() -> None:
    assert dict(command(u={"boom": 1, "arm": -1}).u) == {"boom": 1.0, "arm": -1.0}


def test_the_protocol_core_stays_sans_io() -> None:
    # DESIGN.md: the core never imports asyncio, socket, onnxruntime or torch and never reads
    # a clock (time is passed in).
    forbidden = {"asyncio", "socket", "selectors", "threading", "time", "datetime", "random"}
    forbidden |= {"onnxruntime", "torch"}
    package = Path(revnm.protocol.__file__).parent
    for module in sorted(package.glob("*.py")):
        for node in ast.walk(ast.parse(module.read_text(), str(module))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            for name in names:
                assert name.split(".")[0] not in forbidden, f"{module.name} imports {name}"
