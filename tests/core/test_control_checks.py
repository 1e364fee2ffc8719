"""Plausibility checks of measurements (the supervisor's SensorFault input)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from revnm.config import ConfigError, Section
from revnm.control.checks import CheckLimits, SensorChecker
from revnm.control.estimation import Measurement
from revnm.kinematics import Kinematics
from revnm.machine import load_machine

MACHINE = load_machine()
KIN = Kinematics.from_machine(MACHINE)
JOINTS = ("boom", "arm")


def m(t=0.0, q=(0.1, -1.45), u=(0.0, 0.0), p=None, supply=None, disp=None) -> Measurement:
    zero = np.zeros(2)
    pressures = None if p is None else np.array(p, float)
    return Measurement(
        t, np.array(q, float), zero, zero, np.array(u, float), pressures, supply, disp
    )


def test_plausible_measurements_pass() -> None:
    c = SensorChecker(KIN, JOINTS)
    assert c.check(m(0.0, p=[[8e6, 1e6], [np.nan, np.nan]], supply=2e7, disp=0.6)) == ()
    assert c.check(m(0.05, q=(0.11, -1.46))) == ()


@pytest.mark.parametrize(
    ("sample", "text"),
    [
        (m(q=(math.nan, -1.45)), "not finite"),
        (m(u=(0.0, math.inf)), "not finite"),
        (m(q=(2.0, -1.45)), "q[boom] = 2.0000 rad outside"),
        (m(q=(0.1, -3.5)), "q[arm]"),
        (m(u=(1.2, 0.0)), "u[boom] = 1.2000 outside"),
        (m(p=[[8e6, 1e6], [6e7, 1e6]]), "p[arm].cap"),
        (m(p=[[8e6, -1e6], [1e6, 1e6]]), "p[boom].rod"),
        (m(p=[[8e6, math.inf], [1e6, 1e6]]), "p[boom].rod"),
        (m(supply=-5e6), "pump.p"),
        (m(disp=1.3), "pump.disp"),
    ],
)
def test_each_implausible_value_is_named(sample: Measurement, text: str) -> None:
    issues = SensorChecker(KIN, JOINTS).check(sample)
    assert issues and text in issues[0]


def test_jumps_and_time_are_checked_against_the_previous_good_sample() -> None:
    c = SensorChecker(KIN, JOINTS, CheckLimits(max_joint_rate=2.0))
    assert c.check(m(1.0)) == ()
    assert c.check(m(1.05, q=(0.1 + 0.09, -1.45))) == ()  # 1.8 rad/s: fast but possible
    issues = c.check(m(1.10, q=(0.19 + 0.2, -1.45)))  # 4 rad/s
    assert issues and "q[boom] jumped +0.2000 rad in 0.050 s" in issues[0]
    assert c.check(m(1.15, q=(0.19, -1.45))) == ()  # compared with the last good one
    assert "did not increase" in c.check(m(1.15, q=(0.19, -1.45)))[0]
    # a longer gap allows a larger move (the link was lost, the operator moved the machine)
    assert c.check(m(3.15, q=(0.9, -1.45))) == ()
    c.reset()
    assert c.check(m(0.0, q=(0.1, -1.45))) == ()  # a new stream: no history


def test_limits_from_config_reject_an_empty_range() -> None:
    with pytest.raises(ConfigError, match="pressure_range"):
        CheckLimits.from_config(Section({"pressure_range": [1e7, 1e6]}, "d.yaml"))


def test_a_chamber_near_vacuum_read_through_sensor_noise_is_plausible() -> None:
    # -1 bar gauge (vacuum) plus 3 bar of noise: seen on the bench rig, used to trip at -2 bar
    c = SensorChecker(KIN, JOINTS)
    assert c.check(m(p=[[-3.0e5, 1e6], [2e6, 1e6]])) == ()
    # a broken transducer reads far below vacuum and is still caught
    assert any("implausible" in i for i in c.check(m(0.05, p=[[-2.0e6, 1e6], [2e6, 1e6]])))
