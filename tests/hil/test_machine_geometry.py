"""The default machine's geometry against both circles of the paper (issue 2's design rule).

Simulation circle: x = 6.80 + cos(0.2 pi t), y = -2.12 + sin(0.2 pi t); experiment circle:
x = 6.77 + cos(0.1 pi t), y = 1.39 + sin(0.1 pi t); arm-tip positions relative to the boom
foot, m. Both must lie in the workspace, inside the cylinder strokes (with the soft-limit
margins to spare), and demand well under the pump's flow and the cylinders' force.
"""

from __future__ import annotations

import numpy as np
import pytest

from revnm.kinematics import Kinematics
from revnm.machine import load_machine
from revnm_hil.plant import PlantParams, holding_pressures

CIRCLES = {
    "simulation": (6.80, -2.12, 0.2 * np.pi),
    "experiment": (6.77, 1.39, 0.1 * np.pi),
}


def _circle(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cx, cy, w = CIRCLES[name]
    t = np.linspace(0.0, 2 * np.pi / w, 4001)
    return t, np.stack([cx + np.cos(w * t), cy + np.sin(w * t)], -1), w


@pytest.mark.parametrize("name", CIRCLES)
def test_circle_inside_strokes_with_margin(name: str) -> None:
    kin = Kinematics.from_machine(load_machine())
    _, p, _ = _circle(name)
    q = kin.inverse_kinematics(p)
    y = kin.piston_position(q)
    assert np.all(y >= kin.soft_margin), y.min(axis=0)
    assert np.all(y <= kin.stroke - kin.soft_margin), y.max(axis=0)


@pytest.mark.parametrize("name", CIRCLES)
def test_circle_flow_and_force_demand(name: str) -> None:
    machine = load_machine()
    params = PlantParams.from_machine(machine)
    kin = params.kinematics
    t, p, _ = _circle(name)
    q = kin.inverse_kinematics(p)
    qd = np.gradient(q, t, axis=0)
    yd = kin.piston_jacobian(q) * qd
    flow = np.where(yd > 0, params.cap_area * yd, -params.rod_area * yd)  # supply side
    peak_total = flow.sum(axis=1).max()
    pump = machine.require_plant().pump
    # well under the pump: at least a third of its flow to spare
    assert peak_total < 0.67 * pump.max_flow, peak_total * 60000
    # and each valve passes its joint's peak under 80 % of its rated flow (600 L/min at 35 bar)
    rated = np.array([v.rated_flow for v in machine.require_plant().valves])
    assert np.all(flow.max(axis=0) < 0.8 * rated), flow.max(axis=0) * 60000
    # holding the machine anywhere on the circle needs under 60 % of the relief pressure
    assert holding_pressures(params, q).max() < 0.6 * pump.relief_pressure
