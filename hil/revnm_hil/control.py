"""The HIL's run-time control interface: JSON datagrams on a UDP socket (loopback by default).

Requests (one JSON object per datagram, at most 4096 bytes); every reply is one JSON object
with ``"ok": true`` and the rig's snapshot (counters, mode, status bits, active faults), or
``"ok": false`` and ``"error"``:

    {"cmd": "status"}
    {"cmd": "set", "operator_enable": true}            # status bit 1 (operator enable)
    {"cmd": "set", "estop": true, "operator_enable": false}   # bit 2 (emergency stop)

Changes take effect at the next tick. The socket has no authentication: it is for the bench,
and binds to 127.0.0.1 unless told otherwise (a warning is logged if it is not loopback).
Signals do the same without a socket: SIGUSR1 toggles the operator enable, SIGUSR2 the e-stop.

From a shell::

    python -m revnm_hil.control status
    python -m revnm_hil.control --to 127.0.0.1:47802 set --estop on
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Final, Protocol

from revnm_hil.config import parse_address

__all__ = ["MAX_REQUEST_BYTES", "ControlTarget", "handle_request", "main", "query"]

MAX_REQUEST_BYTES: Final = 4096
_SETTABLE: Final = ("operator_enable", "estop")


class ControlTarget(Protocol):
    """What the control interface acts on (the rig)."""

    def set_operator(self, *, enable: bool | None = None, estop: bool | None = None) -> None: ...

    def snapshot(self) -> dict[str, Any]: ...


def handle_request(data: bytes, target: ControlTarget) -> bytes:
    """Answer one control datagram (sans-IO); never raises for any bytes."""
    try:
        reply = _handle(data, target)
    except _BadRequestError as error:
        reply = {"ok": False, "error": str(error)}
    return json.dumps(reply, default=str).encode()


class _BadRequestError(Exception):
    pass


def _handle(data: bytes, target: ControlTarget) -> dict[str, Any]:
    if len(data) > MAX_REQUEST_BYTES:
        raise _BadRequestError(f"request of {len(data)} bytes, at most {MAX_REQUEST_BYTES}")
    try:
        request = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        raise _BadRequestError("not a JSON object") from None
    if not isinstance(request, dict):
        raise _BadRequestError("not a JSON object")
    command = request.get("cmd")
    if command == "status":
        if set(request) != {"cmd"}:
            raise _BadRequestError("status takes no arguments")
    elif command == "set":
        unknown = set(request) - {"cmd", *_SETTABLE}
        if unknown:
            raise _BadRequestError(f"unknown keys {sorted(unknown)}; settable: {_SETTABLE}")
        values = {name: request[name] for name in _SETTABLE if name in request}
        if not values:
            raise _BadRequestError(f"set needs one of {_SETTABLE}")
        for name, value in values.items():
            if not isinstance(value, bool):
                raise _BadRequestError(f"{name} must be true or false")
        target.set_operator(enable=values.get("operator_enable"), estop=values.get("estop"))
    else:
        raise _BadRequestError(f"unknown cmd {command!r}: status or set")
    return {"ok": True, **target.snapshot()}


def query(
    address: tuple[str, int], request: Mapping[str, Any], timeout: float = 1.0
) -> dict[str, Any]:
    """Send one request and return the reply (blocking; for scripts and tests).

    Raises TimeoutError when no reply comes within `timeout` s.
    """
    family = socket.AF_INET6 if ":" in address[0] else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as sock:
        sock.settimeout(timeout)
        sock.sendto(json.dumps(request).encode(), address)
        try:
            data, _ = sock.recvfrom(65536)
        except TimeoutError:
            raise TimeoutError(f"no reply from the HIL control socket at {address}") from None
    reply = json.loads(data)
    assert isinstance(reply, dict)
    return reply


def _on_off(text: str) -> bool:
    lowered = text.lower()
    if lowered in ("on", "true", "1", "yes"):
        return True
    if lowered in ("off", "false", "0", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected on or off, got {text!r}")


def main(argv: Sequence[str] | None = None, send: Callable[..., dict[str, Any]] = query) -> int:
    """``python -m revnm_hil.control [--to HOST:PORT] status | set [--enable on] [--estop on]``."""
    parser = argparse.ArgumentParser(
        prog="python -m revnm_hil.control", description="Query or change a running revnm-hil."
    )
    parser.add_argument("--to", default="127.0.0.1:47802", help="control socket HOST:PORT")
    parser.add_argument("--timeout", type=float, default=1.0, help="reply timeout, s")
    sub = parser.add_subparsers(dest="cmd", required=True)
    sub.add_parser("status", help="print the counters and state (JSON)")
    setter = sub.add_parser("set", help="change the operator bits")
    setter.add_argument("--enable", type=_on_off, help="operator enable (bit 1): on/off")
    setter.add_argument("--estop", type=_on_off, help="emergency stop (bit 2): on/off")
    args = parser.parse_args(argv)
    try:
        address = parse_address(args.to)
    except ValueError as error:
        parser.error(f"--to: {error}")
    request: dict[str, Any] = {"cmd": args.cmd}
    if args.cmd == "set":
        if args.enable is not None:
            request["operator_enable"] = args.enable
        if args.estop is not None:
            request["estop"] = args.estop
    try:
        reply = send(address, request, timeout=args.timeout)
    except (TimeoutError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    print(json.dumps(reply, indent=2))
    return 0 if reply.get("ok") else 1


if __name__ == "__main__":
    sys.exit(main())
