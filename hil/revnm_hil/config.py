"""The HIL's configuration: defaults < config file < environment (REVNM_HIL_*) < command line.

Every option has one name, used as the config-file key, the environment variable
``REVNM_HIL_<NAME>`` and the flag ``--<name-with-dashes>``. Each layer only overrides the options
it sets. Every value, from whichever layer, goes through the same check, and an error names
where the value came from: ``<file>: <key>: <reason>``, ``environment: REVNM_HIL_SEED: ...`` or
``command line: --seed: ...`` (a `revnm.config.ConfigError`; the CLI exits with code 2).

Paths in a config file (``key_file``, ``record``, ``scenario``) are relative to the file's
folder; on the command line and in the environment, to the working directory. Unknown keys
in the file and unknown ``REVNM_HIL_*`` variables are errors, like every typo.
"""

from __future__ import annotations

import ipaddress
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np

from revnm.config import ConfigError, Section, load_yaml
from revnm.machine import MachineDescription, load_machine
from revnm.protocol import EPOCH_MAX, LocalProtocolError, check_key
from revnm_hil.faults import FaultSpec, load_scenario, parse_scenario

__all__ = [
    "ENV_PREFIX",
    "OPTIONS",
    "Address",
    "HilConfig",
    "Option",
    "Origin",
    "build_config",
    "format_address",
    "parse_address",
    "read_key",
]

ENV_PREFIX: Final = "REVNM_HIL_"
PACING_MODES: Final = ("realtime", "lockstep")
LOG_LEVELS: Final = ("debug", "info", "warning", "error")
_OFF: Final = ("off", "none", "")

Address = tuple[str, int]


@dataclass(frozen=True)
class Origin:
    """Where a value came from, for error messages: (file, key) as `ConfigError` takes them."""

    file: str
    key: str

    def error(self, reason: str) -> ConfigError:
        return ConfigError(self.file, self.key, reason)


DEFAULTS_ORIGIN: Final = "defaults"
ENV_ORIGIN: Final = "environment"
CLI_ORIGIN: Final = "command line"


# --- value kinds: one check per kind, for YAML values and for text (env / CLI) -------------


def _number(value: Any, text: bool, *, gt: float | None = None, ge: float | None = None) -> float:
    if text:
        try:
            value = float(value)
        except ValueError:
            raise ValueError(f"must be a number, got {value!r}") from None
    elif isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"must be finite, got {value}")
    if gt is not None and not value > gt:
        raise ValueError(f"must be > {gt}, got {value}")
    if ge is not None and not value >= ge:
        raise ValueError(f"must be >= {ge}, got {value}")
    return value


def _integer(value: Any, text: bool, *, ge: int, le: int) -> int:
    if text:
        try:
            value = int(value, 0)
        except ValueError:
            raise ValueError(f"must be an integer, got {value!r}") from None
    elif isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"must be an integer, got {value!r}")
    if not ge <= value <= le:
        raise ValueError(f"must be in {ge} .. {le}, got {value}")
    return int(value)


def _boolean(value: Any, text: bool) -> bool:
    if text:
        lowered = str(value).strip().lower()
        if lowered in ("1", "true", "yes", "on"):
            return True
        if lowered in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"must be true or false (1/0, yes/no, on/off), got {value!r}")
    if not isinstance(value, bool):
        raise ValueError(f"must be true or false, got {value!r}")
    return value


def _choice(choices: tuple[str, ...]) -> Callable[[Any, bool], str]:
    def check(value: Any, text: bool) -> str:
        if not isinstance(value, str) or value not in choices:
            raise ValueError(f"must be one of {', '.join(choices)}; got {value!r}")
        return value

    return check


def _string(value: Any, text: bool) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f"must be a non-empty string, got {value!r}")
    return value


def parse_address(text: str) -> Address:
    """``host:port`` or ``[v6]:port`` -> (host, port); raises ValueError with the reason."""
    if not isinstance(text, str):
        raise ValueError(f"must be 'host:port', got {text!r}")
    text = text.strip()
    if text.startswith("["):
        host, bracket, rest = text[1:].partition("]")
        if not bracket or not rest.startswith(":"):
            raise ValueError(f"must be '[v6 address]:port', got {text!r}")
        port_text = rest[1:]
    else:
        host, colon, port_text = text.rpartition(":")
        if not colon:
            raise ValueError(f"must be 'host:port', got {text!r}")
        if ":" in host:
            raise ValueError(f"an IPv6 address goes in brackets: '[{host}]:{port_text}'")
    if not host:
        raise ValueError(f"the host is empty in {text!r}")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"the port must be an integer, got {port_text!r}") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"the port must be in 0 .. 65535, got {port}")
    return host, port


