"""ControlLoop: the control layer per accepted state, with a fake clock and a fake machine.

The machine here is kinematic (joint rate proportional to the valve opening beyond the dead
zone), so the tests are about the loop's rules: arming, hold and resume, faults, the task's
end, re-planning, configuration; tracking itself is in test_control_closed_loop.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from revnm.config import ConfigError
from revnm.control import (
    ControlLoop,
    ControlOutput,
    DeadZoneCompensatedPD,
    LineTask,
    Ready,
    Reset,
    Sequence,
    State,
    SupervisorError,
    TickOverrun,
    controller_from_config,
)
from revnm.control.clock import PauseReason
from revnm.control.learning import LearnedFeedforward
from revnm.kinematics import Kinematics
from revnm.machine import load_machine
from revnm.protocol import (
    LinkLost,
    LinkResumed,
    Mode,
    StateAccepted,
    StateMessage,
    StatusBits,
    StreamStarted,
)

MACHINE = load_machine()
KIN = Kinematics.from_machine(MACHINE)
T = MACHINE.sampling_period
ENABLE = StatusBits.OPERATOR_ENABLE
START = np.array([0.1, -1.45])
DEAD = np.array([[-0.2, 0.1], [-0.1, 0.2]])


def line_task() -> LineTask:
    p0 = KIN.tip_position(START)
    return LineTask(KIN, tuple(p0), (p0[0] - 0.5, p0[1] + 0.3), 4.0)


class Bench:
    """A fake cab and machine around one ControlLoop (t advances 50 ms per tick)."""

    def __init__(self, loop: ControlLoop | None = None, *, moves: bool = True) -> None:
        self.loop = loop or ControlLoop(
            MACHINE, line_task(), controller_from_config({"kind": "pd_compensated"}, MACHINE)
        )
        self.loop.handle(Ready())
        self.loop.handle(StreamStarted(1, None))
        self.t, self.q, self.u = 0.0, START.copy(), np.zeros(2)
        self.streak, self.moves = 0, moves
        self.direction = np.array([1.0, -1.0])

    def tick(self, status: StatusBits = ENABLE, q_offset: np.ndarray | None = None):
        good = (status & ENABLE) and not status & (
            StatusBits.EMERGENCY_STOP | StatusBits.SENSOR_FAULT | StatusBits.CAB_WATCHDOG
        )
        self.streak = self.streak + 1 if good else 0
        q = self.q if q_offset is None else self.q + q_offset
        m = self.loop.measure(self.t, q, self.u)
        result = self.loop.on_measurement(m, status, armed=self.streak >= 20)
        self.u = (
            np.array([result.u[j] for j in MACHINE.joint_names])
            if result.mode is Mode.DRIVE
            else np.zeros(2)
        )
        opening = np.maximum(self.u - DEAD[:, 1], 0) + np.minimum(self.u - DEAD[:, 0], 0)
        if self.moves:
            self.q = self.q + self.direction * 0.3 * opening * T
        self.t += T
        return result

    def run(self, n: int, status: StatusBits = ENABLE):
        return [self.tick(status) for _ in range(n)]


def test_a_state_before_ready_is_local_misuse() -> None:
    loop = ControlLoop(MACHINE, line_task(), controller_from_config({"kind": "pd"}, MACHINE))
    m = loop.measure(0.0, START, np.zeros(2))
    with pytest.raises(SupervisorError):
        loop.on_measurement(m, ENABLE, armed=False)
    with pytest.raises(TypeError):
        loop.handle(StateAccepted(None, True))  # type: ignore[arg-type]


def test_holds_for_twenty_states_then_drives_the_task_to_the_end() -> None:
    bench = Bench()
    results = bench.run(19)
    assert all(r.mode is Mode.HOLD and r.u is None for r in results)
    assert results[-1].state is State.ARMED_HOLDING and results[-1].tau == 0.0
    first = bench.tick()
    assert first.state is State.RUNNING and first.mode is Mode.DRIVE
    assert set(first.u) == {"boom", "arm"}
    results = bench.run(200)
    done = next(i for i, r in enumerate(results) if r.state is State.DONE)
    assert results[done].mode is Mode.HOLD
    assert any(tr.reason == "task finished: holding" for tr in results[done].transitions)
    assert all(r.mode is Mode.HOLD for r in results[done:])
    end = np.array(line_task().end)
    np.testing.assert_allclose(KIN.tip_position(bench.q), end, atol=0.02)


def test_reset_after_done_starts_over_with_a_new_approach() -> None:
    bench = Bench()
    bench.run(200)
    assert bench.loop.supervisor.state is State.DONE
    transitions = bench.loop.handle(Reset("again"))
    assert transitions[0].state is State.ARMED_HOLDING and bench.loop.plan is None
    results = bench.run(25)
    assert results[0].mode is Mode.HOLD  # 20 good states again, counted from the reset
    assert results[-1].state is State.RUNNING
    plan = bench.loop.plan
    assert isinstance(plan, Sequence)  # from the line's end back to its start
    np.testing.assert_allclose(plan.sample(0.0).q, bench.q, atol=0.02)


def test_link_loss_stops_the_clock_and_resume_continues_from_there() -> None:
    bench = Bench()
    bench.run(40)
    tau = bench.loop.clock.tau
    assert 0.0 < tau < 4.0
    bench.loop.handle(LinkLost(None, bench.t))  # type: ignore[arg-type]
    assert bench.loop.supervisor.state is State.WAITING_FOR_STREAM
    assert PauseReason.LINK_LOST in bench.loop.clock.paused_by
    bench.t += 2.0  # two seconds without states
    bench.loop.handle(LinkResumed(2.0))
    bench.streak = 0  # the link re-arms from zero
    results = bench.run(19)
    assert all(r.mode is Mode.HOLD for r in results) and bench.loop.clock.tau == tau
    resumed = bench.tick()
    assert resumed.mode is Mode.DRIVE
    assert np.all(np.abs(resumed.limited.u) <= MACHINE.command.max_rate * T + 1e-12)
    assert tau <= resumed.tau <= tau + T * T / 1.0 + 1e-12  # the clock ramps up from there
    assert bench.loop.plan is not None and not isinstance(bench.loop.plan, Sequence)


def test_resume_far_from_the_reference_plans_a_way_back() -> None:
    bench = Bench()
    bench.run(40)
    tau = bench.loop.clock.tau
    stopped = bench.loop.plan.sample(tau).q
    for _ in range(10):  # the operator releases enable and moves the machine by hand
        bench.q = bench.q + np.array([0.01, -0.01])
        bench.tick(StatusBits(0))
    bench.run(19)
    resumed = bench.tick()
    assert resumed.state is State.RUNNING
    plan = bench.loop.plan
    assert isinstance(plan, Sequence)
    np.testing.assert_allclose(plan.sample(0.0).q, bench.q, atol=0.01)
    np.testing.assert_allclose(plan.sample(plan.segments[0].duration).q, stopped, atol=1e-9)
    assert resumed.tau < 0.1  # the new plan's clock


def test_emergency_stop_holds_and_rearms_after_release() -> None:
    bench = Bench()
    bench.run(30)
    r = bench.tick(ENABLE | StatusBits.EMERGENCY_STOP)
    assert r.state is State.ESTOP and r.mode is Mode.HOLD
    assert bench.run(10, ENABLE | StatusBits.EMERGENCY_STOP)[-1].state is State.ESTOP
    released = bench.run(20)
    assert released[0].state is State.ARMED_HOLDING
    assert all(r.mode is Mode.HOLD for r in released[:19]) and released[19].mode is Mode.DRIVE


def test_implausible_measurement_latches_a_fault_until_enable_is_released() -> None:
    bench = Bench()
    bench.run(30)
    r = bench.tick(q_offset=np.array([0.5, 0.0]))  # a jump no boom can make in 50 ms
    assert r.state is State.FAULT and r.mode is Mode.HOLD and "jumped" in r.issues[0]
    assert all(x.state is State.FAULT for x in bench.run(40))  # enable still held: latched
    assert bench.tick(StatusBits(0)).state is State.ARMED_HOLDING  # acknowledged
    results = bench.run(20)
    assert results[18].mode is Mode.HOLD and results[19].mode is Mode.DRIVE


def test_commanded_but_never_moved_is_a_fault() -> None:
    bench = Bench(moves=False)
    results = bench.run(150)
    fault = next(r for r in results if r.state is State.FAULT)
    (tr,) = [tr for tr in fault.transitions if tr.changed]
    assert tr.reason == "commanded but never moved: hydraulic fault"
    assert tr.detail == "after 3.05 s"
    assert fault.mode is Mode.HOLD and bench.loop.clock.paused


def test_a_frozen_angle_while_driving_is_a_motion_fault() -> None:
    bench = Bench()
    bench.run(40)
    assert bench.loop.supervisor.state is State.RUNNING
    frozen = bench.q.copy()  # the sensor sticks; the machine goes on moving
    results = [bench.tick(q_offset=frozen - bench.q) for _ in range(60)]
    fault = next(r for r in results if r.state is State.FAULT)
    (tr,) = [tr for tr in fault.transitions if tr.changed]
    assert tr.reason == "not moving as commanded: sensor or hydraulic fault"
    assert "not moving for" in tr.detail or "tracking error" in tr.detail
    assert fault.mode is Mode.HOLD and bench.loop.clock.paused


class Broken:
    """A controller whose model output is rejected (and one that returns NaN)."""

    def __init__(self, value: float, fault: str | None) -> None:
        self.value, self.fault = value, fault

    def reset(self) -> None:
        pass

    def update(self, reference, measurement, dt, *, hold_integrators=False) -> ControlOutput:
        u = np.full(2, self.value)
        return ControlOutput(u, {"model": u}, self.fault)


def test_model_faults_keep_running_and_a_nan_goes_neutral() -> None:
    bench = Bench(ControlLoop(MACHINE, line_task(), Broken(0.1, "model out of range")))
    results = bench.run(22)
    assert results[-1].state is State.RUNNING and not bench.loop.supervisor.model_ok
    bench = Bench(ControlLoop(MACHINE, line_task(), Broken(np.nan, None)))
    results = bench.run(22)
    assert results[-1].mode is Mode.DRIVE and results[-1].u == {"boom": 0.0, "arm": 0.0}
    assert results[-1].limited.active(("boom", "arm")) == ("invalid:boom", "invalid:arm")
    assert not bench.loop.supervisor.model_ok


def test_a_new_stream_forgets_the_old_cab_clock() -> None:
    bench = Bench()
    bench.run(30)
    bench.loop.handle(LinkLost(None, bench.t))  # type: ignore[arg-type]
    bench.loop.handle(StreamStarted(2, 1))  # the cab restarted: its clock starts again
    bench.t, bench.streak = 0.0, 0
    results = bench.run(21)
    assert all(not r.issues for r in results)
    assert results[-1].state is State.RUNNING


def test_tick_overrun_while_running_is_a_fault() -> None:
    bench = Bench()
    bench.run(25)
    (tr,) = bench.loop.handle(TickOverrun(0.3, 0.05))
    assert tr.state is State.FAULT and tr.detail == "300.00 ms > 50.00 ms"


def test_telemetry_record() -> None:
    bench = Bench()
    bench.run(25)
    rec = bench.tick().record(MACHINE.joint_names)
    for key in ("t", "state", "mode", "tau", "start_phase", "q.boom", "q_ref.arm", "u.boom"):
        assert key in rec
    for part in ("proportional", "derivative", "feedforward", "compensation"):
        assert f"{part}.arm" in rec
    assert rec["state"] == "running" and rec["mode"] == "drive"
    assert all(isinstance(v, float | str) for v in rec.values())
    held = Bench().tick().record(MACHINE.joint_names)
    assert held["mode"] == "hold" and "q_ref.boom" not in held


def test_from_config() -> None:
    config = {
        "task": {"kind": "circle", "preset": "simulation", "laps": 1},
        "controller": {"kind": "pd_compensated", "scale": {"arm": 0.5}},
        "approach": {"max_rate": {"boom": 0.05}, "min_duration": 2.0},
        "limits": {"max_rate": 6.0},
        "start": {"timeout": 5.0},
        "checks": {"max_joint_rate": 1.5},
        "estimator": {"window": 5},
        "rearm_count": 10,
        "clock_ramp": 0.5,
        "resume_tolerance": 0.03,
    }
    loop = ControlLoop.from_config(config, MACHINE, source="daemon.yaml")
    assert isinstance(loop.controller, DeadZoneCompensatedPD)
    assert loop.limiter.max_rate == 6.0 and loop.start_logic.config.timeout == 5.0
    assert loop.supervisor.rearm_count == 10 and loop.clock.ramp_time == 0.5
    assert loop.settings.approach.max_rate.tolist() == [0.05, 0.08]
    assert loop.measurements.estimator.window == 5
    with pytest.raises(ConfigError) as info:
        ControlLoop.from_config({**config, "limits": {"max_abs": 2.0}}, MACHINE, source="d.yaml")
    assert info.value.key == "limits.max_abs"
    with pytest.raises(ConfigError) as info:
        ControlLoop.from_config({**config, "task": {"kind": "circle"}}, MACHINE, source="d.yaml")
    assert info.value.key == "task.center"
    with pytest.raises(ConfigError, match="unknown key"):
        ControlLoop.from_config({**config, "rearm": 3}, MACHINE)


def test_state_messages_go_through_on_state() -> None:
    loop = ControlLoop(MACHINE, line_task(), controller_from_config({"kind": "pd"}, MACHINE))
    loop.handle(Ready())
    loop.handle(StreamStarted(5, None))
    for seq in range(21):
        state = StateMessage(
            epoch=5,
            seq=seq,
            t=100.0 + seq * T,
            q={"boom": float(START[0]), "arm": float(START[1])},
            u={"boom": 0.0, "arm": 0.0},
            status=ENABLE,
        )
        result = loop.on_state(StateAccepted(state, armed=seq >= 19))
    assert result.mode is Mode.DRIVE and result.measurement.t == pytest.approx(101.0)


def _learned_table(value: float, task_config=None, controller=None) -> LearnedFeedforward:
    rows = np.full((81, 2), value)
    rows[:, 1] *= -1.0
    empty = LearnedFeedforward.empty(MACHINE, controller or {}, task_config or {}, 4.0)
    return empty.with_values(rows)


def test_a_learned_feedforward_is_added_on_the_task_only() -> None:
    controller = controller_from_config({"kind": "pd"}, MACHINE)
    learned = _learned_table(0.05)
    bench = Bench(ControlLoop(MACHINE, line_task(), controller, learned=learned))
    assert bench.loop.component_names == (*controller.component_names, "learned")
    bench.q = START + np.array([0.05, 0.0])  # away from the line's start: an approach first
    results = [r for r in bench.run(300) if r.output is not None]
    start = bench.loop._task_start
    assert start is not None and start > 0.5
    on_approach = [r for r in results if r.tau < start]
    on_task = [r for r in results if r.tau >= start]
    assert on_approach and on_task
    for r in on_approach:
        assert r.output.components["learned"].tolist() == [0.0, 0.0]
    for r in on_task:
        assert r.output.components["learned"].tolist() == [0.05, -0.05]
        parts = sum(v for k, v in r.output.components.items())
        np.testing.assert_allclose(r.output.u, parts, atol=1e-12)  # the parts add up to u
    rec = on_task[0].record(MACHINE.joint_names)
    assert rec["learned.boom"] == 0.05 and rec["learned.arm"] == -0.05


def test_a_learned_feedforward_stops_after_a_replanned_resume_and_on_model_faults() -> None:
    learned = _learned_table(0.05)
    bench = Bench(ControlLoop(MACHINE, line_task(), controller_from_config({"kind": "pd"},
                                                                         MACHINE),
                              learned=learned))  # fmt: skip
    bench.run(40)
    for _ in range(10):  # released and moved by hand: the resume plans a way back
        bench.q = bench.q + np.array([0.01, -0.01])
        bench.tick(StatusBits(0))
    results = [r for r in bench.run(60) if r.output is not None]
    assert bench.loop._task_start is None and results
    assert all(r.output.components["learned"].tolist() == [0.0, 0.0] for r in results)
    broken = Bench(ControlLoop(MACHINE, line_task(), Broken(0.1, "model out of range"),
                               learned=learned))  # fmt: skip
    results = [r for r in broken.run(30) if r.output is not None]
    assert results and all(r.output.components["learned"].tolist() == [0.0, 0.0] for r in results)
    assert all(r.output.u.tolist() == [0.1, 0.1] for r in results)  # the fallback's own


def test_from_config_refuses_a_table_of_another_task_or_controller() -> None:
    config = {"task": {"kind": "circle", "preset": "simulation", "laps": 1},
              "controller": {"kind": "pd"}}  # fmt: skip
    good = _learned_table(0.01, config["task"], config["controller"])
    loop = ControlLoop.from_config(config, MACHINE, learned=good)
    assert loop.learned is good
    with pytest.raises(ConfigError, match="another task") as info:
        ControlLoop.from_config({**config, "task": {**config["task"], "laps": 2}}, MACHINE,
                                learned=good)  # fmt: skip
    assert info.value.key == "task" and info.value.file == "<learned>"
    with pytest.raises(ConfigError, match="another controller"):
        ControlLoop.from_config({**config, "controller": {"kind": "pd", "kp": 10}}, MACHINE,
                                learned=good)  # fmt: skip


def test_a_learned_feedforward_never_drives_through_a_fault_or_an_estop() -> None:
    learned = _learned_table(0.3)  # the table at its limit on both joints
    loop = ControlLoop(MACHINE, line_task(), controller_from_config({"kind": "pd"}, MACHINE),
                       learned=learned)  # fmt: skip
    bench = Bench(loop)
    bench.run(30)
    r = bench.tick(q_offset=np.array([0.5, 0.0]))  # an implausible jump: a latched fault
    assert r.state is State.FAULT and r.mode is Mode.HOLD and r.u is None
    assert all(x.mode is Mode.HOLD and x.u is None for x in bench.run(20))
    bench = Bench(ControlLoop(MACHINE, line_task(), controller_from_config({"kind": "pd"},
                                                                         MACHINE),
                              learned=learned))  # fmt: skip
    bench.run(30)
    stopped = bench.tick(ENABLE | StatusBits.EMERGENCY_STOP)
    assert stopped.mode is Mode.HOLD and stopped.u is None
