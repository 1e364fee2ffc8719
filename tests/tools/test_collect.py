"""Closed-loop collection: the random spline tasks, and one short bench collection with real
processes (the collection against a cab, faults and resuming: test_collect_cab.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from revnm.commissioning import parse_commissioning
from revnm.control.derived import derive_defaults
from revnm.control.trajectory import ApproachLimits, task_from_config, with_approach
from revnm.kinematics import Kinematics
from revnm.machine import load_machine
from revnm_tools.collect import (
    MANIFEST,
    MARGIN_FRACTION,
    SplineDistribution,
    collect,
    load_collection,
    random_spline_task,
    session_seeds,
    spline_time,
    task_trajectory,
    write_configs,
)

MACHINE = load_machine()
KIN = Kinematics.from_machine(MACHINE)
DIST = SplineDistribution.for_machine(MACHINE)
JOINTS = ("boom", "arm")


def _arrays(config: dict) -> tuple[np.ndarray, np.ndarray]:
    times = np.array([w["t"] for w in config["waypoints"]])
    q = np.array([[w["q"][j] for j in JOINTS] for w in config["waypoints"]])
    return times, q


def test_tasks_are_deterministic_in_the_seed() -> None:
    # 30 s tasks: determinism does not need long ones (each draw runs the daemon's check)
    a, b = random_spline_task(30.0, 3), random_spline_task(30.0, 3)
    assert a == b and len(a["waypoints"]) > 3
    assert random_spline_task(30.0, 4) != a
    assert session_seeds(0, 1) == session_seeds(0, 1) != session_seeds(0, 2)
    assert session_seeds(0, 1) != session_seeds(1, 1)


@pytest.mark.parametrize("seed", range(6))
def test_tasks_stay_inside_the_limits_and_bounds(seed: int) -> None:
    dist = DIST
    # random_spline_task runs the daemon's check (task_from_config) on this config inside
    config = random_spline_task(300.0, seed, dist)
    times, q = _arrays(config)
    lo, hi = KIN.soft_joint_limits()
    margin = np.array(dist.margin)
    assert np.all(q >= lo + margin - 1e-5) and np.all(q <= hi - margin + 1e-5)
    gaps = np.diff(times)
    assert gaps.min() >= dist.min_gap - 1e-3
    assert 300.0 - 1e-3 <= times[-1] < 300.0 * 1.2  # repairs stretch, a little
    # the same config with the same check again would cost as much as the draw: built
    # unchecked here, the samples below check the limits and rates themselves
    traj = task_from_config(config, KIN, MACHINE.joint_names, check=False)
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


def test_the_distribution_is_the_machine_s() -> None:
    """Rates from the derived defaults (the commissioning's when there is one), explicit
    bounds over them, margins from the description's soft limits."""
    derived = derive_defaults(MACHINE, None)
    assert DIST.max_rate == tuple(derived.collection_max_rate[j] for j in JOINTS)
    assert DIST.max_accel == tuple(derived.collection_max_accel[j] for j in JOINTS)
    lo, hi = KIN.soft_joint_limits()
    np.testing.assert_allclose(DIST.margin, MARGIN_FRACTION * (hi - lo), atol=1e-5)
    given = SplineDistribution.for_machine(MACHINE, max_rate={"arm": 0.2}, max_accel={"boom": 0.1})
    assert given.max_rate == (DIST.max_rate[0], 0.2)
    assert given.max_accel == (0.1, DIST.max_accel[1])
    with pytest.raises(ValueError, match="no joint"):
        SplineDistribution.for_machine(MACHINE, max_rate={"stick": 0.2})
    # a commissioned machine: the rates derived from its measured rates at full command
    joint = {"dead_zone": [-0.1, 0.1], "start_delay": [0.3, 0.3], "angle_noise": 3e-4,
             "angle_quantum": 1.75e-4, "pressure_range": [1e5, 2e7]}  # fmt: skip
    comm = parse_commissioning(
        {"schema": 1, "machine": MACHINE.name, "machine_digest": MACHINE.digest,
         "created": "2026-12-17T10:00:00Z",
         "joints": {"boom": joint | {"rate_at_full": [-0.30, 0.20]},
                    "arm": joint | {"rate_at_full": [0.50, -0.60]}}},
        "commissioning.yaml", MACHINE,
    )  # fmt: skip
    measured = SplineDistribution.for_machine(MACHINE, comm)
    from_comm = derive_defaults(MACHINE, comm)
    assert measured.max_rate == tuple(from_comm.collection_max_rate[j] for j in JOINTS)
    assert measured.max_accel == tuple(from_comm.collection_max_accel[j] for j in JOINTS)
    assert measured.max_rate[0] < measured.max_rate[1] < 0.6  # the slower directions'
    assert measured.max_rate != DIST.max_rate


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
    """The bench: two sessions of 20 task s each through real revnm-hil and revnm-daemon."""
    manifest = await _collect(tmp_path)
    assert manifest["complete"] and len(manifest["sessions"]) == 2
    for s in manifest["sessions"]:
        assert s["status"] == "done" and s["reached"] == s["task_seconds"]
        last = s["segments"][-1]
        assert last["ended"] == "done" and (tmp_path / last["csv"]).exists()
        assert (tmp_path / last["config"]).exists()
        for a, b in zip(s["segments"], s["segments"][1:], strict=False):  # overruns: go on
            assert a["ended"] in ("fault", "interrupted") and b["start_at"] == a["reached"]
        running = sum(g["rows_by_state"].get("running", 0) for g in s["segments"])
        assert running > 20.0 / 0.05  # the task, plus the approach
        assert sum(g["rows_kept"] for g in s["segments"]) > 0.8 * sum(
            g["rows"] for g in s["segments"]
        )
    assert manifest["sessions"][0]["seeds"] != manifest["sessions"][1]["seeds"]
    on_disk = json.loads((tmp_path / MANIFEST).read_text())
    assert on_disk["totals"] == manifest["totals"] | {
        "wall_seconds_this_run": on_disk["totals"]["wall_seconds_this_run"]
    }
    recs = load_collection(tmp_path)
    assert len(recs) == manifest["totals"]["recordings"]
    assert sum(len(r) for r in recs) == manifest["totals"]["rows_kept"]
    for rec in recs:
        assert np.all(np.abs(rec.u_applied).max(axis=0) > 0.05), rec.name  # valves driven
        assert rec.pressures is not None and np.isfinite(rec.pressures).all()
    assert all(np.all(np.ptp(rec.q, axis=0) > 0.02) for rec in recs if len(rec) > 200)
    # resumable: a rerun finds both sessions done and runs nothing
    again = await _collect(tmp_path)
    assert again["sessions"] == manifest["sessions"]
    with pytest.raises(ValueError, match="other settings"):
        collect(tmp_path, hours=40.0 / 3600, seed=8, session_seconds=20.0, progress=False)


def test_spline_time_through_the_daemon_s_plan() -> None:
    """The spline time at a time of the daemon's plan: the approach, then the spline from
    start_at, ramped in (what segment_progress reads from a segment's telemetry)."""
    config = random_spline_task(40.0, 5, DIST)
    whole = task_trajectory(config)
    rest = task_trajectory(config | {"start_at": 12.5})
    plan = with_approach(KIN, rest, whole.sample(3.0).q, ApproachLimits.default())
    approach = plan.segments[0].duration
    assert spline_time(plan, 0.0) == spline_time(plan, approach - 1e-6) == 12.5
    for t in (approach + 2.0, approach + 10.0, plan.duration):
        s = spline_time(plan, t)
        np.testing.assert_allclose(plan.sample(t).q, whole.sample(s).q, atol=1e-12)
    assert spline_time(plan, approach + 10.0) == pytest.approx(12.5 + 10.0 - 0.5)  # ramp: 1 s
    assert spline_time(plan, plan.duration) == pytest.approx(whole.duration)
    assert spline_time(whole, 7.0) == 7.0