def format_address(address: Address) -> str:
    host, port = address[0], address[1]
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def _address(value: Any, text: bool) -> Address:
    return parse_address(value)


def _optional_address(value: Any, text: bool) -> Address | None:
    # `control: off` in YAML 1.1 arrives as the boolean false.
    if (
        value is None
        or value is False
        or (isinstance(value, str) and value.strip().lower() in _OFF)
    ):
        return None
    return parse_address(value)


def _optional_number(value: Any, text: bool) -> float | None:
    if value is None or (text and str(value).strip().lower() in _OFF):
        return None
    return _number(value, text, gt=0.0)


def _optional_path(value: Any, text: bool) -> str | None:
    if value is None or (isinstance(value, str) and value.strip() == ""):
        return None
    if not isinstance(value, str):
        raise ValueError(f"must be a path, got {value!r}")
    return value


def _joint_angles(value: Any, text: bool) -> dict[str, float]:
    """``{boom: 0.2, arm: -1.6}`` (file) or ``boom=0.2,arm=-1.6`` (text), rad."""
    if text:
        items: dict[str, Any] = {}
        for part in str(value).split(","):
            name, equals, number = part.partition("=")
            if not equals or not name.strip():
                raise ValueError(f"must be 'joint=rad,joint=rad', got {value!r}")
            items[name.strip()] = number.strip()
    elif isinstance(value, Mapping):
        items = dict(value)
    else:
        raise ValueError(f"must be a mapping joint: rad, got {value!r}")
    out: dict[str, float] = {}
    for name, number in items.items():
        try:
            out[str(name)] = _number(number, text)
        except ValueError as error:
            raise ValueError(f"{name}: {error}") from None
    return out


def _scenario_value(value: Any, text: bool) -> str | Mapping[str, Any] | None:
    """A scenario file path, or (config file only) an inline mapping ``{faults: [...]}``."""
    if value is None or (isinstance(value, str) and value.strip() == ""):
        return None
    if isinstance(value, str):
        return value
    if not text and isinstance(value, Mapping):
        return value
    raise ValueError(f"must be a scenario file path (or, in a file, a mapping), got {value!r}")


@dataclass(frozen=True)
class Option:
    """One option: its name (config key), check, default, help text and metavar."""

    name: str
    check: Callable[[Any, bool], Any]
    default: Any
    help: str
    metavar: str | None = None
    path: bool = False  #: a path: relative to the config file's folder when read from one
    boolean: bool = False  #: a flag pair --x / --no-x on the command line

    @property
    def env(self) -> str:
        return ENV_PREFIX + self.name.upper()

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")


OPTIONS: Final[tuple[Option, ...]] = (
    Option("machine", _string, "excavator-39t",
           "machine description: a shipped name or a YAML path", "NAME|PATH"),
    Option("bind", _address, ("127.0.0.1", 47801),
           "UDP address the cab binds (port 0: any free port, logged in the 'ready' event); "
           "use 0.0.0.0:47801 to serve a controller on another computer", "HOST:PORT"),
    Option("controller", _address, ("127.0.0.1", 47800),
           "UDP address of the controller, where states are sent", "HOST:PORT"),
    Option("control", _optional_address, ("127.0.0.1", 47802),
           "UDP control socket (JSON requests: status, set operator_enable / estop); "
           "'off' to disable. It has no authentication: keep it on loopback",
           "HOST:PORT|off"),
    Option("key_file", _optional_path, None,
           "file whose bytes, exactly, are the HMAC key (at least 16; e.g. "
           "'head -c 32 /dev/urandom > hil.key'); none: unauthenticated", "PATH", path=True),
    Option("seed", lambda v, t: _integer(v, t, ge=0, le=EPOCH_MAX), 0,
           "run seed: sensor noise and every injected fault are reproducible from it", "N"),
    Option("pacing", _choice(PACING_MODES), "realtime",
           "realtime: a state every period on absolute deadlines; lockstep: advance a period "
           "as soon as the command answering the last state arrives", "MODE"),
    Option("lockstep_wait", lambda v, t: _number(v, t, gt=0.0), 0.1,
           "lockstep: wall-clock s to wait for the answer before advancing anyway (counted as "
           "a lost command); keep it below the controller's watchdog", "S"),
    Option("fine_wait", lambda v, t: _number(v, t, ge=0.0), 0.002,
           "realtime: the last s before a deadline are slept precisely (blocking) instead "
           "of on the event loop's millisecond timer; 0 disables", "S"),
    Option("watchdog", lambda v, t: _number(v, t, gt=0.0), 0.25,
           "cab watchdog: s without a valid command before valves go neutral (bit 8)", "S"),
    Option("duration", _optional_number, None,
           "stop (exit 0) after this many s of simulated time; default: run until SIGTERM",
           "S"),
    Option("initial_q", _joint_angles, {"boom": 0.2, "arm": -1.6},
           "initial joint angles, rad (a joint not named keeps its value from the layer "
           "below)", "JOINT=RAD,..."),
    Option("operator_enable", _boolean, False,
           "operator enable held at start (status bit 1); without it the cab keeps the "
           "valves neutral", boolean=True),
    Option("estop", _boolean, False,
           "emergency stop active at start (status bit 2; valves neutral)", boolean=True),
    Option("scenario", _scenario_value, None,
           "fault scenario YAML file ({faults: [...]}, see revnm_hil.faults); in a config "
           "file also an inline mapping", "PATH", path=True),
    Option("record", _optional_path, None,
           "record every period to this .npy file (+ .json sidecar); overwritten", "PATH",
           path=True),
    Option("record_chunk", lambda v, t: _integer(v, t, ge=1, le=100_000), 20,
           "record rows per disk write (what a crash could lose)", "ROWS"),
    Option("rt_priority", lambda v, t: _integer(v, t, ge=0, le=99), 0,
           "realtime: run under SCHED_FIFO with this priority (1-99; needs CAP_SYS_NICE, "
           "systemd: CPUSchedulingPolicy=fifo) so other load cannot delay the ticks; 0: off",
           "N"),
    Option("log_level", _choice(LOG_LEVELS), "info", "structlog JSON log level (stderr)",
           "LEVEL"),
    Option("stats_interval", lambda v, t: _number(v, t, ge=0.0), 10.0,
           "wall s between 'stats' log lines with the counters; 0 disables", "S"),
)  # fmt: skip
_BY_NAME: Final = {option.name: option for option in OPTIONS}


