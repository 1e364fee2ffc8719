"""Layered program options: defaults < config file < environment < command line.

Every program of the project (``revnm-daemon``, ``revnm-hil``) describes its options once, as a
table of :class:`Option`, and gets the same behaviour from an :class:`OptionSet`:

- one name per option: the config-file key ``lockstep_wait``, the environment variable
  ``<PREFIX>LOCKSTEP_WAIT`` and the flag ``--lockstep-wait``;
- each layer overrides only the options it sets; every value, from whichever layer, goes
  through the option's one check (a *value kind*, below), YAML-typed from a file, text from
  the environment and the command line;
- an error names where the value came from, as a :class:`revnm.config.ConfigError`:
  ``<file>: <key>: <reason>``, ``environment: <PREFIX>SEED: <reason>`` or
  ``command line: --seed: <reason>`` (the programs exit with code 2 on it);
- unknown keys in the file and unknown ``<PREFIX>*`` variables are errors, like every typo;
- paths read from a file are relative to the file's folder; from the environment and the
  command line, to the working directory.

A value kind is a function ``check(value, text) -> value`` that raises ``ValueError`` with the
reason; ``text`` is True for environment and command-line values (strings to parse), False for
YAML values (already typed: a YAML ``1`` is not a boolean). Bounded kinds take their bounds as
keywords: ``functools.partial(number, gt=0.0)``.

Sans-IO apart from reading the config file and the key file: no clock, no sockets.
"""

from __future__ import annotations

import argparse
import ipaddress
import math
import os
import textwrap
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Final

from revnm.config import ConfigError, Section, load_yaml
from revnm.machine import MachineDescription, is_machine_path, load_machine
from revnm.protocol import LocalProtocolError, check_key

__all__ = [
    "CLI_ORIGIN",
    "DEFAULTS_ORIGIN",
    "ENV_ORIGIN",
    "OFF",
    "Address",
    "Check",
    "Merged",
    "Option",
    "OptionSet",
    "Origin",
    "address",
    "boolean",
    "choice",
    "format_address",
    "integer",
    "is_loopback",
    "is_machine_path",
    "load_machine_option",
    "number",
    "optional_address",
    "optional_number",
    "optional_path",
    "parse_address",
    "read_key",
    "show_address",
    "string",
]

Address = tuple[str, int]
Check = Callable[[Any, bool], Any]

DEFAULTS_ORIGIN: Final = "defaults"
ENV_ORIGIN: Final = "environment"
CLI_ORIGIN: Final = "command line"
#: Text meaning "none / disabled" for the optional kinds (lower-cased, stripped).
OFF: Final = ("off", "none", "")


@dataclass(frozen=True)
class Origin:
    """Where a value came from, for error messages: (file, key) as `ConfigError` takes them.

    ``file`` is a config file's path, ``"environment"``, ``"command line"`` or ``"defaults"``;
    ``key`` the file key, the variable or the flag.
    """

    file: str
    key: str

    def error(self, reason: str) -> ConfigError:
        return ConfigError(self.file, self.key, reason)

    def __str__(self) -> str:
        return f"{self.file}: {self.key}"


# --- value kinds: one check per kind, for YAML values and for text (env / CLI) -------------


def number(value: Any, text: bool, *, gt: float | None = None, ge: float | None = None) -> float:
    """A finite real number (never a YAML boolean), checked against the bounds."""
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


def integer(value: Any, text: bool, *, ge: int, le: int) -> int:
    """An integer in ``ge .. le``; text may be decimal, ``0x..``, ``0o..`` or ``0b..``."""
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


def boolean(value: Any, text: bool) -> bool:
    """YAML true/false; as text also 1/0, yes/no, on/off."""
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


def choice(choices: tuple[str, ...]) -> Check:
    """The kind "one of `choices`" (exact, case-sensitive)."""

    def check(value: Any, text: bool) -> str:
        if not isinstance(value, str) or value not in choices:
            raise ValueError(f"must be one of {', '.join(choices)}; got {value!r}")
        return value

    return check


def string(value: Any, text: bool) -> str:
    """A non-empty string."""
    if not isinstance(value, str) or not value:
        raise ValueError(f"must be a non-empty string, got {value!r}")
    return value


def parse_address(text: str) -> Address:
    """``host:port`` or ``[v6]:port`` -> (host, port), port 0 .. 65535; raises ValueError."""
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
    """(host, port) -> ``host:port``, or ``[host]:port`` for an IPv6 host."""
    host, port = address[0], address[1]
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def show_address(value: Address | None) -> str | None:
    """`format_address` that passes None (an address option that is off) through."""
    return None if value is None else format_address(value)


def address(value: Any, text: bool) -> Address:
    """A UDP address ``host:port`` (port 0: any free port, for a local bind)."""
    return parse_address(value)


def optional_address(value: Any, text: bool) -> Address | None:
    """An address, or off (``off``, ``none``, empty, YAML null)."""
    # `control: off` in YAML 1.1 arrives as the boolean false.
    if value is None or value is False or (isinstance(value, str) and value.strip().lower() in OFF):
        return None
    return parse_address(value)


