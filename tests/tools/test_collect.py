"""Closed-loop collection: the random spline tasks, and one short collection with real processes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from revnm.kinematics import Kinematics
from revnm.machine import load_machine
from revnm_tools.collect import (
    MANIFEST,
    SplineDistribution,
    collect,
    load_collection,
    random_spline_task,
    session_seeds,
    task_trajectory,
    write_configs,
)

KIN = Kinematics.from_machine(load_machine())
JOINTS = ("boom", "arm")


def _arrays(config: dict) -> tuple[np.ndarray, np.ndarray]:
    times = np.array([w["t"] for w in config["waypoints"]])
    q = np.array([[w["q"][j] for j in JOINTS] for w in config["waypoints"]])
    return times, q


def test_tasks_are_deterministic_in_the_seed() -> None:
    a, b = random_spline_task(120.0, 3), random_spline_task(120.0, 3)
    assert a == b
    assert random_spline_task(120.0, 4) != a
    assert session_seeds(0, 1) == session_seeds(0, 1) != session_seeds(0, 2)
    assert session_seeds(0, 1) != session_seeds(1, 1)


@pytest.mark.parametrize("seed", range(6))
def test_tasks_stay_inside_the_limits_and_bounds(seed: int) -> None:
    dist = SplineDistribution()
    config = random_spline_task(300.0, seed, dist)  # checked by task_from_config inside
    times, q = _arrays(config)
    lo, hi = KIN.soft_joint_limits()
    assert np.all(q >= lo + dist.margin - 1e-5) and np.all(q <= hi - dist.margin + 1e-5)
    gaps = np.diff(times)
    assert gaps.min() >= dist.min_gap - 1e-3
    assert 300.0 - 1e-3 <= times[-1] < 300.0 * 1.2  # repairs stretch, a little
    traj = task_trajectory(config)  # raises if the daemon's check rejected it
    refs = [traj.sample(float(t)) for t in np.arange(0.0, traj.duration, 0.05)]
    qs = np.array([r.q for r in refs])
    qd = np.abs(np.array([r.qd for r in refs]))
    qdd = np.abs(np.array([r.qdd for r in refs]))
    assert np.all(qs >= lo) and np.all(qs <= hi)
    assert np.all(qd.max(axis=0) <= np.array(dist.max_rate) * 1.02)
    assert np.all(qdd.max(axis=0) <= np.array(dist.max_accel) * 1.02)
    # the distribution covers the range and the speeds: holds, slow and fast motion
    assert np.all(np.ptp(qs, axis=0) > 0.4 * (hi - lo))
    assert np.all((qd < 0.01).mean(axis=0) > 0.02)
    assert np.all(qd.max(axis=0) > 0.5 * np.array(dist.max_rate))
    assert np.any(np.all(np.diff(q, axis=0) == 0.0, axis=1))  # at least one hold waypoint


def test_write_configs_for_a_real_machine(tmp_path: Path) -> None:
    paths = write_configs(tmp_path, hours=2 / 60, session_seconds=60.0)
    assert [p.name for p in paths] == ["daemon-000.yaml", "daemon-001.yaml"]
    # the daemon's own check of everything a start checks (machine, control section, paths)
    out = subprocess.run(
        [sys.executable, "-m", "revnm_daemon.cli", "--config", str(paths[1]), "--print-config"],
        capture_output=True, text=True, check=False, timeout=60,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert str(tmp_path / "telemetry-001.csv") in out.stdout


async def _collect(out: Path) -> dict:
    # collect() runs its own event loop: keep it off pytest-asyncio's
    import asyncio  # noqa: PLC0415

    return await asyncio.to_thread(
        collect, out, hours=40.0 / 3600, seed=7, session_seconds=20.0, progress=False
    )


async def test_collects_closed_loop_telemetry_end_to_end(tmp_path: Path) -> None:
    """Two sessions of 20 simulated s each through real revnm-hil and revnm-daemon."""
    manifest = await _collect(tmp_path)
    assert manifest["complete"] and len(manifest["sessions"]) == 2
    for s in manifest["sessions"]:
        assert s["ended"] == "done" and s["faults"] == []
        assert (tmp_path / s["csv"]).exists() and (tmp_path / f"daemon-{s['index']:03d}.yaml")
        assert s["rows_by_state"]["running"] > 20.0 / 0.05  # the task, plus the approach
        assert s["segments"] >= 1 and s["rows_kept"] > 0.8 * s["rows"]
    assert manifest["sessions"][0]["seeds"] != manifest["sessions"][1]["seeds"]
    on_disk = json.loads((tmp_path / MANIFEST).read_text())
    assert on_disk["totals"] == manifest["totals"] | {
        "wall_seconds_this_run": on_disk["totals"]["wall_seconds_this_run"]
    }
    recs = load_collection(tmp_path)
    assert len(recs) == manifest["totals"]["segments"]
    assert sum(len(r) for r in recs) == manifest["totals"]["rows_kept"]
    for rec in recs:
        assert np.all(np.ptp(rec.q, axis=0) > 0.02), rec.name  # rad: the joints moved
        assert np.all(np.abs(rec.u_applied).max(axis=0) > 0.05), rec.name  # valves driven
        assert rec.pressures is not None and np.isfinite(rec.pressures).all()
    # resumable: a rerun finds both CSVs and runs nothing
    again = await _collect(tmp_path)
    assert [s["wall_seconds"] for s in again["sessions"]] == [
        s["wall_seconds"] for s in manifest["sessions"]
    ]
    with pytest.raises(ValueError, match="other settings"):
        collect(tmp_path, hours=40.0 / 3600, seed=8, session_seconds=20.0, progress=False)
