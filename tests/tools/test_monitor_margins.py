"""The motion monitor's margins on a real run (PD on the line path, real processes), and the
replay naming the fault a frozen angle would have raised."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest
import yaml

from revnm_tools import evaluation as ev
from revnm_tools import monitor_margins as mm
from revnm_tools.closed_loop import read_telemetry


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("margins") / "none-line-pd"
    spec = ev.load_controller("pd")
    result = asyncio.run(ev.run_one(spec, "line", ev.PATHS["line"], folder))
    assert result.ok, result.error
    return folder


def test_a_normal_run_stays_well_inside_the_limits(run_dir: Path) -> None:
    report = mm.margins([run_dir])
    run = report["runs"][run_dir.name]
    assert run["would_fault"] is None
    assert all(0.0 < r < 0.6 for r in run["ratio_to_limit"].values()), run
    assert report["limits"]["max_error"] == 0.15


def test_a_frozen_boom_angle_in_the_same_run_would_fault(run_dir: Path) -> None:
    tel = read_telemetry(run_dir / "telemetry-0.csv")
    running = np.flatnonzero(tel["state"] == "running")
    k = running[len(running) // 3]
    tel["qboom"][k:] = tel["qboom"][k]  # the reading sticks; the reference moves on
    tel["qdboom"][k:] = 0.0
    tel["u_appliedboom"][k:] = np.where(tel["qd_refboom"][k:] >= 0, 1.0, -1.0)  # PD saturates
    config = yaml.safe_load((run_dir / "daemon.yaml").read_text())
    _, fault = mm.replay(tel, mm._loop(config, run_dir / "daemon.yaml"))
    assert fault is not None and fault.startswith("boom"), fault
