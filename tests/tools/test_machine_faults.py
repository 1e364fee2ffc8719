"""Machine faults during motion end in their documented safe state (the campaign's ``faults``
item, all cases: real revnm-hil and revnm-daemon processes, lockstep)."""

from __future__ import annotations

import asyncio

import pytest

from revnm_tools import machine_faults as mf
from revnm_tools import reliability as rel


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = tmp_path_factory.mktemp("faults")  # one run of every case for the module's tests
    return asyncio.run(rel.run_campaign(out, only=["faults"], seed=0))


def test_every_case_passes_its_checks(report: dict) -> None:
    result = report["items"]["faults"]
    assert "error" not in result, result.get("error")
    assert set(result["cases"]) == set(mf.CASES)  # the full size: every case
    failed = [c for c in result["checks"] if not c["passed"]]
    assert not failed, failed


def test_the_fault_the_cab_cannot_see_is_found_by_the_motion_monitor(report: dict) -> None:
    cases = report["items"]["faults"]["cases"]
    for name in ("sensor_stuck_boom", "sensor_stuck_arm", "valve_stuck", "pump_failure"):
        assert cases[name]["input"] == "motion_fault", (name, cases[name])
        assert cases[name]["latency_s"] <= mf.DETECTION_S + mf.PERIOD
    # a stuck spool goes on flowing after the hold: reported, the daemon cannot close it
    assert cases["valve_stuck"]["moved_while_neutral_rad"]["boom"] > 0.1
    assert cases["sensor_nan"]["latency_s"] <= mf.PERIOD


def test_the_report_names_every_case(report: dict) -> None:
    table = rel.markdown(report)
    for name in mf.CASES:
        assert f"{name}: the daemon's safe state" in table
