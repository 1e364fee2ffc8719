"""The asyncio shell of the controller: moves datagrams and reads the clock, nothing else.

Everything that decides lives in the sans-IO core: :class:`revnm.protocol.ControllerLink`
(freshness, arming, controller watchdog, hold cadence) and :class:`revnm.control.ControlLoop`
(supervisor, task, controller, limits). Per accepted state the service answers with exactly
one command, as fast as it can; when states stop it sends the link's hold datagrams on its
timer. Watchdogs run on this process's monotonic clock (``loop.time()``); the trajectory clock
runs on the states' own ``t``, so a lockstep bench can run faster than real time.

Real-time path: :meth:`DaemonService.datagram_received` (and :meth:`DaemonService._tick`)
and :meth:`DaemonService._on_timer`. They do not log at info level per tick, allocate large
objects or touch the disk: a tick hands its (immutable) result to the telemetry queue, and
the writer thread builds and writes the row (:meth:`DaemonService._telemetry_row`).
"""

from __future__ import annotations

import asyncio
import gc
import math
import secrets
import signal
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import structlog

from revnm.control import (
    ControlLoop,
    Input,
    OverrunMonitor,
    OverrunPolicy,
    OverrunVerdict,
    Ready,
    Reset,
    SupervisorError,
)
from revnm.control.loop import RECORD_FIELDS, joint_floats
from revnm.control.supervisor import State, Transition
from revnm.logs import lost_lines
from revnm.machine import MachineDescription
from revnm.protocol import ControllerLink, LocalProtocolError, Mode
from revnm.protocol.events import Dropped, LinkLost, SendHold, StateAccepted, StreamStarted
from revnm_daemon.model import ModelSlot
from revnm_daemon.sdnotify import Notifier
from revnm_daemon.stages import StageTimer
from revnm_daemon.telemetry import TelemetryWriter

Address = tuple[str, int]

log = structlog.get_logger("revnm-daemon")
_SENT = {mode: f"sent.{mode}" for mode in Mode}  # the counters' keys, built once


@dataclass
class DaemonSettings:
    """Everything the service needs, resolved and validated (see :mod:`revnm_daemon.config`)."""

    machine: MachineDescription
    control: ControlLoop
    listen: Address
    cab: Address
    key: bytes | None = None
    watchdog: float = 0.25  #: s without a valid state before the link is lost
    arming_count: int = 20  #: consecutive good states before drive
    overrun: OverrunPolicy = field(default_factory=OverrunPolicy)  #: when a late tick faults
    telemetry: Path | None = None
    epoch: int | None = None  #: this run's epoch; random when None
    status_interval: float = 1.0  #: s between STATUS= updates and stats log lines
    model_slot: ModelSlot | None = None  #: the loaded, warmed-up RevNM model, if any
    model_path: Path | None = None  #: its file, checked for new deploys
    model_refresh: float = 2.0  #: s between those checks; 0: never
    stage_timing: bool = True  #: per-stage tick times (revnm_daemon.stages; SIGUSR1 logs them)


