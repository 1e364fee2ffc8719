"""revnm-daemon's configuration: defaults < config file < environment < command line.

Every option has one name: the config-file key (``tick_budget``), the environment variable
(``REVNM_DAEMON_TICK_BUDGET``) and the flag (``--tick-budget``); the machinery, the value
checks and the error format (``<file>: <key>: <reason>``, ``environment: REVNM_DAEMON_X: ...``,
``command line: --x: ...``) are :mod:`revnm.options`, shared with ``revnm-hil``.

The config file also holds the ``control`` section (task, controller and gains, limits, start
logic, checks), read from the file only by :meth:`revnm.control.ControlLoop.from_config`; two
options override parts of it from the command line or the environment:

- ``--task-preset simulation|experiment`` makes the task the paper's circle of that name
  (``simulation``: x = 6.80 + cos(0.2 pi t), y = -2.12 + sin(0.2 pi t); ``experiment``:
  x = 6.77 + cos(0.1 pi t), y = 1.39 + sin(0.1 pi t), m); ``laps``, ``ramp`` and ``phase`` of a
  circle task in the file are kept, everything else of the file's task is replaced;
- ``--controller pd|pd_compensated`` sets ``control.controller.kind``; switching to ``pd``
  drops the compensation keys (``dead_zone``, ``hysteresis``, ``smoothing``, ``scale``), the
  gains stay.

An error in an overridden part names the override (``command line: --task-preset: ...``).

:func:`build_config` merges and checks each value; :func:`resolve` then loads what the values
refer to (machine, key, control section, telemetry path) into the service's
:class:`~revnm_daemon.service.DaemonSettings`. Both raise :class:`revnm.config.ConfigError`;
nothing is started before both have passed.
"""

from __future__ import annotations

import copy
import datetime
import os
import secrets
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Final

from revnm.commissioning import Commissioning, load_commissioning
from revnm.config import ConfigError, Section
from revnm.control import ControlLoop, OverrunPolicy
from revnm.control.controllers import CONTROLLER_KINDS, HYBRID_LIMIT_KEYS
from revnm.control.learning import LearnedFeedforward, load_learned
from revnm.logs import LOG_LEVELS
from revnm.machine import DEFAULT_MACHINE, MachineDescription
from revnm.options import (
    CLI_ORIGIN,
    DEFAULTS_ORIGIN,
    OFF,
    Address,
    Option,
    OptionSet,
    Origin,
    address,
    choice,
    integer,
    is_machine_path,
    load_machine_option,
    number,
    optional_path,
    parse_address,
    read_key,
    show_address,
    string,
)
from revnm.protocol import EPOCH_MAX
from revnm_daemon.model import ModelError, ModelSlot, load_model
from revnm_daemon.service import DaemonSettings

__all__ = [
    "ENV_PREFIX",
    "EXAMPLE_CONFIG",
    "OPTIONS",
    "OPTION_SET",
    "DaemonConfig",
    "build_config",
    "resolve",
    "telemetry_path",
]

ENV_PREFIX: Final = "REVNM_DAEMON_"
#: The shipped example (the bench rig on this computer); also the systemd install's template.
EXAMPLE_CONFIG: Final = Path(__file__).parent / "configs" / "daemon.yaml"
AUTO: Final = "auto"
TASK_PRESETS: Final = ("simulation", "experiment")
CONTROLLERS: Final = CONTROLLER_KINDS
# Keys only the compensated and hybrid controllers read (controller_from_config).
_COMPENSATION_KEYS: Final = ("dead_zone", "hysteresis", "smoothing", "scale")
# Keys only the hybrid controller reads.
_HYBRID_KEYS: Final = ("k1", "k2", "k3", "t_window", "h_source", *HYBRID_LIMIT_KEYS)
DEFAULT_MODEL: Final = "default"
#: Where the shipped models live: <machine name>.onnx, exported by tools/export_onnx.py.
SHIPPED_MODELS: Final = Path(__file__).parent / "models"
# Keys of a circle task that --task-preset keeps: how long and how it starts, not its shape.
_KEPT_CIRCLE_KEYS: Final = ("laps", "ramp", "phase")


