"""The sans-IO cab rig and a ControllerLink back to back on a fake clock.

Real-time semantics (the link clock is the sample instant, commands arrive `LATENCY` after
the state they answer); no sockets, so these run at computer speed and are deterministic.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
import structlog

from revnm.machine import load_machine
from revnm.protocol import (
    CommandMessage,
    ControllerLink,
    DecodeError,
    StateAccepted,
    StateMessage,
    StatusBits,
    decode,
    encode,
)
from revnm_hil.cab import DROP_REASONS, CabRig
from revnm_hil.faults import parse_scenario
from revnm_hil.record import Recorder, record_dtype

MACHINE = load_machine("excavator-39t")
JOINTS = MACHINE.joint_names
PERIOD = MACHINE.sampling_period
LATENCY = 0.002
Q0 = (0.2, -1.6)
ENABLE = StatusBits.OPERATOR_ENABLE
WATCHDOG_BIT = StatusBits.CAB_WATCHDOG
SENSOR_BIT = StatusBits.SENSOR_FAULT

Policy = Callable[[StateMessage, bool], tuple[str, Mapping[str, float] | None]]


@pytest.fixture(autouse=True)
def _quiet_logs() -> None:
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.ERROR))


def drive(u: Mapping[str, float]) -> Policy:
    return lambda state, armed: ("drive", u) if armed else ("hold", None)


def hold(state: StateMessage, armed: bool) -> tuple[str, None]:
    return "hold", None


class Loop:
    """A rig and a controller on one fake clock; `states` are the states as sent."""

    def __init__(self, rig: CabRig, policy: Policy = hold) -> None:
        self.rig = rig
        self.controller = ControllerLink(JOINTS, 777)
        self.policy = policy
        self.answering = True
        self.states: list[StateMessage] = []
        self.datagrams: list[bytes] = []
        self.true_q: list[np.ndarray] = []
        self.spool: list[np.ndarray] = []
        self.answers: dict[int, str] = {}  # state seq -> mode of the command answering it

    def period(self) -> None:
        rig = self.rig
        now = rig.t
        self.true_q.append(rig.state.q[0].copy())
        self._to_controller(rig.tick(now, now, now), now + LATENCY / 2)
        # Held datagrams (delay faults) in 1 ms steps through the period.
        step = 1
        while (rig.uplink.next_due() or rig.downlink.next_due()) and step < 50:
            t = now + step * 0.001
            self._to_controller(rig.uplink.due(t), t)
            rig.deliver(t, t)
            step += 1
        rig.advance()
        self.spool.append(rig.state.spool[0].copy())

    def run(self, periods: int) -> None:
        for _ in range(periods):
            self.period()

    def _to_controller(self, datagrams: list[bytes], now: float) -> None:
        for data in datagrams:
            self.datagrams.append(data)
            try:
                message = decode(data)
            except DecodeError:
                message = None
            if isinstance(message, StateMessage):
                self.states.append(message)
            for event in self.controller.receive_datagram(data, now):
                if isinstance(event, StateAccepted) and self.answering:
                    mode, u = self.policy(event.state, event.armed)
                    command = self.controller.command_for(event.state, mode, u, now)
                    assert self.controller.last_command is not None
                    self.answers[event.state.seq] = self.controller.last_command.mode.value
                    arrival = now + LATENCY / 2
                    self.rig.accept(command, arrival, arrival)


def make_rig(*faults: dict, seed: int = 0, **options: Any) -> CabRig:
    specs = parse_scenario({"faults": list(faults)}, "test", JOINTS, PERIOD)
    options.setdefault("operator_enable", True)
    return CabRig(MACHINE, epoch=4242, q0=Q0, seed=seed, faults=specs, **options)


def u_of(state: StateMessage) -> tuple[float, ...]:
    return tuple(state.u[j] for j in JOINTS)


def first(states: list[StateMessage], predicate: Callable[[StateMessage], bool]) -> int:
    return next(i for i, s in enumerate(states) if predicate(s))


def command(
    seq: int, ack: StateMessage, mode: str = "drive", epoch: int = 999, u: Any = None
) -> bytes:
    if mode == "drive" and u is None:
        u = {"boom": 0.5, "arm": 0.0}
    message = CommandMessage(epoch=epoch, seq=seq, t=0.0, ack=(ack.epoch, ack.seq), mode=mode, u=u)
    return encode(message)


# --- the protocol through the rig ----------------------------------------------------------


def test_arming_then_drive_applies_u_from_the_tick_after_it_arrives() -> None:
    loop = Loop(make_rig(), drive({"boom": 0.6, "arm": 0.0}))
    loop.run(60)
    states = loop.states
    assert states[0].status & WATCHDOG_BIT  # a cab that never heard a command is tripped
    assert states[0].status & ENABLE
    assert not states[1].status & WATCHDOG_BIT  # the first hold re-armed it
    driving = first(states, lambda s: s.u["boom"] != 0.0)
    assert u_of(states[driving]) == (0.6, 0.0)
    # The first drive answered the state before: held until the next sample instant.
    assert loop.answers[driving - 1] == "drive" and loop.answers[driving - 2] == "hold"
    # 20 clean states arm the controller (state 0 carried bit 8); its answer applies next tick.
    assert driving == 21
    assert loop.true_q[-1][0] - loop.true_q[driving][0] > 0.02


def test_periods_integrated_before_their_answer_are_counted_late() -> None:
    loop = Loop(make_rig(), drive({"boom": 0.6, "arm": 0.0}))
    loop.run(30)
    assert loop.rig.snapshot()["late_answers"] == 0  # every answer within the apply delay
    assert loop.rig.snapshot()["first_late_answer_k"] is None
    first = loop.rig.k
    loop.answering = False
    loop.run(3)
    assert loop.rig.snapshot()["late_answers"] == 3
    loop.answering = True
    loop.run(2)
    assert loop.rig.snapshot()["late_answers"] == 3
    assert loop.rig.snapshot()["first_late_answer_k"] == first


def test_watchdog_trips_within_250_ms_plus_a_period_and_drive_needs_a_hold() -> None:
    loop = Loop(make_rig(), drive({"boom": 0.6, "arm": 0.0}))
    loop.run(40)
    assert loop.states[-1].u["boom"] == 0.6
    last_applied = loop.states[-1].t + LATENCY  # the answer to the last state
    loop.answering = False
    loop.run(10)
    tripped = 40 + first(loop.states[40:], lambda s: bool(s.status & WATCHDOG_BIT))
    state = loop.states[tripped]
    assert 0.25 <= state.t - last_applied <= 0.25 + PERIOD
    assert u_of(state) == (0.0, 0.0)
    assert all(s.u["boom"] == 0.6 for s in loop.states[40:tripped])

    rig = loop.rig
    latest = loop.states[-1]
    rig.accept(command(1, latest), rig.t - 0.04, rig.t - 0.04)  # fresh, but no hold first
    assert rig.link.dropped["awaiting_hold"] == 1
    loop.run(1)
    assert loop.states[-1].status & WATCHDOG_BIT and loop.states[-1].u["boom"] == 0.0
    rig.accept(command(2, loop.states[-1], mode="hold"), rig.t - 0.04, rig.t - 0.04)
    loop.run(1)
    assert not loop.states[-1].status & WATCHDOG_BIT and loop.states[-1].u["boom"] == 0.0
    rig.accept(command(3, loop.states[-1]), rig.t - 0.04, rig.t - 0.04)
    loop.run(1)
    assert u_of(loop.states[-1]) == (0.5, 0.0)


def test_stale_duplicate_and_foreign_commands_are_dropped_and_counted() -> None:
    loop = Loop(make_rig(), hold)
    loop.run(5)
    rig, latest = loop.rig, loop.states[-1]
    at = rig.t - 0.04
    rig.accept(command(10, latest, mode="hold", epoch=5), at, at)
    rig.accept(command(11, latest, epoch=5), at, at)
    rig.accept(command(11, latest, epoch=5), at, at)  # duplicate
    rig.accept(command(9, latest, epoch=5), at, at)  # reordered: lower seq
    rig.accept(command(12, loop.states[0], epoch=5), at, at)  # acks an old state
    foreign = StateMessage(epoch=1, seq=0, t=0.0, q={}, u={}, status=0)
    rig.accept(command(13, foreign, epoch=5), at, at)  # acks another cab run
    rig.accept(b"\x00" * 1300, at, at)
    assert dict(rig.link.dropped) == {
        "duplicate": 1,
        "stale": 1,
        "stale_ack": 1,
        "foreign_ack": 1,
        "oversize": 1,
    }


def test_estop_and_enable_release_force_neutral_and_the_controller_rearms() -> None:
    loop = Loop(make_rig(), drive({"boom": 0.6, "arm": 0.0}))
    loop.run(30)
    assert loop.states[-1].u["boom"] == 0.6
    loop.rig.set_operator(estop=True)
    loop.run(3)
    assert all(
        s.status & StatusBits.EMERGENCY_STOP and s.u["boom"] == 0.0 for s in loop.states[-3:]
    )
    loop.rig.set_operator(estop=False)
    released = len(loop.states)
    loop.run(30)
    again = first(loop.states[released:], lambda s: s.u["boom"] != 0.0)
    assert again >= 20  # the controller needs 20 clean states again
    loop.rig.set_operator(enable=False)
    loop.run(1)
    assert not loop.states[-1].status & ENABLE and loop.states[-1].u["boom"] == 0.0


def test_commands_are_limited_to_the_machine_max_abs() -> None:
    limited = replace(MACHINE, command=replace(MACHINE.command, max_abs=0.5))
    rig = CabRig(limited, epoch=1, q0=Q0, operator_enable=True)
    loop = Loop(rig, drive({"boom": 0.9, "arm": -0.8}))
    loop.run(25)
    assert u_of(loop.states[-1]) == (0.5, -0.5)


# --- sensor faults -------------------------------------------------------------------------


def test_nan_sensor_raises_bit_4_and_sends_the_last_valid_value() -> None:
    loop = Loop(make_rig({"target": "sensor.q.arm", "type": "nan", "start": 1.0, "end": 1.5}))
    loop.run(40)
    before, during, after = loop.states[19], loop.states[20:30], loop.states[30:]
    assert not before.status & SENSOR_BIT
    assert all(s.status & SENSOR_BIT for s in during)
    assert all(s.q["arm"] == before.q["arm"] for s in during)  # finite: the wire forbids NaN
    assert all(not s.status & SENSOR_BIT for s in after)
    assert loop.rig.sensors.invalid_mask == 0


def test_off_sensor_behaves_like_a_missing_reading() -> None:
    loop = Loop(make_rig({"target": "sensor.p.boom.cap", "type": "off", "start": 0.5}))
    loop.run(15)
    assert all(s.status & SENSOR_BIT for s in loop.states[10:])
    assert len({s.p["boom"].cap for s in loop.states[9:]}) == 1


def test_out_of_range_reading_is_sent_as_read_with_bit_4() -> None:
    loop = Loop(make_rig({"target": "sensor.pump.p", "type": "out_of_range", "start": 0.5}))
    loop.run(12)
    assert all(s.status & SENSOR_BIT for s in loop.states[10:])
    assert loop.states[11].pump.p == pytest.approx(5.0e7 + 0.1 * (5.0e7 + 5.0e5))
    explicit = Loop(make_rig({"target": "sensor.q.boom", "type": "out_of_range", "value": 3.0}))
    explicit.run(2)
    assert explicit.states[1].q["boom"] == 3.0 and explicit.states[1].status & SENSOR_BIT


def test_plausible_sensor_faults_change_values_but_raise_no_bit() -> None:
    policy = drive({"boom": 0.6, "arm": -0.4})
    clean = Loop(make_rig(), policy)
    clean.run(80)
    faults = (
        {"target": "sensor.q.boom", "type": "stuck", "start": 1.5, "end": 2.0},
        {"target": "sensor.q.arm", "type": "delayed", "periods": 4, "start": 2.0, "end": 2.5},
        {"target": "sensor.q.boom", "type": "slow", "periods": 5, "start": 2.5, "end": 3.0},
        {"target": "sensor.q.arm", "type": "wrong", "offset": 0.01, "start": 3.0, "end": 3.5},
    )
    faulty = Loop(make_rig(*faults), policy)
    faulty.run(80)
    c, f = clean.states, faulty.states
    assert all(s.status == c[i].status for i, s in enumerate(f))  # no bit 4, same arming
    assert {s.q["boom"] for s in f[30:40]} == {c[30].q["boom"]}
    assert all(f[k].q["arm"] == c[k - 4].q["arm"] for k in range(40, 50))
    assert all(f[k].q["boom"] == c[50 + (k - 50) // 5 * 5].q["boom"] for k in range(50, 60))
    assert all(f[k].q["arm"] == pytest.approx(c[k].q["arm"] + 0.01) for k in range(60, 70))
    assert all(f[k].q == c[k].q for k in range(70, 80))


def test_noise_burst_has_the_configured_spread() -> None:
    clean = Loop(make_rig())
    clean.run(300)
    noisy = Loop(make_rig({"target": "sensor.p.*", "type": "garbage", "std": 2.0e5}))
    noisy.run(300)
    diff = np.array(
        [
            [n.p[j][i] - c.p[j][i] for j in JOINTS for i in range(2)]
            for n, c in zip(noisy.states, clean.states, strict=True)
        ]
    )
    assert np.std(diff) == pytest.approx(2.0e5, rel=0.1)


def test_sensor_bus_dropout_sends_no_state_and_the_watchdog_follows() -> None:
    loop = Loop(
        make_rig({"target": "sensors", "type": "off", "start": 1.0, "end": 1.35}),
        drive({"boom": 0.5, "arm": 0.0}),
    )
    loop.run(40)
    ts = [round(s.t / PERIOD) for s in loop.states]
    assert [k for k in range(40) if k not in ts] == list(range(20, 27))
    # 7 periods without a state means no command for 350 ms: the cab went neutral by itself.
    assert loop.states[20].status & WATCHDOG_BIT
    assert loop.states[20].u["boom"] == 0.0


# --- actuator faults -----------------------------------------------------------------------


def test_stuck_centred_valve_freezes_that_joint_only() -> None:
    u = {"boom": 0.8, "arm": -0.6}
    nominal = Loop(make_rig(), drive(u))
    nominal.run(100)
    stuck = Loop(
        make_rig({"target": "valve.boom", "type": "stuck", "position": 0.0, "start": 3.0}), drive(u)
    )
    stuck.run(100)
    q, q_nominal = np.array(stuck.true_q), np.array(nominal.true_q)
    assert np.all(np.array(stuck.spool)[60:, 0] == 0.0)
    boom_moved = abs(q[99, 0] - q[61, 0])
    assert boom_moved < 0.05 * abs(q_nominal[99, 0] - q_nominal[61, 0])
    assert abs(q[99, 1] - q[61, 1]) > 0.2  # the arm keeps moving
    assert stuck.rig.actuators.inexact_periods == 0


def test_valve_stuck_where_it_was_keeps_the_spool_exactly_there() -> None:
    rig = make_rig({"target": "valve.boom", "type": "stuck", "start": 2.0, "end": 3.0})
    loop = Loop(
        rig,
        lambda s, armed: (
            ("drive", {"boom": 0.6 if s.seq < 45 else -0.6, "arm": 0.0})
            if armed
            else ("hold", None)
        ),
    )
    loop.run(80)
    spool = np.array(loop.spool)[:, 0]
    frozen = spool[39]  # after period 39, before the fault's first period 40
    assert np.all(spool[40:60] == frozen)
    assert spool[70] < 0  # free again: it follows the reversed command
    assert rig.actuators.inexact_periods == 0


def test_valve_stuck_near_centre_is_held_closely_by_the_fallback() -> None:
    rig = make_rig({"target": "valve.arm", "type": "stuck", "position": 0.01})
    loop = Loop(rig, drive({"boom": 0.0, "arm": 0.8}))
    loop.run(40)
    assert rig.actuators.inexact_periods == 40
    assert np.allclose(np.array(loop.spool)[:, 1], 0.01, atol=0.003)


def test_pump_failure_stops_motion() -> None:
    u = {"boom": 0.8, "arm": -0.6}
    nominal = Loop(make_rig(), drive(u))
    nominal.run(100)
    loop = Loop(make_rig({"target": "pump", "type": "off", "start": 3.0}), drive(u))
    loop.run(100)
    q, q_nominal = np.array(loop.true_q), np.array(nominal.true_q)
    assert np.array_equal(q[:61], q_nominal[:61])
    # 0.25 s for the supply to collapse, then the machine only rocks on its oil springs.
    moving = np.abs(q_nominal[99] - q_nominal[65])
    assert np.all(moving > 0.2)
    assert np.all(np.ptp(q[65:], axis=0) < 0.1 * moving)
    assert loop.rig.actuators.pump_failed


# --- determinism and the record ------------------------------------------------------------


NOISY = (
    {"target": "link.both", "type": "intermittent", "probability": 0.1},
    {"target": "link.command", "type": "delayed", "delay": 0.003, "jitter": 0.002},
    {"target": "sensor.q.*", "type": "garbage", "std": 0.01, "duty": 0.5},
)


def test_a_run_is_reproducible_from_its_seed() -> None:
    def datagrams(seed: int) -> list[bytes]:
        loop = Loop(make_rig(*NOISY, seed=seed), drive({"boom": 0.5, "arm": 0.3}))
        loop.run(80)
        return loop.datagrams

    first_run = datagrams(11)
    assert first_run == datagrams(11)
    assert first_run != datagrams(12)


def test_every_period_is_recorded(tmp_path) -> None:
    dtype = record_dtype(JOINTS, DROP_REASONS)
    recorder = Recorder(tmp_path / "run.npy", dtype, 16, {"test": True})
    loop = Loop(make_rig(*NOISY, recorder=recorder), drive({"boom": 0.5, "arm": 0.3}))
    loop.run(50)
    recorder.close({"exit_reason": "test"})
    rows = np.load(tmp_path / "run.npy")
    assert len(rows) == 50
    assert list(rows["k"]) == list(range(50))
    sent = rows[rows["sent"] == 1]
    assert list(sent["seq"]) == list(range(len(sent)))
    assert np.array_equal(rows["true_q_boom"], np.array(loop.true_q)[:, 0])
    states_by_seq = {s.seq: s for s in loop.states}
    for row in sent:
        if row["seq"] in states_by_seq:
            state = states_by_seq[row["seq"]]
            assert (row["q_boom"], row["u_boom"], row["status"]) == (
                state.q["boom"],
                state.u["boom"],
                state.status,
            )
    assert rows["net_state_lost"][-1] == loop.rig.uplink.counters.lost > 0
    assert rows["net_command_lost"][-1] == loop.rig.downlink.counters.lost > 0
    assert rows["fault_mask"][0] & 0b001
    assert math.isnan(rows["lateness"][0]) is False  # the fake loop passes deadlines