class DaemonService(asyncio.DatagramProtocol):
    """The controller service: one UDP socket, the link, the control loop, telemetry."""

    def __init__(self, settings: DaemonSettings, notifier: Notifier | None = None) -> None:
        self.settings = settings
        self.joints = settings.machine.joint_names
        epoch = settings.epoch if settings.epoch is not None else secrets.randbits(63)
        self.link = ControllerLink(
            self.joints,
            epoch,
            watchdog=settings.watchdog,
            arming_count=settings.arming_count,
            period=settings.machine.sampling_period,
            key=settings.key,
        )
        self.control = settings.control
        self.stages = StageTimer() if settings.stage_timing else None
        self._mark = self.stages.mark if self.stages is not None else None
        self.control.set_stage_timer(self._mark)
        self.overruns = OverrunMonitor(settings.overrun)
        self.notifier = notifier or Notifier()
        self.transport: asyncio.DatagramTransport | None = None
        self.telemetry: TelemetryWriter | None = None
        self.counters: Counter[str] = Counter()
        self.last_tick_us = 0.0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at: float | None = None
        self._stopped = asyncio.Event()
        self._columns: tuple[str, ...] = ()
        self._column_set: frozenset[str] = frozenset()
        self._plan: tuple[tuple[str, ...], Any] | None = None  # _row_plan's, per column list
        self._last_pet = 0.0
        self._pet_every = (self.notifier.watchdog_interval or 0.0) / 4
        self._reported_error: object | None = None
        self._overrun_logged_at = -math.inf
        self._overruns_unlogged = 0

    # --- start and stop ---------------------------------------------------------------------

    async def start(self) -> Address:
        """Bind the socket, warm up, report READY; returns the bound address."""
        self._loop = asyncio.get_running_loop()
        family = 0  # let getaddrinfo pick IPv4 or IPv6 from the listen host
        self.transport, _ = await self._loop.create_datagram_endpoint(
            lambda: self, local_addr=self.settings.listen, family=family
        )
        bound = self.transport.get_extra_info("sockname")[:2]
        self._columns = self._telemetry_columns()
        self._column_set = frozenset(self._columns)
        if self.settings.telemetry is not None:
            # the writer thread formats rows in Python: hand the GIL back to a tick that
            # wants it within 0.1 ms (the default 5 ms switch interval would make it wait)
            sys.setswitchinterval(1e-4)
            self.telemetry = TelemetryWriter(
                self.settings.telemetry, self._columns, row=self._telemetry_row
            )
        for tr in self.control.handle(Ready()):
            self._log_transition(tr)
        learned = self.control.learned
        if learned is not None:  # (before "ready": a harness reads the log up to it)
            log.info(
                "learned feedforward loaded",
                path=learned.source,
                passes=learned.passes,
                duration=learned.duration,
                largest=float(abs(learned.values).max(initial=0.0)),
            )
        log.info(
            "ready",
            machine=self.settings.machine.name,
            machine_digest=self.settings.machine.digest,
            listen=f"{bound[0]}:{bound[1]}",
            port=bound[1],
            cab=f"{self.settings.cab[0]}:{self.settings.cab[1]}",
            epoch=self.link.epoch,
            authenticated=self.settings.key is not None,
            telemetry=str(self.settings.telemetry) if self.settings.telemetry else None,
            controller=type(self.control.controller).__name__,
        )
        self._log_model("model loaded")
        # Everything built so far lives for the whole run: keep the cyclic collector off it,
        # so its collections stay short on the real-time path.
        gc.collect()
        gc.freeze()
        self.notifier.ready(self._status_line())
        self._loop.call_later(self.settings.status_interval, self._report_status)
        if self.settings.model_slot is not None and self.settings.model_refresh > 0:
            self._loop.call_later(self.settings.model_refresh, self._check_model)
        return bound

    # --- model deploys (off the tick) -------------------------------------------------------

    def _log_model(self, event: str) -> None:
        slot = self.settings.model_slot
        if slot is None or slot.model is None:
            return
        meta = slot.model.meta
        log.info(
            event,
            path=str(slot.model.path),
            training_hash=slot.model.training_hash,
            file_sha256=slot.model.file_sha256,
            created=meta.get("created"),
            form=slot.model.form,
            terms_graph=slot.model.terms_graph,
        )

    def _check_model(self) -> None:
        """Look for a newly deployed model file in a worker thread (loading and warming up
        take milliseconds to seconds); the swap happens back on the event loop, between
        ticks."""
        if self._stopped.is_set():
            return
        slot, path = self.settings.model_slot, self.settings.model_path
        future = self._loop.run_in_executor(None, slot.refresh, path)
        future.add_done_callback(self._model_checked)

    def _model_checked(self, future: asyncio.Future) -> None:
        if self._stopped.is_set():
            return
        slot = self.settings.model_slot
        try:
            swapped = future.result()
        except Exception as exc:  # a bug in the loader: keep the model in use, say so
            log.error("model refresh failed", error=repr(exc))
            swapped = False
        if swapped:
            self._use_model()
        elif slot.last_error is not None and slot.last_error is not self._reported_error:
            self._reported_error = slot.last_error
            self.counters["model_rejected"] += 1
            log.error("model rejected, previous kept", path=slot.last_error.path,
                      reason=slot.last_error.reason)  # fmt: skip
        self._loop.call_later(self.settings.model_refresh, self._check_model)

    def _use_model(self) -> None:
        """Hand the new model to the controller (if it runs one). Not real-time: the
        controller rebuilds its feature history; it runs between two ticks."""
        controller = self.control.controller
        slot = self.settings.model_slot
        model = slot.candidate
        if hasattr(controller, "set_model"):
            try:
                controller.set_model(model)
            except ValueError as exc:
                self.counters["model_rejected"] += 1
                slot.discard()
                log.error("model does not fit the controller, previous kept",
                          path=str(model.path), reason=str(exc))  # fmt: skip
                return
        slot.commit()
        self.counters["model_deployed"] += 1
        self._log_model("model deployed")

    async def wait_stopped(self) -> None:
        await self._stopped.wait()

    def install_signal_handlers(self) -> None:
        assert self._loop is not None
        for sig in (signal.SIGTERM, signal.SIGINT):
            self._loop.add_signal_handler(sig, self.stop, sig.name)
        self._loop.add_signal_handler(signal.SIGUSR1, self.log_stage_times)

    def log_stage_times(self) -> None:
        """Log the per-stage tick times since the start or the last call ('stage times'),
        then start over (SIGUSR1; tools/bench_daemon.py brackets its measured ticks so).
        Not real-time: runs between ticks."""
        if self.stages is None:
            log.info("stage times", ticks=0, enabled=False)
            return
        log.info("stage times", **self.stages.summary())
        self.stages.reset()

    def stop(self, reason: str = "stop") -> None:
        """Send hold, flush telemetry, close: the machine ends in neutral (PROTOCOL.md)."""
        if self._stopped.is_set():
            return
        try:
            if self.transport is not None and self._loop is not None:
                self._send(self.link.hold_datagram(self._loop.time()))  # first: the machine
            self.notifier.stopping(f"stopping: {reason}")
            if self._timer is not None:
                self._timer.cancel()
            if self.telemetry is not None:
                self.telemetry.close()
            stage_times = self.stages.summary() if self.stages is not None else None
            log.info("stopped", reason=reason, **self._stats(), stage_times=stage_times)
            if self.transport is not None:
                self.transport.close()
        finally:  # whatever failed above, the service ends (a stop must never leave it running)
            self._stopped.set()

    # --- datagrams (real-time path) ---------------------------------------------------------

    def datagram_received(self, data: bytes, addr: Any) -> None:
        t_in = time.perf_counter()
        now = self._loop.time()
        events = self.link.receive_datagram(data, now)
        if self.stages is not None:
            self.stages.start(t_in)
            self._mark("decode")
        for event in events:
            if isinstance(event, StateAccepted):
                self._tick(event, now, t_in)
            elif isinstance(event, Dropped):
                self.counters[f"dropped.{event.reason}"] += 1
            else:
                if isinstance(event, StreamStarted):
                    log.info("stream started", epoch=event.epoch, previous=event.previous_epoch)
                self._feed(event)
        self._schedule_timer()

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while the cab is down: expected, counted, never fatal
        self.counters[f"socket_error.{type(exc).__name__}"] += 1

    def _tick(self, accepted: StateAccepted, now: float, t_in: float) -> None:
        try:
            tick = self.control.on_state(accepted)
            mode, u = tick.mode, tick.u
        except SupervisorError as exc:  # a bug in the table or the shell: hold, loudly
            log.error("supervisor error, holding", error=str(exc))
            self.counters["supervisor_error"] += 1
            tick, mode, u = None, Mode.HOLD, None
        try:
            datagram = self.link.command_for(accepted.state, mode, u, now)
        except LocalProtocolError as exc:  # e.g. a non-finite command: neutral is always safe
            log.error("command refused, holding", error=str(exc))
            self.counters["command_refused"] += 1
            datagram = self.link.command_for(accepted.state, Mode.HOLD, None, now)
        stages, mark = self.stages, self._mark
        if mark is not None:
            mark("encode")
        self._send(datagram)
        elapsed = time.perf_counter() - t_in
        if mark is not None:
            mark("send")
        self.last_tick_us = elapsed * 1e6
        self.counters[_SENT[mode]] += 1
        if tick is not None:
            for tr in tick.transitions:
                # a model fault keeps RUNNING; the loop reports it once per run of faults
                if tr.changed or tr.input is Input.MODEL_FAULT:
                    self._log_transition(tr)
            output = tick.output
            if output is not None and (output.notes or "model_fault" in output.observations):
                self._model_events(output)
            verdict = self.overruns.observe(elapsed)
            if verdict.overrun:
                self._overrun(elapsed, verdict, now)
            self._pet_watchdog(now)
            if self.telemetry is not None:
                if mark is not None:
                    mark("other")
                self.telemetry.submit((tick, accepted, now, self.last_tick_us))
                if mark is not None:
                    mark("telemetry")
        if mark is not None:
            mark("other")
            stages.end()

    def _overrun(self, elapsed: float, verdict: OverrunVerdict, now: float) -> None:
        """Count an overrun, feed the fault the policy finds, log at most one line a second
        (every tick overran in a starved process: a line each would flood the journal)."""
        self.counters["tick_overrun"] += 1
        self._overruns_unlogged += 1
        if verdict.fault is not None:
            self.counters["tick_overrun_fault"] += 1
            self._feed(verdict.fault)
        if now - self._overrun_logged_at >= 1.0:
            log.warning(
                "tick overrun",
                ms=round(elapsed * 1e3, 2),
                fault=verdict.fault is not None,
                overruns_since_last_line=self._overruns_unlogged,
            )
            self._overrun_logged_at, self._overruns_unlogged = now, 0

    def _model_events(self, output: Any) -> None:
        """Count faulted model ticks, log the controller's notes (once per occurrence)."""
        flags = output.observations.get("model_fault")
        if flags is not None and np.count_nonzero(flags):  # (every hybrid tick: not .any())
            self.counters["model_fault_ticks"] += 1
        for note in output.notes:
            self.counters["model_notes"] += 1
            log.warning("controller", note=note)

    def _schedule_timer(self) -> None:
        deadline = self.link.get_timer()
        if deadline == self._timer_at:
            return
        if deadline is not None and self._timer_at is not None and self._timer_at < deadline:
            # the timer set fires earlier: keep it (every state moves the watchdog deadline
            # later; a new timer handle per tick costs more than one early wake-up per
            # watchdog time, when the link finds nothing due and _on_timer sets the next)
            return
        if self._timer is not None:
            self._timer.cancel()
        self._timer_at = deadline
        self._timer = None if deadline is None else self._loop.call_at(deadline, self._on_timer)

    def _on_timer(self) -> None:
        self._timer = None
        self._timer_at = None
        now = self._loop.time()
        for event in self.link.handle_timer(now):
            if isinstance(event, SendHold):
                self._send(event.datagram)
                self.counters["sent.hold_watchdog"] += 1
                self._pet_watchdog(now)  # holding on time is the healthy thing to do
            else:
                if isinstance(event, LinkLost):
                    log.warning("link lost: holding", silent_since=event.silent_since)
                self._feed(event)
        self._schedule_timer()

    def _send(self, datagram: bytes) -> None:
        try:
            self.transport.sendto(datagram, self.settings.cab)
        except OSError as exc:
            self.counters[f"send_error.{type(exc).__name__}"] += 1

    def _feed(self, event: object) -> None:
        try:
            transitions = self.control.handle(event)
        except SupervisorError as exc:
            log.error("supervisor error", error=str(exc), event=type(event).__name__)
            self.counters["supervisor_error"] += 1
            return
        for tr in transitions:
            if tr.changed:
                self._log_transition(tr)

    def _pet_watchdog(self, now: float) -> None:
        if self._pet_every and now - self._last_pet >= self._pet_every:
            self._last_pet = now
            self.notifier.watchdog()

    # --- operator -----------------------------------------------------------------------------

    def reset(self, reason: str = "operator") -> None:
        """Clear a latched fault or restart a finished task (SIGHUP)."""
        self.overruns.reset()
        self._feed(Reset(reason))

    # --- reporting ----------------------------------------------------------------------------

    @staticmethod
    def _log_transition(tr: Transition) -> None:
        alarm = tr.state in (State.FAULT, State.ESTOP, State.CAB_FAULT)
        level = "warning" if alarm or tr.input is Input.MODEL_FAULT else "info"
        getattr(log, level)(
            "supervisor",
            previous=str(tr.previous),
            state=str(tr.state),
            input=str(tr.input),
            reason=tr.reason,
            detail=tr.detail,
        )

    def _status_line(self) -> str:
        sup = self.control.supervisor
        return (
            f"{sup.state}; link {self.link.mode}; armed {self.link.armed}; "
            f"tick {self.last_tick_us:.0f} us; drops {sum(self.link.dropped.values())}"
        )

    def _stats(self) -> dict[str, object]:
        return {
            "supervisor": str(self.control.supervisor.state),
            "counters": dict(self.counters),
            "link_dropped": {str(k): v for k, v in self.link.dropped.items()},
            "telemetry_dropped": self.telemetry.dropped if self.telemetry else 0,
            "log_lines_lost": lost_lines(),  # (shown once the log can be written again)
        }

    def _report_status(self) -> None:
        if self._stopped.is_set():
            return
        self.notifier.status(self._status_line())
        log.debug("stats", **self._stats())
        self._loop.call_later(self.settings.status_interval, self._report_status)

    # --- telemetry ----------------------------------------------------------------------------

    def _telemetry_columns(self) -> tuple[str, ...]:
        """Fixed CSV columns: every key a tick record can carry, plus link and timing."""
        # the state as received: everything that crosses the wire, for training (issue 5)
        base = ["t_recv", "epoch", "seq", "status", "armed", "tick_us", "pump_p", "pump_disp"]
        base += [f"{side}.{j}" for j in self.joints for side in ("p_cap", "p_rod")]
        joints = [f"{name}.{j}" for name in self._per_joint_names() for j in self.joints]
        return (*base, *RECORD_FIELDS, *joints, "p_ref.x", "p_ref.y")

    def _per_joint_names(self) -> list[str]:
        """The names of the per-joint columns (``<name>.<joint>``), in column order."""
        per_joint = ["q", "qd", "u_applied", "q_ref", "qd_ref", "u_requested", "u"]
        per_joint += list(self.control.component_names)
        per_joint += list(getattr(self.control.controller, "observation_names", ()))
        return per_joint

    def _telemetry_row(self, item: tuple[Any, StateAccepted, float, float]) -> list[object]:
        """The CSV row of one tick: runs in the telemetry thread, off the tick (the tick
        hands over its result, which nothing changes afterwards).

        The values of :meth:`TickResult.record` and the state's, put straight at their
        columns' places (no record dict: the thread holds the GIL for less while a tick may
        be waiting for it); a name the column list did not foresee is counted, never
        dropped silently."""
        tick, accepted, now, tick_us = item
        at, pressure_at, joint_at = self._row_plan()
        row: list[object] = [None] * len(self._columns)
        state = accepted.state
        row[at["t_recv"]], row[at["epoch"]], row[at["seq"]] = now, state.epoch, state.seq
        row[at["status"]], row[at["armed"]] = int(state.status), int(accepted.armed)
        row[at["tick_us"]] = round(tick_us, 1)
        unknown = False
        if state.pump is not None:
            row[at["pump_p"]], row[at["pump_disp"]] = state.pump.p, state.pump.disp
        if state.p is not None:
            for j, pressures in state.p.items():
                i = pressure_at.get(j)
                if i is None:
                    unknown = True
                else:
                    row[i], row[i + 1] = pressures.cap, pressures.rod
        first = at["t"]
        row[first : first + len(RECORD_FIELDS)] = tick.fields(self.joints)
        n = len(self.joints)
        for name, values in tick.joint_values():
            floats = joint_floats(values, n)
            i = joint_at.get(name)
            if i is None:
                unknown = True
            else:
                row[i : i + n] = floats
        ref = tick.reference
        if ref is not None and ref.p is not None:
            row[at["p_ref.x"]], row[at["p_ref.y"]] = (float(v) for v in ref.p)
        if unknown:
            self.counters["telemetry_unknown_columns"] += 1
        return row

    def _row_plan(self) -> tuple[dict[str, int], dict[str, int], dict[str, int]]:
        """Where :meth:`_telemetry_row` puts things in the columns: (column -> index, joint ->
        index of its p_cap (p_rod follows), per-joint name -> index of its first joint's
        column), made once per column list."""
        plan = self._plan
        if plan is None or plan[0] is not self._columns:
            columns = self._columns
            at = {c: i for i, c in enumerate(columns)}
            first = self.joints[0]
            pressure_at = {j: at[f"p_cap.{j}"] for j in self.joints}
            joint_at = {name: at[f"{name}.{first}"] for name in self._per_joint_names()}
            plan = self._plan = (columns, (at, pressure_at, joint_at))
        return plan[1]
