"""revnm.options and revnm.logs: the layered option machinery every program shares."""

from __future__ import annotations

import argparse
import ast
import io
import json
import subprocess
import sys
from functools import partial
from pathlib import Path

import pytest
import structlog

import revnm.logs
import revnm.options
from revnm.config import ConfigError
from revnm.logs import configure_logging
from revnm.options import (
    Option,
    OptionSet,
    Origin,
    address,
    boolean,
    choice,
    format_address,
    integer,
    is_loopback,
    is_machine_path,
    load_machine_option,
    number,
    optional_address,
    optional_number,
    optional_path,
    parse_address,
    read_key,
    show_address,
    string,
)

# --- value kinds ----------------------------------------------------------------------------


def test_numbers_from_yaml_and_from_text() -> None:
    assert number(2, text=False) == 2.0 and number("2.5e-3", text=True) == 0.0025
    for bad, text in ((True, False), ("1", False), ("soon", True), (float("nan"), False)):
        with pytest.raises(ValueError, match="must be"):
            number(bad, text)
    with pytest.raises(ValueError, match=r"> 0\.0"):
        number(0, False, gt=0.0)
    with pytest.raises(ValueError, match=r">= 1\.0"):
        number("0.5", True, ge=1.0)


def test_integers_booleans_choices_strings() -> None:
    assert integer("0x10", True, ge=0, le=100) == 16
    with pytest.raises(ValueError, match="must be an integer"):
        integer(1.5, False, ge=0, le=9)
    with pytest.raises(ValueError, match=r"0 \.\. 9"):
        integer(10, False, ge=0, le=9)
    assert [boolean(t, True) for t in ("on", "No", "1", "false")] == [True, False, True, False]
    with pytest.raises(ValueError, match="true or false"):
        boolean(1, False)  # a YAML 1 is not a boolean
    assert choice(("a", "b"))("b", True) == "b"
    with pytest.raises(ValueError, match="one of a, b"):
        choice(("a", "b"))("c", False)
    with pytest.raises(ValueError, match="non-empty"):
        string("", False)


def test_addresses_and_the_off_values() -> None:
    assert parse_address(" [::1]:47800 ") == ("::1", 47800)
    assert address("h.example:0", True) == ("h.example", 0)
    assert format_address(("::1", 5)) == "[::1]:5" and show_address(None) is None
    for text, reason in [
        ("localhost", "host:port"),
        ("::1:80", "brackets"),
        ("[::1]80", "v6"),
        (":80", "empty"),
        ("h:x", "integer"),
        ("h:65536", "65535"),
    ]:
        with pytest.raises(ValueError, match=reason):
            parse_address(text)
    assert optional_address(False, False) is None  # YAML 1.1 `off`
    assert optional_address("none", True) is None
    assert optional_number("off", True) is None and optional_number(2, False) == 2.0
    assert optional_path("", True) is None and optional_path("a/b", False) == "a/b"
    with pytest.raises(ValueError, match="path"):
        optional_path(3, False)
    assert is_loopback("127.0.0.2") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("cab.example")


# --- an option set ----------------------------------------------------------------------------

SET = OptionSet(
    "DEMO_",
    (
        Option("rate", partial(number, gt=0.0), 20.0, "rate, Hz", "HZ"),
        Option("peer", address, ("127.0.0.1", 9), "peer", "HOST:PORT", show=show_address),
        Option("out", optional_path, None, "output file", "PATH", path=True),
        Option("machine", string, "m1", "machine", "NAME|PATH", path=is_machine_path),
        Option("loud", boolean, False, "talk", boolean=True),
        Option("tags", lambda v, t: dict(v), {"a": 1}, "tags", merge=lambda lo, hi: lo | hi),
        Option("mode", choice(("x", "y")), None, "override", "M", in_file=False),
    ),
    program="demo",
    file_sections=("extra",),
)
NO_CLI = {o.name: None for o in SET.options}


def write(tmp_path: Path, text: str) -> str:
    path = tmp_path / "demo.yaml"
    path.write_text(text)
    return str(path)


