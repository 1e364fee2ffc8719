"""Cross-coupled contour control (revnm.control.contour): the cross-track error, its joint
move, the integral's anti-windup, the configuration, and a closed loop in simulated time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from revnm.config import ConfigError
from revnm.control.contour import ContourFeedback
from revnm.control.controllers import PDController, controller_from_config
from revnm.control.estimation import Measurement
from revnm.control.trajectory import Reference
from revnm.kinematics import Kinematics
from revnm.machine import load_machine

MACHINE = load_machine()
KIN = Kinematics.from_machine(MACHINE)
T = MACHINE.sampling_period
Q = np.array([0.3, -1.6])  # rad: a working pose of the 39 t


def contour(gain: float = 1.0, ki: float = 0.0, limit: float = 0.2) -> ContourFeedback:
    return ContourFeedback(
        KIN.link_length, np.full(2, gain), np.full(2, ki), np.full(2, limit), period=T
    )


def test_the_joint_move_cancels_the_cross_track_error_and_ignores_the_lag() -> None:
    tip = KIN.tip_position(Q)
    velocity = np.array([0.3, -0.1])  # m/s, the reference tip's
    along = velocity / np.linalg.norm(velocity)
    normal = np.array([-along[1], along[0]])  # left of travel
    c = contour()
    # the reference 3 cm ahead along the path and 1 cm to the left of the tip
    move = c.joint_move(Q, tip + 0.03 * along + 0.01 * normal, velocity)
    assert c.error == pytest.approx(0.01)
    shift = KIN.tip_position(Q + np.array(move)) - tip
    assert shift @ normal == pytest.approx(0.01, rel=1e-3)  # onto the tangent, first order
    assert abs(shift @ along) < 1e-5  # and nothing along it: the lag is the PD's
    np.testing.assert_allclose(KIN.tip_jacobian(Q) @ np.array(move), 0.01 * normal, atol=1e-12)
    # pure lag: no contour action at all
    assert np.allclose(c.joint_move(Q, tip + 0.05 * along, velocity), 0.0, atol=1e-12)


def test_no_direction_no_action_and_the_integral_is_held() -> None:
    c = contour(gain=2.0, ki=5.0)
    tip = KIN.tip_position(Q)
    moving = np.array([0.0, 0.2])
    off = tip + np.array([-0.01, 0.0])  # 1 cm left of an upward path
    for _ in range(10):
        w = c.update(Q, off, moving, T)
    held = list(c.integral)
    assert held[0] != 0.0
    standing = c.update(Q, off, np.zeros(2), T)  # the reference stands: no path direction
    assert standing == held and c.error == 0.0
    assert c.update(Q, None, None, T) == held  # a task without a tip reference
    assert c.update(Q, off, moving, T, hold=True) == pytest.approx(
        [2.0 * m + i for m, i in zip(c.joint_move(Q, off, moving), held, strict=True)]
    )
    assert c.integral == held  # the start logic holds it
    c.update(Q, off, moving, 10 * T)
    assert c.integral == held  # a gap of lost states is not integrated
    assert all(np.sign(w) == np.sign(c.joint_move(Q, off, moving)))


def test_the_integral_is_clamped_and_unwinds_at_once() -> None:
    c = contour(gain=0.0, ki=50.0, limit=0.05)
    tip = KIN.tip_position(Q)
    moving = np.array([0.2, 0.0])
    for _ in range(400):
        w = c.update(Q, tip + np.array([0.0, 0.02]), moving, T)
    assert max(abs(x) for x in w) == pytest.approx(0.05)
    before = list(c.integral)
    after = c.update(Q, tip - np.array([0.0, 0.02]), moving, T)
    assert all(abs(a) < abs(b) for a, b in zip(after, before, strict=True))


def test_a_near_straight_arm_gets_no_contour_action() -> None:
    c = contour()
    straight = np.array([0.3, -0.05])
    tip = KIN.tip_position(straight)
    assert c.joint_move(straight, tip + np.array([0.0, 0.01]), np.array([0.2, 0.0])) is None


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="two links"):
        ContourFeedback([1.0, 2.0, 3.0], np.ones(2), np.zeros(2), np.ones(2), period=T)
    with pytest.raises(ValueError, match="contour_gain"):
        ContourFeedback([1.0, 2.0], np.array([-1.0, 0.0]), np.zeros(2), np.ones(2), period=T)
    with pytest.raises(ConfigError, match="contour_ki"):
        controller_from_config({"kind": "pd", "contour_ki": -1.0}, MACHINE)
    with pytest.raises(ConfigError, match="contour_min_speed"):
        controller_from_config({"kind": "pd", "contour_gain": 1.0, "contour_min_speed": 0}, MACHINE)


def test_config_adds_the_contour_component_only_when_asked() -> None:
    plain = controller_from_config({"kind": "pd"}, MACHINE)
    assert plain.contour is None and "contour" not in plain.component_names
    on = controller_from_config(
        {"kind": "pd_compensated", "contour_gain": {"arm": 3.0}, "contour_ki": 2.0}, MACHINE
    )
    assert on.contour is not None and "contour" in on.component_names
    np.testing.assert_allclose(on.contour.gain, [0.0, 3.0])
    np.testing.assert_allclose(on.contour.limit, [0.2, 0.2])
    q = Q.copy()
    ref = Reference.at_rest(q, KIN.tip_position(q) + np.array([0.0, 0.01]))
    ref = Reference(ref.q, ref.qd, ref.qdd, ref.qddd, ref.p, np.array([0.2, 0.0]))
    zero = np.zeros(2)
    out = on.update(ref, Measurement(t=0.0, q=q, qd=zero, qdd=zero, u_applied=zero), T)
    assert set(out.components) == set(on.component_names)
    assert np.any(out.components["contour"] != 0.0)


def _track(section: dict, seconds: float = 12.0) -> tuple[float, float]:
    """A straight horizontal stroke at 0.1 m/s, on joints whose rate follows the valve through
    a gain that is 20 % short on the arm (a feedforward mismatch, as near the rate limits):
    the RMS cross-track and along-track errors (m) after the first 2 s."""
    c = controller_from_config(section, MACHINE)
    assert isinstance(c, PDController)
    kin = KIN
    start_q = Q.copy()
    p0 = kin.tip_position(start_q)
    velocity = np.array([-0.1, 0.0])
    q = start_q.copy()
    plant_gain = np.array([1.0, 0.8])
    across, along = [], []
    for k in range(round(seconds / T)):
        t = k * T
        p_ref = p0 + velocity * t
        q_ref = kin.inverse_kinematics(p_ref)
        qd_ref = np.linalg.solve(kin.tip_jacobian(q_ref), velocity)
        zero = np.zeros(2)
        ref = Reference(q_ref, qd_ref, zero, zero, p_ref, velocity)
        out = c.update(ref, Measurement(t=t, q=q, qd=qd_ref, qdd=zero, u_applied=zero), T)
        rate = plant_gain * np.clip(out.u, -1, 1) * c.direction  # rad/s per unit command
        q = q + T * rate
        if t >= 2.0:
            e = kin.tip_position(q) - p_ref
            across.append(e[1])
            along.append(e[0])
    rms = lambda x: math.sqrt(float(np.mean(np.square(x))))  # noqa: E731
    return rms(across), rms(along)


def test_in_the_loop_the_contour_integral_removes_the_cross_track_drift() -> None:
    pd = {"kind": "pd", "kp": 3.0, "kd": 0.0, "kff": 1.0}
    across_pd, along_pd = _track(pd)
    across_c, along_c = _track(dict(pd, contour_gain=3.0, contour_ki=6.0))
    assert across_pd > 0.0005  # the mismatch leaves the PD about a millimetre off the path
    assert across_c < 0.25 * across_pd  # the contour loop takes most of it out
    assert along_c < 1.05 * along_pd  # and leaves the lag along it as it was


def test_the_low_pass_lags_the_proportional_part_only_and_restarts() -> None:
    cutoff = 1.0  # Hz
    c = ContourFeedback(
        KIN.link_length, np.full(2, 2.0), np.zeros(2), np.full(2, 0.2),
        cutoff=np.array([cutoff, 0.0]), period=T,
    )  # fmt: skip
    tip = KIN.tip_position(Q)
    moving = np.array([0.2, 0.0])
    c.update(Q, tip, moving, T)  # on the path: the filter starts at dq = 0
    off = tip + np.array([0.0, 0.01])  # a 1 cm step across the path
    move = c.joint_move(Q, off, moving)
    first = c.update(Q, off, moving, T)
    alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff * T)
    assert first[0] == pytest.approx(2.0 * alpha * move[0])  # the boom's, low-passed
    assert first[1] == pytest.approx(2.0 * move[1])  # the arm's cutoff 0: passed through
    for _ in range(round(1.0 / T)):  # 1 s: six time constants
        w = c.update(Q, off, moving, T)
    assert w[0] == pytest.approx(2.0 * move[0], rel=0.01)
    c.update(Q, off, np.zeros(2), T)  # the reference stands: no direction
    assert c.update(Q, off, moving, T)[0] == pytest.approx(2.0 * move[0])  # restarted at dq
    with pytest.raises(ConfigError, match="contour_cutoff"):
        controller_from_config({"kind": "pd", "contour_gain": 1.0, "contour_cutoff": -1}, MACHINE)
