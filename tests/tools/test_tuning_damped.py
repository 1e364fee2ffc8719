"""The tuner's variants: ``<kind>_damped`` (the same search, three more numbers) and
``<kind>_contour`` (the damped search, four more)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from revnm.control.controllers import controller_from_config
from revnm.machine import load_machine
from revnm_tools.tuning import (
    BASES,
    BOXES,
    controller_section,
    kind_of,
    parent_of,
    starting_point,
)


def test_every_kind_has_a_damped_variant_with_its_box_and_three_damping_numbers() -> None:
    for kind in ("pd", "pd_compensated", "hybrid"):
        damped = BOXES[f"{kind}_damped"]
        assert damped[: len(BOXES[kind])] == BOXES[kind]  # the same search, plus damping
        assert [p.key for p in damped[len(BOXES[kind]) :]] == [
            "pressure_gain.boom",
            "pressure_gain.arm",
            "pressure_cutoff.*",
        ]
        assert kind_of(f"{kind}_damped") == kind and kind_of(kind) == kind


def test_a_damped_point_is_a_section_the_controller_reads() -> None:
    params = BOXES["pd_compensated_damped"]
    section = controller_section(kind_of("pd_compensated_damped"), params, [0.5] * len(params))
    assert section["kind"] == "pd_compensated"
    controller = controller_from_config(section, load_machine())
    assert controller.damping is not None
    np.testing.assert_allclose(controller.damping.gain, [0.1, 0.1])  # the box's log middle
    np.testing.assert_allclose(controller.damping.cutoff, [0.2**0.5] * 2, rtol=1e-5)  # log too


def test_a_damped_warm_start_begins_at_its_kinds_tuned_gains(tmp_path: Path) -> None:
    tuned = {"controller": {"kind": "pd", "kp": {"boom": 33.0, "arm": 11.0}}}
    (tmp_path / "pd.yaml").write_text(yaml.safe_dump(tuned))
    start = starting_point("pd_damped", "tuned", tmp_path)
    assert start["kp"] == {"boom": 33.0, "arm": 11.0}
    assert start["pressure_gain"] == BASES["pd_damped"]["pressure_gain"]
    (tmp_path / "pd_damped.yaml").write_text(
        yaml.safe_dump({"controller": dict(tuned["controller"], pressure_gain=0.3)})
    )
    assert starting_point("pd_damped", "tuned", tmp_path)["pressure_gain"] == 0.3


def test_every_kind_has_a_contour_variant_on_its_damped_one() -> None:
    for kind in ("pd", "pd_compensated", "hybrid"):
        contour = BOXES[f"{kind}_contour"]
        # its own first (refined first): the moment-arm schedule, the supply-deficit
        # feedforward, the joint integral, then the dead-zone inverse's switch where there is one
        switch = [] if kind == "pd" else ["compensation_switch.boom", "compensation_switch.arm"]
        own = 2 + 3 + 2 + len(switch) + 4
        assert contour[own:] == BOXES[f"{kind}_damped"]
        assert [p.key for p in contour[:own]] == [
            "schedule_exponent.boom",
            "schedule_exponent.arm",
            "supply_gain.boom",
            "supply_gain.arm",
            "supply_margin.*",
            "ki.boom",
            "ki.arm",
            *switch,
            "contour_gain.boom",
            "contour_gain.arm",
            "contour_ki.*",
            "contour_limit.*",
        ]
        assert ("compensation_switch" in BASES[f"{kind}_contour"]) == (kind != "pd")
        assert BASES[f"{kind}_contour"]["ki"] == {"boom": 3.0, "arm": 3.0}
        # the feedforward starts off (0: a warm start from a file without it is that file)
        assert BASES[f"{kind}_contour"]["supply_gain"] == {"boom": 0.0, "arm": 0.0}
        # the schedule starts at feedback on the piston's error
        assert BASES[f"{kind}_contour"]["schedule_exponent"] == {"boom": 1.0, "arm": 1.0}
        assert "ki" not in BASES[f"{kind}_damped"]  # damping alone
        assert kind_of(f"{kind}_contour") == kind
        assert parent_of(f"{kind}_contour") == f"{kind}_damped"
        assert parent_of(f"{kind}_damped") == kind and parent_of(kind) is None
    params = BOXES["pd_compensated_contour"]
    section = controller_section(kind_of("pd_compensated_contour"), params, [0.5] * len(params))
    controller = controller_from_config(section, load_machine())
    assert controller.contour is not None and "contour" in controller.component_names
    assert controller.integrator is not None and "integral" in controller.component_names
    assert controller.schedule is not None  # the box's middle: exponent 1
    np.testing.assert_allclose(controller.contour.gain, [2.0**0.5] * 2, rtol=1e-5)
    np.testing.assert_allclose(controller.switch, [0.5, 0.5])
    assert controller.supply is not None and "supply" in controller.component_names
    np.testing.assert_allclose(controller.supply.gain, [1.0, 1.0])


def test_a_contour_warm_start_begins_at_the_tuned_damped_gains(tmp_path: Path) -> None:
    damped = {"controller": {"kind": "pd", "kp": 9.0, "pressure_gain": 0.4}}
    (tmp_path / "pd_damped.yaml").write_text(yaml.safe_dump(damped))
    start = starting_point("pd_contour", "tuned", tmp_path)
    assert start["kp"] == 9.0 and start["pressure_gain"] == 0.4
    assert start["contour_gain"] == BASES["pd_contour"]["contour_gain"]
