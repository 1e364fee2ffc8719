"""Swashplate start: commanded but not moving, the clock held back, the timeout fault."""

from __future__ import annotations

import numpy as np
import pytest

from revnm.control.clock import TrajectoryClock
from revnm.control.controllers import (
    DEFAULT_GAINS,
    DeadZoneCompensatedPD,
    DeadZoneParams,
    joint_directions,
)
from revnm.control.estimation import DerivativeEstimator, Measurement
from revnm.control.limits import CommandLimiter
from revnm.control.start_logic import StartConfig, StartLogic, StartPhase
from revnm.control.trajectory import ApproachLimits, plan_approach
from revnm.kinematics import Kinematics
from revnm.machine import load_machine

MACHINE = load_machine()
KIN = Kinematics.from_machine(MACHINE)
DIRECTION = joint_directions(KIN)
DEAD_ZONE = np.array([[-0.2, 0.1], [-0.1, 0.2]])
T = 0.05


def logic(**kw) -> StartLogic:
    return StartLogic(DEAD_ZONE, DIRECTION, StartConfig(**kw))


def test_inside_the_dead_zone_is_at_rest() -> None:
    s = logic()
    for k in range(20):
        status = s.update(k * T, np.array([0.12, -0.12]), np.zeros(2))
        assert status.phase is StartPhase.AT_REST and status.clock_cap == 1.0
        assert not status.hold_integrators


def test_commanded_not_moving_then_moving() -> None:
    s = logic(creep_rate=0.2)
    u = np.array([0.4, 0.0])  # boom beyond D_r + margin
    status = s.update(0.0, u, np.zeros(2))
    assert status.phase is StartPhase.STARTING and status.clock_cap == 0.2
    assert status.hold_integrators and status.waiting.tolist() == [True, False]
    status = s.update(0.3, u, np.array([0.005, 0.0]))  # below the rate threshold
    assert status.phase is StartPhase.STARTING and status.time_in_phase == pytest.approx(0.3)
    status = s.update(0.35, u, np.array([0.02, 0.0]))
    assert status.phase is StartPhase.FOLLOWING and status.clock_cap == 1.0


def test_moving_means_moving_as_commanded() -> None:
    s = logic()
    # the arm: u > 0 extends its cylinder, which lowers q_arm; a rising arm is sagging back
    status = s.update(0.0, np.array([0.0, 0.5]), np.array([0.0, 0.05]))
    assert status.phase is StartPhase.STARTING
    status = s.update(0.05, np.array([0.0, 0.5]), np.array([0.0, -0.05]))
    assert status.phase is StartPhase.FOLLOWING


def test_every_commanded_joint_must_move() -> None:
    s = logic()
    u = np.array([0.4, -0.4])
    s.update(0.0, u, np.zeros(2))
    status = s.update(0.05, u, np.array([0.05, 0.0]))  # the boom moves, the arm does not yet
    assert status.phase is StartPhase.STARTING and status.waiting.tolist() == [False, True]
    status = s.update(0.10, u, np.array([0.05, 0.05]))
    assert status.phase is StartPhase.FOLLOWING


def test_timeout_is_a_latched_fault() -> None:
    s = logic(timeout=1.0)
    u = np.array([0.5, 0.0])
    timed_out = []
    for k in range(40):
        status = s.update(k * T, u, np.zeros(2))
        timed_out.append(status.timed_out)
    assert status.phase is StartPhase.FAULT and status.clock_cap == 0.0
    assert sum(timed_out) == 1 and timed_out.index(True) == 21  # first tick past 1 s
    assert s.update(5.0, u, np.array([0.1, 0.0])).phase is StartPhase.FAULT
    s.reset()
    assert s.phase is StartPhase.AT_REST


def test_withdrawn_command_and_rest_time() -> None:
    s = logic(rest_time=0.5)
    s.update(0.0, np.array([0.4, 0.0]), np.zeros(2))
    assert s.update(0.05, np.zeros(2), np.zeros(2)).phase is StartPhase.AT_REST
    s.update(0.1, np.array([0.4, 0.0]), np.array([0.05, 0.0]))
    assert s.phase is StartPhase.FOLLOWING
    # reversals and short pauses keep FOLLOWING; only a rest of 0.5 s goes back to AT_REST
    for k in range(9):
        assert s.update(0.15 + k * T, np.zeros(2), np.zeros(2)).phase is StartPhase.FOLLOWING
    assert s.update(0.15 + 10 * T, np.zeros(2), np.zeros(2)).phase is StartPhase.AT_REST


