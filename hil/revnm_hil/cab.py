"""The emulated cab computer with the machine behind it (sans-IO): `CabRig`.

It joins the plant (`revnm_hil.plant`), the cab's end of the protocol (`revnm.protocol.CabLink`),
the fault scenario (network, sensors, valve, pump) and the record. Nothing here reads a clock
or touches a socket: the shells (`revnm_hil.service`, or a test with a fake clock) call it.

One sampling period k (sample instant ``t = t0 + k * period``):

1. `tick(now, wall)`: the scenario enters period k; the cab watchdog runs; the valve command
   ``u_k`` for the period is fixed (the last command the link applied, limited to the
   machine's ``command.max_abs``; neutral while tripped or holding, and while the e-stop is
   active or the operator enable is released: the cab's hardware interlock); the sensors are
   read at t (plant state x_k) through the sensor faults; a state datagram is built (unless
   the sensor bus is down) and offered to the uplink, which returns what to send now.
2. Commands arriving during the period go `accept(data, wall, now)` (through the downlink's
   faults) into the link.
3. `advance()`: the plant integrates x_k -> x_{k+1}: ``u_k`` for the first ``apply_delay``
   (the cab computer's relay latency, default 5 ms, a whole number of integration steps),
   then the command in force when `advance` is called (normally the answer to state k) for
   the rest of the period, with the valve / pump faults applied; k += 1. The state's ``u``
   reports ``u_k``, the command applied at the sample instant.

Real-time pacing calls `advance` ``apply_delay`` after the tick's deadline, so a command that
arrives later than that takes effect in the next period, as on the real cab computer;
lockstep calls it once the command answering the state has arrived (`answered`) or its wait
expired. The same sequence of commands therefore gives the same `advance` calls, hence the
same trajectory, in both modes, as long as real-time answers come within ``apply_delay``
(``late_answers`` in the snapshot counts the periods in which one did not).

What counts as the answer (lockstep waits for it): a decoded command acking the last state,
applied or refused by the link, or one the downlink's faults lost or garbled on the way (the
scenario ate it: the wait ends at once, counted in ``answers_lost``, never as a controller
timeout). `started` turns true at the controller's first answer: until then a lockstep
shell repeats the first state (`resend_state`) and does not advance (HIL.md, Pacing).

Clocks: `now` is the cab link's clock (watchdog, freshness): the wall clock in real time,
simulated time ``t`` in lockstep, so that a lockstep loop running faster than real time does
not trip the watchdog (the 250 ms are 5 periods of simulated time). `wall` is the shell's
monotonic clock, for network delays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Final

import numpy as np
import structlog

from revnm.machine import MachineDescription
from revnm.protocol import (
    CabLink,
    CabMode,
    CommandApplied,
    CommandMessage,
    DecodeError,
    DecodeReason,
    Dropped,
    DropReason,
    StatusBits,
    WatchdogCleared,
    WatchdogTripped,
    decode,
)
from revnm_hil.actuators import Actuators
from revnm_hil.faults import Component, Direction, FaultSpec, Scenario, sensor_channels
from revnm_hil.network import LinkChannel
from revnm_hil.plant import PlantParams, PlantState, initial_state, measure
from revnm_hil.record import Recorder
from revnm_hil.sensing import SensorChain, channel_ranges

__all__ = ["DROP_REASONS", "CabRig"]

DROP_REASONS: Final[tuple[str, ...]] = (
    *(r.value for r in DecodeReason),
    *(r.value for r in DropReason),
)
"""Every reason the cab link counts a dropped datagram under (record columns)."""
_MODE_CODE: Final = {CabMode.TRIPPED: 0, CabMode.HOLDING: 1, CabMode.DRIVING: 2}


APPLY_DELAY: Final = 0.005
"""s from the sample instant until the cab applies the command answering that state (the
cab computer relays a command as soon as it arrives; 5 ms covers loopback and a LAN)."""


class CabRig:
    """The cab computer and the machine (sans-IO). See the module docstring for one period.

    Parameters:
        machine: the machine description (with its ``plant`` part).
        epoch: this run's epoch (random, from the shell).
        seed: run seed: sensor noise and every fault draw.
        q0: initial joint angles, rad, in ``machine.joint_names`` order.
        watchdog: cab watchdog time, s of the link clock.
        key: HMAC key (>= 16 bytes) or None.
        faults: the fault scenario.
        operator_enable, estop: initial state of the two operator bits.
        t0: sample instant of period 0, s (the wall clock at start in real time, 0 in lockstep).
        recorder: where rows go, or None.
        params: plant parameters (default: from the machine).
    """

    def __init__(
        self,
        machine: MachineDescription,
        *,
        epoch: int,
        seed: int = 0,
        q0: Sequence[float] | np.ndarray | None = None,
        watchdog: float = 0.25,
        key: bytes | None = None,
        faults: Sequence[FaultSpec] = (),
        operator_enable: bool = False,
        estop: bool = False,
        t0: float = 0.0,
        recorder: Recorder | None = None,
        params: PlantParams | None = None,
        log: Any = None,
        apply_delay: float = APPLY_DELAY,
    ) -> None:
        self.machine = machine
        self.params = params or PlantParams.from_machine(machine)
        self.joints: tuple[str, ...] = machine.joint_names
        self.period: float = machine.sampling_period
        self.seed = seed
        self.t0 = t0
        self.log = log if log is not None else structlog.get_logger("revnm_hil.cab")
        self.link = CabLink(self.joints, epoch, watchdog=watchdog, key=key)
        self._key = key
        self.scenario = Scenario(faults, self.period, seed)
        self.uplink = LinkChannel(Direction.STATE, self.scenario, seed)
        self.downlink = LinkChannel(Direction.COMMAND, self.scenario, seed)
        self.actuators = Actuators(self.params, self.scenario)
        self._dropouts = [f.index for f in self.scenario.of(Component.SENSORS)]
        self._max_abs = machine.command.max_abs
        steps = self.params.steps_per_period
        self.apply_delay_steps = min(steps, max(0, round(apply_delay / self.params.step)))
        self.apply_delay = self.apply_delay_steps * self.params.step  #: s, as integrated

        q0 = np.zeros(len(self.joints)) if q0 is None else np.asarray(q0, dtype=float)
        self.state: PlantState = initial_state(self.params, q0)
        self.actuators.warm_up(self.state)
        low, high = channel_ranges(self.joints, self.params.q_min, self.params.q_max)
        self.channels = sensor_channels(self.joints)
        self.sensors = SensorChain(
            self.joints, low, high, self.scenario, seed, self._read_sensors(0)
        )
        self.recorder = recorder

        self.k = 0  #: sample index of the plant state (the next tick's period)
        self.operator_enable = operator_enable
        self.estop = estop
        self.u = np.zeros(len(self.joints))  #: valve command of the current period
        self.status = 0  #: status bits of the last state built
        self.stopped = False
        # counters (cumulative)
        self.states_sent = 0
        self.received = 0
        self.applied = 0
        self.lockstep_timeouts = 0  #: lockstep waits that expired: the controller was silent
        self.answers_lost = 0  #: answers (or states) the scenario's network faults spoiled
        self.start_resends = 0  #: copies of the first state re-sent before the first answer
        self.late_answers = 0  #: periods integrated before the answer to their state came
        self.first_late_answer_k: int | None = None  #: the first such period
        self.overruns = 0
        # lockstep bookkeeping: does the command answering the last state exist yet?
        self.answered = True
        self.expects_answer = False
        self.started = False  #: the controller has answered a state (lockstep's clock runs)
        self.first_answer_k: int | None = None  #: period of that first answer
        self.answer_held = False  #: the answer to the last state is held by a network delay
        self.state_built = False  #: the last tick built a state datagram (no dropout)
        self._last_ack: tuple[int, int] | None = None
        self._last_datagram: bytes | None = None  # the last state datagram built (resends)
        self.state_garbled = False  #: the uplink's faults garbled the last state
        self._neutral = dict.fromkeys(self.joints, 0.0)

    # --- clocks ---

    @property
    def t(self) -> float:
        """Sample instant of period k, s (the `t` of its state)."""
        return self.t0 + self.k * self.period

    @property
    def sim_time(self) -> float:
        """Simulated time of period k, s since period 0 (the scenario's clock)."""
        return self.k * self.period

    # --- the period ---

    def tick(
        self, now: float, wall: float, deadline: float | None = None, *, skipped: bool = False
    ) -> list[bytes]:
        """Serve period k: watchdog, valve command, sensors, state; return datagrams to send.

        `deadline` (wall, s) is the tick's due time in real time (for the lateness column);
        `skipped` serves an overrun tick: the watchdog and the valve command are updated,
        but no sensor is read and no state is sent.
        Real-time path.
        """
        k = self.k
        opened, closed = self.scenario.update(k)
        for fault in opened:
            self.log.info("fault_started", fault=fault.name, k=k, t=self.sim_time)
        for fault in closed:
            self.log.info("fault_ended", fault=fault.name, k=k, t=self.sim_time)
        self._handle_events(self.link.handle_timer(now))
        self.u = self._valve_command()
        self.expects_answer = False
        self.answered = True
        self.answer_held = False
        self.state_garbled = False
        self.state_built = False
        datagram: bytes | None = None
        values: np.ndarray | None = None
        if not skipped:
            values, invalid = self.sensors.process(self._read_sensors(k), k)
            self.status = (
                (StatusBits.OPERATOR_ENABLE if self.operator_enable else 0)
                | (StatusBits.EMERGENCY_STOP if self.estop else 0)
                | (StatusBits.SENSOR_FAULT if invalid else 0)
            )
            if not any(self.scenario.active[i] for i in self._dropouts):
                datagram = self._state_datagram(values, now)
        else:
            self.overruns += 1
        copies: list[bytes] = []
        if datagram is not None:
            self.state_built = True
            before = self.uplink.pending()
            garbled = self.uplink.counters.corrupted
            copies = self.uplink.transmit(datagram, wall)
            # Lockstep waits only for a state on its way (sent now, or held by a delay). A
            # garbled one, when signed, cannot pass the controller's HMAC check: no answer
            # comes; unsigned it may still decode (nothing authenticates it): waited for.
            self.state_garbled = self.uplink.counters.corrupted > garbled
            on_its_way = bool(copies) or self.uplink.pending() > before
            self.expects_answer = on_its_way and not (self.state_garbled and self._key)
            self.answered = not self.expects_answer
        if self.recorder is not None:  # after the uplink: the row counts this state's fate
            lateness = math.nan if deadline is None else wall - deadline
            self.recorder.append(self._row(wall, lateness, datagram is not None, skipped, values))
        return copies

    def advance(self) -> None:
        """Integrate the plant over period k: ``u_k`` for ``apply_delay``, then the command in
        force now (see the module docstring); k += 1. Real-time path."""
        head = self.apply_delay_steps
        tail = self.params.steps_per_period - head
        if not self.answered:  # real time: the answer missed apply_delay (or never came)
            self.late_answers += 1
            if self.first_late_answer_k is None:
                self.first_late_answer_k = self.k
        answer = self._valve_command()
        if tail and not np.array_equal(answer, self.u):
            if head:
                self.state = self.actuators.advance(self.state, self.u, steps=head)
            self.state = self.actuators.advance(self.state, answer, steps=tail)
        else:
            self.state = self.actuators.advance(self.state, self.u)
        self.k += 1

    def skip(self, now: float, wall: float, deadline: float | None = None) -> None:
        """An overrun: period k passes without a state (the plant still moves)."""
        self.tick(now, wall, deadline, skipped=True)
        self.advance()

    def note_lost_answer(self) -> bool:
        """Lockstep: the wait for the answer to the last state expired. True when that is the
        controller's silence (counted in ``lockstep_timeouts``); False when the uplink had
        garbled the state (the scenario's: counted in ``answers_lost``)."""
        self.answered = True
        if self.state_garbled:
            self.answers_lost += 1
            return False
        self.lockstep_timeouts += 1
        return True

    def resend_state(self) -> bytes | None:
        """The last state datagram again, byte for byte (same seq: the controller accepts one
        copy and drops the rest as duplicates), for a lockstep shell waiting for the
        controller's first answer; None once it came. Not through the network faults: the
        first copy had its draw, and the bench waiting for a controller to start is no part
        of the run's network."""
        if self.started or self._last_datagram is None:
            return None
        self.start_resends += 1
        return self._last_datagram

    # --- commands in ---

    def accept(self, data: bytes, wall: float, now: float) -> None:
        """A datagram arrived from the network: through the downlink faults into the link.

        While the answer to the last state is awaited, a datagram the faults lost, garbled or
        held is decoded as sent (the cab's own emulation knows what it spoiled): the answer
        lost or garbled ends the wait (``answers_lost``), one held marks `answer_held`."""
        counters = self.downlink.counters
        spoiled = counters.lost + counters.corrupted
        held = self.downlink.pending()
        for copy in self.downlink.transmit(data, wall):
            self.receive(copy, now)
        if self.answered and self.started:
            return
        if counters.lost + counters.corrupted > spoiled:
            if self._answers_last_state(data):
                self.answers_lost += 1
                self._note_answer()
        elif self.downlink.pending() > held and self._answers_last_state(data):
            self.answer_held = True

    def deliver(self, wall: float, now: float) -> None:
        """Held (delayed) downlink datagrams whose time has come go into the link."""
        for copy in self.downlink.due(wall):
            self.receive(copy, now)

    def receive(self, data: bytes, now: float) -> None:
        """Hand one datagram to the cab link. Real-time path; never raises for any bytes."""
        self.received += 1
        self._handle_events(self.link.receive_datagram(data, now), data)

    # --- operator ---

    def set_operator(self, *, enable: bool | None = None, estop: bool | None = None) -> None:
        """Change the operator-enable / e-stop bits (effective from the next tick)."""
        if enable is not None and enable != self.operator_enable:
            self.operator_enable = enable
            self.log.info("operator_enable", value=enable, k=self.k)
        if estop is not None and estop != self.estop:
            self.estop = estop
            self.log.warning("estop", value=estop, k=self.k)

    def shutdown(self) -> None:
        """Valves to neutral for good (clean exit)."""
        self.stopped = True
        self.u = np.zeros(len(self.joints))
        self.log.info("valves_neutral", k=self.k)

    # --- views ---

    def snapshot(self) -> dict[str, Any]:
        """Counters and state as a JSON-ready mapping (control socket, final log, sidecar)."""
        return {
            "k": self.k,
            "t": self.t,
            "sim_time": self.sim_time,
            "epoch": self.link.epoch,
            "mode": self.link.mode.value,
            "status": int(self.status) | int(self.link.status_bits),
            "operator_enable": self.operator_enable,
            "estop": self.estop,
            "u": dict(zip(self.joints, map(float, self.u), strict=True)),
            "sensor_invalid": [
                name for c, name in enumerate(self.channels) if self.sensors.invalid_mask >> c & 1
            ],
            "active_faults": self.scenario.active_names(),
            "states_sent": self.states_sent,
            "received": self.received,
            "applied": self.applied,
            "dropped": dict(self.link.dropped),
            "network": {
                "state": self.uplink.counters.as_dict(),
                "command": self.downlink.counters.as_dict(),
            },
            "lockstep_timeouts": self.lockstep_timeouts,
            "answers_lost": self.answers_lost,
            "started": self.started,
            "first_answer_k": self.first_answer_k,
            "start_resends": self.start_resends,
            "late_answers": self.late_answers,
            "first_late_answer_k": self.first_late_answer_k,
            "overruns": self.overruns,
            "stuck_valve_inexact_periods": self.actuators.inexact_periods,
        }

    # --- internals ---

    def _valve_command(self) -> np.ndarray:
        if self.stopped or self.estop or not self.operator_enable:
            return np.zeros(len(self.joints))
        command = self.link.valve_command
        u = np.array([command[j] for j in self.joints], dtype=float)
        return np.clip(u, -self._max_abs, self._max_abs)

    def _read_sensors(self, k: int) -> np.ndarray:
        """The clean sensor reading of the plant state at sample k, per channel."""
        reading = measure(self.params, self.state, self.seed, k)
        return np.concatenate(
            (
                reading.q[0],
                reading.pressure[0].ravel(),
                (reading.supply_pressure[0], reading.displacement[0]),
            )
        )

    def _state_datagram(self, values: np.ndarray, now: float) -> bytes:
        n = len(self.joints)
        joints = self.joints
        q = {j: float(values[i]) for i, j in enumerate(joints)}
        p = {
            j: (float(values[n + 2 * i]), float(values[n + 2 * i + 1]))
            for i, j in enumerate(joints)
        }
        u = {j: float(self.u[i]) for i, j in enumerate(joints)}
        datagram = self.link.state_datagram(
            t=self.t,
            q=q,
            u=u,
            status=int(self.status),
            now=now,
            p=p,
            pump=(float(values[3 * n]), float(values[3 * n + 1])),
        )
        state = self.link.last_state
        assert state is not None
        self._last_ack = (state.epoch, state.seq)
        self._last_datagram = datagram
        self.states_sent += 1
        return datagram

    def _handle_events(self, events: list, data: bytes | None = None) -> None:
        for event in events:
            if isinstance(event, CommandApplied):
                self.applied += 1
                if event.command.ack == self._last_ack:
                    self._note_answer()
            elif isinstance(event, Dropped):
                self.log.debug("dropped", reason=event.reason.value, detail=event.detail)
                # a second controller's refused drive is no answer: lockstep would move on
                # before the driving one's command arrived (then a stale ack)
                if (
                    data is not None
                    and not (self.answered and self.started)
                    and isinstance(event.reason, DropReason)
                    and event.reason is not DropReason.FOREIGN_CONTROLLER
                ):
                    self._check_refused_answer(data)
            elif isinstance(event, WatchdogTripped):
                self.log.warning("watchdog_tripped", silent_since=event.silent_since, k=self.k)
            elif isinstance(event, WatchdogCleared):
                self.log.info("watchdog_cleared", k=self.k)

    def _check_refused_answer(self, data: bytes) -> None:
        """A decoded command the link refused (e.g. a drive awaiting a hold) still answers
        the state it acks: lockstep must not wait for another one."""
        if self._answers_last_state(data):
            self._note_answer()

    def _answers_last_state(self, data: bytes) -> bool:
        """`data` decodes (as sent, with the cab's key) to a command acking the last state."""
        if self._last_ack is None:
            return False
        try:
            message = decode(data, self._key)
        except DecodeError:
            return False
        return isinstance(message, CommandMessage) and message.ack == self._last_ack

    def _note_answer(self) -> None:
        self.answered = True
        self.answer_held = False
        if not self.started:
            self.started = True
            self.first_answer_k = self.k

    def _row(
        self,
        wall: float,
        lateness: float,
        sent: bool,
        skipped: bool,
        values: np.ndarray | None,
    ) -> tuple[Any, ...]:
        """One record row in `record.record_fields` order. Real-time path (one tuple)."""
        link = self.link
        s = self.state
        n_channels = len(self.channels)
        sent_values = values if values is not None and sent else (math.nan,) * n_channels
        last = link.last_command
        dropped = link.dropped
        up = self.uplink.counters
        down = self.downlink.counters
        return (
            self.k,
            self.t,
            self.sim_time,
            wall,
            lateness,
            sent,
            skipped,
            link.last_state.seq if sent and link.last_state is not None else -1,
            (int(self.status) | int(link.status_bits)) if sent else -1,
            *sent_values,
            self.sensors.invalid_mask,
            *self.u,
            _MODE_CODE[link.mode],
            -1 if last is None else last.seq,
            self.operator_enable,
            self.estop,
            *s.q[0],
            *s.qd[0],
            *s.p[0].ravel(),
            s.supply[0],
            *s.spool[0],
            s.displacement[0],
            self.scenario.mask,
            self.actuators.stuck_mask,
            self.actuators.pump_failed,
            self.received,
            self.applied,
            sum(dropped.values()),
            *(dropped.get(r, 0) for r in DROP_REASONS),
            up.lost,
            up.corrupted,
            up.duplicated,
            up.delayed,
            up.reordered,
            down.lost,
            down.corrupted,
            down.duplicated,
            down.delayed,
            down.reordered,
            self.lockstep_timeouts,
            self.overruns,
            self.answers_lost,
        )
