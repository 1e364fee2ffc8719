"""The moment-arm gain schedule of the feedback (revnm.control.schedule).

The loop test runs a toy joint in simulated time whose rate per command goes as 1 / J(q), the
cylinder's moment arm (a valve's flow through the cylinder's lever), under a P controller
whose command reaches the valve one period late (the cab holds it): a loop gain that is well
damped with the boom low rings and grows with the boom raised, where the moment arm is 1.6 x
shorter, unless the gain follows the moment arm.
"""

from __future__ import annotations

import numpy as np
import pytest
from tests.core.test_control_controllers import measurement
from tests.core.test_control_hybrid import ChainModel

from revnm.config import ConfigError
from revnm.control.controllers import controller_from_config, joint_directions
from revnm.control.estimation import Measurement
from revnm.control.schedule import MomentArmSchedule
from revnm.control.trajectory import Reference
from revnm.kinematics import Kinematics
from revnm.machine import load_machine

MACHINE = load_machine()
KIN = Kinematics.from_machine(MACHINE)
T = MACHINE.sampling_period
DIRECTION = joint_directions(KIN)
LO, HI = KIN.joint_limits()
MID = (LO + HI) / 2


def test_moment_arms_in_floats_are_the_piston_jacobian() -> None:
    for q in ([0.1, -1.6], [0.76, -2.2], [LO[0], HI[1]], [HI[0], LO[1]]):
        np.testing.assert_allclose(
            KIN.moment_arms(q), KIN.piston_jacobian(np.array(q)), rtol=1e-14, atol=0.0
        )


def test_the_factor_is_the_moment_arm_against_the_joint_s_mid_range_to_the_exponent() -> None:
    s = MomentArmSchedule(np.array([1.0, 2.0]), KIN)
    assert s.factors(MID.tolist()) == pytest.approx([1.0, 1.0], rel=1e-12)
    q = [0.76, -2.2]  # the experiment circle's top: the boom's arm is short, the arm's too
    ratio = np.abs(KIN.piston_jacobian(np.array(q))) / np.abs(KIN.piston_jacobian(MID))
    assert s.factors(q) == pytest.approx([ratio[0], ratio[1] ** 2], rel=1e-12)
    assert 0.6 < ratio[0] < 0.7  # 0.58 against 0.91 m/rad
    # one joint off: its factor is exactly 1
    assert MomentArmSchedule(np.array([1.0, 0.0]), KIN).factors(q)[1] == 1.0
    # the range over the whole stroke brackets every pose's factor
    for qb in np.linspace(LO[0], HI[0], 7):
        f = s.factors([float(qb), float(MID[1])])[0]
        assert s.factor_range[0, 0] - 1e-12 <= f <= s.factor_range[1, 0] + 1e-12
    assert s.factor_range[0, 0] < 0.6
    assert 1.0 < s.factor_range[1, 0] < 1.2


def test_bad_exponents_are_refused() -> None:
    with pytest.raises(ValueError, match="schedule_exponent"):
        MomentArmSchedule(np.array([-0.5, 1.0]), KIN)
    with pytest.raises(ValueError, match="schedule_exponent"):
        MomentArmSchedule(np.array([np.nan, 1.0]), KIN)
    with pytest.raises(ValueError, match="schedule_exponent"):
        MomentArmSchedule(np.array([5.0, 1.0]), KIN)


def test_config_schedules_only_when_asked() -> None:
    plain = controller_from_config({"kind": "pd"}, MACHINE)
    assert plain.schedule is None
    assert (
        controller_from_config({"kind": "pd", "schedule_exponent": 0.0}, MACHINE).schedule is None
    )
    on = controller_from_config(
        {"kind": "pd_compensated", "schedule_exponent": {"boom": 1.5}}, MACHINE
    )
    np.testing.assert_allclose(on.schedule.exponent, [1.5, 0.0])
    assert (
        on.component_names
        == controller_from_config({"kind": "pd_compensated"}, MACHINE).component_names
    )
    for bad in (-1.0, 4.5, "one"):
        with pytest.raises(ConfigError, match="schedule_exponent"):
            controller_from_config({"kind": "pd", "schedule_exponent": bad}, MACHINE)


