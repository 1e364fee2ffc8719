"""Bench and test harness: a scripted controller over real UDP, and revnm-hil as a subprocess.

`ScriptedController` is the smallest controller PROTOCOL.md allows: a `ControllerLink` from
the core answering every accepted state at once with what a policy says (drive only once
armed; the link downgrades anything else to hold). `HilProcess` starts ``revnm-hil`` with
``sys.executable -m revnm_hil.cli``, reads its JSON log lines (the "ready" event gives the
bound ports) and stops it with a signal. Used by tests/hil/test_hil_*.py and tools/bench_hil.py.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import ctypes.util
import json
import os
import resource
import secrets
import shutil
import signal
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from revnm.protocol import (
    EPOCH_MAX,
    CommandMessage,
    ControllerLink,
    LocalProtocolError,
    StateAccepted,
    StateMessage,
)
from revnm_hil.config import ENV_PREFIX
from revnm_hil.control import query

__all__ = [
    "DaemonProcess",
    "HilProcess",
    "Policy",
    "ScriptedController",
    "ServiceProcess",
    "drive_when_armed",
    "hold_always",
    "log_events",
    "parse_log_line",
    "udp_backlog",
    "udp_drained",
    "udp_drops",
]

Policy = Callable[[StateMessage, bool], tuple[str, Mapping[str, float] | None]]
"""(accepted state, armed) -> (mode, u): what the scripted controller answers."""


def parse_log_line(text: str) -> dict[str, Any] | None:
    """One structlog JSON line of a process's stderr as a dict, None for any other text."""
    try:
        line = json.loads(text)
    except ValueError:
        return None
    return line if isinstance(line, dict) else None


def log_events(text: str, name: str) -> list[dict[str, Any]]:
    """The JSON log lines of event `name` in saved stderr text (``stderr_text()``)."""
    lines = (parse_log_line(t) for t in text.splitlines())
    return [line for line in lines if line is not None and line.get("event") == name]


def hold_always(state: StateMessage, armed: bool) -> tuple[str, Mapping[str, float] | None]:
    return "hold", None


def drive_when_armed(u: Callable[[StateMessage], Mapping[str, float]] | Mapping[str, float]):
    """A policy driving with `u` (a constant map, or a function of the state) once armed."""

    def policy(state: StateMessage, armed: bool) -> tuple[str, Mapping[str, float] | None]:
        if not armed:
            return "hold", None
        return "drive", u(state) if callable(u) else u

    return policy


class ScriptedController(asyncio.DatagramProtocol):
    """A controller on a UDP socket answering every accepted state (see module docstring).

    Commands go to `cab` when set, else to the sender of the state. Set `answering` False to
    fall silent. `states` / `state_times` (monotonic s) list every accepted state,
    `commands` every command sent with its send time.
    """

    def __init__(
        self,
        joints: Sequence[str],
        *,
        policy: Policy = hold_always,
        key: bytes | None = None,
        epoch: int | None = None,
        watchdog: float = 0.25,
    ) -> None:
        self.link = ControllerLink(
            joints,
            secrets.randbelow(EPOCH_MAX + 1) if epoch is None else epoch,
            watchdog=watchdog,
            key=key,
        )
        self.policy = policy
        self.answering = True
        self.cab: Any = None
        self.states: list[StateMessage] = []
        self.state_times: list[float] = []
        self.commands: list[tuple[float, CommandMessage]] = []
        self.received = 0
        self._transport: asyncio.DatagramTransport | None = None
        self._changed = asyncio.Event()

    async def open(self, bind: tuple[str, int] = ("127.0.0.1", 0)) -> tuple[str, int]:
        """Bind the controller's socket; returns its address (pass it as --controller)."""
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: self, local_addr=bind)
        assert self._transport is not None
        return self._transport.get_extra_info("sockname")[:2]

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: Any) -> None:
        now = time.monotonic()
        self.received += 1
        for event in self.link.receive_datagram(data, now):
            if not isinstance(event, StateAccepted):
                continue
            self.states.append(event.state)
            self.state_times.append(now)
            if self.answering:
                self._answer(event, addr, now)
        self._changed.set()

    def _answer(self, event: StateAccepted, addr: Any, now: float) -> None:
        mode, u = self.policy(event.state, event.armed)
        try:
            datagram = self.link.command_for(event.state, mode, u, now)
        except LocalProtocolError:  # a policy bug must not stall the loop: answer hold
            datagram = self.link.command_for(event.state, "hold", None, now)
        self.send_raw(datagram, addr)
        assert self.link.last_command is not None
        self.commands.append((now, self.link.last_command))

    def send_raw(self, data: bytes, addr: Any = None) -> None:
        """Put any datagram on the wire to the cab (replays, forgeries, fuzz)."""
        assert self._transport is not None
        self._transport.sendto(data, self.cab or addr)

    async def wait_until(self, predicate: Callable[[], bool], timeout: float = 10.0) -> None:
        """Wait until `predicate()` holds (checked after every received datagram)."""
        async with asyncio.timeout(timeout):
            while not predicate():
                self._changed.clear()
                await self._changed.wait()


