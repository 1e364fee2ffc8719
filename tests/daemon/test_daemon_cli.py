"""The revnm-daemon command line as a real process: help, exit codes, --print-config, signals.

A UDP socket on 127.0.0.1 port 0 stands in for the cab; the daemon listens on port 0 and
its "ready" log line gives the port it bound.
"""

from __future__ import annotations

import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from revnm.protocol import CommandMessage, Mode, StateMessage, StatusBits, decode, encode
from revnm_daemon import cli
from revnm_daemon.config import EXAMPLE_CONFIG, OPTIONS

CLEAN_ENV = {k: v for k, v in os.environ.items() if not k.startswith("REVNM_DAEMON_")}
CLEAN_ENV.pop("NOTIFY_SOCKET", None)
# The service's line with the bound address: "ready" now, "listening" in its first draft.
BOUND = ("ready", "listening")


def run(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "revnm_daemon.cli", *args],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,  # the exit code is what the tests look at
        env={**CLEAN_ENV, **(env or {})},
    )


class Daemon:
    """revnm-daemon in a subprocess, its stderr JSON lines read as they come."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "revnm_daemon.cli", *args],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env=CLEAN_ENV,
        )
        self.lines: list[dict[str, Any]] = []
        self._buffer = b""
        self._selector = selectors.DefaultSelector()
        self._selector.register(self.proc.stderr, selectors.EVENT_READ)

    def wait_for(self, *events: str, timeout: float = 10.0) -> dict[str, Any]:
        """The first log line whose event is one of `events`."""
        deadline = time.monotonic() + timeout
        seen = 0
        while True:
            for line in self.lines[seen:]:
                if line.get("event") in events:
                    return line
            seen = len(self.lines)
            left = deadline - time.monotonic()
            if left <= 0 or not self._read(left):
                raise AssertionError(f"no {events} event; stderr so far: {self.lines}")

    def _read(self, timeout: float) -> bool:
        if not self._selector.select(timeout):
            return True  # nothing yet; the deadline check decides
        chunk = os.read(self.proc.stderr.fileno(), 65536)
        if not chunk:
            return False
        self._buffer += chunk
        *complete, self._buffer = self._buffer.split(b"\n")
        self.lines += [json.loads(raw) for raw in complete if raw.strip()]
        return True

    def stop(self, signum: int = signal.SIGTERM, timeout: float = 10.0) -> int:
        self.proc.send_signal(signum)
        code = self.proc.wait(timeout)
        while self._read(0.0) and self._selector.select(0):
            pass
        return code

    def close_log(self) -> None:
        """Close this end of the daemon's stderr: its log writes fail from now on (EPIPE)."""
        self._selector.unregister(self.proc.stderr)
        self.proc.stderr.close()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._selector.close()
        self.proc.stderr.close()  # (again after close_log: a no-op)


@pytest.fixture
def cab() -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    yield sock
    sock.close()


@pytest.fixture
def daemon(cab: socket.socket, tmp_path: Path) -> Iterator[Daemon]:
    port = cab.getsockname()[1]
    args = ["--config", str(EXAMPLE_CONFIG), "--listen", "127.0.0.1:0"]
    args += ["--cab", f"127.0.0.1:{port}", "--telemetry", str(tmp_path / "t.csv")]
    process = Daemon(*args, "--log-level", "info")
    yield process
    process.close()


def command(datagram: bytes) -> CommandMessage:
    message = decode(datagram)
    assert isinstance(message, CommandMessage)
    return message


# --- without a service ----------------------------------------------------------------------


def test_help_lists_every_option_with_its_variable() -> None:
    done = run("--help")
    assert done.returncode == 0
    text = " ".join(done.stdout.split())
    for option in OPTIONS:
        assert option.flag in text and option.env in text, option.name
    for topic in ("--config", "REVNM_DAEMON_CONFIG", "--print-config", "precedence", "SIGTERM"):
        assert topic in text
    for topic in ("SIGHUP", "exit codes", "--task-preset", "pd_compensated", "control section"):
        assert topic in text


def test_bad_config_exits_2_naming_file_key_and_reason(tmp_path: Path) -> None:
    path = tmp_path / "daemon.yaml"
    data = yaml.safe_load(EXAMPLE_CONFIG.read_text())
    data["tick_budget"] = -1
    path.write_text(yaml.safe_dump(data))
    done = run("--config", str(path))
    assert done.returncode == 2
    assert done.stderr == (
        f"revnm-daemon: configuration error: {path}: tick_budget: must be > 0.0, got -1.0\n"
    )  # and nothing else: no log line, nothing started
    assert done.stdout == ""


def test_bad_command_line_and_control_section_exit_2(tmp_path: Path, capsys) -> None:
    assert run("--no-such-flag").returncode == 2
    path = tmp_path / "daemon.yaml"
    data = yaml.safe_load(EXAMPLE_CONFIG.read_text())
    data["control"]["controller"]["kp"] = {"boom": -1.0, "arm": 1.0}
    path.write_text(yaml.safe_dump(data))
    assert cli.main(["--config", str(path)], environ={}) == 2  # in-process: no service
    err = capsys.readouterr().err
    assert err.startswith(f"revnm-daemon: configuration error: {path}: control.controller.kp")
    assert cli.main([], environ={"REVNM_DAEMON_LISTEN": "x"}) == 2
    assert "environment: REVNM_DAEMON_LISTEN: must be 'host:port'" in capsys.readouterr().err