def test_the_feedback_terms_follow_the_factor_and_the_rest_does_not() -> None:
    """proportional, derivative, integral and contour scale by f(q_ref); the dead-zone inverse
    and the valve-side terms are computed on the scaled sum as without a schedule."""
    section = {
        "kind": "pd_compensated",
        "kp": 20.0,
        "kd": 0.5,
        "ki": 3.0,
        "contour_gain": 2.0,
        "pressure_gain": 0.2,
    }
    plain = controller_from_config(section, MACHINE)
    scheduled = controller_from_config(dict(section, schedule_exponent=1.0), MACHINE)
    q_ref = np.array([0.7, -2.1])
    qd_ref = np.array([0.05, -0.05])
    zero = np.zeros(2)
    tip = KIN.tip_position(q_ref)
    ref = Reference(q_ref, qd_ref, zero, zero, tip, KIN.tip_jacobian(q_ref) @ qd_ref)
    m = measurement(q_ref - np.array([0.004, -0.003]), np.array([0.04, -0.04]))
    factor = np.array(scheduled.schedule.factors(q_ref.tolist()))
    assert np.all(factor < 0.9)  # both joints' moment arms short here
    a, b = plain.update(ref, m, T), scheduled.update(ref, m, T)
    for name in ("proportional", "derivative", "integral", "contour"):
        assert np.any(a.components[name] != 0.0), name
        np.testing.assert_allclose(b.components[name], factor * a.components[name], rtol=1e-12)
    for out, c in ((a, plain), (b, scheduled)):
        assert set(out.components) == set(c.component_names)
        np.testing.assert_allclose(sum(out.components.values()), out.u, atol=1e-12)


def test_with_the_exponent_0_the_commands_are_the_same_bits() -> None:
    section = {"kind": "pd_compensated", "kp": 20.0, "kd": 0.5, "ki": 3.0}
    plain = controller_from_config(section, MACHINE)
    off = controller_from_config(dict(section, schedule_exponent=0.0), MACHINE)
    ref = Reference.at_rest(np.array([0.5, -1.9]))
    m = measurement(np.array([0.49, -1.91]))
    assert plain.update(ref, m, T).u.tobytes() == off.update(ref, m, T).u.tobytes()


def test_the_model_s_inversion_is_not_scaled() -> None:
    section = {"kind": "hybrid", "kp": 0.0, "kd": 0.0}
    outs = []
    for exponent in (0.0, 2.0):
        c = controller_from_config(
            dict(section, schedule_exponent=exponent), MACHINE, model=ChainModel()
        )
        for k in range(12):  # the feature history fills, then eq 21 answers
            t = k * T
            q = np.array([0.7 + 0.05 * t, -2.1 - 0.05 * t])
            ref = Reference.at_rest(q)
            ref.qd[:] = [0.05, -0.05]
            out = c.update(
                ref, Measurement(t=t, q=q, qd=ref.qd, qdd=np.zeros(2), u_applied=np.zeros(2)), T
            )
        outs.append(out.components["inversion"])
    assert np.any(outs[0] != 0.0)
    np.testing.assert_array_equal(outs[0], outs[1])


def _regulate(q_ref: float, exponent: float) -> np.ndarray:
    """A P loop on a toy boom whose rate per command is K (J(q_mid) / J(q)), the command
    applied one period late; the boom's error per tick over 10 s from 10 mrad, rad."""
    c = controller_from_config(
        {"kind": "pd", "kp": 15.0, "kd": 0.0, "schedule_exponent": {"boom": exponent}}, MACHINE
    )
    rate_gain = 0.75 / (15.0 * T)  # rad/s per command at q_mid: a loop gain of 0.75 per tick
    j_mid = abs(float(KIN.piston_jacobian(MID)[0]))
    q = np.array([q_ref - 0.01, MID[1]])
    ref = Reference.at_rest(np.array([q_ref, MID[1]]))
    held = 0.0
    errors = []
    for _ in range(200):
        u = float(c.update(ref, measurement(q), T).u[0]) * DIRECTION[0]
        j = abs(KIN.moment_arms(q.tolist())[0])
        q[0] += T * rate_gain * (j_mid / j) * held  # the valve acts on last period's command
        held = u
        errors.append(q_ref - q[0])
    return np.array(errors)


def test_in_the_loop_the_schedule_keeps_a_raised_boom_from_ringing() -> None:
    # z^2 - z + a = 0 (an integrator and one period of delay) is stable for a < 1: a = 0.75
    # near q_mid, 1.17 with the boom at 0.76 rad (moment arm 0.58 against 0.91 m/rad)
    low = _regulate(float(MID[0]), exponent=0.0)
    assert np.max(np.abs(low[-40:])) < 1e-4  # settled
    raised = _regulate(0.76, exponent=0.0)
    assert np.max(np.abs(raised[-40:])) > 0.01  # rings and grows
    scheduled = _regulate(0.76, exponent=1.0)
    assert np.max(np.abs(scheduled[-40:])) < 1e-4
    # and low in the workspace the schedule changes (almost) nothing
    np.testing.assert_allclose(_regulate(float(MID[0]), exponent=1.0), low, atol=1e-9)
