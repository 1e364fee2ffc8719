"""Fault scenarios: parsing (errors name file, key, reason), activation windows, duty."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from revnm.config import ConfigError
from revnm_hil.faults import (
    Component,
    Direction,
    FaultType,
    Scenario,
    load_scenario,
    parse_scenario,
    sensor_channels,
)

JOINTS = ("boom", "arm")
PERIOD = 0.05
SCENARIOS = Path(__file__).parents[2] / "hil" / "revnm_hil" / "configs" / "scenarios"


def parse(*faults: dict) -> tuple:
    return parse_scenario({"faults": list(faults)}, "s.yaml", JOINTS, PERIOD)


def test_channels_follow_the_joints() -> None:
    assert sensor_channels(JOINTS) == (
        "q.boom",
        "q.arm",
        "p.boom.cap",
        "p.boom.rod",
        "p.arm.cap",
        "p.arm.rod",
        "pump.p",
        "pump.disp",
    )


def test_targets_resolve_to_directions_channels_and_joints() -> None:
    link, sensors, valve, pump, dropout = parse(
        {"target": "link.both", "type": "intermittent", "probability": 0.1},
        {"target": "sensor.p.*.cap", "type": "garbage", "std": 1e5},
        {"target": "valve.arm", "type": "stuck"},
        {"target": "pump", "type": "off", "start": 1, "end": 2},
        {"target": "sensors", "type": "off"},
    )
    assert link.directions == (Direction.STATE, Direction.COMMAND)
    assert sensors.channels == (2, 4)
    assert (valve.component, valve.joint, valve.type) == (Component.VALVE, 1, FaultType.STUCK)
    assert (pump.start, pump.end) == (1.0, 2.0)
    assert dropout.component is Component.SENSORS
    assert math.isinf(link.end)


@pytest.mark.parametrize(
    ("fault", "key", "reason"),
    [
        ({"target": "link.up", "type": "off"}, "faults[0].target", "link.state"),
        ({"target": "motor", "type": "off"}, "faults[0].target", "unknown component"),
        ({"target": "link", "type": "off"}, "faults[0].target", "needs a part"),
        ({"target": "pump.main", "type": "off"}, "faults[0].target", "takes no part"),
        ({"target": "valve.bucket", "type": "stuck"}, "faults[0].target", "unknown joint"),
        ({"target": "sensor.x.*", "type": "stuck"}, "faults[0].target", "matches no sensor"),
        ({"target": "pump", "type": "stuck"}, "faults[0].type", "not a fault of pump"),
        ({"target": "link.state", "type": "intermittent"}, "faults[0].probability", "missing"),
        (
            {"target": "link.state", "type": "intermittent", "probability": 1.5},
            "faults[0].probability",
            "<= 1.0",
        ),
        ({"target": "pump", "type": "off", "start": 2, "end": 1}, "faults[0].end", "> 2.0"),
        (
            {"target": "pump", "type": "off", "start": 1.01, "end": 1.02},
            "faults[0].end",
            "no sample instant",
        ),
        ({"target": "pump", "type": "off", "durty": 0.5}, "faults[0].durty", "unknown key"),
        ({"target": "sensor.q.boom", "type": "wrong"}, "faults[0].type", "value or offset"),
        (
            {"target": "sensor.q.boom", "type": "delayed", "periods": 0},
            "faults[0].periods",
            ">= 1",
        ),
    ],
)
def test_bad_faults_name_file_key_and_reason(fault: dict, key: str, reason: str) -> None:
    with pytest.raises(ConfigError) as caught:
        parse(fault)
    assert caught.value.file == "s.yaml"
    assert caught.value.key == key
    assert reason in caught.value.reason


def test_faults_must_be_a_list() -> None:
    with pytest.raises(ConfigError, match="faults: must be a list"):
        parse_scenario({"faults": {"target": "pump"}}, "s.yaml", JOINTS, PERIOD)


def test_windows_cover_sample_instants_start_inclusive_end_exclusive() -> None:
    scenario = Scenario(
        parse({"target": "pump", "type": "off", "start": 0.1, "end": 0.2}), PERIOD, 0
    )
    active = []
    for k in range(6):
        opened, closed = scenario.update(k)
        active.append(scenario.active[0])
        if k == 2:
            assert [f.index for f in opened] == [0]
        if k == 4:
            assert [f.index for f in closed] == [0]
    assert active == [False, False, True, True, False, False]
    assert scenario.mask == 0


def test_duty_is_a_fraction_of_periods_and_reproducible() -> None:
    faults = parse({"target": "pump", "type": "off", "duty": 0.3})

    def pattern(seed: int) -> list[bool]:
        scenario = Scenario(faults, PERIOD, seed)
        out = []
        for k in range(4000):
            scenario.update(k)
            out.append(scenario.active[0])
        return out

    first = pattern(7)
    assert first == pattern(7)
    assert first != pattern(8)
    assert abs(sum(first) / len(first) - 0.3) < 4 * math.sqrt(0.3 * 0.7 / 4000)


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_scenarios_parse(path: Path) -> None:
    assert load_scenario(path, JOINTS, PERIOD)