def _udp_sockets(port: int) -> list[list[str]]:
    """The /proc/net/udp{,6} rows of the sockets bound to `port` (fields split; Linux)."""
    rows = []
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        rows += [f for f in map(str.split, lines) if int(f[1].split(":")[1], 16) == port]
    return rows


def udp_drops(port: int) -> int:
    """Datagrams the kernel dropped at the UDP socket bound to `port` (its receive buffer was
    full): what a test counts instead of assuming that loopback delivers everything."""
    return sum(int(fields[-1]) for fields in _udp_sockets(port))


def udp_backlog(port: int) -> int:
    """Bytes queued for the UDP socket bound to `port` and not read yet (rx_queue)."""
    return sum(int(fields[4].split(":")[1], 16) for fields in _udp_sockets(port))


async def udp_drained(port: int, limit: int = 32_768) -> None:
    """Yield at least 1 ms, then until the socket at `port` holds <= `limit` bytes: paces a
    flood by the receiver's backlog, so that a loaded computer reads slower, not less."""
    await asyncio.sleep(0.001)
    while udp_backlog(port) > limit:
        await asyncio.sleep(0.001)


SERVICE_NICE = -10
"""Niceness revnm-daemon runs at, as its systemd unit runs it (revnm-daemon.service: Nice=-10):
on a busy computer its 20 ms tick budget is then safer from other processes, as on the
machine. Applied only where permitted (CAP_SYS_NICE, or RLIMIT_NICE); elsewhere it runs at the
caller's priority. Not the HIL: in the real-time tests the test process itself is the
controller, and a HIL preferred over it would make its answers late."""


def _priority_prefix() -> list[str]:
    """``nice -n ADJ`` that takes a child to :data:`SERVICE_NICE`, or nothing."""
    current = os.getpriority(os.PRIO_PROCESS, 0)
    if current <= SERVICE_NICE or shutil.which("nice") is None:
        return []
    soft = resource.getrlimit(resource.RLIMIT_NICE)[0]
    limited = soft != resource.RLIM_INFINITY and 20 - soft > SERVICE_NICE
    if limited and not _has_cap_sys_nice():
        return []
    return ["nice", "-n", str(SERVICE_NICE - current)]


def _has_cap_sys_nice() -> bool:
    """Whether this process may lower niceness beyond RLIMIT_NICE (CAP_SYS_NICE, bit 23 of the
    effective set: root in a container may lack it)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("CapEff:"):
                return bool(int(line.split()[1], 16) >> 23 & 1)
    except (OSError, ValueError):
        pass
    return False


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_LIBC = ctypes.CDLL(ctypes.util.find_library("c")) if sys.platform == "linux" else None


def _stop_with_parent(parent: int) -> Callable[[], None] | None:
    """The ``preexec_fn`` that has the kernel send SIGTERM to the child when `parent` (this
    process) dies, or None where there is no such call (not Linux).

    Why: a tool killed without its cleanup (SIGTERM to a campaign, kill -9, a crash) left its
    HIL and daemon running beside the next runs (a tuning run's HIL then received 12 datagrams
    it could not decode, most likely from one of them, and that tuning stopped). SIGTERM is the
    services' own clean stop (the daemon holds the valves first)."""
    if _LIBC is None:
        return None
    libc = _LIBC

    def preexec() -> None:  # runs in the child between fork and exec: no allocation-heavy work
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the call took effect
            os.kill(os.getpid(), signal.SIGTERM)

    return preexec


