"""revnm-hil's configuration: precedence, strictness, and errors naming file, key, reason."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from revnm.config import ConfigError
from revnm.machine import load_machine
from revnm_hil import cli
from revnm_hil.config import OPTIONS, build_config, parse_address, read_key, resolve
from revnm_hil.plant import PlantParams

CONFIGS = Path(__file__).parents[2] / "hil" / "revnm_hil" / "configs"
NO_CLI = {option.name: None for option in OPTIONS}


def config_file(tmp_path: Path, text: str) -> str:
    path = tmp_path / "hil.yaml"
    path.write_text(text)
    return str(path)


def cli_values(**given: object) -> dict[str, object]:
    return {**NO_CLI, **given}


def test_defaults() -> None:
    config = build_config(NO_CLI, {}, None)
    assert config.bind == ("127.0.0.1", 47801)
    assert config.controller == ("127.0.0.1", 47800)
    assert config.control == ("127.0.0.1", 47802)
    assert (config.pacing, config.watchdog, config.seed) == ("realtime", 0.25, 0)
    assert config.operator_enable is False and config.estop is False
    assert config.origins == {}


def test_the_shipped_default_file_changes_nothing() -> None:
    shipped = build_config(NO_CLI, {}, str(CONFIGS / "default.yaml"))
    defaults = build_config(NO_CLI, {}, None)
    for option in OPTIONS:
        assert getattr(shipped, option.name) == getattr(defaults, option.name), option.name
    assert set(shipped.origins) == {option.name for option in OPTIONS}


def test_command_line_beats_environment_beats_file_beats_defaults(tmp_path: Path) -> None:
    path = config_file(tmp_path, "seed: 1\nwatchdog: 0.3\npacing: lockstep\nlockstep_wait: 0.05\n")
    env = {"REVNM_HIL_SEED": "2", "REVNM_HIL_WATCHDOG": "0.4", "PATH": "/bin"}
    config = build_config(cli_values(seed="3"), env, path)
    assert (config.seed, config.watchdog, config.pacing, config.lockstep_wait) == (
        3,
        0.4,
        "lockstep",
        0.05,
    )
    assert config.fine_wait == 0.002
    assert config.origin("seed").key == "--seed"
    assert config.origin("watchdog").key == "REVNM_HIL_WATCHDOG"
    assert config.origin("pacing").file == path
    assert config.origin("fine_wait").file == "defaults"


def test_booleans_and_joint_angles_from_every_layer(tmp_path: Path) -> None:
    path = config_file(tmp_path, "operator_enable: true\ninitial_q: {arm: -1.2}\n")
    config = build_config(cli_values(estop=True), {"REVNM_HIL_OPERATOR_ENABLE": "off"}, path)
    assert config.operator_enable is False and config.estop is True
    assert config.initial_q == {"boom": 0.2, "arm": -1.2}
    config = build_config(cli_values(initial_q="boom=0.5"), {}, path)
    assert config.initial_q == {"boom": 0.5, "arm": -1.2}


def test_paths_in_a_file_are_relative_to_it(tmp_path: Path) -> None:
    path = config_file(tmp_path, "record: out/run.npy\nkey_file: /abs/key\nmachine: m.yaml\n")
    config = build_config(NO_CLI, {}, path)
    assert config.record == str(tmp_path / "out" / "run.npy")
    assert config.key_file == "/abs/key"
    assert config.machine == str(tmp_path / "m.yaml")
    assert build_config(cli_values(record="x.npy"), {}, path).record == "x.npy"


def test_off_values_including_the_yaml_boolean(tmp_path: Path) -> None:
    assert build_config(NO_CLI, {}, config_file(tmp_path, "control: off\n")).control is None
    assert build_config(cli_values(control="off"), {}, None).control is None
    assert build_config(cli_values(duration="none"), {}, None).duration is None


@pytest.mark.parametrize(
    ("text", "key", "reason"),
    [
        ("sede: 1\n", "sede", "unknown key"),
        ("seed: 1.5\n", "seed", "must be an integer"),
        ("seed: -1\n", "seed", "0 .."),
        ("pacing: fast\n", "pacing", "one of realtime, lockstep"),
        ("bind: localhost\n", "bind", "host:port"),
        ("controller: '::1:47800'\n", "controller", "brackets"),
        ("bind: 127.0.0.1:70000\n", "bind", "65535"),
        ("watchdog: 0\n", "watchdog", "> 0.0"),
        ("operator_enable: 1\n", "operator_enable", "true or false"),
        ("initial_q: [0.1, 0.2]\n", "initial_q", "mapping"),
        ("initial_q: {boom: fast}\n", "initial_q", "boom: must be a number"),
    ],
)
def test_file_errors_name_file_key_and_reason(
    tmp_path: Path, text: str, key: str, reason: str
) -> None:
    path = config_file(tmp_path, text)
    with pytest.raises(ConfigError) as caught:
        build_config(NO_CLI, {}, path)
    assert (caught.value.file, caught.value.key) == (path, key)
    assert reason in caught.value.reason


def test_environment_and_command_line_errors_name_their_layer() -> None:
    with pytest.raises(ConfigError, match=r"^environment: REVNM_HIL_SEED: must be an integer"):
        build_config(NO_CLI, {"REVNM_HIL_SEED": "x"}, None)
    with pytest.raises(ConfigError, match=r"^environment: REVNM_HIL_SED: unknown variable"):
        build_config(NO_CLI, {"REVNM_HIL_SED": "1"}, None)
    with pytest.raises(ConfigError, match=r"^command line: --lockstep-wait: must be a number"):
        build_config(cli_values(lockstep_wait="soon"), {}, None)


def test_a_missing_or_broken_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        build_config(NO_CLI, {}, str(tmp_path / "nope.yaml"))
    with pytest.raises(ConfigError, match="not valid YAML at line 2"):
        build_config(NO_CLI, {}, config_file(tmp_path, "seed: 1\n  bad: [\n"))


PARAMS = PlantParams.from_machine(load_machine())


def resolved(config_text: str, tmp_path: Path, **given: object):
    config = build_config(cli_values(**given), {}, config_file(tmp_path, config_text))
    return resolve(config, PARAMS.q_min, PARAMS.q_max)


def test_initial_angles_are_checked_against_the_joint_range(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as caught:
        resolved("initial_q: {boom: 3.0}\n", tmp_path)
    assert caught.value.key == "initial_q" and "outside the joint range" in caught.value.reason
    with pytest.raises(ConfigError, match="--initial-q: unknown joint 'bucket'"):
        resolved("{}\n", tmp_path, initial_q="bucket=0.1")


def test_an_inline_scenario_error_names_the_config_file_and_key(tmp_path: Path) -> None:
    text = "scenario:\n  faults:\n    - {target: pump, type: stuck}\n"
    with pytest.raises(ConfigError) as caught:
        resolved(text, tmp_path)
    assert caught.value.key == "scenario.faults[0].type"
    assert caught.value.file.endswith("hil.yaml")
    good = "scenario:\n  faults:\n    - {target: pump, type: off}\n"
    assert len(resolved(good, tmp_path).faults) == 1


def test_a_scenario_file_error_names_that_file(tmp_path: Path) -> None:
    scenario = tmp_path / "faults.yaml"
    scenario.write_text("faults:\n  - {target: link.state, type: intermittent}\n")
    with pytest.raises(ConfigError) as caught:
        resolved("scenario: faults.yaml\n", tmp_path)
    assert (caught.value.file, caught.value.key) == (str(scenario), "faults[0].probability")
    with pytest.raises(ConfigError, match=r"hil\.yaml: scenario: no scenario file"):
        resolved("scenario: missing.yaml\n", tmp_path)


def test_the_key_file_must_hold_16_bytes(tmp_path: Path) -> None:
    short = tmp_path / "short.key"
    short.write_bytes(b"0123456789")
    config = build_config(cli_values(key_file=str(short)), {}, None)
    with pytest.raises(ConfigError, match=r"--key-file: .*10 bytes, at least 16"):
        read_key(config)
    good = tmp_path / "good.key"
    good.write_bytes(bytes(range(32)))
    assert read_key(build_config(cli_values(key_file=str(good)), {}, None)) == bytes(range(32))


def test_unknown_machine_names_the_option(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"--machine: no machine 'digger'"):
        resolved("{}\n", tmp_path, machine="digger")


def test_addresses() -> None:
    assert parse_address("[::1]:47800") == ("::1", 47800)
    assert parse_address("host.example:1") == ("host.example", 1)
    with pytest.raises(ValueError, match="empty"):
        parse_address(":80")


# --- the CLI in-process ----------------------------------------------------------------------


def test_main_exits_2_with_the_reason_on_stderr(tmp_path: Path, capsys) -> None:
    path = config_file(tmp_path, "lockstep_wiat: 0.1\n")
    assert cli.main(["--config", path], environ={}) == 2
    err = capsys.readouterr().err
    assert f"{path}: lockstep_wiat: unknown key" in err


def test_config_file_from_the_environment_and_print_config(tmp_path: Path, capsys) -> None:
    path = config_file(tmp_path, "seed: 5\n")
    env = {"REVNM_HIL_CONFIG": path, "REVNM_HIL_PACING": "lockstep"}
    assert cli.main(["--print-config", "--watchdog", "0.3"], environ=env) == 0
    shown = json.loads(capsys.readouterr().out)
    assert (shown["seed"], shown["pacing"], shown["watchdog"]) == (5, "lockstep", 0.3)
    assert shown["origins"]["seed"] == f"{path}: seed"
    assert shown["origins"]["pacing"] == "environment: REVNM_HIL_PACING"
    assert shown["origins"]["watchdog"] == "command line: --watchdog"


def test_help_explains_every_option(capsys) -> None:
    with pytest.raises(SystemExit) as caught:
        cli.main(["--help"], environ={})
    assert caught.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for option in OPTIONS:
        assert option.flag in text and option.env in text, option.name
    for topic in ("precedence", "lockstep", "SIGUSR1", "SIGTERM", "exit codes", "record"):
        assert topic in text


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_configs_resolve(path: Path) -> None:
    config = build_config(NO_CLI, {}, str(path))
    assert resolve(config, PARAMS.q_min, PARAMS.q_max).machine.name == "excavator-39t"
