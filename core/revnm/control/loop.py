"""The control loop: one accepted state in, one command decision out (sans-IO).

:class:`ControlLoop` composes the control layer so the daemon's asyncio shell only moves
bytes and reads clocks::

    events = link.receive_datagram(data, now)
    for event in events:
        if isinstance(event, StateAccepted):
            tick = loop.on_state(event)                 # real-time path
            send(link.command_for(event.state, tick.mode, tick.u, now))
            telemetry.write(tick.record())
        elif not isinstance(event, Dropped):
            for tr in loop.handle(event): log(tr)       # StreamStarted, Armed, LinkLost ...
    # and from handle_timer(now): loop.handle(LinkLost / Disarmed); send SendHold datagrams

Per accepted state, in order:

1. the measurement: angles from the state, rates and accelerations from the estimator
   (:mod:`revnm.control.estimation`);
2. the plausibility checks (:mod:`revnm.control.checks`), then the supervisor
   (:mod:`revnm.control.supervisor`) with the state's status, the link's ``armed`` and the
   issues found;
3. on entering RUNNING (first time, or after any hold): the limiter counts its slew limit from
   the cab's applied command, the controller and start logic are reset, and the plan is made:
   the task preceded by an approach from where the machine stands; after a hold, the clock
   resumes where it stopped, or, when the machine is farther than ``resume_tolerance`` from
   the reference there, a new approach leads back to it (:func:`resume_plan`);
4. while RUNNING: the start logic caps the clock (:mod:`revnm.control.start_logic`), the
   motion monitor checks that the machine follows (:mod:`revnm.control.motion_monitor`: a
   stuck sensor or valve, a failed pump; MotionFault), the clock advances on the state's
   ``t`` (:mod:`revnm.control.clock`), the reference is sampled and time-scaled by the clock
   rate, the controller computes the command, the limiter shapes it; past the plan's end the
   supervisor is told TaskFinished;
5. the command mode: ``drive`` only while RUNNING on an armed link.

Not real-time: construction, :meth:`ControlLoop.from_config`, and the planning on entering
RUNNING (a few closed-form segments, no search). Everything else here is real-time path.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from revnm._frozen import constructor
from revnm.commissioning import Commissioning
from revnm.config import Section
from revnm.control._floats import floats
from revnm.control.checks import CheckLimits, SensorChecker
from revnm.control.clock import PauseReason, TrajectoryClock
from revnm.control.controllers import (
    Controller,
    ControlOutput,
    DeadZoneCompensatedPD,
    controller_from_config,
    joint_directions,
)
from revnm.control.derived import DerivedDefaults, derive_defaults, start_max_lead
from revnm.control.estimation import DerivativeEstimator, Measurement, MeasurementFilter
from revnm.control.learning import LearnedFeedforward
from revnm.control.limits import CommandLimiter, LimitedCommand
from revnm.control.motion_monitor import MotionLimits, MotionMonitor
from revnm.control.probe import probe_from_config
from revnm.control.start_logic import StartConfig, StartLogic, StartStatus
from revnm.control.supervisor import (
    ModelFault,
    Reset,
    StartTimeout,
    State,
    StateReceived,
    Supervisor,
    SupervisorInput,
    TaskFinished,
    Transition,
)
from revnm.control.trajectory import (
    ApproachLimits,
    Reference,
    Trajectory,
    resume_plan,
    sample_time_scaled,
    task_from_config,
    with_approach,
)
from revnm.kinematics import Kinematics
from revnm.machine import MachineDescription
from revnm.protocol.events import LinkLost, LinkResumed, StateAccepted, StreamStarted
from revnm.protocol.messages import Mode, StatusBits

__all__ = [
    "RECORD_FIELDS",
    "ControlLoop",
    "LoopSettings",
    "StageTimer",
    "TickResult",
    "joint_floats",
]

FloatArray = np.ndarray
StageTimer = Callable[[str], None]
"""``timer(stage)``: called at the end of each stage of a tick (the shell reads the clock)."""


@dataclass(frozen=True)
class LoopSettings:
    """approach: limits of approach segments; resume_tolerance: rad, farthest joint error at
    which a resume continues the plan without a new approach; resume_ramp: s, ramp-in of
    the rest of the plan after such an approach."""

    approach: ApproachLimits
    resume_tolerance: float = 0.02
    resume_ramp: float = 1.0


@dataclass(frozen=True, slots=True)
class TickResult:
    """One tick's decision and everything that led to it (telemetry: :meth:`record`).

    mode: the command mode to send; u: joint -> command for ``drive``, None for ``hold``.
    The other fields are None on ticks that did not drive the controller (not RUNNING).
    """

    mode: Mode
    u: Mapping[str, float] | None
    state: State
    transitions: tuple[Transition, ...]
    measurement: Measurement
    issues: tuple[str, ...]
    tau: float
    clock_rate: float
    reference: Reference | None = None
    output: ControlOutput | None = None
    limited: LimitedCommand | None = None
    start: StartStatus | None = None

    def record(self, joints: tuple[str, ...]) -> dict[str, float | str]:
        """A flat record (str -> float or str) for the telemetry file. Not real-time: the
        daemon calls it in its telemetry thread, which is why nothing a TickResult refers to
        (arrays included) is changed after the tick that made it."""
        rec: dict[str, float | str] = dict(zip(RECORD_FIELDS, self.fields(joints), strict=True))
        joints = tuple(joints)
        for name, values in self.joint_values():
            keys = _keys(name, joints)
            rec.update(zip(keys, joint_floats(values, len(keys)), strict=True))
        if self.reference is not None and self.reference.p is not None:
            rec["p_ref.x"], rec["p_ref.y"] = (float(v) for v in self.reference.p)
        return rec

    def fields(self, joints: tuple[str, ...]) -> tuple[float | str, ...]:
        """The values of :data:`RECORD_FIELDS`, in that order (:meth:`record`)."""
        m, start = self.measurement, self.start
        return (
            m.t,
            str(self.state),
            str(self.mode),
            self.tau,
            self.clock_rate,
            "" if start is None else str(start.phase),
            0.0 if start is None else start.time_in_phase,
            "" if self.limited is None else ",".join(self.limited.active(joints)),
            "; ".join(self.issues),
            "; ".join(
                f"{tr.previous}->{tr.state}: {tr.reason}" for tr in self.transitions if tr.changed
            ),
        )

    def joint_values(self) -> list[tuple[str, Any]]:
        """(name, per-joint values) of everything per joint :meth:`record` carries (keys
        ``<name>.<joint>``), in its order: the measurement, the reference, the controller's
        request, components and observations, the limited command."""
        m = self.measurement
        per_joint: list[tuple[str, Any]] = [("q", m.q), ("qd", m.qd), ("u_applied", m.u_applied)]
        if self.reference is not None:
            per_joint += [("q_ref", self.reference.q), ("qd_ref", self.reference.qd)]
        if self.output is not None:
            per_joint.append(("u_requested", self.output.u))
            per_joint += self.output.components.items()
            per_joint += self.output.observations.items()
        if self.limited is not None:
            per_joint.append(("u", self.limited.u))
        return per_joint


_tick_result = constructor(TickResult)  # (the tick's result, built through its slots)

RECORD_FIELDS = (
    "t", "state", "mode", "tau", "clock_rate", "start_phase", "start_time",
    "limits", "issues", "transitions",
)  # fmt: skip
"""The keys of :meth:`TickResult.record` that are not per joint (:meth:`TickResult.fields`)."""


def joint_floats(values: Any, n: int) -> list[float]:
    """The first ``n`` of per-joint ``values`` as Python floats (the values of numpy arrays
    of any float type); fewer than ``n`` raise ValueError."""
    if type(values) is np.ndarray and values.shape == (n,) and values.dtype is _FLOAT64:
        return values.tolist()  # (the common case: n float64 values)
    array = np.asarray(values)
    out = array.tolist()[:n]
    if array.dtype != np.float64:  # (float64's tolist gives Python floats already)
        out = [float(v) for v in out]
    if len(out) != n:
        raise ValueError(f"{len(out)} values for {n} joints")
    return out


_FLOAT64 = np.dtype(np.float64)
_KEY_CACHE: dict[tuple[str, tuple[str, ...]], tuple[str, ...]] = {}


def _keys(name: str, joints: tuple[str, ...]) -> tuple[str, ...]:
    """The record keys ``<name>.<joint>`` of ``joints`` (built once per name and joints)."""
    found = _KEY_CACHE.get((name, joints))
    if found is None:
        found = _KEY_CACHE[(name, joints)] = tuple(f"{name}.{j}" for j in joints)
    return found


class ControlLoop:
    """See the module docstring. Parts left out are built from the machine with defaults."""

    def __init__(
        self,
        machine: MachineDescription,
        task: Trajectory,
        controller: Controller,
        *,
        limiter: CommandLimiter | None = None,
        start_logic: StartLogic | None = None,
        checker: SensorChecker | None = None,
        estimator: DerivativeEstimator | None = None,
        supervisor: Supervisor | None = None,
        clock: TrajectoryClock | None = None,
        settings: LoopSettings | None = None,
        motion_monitor: MotionMonitor | None = None,
        learned: LearnedFeedforward | None = None,
    ) -> None:
        self.machine = machine
        self.joints = machine.joint_names
        self.kin = Kinematics.from_machine(machine)
        n = len(self.joints)
        self.task = task
        self.controller = controller
        self.limiter = limiter or CommandLimiter.from_machine(machine)
        self.start_logic = start_logic or StartLogic(
            _dead_zone_for_start(machine, controller), joint_directions(self.kin)
        )
        self.motion_monitor = motion_monitor or MotionMonitor(self.joints)
        self.checker = checker or SensorChecker(
            self.kin, self.joints, period=machine.sampling_period
        )
        self.measurements = MeasurementFilter(
            self.joints,
            estimator or DerivativeEstimator(n, period=machine.sampling_period),
        )
        self.supervisor = supervisor or Supervisor()
        self.clock = clock or TrajectoryClock(max_step=5 * machine.sampling_period)
        self.settings = settings or LoopSettings(ApproachLimits.default(n))
        self.plan: Trajectory | None = None
        self._last_ref: tuple[Trajectory | None, float, FloatArray] = (None, 0.0, np.zeros(n))
        self._plan_duration: tuple[Trajectory | None, float] = (None, 0.0)
        self._t_last: float | None = None
        self.stage_timer: StageTimer | None = None
        self.learned = learned
        if learned is not None:
            learned.check_machine(machine)
        self._task_start: float | None = None  # plan time at which the task starts, s
        self.clock.pause(PauseReason.NOT_RUNNING)

    @classmethod
    def from_config(
        cls,
        data: Section | Mapping,
        machine: MachineDescription,
        *,
        source: str = "<control>",
        model: object | None = None,
        commissioning: Commissioning | None = None,
        learned: LearnedFeedforward | None = None,
    ) -> ControlLoop:
        """Build the loop from the daemon YAML's control section.

        Sub-sections (all but ``task`` and ``controller`` optional): ``task``
        (:func:`revnm.control.trajectory.task_from_config`), ``controller``
        (:func:`revnm.control.controllers.controller_from_config`), ``approach``
        (:meth:`ApproachLimits.from_config`), ``limits`` (:meth:`CommandLimiter.from_config`),
        ``start`` (:meth:`StartConfig.from_config`), ``checks`` (:meth:`CheckLimits.from_config`),
        ``monitor`` (:meth:`MotionLimits.from_config`),
        ``estimator`` (:meth:`DerivativeEstimator.from_config`), and the keys
        ``rearm_count`` (states), ``clock_ramp`` (s), ``resume_tolerance`` (rad),
        ``resume_ramp`` (s). ``model``: the deployed RevNM model the ``hybrid`` controller
        needs (:class:`revnm.control.hybrid.RevnmTerms`). ``learned``: a learned feedforward
        of this task (:mod:`revnm.control.learning`, the daemon's ``learned`` file), refused
        (ConfigError) unless learned with this ``controller`` section on this ``task``.

        Defaults under the explicit keys are the machine's
        (:func:`revnm.control.derived.derive_defaults` from the description and
        `commissioning`, the daemon's ``commissioning`` file): ``start``, ``checks`` and
        ``monitor``; with a commissioning file also the approach's ``max_rate``, the start
        logic's ``max_lead`` for the
        controller's gains (:func:`revnm.control.derived.start_max_lead`) and, for
        ``pd_compensated`` and ``hybrid``, the measured dead zones of the joints
        ``controller.dead_zone`` leaves out (with ``hysteresis`` 0: the measured breakaway
        holds it); without one, those the description tells (``hydraulics.valves``).
        """
        sec = data if isinstance(data, Section) else Section(data, source)
        if learned is not None:
            learned.check_config(sec.raw("controller"), sec.raw("task"))
        kin = Kinematics.from_machine(machine)
        joints, n, period = machine.joint_names, len(machine.joints), machine.sampling_period
        derived = derive_defaults(machine, commissioning)
        task = task_from_config(sec.section("task"), kin, joints)
        controller = _controller(sec, machine, derived, task, model)
        approach = ApproachLimits.from_config(sec.section("approach", None), joints)
        approach_raw = sec.raw("approach", None)
        if derived.approach_max_rate and not (
            isinstance(approach_raw, Mapping) and "max_rate" in approach_raw
        ):  # a slow machine's approach stays within what its joints can do
            rate = [derived.approach_max_rate[j] for j in joints]
            approach = replace(approach, max_rate=np.minimum(approach.max_rate, rate))
        limiter = CommandLimiter.from_config(sec.section("limits", None), machine)
        start_default = derived.start
        if derived.commissioned:
            share = controller.scale if isinstance(controller, DeadZoneCompensatedPD) else None
            lead = start_max_lead(derived, joints, controller.gains.kp, share)
            start_default = replace(start_default, max_lead=lead)
        start_cfg = StartConfig.from_config(sec.section("start", None), start_default)
        checks = CheckLimits.from_config(sec.section("checks", None), derived.checks)
        motion = MotionLimits.from_config(sec.section("monitor", None), derived.monitor)
        estimator = DerivativeEstimator.from_config(sec.section("estimator", None), n, period)
        settings = LoopSettings(
            approach,
            resume_tolerance=sec.number("resume_tolerance", 0.02, gt=0.0),
            resume_ramp=sec.number("resume_ramp", 1.0, ge=0.0),
        )
        supervisor = Supervisor(sec.integer("rearm_count", 20, ge=1))
        clock = TrajectoryClock(
            ramp_time=sec.number("clock_ramp", 1.0, gt=0.0), max_step=5 * period
        )
        sec.done()
        return cls(
            machine,
            task,
            controller,
            limiter=limiter,
            start_logic=StartLogic(
                _dead_zone_for_start(machine, controller, derived),
                joint_directions(kin),
                start_cfg,
            ),
            checker=SensorChecker(kin, joints, checks, period=period),
            estimator=estimator,
            supervisor=supervisor,
            clock=clock,
            settings=settings,
            motion_monitor=MotionMonitor(joints, motion),
            learned=learned,
        )

    @property
    def component_names(self) -> tuple[str, ...]:
        """The names of the command's components (telemetry columns): the controller's, and
        ``learned`` with a learned feedforward."""
        names = tuple(self.controller.component_names)
        return (*names, "learned") if self.learned is not None else names

    # --- inputs other than states ----------------------------------------------------------

    def handle(self, event: SupervisorInput) -> list[Transition]:
        """Feed a link event (not StateAccepted: use :meth:`on_state`) or an own input
        (Ready, TickOverrun, Reset, ...); return the transitions to log."""
        if isinstance(event, StateAccepted | StateReceived):
            raise TypeError("feed states through on_state() / on_measurement()")
        if isinstance(event, LinkLost):
            self.clock.pause(PauseReason.LINK_LOST)
        elif isinstance(event, LinkResumed | StreamStarted):
            self.clock.resume(PauseReason.LINK_LOST)
            if isinstance(event, StreamStarted):  # another cab run: no history carries over
                self.checker.reset()
                self.measurements.reset()
                self._t_last = None
        transition = self.supervisor.handle(event)
        if isinstance(event, Reset):
            self.plan = None  # the task starts over (with a new approach) when running again
        self._after(transition)
        return [transition]

    def set_task(self, task: Trajectory) -> None:
        """Replace the task; it starts (with a new approach) the next time RUNNING is entered."""
        self.task = task
        self.plan = None

    # --- one accepted state -----------------------------------------------------------------

    def set_stage_timer(self, timer: StageTimer | None) -> None:
        """Have ``timer(stage)`` called at the end of each stage of a tick (the daemon's
        per-stage profile, :mod:`revnm_daemon.stages`; the core reads no clock), here and in
        the controller if it has stages of its own (``stage_timer``); None: off."""
        self.stage_timer = timer
        if hasattr(self.controller, "stage_timer"):
            self.controller.stage_timer = timer

    def on_state(self, accepted: StateAccepted) -> TickResult:
        """One accepted state (and the link's ``armed``). Real-time path."""
        m = self.measurements.update_from_state(accepted.state)
        if self.stage_timer is not None:
            self.stage_timer("estimation")
        return self.on_measurement(m, accepted.state.status, accepted.armed)

    def measure(
        self,
        t: float,
        q: FloatArray,
        u_applied: FloatArray,
        pressures: FloatArray | None = None,
        supply_pressure: float | None = None,
        displacement: float | None = None,
    ) -> Measurement:
        """A measurement from arrays (in-process loops without messages). Real-time path."""
        return self.measurements.update(t, q, u_applied, pressures, supply_pressure, displacement)

    def on_measurement(self, m: Measurement, status: StatusBits, armed: bool) -> TickResult:
        """One tick from a measurement, the state's status bits and the link's ``armed``.

        Real-time path.
        """
        dt = self.machine.sampling_period if self._t_last is None else m.t - self._t_last
        self._t_last = m.t
        mark = self.stage_timer
        q = floats(m.q)  # (once: for the checks, start logic, monitor and limiter)
        issues = self.checker.check(m, q)
        if mark is not None:
            mark("checks")
        sup = self.supervisor
        was_running = sup.state is State.RUNNING
        transitions = [sup.handle_state(status, armed, issues)]  # = handle(StateReceived(...))
        self._after(transitions[-1])
        if mark is not None:
            mark("supervisor")
        if sup.state is not State.RUNNING:
            self.clock.update(m.t)  # paused: keeps its anchor, never catches up
            return self._result(m, transitions, issues)

        if not was_running:
            self._enter_running(m)
        assert self.plan is not None  # made on entering RUNNING
        # where the reference stands now (floats: what start logic and monitor compare; the
        # measurement's floats made once, for them and the limiter)
        q_ref = floats(self._q_ref(self.clock.tau))
        u_applied = floats(m.u_applied)
        lead = [a - b for a, b in zip(q_ref, q, strict=True)]
        start = self.start_logic.update(m.t, u_applied, floats(m.qd), lead)
        stopped = (
            StartTimeout(start.time_in_phase)
            if start.timed_out
            else self.motion_monitor.update(m.t, lead, start, u_applied)
        )
        if stopped is not None:  # the machine does not move as commanded: a latched fault
            transitions.append(sup.handle(stopped))
            self._after(transitions[-1])
            self.clock.update(m.t)
            return self._result(m, transitions, issues, start=start)

        tau = self.clock.update(m.t, start.clock_cap)
        reference = sample_time_scaled(self.plan, tau, self.clock.rate, self.clock.rate_dot)
        # the next tick's lead starts here (as floats when the reference has them)
        f = reference.as_floats
        self._last_ref = (self.plan, tau, reference.q if f is None else f[0])
        if mark is not None:
            mark("reference")
        output = self.controller.update(reference, m, dt, hold_integrators=start.hold_integrators)
        if self.learned is not None:
            output = self._with_learned(output, tau)
        if mark is not None:
            mark("controller")
        if output.fault is not None:
            transitions.append(sup.handle(ModelFault(output.fault)))
        limited = self.limiter.apply(output.u, q, dt)
        if np.count_nonzero(limited.invalid):  # (ndarray.any: a Python-level wrapper)
            transitions.append(sup.handle(ModelFault("controller output not finite")))
        if tau >= self._duration():
            transitions.append(sup.handle(TaskFinished()))
            self._after(transitions[-1])
        result = self._result(m, transitions, issues, reference, output, limited, start)
        if mark is not None:
            mark("limiting")
        return result

    # --- internals --------------------------------------------------------------------------

    def _duration(self) -> float:
        """The plan's duration (s), computed once per plan (a chain of properties)."""
        plan, duration = self._plan_duration
        if plan is not self.plan:
            duration = self.plan.duration
            self._plan_duration = (self.plan, duration)
        return duration

    def _q_ref(self, tau: float) -> FloatArray:
        """The plan's angles at ``tau`` (rad): the last tick's reference when it was sampled
        there (the clock has not moved since; time scaling leaves q alone), else sampled.
        Real-time path."""
        plan, at, q = self._last_ref
        if plan is self.plan and at == tau:
            return q
        return self.plan.sample(tau).q

    def _with_learned(self, output: ControlOutput, tau: float) -> ControlOutput:
        """``output`` plus the learned feedforward at this tick's task time (component
        ``learned``): none on the approach, after a re-planned resume (task time unknown) or
        when the model output was rejected (the PD fallback). Real-time path."""
        assert self.learned is not None
        start = self._task_start
        if start is None or output.fault is not None:
            du = [0.0] * len(self.joints)
        else:
            du = self.learned.at(tau - start)
        return replace(
            output,
            u=output.u + du,
            components={**output.components, "learned": np.array(du)},
        )

    def _after(self, transition: Transition) -> None:
        if transition.left(State.RUNNING):
            self.clock.pause(PauseReason.NOT_RUNNING)

    def _enter_running(self, m: Measurement) -> None:
        """Resume rule and planning (not real-time: runs once per start or resume)."""
        self.limiter.reset(m.u_applied)
        self.controller.reset()
        self.start_logic.reset()
        self.motion_monitor.reset()
        settings = self.settings
        if self.plan is None:
            self.plan = with_approach(self.kin, self.task, m.q, settings.approach)
            self._task_start = self.plan.duration - self.task.duration
            self.clock.reset(0.0)
        else:
            tau = self.clock.tau
            if float(np.max(np.abs(self.plan.sample(tau).q - m.q))) > settings.resume_tolerance:
                self.plan = resume_plan(
                    self.kin, self.plan, tau, m.q, settings.approach, ramp=settings.resume_ramp
                )
                self._task_start = None  # the new plan's time is not the task's
                self.clock.reset(0.0)
        self.clock.resume(PauseReason.NOT_RUNNING)

    def _result(
        self,
        m: Measurement,
        transitions: list[Transition],
        issues: tuple[str, ...],
        reference: Reference | None = None,
        output: ControlOutput | None = None,
        limited: LimitedCommand | None = None,
        start: StartStatus | None = None,
    ) -> TickResult:
        mode = self.supervisor.command_mode()
        u = None
        if mode is Mode.DRIVE and limited is not None:
            u = dict(zip(self.joints, limited.u.tolist(), strict=True))
        elif mode is Mode.DRIVE:  # cannot happen: RUNNING always computes a command
            mode = Mode.HOLD
        return _tick_result(  # = TickResult(mode, u, state, ...), in its field order
            mode,
            u,
            self.supervisor.state,
            tuple(transitions),
            m,
            issues,
            self.clock.tau,
            self.clock.rate,
            reference,
            output,
            limited,
            start,
        )


def _controller(
    sec: Section,
    machine: MachineDescription,
    derived: DerivedDefaults,
    task: Trajectory,
    model: object | None,
) -> Controller:
    """The ``controller`` section's controller: the open-loop ``probe`` of identification
    (:mod:`revnm.control.probe`, held at the task's start pose) or a tracking controller
    (:func:`revnm.control.controllers.controller_from_config`)."""
    raw = sec.raw("controller")
    if isinstance(raw, Mapping) and raw.get("kind") == "probe":
        return probe_from_config(sec.section("controller"), machine, task.start_q)
    # the compensating kinds' dead zones default to the commissioning's measured ones
    return controller_from_config(
        sec.section("controller"), machine, model=model, measured=derived.dead_zone or None
    )


def _dead_zone_for_start(
    machine: MachineDescription, controller: Controller, derived: DerivedDefaults | None = None
) -> FloatArray:
    """Dead zones (n, 2), command units, the start logic calls "commanded" beyond: the
    compensator's, else the commissioning's (measured), else the description's
    ``hydraulics.valves`` (told by the valve's data sheet), else none (zeros)."""
    if isinstance(controller, DeadZoneCompensatedPD):
        return controller.params.dead_zone
    if derived is not None and derived.dead_zone:
        return derived.dead_zone_array(machine.joint_names)
    told = machine.hydraulics.valves if machine.hydraulics is not None else None
    if told is not None:
        return np.array([v.dead_zone for v in told], float)
    return np.zeros((len(machine.joints), 2))
