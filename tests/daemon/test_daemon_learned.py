"""The daemon's ``learned`` key: a learned feedforward of the configured task, a path
relative to the config's folder, checked against the machine, the task and the controller."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from revnm.config import ConfigError
from revnm.control.learning import LearnedFeedforward, save_learned
from revnm.machine import load_machine
from revnm_daemon.config import OPTIONS, build_config, resolve
from revnm_hil.harness import DaemonProcess

NO_CLI = {option.name: None for option in OPTIONS}
MACHINE = load_machine()
CONTROL = {
    "task": {"kind": "circle", "preset": "simulation", "laps": 1},
    "controller": {"kind": "pd_compensated", "kp": 10.0},
}


def write(folder: Path, control=CONTROL, **keys: object) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "daemon.yaml"
    path.write_text(yaml.safe_dump({**keys, "control": control}, sort_keys=False))
    return path


def table(task=CONTROL["task"], controller=CONTROL["controller"]) -> LearnedFeedforward:
    empty = LearnedFeedforward.empty(MACHINE, controller, task, 2.0)
    return empty.with_values(np.full(empty.values.shape, 0.02))


def test_a_relative_path_is_the_config_folders_and_the_loop_drives_it(tmp_path: Path) -> None:
    save_learned(table(), tmp_path / "cfg" / "site" / "circle.json")
    config = build_config(NO_CLI, {}, str(write(tmp_path / "cfg", learned="site/circle.json")))
    assert Path(config.learned) == tmp_path / "cfg" / "site" / "circle.json"
    loop = resolve(config).control
    assert loop.learned is not None and loop.learned.at(1.0) == [0.02, 0.02]
    assert loop.component_names[-1] == "learned"
    assert resolve(build_config(NO_CLI, {}, str(write(tmp_path)))).control.learned is None


def test_a_missing_file_names_the_config_and_key(tmp_path: Path) -> None:
    path = write(tmp_path, learned="nope.json")
    with pytest.raises(ConfigError) as err:
        resolve(build_config(NO_CLI, {}, str(path)))
    assert err.value.file == str(path) and err.value.key == "learned"
    assert "no such file" in err.value.reason


def test_a_table_of_another_task_exits_2_naming_the_table(tmp_path: Path) -> None:
    other = {"kind": "circle", "preset": "experiment", "laps": 1}
    save_learned(table(task=other), tmp_path / "t.json")
    daemon = str(Path(sys.executable).parent / "revnm-daemon")
    done = subprocess.run(
        [daemon, "--config", str(write(tmp_path, learned="t.json")), "--print-config"],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert f"{tmp_path / 't.json'}: task: learned on another task" in done.stderr


def test_a_table_of_another_controller_is_refused(tmp_path: Path) -> None:
    save_learned(table(controller={"kind": "pd_compensated", "kp": 12.0}), tmp_path / "t.json")
    with pytest.raises(ConfigError) as err:
        resolve(build_config(NO_CLI, {}, str(write(tmp_path, learned="t.json"))))
    assert err.value.file == str(tmp_path / "t.json") and err.value.key == "controller_digest"


async def test_the_daemon_says_it_loaded_the_table(tmp_path: Path) -> None:
    save_learned(table(), tmp_path / "t.json")
    config = write(tmp_path, learned="t.json")
    daemon = DaemonProcess("--config", str(config), "--listen", "127.0.0.1:0",
                           "--cab", "127.0.0.1:9")  # fmt: skip
    try:
        await daemon.start()
        (event,) = daemon.events("learned feedforward loaded")
        assert event["path"] == str(tmp_path / "t.json") and event["passes"] == 1
        assert event["largest"] == pytest.approx(0.02)
        assert await daemon.stop() == 0
    finally:
        await daemon.kill()
