"""``revnm-daemon``: the RevNM controller service (see the epilog below for the contract).

Exit codes: 0 clean stop (SIGTERM / SIGINT: hold sent, telemetry flushed), 1 run-time failure
(the socket cannot be bound, an internal error), 2 bad command line or configuration (the
message names the file or layer, the key and the reason; nothing was started).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
from collections.abc import Mapping, Sequence
from typing import Any

from revnm.config import ConfigError
from revnm.logs import configure_logging
from revnm.options import format_address, is_loopback
from revnm_daemon.config import (
    ENV_PREFIX,
    EXAMPLE_CONFIG,
    OPTION_SET,
    build_config,
    resolve,
)
from revnm_daemon.sdnotify import Notifier
from revnm_daemon.service import DaemonService, DaemonSettings

__all__ = ["main"]

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_CONFIG = 2

_EPILOG = f"""\
precedence (highest first): command line > environment ({ENV_PREFIX}<OPTION>, e.g.
{ENV_PREFIX}LISTEN=0.0.0.0:47800) > config file (--config or {ENV_PREFIX}CONFIG; keys are
the option names with underscores, e.g. tick_budget: 0.02) > defaults. Paths inside a config
file are relative to its folder. Unknown keys and unknown {ENV_PREFIX}* variables are errors.

control section: the config file's `control:` mapping (task, controller and gains, limits,
start, checks, estimator; see revnm.control.ControlLoop.from_config) is read from the file
only, so a config file is required. --task-preset and --controller override parts of it.
Shipped example: {EXAMPLE_CONFIG}

protocol: PROTOCOL.md v1 over UDP. Each accepted state is answered by exactly one command; drive
only after --arming-count consecutive good states; hold at the nominal rate while states are
missing for longer than --watchdog s (the trajectory clock stops; no catch-up on resume).

signals: SIGTERM / SIGINT stop cleanly: a hold command goes to the cab, telemetry is flushed,
exit 0 (a stop during start-up is honoured as soon as the socket is bound). SIGHUP resets the
supervisor (systemctl kill -s HUP revnm-daemon): a latched fault is cleared and a finished or
running task restarts from its beginning, after holding and re-arming like a new stream;
ignored under e-stop or a cab sensor fault. It does not re-read the configuration.

systemd: Type=notify; READY=1 once bound, STATUS= every --status-interval s, WATCHDOG=1 only
from the healthy control path, STOPPING=1 on the way out.

logs: structlog JSON lines on stderr: 'config' (every value and its origin), 'ready' (the bound
address: listen = host:port, port), 'supervisor' (every transition with its reason), 'stopped'.
--print-config checks everything a start checks (machine, key file, control section,
telemetry path), prints the options with their origins and the effective control section.
exit codes: 0 clean stop, 1 run-time failure, 2 bad command line or configuration.
"""


def _parser() -> argparse.ArgumentParser:
    return OPTION_SET.parser(
        description=(
            "RevNM controller service: answers the cab computer's states with valve commands\n"
            "(PD baselines, limits, supervisor) over the RevNM wire protocol (PROTOCOL.md)."
        ),
        epilog=_EPILOG,
    )


def _print_error(error: ConfigError) -> None:
    print(f"revnm-daemon: configuration error: {error}", file=sys.stderr)


class _EarlySignals:
    """Signals that arrive before the event loop handles them: a stop is remembered and
    honoured once the socket is bound (so the cab still gets a hold), SIGHUP is ignored."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)

    def __init__(self) -> None:
        self.stop: str | None = None
        self._previous: dict[int, Any] = {}

    def install(self) -> None:
        self._previous = {signum: signal.signal(signum, self._handle) for signum in self.SIGNALS}

    def restore(self) -> None:
        """Put back the handlers found at install (main() may run inside another program)."""
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)

    def _handle(self, signum: int, frame: object) -> None:
        if signum != signal.SIGHUP and self.stop is None:
            self.stop = signal.Signals(signum).name


def main(argv: Sequence[str] | None = None, environ: Mapping[str, str] | None = None) -> int:
    """Run revnm-daemon; returns the exit code (see the module docstring).

    `environ` (default ``os.environ``) supplies the ``REVNM_DAEMON_*`` layer and systemd's
    ``NOTIFY_SOCKET`` / ``WATCHDOG_USEC``.
    """
    early = _EarlySignals()
    early.install()
    try:
        return _main(argv, environ, early)
    finally:
        early.restore()


def _main(
    argv: Sequence[str] | None, environ: Mapping[str, str] | None, early: _EarlySignals
) -> int:
    args = vars(_parser().parse_args(argv))
    environ = os.environ if environ is None else environ
    config_file = OPTION_SET.config_file(args.pop("config"), environ)
    print_config = args.pop("print_config")
    try:
        config = build_config(args, environ, config_file)
        settings = resolve(config)  # everything checked before anything starts
    except ConfigError as error:
        _print_error(error)
        return EXIT_CONFIG
    if print_config:
        print(json.dumps(config.public(), indent=2, default=str))
        return EXIT_OK
    log = configure_logging(config.log_level, app="revnm-daemon")
    log.info("config", **config.public())
    if settings.key is None and not is_loopback(settings.listen[0]):
        log.warning(
            "unauthenticated link off loopback: anyone on the network can send states",
            listen=format_address(settings.listen),
        )
    try:
        return asyncio.run(_serve(settings, Notifier(environ=dict(environ)), early, log))
    except Exception as exc:  # any escape is a run-time failure: exit 1, with the traceback
        log.exception("failed", error=str(exc))
        return EXIT_FAILURE


async def _serve(
    settings: DaemonSettings, notifier: Notifier, early: _EarlySignals, log: Any
) -> int:
    service = DaemonService(settings, notifier)
    try:
        bound = await service.start()
    except OSError as exc:
        log.error("cannot start", error=str(exc), listen=format_address(settings.listen))
        service.stop("start failed")  # a hold if the socket was bound, telemetry closed
        return EXIT_FAILURE
    try:
        service.install_signal_handlers()
        loop = asyncio.get_running_loop()
        loop.add_signal_handler(signal.SIGHUP, _reset, service, log)
        log.debug("signals handled", listen=format_address(bound), pid=os.getpid())
        if early.stop is not None:
            service.stop(early.stop)
        await service.wait_stopped()
    finally:
        service.stop("exit")  # no-op after a clean stop; a hold on the way out otherwise
    return EXIT_OK


def _reset(service: DaemonService, log: Any) -> None:
    log.info("reset requested", signal="SIGHUP")
    service.reset("SIGHUP")


if __name__ == "__main__":
    sys.exit(main())