# --- value kinds of the daemon's own options -------------------------------------------------


def _cab_address(value: Any, text: bool) -> Address:
    host, port = parse_address(value)
    if port == 0:
        raise ValueError("the cab's port must be in 1 .. 65535 (0 is only for a local bind)")
    return host, port


def _telemetry(value: Any, text: bool) -> str | None:
    """A CSV path, a folder (``DIR/``: a new file per run in it), ``auto``, or none."""
    if value is None or value is False or (isinstance(value, str) and value.strip().lower() in OFF):
        return None
    if not isinstance(value, str):
        raise ValueError(f"must be a CSV path, 'DIR/', 'auto' or none, got {value!r}")
    return value.strip()


def _model(value: Any, text: bool) -> str | None:
    """``default`` (the shipped model of the machine), an ONNX path, or none."""
    if value is None or value is False or (isinstance(value, str) and value.strip().lower() in OFF):
        return None
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f"must be 'default', an ONNX path or none, got {value!r}")
    return value.strip()


def _tick_stall(value: Any, text: bool) -> float | None:
    """s, or ``period`` (none): the machine's sampling period."""
    if value is None or (isinstance(value, str) and value.strip().lower() in ("period", "none")):
        return None
    return number(value, text, gt=0.0)


def _epoch(value: Any, text: bool) -> int | str:
    if isinstance(value, str) and value.strip().lower() == "random":
        return "random"
    return integer(value, text, ge=0, le=EPOCH_MAX)