class ServiceProcess:
    """A service (``revnm-hil``, ``revnm-daemon``) in a subprocess: its JSON log lines are
    collected and its "ready" event awaited. ``env_prefix``: the service's own environment
    variables, removed from the inherited environment so the caller's settings never leak in.
    The service is stopped (SIGTERM) by the kernel when this process dies, however it dies
    (Linux; :func:`_stop_with_parent`).
    """

    name = "service"

    def __init__(
        self, argv: Sequence[str], *, env_prefix: str, env: Mapping[str, str] | None = None
    ) -> None:
        self.argv = list(argv)
        if env is None:
            env = {k: v for k, v in os.environ.items() if not k.startswith(env_prefix)}
        self.env = dict(env)
        self.logs: list[dict[str, Any]] = []
        self.other_stderr: list[str] = []
        self.stdout = ""
        self.ready: dict[str, Any] = {}
        self.proc: asyncio.subprocess.Process | None = None
        self._readers: list[asyncio.Task[None]] = []
        self._ready = asyncio.Event()

    @property
    def port(self) -> int:
        return int(self.ready["port"])

    @property
    def address(self) -> tuple[str, int]:
        return ("127.0.0.1", self.port)

    async def start(self, timeout: float = 60.0) -> dict[str, Any]:
        """Start and wait for the "ready" event; raises RuntimeError if the process exits."""
        self.proc = await asyncio.create_subprocess_exec(
            *self.argv,
            stdin=asyncio.subprocess.DEVNULL,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
            env=self.env,
            preexec_fn=_stop_with_parent(os.getpid()),
        )
        self._readers = [
            asyncio.create_task(self._read_stderr()),
            asyncio.create_task(self._read_stdout()),
        ]
        exited = asyncio.create_task(self.proc.wait())
        ready = asyncio.create_task(self._ready.wait())
        done, _ = await asyncio.wait(
            {exited, ready}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED
        )
        if ready not in done:
            ready.cancel()
            if exited not in done:
                exited.cancel()
                await self.kill()
            else:
                await asyncio.gather(*self._readers)
            raise RuntimeError(f"{self.name} did not get ready: {self.stderr_text()}")
        exited.cancel()
        return self.ready

    async def stop(self, signum: int = signal.SIGTERM, timeout: float = 20.0) -> int:
        """Send `signum` and wait for the exit code."""
        assert self.proc is not None
        if self.proc.returncode is None:
            self.proc.send_signal(signum)
        return await self.wait(timeout)

    async def wait(self, timeout: float = 60.0) -> int:
        assert self.proc is not None
        async with asyncio.timeout(timeout):
            code = await self.proc.wait()
            await asyncio.gather(*self._readers)
        return code

    async def kill(self) -> None:
        if self.proc is not None and self.proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.kill()
            await self.proc.wait()

    def signal(self, signum: int) -> None:
        assert self.proc is not None
        self.proc.send_signal(signum)

    def events(self, name: str) -> list[dict[str, Any]]:
        return [line for line in self.logs if line.get("event") == name]

    def stderr_text(self) -> str:
        lines = [json.dumps(line) for line in self.logs] + self.other_stderr
        return "\n".join(lines)

    async def _read_stderr(self) -> None:
        assert self.proc is not None and self.proc.stderr is not None
        # Always drained: a full pipe would block the HIL's logging and so its ticks.
        async for raw in self.proc.stderr:
            text = raw.decode(errors="replace").rstrip("\n")
            line = parse_log_line(text)
            if line is None:
                self.other_stderr.append(text)
                continue
            self.logs.append(line)
            if line.get("event") == "ready":
                self.ready = line
                self._ready.set()

    async def _read_stdout(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        self.stdout = (await self.proc.stdout.read()).decode(errors="replace")


class HilProcess(ServiceProcess):
    """``revnm-hil`` in a subprocess (see module docstring), with its control socket."""

    name = "revnm-hil"

    def __init__(self, *args: str, env: Mapping[str, str] | None = None) -> None:
        super().__init__(
            [sys.executable, "-m", "revnm_hil.cli", *args], env_prefix=ENV_PREFIX, env=env
        )

    @property
    def control_address(self) -> tuple[str, int]:
        return ("127.0.0.1", int(self.ready["control_port"]))

    async def control(self, request: Mapping[str, Any], timeout: float = 2.0) -> dict[str, Any]:
        """One control-socket request (see `revnm_hil.control`)."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(None, query, self.control_address, request, timeout)


class DaemonProcess(ServiceProcess):
    """``revnm-daemon`` in a subprocess; its "ready" event gives the bound port."""

    name = "revnm-daemon"

    def __init__(self, *args: str, env: Mapping[str, str] | None = None) -> None:
        super().__init__(
            [*_priority_prefix(), sys.executable, "-m", "revnm_daemon.cli", *args],
            env_prefix="REVNM_DAEMON_",
            env=env,
        )
