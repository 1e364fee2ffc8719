"""The supply-deficit feedforward (revnm.control.supply).

The loop test runs a toy open-centre joint in simulated time: the pump's standby flow leaves
through a centre bypass the spool throttles as it opens, the supply pressure is what that
throttling builds, and the joint moves only while the supply is above its inlet chamber's
pressure (the load). On a slow raise the PD alone must hold an error of breakaway / kp to keep
the spool where the bypass builds the load's pressure; the feedforward, which sees the supply
below the load, holds the spool there itself.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from tests.core.test_control_damping import pressures

from revnm.config import ConfigError
from revnm.control.controllers import PDController, controller_from_config, joint_directions
from revnm.control.damping import P_REF
from revnm.control.estimation import Measurement
from revnm.control.supply import SupplyAssist
from revnm.control.trajectory import Reference
from revnm.kinematics import Kinematics
from revnm.machine import load_machine

MACHINE = load_machine()
T = MACHINE.sampling_period
DIRECTION = joint_directions(Kinematics.from_machine(MACHINE))


def assist(gain: float = 0.5, margin: float = 1.0e6, limit: float = 0.3) -> SupplyAssist:
    return SupplyAssist(
        np.full(2, gain), np.full(2, margin), np.full(2, limit), np.array([1.0, -1.0]), speed=0.005
    )


def test_the_term_opens_the_valve_by_the_deficit_under_the_inlet_chamber() -> None:
    sa = assist(gain=0.3, margin=1.0e6)
    # boom (direction +1) raised: valve +, its inlet the cap (90 bar); arm (direction -1)
    # raised too: valve -, its inlet the rod (40 bar); supply 30 bar
    out = sa.update([0.02, 0.02], pressures(9.0e6, 4.0e6), 3.0e6)
    assert out[0] == pytest.approx(0.3 * (9.0e6 + 1.0e6 - 3.0e6) / P_REF)
    assert out[1] == pytest.approx(-0.3 * (4.0e6 + 1.0e6 - 3.0e6) / P_REF)
    # lowered instead: the boom's inlet is its rod (40 bar), the arm's its cap (90 bar)
    out = sa.update([-0.02, -0.02], pressures(9.0e6, 4.0e6), 3.0e6)
    assert out[0] == pytest.approx(-0.3 * (4.0e6 + 1.0e6 - 3.0e6) / P_REF)
    assert out[1] == pytest.approx(0.3 * (9.0e6 + 1.0e6 - 3.0e6) / P_REF)


def test_enough_supply_a_standing_reference_or_missing_pressures_give_nothing() -> None:
    sa = assist()
    assert sa.update([0.02, -0.02], pressures(9.0e6, 4.0e6), 2.0e7) == [0.0, 0.0]  # 200 bar
    assert sa.update([0.004, -0.004], pressures(9.0e6, 4.0e6), 3.0e6) == [0.0, 0.0]  # standing
    assert sa.update([0.02, 0.02], None, 3.0e6) == [0.0, 0.0]
    assert sa.update([0.02, 0.02], pressures(9.0e6, 4.0e6), None) == [0.0, 0.0]
    assert sa.update([0.02, 0.02], pressures(9.0e6, 4.0e6), math.nan) == [0.0, 0.0]
    p = pressures(9.0e6, 4.0e6)
    p[1] = np.nan  # the arm's transducers dropped out: the arm gets nothing, the boom its term
    out = sa.update([0.02, 0.02], p, 3.0e6)
    assert out[0] > 0.0 and out[1] == 0.0


def test_the_term_is_bounded() -> None:
    sa = assist(gain=2.0, limit=0.25)
    out = sa.update([0.05, -0.05], pressures(3.0e7, 3.0e7), 2.5e6)  # 275 bar short
    assert out == pytest.approx([0.25, 0.25])


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="supply_gain"):
        assist(gain=-0.1)
    with pytest.raises(ValueError, match="supply_limit"):
        assist(limit=0.0)
    with pytest.raises(ValueError, match="supply_margin"):
        assist(margin=math.inf)


def test_config_adds_the_supply_component_only_when_asked() -> None:
    plain = controller_from_config({"kind": "pd"}, MACHINE)
    assert isinstance(plain, PDController) and plain.supply is None
    assert "supply" not in plain.component_names
    off = controller_from_config({"kind": "pd", "supply_gain": 0.0}, MACHINE)
    assert off.supply is None and off.component_names == plain.component_names
    on = controller_from_config(
        {"kind": "pd_compensated", "supply_gain": {"boom": 0.4}, "supply_margin": 5.0e5},
        MACHINE,
    )
    assert on.component_names[-1] == "supply"
    np.testing.assert_allclose(on.supply.gain, [0.4, 0.0])
    np.testing.assert_allclose(on.supply.margin, [5.0e5, 5.0e5])
    np.testing.assert_array_equal(on.supply.direction, DIRECTION)
    with pytest.raises(ConfigError, match="supply_gain"):
        controller_from_config({"kind": "pd", "supply_gain": -1.0}, MACHINE)
    with pytest.raises(ConfigError, match="supply_limit"):
        controller_from_config({"kind": "pd", "supply_gain": 1.0, "supply_limit": 2.0}, MACHINE)


def _raising(q: np.ndarray, rate: float) -> Reference:
    ref = Reference.at_rest(q)
    ref.qd[0] = rate
    return ref


def test_components_add_up_to_the_command() -> None:
    c = controller_from_config(
        {"kind": "pd_compensated", "kp": 5.0, "supply_gain": 0.3, "pressure_gain": 0.2}, MACHINE
    )
    q = np.array([0.3, -1.5])
    zero = np.zeros(2)
    m = Measurement(
        t=0.0,
        q=q,
        qd=zero,
        qdd=zero,
        u_applied=zero,
        pressures=pressures(9.0e6, 4.0e6),
        supply_pressure=3.0e6,
    )
    out = c.update(_raising(q + np.array([0.01, 0.0]), 0.02), m, T)
    parts = out.components
    assert set(parts) == set(c.component_names)
    np.testing.assert_allclose(sum(parts.values()), out.u, atol=1e-12)
    # the boom is raised (q up: valve side DIRECTION[0]) with 70 bar too little supply
    assert parts["supply"][0] == pytest.approx(DIRECTION[0] * 0.3 * 7.0e6 / P_REF)
    assert parts["supply"][1] == 0.0  # the arm stands


class OpenCentreJoint:
    """One joint on an open-centre valve in simulated time (SI units).

    The standby flow Q_s leaves through the bypass, open 1 - |u| / closed_at, so the supply
    builds p_s = (Q_s / (k_b b))^2 (capped at the relief); the joint moves at
    q' = K u sqrt(p_s - p_load) only while p_s > p_load."""

    def __init__(self) -> None:
        self.q = 0.0
        self.standby = 1.0e-3  # m^3/s
        self.k_bypass = self.standby / math.sqrt(2.5e6)  # 25 bar through the open bypass
        self.closed_at = 0.4
        self.load = 9.0e6  # Pa, the cap pressure the load holds
        self.gain = 0.3 / math.sqrt(1.0e7)  # rad/s per unit u per sqrt(Pa)

    def supply(self, u: float) -> float:
        opening = max(1.0 - abs(u) / self.closed_at, 1e-3)
        return min((self.standby / (self.k_bypass * opening)) ** 2, 2.0e7)

    def step(self, u: float, dt: float) -> float:
        p_s = self.supply(u)
        if u > 0.0 and p_s > self.load:
            self.q += self.gain * u * math.sqrt(p_s - self.load) * dt
        return p_s