def test_names_derive_from_the_option_and_the_prefix() -> None:
    rate = SET.by_name["rate"]
    assert (rate.env, rate.flag, SET.config_variable) == ("DEMO_RATE", "--rate", "DEMO_CONFIG")
    with pytest.raises(ValueError, match="unique"):
        OptionSet("X_", (rate, rate), program="x")
    with pytest.raises(ValueError, match="file section"):
        OptionSet("X_", (rate,), program="x", file_sections=("rate",))


def test_precedence_and_origins(tmp_path: Path) -> None:
    path = write(tmp_path, "rate: 10\npeer: 10.0.0.1:5\nloud: true\nextra: {k: [1, 2]}\n")
    env = {"DEMO_RATE": "30", "DEMO_PEER": "10.0.0.2:6", "OTHER": "x", "DEMO_CONFIG": path}
    merged = SET.merge({**NO_CLI, "rate": "40"}, env, path)
    assert merged.values["rate"] == 40.0
    assert merged.values["peer"] == ("10.0.0.2", 6)
    assert merged.values["loud"] is True and merged.values["out"] is None
    assert merged.sections == {"extra": {"k": [1, 2]}}
    assert merged.origins["rate"] == Origin("command line", "--rate")
    assert merged.origins["peer"] == Origin("environment", "DEMO_PEER")
    assert merged.origins["loud"] == Origin(path, "loud")
    assert "out" not in merged.origins
    shown = SET.public(merged.values, merged.origins, path)
    assert shown["peer"] == "10.0.0.2:6" and shown["config_file"] == path
    assert shown["origins"]["rate"] == "command line: --rate"
    json.dumps(shown)


def test_a_merging_option_combines_the_layers(tmp_path: Path) -> None:
    merged = SET.merge(NO_CLI, {}, write(tmp_path, "tags: {b: 2}\n"))
    assert merged.values["tags"] == {"a": 1, "b": 2}


def test_paths_in_a_file_are_relative_to_its_folder(tmp_path: Path) -> None:
    values = SET.merge(NO_CLI, {}, write(tmp_path, "out: runs/\nmachine: big\n")).values
    assert values["out"] == f"{tmp_path}/runs/"  # a trailing "/" (a folder) survives
    assert values["machine"] == "big"  # a bare machine name is a shipped description
    values = SET.merge(NO_CLI, {}, write(tmp_path, "out: /abs/x\nmachine: m.yaml\n")).values
    assert (values["out"], values["machine"]) == ("/abs/x", f"{tmp_path}/m.yaml")
    assert SET.merge({**NO_CLI, "out": "rel"}, {}, None).values["out"] == "rel"


@pytest.mark.parametrize(
    ("text", "key", "reason"),
    [
        ("rat: 1\n", "rate", None),
        ("rate: 0\n", "rate", "> 0.0"),
        ("loud: 1\n", "loud", "true or false"),
        ("mode: x\n", "mode", "not a config-file key: give it as --mode or DEMO_MODE"),
        ("- 1\n", "", "mapping at the top level"),
    ],
)
def test_file_errors_name_file_key_and_reason(
    tmp_path: Path, text: str, key: str, reason: str | None
) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as caught:
        SET.merge(NO_CLI, {}, path)
    if reason is None:  # the unknown key is reported as such
        key, reason = "rat", "unknown key"
    assert (caught.value.file, caught.value.key) == (path, key)
    assert reason in caught.value.reason


def test_environment_and_command_line_errors_name_their_layer() -> None:
    with pytest.raises(ConfigError, match=r"^environment: DEMO_RAT: unknown variable .*demo"):
        SET.merge(NO_CLI, {"DEMO_RAT": "1"}, None)
    with pytest.raises(ConfigError, match=r"^environment: DEMO_LOUD: must be true or false"):
        SET.merge(NO_CLI, {"DEMO_LOUD": "maybe"}, None)
    with pytest.raises(ConfigError, match=r"^command line: --peer: must be 'host:port'"):
        SET.merge({**NO_CLI, "peer": "nowhere"}, {}, None)


def test_the_config_file_comes_from_the_flag_or_the_environment() -> None:
    assert SET.config_file("a.yaml", {"DEMO_CONFIG": "b.yaml"}) == "a.yaml"
    assert SET.config_file(None, {"DEMO_CONFIG": "b.yaml"}) == "b.yaml"
    assert SET.config_file(None, {"DEMO_CONFIG": ""}) is None


