"""The learned-feedforward table and its file (revnm.control.learning)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from revnm.config import ConfigError
from revnm.control.learning import (
    MAX_LIMIT,
    LearnedFeedforward,
    canonical,
    config_digest,
    load_learned,
    save_learned,
)
from revnm.machine import load_machine

MACHINE = load_machine()
TASK = {"kind": "line", "start": [8.7, -2.75], "end": [5.2, -2.75], "duration": 10}
CONTROLLER = {"kind": "hybrid", "kp": {"boom": 44.7, "arm": 15}}


def table(values: np.ndarray | None = None) -> LearnedFeedforward:
    empty = LearnedFeedforward.empty(MACHINE, CONTROLLER, TASK, 1.0)
    return empty if values is None else empty.with_values(values)


def test_an_empty_table_spans_the_task_at_the_machine_period() -> None:
    t = table()
    assert t.period == MACHINE.sampling_period and t.values.shape == (21, 2)
    assert t.duration == pytest.approx(1.0) and t.passes == 0 and not np.any(t.values)
    assert t.joints == MACHINE.joint_names


def test_lookup_interpolates_and_is_zero_before_the_task() -> None:
    ramp = np.stack([np.linspace(0.0, 0.2, 21), np.linspace(0.0, -0.1, 21)], axis=1)
    t = table(ramp)
    assert t.at(0.0) == [0.0, 0.0]
    assert t.at(0.525) == pytest.approx([0.105, -0.0525])
    assert t.at(-0.01) == [0.0, 0.0] and t.at(math.nan) == [0.0, 0.0]
    assert t.at(5.0) == pytest.approx([0.2, -0.1])  # the last row beyond the end
    assert all(type(v) is float for v in t.at(0.3))


def test_values_are_clipped_to_the_limit_and_history_grows() -> None:
    t = table().with_values(np.full((21, 2), 0.9), {"seed": 3})
    assert np.all(t.values == 0.3) and t.passes == 1 and t.history == ({"seed": 3},)
    with pytest.raises(ValueError, match="shape"):
        t.with_values(np.zeros((5, 2)))


def test_round_trip_and_numbers_compare_as_values(tmp_path: Path) -> None:
    t = table(np.full((21, 2), 0.05))
    path = save_learned(t, tmp_path / "sub" / "grading.json")
    task_as_floats = {**TASK, "duration": 10.0}
    back = load_learned(path, MACHINE, {"kp": {"arm": 15.0, "boom": 44.7}, "kind": "hybrid"},
                        task_as_floats)  # fmt: skip
    np.testing.assert_array_equal(back.values, t.values)
    assert back.passes == 1 and back.source == str(path)
    assert canonical(TASK) == canonical(task_as_floats)
    assert config_digest(CONTROLLER) == config_digest({"kp": {"arm": 15.0, "boom": 44.7},
                                                       "kind": "hybrid"})  # fmt: skip


def _write(tmp_path: Path, **changes) -> Path:
    data = table(np.full((21, 2), 0.05)).to_dict()
    for key, value in changes.items():
        if value is None:
            del data[key]
        else:
            data[key] = value
    path = tmp_path / "learned.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    ("changes", "key", "reason"),
    [
        ({"schema": 2}, "schema", "reads schema 1"),
        ({"machine": "excavator-22t"}, "machine", "learned on machine 'excavator-22t'"),
        ({"machine_digest": "0" * 64}, "machine_digest", "another description"),
        ({"limit": MAX_LIMIT + 0.1}, "limit", "must be <="),
        ({"period": 0}, "period", "must be > 0"),
        ({"joints": {"boom": [0.0, 0.4], "arm": [0.0, 0.0]}}, "joints.boom.1", "must be <= 0.3"),
        ({"joints": {"boom": [0.0, 0.1], "arm": [0.0]}}, "joints.arm", "at least two"),
        ({"joints": {"boom": [0.0, 0.1], "arm": [0.0, 0.0, 0.0]}}, "joints", "same length"),
        ({"joints": {"boom": [0.0, 0.1], "stick": [0.0, 0.1]}}, "joints", "machine's joints"),
        ({"joints": {"boom": [0.0, None], "arm": [0.0, 0.0]}}, "joints.boom.1", "a number"),
        ({"task": "grading"}, "task", "must be a mapping"),
        ({"history": {"a": 1}}, "history", "list of mappings"),
        ({"extra": 1}, "extra", "unknown key"),
        ({"controller_digest": None}, "controller_digest", "required"),
    ],
)
def test_a_bad_file_names_the_file_the_key_and_the_reason(
    tmp_path: Path, changes: dict, key: str, reason: str
) -> None:
    path = _write(tmp_path, **changes)
    with pytest.raises(ConfigError) as info:
        load_learned(path, MACHINE)
    assert info.value.file == str(path) and info.value.key == key
    assert reason in info.value.reason


def test_a_table_of_another_task_or_controller_is_refused(tmp_path: Path) -> None:
    path = _write(tmp_path)
    other_task = {**TASK, "duration": 12.0}
    with pytest.raises(ConfigError, match="learned on another task") as info:
        load_learned(path, MACHINE, CONTROLLER, other_task)
    assert info.value.key == "task"
    with pytest.raises(ConfigError, match="another controller section") as info:
        load_learned(path, MACHINE, {**CONTROLLER, "kd": 0.5}, TASK)
    assert info.value.key == "controller_digest"
    assert load_learned(path, MACHINE, CONTROLLER, TASK).passes == 1


def test_unreadable_or_not_json_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_learned(tmp_path / "missing.json", MACHINE)
    bad = tmp_path / "bad.json"
    bad.write_bytes(b"{\xff")
    with pytest.raises(ConfigError, match="not valid JSON") as info:
        load_learned(bad, MACHINE)
    assert info.value.file == str(bad)