OPTION_SET: Final = OptionSet(ENV_PREFIX, (
    Option("machine", string, DEFAULT_MACHINE,
           "machine description: a shipped name or a YAML path (joint names, kinematics, "
           "limits, sampling period; its plant section is not needed)", "NAME|PATH",
           path=is_machine_path),
    Option("commissioning", optional_path, None,
           "commissioning file of this machine (revnm-identify analyse: dead zones, rates, "
           "start delays, sensor noise, pressures seen); the start logic, checks, monitor "
           "and the compensators' dead zone default to values derived from it "
           "(revnm.control.derived); refused when made for another description; none: "
           "the description's defaults", "PATH", path=True),
    Option("learned", optional_path, None,
           "learned feedforward of this task (revnm-learn-pass, tools/learn_pass.py: iterative "
           "learning over repeated passes, revnm.control.learning), added to the command on "
           "the task; read at start (restart after an update); "
           "refused when learned on another machine description, task or controller "
           "section; none: off", "PATH", path=True),
    Option("listen", address, ("127.0.0.1", 47800),
           "UDP address the controller binds (PROTOCOL.md port 47800; port 0: any free port, "
           "logged in the 'listening' event); 0.0.0.0:47800 or [::]:47800 serves a cab on "
           "another computer", "HOST:PORT", show=show_address),
    Option("cab", _cab_address, ("127.0.0.1", 47801),
           "UDP address of the cab computer (or revnm-hil), where commands go "
           "(PROTOCOL.md port 47801)", "HOST:PORT", show=show_address),
    Option("key_file", optional_path, None,
           "file whose bytes, exactly, are the HMAC key shared with the cab (at least 16; "
           "e.g. 'head -c 32 /dev/urandom > link.key'); none: unauthenticated", "PATH",
           path=True),
    Option("watchdog", partial(number, gt=0.0), 0.25,
           "controller watchdog: s without a valid state before the trajectory clock stops "
           "and hold is sent at the nominal rate (PROTOCOL.md: 250 ms); must exceed the "
           "machine's sampling period", "S"),
    Option("arming_count", partial(integer, ge=1, le=10_000), 20,
           "consecutive good states (operator enable set, e-stop and sensor fault clear) "
           "before the first drive command (PROTOCOL.md: 20)", "N"),
    Option("tick_budget", partial(number, gt=0.0), 0.02,
           "s of compute from state in to command out beyond which a tick is an overrun "
           "(counted and logged; a tick longer than the sampling period is a supervisor "
           "fault at once); at most the sampling period", "S"),
    Option("tick_stall", _tick_stall, None,
           "s of one tick that is a supervisor fault by itself (a stall: the next state was "
           "due); period (default): the sampling period. Only a lockstep bench, whose cab "
           "waits for each answer, has a reason to raise it", "S|period"),
    Option("overrun_limit", partial(integer, ge=1, le=10_000), 3,
           "overruns within overrun_window ticks that are a supervisor fault (1: every "
           "overrun is; revnm.control.overrun)", "N"),
    Option("overrun_window", partial(integer, ge=1, le=10_000), 20,
           "ticks over which overruns are counted against overrun_limit (20: one second "
           "at 20 Hz)", "N"),
    Option("telemetry", _telemetry, None,
           "telemetry CSV, one row per tick (appended to if it exists); 'DIR/' or 'auto' "
           "(the working directory) writes a new DIR/telemetry-<UTC time>-<epoch>.csv per "
           "run; none: off", "PATH|DIR/|auto|none", path=lambda value: value != AUTO),
    Option("model", _model, DEFAULT_MODEL,
           "RevNM model (ONNX, tools/export_onnx.py) the hybrid controller runs: 'default' "
           "(the model shipped for the machine, if there is one), a path (a deploy "
           "replaces the file atomically and the daemon swaps it in), or none; loaded, "
           "checked against the machine description and warmed up before READY",
           "default|PATH|none", path=lambda value: value != DEFAULT_MODEL),
    Option("model_refresh", partial(number, ge=0.0), 2.0,
           "s between checks of the model file for a new deploy (0: never); a file that "
           "fails to load is logged and the previous model kept", "S"),
    Option("epoch", _epoch, "random",
           "this run's epoch (PROTOCOL.md), 0 .. 2^63-1; 'random' draws one at start, as "
           "the protocol wants: set it only for reproducible tests", "N|random"),
    Option("log_level", choice(LOG_LEVELS), "info",
           "structlog JSON log level (stderr; journald under systemd)", "LEVEL"),
    Option("status_interval", partial(number, gt=0.0), 1.0,
           "s between STATUS= updates to systemd (and 'stats' lines at debug level)", "S"),
    Option("task_preset", choice(TASK_PRESETS), None,
           "override the control section's task with the paper's circle of that name "
           "(simulation or experiment; a file circle's laps, ramp and phase are kept)",
           "NAME", in_file=False),
    Option("controller", choice(CONTROLLERS), None,
           "override control.controller.kind: pd (the manufacturer's baseline), "
           "pd_compensated (PD + dead-zone compensation) or hybrid (RevNM inversion + PD, "
           "needs a model); gains stay", "KIND", in_file=False),
), program="revnm-daemon", file_sections=("control",))  # fmt: skip
OPTIONS: Final[tuple[Option, ...]] = OPTION_SET.options


