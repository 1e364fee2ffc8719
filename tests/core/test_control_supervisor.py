"""The supervisor's transition table, row by row, plus illegal inputs and a run on the link.

Each row is reached from ``start`` by a shortest path of representative inputs (found by a
breadth-first search over the table itself), then its input is applied and the next state
and reason are checked. Every pair not in the table must raise and change nothing. Finally a
seeded random cab (status bits, silences, restarts) drives the real ``ControllerLink`` and
every event it produces is fed to the supervisor with a fake clock.
"""

from __future__ import annotations

import random
from collections import deque

import pytest

from revnm.control.supervisor import (
    TABLE,
    Input,
    ModelFault,
    MotionFault,
    Ready,
    Reset,
    SensorFault,
    StartTimeout,
    State,
    StateReceived,
    Supervisor,
    SupervisorError,
    TaskFinished,
    TickOverrun,
    table_dot,
    table_markdown,
    transition_rows,
)
from revnm.protocol import (
    Armed,
    ControllerLink,
    DisarmCause,
    Disarmed,
    LinkLost,
    LinkResumed,
    Mode,
    StateAccepted,
    StateMessage,
    StatusBits,
    StreamStarted,
    encode,
)

ENABLE = StatusBits.OPERATOR_ENABLE
_STATE = StateMessage(epoch=1, seq=0, t=0.0, q={"boom": 0.1, "arm": -1.4}, u={}, status=1)

EXAMPLES = {
    Input.READY: Ready(),
    Input.STREAM_STARTED: StreamStarted(7, None),
    Input.LINK_LOST: LinkLost(_STATE, 1.0),
    Input.LINK_RESUMED: LinkResumed(0.4),
    Input.ARMED: Armed(),
    Input.DISARMED_ENABLE: Disarmed(DisarmCause.ENABLE_RELEASED),
    Input.DISARMED_ESTOP: Disarmed(DisarmCause.EMERGENCY_STOP),
    Input.DISARMED_SENSOR: Disarmed(DisarmCause.SENSOR_FAULT),
    Input.DISARMED_CAB_WATCHDOG: Disarmed(DisarmCause.CAB_WATCHDOG),
    Input.DISARMED_LINK_LOST: Disarmed(DisarmCause.LINK_LOST),
    Input.STATE_ESTOP: StateReceived(ENABLE | StatusBits.EMERGENCY_STOP, False),
    Input.STATE_CAB_FAULT: StateReceived(ENABLE | StatusBits.SENSOR_FAULT, False),
    Input.SENSOR_FAULT: StateReceived(ENABLE, True, ("q[boom] outside",)),
    Input.STATE_ENABLE_OFF: StateReceived(StatusBits(0), False),
    Input.STATE_ARMING: StateReceived(ENABLE, False),
    Input.STATE_ARMED: StateReceived(ENABLE, True),
    Input.TICK_OVERRUN: TickOverrun(0.08, 0.05),
    Input.MODEL_FAULT: ModelFault("non-finite output"),
    Input.START_TIMEOUT: StartTimeout(3.0),
    Input.MOTION_FAULT: MotionFault("arm tracking error +0.200 rad beyond 0.15 rad for 0.25 s"),
    Input.TASK_FINISHED: TaskFinished(),
    Input.RESET: Reset(),
}


def test_every_input_has_an_example_that_classifies_to_it() -> None:
    assert set(EXAMPLES) == set(Input)
    sup = Supervisor(rearm_count=1)
    for kind, event in EXAMPLES.items():
        assert sup.classify(event)[0] is kind
    assert sup.classify(SensorFault(("x",)))[0] is Input.SENSOR_FAULT
    accepted = StateAccepted(_STATE, armed=True)
    assert sup.classify(accepted)[0] is Input.STATE_ARMED


def shortest_paths() -> dict[State, list[Input]]:
    paths = {State.START: []}
    queue = deque([State.START])
    while queue:
        state = queue.popleft()
        for (s, kind), (nxt, _) in TABLE.items():
            if s is state and nxt not in paths:
                paths[nxt] = [*paths[state], kind]
                queue.append(nxt)
    return paths


