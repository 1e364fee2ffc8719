"""systemd's notify protocol, written natively to $NOTIFY_SOCKET (no libsystemd needed).

The daemon reports READY=1 once its model is warm and its socket bound, STATUS= lines for
`systemctl status`, WATCHDOG=1 only from the healthy control path, and STOPPING=1 on its way
out. Outside systemd (no NOTIFY_SOCKET) every call is a cheap no-op. A failing send is counted,
never raised: the control loop must not die because the service manager went away.
"""

from __future__ import annotations

import os
import socket


class Notifier:
    """Sends sd_notify datagrams; see sd_notify(3) for the fields."""

    def __init__(self, address: str | None = None, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET") if address is None else address
        self.failures = 0
        self._address: str | bytes | None = None
        self._socket: socket.socket | None = None
        if address:
            # "@name" is a socket in the abstract namespace (a leading NUL byte)
            self._address = "\0" + address[1:] if address.startswith("@") else address
            self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._socket.setblocking(False)
        self.watchdog_interval = _watchdog_interval(env)

    @property
    def enabled(self) -> bool:
        return self._socket is not None

    def notify(self, *lines: str) -> bool:
        """Send ``KEY=value`` lines in one datagram; True if it went out (or nothing to do)."""
        if self._socket is None:
            return True
        try:
            self._socket.sendto("\n".join(lines).encode(), self._address)
        except OSError:
            self.failures += 1
            return False
        return True

    def ready(self, status: str) -> bool:
        return self.notify("READY=1", f"STATUS={status}")

    def status(self, status: str) -> bool:
        return self.notify(f"STATUS={status}")

    def watchdog(self) -> bool:
        """Pet the service watchdog. Real-time path: one non-blocking send."""
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str = "stopping") -> bool:
        return self.notify("STOPPING=1", f"STATUS={status}")

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None


def _watchdog_interval(env: dict[str, str] | os._Environ) -> float | None:
    """The service watchdog period, s, if systemd armed one for this process (WATCHDOG_USEC,
    checked against WATCHDOG_PID as sd_watchdog_enabled(3) does)."""
    usec = env.get("WATCHDOG_USEC")
    pid = env.get("WATCHDOG_PID")
    if not usec or (pid and pid.isdigit() and int(pid) != os.getpid()):
        return None
    try:
        value = int(usec)
    except ValueError:
        return None
    return value / 1e6 if value > 0 else None
