"""``revnm-hil``: the bench rig that stands in for the cab computer and the machine.

Exit codes: 0 clean stop (SIGTERM, SIGINT, ``--duration`` reached), 1 run-time failure
(a socket cannot be bound, an internal error), 2 bad command line or configuration (the
message names the file or layer, the key and the reason).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
from collections.abc import Mapping, Sequence

from revnm.config import ConfigError
from revnm.logs import configure_logging
from revnm_hil.config import (
    ENV_PREFIX,
    OPTION_SET,
    HilConfig,
    build_config,
    load_machine_checked,
    resolve,
)

__all__ = ["main"]

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_CONFIG = 2

_EPILOG = f"""\
precedence (highest first): command line > environment ({ENV_PREFIX}<OPTION>, e.g.
{ENV_PREFIX}SEED=7) > config file (--config or {ENV_PREFIX}CONFIG; keys are the option names
with underscores, e.g. lockstep_wait: 0.05) > defaults. Paths inside a config file are
relative to its folder.

pacing: realtime sends a state every sampling period (20 Hz) on absolute deadlines of the
monotonic clock, state t = that instant; an overrun skips ticks, never bursts. lockstep
advances one period as soon as the command answering the last state arrives (or the
scenario's network faults lost it); state t and the cab watchdog then run on simulated time
(t = k * period), so the loop runs as fast as both processes allow without tripping the
watchdog. Both give the same physics for the same commands.
lockstep start: simulated time stays at 0 until the controller's first answer (the first
state is re-sent, same bytes, once a period of wall time), so a run does not depend on how
long the controller takes to start. Within a run, --lockstep-wait s without an answer to an
intact state is a timeout (lockstep_timeouts: the controller was silent; a failed run for
the evaluation); while it stays silent, the run goes on at one period per period of wall
time (the cab watchdog then trips as on the machine).

valves: a command is applied from the tick after it arrives (zero-order hold at the sample
instants); neutral while the watchdog is tripped, after a hold, under e-stop and while the
operator enable is released.

run-time control: JSON datagrams on the --control socket, e.g.
  python -m revnm_hil.control status
  python -m revnm_hil.control set --enable on --estop off
and signals: SIGUSR1 toggles the operator enable, SIGUSR2 the e-stop; SIGTERM / SIGINT stop
cleanly (valves neutral, record flushed, exit 0).

faults: --scenario FILE with {{faults: [{{target: link.command, type: intermittent,
probability: 0.1, start: 5, end: 15}}, ...]}}; see revnm_hil.faults and the examples in
revnm_hil/configs/scenarios/.

record: --record run.npy writes a numpy structured array (np.load, or
pandas.DataFrame(np.load(...))) in chunks, plus run.json (units, faults, counters).

logs: JSON lines on stderr; the 'ready' event gives the bound ports.
exit codes: 0 clean stop, 1 run-time failure, 2 bad command line or configuration.
"""


def _parser() -> argparse.ArgumentParser:
    return OPTION_SET.parser(
        description=(
            "Hardware-in-the-loop bench rig: emulates the cab computer and the excavator\n"
            "behind it, speaking the RevNM wire protocol (PROTOCOL.md) over UDP."
        ),
        epilog=_EPILOG,
    )


def _print_error(error: ConfigError) -> None:
    print(f"revnm-hil: configuration error: {error}", file=sys.stderr)


def main(argv: Sequence[str] | None = None, environ: Mapping[str, str] | None = None) -> int:
    """Run revnm-hil; returns the exit code (see the module docstring)."""
    args = vars(_parser().parse_args(argv))
    environ = os.environ if environ is None else environ
    config_file = OPTION_SET.config_file(args.pop("config"), environ)
    print_config = args.pop("print_config")
    try:
        config = build_config(args, environ, config_file)
    except ConfigError as error:
        _print_error(error)
        return EXIT_CONFIG
    if print_config:
        print(json.dumps(config.public(), indent=2, default=str))
        return EXIT_OK
    log = configure_logging(config.log_level, app="revnm-hil")
    try:
        return _run(config, log)
    except ConfigError as error:
        _print_error(error)
        log.error("configuration_error", file=error.file, key=error.key, reason=error.reason)
        return EXIT_CONFIG


def _exit_quietly(signum: int, frame: object) -> None:
    raise SystemExit(EXIT_OK)  # nothing is open yet: a stop during start-up is clean


def _run(config: HilConfig, log: object) -> int:
    # Until the event loop installs its own handlers (after the sockets are bound), a stop
    # request during the slow start-up ends the process at once, with exit code 0.
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, _exit_quietly)
    machine = load_machine_checked(config)
    # Imported here: compiling / loading the integrator is the slow part of start-up, and
    # a configuration error should not wait for it.
    from revnm_hil.plant import PlantParams  # noqa: PLC0415
    from revnm_hil.service import Service  # noqa: PLC0415

    params = PlantParams.from_machine(machine)
    resolved = resolve(config, params.q_min, params.q_max)
    service = Service(config, resolved, params, log)
    try:
        return asyncio.run(service.run())
    finally:  # stopping already: a repeated stop request changes nothing (see Service.run)
        for signum in (signal.SIGTERM, signal.SIGINT):
            signal.signal(signum, signal.SIG_IGN)


if __name__ == "__main__":
    sys.exit(main())
