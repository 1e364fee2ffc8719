"""Closed loop in-process with the emulated excavator (revnm_hil.plant): ControlLoop at 20 Hz
on the measured sensor values (noise, quantisation, lag), the plant advanced one period per
command. Arm-tip RMSE after eq 33, with the squared norm (the paper's typesetting drops the
square) and the path error as the distance to the circle:

    trajectory = sqrt(mean |p_t - p_ref(t)|^2),  path = sqrt(mean (|p_t - c| - r)^2)

over the full-speed part of the circle (after the ramp-in), with p_t the true arm tip and
p_ref the reference the controller tracked. The numbers are printed (pytest -s shows them).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from revnm.control import (
    EXPERIMENT_CIRCLE,
    PAPER_GAINS,
    SIMULATION_CIRCLE,
    Controller,
    ControlLoop,
    DeadZoneCompensatedPD,
    DeadZoneParams,
    PDController,
    Ramped,
    Ready,
    StartPhase,
    State,
    experiment_circle,
    gains_from_paper,
    joint_directions,
    simulation_circle,
)
from revnm.control.controllers import DEFAULT_GAINS
from revnm.machine import load_machine
from revnm.protocol import LinkLost, LinkResumed, Mode, StatusBits, StreamStarted
from revnm_hil.plant import PlantParams, advance, initial_state, measure

MACHINE = load_machine()
PLANT = PlantParams.from_machine(MACHINE)
KIN = PLANT.kinematics
DIRECTION = joint_directions(KIN)
T = MACHINE.sampling_period
RAMP = 2.0
TUNED_SCALE = np.array([1.0, 0.5])  # boom, arm: see DeadZoneCompensatedPD


def pd() -> Controller:
    return PDController(DEFAULT_GAINS, DIRECTION)


def compensated(scale=TUNED_SCALE) -> Controller:
    return DeadZoneCompensatedPD(
        DEFAULT_GAINS, DIRECTION, DeadZoneParams.from_machine(MACHINE), scale=scale
    )


@dataclass
class Run:
    t: np.ndarray
    tau: np.ndarray
    p: np.ndarray  # true arm tip, m
    p_ref: np.ndarray
    q_ref: np.ndarray
    u: np.ndarray
    phases: list
    states: list
    loop: ControlLoop


def run_loop(
    controller: Controller,
    task,
    *,
    seconds: float,
    q0: np.ndarray | None = None,
    seed: int = 1,
    silence: tuple[float, float] | None = None,
) -> Run:
    loop = ControlLoop(MACHINE, task, controller)
    loop.handle(Ready())
    loop.handle(StreamStarted(1, None))
    state = initial_state(PLANT, task.start_q if q0 is None else q0)
    u_applied = np.zeros(2)
    rows: dict[str, list] = {k: [] for k in ("t", "tau", "p", "p_ref", "q_ref", "u")}
    phases, states, armed_streak, lost = [], [], 0, False
    for k in range(round(seconds / T)):
        t = k * T
        if silence and silence[0] <= t < silence[1]:  # states lost: the cab holds by itself
            if not lost and t >= silence[0] + 0.25:  # the controller watchdog trips
                loop.handle(LinkLost(None, silence[0]))  # type: ignore[arg-type]
                lost, armed_streak = True, 0
            u_applied = np.zeros(2) if t >= silence[0] + 0.25 else u_applied
            state = advance(PLANT, state, u_applied)
            continue
        if lost:
            loop.handle(LinkResumed(silence[1] - silence[0]))
            lost = False
        r = measure(PLANT, state, seed, k)
        m = loop.measure(
            t,
            r.q[0],
            u_applied,
            r.pressure[0],
            float(r.supply_pressure[0]),
            float(r.displacement[0]),
        )
        armed_streak += 1
        tick = loop.on_measurement(m, StatusBits.OPERATOR_ENABLE, armed=armed_streak >= 20)
        u = (
            np.array([tick.u[j] for j in MACHINE.joint_names])
            if tick.mode is Mode.DRIVE
            else 0 * u_applied
        )
        states.append(tick.state)
        if tick.reference is not None:
            rows["t"].append(t)
            rows["tau"].append(tick.tau)
            rows["p"].append(KIN.tip_position(state.q[0]))
            rows["p_ref"].append(tick.reference.p)
            rows["q_ref"].append(tick.reference.q)
            rows["u"].append(u)
            phases.append(tick.start.phase)
        state = advance(PLANT, state, u)
        u_applied = u
        if tick.state is State.DONE:
            break
    return Run(**{k: np.array(v) for k, v in rows.items()}, phases=phases, states=states, loop=loop)


def rmse(run: Run, circle: dict, since_tau: float) -> tuple[float, float]:
    sel = run.tau >= since_tau
    p, p_ref = run.p[sel], run.p_ref[sel]
    trajectory = math.sqrt(np.mean(np.sum((p - p_ref) ** 2, axis=1)))
    distance = np.linalg.norm(p - np.asarray(circle["center"]), axis=1) - circle["radius"]
    return trajectory, math.sqrt(np.mean(distance**2))


def circle_run(make: Callable, circle: dict, controller: Controller, laps: float = 1.0):
    task = Ramped(make(KIN, laps=laps), RAMP, RAMP)
    run = run_loop(controller, task, seconds=task.duration + 5.0)  # + arming, start, ramp
    assert run.states[-1] is State.DONE
    return rmse(run, circle, RAMP), run


def test_compensation_beats_plain_pd_on_the_simulation_circle() -> None:
    results = {}
    for name, ctrl in [
        ("PD (manufacturer baseline)", pd()),
        ("PD + dead-zone compensation", compensated()),
        ("PD + full Table 1 compensation", compensated(1.0)),
    ]:
        (traj, path), _ = circle_run(simulation_circle, SIMULATION_CIRCLE, ctrl)
        results[name] = (traj, path)
    g = gains_from_paper(PAPER_GAINS["simulation"]["kp"], PAPER_GAINS["simulation"]["kd"])
    paper = DeadZoneCompensatedPD(g, DIRECTION, DeadZoneParams.from_machine(MACHINE))
    results["paper's sim gains + full compensation"] = circle_run(
        simulation_circle, SIMULATION_CIRCLE, paper
    )[0]
    print("\nsimulation circle, 1 lap, arm-tip RMSE (trajectory, path):")
    for name, (traj, path) in results.items():
        print(f"  {name:40s} {traj * 100:5.1f} cm  {path * 100:5.1f} cm")
    pd_traj, pd_path = results["PD (manufacturer baseline)"]
    traj, path = results["PD + dead-zone compensation"]
    assert traj < pd_traj and path < pd_path
    assert traj < 0.3 and path < 0.3


def test_compensated_pd_tracks_the_experiment_circle() -> None:
    (traj, path), _ = circle_run(experiment_circle, EXPERIMENT_CIRCLE, compensated())
    (pd_traj, pd_path), _ = circle_run(experiment_circle, EXPERIMENT_CIRCLE, pd())
    print(
        f"\nexperiment circle, 1 lap: PD {pd_traj * 100:.1f} / {pd_path * 100:.1f} cm, "
        f"compensated {traj * 100:.1f} / {path * 100:.1f} cm (trajectory / path)"
    )
    assert traj < pd_traj and traj < 0.3 and path < 0.3


def test_from_a_parked_machine_approach_start_phase_and_circle_without_a_jump() -> None:
    parked = np.array([-0.2, -2.2])  # boom down, arm folded in: far from the circle
    task = Ramped(simulation_circle(KIN, laps=1), RAMP, RAMP)
    run = run_loop(compensated(), task, seconds=60.0, q0=parked)
    assert run.states[-1] is State.DONE
    assert StartPhase.STARTING in run.phases  # the pump had to stroke up from standby
    assert run.phases[-1] is StartPhase.FOLLOWING
    # the reference never jumps: no faster than the approach limit or the circle allow
    step = np.max(np.abs(np.diff(run.q_ref, axis=0)), axis=0)
    assert np.all(step <= 0.25 * T), step
    assert np.max(np.abs(np.diff(run.u, axis=0))) <= MACHINE.command.max_rate * T + 1e-9
    plan = run.loop.plan
    approach_end = plan.segments[0].duration
    traj, path = rmse(run, SIMULATION_CIRCLE, approach_end + RAMP)
    print(
        f"\nfrom parked: approach {approach_end:.1f} s, then {traj * 100:.1f} / {path * 100:.1f} cm"
    )
    assert traj < 0.3 and path < 0.3


def test_link_loss_mid_circle_holds_and_resumes_without_catching_up() -> None:
    task = Ramped(simulation_circle(KIN, laps=1), RAMP, RAMP)
    calm = run_loop(compensated(), task, seconds=25.0)
    run = run_loop(compensated(), task, seconds=25.0, silence=(6.0, 7.5))
    assert calm.states[-1] is State.DONE and run.states[-1] is State.DONE
    k_before = np.searchsorted(run.t, 6.0) - 1  # the last drive before the states stopped
    k_after = np.searchsorted(run.t, 7.5 + 20 * T)  # the first after re-arming (20 states)
    assert run.t[k_after - 1] < 7.5 + 20 * T <= run.t[k_after]
    # the reference resumes where it stood (the machine stopped near it: it only has to
    # make up the tracking error), not where it would have moved meanwhile (~1.6 m on)
    stood = run.p_ref[k_before]
    assert np.linalg.norm(run.p_ref[k_after] - stood) < 0.1
    assert np.linalg.norm(run.p[k_after] - stood) < 0.15
    wall = calm.p_ref[np.searchsorted(calm.t, run.t[k_after])]
    assert np.linalg.norm(wall - stood) > 1.0
    # so the task ends later by the whole interruption (the hold and the re-arming)
    assert run.t[-1] - calm.t[-1] >= 1.5 + 20 * T - T
    # the first drive after the hold is one slew step from neutral at most
    assert np.all(np.abs(run.u[k_after]) <= MACHINE.command.max_rate * T + 1e-12)
    assert np.max(np.abs(np.diff(run.u[k_after:], axis=0))) <= MACHINE.command.max_rate * T + 1e-9