PATHS = shortest_paths()


def supervisor_in(state: State) -> Supervisor:
    sup = Supervisor(rearm_count=1)  # one good state re-arms: the rows do not depend on counts
    for kind in PATHS[state]:
        sup.handle(EXAMPLES[kind])
    assert sup.state is state
    return sup


def test_every_state_is_reachable_and_can_get_back_to_running() -> None:
    assert set(PATHS) == set(State)
    for state in State:
        if state is State.START:
            continue
        seen, queue = {state}, deque([state])
        while queue:
            s = queue.popleft()
            for (a, _), (b, _) in TABLE.items():
                if a is s and b not in seen:
                    seen.add(b)
                    queue.append(b)
        assert State.RUNNING in seen, state


@pytest.mark.parametrize(
    "row", transition_rows(), ids=lambda r: f"{r.state}-{r.input}".replace(":", "_")
)
def test_row(row) -> None:
    sup = supervisor_in(row.state)
    transition = sup.handle(EXAMPLES[row.input])
    assert (transition.previous, transition.state, transition.input) == (
        row.state,
        row.next,
        row.input,
    )
    assert transition.reason == row.reason and transition.reason
    assert sup.state is row.next
    assert transition.changed == (row.state is not row.next)


ILLEGAL = [(s, i) for s in State for i in Input if (s, i) not in TABLE]


@pytest.mark.parametrize("pair", ILLEGAL, ids=lambda p: f"{p[0]}-{p[1]}".replace(":", "_"))
def test_illegal_input_raises_and_changes_nothing(pair) -> None:
    state, kind = pair
    sup = supervisor_in(state)
    streak, mode = sup.good_streak, sup.command_mode()
    with pytest.raises(SupervisorError, match=str(kind)):
        sup.handle(EXAMPLES[kind])
    assert sup.state is state and sup.good_streak == streak and sup.command_mode() is mode


def test_not_an_input() -> None:
    with pytest.raises(SupervisorError, match="not a supervisor input"):
        Supervisor().handle("armed")  # type: ignore[arg-type]


def test_drive_only_while_running_and_armed() -> None:
    sup = supervisor_in(State.ARMED_HOLDING)
    assert sup.command_mode() is Mode.HOLD
    sup.handle(StateReceived(ENABLE, True))
    assert sup.state is State.RUNNING and sup.command_mode() is Mode.DRIVE
    assert sup.command_mode(armed=False) is Mode.HOLD
    sup.handle(Disarmed(DisarmCause.ENABLE_RELEASED))
    assert sup.command_mode() is Mode.HOLD
    for state in State:
        if state is not State.RUNNING:
            assert supervisor_in(state).command_mode(armed=True) is Mode.HOLD


def test_rearming_needs_twenty_good_states_after_a_fault() -> None:
    sup = Supervisor(rearm_count=20)
    sup.handle(Ready())
    sup.handle(StreamStarted(1, None))
    for _ in range(19):
        sup.handle(StateReceived(ENABLE, True))  # (the link would not say armed yet either)
    assert sup.state is State.ARMED_HOLDING
    sup.handle(StateReceived(ENABLE, True))
    assert sup.state is State.RUNNING
    sup.handle(StateReceived(ENABLE, True, ("q[arm] jumped",)))
    assert sup.state is State.FAULT
    for _ in range(50):  # latched while the operator keeps enable pressed
        assert sup.handle(StateReceived(ENABLE, True)).state is State.FAULT
    tr = sup.handle(StateReceived(StatusBits(0), False))
    assert tr.state is State.ARMED_HOLDING and "acknowledged" in tr.reason
    for k in range(19):
        tr = sup.handle(StateReceived(ENABLE, True))
        assert tr.state is State.ARMED_HOLDING and tr.detail == f"{k + 1}/20"
    assert sup.handle(StateReceived(ENABLE, True)).state is State.RUNNING


