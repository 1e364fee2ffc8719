"""Damping (revnm.control.damping): the high-passed pressure feedback and the model observer.

The resonance test runs the textbook valve-cylinder-mass model (Merritt ch. 5, linearised:
Q = Kq u - Kc p_L, (V / 4 beta) dp_L/dt = Q - A v, m dv/dt = A p_L - F) in simulated time
and measures the decay of its oscillation with and without the feedback.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from tests.core.test_control_hybrid import ChainModel

from revnm.config import ConfigError
from revnm.control.controllers import PDController, controller_from_config
from revnm.control.damping import P_REF, ErrorIntegrator, PressureFeedback, ResidualObserver
from revnm.control.estimation import Measurement
from revnm.control.hybrid import HybridController
from revnm.control.trajectory import Reference
from revnm.machine import load_machine

MACHINE = load_machine()
T = MACHINE.sampling_period


def pressures(cap: float, rod: float) -> np.ndarray:
    return np.array([[cap, rod], [cap, rod]], float)


def feedback(gain: float = 0.2, cutoff: float = 0.5, ratio: float = 0.5) -> PressureFeedback:
    return PressureFeedback(np.full(2, gain), np.full(2, cutoff), np.full(2, ratio), period=T)


def test_a_constant_load_is_not_fed_back_and_a_step_decays_with_the_corner() -> None:
    pf = feedback(gain=0.2, cutoff=0.5)
    for _ in range(5):  # a static load of 150 bar: nothing to damp
        assert np.all(pf.update(pressures(1.5e7, 2e6), T) == 0.0)
    step = pf.update(pressures(2.5e7, 2e6), T)  # +100 bar on the cap side
    tau = 1.0 / (2 * math.pi * 0.5)
    np.testing.assert_allclose(step, -0.2 * math.exp(-T / tau))  # opposes the push
    later = [pf.update(pressures(2.5e7, 2e6), T)[0] for _ in range(round(2 * tau / T))]
    assert later[-1] == pytest.approx(step[0] * math.exp(-len(later) * T / tau))  # 0.5 Hz
    assert np.all(np.sign(later) == np.sign(step[0]))  # no sign change


def test_load_pressure_weighs_the_rod_side_by_the_area_ratio() -> None:
    pf = feedback(gain=1.0, cutoff=0.0, ratio=0.6)  # plain: u = -gain p_L / P_REF
    out = pf.update(pressures(1.0e7, 2.0e7), T)
    np.testing.assert_allclose(out, -(1.0e7 - 0.6 * 2.0e7) / P_REF)  # net retracting force: +


def test_missing_pressures_give_nothing_and_restart_without_a_kick() -> None:
    pf = feedback()
    pf.update(pressures(1.0e7, 1.0e7), T)
    assert np.all(pf.update(None, T) == 0.0)
    nan = pressures(1.0e7, 1.0e7)
    nan[1, :] = np.nan
    pf.update(pressures(1.0e7, 1.0e7), T)
    out = pf.update(nan, T)
    assert out[1] == 0.0
    # the arm back at another level: no step across its gap is fed back (the boom's is)
    out = pf.update(pressures(2.0e7, 1.0e7), T)
    assert out[1] == 0.0 and out[0] < 0.0


def test_a_long_gap_restarts_the_filter() -> None:
    pf = feedback()
    pf.update(pressures(1.0e7, 0.0), T)
    assert np.all(pf.update(pressures(3.0e7, 0.0), 10 * T) == 0.0)  # 0.5 s of lost states
    assert np.all(pf.update(pressures(3.0e7, 0.0), T) == 0.0)


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="pressure_gain"):
        feedback(gain=-0.1)
    with pytest.raises(ValueError, match="pressure_cutoff"):
        feedback(cutoff=-1.0)
    with pytest.raises(ValueError, match="disturbance_cutoff"):
        ResidualObserver(np.ones(2), np.zeros(2), period=T)


def _resonance(pf: PressureFeedback | None, seconds: float = 4.0) -> np.ndarray:
    """Piston velocity (m/s) of the linear valve-cylinder-mass model after a command step,
    sampled every period; the feedback acts through a zero-order hold like the cab's."""
    kq, kc = 2.0e-3, 1.0e-12  # m^3/s per unit command; m^3/(s Pa): little natural damping
    # m^2, m^3, Pa, kg (the load referred to the piston: the links lever it up): ~2 Hz
    area, volume, beta, mass = 0.03, 0.02, 1.2e9, 1.4e6
    p, v, u_fb = 0.0, 0.0, 0.0
    sub = 200
    h = T / sub
    out = []
    for _ in range(round(seconds / T)):
        if pf is not None:
            u_fb = float(pf.update(np.array([[p, 0.0], [p, 0.0]]), T)[0])
        u = 0.2 + u_fb
        for _ in range(sub):
            dp = 4.0 * beta / volume * (kq * u - kc * p - area * v)
            dv = area * p / mass
            p += h * dp
            v += h * dv
        out.append(v)
    return np.array(out)