@dataclass(frozen=True)
class DaemonConfig:
    """The merged, checked option values; `origins` says where each non-default came from.

    ``control`` is the file's raw ``control`` section (None without a file or section).
    """

    machine: str
    commissioning: str | None
    learned: str | None
    listen: Address
    cab: Address
    key_file: str | None
    watchdog: float  #: s
    arming_count: int  #: states
    tick_budget: float  #: s
    tick_stall: float | None  #: s; None: the sampling period
    overrun_limit: int  #: overruns
    overrun_window: int  #: ticks
    telemetry: str | None
    epoch: int | str  #: an int, or "random"
    log_level: str
    status_interval: float  #: s
    model: str | None
    model_refresh: float  #: s
    task_preset: str | None
    controller: str | None
    control: Any = None
    config_file: str | None = None
    origins: Mapping[str, Origin] = field(default_factory=dict)

    def origin(self, name: str) -> Origin:
        return self.origins.get(name, Origin(DEFAULTS_ORIGIN, name))

    def values(self) -> dict[str, Any]:
        return {option.name: getattr(self, option.name) for option in OPTIONS}

    def public(self) -> dict[str, Any]:
        """JSON-ready: every option, the effective control section and the origins (the key
        file's path is shown, never the key)."""
        out = OPTION_SET.public(self.values(), self.origins, self.config_file)
        out["control"] = self.effective_control()
        return out

    def effective_control(self) -> Any:
        """The control section with the --task-preset / --controller overrides applied."""
        if not isinstance(self.control, Mapping):
            return self.control  # None, or a wrong type reported by resolve()
        section = copy.deepcopy(dict(self.control))
        if self.task_preset is not None:
            task = section.get("task")
            kept = {}
            if isinstance(task, Mapping) and task.get("kind") == "circle":
                kept = {k: task[k] for k in _KEPT_CIRCLE_KEYS if k in task}
            section["task"] = {"kind": "circle", "preset": self.task_preset, **kept}
        if self.controller is not None:
            controller = section.get("controller")
            controller = dict(controller) if isinstance(controller, Mapping) else {}
            controller["kind"] = self.controller
            dropped = () if self.controller == "hybrid" else _HYBRID_KEYS
            if self.controller == "pd":
                dropped = (*dropped, *_COMPENSATION_KEYS)
            for key in dropped:
                controller.pop(key, None)
            section["controller"] = controller
        return section


def build_config(
    cli: Mapping[str, Any], environ: Mapping[str, str], config_file: str | None
) -> DaemonConfig:
    """Merge defaults < `config_file` < `environ` (``REVNM_DAEMON_*``) < `cli` (option name ->
    the flag's text, None when not given); check every value. Raises `ConfigError`."""
    merged = OPTION_SET.merge(cli, environ, config_file)
    return DaemonConfig(
        **merged.values,
        control=merged.sections.get("control"),
        config_file=config_file,
        origins=merged.origins,
    )


# --- what the options refer to ------------------------------------------------------------------


def resolve(config: DaemonConfig, *, now: datetime.datetime | None = None) -> DaemonSettings:
    """Load and check what `config` refers to: the machine, the key, the control section and
    the telemetry path; draw the epoch. `now` (UTC) names an automatic telemetry file.

    Raises `ConfigError` naming the option's origin, or the file and key inside the machine
    description or the control section.
    """
    machine = load_machine_option(config.machine, config.origin("machine"))
    period = machine.sampling_period
    if not config.watchdog > period:
        raise config.origin("watchdog").error(
            f"{config.watchdog} s must exceed the sampling period, {period} s, of {machine.name}"
        )
    if config.tick_budget > period:
        raise config.origin("tick_budget").error(
            f"{config.tick_budget} s is more than the sampling period, {period} s, "
            f"of {machine.name}: an overrun would go unnoticed"
        )
    if config.overrun_limit > config.overrun_window:
        raise config.origin("overrun_limit").error(
            f"{config.overrun_limit} overruns can never happen within overrun_window = "
            f"{config.overrun_window} ticks"
        )
    stall = period if config.tick_stall is None else config.tick_stall
    if stall < config.tick_budget:
        raise config.origin("tick_stall").error(
            f"{stall} s is less than tick_budget = {config.tick_budget} s"
        )
    overrun = OverrunPolicy(config.tick_budget, stall, config.overrun_limit, config.overrun_window)
    key = read_key(config.key_file, config.origin("key_file"))
    model_path = model_file(config.model, machine)
    slot = None
    if model_path is not None:
        try:
            slot = ModelSlot(machine, load_model(model_path, machine))
        except ModelError as exc:
            raise config.origin("model").error(str(exc)) from None
    commissioning = None
    if config.commissioning is not None:
        origin = config.origin("commissioning")
        if not Path(config.commissioning).is_file():
            raise origin.error(f"{config.commissioning}: no such file")
        commissioning = load_commissioning(config.commissioning, machine)  # names file, key
    learned = None
    if config.learned is not None:
        if not Path(config.learned).is_file():
            raise config.origin("learned").error(f"{config.learned}: no such file")
        learned = load_learned(config.learned, machine)  # names file, key
    control = _control_loop(config, machine, slot.model if slot else None, commissioning, learned)
    epoch = secrets.randbits(63) if config.epoch == "random" else int(config.epoch)
    telemetry = None
    if config.telemetry is not None:
        telemetry = telemetry_path(config.telemetry, epoch, now)
        _check_writable(telemetry, config.origin("telemetry"))
    return DaemonSettings(
        machine=machine,
        control=control,
        listen=config.listen,
        cab=config.cab,
        key=key,
        watchdog=config.watchdog,
        arming_count=config.arming_count,
        overrun=overrun,
        telemetry=telemetry,
        epoch=epoch,
        status_interval=config.status_interval,
        model_slot=slot,
        model_path=model_path,
        model_refresh=config.model_refresh,
    )


