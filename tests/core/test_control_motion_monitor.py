"""The motion monitor: tracking error, stall and hard stall, each held for its time."""

from __future__ import annotations

import numpy as np
import pytest

from revnm.config import ConfigError, Section
from revnm.control import MotionFault, MotionLimits, MotionMonitor, StartPhase, StartStatus

T = 0.05
LIMITS = MotionLimits(max_error=0.15, error_time=0.25, stall_time=3.0, hard_command=0.4,
                      hard_stall_time=0.6)  # fmt: skip


def _status(waiting: tuple[bool, bool], phase: StartPhase = StartPhase.FOLLOWING) -> StartStatus:
    return StartStatus(phase, 1.0, 1.0, False, np.array(waiting))


def _run(n: int, lead: tuple[float, float], waiting: tuple[bool, bool], u: tuple[float, float],
         phase: StartPhase = StartPhase.FOLLOWING) -> list[MotionFault | None]:  # fmt: skip
    monitor = MotionMonitor(("boom", "arm"), LIMITS)
    return [
        monitor.update(k * T, np.array(lead), _status(waiting, phase), np.array(u))
        for k in range(n)
    ]


def _first(faults: list[MotionFault | None]) -> int | None:
    return next((k for k, f in enumerate(faults) if f is not None), None)


def test_following_well_never_faults() -> None:
    assert _first(_run(400, (0.05, -0.05), (False, False), (0.8, -0.8))) is None


def test_a_tracking_error_held_for_error_time_faults() -> None:
    faults = _run(20, (0.01, -0.2), (False, False), (0.3, -0.3))
    assert _first(faults) == 5  # 0.25 s after the first tick beyond the bound
    assert faults[5] == MotionFault("arm tracking error -0.200 rad beyond 0.15 rad for 0.25 s")


def test_a_hard_stall_faults_after_hard_stall_time() -> None:
    faults = _run(40, (0.01, 0.0), (True, False), (-0.9, 0.0))
    assert _first(faults) == 12
    assert faults[12] == MotionFault("boom commanded at |u| >= 0.4 but not moving for 0.60 s")


def test_a_gentle_stall_is_judged_only_after_stall_time() -> None:
    faults = _run(80, (0.01, 0.03), (False, True), (0.0, 0.3))  # below hard_command
    assert _first(faults) == 60
    assert faults[60] == MotionFault("arm commanded but not moving for 3.00 s")


def test_a_joint_held_near_its_reference_is_no_stall() -> None:
    """The end of a slow stroke (issue 14's ramp): the boom 6 mrad short of its reference,
    commanded beyond its dead zone but short of its breakaway, not moving, for 10 s: no
    fault; the same 11 mrad short is a stall after stall_time, and a hard command is a hard
    stall whatever the lead."""
    assert _first(_run(200, (0.006, 0.0), (True, False), (0.2, 0.0))) is None
    assert _first(_run(80, (0.011, 0.0), (True, False), (0.2, 0.0))) == 60
    assert _first(_run(40, (0.002, 0.0), (True, False), (0.5, 0.0))) == 12
    monitor = MotionMonitor(("boom", "arm"), LIMITS)
    for k in range(100):  # creeping back and forth across the bound: the run starts again
        lead = 0.006 if k % 20 < 10 else 0.012
        fault = monitor.update(k * T, np.array([lead, 0.0]), _status((True, False)), np.zeros(2))
        assert fault is None


def test_a_stall_while_starting_is_the_start_logic_s_business() -> None:
    assert _first(_run(100, (0.01, 0.0), (True, True), (0.9, 0.9), StartPhase.STARTING)) is None


def test_an_interrupted_condition_starts_its_time_again() -> None:
    monitor = MotionMonitor(("boom", "arm"), LIMITS)
    u = np.array([0.9, 0.0])
    for k in range(40):
        stalled = k % 10 != 9  # 0.45 s stalled, one tick moving
        fault = monitor.update(k * T, np.zeros(2), _status((stalled, False)), u)
        assert fault is None
    for k in range(40, 60):  # reset forgets a run in progress
        monitor.update(k * T, np.zeros(2), _status((True, False)), u)
        if k == 50:
            monitor.reset()
    assert monitor.update(60 * T, np.zeros(2), _status((True, False)), u) is None


def test_limits_from_config_and_refused_values() -> None:
    sec = Section({"max_error": 0.2, "hard_stall_time": 0.5}, "daemon.yaml", ("control", "monitor"))
    assert MotionLimits.from_config(sec) == MotionLimits(max_error=0.2, hard_stall_time=0.5)
    with pytest.raises(ConfigError, match="max_errors"):
        MotionLimits.from_config(Section({"max_errors": 0.2}, "daemon.yaml"))
    with pytest.raises(ValueError, match="invalid motion limits"):
        MotionLimits(stall_time=0.5, hard_stall_time=0.6)
    with pytest.raises(ValueError, match="invalid motion limits"):
        MotionLimits(stall_lead=0.2)  # beyond max_error: the stall check would never act
    sec = Section({"stall_lead": 0.02}, "daemon.yaml", ("control", "monitor"))
    assert MotionLimits.from_config(sec).stall_lead == 0.02
