"""The controller daemon's supervisor, as one transition table (h11 style).

Everything that changes the supervisor's state is in :data:`TABLE` below: a row per
(state, input) pair that can happen, giving the next state and the reason the shell logs. A
pair that is not in the table cannot be produced by a correct shell and link; feeding it
raises :class:`SupervisorError` (local misuse, as h11's LocalProtocolError) and leaves the
state unchanged. :func:`transition_rows`, :func:`table_markdown` and :func:`table_dot` export
the table so it can be documented and drawn.

States::

    start -> waiting_for_stream -> armed_holding -> running -> done
                                        ^   |          |
                                        |   +--------> fault | cab_fault | estop

- ``start``: constructed; the shell sends ``Ready`` once it listens (and is READY to systemd).
- ``waiting_for_stream``: no live state stream (never had one, or the link was lost).
- ``armed_holding``: a live stream; valves neutral until the link is armed (PROTOCOL.md,
  Arming: 20 consecutive good states) and the supervisor has seen as many states without a
  fault of its own; the one state from which ``running`` is entered.
- ``running``: driving (the only state in which ``drive`` is sent, and then only on states
  the link reports armed).
- ``done``: the task finished; holding until ``Reset``.
- ``fault``: a fault only the controller saw (its own sensor checks, a tick overrun, a start
  that never moved). Latched: cleared when the operator releases enable (acknowledge), or by
  ``Reset``; then re-armed like any stream (20 good states).
- ``cab_fault``: the cab reports a sensor fault (status bit 4); cleared when the cab clears
  it, then re-armed per PROTOCOL.md (20 good states).
- ``estop``: emergency stop (status bit 2); left when a state arrives without it, then
  re-armed per PROTOCOL.md.

Inputs are the link's events (:mod:`revnm.protocol.events`: StreamStarted, Armed,
Disarmed(cause), LinkLost, LinkResumed, StateAccepted) and the supervisor's own (Ready,
SensorFault, TickOverrun, ModelFault, StartTimeout, MotionFault, TaskFinished, Reset). Each is
classified into an :class:`Input` (a Disarmed by its cause; a state by its status bits, the
link's ``armed``, the checker's issues and the re-arm count, in that order of priority), then
looked up. A ModelFault does not stop the machine: the hybrid controller falls back to PD
(DESIGN.md, Fail safe) and ``model_ok`` records it until Reset.

Sans-IO: no clock, no IO. :meth:`Supervisor.handle` runs every tick (real-time path: a dict
lookup).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Final, NamedTuple

from revnm.protocol.events import (
    Armed,
    DisarmCause,
    Disarmed,
    LinkLost,
    LinkResumed,
    StateAccepted,
    StreamStarted,
)
from revnm.protocol.messages import Mode, StatusBits

__all__ = [
    "TABLE",
    "Input",
    "ModelFault",
    "MotionFault",
    "Ready",
    "Reset",
    "Row",
    "SensorFault",
    "StartTimeout",
    "State",
    "StateReceived",
    "Supervisor",
    "SupervisorError",
    "SupervisorInput",
    "TaskFinished",
    "TickOverrun",
    "Transition",
    "table_dot",
    "table_markdown",
    "transition_rows",
]


class State(StrEnum):
    START = "start"
    WAITING_FOR_STREAM = "waiting_for_stream"
    ARMED_HOLDING = "armed_holding"
    RUNNING = "running"
    DONE = "done"
    FAULT = "fault"
    CAB_FAULT = "cab_fault"
    ESTOP = "estop"


class Input(StrEnum):
    """The classified inputs the table is keyed on."""

    READY = "ready"
    STREAM_STARTED = "stream_started"
    LINK_LOST = "link_lost"
    LINK_RESUMED = "link_resumed"
    ARMED = "armed"
    DISARMED_ENABLE = "disarmed:enable_released"
    DISARMED_ESTOP = "disarmed:emergency_stop"
    DISARMED_SENSOR = "disarmed:sensor_fault"
    DISARMED_CAB_WATCHDOG = "disarmed:cab_watchdog"
    DISARMED_LINK_LOST = "disarmed:link_lost"
    STATE_ESTOP = "state:estop"
    """A state with status bit 2 (emergency stop)."""
    STATE_CAB_FAULT = "state:cab_sensor_fault"
    """A state with status bit 4 (the cab's sensor fault)."""
    SENSOR_FAULT = "sensor_fault"
    """A state our checker rejects (:mod:`revnm.control.checks`), or an explicit SensorFault."""
    STATE_ENABLE_OFF = "state:enable_off"
    """A good state without operator enable (bit 1)."""
    STATE_ARMING = "state:arming"
    """A good state with enable, but the link not armed yet (or the re-arm count short)."""
    STATE_ARMED = "state:armed"
    """A good state, the link armed and the re-arm count reached: drive is permitted."""
    TICK_OVERRUN = "tick_overrun"
    MODEL_FAULT = "model_fault"
    START_TIMEOUT = "start_timeout"
    MOTION_FAULT = "motion_fault"
    TASK_FINISHED = "task_finished"
    RESET = "reset"


# --- the supervisor's own inputs -------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Ready:
    """The shell is listening (config loaded, socket bound, model warmed up)."""


@dataclass(frozen=True, slots=True)
class StateReceived:
    """An accepted state: its status bits, the link's ``armed`` and our checker's issues."""

    status: StatusBits
    armed: bool
    issues: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class SensorFault:
    """A measurement failed a plausibility check (when not given through StateReceived)."""

    issues: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class TickOverrun:
    """A tick took ``duration`` s, more than ``budget`` s; ``recent`` overruns within the last
    ``window`` ticks (the shell's policy, :mod:`revnm.control.overrun`, decides when to say
    so)."""

    duration: float
    budget: float
    recent: int = 1
    window: int = 1


@dataclass(frozen=True, slots=True)
class ModelFault:
    """The model-inversion output was rejected (the controller fell back to PD)."""

    detail: str


@dataclass(frozen=True, slots=True)
class StartTimeout:
    """Commanded but never moved for ``waited`` s (:mod:`revnm.control.start_logic`)."""

    waited: float


@dataclass(frozen=True, slots=True)
class MotionFault:
    """The machine does not move as commanded (:mod:`revnm.control.motion_monitor`): a stuck
    sensor or valve, a failed pump."""

    detail: str


@dataclass(frozen=True, slots=True)
class TaskFinished:
    """The trajectory clock passed the task's duration."""


@dataclass(frozen=True, slots=True)
class Reset:
    """Start over: clear a latched fault, or run the task again after done."""

    reason: str = "operator"


SupervisorInput = (
    Ready
    | StateReceived
    | SensorFault
    | TickOverrun
    | ModelFault
    | StartTimeout
    | MotionFault
    | TaskFinished
    | Reset
    | StreamStarted
    | Armed
    | Disarmed
    | LinkLost
    | LinkResumed
    | StateAccepted
)


class SupervisorError(RuntimeError):
    """An input the table has no row for in the current state (the caller's bug)."""


# --- the table ---------------------------------------------------------------------------------

S, W, H, R, D, F, C, E = (
    State.START,
    State.WAITING_FOR_STREAM,
    State.ARMED_HOLDING,
    State.RUNNING,
    State.DONE,
    State.FAULT,
    State.CAB_FAULT,
    State.ESTOP,
)
_HOLDING_ANYWAY = (W, H, D, F, C, E)

TABLE: Final[Mapping[tuple[State, Input], tuple[State, str]]] = {
    (S, Input.READY): (W, "ready: waiting for the cab's state stream"),
    # --- the stream (PROTOCOL.md, Freshness and Controller watchdog)
    (W, Input.STREAM_STARTED): (H, "stream started: holding until armed"),
    (D, Input.STREAM_STARTED): (D, "new stream while done: holding"),
    (F, Input.STREAM_STARTED): (F, "new stream: the fault stays latched"),
    (E, Input.STREAM_STARTED): (E, "new stream: e-stop until a state says otherwise"),
    (W, Input.LINK_RESUMED): (H, "stream resumed: holding until re-armed"),
    # (a new epoch after a loss comes as StreamStarted then LinkResumed, in one datagram)
    (H, Input.LINK_RESUMED): (H, "stream resumed with the new epoch: holding until armed"),
    (D, Input.LINK_RESUMED): (D, "stream resumed while done: holding"),
    (F, Input.LINK_RESUMED): (F, "stream resumed: the fault stays latched"),
    (E, Input.LINK_RESUMED): (E, "stream resumed: e-stop until a state says otherwise"),
    (H, Input.LINK_LOST): (W, "link lost: holding"),
    (R, Input.LINK_LOST): (W, "link lost: trajectory clock stopped, holding"),
    (C, Input.LINK_LOST): (W, "link lost: holding"),
    (D, Input.LINK_LOST): (D, "link lost while done: holding"),
    (F, Input.LINK_LOST): (F, "link lost: the fault stays latched"),
    (E, Input.LINK_LOST): (E, "link lost during e-stop"),
    # --- arming (PROTOCOL.md, Arming): events of the link
    (H, Input.ARMED): (H, "link armed"),
    (D, Input.ARMED): (D, "link armed while done: holding"),
    (F, Input.ARMED): (F, "link armed; the fault stays latched: release enable to acknowledge"),
    (H, Input.DISARMED_ENABLE): (H, "operator released enable"),
    (R, Input.DISARMED_ENABLE): (H, "operator released enable: trajectory clock stopped"),
    (D, Input.DISARMED_ENABLE): (D, "operator released enable while done"),
    (F, Input.DISARMED_ENABLE): (H, "fault acknowledged: operator released enable"),
    (H, Input.DISARMED_ESTOP): (E, "emergency stop"),
    (R, Input.DISARMED_ESTOP): (E, "emergency stop"),
    (D, Input.DISARMED_ESTOP): (E, "emergency stop"),
    (F, Input.DISARMED_ESTOP): (E, "emergency stop"),
    (H, Input.DISARMED_SENSOR): (C, "the cab reports a sensor fault"),
    (R, Input.DISARMED_SENSOR): (C, "the cab reports a sensor fault"),
    (D, Input.DISARMED_SENSOR): (C, "the cab reports a sensor fault"),
    (F, Input.DISARMED_SENSOR): (F, "the cab reports a sensor fault; the fault stays latched"),
    (H, Input.DISARMED_CAB_WATCHDOG): (H, "cab watchdog tripped: holding re-arms it"),
    (R, Input.DISARMED_CAB_WATCHDOG): (H, "cab watchdog tripped: holding re-arms it"),
    (D, Input.DISARMED_CAB_WATCHDOG): (D, "cab watchdog tripped while done"),
    (F, Input.DISARMED_CAB_WATCHDOG): (F, "cab watchdog tripped; the fault stays latched"),
    (W, Input.DISARMED_LINK_LOST): (W, "disarmed by the link loss"),
    (D, Input.DISARMED_LINK_LOST): (D, "disarmed by the link loss while done"),
    (F, Input.DISARMED_LINK_LOST): (F, "disarmed by the link loss; the fault stays latched"),
    # --- each accepted state, classified
    (H, Input.STATE_ESTOP): (E, "state reports emergency stop"),
    (R, Input.STATE_ESTOP): (E, "state reports emergency stop"),
    (D, Input.STATE_ESTOP): (E, "state reports emergency stop"),
    (F, Input.STATE_ESTOP): (E, "state reports emergency stop"),
    (C, Input.STATE_ESTOP): (E, "state reports emergency stop"),
    (E, Input.STATE_ESTOP): (E, "emergency stop active"),
    (H, Input.STATE_CAB_FAULT): (C, "state reports a cab sensor fault"),
    (R, Input.STATE_CAB_FAULT): (C, "state reports a cab sensor fault"),
    (D, Input.STATE_CAB_FAULT): (C, "state reports a cab sensor fault"),
    (F, Input.STATE_CAB_FAULT): (F, "cab sensor fault; the fault stays latched"),
    (C, Input.STATE_CAB_FAULT): (C, "cab sensor fault active"),
    (E, Input.STATE_CAB_FAULT): (C, "e-stop released; the cab reports a sensor fault"),
    (H, Input.SENSOR_FAULT): (F, "implausible measurement"),
    (R, Input.SENSOR_FAULT): (F, "implausible measurement"),
    (D, Input.SENSOR_FAULT): (F, "implausible measurement"),
    (C, Input.SENSOR_FAULT): (F, "implausible measurement"),
    (F, Input.SENSOR_FAULT): (F, "implausible measurement; the fault stays latched"),
    (E, Input.SENSOR_FAULT): (E, "implausible measurement during e-stop"),
    (H, Input.STATE_ENABLE_OFF): (H, "waiting for operator enable"),
    (R, Input.STATE_ENABLE_OFF): (H, "operator enable off: trajectory clock stopped"),
    (D, Input.STATE_ENABLE_OFF): (D, "done: holding"),
    (F, Input.STATE_ENABLE_OFF): (H, "fault acknowledged: operator enable off"),
    (C, Input.STATE_ENABLE_OFF): (H, "cab sensor fault cleared"),
    (E, Input.STATE_ENABLE_OFF): (H, "e-stop released"),
    (H, Input.STATE_ARMING): (H, "arming"),
    (R, Input.STATE_ARMING): (H, "link not armed: trajectory clock stopped"),
    (D, Input.STATE_ARMING): (D, "done: holding"),
    (F, Input.STATE_ARMING): (F, "fault latched: release enable to acknowledge"),
    (C, Input.STATE_ARMING): (H, "cab sensor fault cleared: re-arming"),
    (E, Input.STATE_ARMING): (H, "e-stop released: re-arming"),
    (H, Input.STATE_ARMED): (R, "armed: driving"),
    (R, Input.STATE_ARMED): (R, "driving"),
    (D, Input.STATE_ARMED): (D, "done: holding"),
    (F, Input.STATE_ARMED): (F, "fault latched: release enable to acknowledge"),
    # --- the controller's own inputs
    **{(s, Input.TICK_OVERRUN): (s, "tick overrun (holding anyway)") for s in _HOLDING_ANYWAY},
    (R, Input.TICK_OVERRUN): (F, "tick overrun"),
    **{(s, Input.MODEL_FAULT): (s, "model output rejected") for s in _HOLDING_ANYWAY},
    (R, Input.MODEL_FAULT): (R, "model output rejected: PD takes over"),
    (R, Input.START_TIMEOUT): (F, "commanded but never moved: hydraulic fault"),
    (R, Input.MOTION_FAULT): (F, "not moving as commanded: sensor or hydraulic fault"),
    (R, Input.TASK_FINISHED): (D, "task finished: holding"),
    (W, Input.RESET): (W, "reset: no stream yet"),
    (H, Input.RESET): (H, "reset"),
    (R, Input.RESET): (H, "reset: the task restarts once re-armed"),
    (D, Input.RESET): (H, "reset: the task restarts once re-armed"),
    (F, Input.RESET): (H, "fault reset: re-arming"),
    (C, Input.RESET): (C, "reset ignored: the cab reports a sensor fault"),
    (E, Input.RESET): (E, "reset ignored: emergency stop"),
}
"""(state, input) -> (next state, reason). Every pair that can happen; nothing else."""

# Inputs after which the re-arm count starts again from zero.
_ESTOP_BIT: Final = int(StatusBits.EMERGENCY_STOP)
_SENSOR_FAULT_BIT: Final = int(StatusBits.SENSOR_FAULT)
_ENABLE_BIT: Final = int(StatusBits.OPERATOR_ENABLE)
_RESTART_COUNT: Final = frozenset(
    {
        Input.STREAM_STARTED,
        Input.LINK_LOST,
        Input.LINK_RESUMED,
        Input.STATE_ESTOP,
        Input.STATE_CAB_FAULT,
        Input.SENSOR_FAULT,
        Input.STATE_ENABLE_OFF,
        Input.START_TIMEOUT,
        Input.MOTION_FAULT,
        Input.TICK_OVERRUN,
        Input.RESET,
    }
)
# Inputs after which the link is no longer armed.
_DISARMING: Final = frozenset(
    {
        Input.STREAM_STARTED,
        Input.LINK_LOST,
        Input.DISARMED_ENABLE,
        Input.DISARMED_ESTOP,
        Input.DISARMED_SENSOR,
        Input.DISARMED_CAB_WATCHDOG,
        Input.DISARMED_LINK_LOST,
    }
)

_DISARM_INPUT: Final[Mapping[DisarmCause, Input]] = {
    DisarmCause.ENABLE_RELEASED: Input.DISARMED_ENABLE,
    DisarmCause.EMERGENCY_STOP: Input.DISARMED_ESTOP,
    DisarmCause.SENSOR_FAULT: Input.DISARMED_SENSOR,
    DisarmCause.CAB_WATCHDOG: Input.DISARMED_CAB_WATCHDOG,
    DisarmCause.LINK_LOST: Input.DISARMED_LINK_LOST,
}


class Row(NamedTuple):
    state: State
    input: Input
    next: State
    reason: str


def transition_rows() -> list[Row]:
    """The table as rows, in state then input order (for docs, drawings and tests)."""
    order_s, order_i = list(State), list(Input)
    rows = [Row(s, i, n, r) for (s, i), (n, r) in TABLE.items()]
    return sorted(rows, key=lambda row: (order_s.index(row.state), order_i.index(row.input)))


def table_markdown() -> str:
    """The table as a Markdown table."""
    lines = ["| state | input | next | reason |", "| --- | --- | --- | --- |"]
    lines += [f"| {r.state} | {r.input} | {r.next} | {r.reason} |" for r in transition_rows()]
    return "\n".join(lines)


def table_dot() -> str:
    """The state changes as a Graphviz digraph (self-loops left out)."""
    edges: dict[tuple[State, State], list[str]] = {}
    for r in transition_rows():
        if r.state is not r.next:
            edges.setdefault((r.state, r.next), []).append(str(r.input))
    lines = ["digraph supervisor {", "  rankdir=LR;"]
    for (a, b), inputs in edges.items():
        label = "\\n".join(inputs)
        lines.append(f'  "{a}" -> "{b}" [label="{label}"];')
    lines.append("}")
    return "\n".join(lines)


@dataclass(frozen=True, slots=True)
class Transition:
    """What one input did: log ``reason`` (and ``detail``) whenever ``changed``."""

    previous: State
    state: State
    input: Input
    reason: str
    detail: str = ""

    @property
    def changed(self) -> bool:
        return self.previous is not self.state

    def entered(self, state: State) -> bool:
        return self.changed and self.state is state

    def left(self, state: State) -> bool:
        return self.changed and self.previous is state


class Supervisor:
    """The supervisor state machine (see the module docstring).

    Parameters:
        rearm_count: consecutive good states (enable held, no fault of any kind) needed before
            driving again, counted by the supervisor on top of the link's own arming count,
            so faults only the controller sees also need them (default 20, PROTOCOL.md).
    """

    def __init__(self, rearm_count: int = 20) -> None:
        if rearm_count < 1:
            raise ValueError(f"rearm_count must be >= 1, got {rearm_count}")
        self.rearm_count = rearm_count
        self._state = State.START
        self._streak = 0
        self._armed = False
        self._model_ok = True
        self._last_state_transition: Transition | None = None  # (handle_state's)

    @property
    def state(self) -> State:
        return self._state

    @property
    def good_streak(self) -> int:
        """Consecutive good states counted towards re-arming (saturates at rearm_count)."""
        return self._streak

    @property
    def model_ok(self) -> bool:
        """False after a ModelFault, until Reset."""
        return self._model_ok

    def command_mode(self, armed: bool | None = None) -> Mode:
        """``drive`` only while RUNNING and the link is armed (``armed``; default: as the last
        state said), else ``hold``. Real-time path."""
        armed = self._armed if armed is None else armed
        return Mode.DRIVE if self._state is State.RUNNING and armed else Mode.HOLD

    def classify(self, event: SupervisorInput) -> tuple[Input, str]:
        """The table input an event stands for, with a detail text (pure: no state change
        except through :meth:`handle`)."""
        return self._classify(event, self._streak)[:2]

    def _classify(  # noqa: PLR0911 (one return per input kind reads best)
        self, event: SupervisorInput, streak: int
    ) -> tuple[Input, str, int]:
        """(input, detail, the re-arm count after it)."""
        if isinstance(event, StateAccepted):
            event = StateReceived(event.state.status, event.armed)
        match event:
            case StateReceived(status=status, armed=armed, issues=issues):
                return self._classify_state(status, armed, issues, streak)
            case Ready():
                return Input.READY, "", streak
            case StreamStarted(epoch=epoch, previous_epoch=previous):
                return Input.STREAM_STARTED, f"epoch {epoch} (previous {previous})", 0
            case LinkLost(silent_since=since):
                return Input.LINK_LOST, f"silent since {since:.3f} s", 0
            case LinkResumed(silent_for=gap):
                return Input.LINK_RESUMED, f"after {gap:.3f} s", 0
            case Armed():
                return Input.ARMED, "", streak
            case Disarmed(cause=cause):
                return _DISARM_INPUT[cause], "", streak
            case SensorFault(issues=issues):
                return Input.SENSOR_FAULT, "; ".join(issues), 0
            case TickOverrun(duration=duration, budget=budget, recent=recent, window=window):
                detail = f"{duration * 1e3:.2f} ms > {budget * 1e3:.2f} ms"
                if recent > 1:
                    detail += f" ({recent} overruns in {window} ticks)"
                return Input.TICK_OVERRUN, detail, 0
            case ModelFault(detail=detail):
                return Input.MODEL_FAULT, detail, streak
            case StartTimeout(waited=waited):
                return Input.START_TIMEOUT, f"after {waited:.2f} s", 0
            case MotionFault(detail=detail):
                return Input.MOTION_FAULT, detail, 0
            case TaskFinished():
                return Input.TASK_FINISHED, "", streak
            case Reset(reason=reason):
                return Input.RESET, reason, 0
        raise SupervisorError(f"not a supervisor input: {event!r}")

    def _classify_state(
        self, status: StatusBits, armed: bool, issues: tuple[str, ...], streak: int
    ) -> tuple[Input, str, int]:
        """:meth:`_classify` of ``StateReceived(status, armed, issues)``."""
        bits = int(status)  # int arithmetic: an IntFlag operation builds a flag object
        if bits & _ESTOP_BIT:
            return Input.STATE_ESTOP, "", 0
        if bits & _SENSOR_FAULT_BIT:
            return Input.STATE_CAB_FAULT, "", 0
        if issues:
            return Input.SENSOR_FAULT, "; ".join(issues), 0
        if not bits & _ENABLE_BIT:
            return Input.STATE_ENABLE_OFF, "", 0
        streak = min(streak + 1, self.rearm_count)
        if armed and streak >= self.rearm_count:
            return Input.STATE_ARMED, "", streak
        return Input.STATE_ARMING, f"{streak}/{self.rearm_count}", streak

    def _step(self, kind: Input, streak: int) -> tuple[State, str]:
        """Move by :data:`TABLE` on ``kind`` (the arming streak after it: ``streak``); the
        previous state and the row's reason. Raises :class:`SupervisorError`, leaving
        everything unchanged, for a pair that is not in the table."""
        row = TABLE.get((self._state, kind))
        if row is None:
            raise SupervisorError(f"input {kind} is not expected in state {self._state}")
        previous = self._state
        self._state, reason = row
        self._streak = 0 if kind in _RESTART_COUNT else streak
        return previous, reason

    def handle_state(
        self, status: StatusBits, armed: bool, issues: tuple[str, ...] = ()
    ) -> Transition:
        """``handle(StateReceived(status, armed, issues))`` without the event object: the
        loop's call every tick. A transition equal to the last one this method returned is
        that object again (transitions are immutable: nothing can tell them apart).
        Real-time path."""
        kind, detail, streak = self._classify_state(status, armed, issues, self._streak)
        previous, reason = self._step(kind, streak)
        self._armed = armed
        last = self._last_state_transition
        if (
            last is not None
            and last.input is kind
            and last.previous is previous
            and last.state is self._state
            and last.reason is reason
            and last.detail == detail
        ):
            return last
        self._last_state_transition = transition = Transition(
            previous, self._state, kind, reason, detail
        )
        return transition

    def handle(self, event: SupervisorInput) -> Transition:
        """Apply one input; return the transition (log its reason when it changed the state).

        Raises :class:`SupervisorError`, leaving everything unchanged, for a pair that is not
        in :data:`TABLE`. Real-time path.
        """
        kind, detail, streak = self._classify(event, self._streak)
        previous, reason = self._step(kind, streak)
        if isinstance(event, StateAccepted | StateReceived):
            self._armed = event.armed
        elif kind in _DISARMING:
            self._armed = False
        if kind is Input.MODEL_FAULT:
            self._model_ok = False
        elif kind is Input.RESET:
            self._model_ok = True
        return Transition(previous, self._state, kind, reason, detail)