def model_file(value: str | None, machine: MachineDescription) -> Path | None:
    """The model file the ``model`` option names: ``default`` is the shipped model of the
    machine (None when there is none), otherwise the path; None for none."""
    if value is None:
        return None
    if value == DEFAULT_MODEL:
        shipped = SHIPPED_MODELS / f"{machine.name}.onnx"
        return shipped if shipped.is_file() else None
    return Path(value)


def _control_loop(
    config: DaemonConfig,
    machine: MachineDescription,
    model: object | None,
    commissioning: Commissioning | None = None,
    learned: LearnedFeedforward | None = None,
) -> ControlLoop:
    if config.control is None:
        if config.config_file is None:
            raise ConfigError(
                CLI_ORIGIN,
                "--config",
                "required: the control section (task, controller) is read from a config file "
                f"only; the shipped example is {EXAMPLE_CONFIG}",
            )
        raise ConfigError(config.config_file, "control", "required key is missing")
    source = config.config_file or "control"
    if not isinstance(config.control, Mapping):
        Section(config.control, source, "control")  # raises, naming file and key
    section = Section(config.effective_control(), source, "control")
    try:
        return ControlLoop.from_config(
            section,
            machine,
            source=source,
            model=model,
            commissioning=commissioning,
            learned=learned,
        )
    except ConfigError as error:
        # An error inside an overridden part is the override's, not the file's.
        for name, part in (("task_preset", "control.task"), ("controller", "control.controller")):
            if getattr(config, name) is not None and _within(error.key, part):
                raise config.origin(name).error(f"{error.key}: {error.reason}") from None
        raise


def _within(key: str, part: str) -> bool:
    return key == part or key.startswith((part + ".", part + "["))


def telemetry_path(value: str, epoch: int, now: datetime.datetime | None = None) -> Path:
    """The CSV file for the telemetry option's `value`: the path itself, or, for ``auto``
    (the working directory) and ``DIR/``, ``telemetry-<UTC YYYYmmddTHHMMSSZ>-<epoch>.csv``."""
    if value != AUTO and not value.endswith(("/", os.sep)):
        return Path(value)
    folder = Path.cwd() if value == AUTO else Path(value)
    stamp = (now or datetime.datetime.now(datetime.UTC)).strftime("%Y%m%dT%H%M%SZ")
    return folder / f"telemetry-{stamp}-{epoch}.csv"


def _check_writable(path: Path, origin: Origin) -> None:
    """Refuse a telemetry path that cannot be written, before anything starts."""
    if path.is_dir():
        raise origin.error(f"{path} is a directory (end it with '/' for a file per run in it)")
    if path.exists():
        if not os.access(path, os.W_OK):
            raise origin.error(f"{path} is not writable")
        return
    folder = path.parent
    while not folder.exists():  # the writer creates the missing folders
        folder = folder.parent
    if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
        raise origin.error(f"cannot create {path}: {folder} is not a writable directory")