def test_in_the_loop_a_slow_raise_follows_with_half_the_pd_s_standing_error() -> None:
    def run(section: dict) -> tuple[float, float]:
        c = controller_from_config(section, MACHINE)
        joint = OpenCentreJoint()
        supply = joint.supply(0.0)
        errors = []
        for k in range(200):  # 10 s of a 0.01 rad/s raise of the boom, the arm standing
            q_ref = 0.01 * k * T
            q = np.array([joint.q, -1.5])
            ref = _raising(np.array([q_ref, -1.5]), 0.01)
            zero = np.zeros(2)
            m = Measurement(
                t=k * T,
                q=q,
                qd=zero,
                qdd=zero,
                u_applied=zero,
                pressures=pressures(joint.load, 1.0e6),
                supply_pressure=supply,
            )
            u = float(c.update(ref, m, T).u[0]) * DIRECTION[0]  # the valve's sign raises q
            for _ in range(10):
                supply = joint.step(u, T / 10)
            errors.append(q_ref - joint.q)
        e = np.array(errors)
        return float(np.max(np.abs(e))), float(np.sqrt(np.mean(e**2)))

    base = {"kind": "pd", "kp": 10.0, "kd": 0.0}
    peak_pd, rms_pd = run(base)
    peak, rms = run({**base, "supply_gain": 0.5})
    # the PD alone waits for 0.019 rad of error: kp e at the load's breakaway (u = 0.19, where
    # the bypass builds the 90 bar the load holds)
    assert peak_pd > 0.015
    # with the feedforward the spool stands where the supply holds the load (less the margin
    # the term leaves to the PD): the error is about half (0.010 / 0.0095 against 0.019 /
    # 0.0175 rad, peak / RMS)
    assert peak < 0.6 * peak_pd and rms < 0.6 * rms_pd
