"""Behaviour of the emulated machine (issue 2's physics checks), through the public plant API."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from revnm.machine import load_machine
from revnm_hil import hydraulics
from revnm_hil.plant import (
    PlantParams,
    PlantState,
    advance,
    hydraulic_energy,
    initial_state,
    measure,
)
from revnm_hil.rigid_body import gravity_torque, kinetic_energy, potential_energy

Q0 = np.array([0.2, -1.8])  # rad: boom 11.5 deg up, arm folded 103 deg


@pytest.fixture(scope="module")
def params() -> PlantParams:
    return PlantParams.from_machine(load_machine())


def run(params: PlantParams, state: PlantState, commands, record=lambda s: s.q[0].copy()):
    """Advance period by period through ``commands`` ((n, 2) or (n, B, 2)); record each state."""
    out = []
    for u in commands:
        state = advance(params, state, u)
        out.append(record(state))
    return state, np.array(out)


def periods(params: PlantParams, seconds: float) -> int:
    return round(seconds / params.period)


def total_energy(params: PlantParams, s: PlantState) -> np.ndarray:
    return (
        kinetic_energy(params.body, s.q, s.qd)
        + potential_energy(params.body, s.q)
        + hydraulic_energy(params, s)
    )


# --- holding with valves closed ----------------------------------------------------------


def test_closed_valves_hold_and_drift_only_by_leakage(params: PlantParams) -> None:
    """Three minutes with neutral valves: the drift is the internal leakage's (Table 1 C_t)
    and vanishes without it. CAT 336-class reference: under 6 mm in 3 min with 2.5 t."""
    n = periods(params, 180.0)
    state = initial_state(params, Q0)
    y0 = params.kinematics.piston_position(state.q[0])
    end, _ = run(params, state, np.zeros((n, 2)))
    drift = params.kinematics.piston_position(end.q[0]) - y0
    no_leak = params.with_changes(leakage=np.zeros(2))
    end0, _ = run(no_leak, initial_state(no_leak, Q0), np.zeros((n, 2)))
    drift0 = params.kinematics.piston_position(end0.q[0]) - y0
    assert np.all(np.abs(drift0) < 1e-4)  # m: no leakage, no drift
    # with leakage the boom sinks (its cap carries the load), by millimetres
    assert -0.03 < drift[0] < -0.002
    # quasi-static estimate: leakage C_t (P1 - P2) leaves the cap, the chambers' compliance
    # V / beta takes up the difference: ydot = -q (A1/C1 + A2/C2) / (A1^2/C1 + A2^2/C2)
    p = state.p[0, 0]
    y = y0[0]
    c1 = (
        params.cap_area[0] * (y + params.dead_length[0]) + params.hose_volume[0]
    ) / params.bulk_modulus
    c2 = (
        params.rod_area[0] * (params.stroke[0] - y + params.dead_length[0]) + params.hose_volume[0]
    ) / params.bulk_modulus
    a1, a2 = params.cap_area[0], params.rod_area[0]
    rate = -params.leakage[0] * (p[0] - p[1]) * (a1 / c1 + a2 / c2) / (a1**2 / c1 + a2**2 / c2)
    one_second, _ = run(params, state, np.zeros((20, 2)))
    measured = params.kinematics.piston_position(one_second.q[0])[0] - y
    assert measured == pytest.approx(rate * 1.0, rel=0.25)


def test_closed_valves_never_gain_energy(params: PlantParams) -> None:
    """Start out of equilibrium (joint rates, pressure imbalance): with neutral valves the
    stored energy (kinetic + gravity + oil compression) only decreases."""
    rng = np.random.default_rng(5)
    base = initial_state(params, Q0, batch=6)
    p = base.p * rng.uniform(0.9, 1.1, base.p.shape)
    state = base.with_values(qd=rng.uniform(-0.05, 0.05, (6, 2)), p=p)
    e0 = total_energy(params, state)
    energies = [e0]
    for _ in range(periods(params, 20.0)):
        state = advance(params, state, np.zeros((6, 2)))
        energies.append(total_energy(params, state))
    energies = np.array(energies)
    excess = e0 - energies.min(axis=0)
    assert np.all(excess > 0)
    # no period ends with more energy than the one before (beyond 0.1 % of the excess)
    assert np.all(np.diff(energies, axis=0) <= 1e-3 * excess)


# --- the valve's input nonlinearity (eq 10) ----------------------------------------------


def test_commands_inside_the_dead_zone_move_nothing(params: PlantParams) -> None:
    n = periods(params, 5.0)
    state = initial_state(params, Q0)
    _, at_rest = run(params, state, np.zeros((n, 2)))
    d_l, d_r = params.dead_left, params.dead_right
    half = params.hysteresis_width / 2
    # inside [D_l, D_r], and beyond it by less than D_w / 2 (sigma1 < D_w / 2: sigma2 = 0)
    for u in ([d_r[0] - 1e-3, d_r[1] - 1e-3], [d_l[0] + 1e-3, d_l[1] + 1e-3], d_r + 0.9 * half):
        end, moved = run(params, state, np.tile(u, (n, 1)))
        np.testing.assert_array_equal(moved, at_rest)
        assert np.all(end.spool == 0.0)
    # beyond it the boom moves once the open centre has throttled enough to lift the load
    _, moved = run(params, state, np.tile([d_r[0] + 0.25, 0.0], (n, 1)))
    assert moved[-1, 0] - at_rest[-1, 0] > 0.01


def test_reversal_shows_the_hysteresis_width(params: PlantParams) -> None:
    """Sweep the boom command up and back down slowly: the spool's steady position lags by
    D_w / 2 on the way up and on the way down, so the loop is D_w wide in u."""
    up = np.linspace(0.0, 0.6, 61)
    down = np.linspace(0.6, 0.3, 31)
    state = initial_state(params, Q0)
    spool = []
    for u in np.concatenate([up, down]):
        state = advance(params, state, [u, 0.0], steps=200)  # 0.5 s: spool settled
        spool.append(state.spool[0, 0])
    spool = np.array(spool)
    d_r, w = params.dead_right[0], params.hysteresis_width[0]
    np.testing.assert_allclose(spool[40], up[40] - d_r - w / 2, atol=1e-6)  # rising branch
    top = spool[60]
    held = spool[61:][down > 0.6 - w]
    assert len(held) > 1 and np.all(np.abs(held - top) < 1e-6)  # reversal: output holds
    falling = down < 0.6 - w - 0.01
    np.testing.assert_allclose(
        spool[61:][falling], down[falling] - d_r + w / 2, atol=1e-6
    )  # falling branch: D_w above the rising one


def test_valve_nonlinearity_functions() -> None:
    u = np.linspace(-1, 1, 401)
    s1 = hydraulics.dead_zone(u, -0.2, 0.1)
    assert np.all(s1[(u >= -0.2) & (u <= 0.1)] == 0.0)
    np.testing.assert_allclose(s1[u > 0.1], u[u > 0.1] - 0.1)
    np.testing.assert_allclose(s1[u < -0.2], u[u < -0.2] + 0.2)
    q, slope = hydraulics.orifice(2e-6, 0.5, np.array([-50e5, -1.0, 0.0, 1.0, 50e5]), 0.5e5)
    np.testing.assert_allclose(q[[0, 4]], [-1e-6 * np.sqrt(50e5), 1e-6 * np.sqrt(50e5)], rtol=1e-3)
    fd = (hydraulics.orifice(2e-6, 0.5, 1.0 + 1e-3, 0.5e5)[0] - q[3]) / 1e-3
    assert slope[3] == pytest.approx(fd, rel=1e-3)


# --- orifice flow, pump, flow sharing ----------------------------------------------------


def test_steady_velocity_matches_the_orifice_formula(params: PlantParams) -> None:
    """Extend the boom at a constant opening: the velocity solves eq 5-8 at steady state,
    Q1 = k x sqrt(Ps - P1) = A1 v, Q2 = k x sqrt(P2 - P0) = A2 v, P1 A1 - P2 A2 = F + F_f."""
    u = 0.5
    state = initial_state(params, np.array([-0.3, -1.8]))
    state, _ = run(params, state, np.tile([u, 0.0], (periods(params, 3.0), 1)))
    kin = params.kinematics
    q = state.q[0]
    jac = kin.piston_jacobian(q)[0]
    measured = jac * state.qd[0, 0]
    # load on the cylinder: gravity through the moment arm (eq 4) plus the rotary damping
    load = gravity_torque(params.body, q)[0] / jac
    kx = params.valve_coefficient[0] * state.spool[0, 0]
    a1, a2 = params.cap_area[0], params.rod_area[0]
    ps, p0 = state.supply[0], params.tank_pressure
    fv, fc = params.viscous[0], params.coulomb[0]
    damping = params.joint_damping[0] / jac**2

    def balance(v: float) -> float:
        p1 = ps - (a1 * v / kx) ** 2
        p2 = p0 + (a2 * v / kx) ** 2
        return p1 * a1 - p2 * a2 - fv * v - fc * np.tanh(v / 0.005) - damping * v - load

    predicted = brentq(balance, 1e-6, 1.0)
    assert measured == pytest.approx(predicted, rel=0.02)
    assert measured > 0.02  # m/s: a real motion, not a crawl


def test_step_from_rest_shows_the_swashplate_start_phase(params: PlantParams) -> None:
    """From rest the pump sits at standby; a spool step first closes the bypass, and the boom
    moves only as the swashplate strokes up. A pump that responds at once moves at once."""
    commands = np.tile([0.7, 0.0], (periods(params, 1.0), 1))
    record = lambda s: (s.q[0, 0], s.displacement[0])  # noqa: E731
    _, slow = run(params, initial_state(params, Q0), commands, record)
    instant = params.with_changes(
        control_factor=1.0, displacement_rate=1e9, control_band=(0.0, 1.0)
    )
    _, fast = run(instant, initial_state(instant, Q0), commands, record)
    moved_slow = slow[:, 0] - Q0[0]
    moved_fast = fast[:, 0] - Q0[0]
    k = periods(params, 0.15)
    assert np.all(slow[: periods(params, 0.1), 1] < params.min_displacement + 0.01)  # standby
    assert moved_slow[k] < 0.25 * moved_fast[k]  # start phase: hardly any motion
    assert slow[-1, 1] > 0.95  # swashplate at full stroke after a second
    # once stroked, the boom moves at the pump-and-valve speed (within 10 % of the instant pump)
    rate_slow = (moved_slow[-1] - moved_slow[-5]) / (4 * params.period)
    rate_fast = (moved_fast[-1] - moved_fast[-5]) / (4 * params.period)
    assert rate_slow == pytest.approx(rate_fast, rel=0.1)


def test_two_joints_at_full_demand_share_the_pump_flow(params: PlantParams) -> None:
    n = periods(params, 2.0)
    state = initial_state(params, np.array([-0.3, -1.2]), displacement=1.0)
    flows = lambda s: (s.inflow[0].copy(), s.supply[0])  # noqa: E731

    def steady_inflow(u) -> tuple[np.ndarray, float]:
        end = state
        inflow, supply = [], []
        for _ in range(n):
            end = advance(params, end, u)
            f, p = flows(end)
            inflow.append(f)
            supply.append(p)
        return np.mean(inflow[-10:], axis=0), float(np.mean(supply[-10:]))

    both, p_both = steady_inflow([1.0, 1.0])
    boom_alone, _ = steady_inflow([1.0, 0.0])
    arm_alone, _ = steady_inflow([0.0, 1.0])
    assert both.sum() <= params.max_flow * 1.01  # never more than the pump delivers
    assert both.sum() > 0.9 * params.max_flow  # ... and the pump is the limit
    assert both[0] < 0.9 * boom_alone[0] and both[1] < 0.9 * arm_alone[1]
    assert p_both < params.relief_pressure  # pump-limited: supply below the relief


def test_end_stops_hold(params: PlantParams) -> None:
    lo, hi = params.q_min, params.q_max
    state = initial_state(params, Q0)
    for u in ([1.0, 1.0], [-1.0, -1.0]):
        end, qs = run(params, state, np.tile(u, (periods(params, 25.0), 1)))
        assert np.all(qs >= lo) and np.all(qs <= hi)
        y = params.kinematics.piston_position(end.q[0])
        assert np.all(y >= -1e-9) and np.all(y <= params.stroke + 1e-9)
        reached = np.isclose(end.q[0], lo) | np.isclose(end.q[0], hi)
        assert np.all(reached) and np.all(end.qd == 0.0)
        # pressures bounded by the reliefs (port relief + override, main relief + override)
        assert end.p.max() < params.port_relief.max() + 2e6
        assert end.supply[0] < params.relief_pressure + 1.5e6


@settings(max_examples=25, deadline=None)
@given(
    q0=st.tuples(st.floats(-1.0, 1.3), st.floats(-2.7, -0.6)),
    commands=st.lists(
        st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)), min_size=1, max_size=60
    ),
    hold=st.integers(1, 20),
)
def test_no_nan_for_any_command_sequence(q0, commands, hold) -> None:
    params = PlantParams.from_machine(load_machine())
    state = initial_state(params, np.array(q0))
    for u in commands:
        for _ in range(hold):
            state = advance(params, state, u)
        assert np.all(np.isfinite(state.x))
        assert np.all(state.q >= params.q_min) and np.all(state.q <= params.q_max)
        assert np.all(state.p >= params.tank_pressure)


# --- batch, determinism, sensors ---------------------------------------------------------


def test_batch_equals_single_machines(params: PlantParams) -> None:
    rng = np.random.default_rng(11)
    b, n = 70, 40  # above kernel.PARALLEL_BATCH: the threaded path too
    q0 = rng.uniform([-0.5, -2.2], [0.8, -1.0], (b, 2))
    u = rng.uniform(-1, 1, (n, b, 2))
    seeds = np.arange(b, dtype=np.uint64) * 7919
    batch = initial_state(params, q0)
    readings = []
    for k in range(n):
        batch = advance(params, batch, u[k])
        readings.append(measure(params, batch, seeds, k).q)
    for i in (0, 33, b - 1):
        single = initial_state(params, q0[i])
        for k in range(n):
            single = advance(params, single, u[k, i])
            np.testing.assert_array_equal(measure(params, single, seeds[i], k).q[0], readings[k][i])
        np.testing.assert_array_equal(single.x[0], batch.x[i])


def test_sensors_noise_quantisation_and_seed(params: PlantParams) -> None:
    spec = params.sensor_spec
    state = initial_state(params, Q0, batch=4000)
    seeds = np.arange(4000, dtype=np.uint64)
    a = measure(params, state, seeds, 3)
    again = measure(params, state, seeds, 3)
    other = measure(params, state, seeds, 4)
    np.testing.assert_array_equal(a.q, again.q)  # deterministic
    assert not np.array_equal(a.q, other.q)  # a new sample draws new noise
    incl_boom = a.q[:, 0]
    assert np.std(incl_boom) == pytest.approx(
        np.hypot(spec.angle_noise, spec.angle_quantum / np.sqrt(12)), rel=0.1
    )
    assert np.allclose(incl_boom / spec.angle_quantum, np.round(incl_boom / spec.angle_quantum))
    assert np.std(a.pressure[:, 0, 0]) == pytest.approx(spec.pressure_noise, rel=0.1)
    assert (
        abs(np.mean(a.q[:, 0]) - Q0[0]) < 4 * spec.angle_noise / np.sqrt(4000) + spec.angle_quantum
    )
    # the arm angle is the difference of two inclinometers: its noise is sqrt(2) larger
    assert np.std(a.q[:, 1]) == pytest.approx(np.sqrt(2) * np.std(incl_boom), rel=0.1)
