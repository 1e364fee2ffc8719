"""PD and PD with the smooth dead-zone inverse: the math, the signs, the configuration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from revnm.config import ConfigError
from revnm.control.controllers import (
    DEFAULT_GAINS,
    PAPER_GAINS,
    Controller,
    DeadZoneCompensatedPD,
    DeadZoneParams,
    PDController,
    PDGains,
    controller_from_config,
    gains_from_paper,
    joint_directions,
    smooth_dead_zone_inverse,
)
from revnm.control.estimation import Measurement
from revnm.control.trajectory import Reference
from revnm.kinematics import Kinematics
from revnm.machine import load_machine
from revnm_hil import hydraulics

MACHINE = load_machine()
KIN = Kinematics.from_machine(MACHINE)


def measurement(q, qd=(0.0, 0.0)) -> Measurement:
    zero = np.zeros(2)
    return Measurement(0.0, np.array(q, float), np.array(qd, float), zero, zero)


def reference(q, qd=(0.0, 0.0)) -> Reference:
    zero = np.zeros(2)
    return Reference(np.array(q, float), np.array(qd, float), zero, zero)


def test_directions_follow_the_cylinders() -> None:
    # extending the boom cylinder raises the boom; extending the arm cylinder folds the arm in
    np.testing.assert_array_equal(joint_directions(KIN), [1.0, -1.0])


def test_pd_math_and_components() -> None:
    gains = PDGains(np.array([30.0, 15.0]), np.array([0.2, 0.1]), np.array([1.0, 2.0]))
    pd = PDController(gains, joint_directions(KIN))
    assert isinstance(pd, Controller)
    out = pd.update(
        reference([0.12, -1.50], [0.05, -0.1]), measurement([0.10, -1.45], [0.01, 0.0]), 0.05
    )
    e, ed, qd_ref = np.array([0.02, -0.05]), np.array([0.04, -0.1]), np.array([0.05, -0.1])
    expected = np.array([1.0, -1.0]) * (gains.kp * e + gains.kd * ed + gains.kff * qd_ref)
    np.testing.assert_allclose(out.u, expected)
    np.testing.assert_allclose(sum(out.components.values()), out.u)
    assert set(out.components) == {"proportional", "derivative", "feedforward"}
    # the arm is below its reference (q_arm > q_ref): fold it in, i.e. extend (u > 0)
    assert out.components["proportional"][1] > 0.0
    assert out.fault is None


def test_gains_from_the_paper() -> None:
    g = gains_from_paper(PAPER_GAINS["simulation"]["kp"], PAPER_GAINS["simulation"]["kd"])
    np.testing.assert_allclose(g.kp, np.array([200.0, 160.0]) / 200.0 * 180.0 / math.pi)
    np.testing.assert_allclose(g.kd, np.array([0.16, 0.2]) / 200.0 * 180.0 / math.pi)
    r = gains_from_paper((300.0, 200.0), (3.0, 1.8), error_unit="rad")
    np.testing.assert_allclose(r.kp, [1.5, 1.0])
    with pytest.raises(ValueError):
        gains_from_paper((1.0,), (1.0,), error_unit="grad")
    with pytest.raises(ValueError):
        PDGains(np.array([-1.0, 1.0]), np.zeros(2))


def test_dead_zone_inverse_away_from_zero_is_exact() -> None:
    d_l, d_r, half, eps = -0.2, 0.1, 0.025, 0.03
    for v in (0.3, 0.5, 0.8):
        assert smooth_dead_zone_inverse(v, d_l, d_r, half, eps) == pytest.approx(
            v + d_r + half, abs=1e-6
        )
        assert smooth_dead_zone_inverse(-v, d_l, d_r, half, eps) == pytest.approx(
            -v + d_l - half, abs=1e-6
        )
    # at zero it sits in the middle of the dead zone: the valve stays shut
    assert smooth_dead_zone_inverse(0.0, d_l, d_r, half, eps) == pytest.approx((d_l + d_r) / 2)


@given(st.floats(-1.0, 1.0), st.floats(1e-4, 0.5))
@settings(max_examples=300, deadline=None)
def test_dead_zone_inverse_is_monotone_and_bounded(v: float, dv: float) -> None:
    d_l, d_r, half, eps = -0.1, 0.2, 0.025, 0.05
    a = smooth_dead_zone_inverse(v, d_l, d_r, half, eps)
    b = smooth_dead_zone_inverse(v + dv, d_l, d_r, half, eps)
    assert b > a
    exact = v + (d_r + half if v > 0 else d_l - half)
    bound = (d_r - d_l + 2 * half) / (1.0 + math.exp(2.0 * abs(v) / eps))
    assert abs(a - exact) <= bound + 1e-12


def test_dead_zone_inverse_undoes_the_plant_nonlinearity() -> None:
    """Through eq 10 as the emulator implements it, the valve signal follows v."""
    params = DeadZoneParams.from_machine(MACHINE, smoothing=0.01)
    d_l, d_r = params.dead_zone[0]
    half = 0.5 * params.hysteresis[0]
    sigma = 0.0
    for v in np.linspace(0.0, 0.6, 61):  # rising
        u = smooth_dead_zone_inverse(v, d_l, d_r, half, 0.01)
        sigma = hydraulics.hysteresis(hydraulics.dead_zone(u, d_l, d_r), sigma, 2 * half)
        if v > 0.1:
            assert sigma == pytest.approx(v, abs=1e-6)
    sigma = 0.0
    for v in np.linspace(0.0, -0.6, 61):  # falling
        u = smooth_dead_zone_inverse(v, d_l, d_r, half, 0.01)
        sigma = hydraulics.hysteresis(hydraulics.dead_zone(u, d_l, d_r), sigma, 2 * half)
        if v < -0.1:
            assert sigma == pytest.approx(v, abs=1e-6)


def test_compensated_pd_components_and_scale() -> None:
    params = DeadZoneParams.from_machine(MACHINE)
    gains = DEFAULT_GAINS
    direction = joint_directions(KIN)
    ref, m = reference([0.12, -1.50], [0.05, -0.1]), measurement([0.10, -1.45])
    comp = DeadZoneCompensatedPD(gains, direction, params)
    out = comp.update(ref, m, 0.05)
    np.testing.assert_allclose(sum(out.components.values()), out.u)
    v = out.u - out.components["compensation"]
    np.testing.assert_allclose(v, PDController(gains, direction).update(ref, m, 0.05).u)
    # boom demand > 0: + (D_r + D_w/2); arm demand (valve side) > 0 as well
    assert out.components["compensation"][0] == pytest.approx(0.1 + 0.025, abs=1e-3)
    none = DeadZoneCompensatedPD(gains, direction, params, scale=0.0)
    np.testing.assert_allclose(none.update(ref, m, 0.05).u, v)
    half = DeadZoneCompensatedPD(gains, direction, params, scale=[1.0, 0.5])
    np.testing.assert_allclose(
        half.update(ref, m, 0.05).components["compensation"],
        out.components["compensation"] * [1.0, 0.5],
        atol=1e-3,
    )
    with pytest.raises(ValueError):
        DeadZoneCompensatedPD(gains, direction, params, scale=1.5)
    with pytest.raises(ValueError):
        DeadZoneParams(np.array([[0.1, 0.2], [-0.1, 0.1]]), np.zeros(2), np.ones(2))


def test_the_switch_on_the_reference_keeps_the_dead_zone_side_of_a_slow_steady_motion() -> None:
    """Issue 14: a joint moving slowly and steadily (the reference at 0.01 rad/s) with a PD
    error of either sign (noise): the paper's inverse (switch 0) adds the dead zone's right
    edge one tick and its left edge the next; with the switch on the reference (1) it adds
    the side the reference moves to on every tick, and the mean of both where it stands."""
    params = DeadZoneParams.from_machine(MACHINE)
    direction = joint_directions(KIN)
    gains = PDGains(np.array([20.0, 10.0]), np.zeros(2), np.zeros(2))
    paper = DeadZoneCompensatedPD(gains, direction, params)
    steady = DeadZoneCompensatedPD(gains, direction, params, switch=1.0, switch_speed=0.002)
    rng = np.random.default_rng(3)
    qd_ref = np.array([0.01, -0.01])  # boom up, arm out: valve side + on both (direction)
    paper_sides, steady_sides = set(), set()
    for _ in range(50):
        q = np.array([0.1, -1.7])
        m = measurement(q + rng.normal(0.0, 0.003, 2))  # error +-3 mrad: v of either sign
        ref = reference(q, qd_ref)
        paper_sides |= set(np.sign(paper.update(ref, m, 0.05).components["compensation"]))
        comp = steady.update(ref, m, 0.05).components["compensation"]
        steady_sides |= set(np.sign(comp))
        # tanh(5) of the way to the right edge: D_r + D_w / 2, to 1e-4 (arm: -D_l + D_w/2)
        right = params.dead_zone[:, 1] + 0.5 * params.hysteresis
        left = params.dead_zone[:, 0] - 0.5 * params.hysteresis
        expected = right * (0.5 * (1 + math.tanh(5.0))) + left * (0.5 * (1 - math.tanh(5.0)))
        np.testing.assert_allclose(comp, expected)
    assert paper_sides == {-1.0, 1.0} and steady_sides == {1.0}
    standing = steady.update(reference([0.1, -1.7]), measurement([0.103, -1.703]), 0.05)
    np.testing.assert_allclose(
        standing.components["compensation"],
        0.5 * (params.dead_zone.sum(axis=1)),  # the hysteresis halves cancel
        atol=1e-12,
    )


def test_the_switch_blends_the_pd_sum_and_the_reference() -> None:
    params = DeadZoneParams.from_machine(MACHINE)
    direction = joint_directions(KIN)
    ref, m = reference([0.12, -1.50], [0.004, 0.002]), measurement([0.11, -1.49])
    off = DeadZoneCompensatedPD(DEFAULT_GAINS, direction, params)
    zero = DeadZoneCompensatedPD(DEFAULT_GAINS, direction, params, switch=0.0)
    np.testing.assert_array_equal(zero.update(ref, m, 0.05).u, off.update(ref, m, 0.05).u)
    w, speed = np.array([0.3, 0.8]), 0.01
    half = DeadZoneCompensatedPD(DEFAULT_GAINS, direction, params, switch=w, switch_speed=speed)
    out = half.update(ref, m, 0.05)
    v = out.u - out.components["compensation"]
    x = (1 - w) * v / params.smoothing + w * direction * ref.qd / speed
    phi = 0.5 * (1 + np.tanh(x))
    right = params.dead_zone[:, 1] + 0.5 * params.hysteresis
    left = params.dead_zone[:, 0] - 0.5 * params.hysteresis
    np.testing.assert_allclose(out.components["compensation"], right * phi + left * (1 - phi))
    for bad in ({"switch": 1.5}, {"switch": -0.1}, {"switch_speed": 0.0}):
        with pytest.raises(ValueError):
            DeadZoneCompensatedPD(DEFAULT_GAINS, direction, params, **bad)


def test_controller_from_config() -> None:
    pd = controller_from_config({"kind": "pd"}, MACHINE)
    assert type(pd) is PDController
    np.testing.assert_allclose(pd.gains.kp, DEFAULT_GAINS.kp)
    paper = controller_from_config({"kind": "pd", "paper_gains": "experiment"}, MACHINE)
    np.testing.assert_allclose(paper.gains.kp, np.array([300.0, 200.0]) / 200 * 180 / math.pi)
    comp = controller_from_config(
        {
            "kind": "pd_compensated",
            "kp": {"boom": 25.0},
            "kd": 0.0,
            "dead_zone": {"boom": [-0.25, 0.3]},
            "hysteresis": 0.04,
            "scale": {"arm": 0.5},
            "smoothing": 0.02,
        },
        MACHINE,
    )
    assert isinstance(comp, DeadZoneCompensatedPD)
    np.testing.assert_allclose(comp.gains.kp, [25.0, DEFAULT_GAINS.kp[1]])
    np.testing.assert_allclose(comp.gains.kd, [0.0, 0.0])
    np.testing.assert_allclose(comp.params.dead_zone, [[-0.25, 0.3], [-0.1, 0.2]])
    np.testing.assert_allclose(comp.params.hysteresis, [0.04, 0.04])
    np.testing.assert_allclose(comp.scale, [1.0, 0.5])
    np.testing.assert_array_equal(comp.switch, [0.0, 0.0])  # the paper's, by default
    switched = controller_from_config(
        {"kind": "pd_compensated", "compensation_switch": {"arm": 1.0}, "compensation_speed": 0.01},
        MACHINE,
    )
    np.testing.assert_allclose(switched.switch, [0.0, 1.0])
    assert switched.switch_speed == 0.01


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"kind": "pid"}, "kind"),
        ({"kind": "pd", "kp": {"bom": 3.0}}, "kp.bom"),
        ({"kind": "pd", "kp": -1.0}, "kp"),
        ({"kind": "pd_compensated", "dead_zone": {"boom": [0.1, 0.2]}}, "dead_zone"),
        ({"kind": "pd_compensated", "scale": 2.0}, "scale"),
        ({"kind": "pd_compensated", "compensation_switch": 1.2}, "compensation_switch"),
        ({"kind": "pd_compensated", "compensation_switch": {"bom": 1}}, "compensation_switch.bom"),
        ({"kind": "pd_compensated", "compensation_speed": 0.0}, "compensation_speed"),
        ({"kind": "pd", "compensation_switch": 1.0}, "compensation_switch"),
        ({"kind": "pd", "paper_gains": "lab"}, "paper_gains"),
    ],
)
def test_controller_config_errors_name_the_key(data, key: str) -> None:
    with pytest.raises(ConfigError) as info:
        controller_from_config(data, MACHINE, source="daemon.yaml")
    assert info.value.file == "daemon.yaml" and info.value.key == key
