"""Joint <-> cylinder kinematics (eq 2) and arm-tip kinematics, against independent geometry."""

from __future__ import annotations

import numpy as np
import pytest

from revnm.kinematics import Kinematics
from revnm.machine import load_machine


@pytest.fixture(scope="module")
def kin() -> Kinematics:
    return Kinematics.from_machine(load_machine())


def _inside(kin: Kinematics, n: int, seed: int = 0) -> np.ndarray:
    lo, hi = kin.joint_limits()
    return np.random.default_rng(seed).uniform(lo, hi, (n, 2))


def test_cylinder_length_from_pin_coordinates(kin: Kinematics) -> None:
    """Place both pins in the plane and measure: same as the law of cosines."""
    for q in _inside(kin, 50):
        for j in range(2):
            theta = kin.angle_offset[j] + kin.sign[j] * q[j]
            parent = kin.parent_pin[j] * np.array([1.0, 0.0])
            child = kin.child_pin[j] * np.array([np.cos(theta), np.sin(theta)])
            assert kin.cylinder_length(q)[j] == pytest.approx(np.linalg.norm(child - parent))


def test_strokes_map_to_the_joint_limits(kin: Kinematics) -> None:
    lo, hi = kin.joint_limits()
    y_lo, y_hi = kin.piston_position(lo), kin.piston_position(hi)
    np.testing.assert_allclose(np.minimum(y_lo, y_hi), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.maximum(y_lo, y_hi), kin.stroke, atol=1e-9)
    # boom: extending raises it; arm: extending folds it in
    assert y_hi[0] > y_lo[0] and y_hi[1] < y_lo[1]
    soft_lo, soft_hi = kin.soft_joint_limits()
    assert np.all(lo < soft_lo) and np.all(soft_hi < hi)


def test_jacobian_and_its_slope_by_finite_differences(kin: Kinematics) -> None:
    eps = 1e-6
    for q in _inside(kin, 50, seed=1):
        for j in range(2):
            dq = np.zeros(2)
            dq[j] = eps
            fd = (kin.piston_position(q + dq) - kin.piston_position(q - dq))[j] / (2 * eps)
            assert kin.piston_jacobian(q)[j] == pytest.approx(fd, rel=1e-6)
            fd2 = (kin.piston_jacobian(q + dq) - kin.piston_jacobian(q - dq))[j] / (2 * eps)
            assert kin.piston_jacobian_slope(q)[j] == pytest.approx(fd2, rel=1e-5, abs=1e-9)


def test_joint_from_piston_inverts_eq2(kin: Kinematics) -> None:
    q = _inside(kin, 200, seed=2)
    np.testing.assert_allclose(kin.joint_from_piston(kin.piston_position(q)), q, atol=1e-9)


def test_tip_kinematics_round_trip_and_jacobian(kin: Kinematics) -> None:
    q = _inside(kin, 100, seed=3)
    p = kin.tip_position(q)
    np.testing.assert_allclose(kin.inverse_kinematics(p), q, atol=1e-9)
    eps = 1e-6
    jac = kin.tip_jacobian(q)
    for j in range(2):
        dq = np.zeros(2)
        dq[j] = eps
        fd = (kin.tip_position(q + dq) - kin.tip_position(q - dq)) / (2 * eps)
        np.testing.assert_allclose(jac[:, :, j], fd, rtol=1e-6, atol=1e-9)
    with pytest.raises(ValueError, match="out of reach"):
        kin.inverse_kinematics(np.array([20.0, 0.0]))
