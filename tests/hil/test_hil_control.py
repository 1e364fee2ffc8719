"""The control interface's request handling (sans-IO) and its command-line client."""

from __future__ import annotations

import json
from typing import Any

import pytest

from revnm_hil import control


class FakeRig:
    def __init__(self) -> None:
        self.operator_enable = False
        self.estop = False

    def set_operator(self, *, enable: bool | None = None, estop: bool | None = None) -> None:
        if enable is not None:
            self.operator_enable = enable
        if estop is not None:
            self.estop = estop

    def snapshot(self) -> dict[str, Any]:
        return {"operator_enable": self.operator_enable, "estop": self.estop, "k": 3}


def ask(rig: FakeRig, request: object) -> dict[str, Any]:
    data = request if isinstance(request, bytes) else json.dumps(request).encode()
    return json.loads(control.handle_request(data, rig))


def test_status_and_set() -> None:
    rig = FakeRig()
    assert ask(rig, {"cmd": "status"}) == {
        "ok": True,
        "operator_enable": False,
        "estop": False,
        "k": 3,
    }
    reply = ask(rig, {"cmd": "set", "operator_enable": True, "estop": True})
    assert reply["ok"] and rig.operator_enable and rig.estop
    ask(rig, {"cmd": "set", "estop": False})
    assert rig.operator_enable and not rig.estop


@pytest.mark.parametrize(
    ("request_", "reason"),
    [
        (b"\xff\xfe", "not a JSON object"),
        (b"[1, 2]", "not a JSON object"),
        (b"x" * 5000, "at most 4096"),
        ({"cmd": "reboot"}, "unknown cmd"),
        ({"cmd": "status", "verbose": True}, "no arguments"),
        ({"cmd": "set"}, "needs one of"),
        ({"cmd": "set", "estop": 1}, "true or false"),
        ({"cmd": "set", "speed": 3}, "unknown keys"),
    ],
)
def test_bad_requests_get_a_reason_and_change_nothing(request_: object, reason: str) -> None:
    rig = FakeRig()
    reply = ask(rig, request_)
    assert reply["ok"] is False and reason in reply["error"]
    assert not rig.operator_enable and not rig.estop


def test_the_client_builds_requests(capsys) -> None:
    sent: list[tuple[tuple[str, int], dict[str, Any]]] = []

    def send(address: tuple[str, int], request: dict[str, Any], timeout: float) -> dict[str, Any]:
        sent.append((address, request))
        return {"ok": True}

    assert control.main(["--to", "[::1]:5", "set", "--enable", "on", "--estop", "off"], send) == 0
    assert control.main(["status"], send) == 0
    assert sent == [
        (("::1", 5), {"cmd": "set", "operator_enable": True, "estop": False}),
        (("127.0.0.1", 47802), {"cmd": "status"}),
    ]
    assert json.loads(capsys.readouterr().out.split("}\n")[0] + "}") == {"ok": True}


def test_the_client_reports_a_silent_hil(capsys) -> None:
    def send(address: tuple[str, int], request: dict[str, Any], timeout: float) -> dict[str, Any]:
        raise TimeoutError("no reply")

    assert control.main(["status"], send) == 1
    assert "no reply" in capsys.readouterr().err