def test_print_config_shows_values_and_origins(tmp_path: Path) -> None:
    env = {"REVNM_DAEMON_CONFIG": str(EXAMPLE_CONFIG), "REVNM_DAEMON_WATCHDOG": "0.3"}
    done = run("--print-config", "--cab", "10.0.0.2:47801", "--controller", "pd", env=env)
    assert done.returncode == 0, done.stderr
    shown = json.loads(done.stdout)
    assert (shown["cab"], shown["watchdog"], shown["epoch"]) == ("10.0.0.2:47801", 0.3, "random")
    assert shown["origins"]["cab"] == "command line: --cab"
    assert shown["origins"]["watchdog"] == "environment: REVNM_DAEMON_WATCHDOG"
    assert shown["origins"]["listen"] == f"{EXAMPLE_CONFIG}: listen"
    assert "key" not in shown  # the key file's path only, never the key
    assert shown["control"]["controller"]["kind"] == "pd"
    assert shown["config_file"] == str(EXAMPLE_CONFIG)


# --- the service --------------------------------------------------------------------------------


def test_sigterm_before_any_cab_sends_hold_and_exits_0(daemon: Daemon, cab: socket.socket) -> None:
    ready = daemon.wait_for(*BOUND)
    host, _, port = ready["listen"].rpartition(":")
    assert host == "127.0.0.1" and int(port) > 0
    started = time.monotonic()
    assert daemon.stop(signal.SIGTERM) == 0
    assert time.monotonic() - started < 2.0
    datagram, _ = cab.recvfrom(2048)
    hold = command(datagram)
    assert hold.mode is Mode.HOLD and hold.epoch == ready["epoch"]
    assert daemon.wait_for("stopped")["reason"] == "SIGTERM"


def test_states_are_answered_sighup_resets_and_sigint_flushes_telemetry(
    daemon: Daemon, cab: socket.socket, tmp_path: Path
) -> None:
    port = int(daemon.wait_for(*BOUND)["listen"].rpartition(":")[2])
    n = 5
    for seq in range(n):
        state = StateMessage(
            epoch=42,
            seq=seq,
            t=seq * 0.05,
            q={"boom": 0.1, "arm": -1.7},
            u={"boom": 0.0, "arm": 0.0},
            status=0,  # operator enable released: the daemon must hold
        )
        cab.sendto(encode(state), ("127.0.0.1", port))
        answer = command(cab.recvfrom(2048)[0])
        assert answer.ack == (42, seq) and answer.mode is Mode.HOLD
    daemon.proc.send_signal(signal.SIGHUP)
    assert daemon.wait_for("reset requested")["signal"] == "SIGHUP"
    assert daemon.proc.poll() is None  # SIGHUP does not end the service
    assert daemon.stop(signal.SIGINT) == 0
    assert command(cab.recvfrom(2048)[0]).mode is Mode.HOLD  # the hold on the way out
    rows = np.genfromtxt(tmp_path / "t.csv", delimiter=",", names=True, dtype=None)
    assert list(rows["seq"]) == list(range(n))


def test_a_closed_stderr_loses_log_lines_not_control(daemon: Daemon, cab: socket.socket) -> None:
    """Whoever reads the daemon's log may go away (a tool killed, journald restarted): every
    log write then fails (EPIPE). The daemon still answers every state, drives through the
    transitions it logs, and stops cleanly on SIGTERM with its hold. Before, the first log
    line after the reader's end raised out of the tick (no answer) or out of the stop (no
    exit: the daemon outlived its killed tool, found by tests/hil/test_harness_orphans.py)."""
    port = int(daemon.wait_for(*BOUND)["listen"].rpartition(":")[2])
    daemon.close_log()
    modes = []
    for seq in range(30):
        state = StateMessage(
            epoch=42, seq=seq, t=seq * 0.05, q={"boom": 0.1, "arm": -1.7},
            u={"boom": 0.0, "arm": 0.0}, status=int(StatusBits.OPERATOR_ENABLE),
        )  # fmt: skip
        cab.sendto(encode(state), ("127.0.0.1", port))
        answer = command(cab.recvfrom(2048)[0])
        assert answer.ack == (42, seq)
        modes.append(answer.mode)
    assert Mode.DRIVE in modes  # armed and running: transitions it logged on the way
    daemon.proc.send_signal(signal.SIGTERM)
    assert daemon.proc.wait(10) == 0
    assert command(cab.recvfrom(2048)[0]).mode is Mode.HOLD  # the hold on the way out


def test_a_port_in_use_is_a_run_time_failure(cab: socket.socket) -> None:
    taken = f"127.0.0.1:{cab.getsockname()[1]}"
    done = run("--config", str(EXAMPLE_CONFIG), "--listen", taken, "--cab", "127.0.0.1:9")
    assert done.returncode == 1
    events = [json.loads(line)["event"] for line in done.stderr.splitlines()]
    assert "cannot start" in events