@dataclass(frozen=True)
class HilConfig:
    """The merged, checked configuration. `origins` says where each value came from."""

    machine: str
    bind: Address
    controller: Address
    control: Address | None
    key_file: str | None
    seed: int
    pacing: str
    lockstep_wait: float
    fine_wait: float
    watchdog: float
    duration: float | None
    initial_q: dict[str, float]
    operator_enable: bool
    estop: bool
    scenario: str | Mapping[str, Any] | None
    record: str | None
    record_chunk: int
    rt_priority: int
    log_level: str
    stats_interval: float
    config_file: str | None = None
    origins: Mapping[str, Origin] = field(default_factory=dict)

    def origin(self, name: str) -> Origin:
        return self.origins.get(name, Origin(DEFAULTS_ORIGIN, name))

    def public(self) -> dict[str, Any]:
        """JSON-ready values with their origins (for logs and the record; the key file's path
        is shown, never the key)."""
        out: dict[str, Any] = {}
        for option in OPTIONS:
            value = getattr(self, option.name)
            if option.name in ("bind", "controller", "control") and value is not None:
                value = format_address(value)
            out[option.name] = value
        out["config_file"] = self.config_file
        out["origins"] = {k: f"{v.file}: {v.key}" for k, v in self.origins.items()}
        return out


# --- layers --------------------------------------------------------------------------------


def _from_file(path: str) -> dict[str, tuple[Any, Origin]]:
    data = load_yaml(path)
    root = Section(data, path)
    folder = Path(path).parent
    out: dict[str, tuple[Any, Origin]] = {}
    for name in root.names():
        if name not in _BY_NAME:
            continue  # reported by done() below, with the file and key
        option = _BY_NAME[name]
        origin = Origin(path, name)
        value = _checked(option, root.raw(name), text=False, origin=origin)
        if _is_relative_path(option, value):
            value = str(folder / value)
        out[name] = (value, origin)
    root.done()
    return out


def _is_relative_path(option: Option, value: Any) -> bool:
    if not isinstance(value, str) or os.path.isabs(value):
        return False
    if option.name == "machine":  # a bare name means a shipped description
        return "/" in value or value.endswith((".yaml", ".yml"))
    return option.path


def _from_env(environ: Mapping[str, str]) -> dict[str, tuple[Any, Origin]]:
    out: dict[str, tuple[Any, Origin]] = {}
    for variable, text in environ.items():
        if not variable.startswith(ENV_PREFIX) or variable == ENV_PREFIX + "CONFIG":
            continue
        name = variable[len(ENV_PREFIX) :].lower()
        origin = Origin(ENV_ORIGIN, variable)
        option = _BY_NAME.get(name)
        if option is None:
            raise origin.error("unknown variable (misspelt, or not an option of revnm-hil)")
        out[name] = (_checked(option, text, text=True, origin=origin), origin)
    return out


def _from_cli(values: Mapping[str, Any]) -> dict[str, tuple[Any, Origin]]:
    out: dict[str, tuple[Any, Origin]] = {}
    for name, value in values.items():
        if value is None:
            continue  # not given
        option = _BY_NAME[name]
        origin = Origin(CLI_ORIGIN, option.flag)
        # Booleans come from --x / --no-x already typed; everything else is text.
        text = not isinstance(value, bool)
        out[name] = (_checked(option, value, text=text, origin=origin), origin)
    return out