def test_argparse_arguments_carry_env_and_default() -> None:
    parser = argparse.ArgumentParser(prog="demo")
    SET.add_config_arguments(parser)
    SET.add_arguments(parser)
    text = " ".join(parser.format_help().split())
    assert "(env DEMO_PEER; default 127.0.0.1:9)" in text
    assert "(env DEMO_OUT; default none)" in text and "default a=1" in text
    assert "--no-loud" in text and "DEMO_CONFIG" in text and "--print-config" in text
    args = vars(parser.parse_args(["--rate", "5", "--no-loud", "--config", "c.yaml"]))
    assert (args.pop("config"), args.pop("print_config")) == ("c.yaml", False)
    merged = SET.merge(args, {}, None)
    assert merged.values["rate"] == 5.0 and merged.values["loud"] is False


# --- what options refer to --------------------------------------------------------------------


def test_read_key(tmp_path: Path) -> None:
    origin = Origin("f.yaml", "key_file")
    assert read_key(None, origin) is None
    (tmp_path / "short").write_bytes(b"x" * 15)
    with pytest.raises(ConfigError, match=r"^f\.yaml: key_file: .*15 bytes, at least 16"):
        read_key(tmp_path / "short", origin)
    with pytest.raises(ConfigError, match="key_file: cannot read"):
        read_key(tmp_path / "missing", origin)
    (tmp_path / "good").write_bytes(bytes(range(16)))
    assert read_key(str(tmp_path / "good"), origin) == bytes(range(16))


def test_an_unknown_machine_is_reported_on_the_option() -> None:
    with pytest.raises(ConfigError, match=r"^command line: --machine: no machine 'digger'"):
        load_machine_option("digger", Origin("command line", "--machine"))
    assert load_machine_option("excavator-39t", Origin("x", "machine")).name == "excavator-39t"


# --- logs ----------------------------------------------------------------------------------------


@pytest.fixture
def restore_structlog():
    yield
    structlog.reset_defaults()


def test_logs_are_json_lines_filtered_by_level(restore_structlog: None) -> None:
    stream = io.StringIO()
    log = configure_logging("warning", stream, app="demo")
    log.info("quiet")
    log.warning("loud", n=1)
    lines = [json.loads(line) for line in stream.getvalue().splitlines()]
    assert [(x["event"], x["level"], x["app"], x["n"]) for x in lines] == [
        ("loud", "warning", "demo", 1)
    ]
    assert lines[0]["timestamp"].endswith("Z")
    with pytest.raises(ValueError, match="log level"):
        configure_logging("loud", stream, app="demo")


def test_a_line_the_stream_refuses_is_counted_not_raised(restore_structlog: None) -> None:
    """A reader gone (EPIPE) or a closed stream loses the line; the caller carries on."""

    class Gone(io.StringIO):
        def write(self, text: str) -> int:
            raise BrokenPipeError(32, "Broken pipe")

    log = configure_logging("info", Gone(), app="demo")
    log.info("lost")
    log.warning("lost too")
    assert revnm.logs.lost_lines() == 2
    closed = io.StringIO()
    log = configure_logging("info", closed, app="demo")
    closed.close()
    log.info("lost")
    assert revnm.logs.lost_lines() == 1  # counted from the last configuration


# --- the core stays free of I/O machinery -------------------------------------------------------


def test_the_shared_modules_import_no_io_machinery() -> None:
    forbidden = {"asyncio", "socket", "selectors", "onnxruntime", "torch", "structlog"}
    for module in (revnm.options, revnm.logs):
        tree = ast.parse(Path(module.__file__).read_text())
        top_level = [n for n in tree.body if isinstance(n, ast.Import | ast.ImportFrom)]
        for node in top_level:
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module]
            for name in names:
                assert name.split(".")[0] not in forbidden, f"{module.__name__}: {name}"
    code = "import sys, revnm.options, revnm.logs; print(sorted(sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = {name.split(".")[0] for name in ast.literal_eval(out.stdout)}
    assert not loaded & {"asyncio", "socket", "onnxruntime", "torch", "structlog"}