def optional_number(value: Any, text: bool) -> float | None:
    """A number > 0, or off (YAML null; as text ``off``, ``none`` or empty)."""
    if value is None or (text and str(value).strip().lower() in OFF):
        return None
    return number(value, text, gt=0.0)


def optional_path(value: Any, text: bool) -> str | None:
    """A path, or none (YAML null or empty)."""
    if value is None or (isinstance(value, str) and value.strip() == ""):
        return None
    if not isinstance(value, str):
        raise ValueError(f"must be a path, got {value!r}")
    return value


def is_loopback(host: str) -> bool:
    """True for a loopback IP address or ``localhost`` (for "no key off loopback" warnings)."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


# --- options --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Option:
    """One option: its name (config key), check, default, help text and metavar.

    ``env`` and ``flag`` derive from the name; the environment prefix is the
    :class:`OptionSet`'s (an option outside a set has the bare upper-case name).
    """

    name: str
    check: Check
    default: Any
    help: str
    metavar: str | None = None
    #: a path, relative to the config file's folder when read from one; a callable decides
    #: per value (e.g. `is_machine_path`: a bare machine name is not a path)
    path: bool | Callable[[str], bool] = False
    boolean: bool = False  #: a flag pair --x / --no-x on the command line
    #: how the lower layers' value and this layer's combine (default: this layer's replaces)
    merge: Callable[[Any, Any], Any] | None = None
    #: JSON-ready form of a value (--print-config, logs and the help's default)
    show: Callable[[Any], Any] | None = None
    default_text: str | None = None  #: the help's default, when `show(default)` says too little
    in_file: bool = True  #: False: command line and environment only
    prefix: str = ""  #: set by OptionSet

    @property
    def env(self) -> str:
        return self.prefix + self.name.upper()

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    def shown(self, value: Any) -> Any:
        return value if self.show is None or value is None else self.show(value)

    def help_default(self) -> str:
        if self.default_text is not None:
            return self.default_text
        value = self.shown(self.default)
        if value is None:
            return "none"
        if isinstance(value, Mapping):  # the text form of a mapping option: k=v,k=v
            return ",".join(f"{k}={v}" for k, v in value.items())
        return str(value)

    def is_relative_path(self, value: Any) -> bool:
        if not self.path or not isinstance(value, str) or os.path.isabs(value):
            return False
        return self.path(value) if callable(self.path) else True


Layer = dict[str, tuple[Any, Origin]]


@dataclass(frozen=True)
class Merged:
    """The merged layers: a value for every option, and where the non-default ones came from.

    ``sections`` holds the file-only sections (raw YAML values; absent when not in the file).
    """

    values: dict[str, Any]
    origins: dict[str, Origin]
    sections: dict[str, Any] = field(default_factory=dict)
    config_file: str | None = None


class OptionSet:
    """A program's option table, its environment prefix and its file-only sections.

    ``prefix``: e.g. ``"REVNM_DAEMON_"``; ``<prefix>CONFIG`` names the config file.
    ``file_sections``: top-level file keys that are not options but structured sections read
    from the file only (e.g. the daemon's ``control``); they come back raw in
    :attr:`Merged.sections` for their own strict reader. ``program`` names the program in
    messages.
    """

    def __init__(
        self,
        prefix: str,
        options: Iterable[Option],
        *,
        program: str,
        file_sections: Iterable[str] = (),
    ) -> None:
        self.prefix = prefix
        self.program = program
        self.options: tuple[Option, ...] = tuple(replace(o, prefix=prefix) for o in options)
        self.by_name: dict[str, Option] = {o.name: o for o in self.options}
        if len(self.by_name) != len(self.options):
            raise ValueError("option names must be unique")
        self.file_sections = tuple(file_sections)
        if set(self.file_sections) & set(self.by_name):
            raise ValueError("a file section cannot share an option's name")

    @property
    def config_variable(self) -> str:
        """The environment variable naming the config file."""
        return self.prefix + "CONFIG"

    def config_file(self, flag_value: str | None, environ: Mapping[str, str]) -> str | None:
        """``--config`` if given, else ``<prefix>CONFIG`` (empty means none), else None."""
        return flag_value or environ.get(self.config_variable) or None

    # --- layers ------------------------------------------------------------------------------

    def from_file(self, path: str) -> tuple[Layer, dict[str, Any]]:
        """The options set in the file, and its file-only sections (raw)."""
        root = Section(load_yaml(path), path)
        folder = os.path.dirname(path) or "."
        layer: Layer = {}
        sections: dict[str, Any] = {}
        for name in root.names():
            if name in self.file_sections:
                sections[name] = root.raw(name)
                continue
            option = self.by_name.get(name)
            if option is None:
                continue  # reported by done() below, with the file and key
            origin = Origin(path, name)
            if not option.in_file:
                raise origin.error(
                    f"not a config-file key: give it as {option.flag} or {option.env}"
                )
            value = _checked(option, root.raw(name), text=False, origin=origin)
            if option.is_relative_path(value):
                value = os.path.join(folder, value)  # (keeps a trailing "/", unlike Path)
            layer[name] = (value, origin)
        root.done()
        return layer, sections

    def from_env(self, environ: Mapping[str, str]) -> Layer:
        layer: Layer = {}
        for variable, text in environ.items():
            if not variable.startswith(self.prefix) or variable == self.config_variable:
                continue
            name = variable[len(self.prefix) :].lower()
            origin = Origin(ENV_ORIGIN, variable)
            option = self.by_name.get(name)
            if option is None:
                raise origin.error(
                    f"unknown variable (misspelt, or not an option of {self.program})"
                )
            layer[name] = (_checked(option, text, text=True, origin=origin), origin)
        return layer

    def from_cli(self, values: Mapping[str, Any]) -> Layer:
        """`values` maps option names to what argparse parsed (None: not given)."""
        layer: Layer = {}
        for name, value in values.items():
            if value is None:
                continue
            option = self.by_name[name]
            origin = Origin(CLI_ORIGIN, option.flag)
            # Booleans come from --x / --no-x already typed; everything else is text.
            text = not isinstance(value, bool)
            layer[name] = (_checked(option, value, text=text, origin=origin), origin)
        return layer

    def merge(
        self, cli: Mapping[str, Any], environ: Mapping[str, str], config_file: str | None
    ) -> Merged:
        """Merge defaults < file < environment < command line; raises `ConfigError`."""
        values = {o.name: o.default for o in self.options}
        origins: dict[str, Origin] = {}
        sections: dict[str, Any] = {}
        layers: list[Layer] = []
        if config_file is not None:
            file_layer, sections = self.from_file(config_file)
            layers.append(file_layer)
        layers += [self.from_env(environ), self.from_cli(cli)]
        for layer in layers:
            for name, (value, origin) in layer.items():
                combine = self.by_name[name].merge
                values[name] = value if combine is None else combine(values[name], value)
                origins[name] = origin
        return Merged(values, origins, sections, config_file)

    # --- presentation --------------------------------------------------------------------------

    def public(
        self,
        values: Mapping[str, Any],
        origins: Mapping[str, Origin],
        config_file: str | None,
    ) -> dict[str, Any]:
        """JSON-ready `values` (via each option's ``show``), the config file and the origin
        of every non-default value, for --print-config and the start-up log line."""
        out: dict[str, Any] = {o.name: o.shown(values[o.name]) for o in self.options}
        out["config_file"] = config_file
        out["origins"] = {name: str(origin) for name, origin in origins.items()}
        return out

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        """One argument per option, dest = option name, default None (= not given); the help
        text names the environment variable and the default."""
        for option in self.options:
            text = textwrap.shorten(option.help, 1000)
            help_text = f"{text} (env {option.env}; default {option.help_default()})"
            if option.boolean:
                parser.add_argument(
                    option.flag,
                    dest=option.name,
                    action=argparse.BooleanOptionalAction,
                    default=None,
                    help=help_text,
                )
            else:
                parser.add_argument(
                    option.flag, dest=option.name, metavar=option.metavar, help=help_text
                )

    def parser(self, description: str, epilog: str) -> argparse.ArgumentParser:
        """The program's command line: ``--config``, ``--print-config`` and every option."""
        parser = argparse.ArgumentParser(
            prog=self.program,
            description=description,
            epilog=epilog,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        self.add_config_arguments(parser)
        self.add_arguments(parser)
        return parser

    def add_config_arguments(self, parser: argparse.ArgumentParser) -> None:
        """``--config PATH`` and ``--print-config``, worded the same for every program."""
        parser.add_argument(
            "--config",
            metavar="PATH",
            help=f"YAML config file (env {self.config_variable}); keys are the option names below",
        )
        parser.add_argument(
            "--print-config",
            action="store_true",
            help="print the merged configuration (with the origin of every value) as JSON, exit",
        )


def _checked(option: Option, value: Any, *, text: bool, origin: Origin) -> Any:
    try:
        return option.check(value, text)
    except ValueError as error:
        raise origin.error(str(error)) from None


# --- what options refer to ------------------------------------------------------------------


def load_machine_option(name_or_path: str, origin: Origin) -> MachineDescription:
    """Load the machine an option names; a missing description is reported on the option
    (errors inside the description name that file and key)."""
    try:
        return load_machine(name_or_path)
    except ConfigError as error:
        if error.key == "" and "cannot read" in error.reason:
            raise origin.error(f"no machine {name_or_path!r}: {error.reason}") from None
        raise


def read_key(path: str | Path | None, origin: Origin) -> bytes | None:
    """The HMAC key in the file at `path` (its bytes, exactly), checked to be >= 16 bytes.

    None for no path (authentication off). Errors name `origin`, never the key's bytes.
    """
    if path is None:
        return None
    try:
        key = Path(path).read_bytes()
    except OSError as error:
        raise origin.error(f"cannot read {path}: {error.strerror or error}") from None
    try:
        return check_key(key)
    except LocalProtocolError as error:
        raise origin.error(f"{path}: {error}") from None