def test_the_feedback_damps_a_valve_cylinder_resonance() -> None:
    free = _resonance(None)
    damped = _resonance(feedback(gain=0.3, cutoff=0.5, ratio=0.0))
    steady = 2.0e-3 * 0.2 / 0.03  # m/s: the flow's velocity, either way
    tail = slice(len(free) // 2, None)
    assert np.ptp(free[tail]) > 0.5 * steady  # the undamped one still rings after 2 s
    assert np.ptp(damped[tail]) < 0.1 * np.ptp(free[tail])
    assert damped[-1] == pytest.approx(steady, rel=0.05)  # the high pass keeps the speed


def test_the_observer_estimates_the_unpredicted_rate_and_forgets_without_residuals() -> None:
    obs = ResidualObserver(np.array([0.5, 0.0]), np.array([1.0, 1.0]), period=T)
    residual = np.array([0.002, 0.002])  # rad per period more than the model predicted
    for _ in range(100):
        w = obs.update(residual, T)
    np.testing.assert_allclose(obs.estimate, residual / T, rtol=1e-3)
    np.testing.assert_allclose(w, [-0.5 * 0.002 / T, 0.0], rtol=1e-3)  # it slows the joint
    for _ in range(100):
        obs.update(np.full(2, np.nan), T)
    assert np.all(np.abs(obs.estimate) < 1e-3 * 0.002 / T)


def test_config_adds_the_damping_component_only_when_asked() -> None:
    plain = controller_from_config({"kind": "pd"}, MACHINE)
    assert isinstance(plain, PDController) and plain.damping is None
    assert "damping" not in plain.component_names
    off = controller_from_config({"kind": "pd", "pressure_gain": 0.0}, MACHINE)
    assert off.damping is None and off.component_names == plain.component_names
    damped = controller_from_config(
        {"kind": "pd_compensated", "pressure_gain": {"arm": 0.3}, "pressure_cutoff": 1.0},
        MACHINE,
    )
    assert damped.component_names[-1] == "damping"
    np.testing.assert_allclose(damped.damping.gain, [0.0, 0.3])
    ratio = [j.cylinder.rod_area / j.cylinder.cap_area for j in MACHINE.joints]
    np.testing.assert_allclose(damped.damping.area_ratio, ratio)
    with pytest.raises(ConfigError, match="pressure_gain"):
        controller_from_config({"kind": "pd", "pressure_gain": -1.0}, MACHINE)
    with pytest.raises(ConfigError, match="disturbance_gain"):  # the observer is the hybrid's
        controller_from_config({"kind": "pd", "disturbance_gain": 1.0}, MACHINE)


def _measure(t: float, q: np.ndarray, p: np.ndarray | None) -> Measurement:
    zero = np.zeros(2)
    return Measurement(t=t, q=q, qd=zero, qdd=zero, u_applied=zero, pressures=p)


def test_components_add_up_to_the_command_with_both_options() -> None:
    c = controller_from_config(
        {"kind": "hybrid", "kp": 5.0, "pressure_gain": 0.5, "disturbance_gain": 0.4},
        MACHINE,
        model=ChainModel(form="discrete"),
    )
    assert isinstance(c, HybridController)
    assert {"damping", "disturbance"} <= set(c.component_names)
    q = np.array([0.3, -1.5])
    for k in range(30):  # the boom creeps, the cap pressure rises: both options act
        q = q + np.array([0.002, 0.0])
        out = c.update(Reference.at_rest(q), _measure(k * T, q, pressures(1e7 + 2e5 * k, 5e6)), T)
    parts = out.components
    assert set(parts) == set(c.component_names)
    np.testing.assert_allclose(sum(parts.values()), out.u, atol=1e-12)
    assert np.all(parts["damping"] < 0.0)  # the rising cap pressure is opposed
    # the fake model predicts x2 rad per period (its identity scaling): the creeping boom
    # lags its prediction, and the observer pushes it on (joint space: through the direction)
    residual = out.observations["model_residual"][0]
    assert residual < 0.0 and parts["disturbance"][0] * c.direction[0] > 0.0
    assert abs(parts["disturbance"][1]) < 1e-9  # the arm stands as predicted
    c.reset()
    assert not np.any(c.observer.estimate)


def test_the_integral_removes_a_standing_error_and_does_not_wind_up() -> None:
    integ = ErrorIntegrator(np.array([4.0, 4.0]), np.array([0.2, 0.2]), period=T)
    err = np.array([0.01, -0.01])  # rad, a standing error under a constant load
    for _ in range(20):  # 1 s: ki * e * t
        w = integ.update(err, T)
    np.testing.assert_allclose(w, [0.04, -0.04])
    for _ in range(20):
        assert np.array_equal(integ.update(err, T, hold=True), w)  # the start logic holds it
    assert np.array_equal(integ.update(err, 10 * T), w)  # a gap of lost states: not integrated
    for _ in range(400):  # 20 s more: clamped at its share of the command
        w = integ.update(err, T)
    np.testing.assert_allclose(w, [0.2, -0.2])
    w = integ.update(-err, T)  # the error reverses: it unwinds at once, from the clamp
    np.testing.assert_allclose(w, [0.2 - 4.0 * 0.01 * T, -0.2 + 4.0 * 0.01 * T])


def test_the_integral_in_the_loop_closes_a_pd_offset_under_a_constant_disturbance() -> None:
    def run(section: dict) -> float:
        c = controller_from_config(section, MACHINE)
        q = np.array([0.3, -1.5])
        target = Reference.at_rest(q + np.array([0.0, 0.0]))
        for k in range(400):  # 20 s: a joint whose rate is 0.5 (u - 0.02) rad/s per unit u
            out = c.update(target, _measure(k * T, q, None), T)
            q = q + T * 0.5 * (np.clip(out.u, -1, 1) * c.direction - 0.02)
        return float(np.max(np.abs(q - target.q)))

    pd = {"kind": "pd", "kp": 5.0, "kd": 0.0}
    assert run(pd) == pytest.approx(0.02 / 5.0, rel=0.05)  # the PD's standing error: 4 mrad
    assert run(dict(pd, ki=2.0)) < 1e-4
