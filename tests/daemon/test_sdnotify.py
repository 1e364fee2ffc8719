"""The native sd_notify client against a real AF_UNIX datagram socket."""

from __future__ import annotations

import os
import socket
from pathlib import Path

from revnm_daemon.sdnotify import Notifier


def _listen(address: str) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + address[1:] if address.startswith("@") else address)
    sock.settimeout(2.0)
    return sock


def test_ready_status_watchdog_stopping_reach_the_socket(tmp_path: Path) -> None:
    path = str(tmp_path / "notify")
    server = _listen(path)
    notifier = Notifier(environ={"NOTIFY_SOCKET": path})
    assert notifier.enabled
    assert notifier.ready("armed: waiting for stream")
    assert server.recv(4096) == b"READY=1\nSTATUS=armed: waiting for stream"
    assert notifier.watchdog()
    assert server.recv(4096) == b"WATCHDOG=1"
    assert notifier.stopping()
    assert server.recv(4096) == b"STOPPING=1\nSTATUS=stopping"
    notifier.close()
    server.close()


def test_abstract_namespace_socket() -> None:
    name = f"@revnm-test-{os.getpid()}"
    server = _listen(name)
    Notifier(environ={"NOTIFY_SOCKET": name}).status("hello")
    assert server.recv(4096) == b"STATUS=hello"
    server.close()


def test_without_systemd_everything_is_a_no_op_and_failures_are_counted(tmp_path: Path) -> None:
    quiet = Notifier(environ={})
    assert not quiet.enabled and quiet.ready("x") and quiet.watchdog_interval is None
    gone = Notifier(environ={"NOTIFY_SOCKET": str(tmp_path / "nobody-listens")})
    assert not gone.watchdog() and gone.failures == 1


def test_watchdog_interval_is_read_for_this_process_only() -> None:
    mine = {"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())}
    assert Notifier(environ=mine).watchdog_interval == 2.0
    other = {"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}
    assert Notifier(environ=other).watchdog_interval is None
    assert Notifier(environ={"WATCHDOG_USEC": "junk"}).watchdog_interval is None
