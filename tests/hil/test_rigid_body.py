"""The rigid body of eq 1 against an independent derivation from link kinematics and energy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from revnm.machine import load_machine
from revnm_hil.rigid_body import (
    RigidBodyParams,
    coriolis_matrix,
    dynamics_terms,
    gravity_torque,
    joint_acceleration,
    kinetic_energy,
    mass_matrix,
    potential_energy,
)

EPS = 1e-6


@pytest.fixture(scope="module", params=[1700.0, 0.0], ids=["payload", "no-payload"])
def body(request: pytest.FixtureRequest) -> RigidBodyParams:
    params = RigidBodyParams.from_machine(load_machine())
    return RigidBodyParams(**{**params.__dict__, "payload_mass": request.param})


def _points(b: RigidBodyParams, q: np.ndarray) -> dict[str, np.ndarray]:
    """Cartesian positions of both centres of mass and of the tip, from the link geometry."""
    a1, a12 = q[0], q[0] + q[1]
    boom_dir = np.array([np.cos(a1), np.sin(a1)])
    arm_dir = np.array([np.cos(a12), np.sin(a12)])
    return {
        "boom_com": b.boom_com * boom_dir,
        "arm_com": b.boom_length * boom_dir + b.arm_com * arm_dir,
        "tip": b.boom_length * boom_dir + b.arm_length * arm_dir,
    }


def _kinetic(b: RigidBodyParams, q: np.ndarray, qd: np.ndarray) -> float:
    """T from point velocities by central differences of positions along qd: no use of M."""
    lo, hi = _points(b, q - EPS * qd), _points(b, q + EPS * qd)
    v = {k: (hi[k] - lo[k]) / (2 * EPS) for k in hi}
    return 0.5 * (
        b.boom_mass * v["boom_com"] @ v["boom_com"]
        + b.arm_mass * v["arm_com"] @ v["arm_com"]
        + b.payload_mass * v["tip"] @ v["tip"]
        + b.boom_inertia * qd[0] ** 2
        + b.arm_inertia * (qd[0] + qd[1]) ** 2
    )


def _potential(b: RigidBodyParams, q: np.ndarray) -> float:
    pts = _points(b, q)
    return b.gravity * (
        b.boom_mass * pts["boom_com"][1]
        + b.arm_mass * pts["arm_com"][1]
        + b.payload_mass * pts["tip"][1]
    )


def _random_configs(n: int, seed: int = 7) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [(rng.uniform([-1.0, -2.7], [1.3, -0.5]), rng.uniform(-0.6, 0.6, 2)) for _ in range(n)]


def test_mass_matrix_is_the_hessian_of_kinetic_energy(body: RigidBodyParams) -> None:
    for q, _ in _random_configs(10):
        m = mass_matrix(body, q)
        basis = np.eye(2)
        for i in range(2):
            for j in range(2):
                # polarisation: M_ij = T(e_i + e_j) - T(e_i) - T(e_j)  (T quadratic in qd)
                mij = (
                    _kinetic(body, q, basis[i] + basis[j])
                    - _kinetic(body, q, basis[i])
                    - _kinetic(body, q, basis[j])
                )
                assert m[i, j] == pytest.approx(mij, rel=1e-6, abs=1e-3)
        assert np.all(np.linalg.eigvalsh(m) > 0)


def test_gravity_is_the_gradient_of_potential_energy(body: RigidBodyParams) -> None:
    for q, _ in _random_configs(10):
        grad = [
            (_potential(body, q + EPS * e) - _potential(body, q - EPS * e)) / (2 * EPS)
            for e in np.eye(2)
        ]
        np.testing.assert_allclose(gravity_torque(body, q), grad, rtol=1e-6, atol=1e-3)
        assert potential_energy(body, q) == pytest.approx(_potential(body, q), rel=1e-12)


def test_coriolis_from_euler_lagrange(body: RigidBodyParams) -> None:
    """C qd = Mdot qd - dT/dq, with Mdot and dT/dq by finite differences of T alone."""
    for q, qd in _random_configs(10):
        dt = 1e-6
        m_dot = (mass_matrix(body, q + dt * qd) - mass_matrix(body, q - dt * qd)) / (2 * dt)
        dT_dq = np.array(
            [
                (_kinetic(body, q + 1e-5 * e, qd) - _kinetic(body, q - 1e-5 * e, qd)) / 2e-5
                for e in np.eye(2)
            ]
        )
        expected = m_dot @ qd - dT_dq
        np.testing.assert_allclose(coriolis_matrix(body, q, qd) @ qd, expected, rtol=1e-4, atol=1.0)
        assert kinetic_energy(body, q, qd) == pytest.approx(_kinetic(body, q, qd), rel=1e-8)


def test_mdot_minus_two_c_is_skew_symmetric(body: RigidBodyParams) -> None:
    rng = np.random.default_rng(3)
    for q, qd in _random_configs(20):
        dt = 1e-7
        m_dot = (mass_matrix(body, q + dt * qd) - mass_matrix(body, q - dt * qd)) / (2 * dt)
        n = m_dot - 2 * coriolis_matrix(body, q, qd)
        scale = np.abs(m_dot).max() + 1.0
        np.testing.assert_allclose(n + n.T, 0.0, atol=1e-6 * scale)
        x = rng.normal(size=2)
        assert abs(x @ n @ x) < 1e-6 * scale


def test_free_motion_conserves_energy(body: RigidBodyParams) -> None:
    """With no actuator torque the closed-form solution of eq 1 keeps T + V constant."""

    def rhs(_t: float, s: np.ndarray) -> np.ndarray:
        return np.concatenate([s[2:], joint_acceleration(body, s[:2], s[2:], np.zeros(2))])

    s0 = np.array([0.3, -1.6, 0.2, -0.4])
    sol = solve_ivp(rhs, (0, 3.0), s0, rtol=1e-11, atol=1e-12, dense_output=True)
    energies = [kinetic_energy(body, s[:2], s[2:]) + potential_energy(body, s[:2]) for s in sol.y.T]
    assert np.ptp(energies) < 1e-6 * abs(energies[0]) + 1e-3


def test_batches_broadcast() -> None:
    body = RigidBodyParams.from_machine(load_machine())
    q = np.random.default_rng(0).uniform(-1, 1, (4, 3, 2))
    qd = np.random.default_rng(1).uniform(-1, 1, (4, 3, 2))
    m, c, g = dynamics_terms(body, q, qd)
    assert m.shape == (4, 3, 2, 2) and c.shape == (4, 3, 2, 2) and g.shape == (4, 3, 2)
    tau = np.random.default_rng(2).normal(size=(4, 3, 2)) * 1e5
    qdd = joint_acceleration(body, q, qd, tau)
    expected = np.linalg.solve(m, (tau - np.einsum("...ij,...j->...i", c, qd) - g)[..., None])
    np.testing.assert_allclose(qdd, expected[..., 0], rtol=1e-10)
