"""Loading and validating machine descriptions."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
import yaml

from revnm.config import ConfigError, load_yaml
from revnm.machine import available_machines, load_machine

DEFAULT = Path(__file__).parents[2] / "core/revnm/machines/excavator-39t.yaml"


def test_default_machine_carries_table_1() -> None:
    m = load_machine()
    assert m.name == "excavator-39t" and m.joint_names == ("boom", "arm")
    boom, arm = m.joints
    assert (boom.link_length, arm.link_length) == (7.2, 2.9)
    assert (boom.cylinder.bore, boom.cylinder.rod, boom.cylinder.stroke) == (0.35, 0.22, 1.8)
    assert (arm.cylinder.bore, arm.cylinder.rod, arm.cylinder.stroke) == (0.18, 0.125, 1.7)
    plant = m.require_plant()
    assert plant.pump.relief_pressure == 200e5  # P_s = 200 bar
    assert [v.rated_flow for v in plant.valves] == [0.01, 0.01]  # 600 L/min
    assert [c.viscous_friction for c in plant.cylinders] == [1e5, 1e5]
    assert plant.cylinders[0].leakage == pytest.approx(0.005e-3 / 60 / 1e5, rel=1e-3)
    assert [link.mass for link in plant.links] == [8000.0, 2920.0]
    assert [link.inertia for link in plant.links] == [38500.0, 3600.0]
    # b_z = 10000 N m/(rev/min)
    assert plant.links[0].joint_damping == pytest.approx(10000 * 60 / (2 * math.pi), rel=1e-4)
    assert [v.dead_zone for v in plant.valves] == [(-0.2, 0.1), (-0.1, 0.2)]
    assert [v.hysteresis for v in plant.valves] == [0.05, 0.05]
    assert 1.0e9 <= plant.fluid.bulk_modulus <= 1.4e9
    assert "excavator-39t" in available_machines()


def test_every_value_has_a_source_comment() -> None:
    """Each numeric line of the shipped description says where its value comes from."""
    for number, line in enumerate(DEFAULT.read_text().splitlines(), 1):
        body = line.split("#")[0]
        if ":" in body and body.split(":", 1)[1].strip() not in ("", ">-"):
            value = body.split(":", 1)[1].strip()
            if value[0].isdigit() or value[0] in "-[":
                assert "#" in line, f"line {number} has no source: {line!r}"


def _write(tmp_path: Path, mutate) -> Path:
    data = copy.deepcopy(dict(load_yaml(DEFAULT)))
    mutate(data)
    path = tmp_path / "machine.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.parametrize(
    ("mutate", "key", "reason"),
    [
        (
            lambda d: d["joints"]["boom"]["cylinder"].pop("bore"),
            "joints.boom.cylinder.bore",
            "missing",
        ),
        (lambda d: d["plant"]["pump"].update(max_flow="lots"), "plant.pump.max_flow", "number"),
        (lambda d: d["plant"]["pump"].update(max_flow=-1.0), "plant.pump.max_flow", "> 0"),
        (
            lambda d: d["plant"]["fluid"].update(bulk_modulos=1e9),
            "plant.fluid.bulk_modulos",
            "unknown",
        ),
        (
            lambda d: d["joints"]["arm"]["cylinder"].update(sign=0),
            "joints.arm.cylinder.sign",
            "1 or -1",
        ),
        (
            lambda d: d["joints"]["arm"]["cylinder"].update(rod=0.2),
            "joints.arm.cylinder.rod",
            "bore",
        ),
        (
            lambda d: d["plant"]["valves"]["boom"].update(dead_zone=[0.1, -0.2]),
            "plant.valves.boom.dead_zone",
            "D_l",
        ),
        (
            lambda d: d["plant"]["valves"]["arm"].update(hysteresis=float("nan")),
            "plant.valves.arm.hysteresis",
            "finite",
        ),
        (lambda d: d.update(schema=2), "schema", "schema 1"),
        (lambda d: d["joints"].pop("arm"), "joints", "arm"),
        (
            lambda d: d["joints"]["boom"]["cylinder"].update(stroke=9.0),
            "joints.boom.cylinder.stroke",
            "a + b",
        ),
        (
            lambda d: d["plant"]["pump"].update(control_band=[0.8, 0.2]),
            "plant.pump.control_band",
            "full < min",
        ),
    ],
)
def test_errors_name_file_key_and_reason(tmp_path: Path, mutate, key: str, reason: str) -> None:
    path = _write(tmp_path, mutate)
    with pytest.raises(ConfigError) as info:
        load_machine(path)
    err = info.value
    assert err.file == str(path) and err.key == key and reason in err.reason
    assert str(path) in str(err) and key in str(err)


def test_unreadable_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_machine(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("joints: [1, 2\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: not valid YAML at line"):
        load_machine(bad)
    bad.write_text("- just a list\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_machine(bad)


def test_plant_section_is_optional_for_the_controller(tmp_path: Path) -> None:
    path = _write(tmp_path, lambda d: d.pop("plant"))
    machine = load_machine(path)
    assert machine.plant is None
    with pytest.raises(ConfigError, match="plant: required by the emulator"):
        machine.require_plant()


def test_digest_ignores_comments_but_not_values(tmp_path: Path) -> None:
    original = load_machine()
    commented = tmp_path / "c.yaml"
    commented.write_text("# another comment\n" + DEFAULT.read_text())
    assert load_machine(commented).digest == original.digest
    changed = _write(tmp_path, lambda d: d.update(sampling_period=0.04))
    assert load_machine(changed).digest != original.digest
