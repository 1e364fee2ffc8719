"""Rate and acceleration estimates (causal Savitzky-Golay) and measurements from states."""

from __future__ import annotations

import math

import numpy as np
import pytest

from revnm.control.estimation import DerivativeEstimator, MeasurementFilter
from revnm.protocol.messages import StateMessage, StatusBits

T = 0.05


def parabola(t: float) -> np.ndarray:
    return np.array([0.1 + 0.3 * t - 0.2 * t * t, -1.4 - 0.05 * t + 0.4 * t * t])


def exact(t: float) -> tuple[np.ndarray, np.ndarray]:
    return np.array([0.3 - 0.4 * t, -0.05 + 0.8 * t]), np.array([-0.4, 0.8])


def test_exact_for_parabolas_on_the_uniform_grid() -> None:
    est = DerivativeEstimator(2, period=T)
    for k in range(12):
        t = 3.0 + k * T
        qd, qdd = est.update(t, parabola(t))
        if k >= 2:  # from 3 samples on, a quadratic fit is exact
            np.testing.assert_allclose(qd, exact(t)[0], atol=1e-9)
            np.testing.assert_allclose(qdd, exact(t)[1], atol=1e-7)


def test_exact_for_parabolas_with_a_lost_sample() -> None:
    est = DerivativeEstimator(2, period=T)
    times = [0.0, 0.05, 0.10, 0.20, 0.25, 0.30, 0.40, 0.45]  # 0.15 and 0.35 were lost
    for t in times:
        qd, qdd = est.update(t, parabola(t))
    np.testing.assert_allclose(qd, exact(times[-1])[0], atol=1e-9)
    np.testing.assert_allclose(qdd, exact(times[-1])[1], atol=1e-7)


def test_first_samples_and_gaps() -> None:
    est = DerivativeEstimator(1, period=T, max_gap=0.3)
    qd, qdd = est.update(0.0, np.array([1.0]))
    assert qd[0] == 0.0 and qdd[0] == 0.0
    qd, qdd = est.update(0.05, np.array([1.01]))
    assert qd[0] == pytest.approx(0.2) and qdd[0] == 0.0  # two samples: a line
    est.update(0.10, np.array([1.02]))
    qd, _ = est.update(5.0, np.array([3.0]))  # a gap: the history restarts
    assert qd[0] == 0.0
    qd, _ = est.update(4.0, np.array([3.0]))  # time went backwards (a new cab epoch)
    assert qd[0] == 0.0


def test_noise_gain_matches_the_documented_values() -> None:
    rng = np.random.default_rng(7)
    sigma, n = 1e-3, 20000
    est = DerivativeEstimator(1, period=T, window=7, degree=2)
    rates, accels = [], []
    for k in range(n):
        qd, qdd = est.update(k * T, np.array([sigma * rng.standard_normal()]))
        if k > 10:
            rates.append(qd[0])
            accels.append(qdd[0])
    assert np.std(rates) == pytest.approx(0.68 * sigma / T, rel=0.05)
    assert np.std(accels) == pytest.approx(0.22 * sigma / T**2, rel=0.05)


def test_sinusoid_at_the_circle_frequency_is_followed_closely() -> None:
    w = 0.2 * math.pi
    est = DerivativeEstimator(1, period=T)
    for k in range(400):
        t = k * T
        qd, qdd = est.update(t, np.array([0.1 * math.sin(w * t)]))
    assert qd[0] == pytest.approx(0.1 * w * math.cos(w * t), abs=5e-4)  # < 1 % of the peak
    # the acceleration is the fit's curvature: it lags by half the window (0.15 s)
    assert qdd[0] == pytest.approx(-0.1 * w * w * math.sin(w * (t - 0.15)), abs=5e-4)


def test_invalid_parameters() -> None:
    with pytest.raises(ValueError):
        DerivativeEstimator(2, window=2, degree=2)
    with pytest.raises(ValueError):
        DerivativeEstimator(2, degree=3)


def test_measurement_from_a_state_message() -> None:
    filt = MeasurementFilter(("boom", "arm"), DerivativeEstimator(2, period=T))
    state = StateMessage(
        epoch=1,
        seq=0,
        t=10.0,
        q={"arm": -1.4, "boom": 0.1},
        u={"boom": 0.2, "arm": -0.1},
        status=StatusBits.OPERATOR_ENABLE,
        p={"boom": (8e6, 1e6)},
        pump=(2.1e7, 0.8),
    )
    m = filt.update_from_state(state)
    np.testing.assert_allclose(m.q, [0.1, -1.4])
    np.testing.assert_allclose(m.u_applied, [0.2, -0.1])
    np.testing.assert_allclose(m.pressures[0], [8e6, 1e6])
    assert np.all(np.isnan(m.pressures[1]))  # no sensors on the arm
    assert m.supply_pressure == 2.1e7 and m.displacement == 0.8
    assert m.t == 10.0 and np.all(m.qd == 0.0)
    bare = StateMessage(
        epoch=1, seq=1, t=10.05, q={"arm": -1.4, "boom": 0.1}, u={"boom": 0, "arm": 0}, status=1
    )
    m = filt.update_from_state(bare)
    assert m.pressures is None and m.supply_pressure is None and m.displacement is None