def _checked(option: Option, value: Any, *, text: bool, origin: Origin) -> Any:
    try:
        return option.check(value, text)
    except ValueError as error:
        raise origin.error(str(error)) from None


def build_config(
    cli: Mapping[str, Any],
    environ: Mapping[str, str],
    config_file: str | None,
) -> HilConfig:
    """Merge the layers (defaults < file < environment < command line) into a `HilConfig`.

    `cli` maps option names to the values given on the command line (None: not given).
    `config_file` is the ``--config`` path, or ``REVNM_HIL_CONFIG``, or None.
    Raises `ConfigError` naming the origin of a bad value.
    """
    merged: dict[str, tuple[Any, Origin]] = {
        o.name: (o.default, Origin(DEFAULTS_ORIGIN, o.name)) for o in OPTIONS
    }
    # Joint angles merge by joint: a layer naming only the boom keeps the arm of the layer below.
    angles: dict[str, float] = dict(_BY_NAME["initial_q"].default)
    layers = [_from_file(config_file)] if config_file is not None else []
    layers += [_from_env(environ), _from_cli(cli)]
    for layer in layers:
        if "initial_q" in layer:
            angles.update(layer["initial_q"][0])
        merged.update(layer)
    values = {name: value for name, (value, _) in merged.items()}
    values["initial_q"] = angles
    origins = {
        name: origin for name, (_, origin) in merged.items() if origin.file != DEFAULTS_ORIGIN
    }
    return HilConfig(**values, config_file=config_file, origins=origins)


# --- checks that need the machine ----------------------------------------------------------


@dataclass(frozen=True)
class Resolved:
    """What the config refers to, loaded and checked against the machine."""

    machine: MachineDescription
    q0: np.ndarray  #: rad, joint order
    faults: tuple[FaultSpec, ...]
    key: bytes | None


def resolve(config: HilConfig, q_min: np.ndarray, q_max: np.ndarray) -> Resolved:
    """Load the machine, the scenario and the key; check q0 against the joint range.

    Raises `ConfigError` naming the option's origin (or the file and key inside the machine
    or scenario file). `q_min`, `q_max` are the plant's joint limits, rad.
    """
    machine = load_machine_checked(config)
    joints = machine.joint_names
    origin = config.origin("initial_q")
    q0 = []
    for name in config.initial_q:
        if name not in joints:
            raise origin.error(f"unknown joint {name!r}, expected {list(joints)}")
    for i, name in enumerate(joints):
        if name not in config.initial_q:
            raise origin.error(f"no initial angle for joint {name!r}")
        angle = config.initial_q[name]
        if not q_min[i] <= angle <= q_max[i]:
            raise origin.error(
                f"{name}: {angle} rad is outside the joint range "
                f"{q_min[i]:.4f} .. {q_max[i]:.4f} rad"
            )
        q0.append(angle)
    return Resolved(machine, np.array(q0), load_faults(config, machine), read_key(config))


def load_machine_checked(config: HilConfig) -> MachineDescription:
    try:
        machine = load_machine(config.machine)
    except ConfigError as error:
        if error.key == "" and "cannot read" in error.reason:
            origin = config.origin("machine")
            raise origin.error(f"no machine {config.machine!r}: {error.reason}") from None
        raise
    machine.require_plant()
    return machine


def load_faults(config: HilConfig, machine: MachineDescription) -> tuple[FaultSpec, ...]:
    scenario = config.scenario
    if scenario is None:
        return ()
    if isinstance(scenario, str):
        if not Path(scenario).is_file():
            raise config.origin("scenario").error(f"no scenario file {scenario!r}")
        return load_scenario(scenario, machine.joint_names, machine.sampling_period)
    origin = config.origin("scenario")
    return parse_scenario(
        scenario, origin.file, machine.joint_names, machine.sampling_period, path="scenario"
    )


def read_key(config: HilConfig) -> bytes | None:
    """The HMAC key from ``key_file`` (its bytes, exactly), checked to be >= 16 bytes."""
    if config.key_file is None:
        return None
    origin = config.origin("key_file")
    try:
        key = Path(config.key_file).read_bytes()
    except OSError as error:
        raise origin.error(f"cannot read {config.key_file}: {error.strerror or error}") from None
    try:
        return check_key(key)
    except LocalProtocolError as error:
        raise origin.error(f"{config.key_file}: {error}") from None


def key_file_is_private(path: str) -> bool:
    """False when group or others may read the key file (logged as a warning)."""
    return os.stat(path).st_mode & 0o077 == 0


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"