def test_cab_reported_faults_rearm_without_acknowledgement() -> None:
    sup = supervisor_in(State.RUNNING)
    sup.handle(Disarmed(DisarmCause.SENSOR_FAULT))
    sup.handle(StateReceived(ENABLE | StatusBits.SENSOR_FAULT, False))
    assert sup.state is State.CAB_FAULT
    assert sup.handle(StateReceived(ENABLE, False)).state is State.ARMED_HOLDING
    assert sup.handle(StateReceived(ENABLE, True)).state is State.RUNNING


def test_model_fault_keeps_running_and_is_remembered_until_reset() -> None:
    sup = supervisor_in(State.RUNNING)
    tr = sup.handle(ModelFault("output 3.2 outside [-1, 1]"))
    assert tr.state is State.RUNNING and "PD takes over" in tr.reason
    assert not sup.model_ok and tr.detail == "output 3.2 outside [-1, 1]"
    sup.handle(Reset())
    assert sup.model_ok and sup.state is State.ARMED_HOLDING


def test_table_exports() -> None:
    rows = transition_rows()
    assert len(rows) == len(TABLE)
    md = table_markdown()
    assert md.count("\n") == len(TABLE) + 1
    assert "| running | start_timeout | fault | commanded but never moved" in md
    dot = table_dot()
    assert dot.startswith("digraph") and '"running" -> "fault"' in dot


# --- driven by the real link -----------------------------------------------------------------


def _feed(sup: Supervisor, events, log: list) -> None:
    for event in events:
        if isinstance(
            event, StateAccepted | StreamStarted | Armed | Disarmed | LinkLost | LinkResumed
        ):
            log.append(sup.handle(event))


@pytest.mark.parametrize("seed", range(6))
def test_every_sequence_the_link_produces_is_in_the_table(seed: int) -> None:
    rng = random.Random(seed)
    link = ControllerLink(("boom", "arm"), epoch=99)
    sup = Supervisor()
    log: list = []
    sup.handle(Ready())
    now, epoch, seq, status = 0.0, 1, 0, ENABLE
    silent_until = 0.0
    drove = 0
    for _ in range(4000):
        now += 0.05
        _feed(sup, link.handle_timer(now), log)
        if rng.random() < 0.01:
            silent_until = now + rng.choice([0.1, 0.3, 1.0])  # loss bursts and link losses
            if rng.random() < 0.3:
                epoch, seq = epoch + 1, 0  # the cab restarts meanwhile
        if rng.random() < 0.02:
            status ^= rng.choice(list(StatusBits))  # enable, e-stop, sensor fault, watchdog
        if now < silent_until:
            continue
        state = StateMessage(
            epoch=epoch,
            seq=seq,
            t=now,
            q={"boom": 0.1, "arm": -1.4},
            u={"boom": 0, "arm": 0},
            status=status,
        )
        seq += 1
        events = link.receive_datagram(encode(state), now)
        for event in events:
            if isinstance(event, StateAccepted):
                issues = ("implausible",) if rng.random() < 0.003 else ()
                log.append(sup.handle(StateReceived(event.state.status, event.armed, issues)))
                mode = sup.command_mode()
                assert mode is Mode.HOLD or (sup.state is State.RUNNING and link.armed)
                drove += mode is Mode.DRIVE
                link.command_for(event.state, mode, {"boom": 0.0, "arm": 0.0}, now)
                if sup.state is State.RUNNING:
                    extra = rng.random()
                    if extra < 0.002:
                        log.append(sup.handle(StartTimeout(3.0)))
                    elif extra < 0.004:
                        log.append(sup.handle(TickOverrun(0.1, 0.05)))
                    elif extra < 0.006:
                        log.append(sup.handle(TaskFinished()))
                if sup.state is State.DONE and rng.random() < 0.05:
                    log.append(sup.handle(Reset()))
            else:
                _feed(sup, [event], log)
    visited = {tr.state for tr in log}
    assert {State.RUNNING, State.ARMED_HOLDING, State.WAITING_FOR_STREAM} <= visited
    assert drove > 20