def simulate(start_logic: bool, delay: float = 1.0) -> dict[str, np.ndarray]:
    """A machine whose joints move only ``delay`` s after their valve opens (the pump
    stroking up), then at 0.3 rad/s per unit of opening beyond the dead zone. The reference
    is an approach from rest; the controller is the compensated PD behind the limiter."""
    q = np.array([0.1, -1.45])
    fast = ApproachLimits(np.full(2, 0.2), np.full(2, 0.4))
    plan = plan_approach(KIN, q, q + np.array([0.15, -0.2]), fast)
    clock = TrajectoryClock(ramp_time=1.0)
    ctrl = DeadZoneCompensatedPD(DEFAULT_GAINS, DIRECTION, DeadZoneParams.from_machine(MACHINE))
    lim = CommandLimiter.from_machine(MACHINE)
    est = DerivativeEstimator(2, period=T)
    s = logic()
    u, open_since = np.zeros(2), np.full(2, np.inf)
    rows = {k: [] for k in ("t", "tau", "phase", "q_ref", "u", "q", "cap")}
    for k in range(300):
        t = k * T
        qd_hat, qdd_hat = est.update(t, q)
        status = s.update(t, u, qd_hat, plan.sample(clock.tau).q - q)
        cap = status.clock_cap if start_logic else 1.0
        tau = clock.update(t, cap)
        ref = plan.sample(tau).time_scaled(clock.rate, clock.rate_dot)
        out = ctrl.update(ref, Measurement(t, q.copy(), qd_hat, qdd_hat, u), T)
        u = lim.apply(out.u, q, T).u
        beyond = (u > DEAD_ZONE[:, 1]) | (u < DEAD_ZONE[:, 0])
        open_since = np.where(beyond, np.minimum(open_since, t), np.inf)
        opening = np.maximum(u - DEAD_ZONE[:, 1], 0) + np.minimum(u - DEAD_ZONE[:, 0], 0)
        flowing = t - open_since >= delay
        q = q + np.where(flowing, DIRECTION * 0.3 * opening * T, 0.0)
        values = (t, tau, status.phase, ref.q, u, q, status.clock_cap)
        for key, value in zip(rows, values, strict=True):
            rows[key].append(value)
    return {k: np.array(v) for k, v in rows.items()}


def test_simulated_start_phase_holds_the_reference_back_and_follows_without_a_jump() -> None:
    run = simulate(start_logic=True)
    phases = list(dict.fromkeys(run["phase"]))
    assert phases[:3] == [StartPhase.AT_REST, StartPhase.STARTING, StartPhase.FOLLOWING]
    starting = run["phase"] == StartPhase.STARTING
    t_start = run["t"][starting]
    # about the pump's delay, less the part of it that ran before the command passed the
    # dead zone by the margin, plus the rate estimate's reaction
    assert 0.5 <= t_start[-1] - t_start[0] <= 1.0 + 0.2
    # while starting the reference leads the machine by max_lead at most, then stands still
    lead = np.abs(run["q_ref"] - run["q"])[starting]
    assert np.max(lead) <= 0.02 + 0.2 * T
    assert np.any(run["cap"][starting] == 0.0)
    dtau = np.diff(run["tau"])[starting[1:] & (run["cap"][:-1] == 0.0)]
    assert np.all(dtau == 0.0)
    # no jump: the reference and the command change smoothly through the whole start
    # (never faster than the approach's own 0.2 rad/s)
    assert np.max(np.abs(np.diff(run["q_ref"], axis=0))) <= 0.2 * T + 1e-9
    assert np.max(np.abs(np.diff(run["u"], axis=0))) <= 0.4 + 1e-12
    # and the error at breakaway stays small; without the start logic it winds up
    held = simulate(start_logic=True)
    free = simulate(start_logic=False)
    k = int(np.argmax(held["phase"] == StartPhase.FOLLOWING))
    err_held = np.max(np.abs(held["q_ref"][: k + 5] - held["q"][: k + 5]))
    err_free = np.max(np.abs(free["q_ref"][: k + 5] - free["q"][: k + 5]))
    assert err_held < 0.5 * err_free
    # the approach is finished either way, the held one later by about the start phase
    np.testing.assert_allclose(held["q"][-1], [0.25, -1.65], atol=0.01)
