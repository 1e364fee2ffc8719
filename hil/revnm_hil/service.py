"""The asyncio shell of revnm-hil: sockets, pacing, signals; everything else is the rig.

It only moves bytes, reads the clock and calls `revnm_hil.cab.CabRig`:

- the data socket (the cab's UDP port): every datagram goes to `rig.accept`; state datagrams go
  to the configured controller address only (never to whoever sent us something);
- the control socket (`revnm_hil.control`) and SIGUSR1 / SIGUSR2 (toggle operator enable /
  e-stop); SIGTERM / SIGINT stop cleanly: valves neutral, record flushed, exit 0 (a stop
  asked again while stopping, as `timeout` does, is the same stop);
- pacing, one of:

  * **realtime**: a tick at each absolute deadline ``t0 + k * period`` of the monotonic clock.
    The event loop wakes ``fine_wait`` early (its timer has millisecond granularity) and
    the rest is slept precisely. An overrun that misses whole periods skips those ticks (the
    plant still integrates them, no state is sent), never bursts. The plant is advanced
    right after the state is sent, so the next tick only reads sensors and encodes.
  * **lockstep**: a tick as soon as the command answering the last state arrived (or the
    scenario's network faults lost it), or ``lockstep_wait`` s of wall time passed (the
    controller was silent: ``lockstep_timeouts``; while it stays silent, each wait is one
    period of wall time). Simulated time drives the state's ``t`` and the cab watchdog, and
    it does not start before the controller's first answer: the first state is repeated
    (once a period of wall time, same bytes) until it is answered.

Timers for held (delayed) datagrams of the emulated network are armed at their due time.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime
import gc
import math
import os
import secrets
import signal
import socket
import time
from typing import Any

from revnm.config import ConfigError
from revnm.protocol import EPOCH_MAX
from revnm_hil import control
from revnm_hil.cab import DROP_REASONS, CabRig
from revnm_hil.config import HilConfig, Resolved, format_address, is_loopback
from revnm_hil.config import key_file_is_private as _private
from revnm_hil.faults import sensor_channels
from revnm_hil.plant import PlantParams
from revnm_hil.record import Recorder, record_dtype, record_fields

__all__ = ["Service"]

_RECEIVE_BUFFER = 1 << 20  # bytes; absorbs bursts (fuzzers, duplicates) between ticks
_FIRST_TICK_LEAD = 0.01  # s from "ready" to the first real-time deadline


class _DataProtocol(asyncio.DatagramProtocol):
    def __init__(self, service: Service) -> None:
        self._service = service

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self._service.on_datagram(data)

    def error_received(self, exc: Exception) -> None:
        self._service.on_socket_error(exc)


class _ControlProtocol(asyncio.DatagramProtocol):
    def __init__(self, service: Service) -> None:
        self._service = service
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]  # a datagram transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        assert self.transport is not None
        self.transport.sendto(control.handle_request(data, self._service.rig), addr)


class Service:
    """One run of the HIL: `await Service(config, resolved, params, log).run()` -> exit code."""

    def __init__(
        self, config: HilConfig, resolved: Resolved, params: PlantParams, log: Any
    ) -> None:
        self.config = config
        self.machine = resolved.machine
        self.log = log
        self.period = self.machine.sampling_period
        self.lockstep = config.pacing == "lockstep"
        self.epoch = secrets.randbelow(EPOCH_MAX + 1)  # PROTOCOL.md: drawn at random
        self.max_periods = (
            None if config.duration is None else max(1, round(config.duration / self.period))
        )
        self._resolved = resolved
        self.recorder: Recorder | None = None  # opened once the sockets are bound
        self.rig = CabRig(
            self.machine,
            epoch=self.epoch,
            seed=config.seed,
            q0=resolved.q0,
            watchdog=config.watchdog,
            key=resolved.key,
            faults=resolved.faults,
            operator_enable=config.operator_enable,
            estop=config.estop,
            params=params,
            log=log,
        )
        self._auth = resolved.key is not None
        self._faults = len(resolved.faults)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._data: asyncio.DatagramTransport | None = None
        self._control: asyncio.DatagramTransport | None = None
        self._controller: Any = None  # resolved socket address of the controller
        self._stopped = asyncio.Event()
        self._exit_code = 0
        self._exit_reason = ""
        self._tick_handle: asyncio.TimerHandle | asyncio.Handle | None = None
        self._advance_pending = False  # real time: a tick served, its period not integrated yet
        self._wait_handle: asyncio.TimerHandle | None = None
        self._net_handle: asyncio.TimerHandle | None = None
        self._net_when = math.inf
        self._stats_handle: asyncio.TimerHandle | None = None
        self._waiting = False
        self._starting = False  # lockstep: waiting for the controller's first answer
        self._silent = False  # lockstep: the last wait expired; waits are a period until it answers
        self._wait_started = 0.0  # wall s (monotonic) the current wait began
        self._start_began = 0.0  # wall s the wait for the first answer began
        self._silent_wait = min(config.lockstep_wait, self.period)
        self.start_wait: float | None = None  #: lockstep: wall s from first state to first answer
        self.socket_errors = 0

    # --- life cycle ---

    async def run(self) -> int:
        """Bind, serve until stopped (signal, duration, error), clean up; the exit code."""
        loop = asyncio.get_running_loop()
        self._loop = loop
        loop.set_exception_handler(self._loop_exception)
        try:
            await self._open_sockets(loop)
            if self.config.record:
                self.recorder = self.rig.recorder = self._open_recorder(self._resolved)
        except ConfigError:
            self._close_transports()
            raise
        except OSError as error:
            self.log.error("socket_error", error=str(error))
            self._close_transports()
            return 1
        for signum, handler in (
            (signal.SIGTERM, lambda: self.stop("SIGTERM")),
            (signal.SIGINT, lambda: self.stop("SIGINT")),
            (signal.SIGUSR1, lambda: self.rig.set_operator(enable=not self.rig.operator_enable)),
            (signal.SIGUSR2, lambda: self.rig.set_operator(estop=not self.rig.estop)),
        ):
            loop.add_signal_handler(signum, handler)
        self._set_priority()
        self._log_ready()
        gc.freeze()  # start-up objects out of the collector's way: shorter pauses per tick
        if self.lockstep:
            self.rig.t0 = 0.0
            self._tick_handle = loop.call_soon(self._guard, self._lockstep_tick)
        else:
            self.rig.t0 = loop.time() + _FIRST_TICK_LEAD
            self._schedule_tick()
        if self.config.stats_interval > 0:
            self._stats_handle = loop.call_later(self.config.stats_interval, self._stats)
        try:
            await self._stopped.wait()
        finally:
            self._shutdown()  # handlers still in place: a second SIGTERM cannot cut the flush
            # SIGTERM / SIGINT keep their (idempotent) handler until the loop closes: a stop
            # asked twice, as `timeout` does (to the process and to its group), is one stop,
            # not a kill by the default action (exit 143); the CLI ignores any after that
            for signum in (signal.SIGUSR1, signal.SIGUSR2):
                loop.remove_signal_handler(signum)
        return self._exit_code

    def stop(self, reason: str, code: int = 0) -> None:
        """Stop after the current callback (idempotent; the first reason wins)."""
        if self._stopped.is_set():
            return
        self._exit_reason = reason
        self._exit_code = code
        for handle in (self._tick_handle, self._wait_handle, self._net_handle, self._stats_handle):
            if handle is not None:
                handle.cancel()
        self._stopped.set()

    def _shutdown(self) -> None:
        if self._advance_pending:  # stopped between a tick and its advance: close the period
            self._advance_pending = False
            self.rig.advance()
        self.rig.shutdown()
        self._close_transports()
        self._close_files(self._exit_reason)
        self.log.info("stopped", reason=self._exit_reason, **self._summary())

    def _close_transports(self) -> None:
        for transport in (self._data, self._control):
            if transport is not None:
                transport.close()

    def _close_files(self, reason: str) -> None:
        if self.recorder is not None:
            self.recorder.close(
                {
                    "exit_reason": reason,
                    "t0": self.rig.t0,
                    "ended_at": _utc_now(),
                    "final": {**self.rig.snapshot(), "start_wait": self.start_wait},
                }
            )
            if self.recorder.error is not None:
                self.log.error("record_error", error=repr(self.recorder.error))

    async def _open_sockets(self, loop: asyncio.AbstractEventLoop) -> None:
        config = self.config
        family = _family_of(config.bind[0], config.origin("bind"))
        self._controller = _resolve(config.controller, family, config.origin("controller"))
        self._data, _ = await loop.create_datagram_endpoint(
            lambda: _DataProtocol(self), local_addr=config.bind, family=family
        )
        sock = self._data.get_extra_info("socket")
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RECEIVE_BUFFER)
        if config.control is not None:
            control_family = _family_of(config.control[0], config.origin("control"))
            self._control, _ = await loop.create_datagram_endpoint(
                lambda: _ControlProtocol(self), local_addr=config.control, family=control_family
            )

    # --- real-time pacing ---

    def _schedule_tick(self) -> None:
        assert self._loop is not None
        self._tick_handle = self._loop.call_at(
            self.rig.t - self.config.fine_wait, self._guard, self._realtime_tick
        )

    def _realtime_tick(self) -> None:
        """Serve the tick due now. Real-time path."""
        rig = self.rig
        remaining = rig.t - time.monotonic()
        if remaining > 0.0:
            time.sleep(remaining)  # the precise last stretch (see module docstring)
        wall = time.monotonic()
        while wall >= rig.t + self.period:  # missed whole periods: skip them, no burst
            rig.skip(wall, wall, rig.t)
            if self._done():
                return
        deadline = rig.t
        self._send(rig.tick(wall, wall, deadline))
        # the answer to this state takes effect apply_delay after the sample (CabRig.advance)
        assert self._loop is not None
        self._advance_pending = True
        self._tick_handle = self._loop.call_at(
            deadline + rig.apply_delay, self._guard, self._realtime_advance
        )

    def _realtime_advance(self) -> None:
        """Integrate the period once its answer had time to arrive. Real-time path."""
        self._advance_pending = False
        self.rig.advance()
        if not self._done():
            self._schedule_tick()

    # --- lockstep pacing ---

    def _lockstep_tick(self) -> None:
        """Send the state of period k and wait for its answer. Real-time path."""
        rig = self.rig
        self._send(rig.tick(rig.t, time.monotonic()))
        if not rig.started and rig.state_built:
            self._begin_start_wait()
        elif rig.answered:  # nothing on the wire to answer (dropout, lost by a fault)
            self._lockstep_advance()
        elif self._silent or rig.state_garbled:  # no answer is to be expected: real-time pace
            self._wait(self._silent_wait, self._lockstep_timeout)
        else:
            self._wait(self.config.lockstep_wait, self._lockstep_timeout)

    def _wait(self, delay: float, callback: Any) -> None:
        assert self._loop is not None
        self._waiting = True
        self._wait_started = time.monotonic()
        self._wait_handle = self._loop.call_later(delay, self._guard, callback)

    def _begin_start_wait(self) -> None:
        """Hold simulated time at this period until the controller's first answer: the run's
        clock must not depend on how long the controller takes to start."""
        self._starting = True
        self._start_began = time.monotonic()
        self.log.info("waiting_for_controller", k=self.rig.k, resend_every=self._silent_wait)
        self._wait(self._silent_wait, self._lockstep_resend)

    def _lockstep_resend(self) -> None:
        datagram = self.rig.resend_state()
        if datagram is None:  # answered meanwhile
            self._lockstep_check()
            return
        assert self._data is not None
        self._data.sendto(datagram, self._controller)
        self._wait(self._silent_wait, self._lockstep_resend)

    def _lockstep_check(self) -> None:
        rig = self.rig
        if not self._waiting or not (rig.started if self._starting else rig.answered):
            return
        self._waiting = False
        if self._wait_handle is not None:
            self._wait_handle.cancel()
        if self._starting:
            self._starting = False
            self.start_wait = time.monotonic() - self._start_began
            self.log.info(
                "controller_answered",
                k=rig.k,
                waited=round(self.start_wait, 3),
                resends=rig.start_resends,
            )
        elif self._silent:
            self._silent = False
            self.log.info("controller_resumed", k=rig.k, lockstep_timeouts=rig.lockstep_timeouts)
        self._lockstep_advance()

    def _lockstep_timeout(self) -> None:
        rig = self.rig
        if rig.answer_held:  # the answer is on its way (a network delay longer than the wait)
            self._wait(self._silent_wait, self._lockstep_timeout)
            return
        self._waiting = False
        if rig.note_lost_answer() and not self._silent:
            self._silent = True
            self.log.warning(
                "controller_silent",
                k=rig.k,
                sim_time=rig.sim_time,
                waited=round(time.monotonic() - self._wait_started, 3),
                lockstep_timeouts=rig.lockstep_timeouts,
            )
        self._lockstep_advance()

    def _lockstep_advance(self) -> None:
        assert self._loop is not None
        self.rig.advance()
        if not self._done():
            # call_soon, not a direct call: signals, control requests and timers get a turn.
            self._tick_handle = self._loop.call_soon(self._guard, self._lockstep_tick)

    # --- datagrams ---

    def on_datagram(self, data: bytes) -> None:
        """A datagram on the cab's port. Real-time path."""
        if self._stopped.is_set():
            return
        wall = time.monotonic()
        self.rig.accept(data, wall, wall if not self.lockstep else self.rig.t)
        self._arm_network_timer()
        if self.lockstep:
            self._lockstep_check()

    def on_socket_error(self, error: Exception) -> None:
        self.socket_errors += 1
        self.log.debug("socket_error", error=str(error))

    def _send(self, datagrams: list[bytes]) -> None:
        assert self._data is not None
        for datagram in datagrams:
            self._data.sendto(datagram, self._controller)
        self._arm_network_timer()

    def _arm_network_timer(self) -> None:
        """Make sure a timer fires when the next held datagram is due (either direction)."""
        assert self._loop is not None
        rig = self.rig
        due = min(
            (t for t in (rig.uplink.next_due(), rig.downlink.next_due()) if t is not None),
            default=math.inf,
        )
        if due >= self._net_when:  # also when nothing is held (inf)
            return
        if self._net_handle is not None:
            self._net_handle.cancel()
        self._net_when = due
        self._net_handle = self._loop.call_at(due, self._guard, self._network_timer)

    def _network_timer(self) -> None:
        self._net_handle = None
        self._net_when = math.inf
        wall = time.monotonic()
        rig = self.rig
        self._send(rig.uplink.due(wall))
        rig.deliver(wall, wall if not self.lockstep else rig.t)
        self._arm_network_timer()
        if self.lockstep:
            self._lockstep_check()

    # --- helpers ---

    def _done(self) -> bool:
        if self.max_periods is not None and self.rig.k >= self.max_periods:
            self.stop("duration")
            return True
        return self._stopped.is_set()

    def _guard(self, callback: Any) -> None:
        """Run a loop callback; a bug stops the run (exit 1) instead of silently ending ticks."""
        if self._stopped.is_set():
            return
        try:
            callback()
        except Exception:
            self.log.exception("internal_error", k=self.rig.k)
            self.stop("internal_error", code=1)

    def _set_priority(self) -> None:
        """SCHED_FIFO for the real-time ticks (lockstep waits on the controller: no need)."""
        priority = self.config.rt_priority
        if priority == 0:
            return
        if self.lockstep:
            self.log.info("rt_priority_ignored", reason="lockstep")
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as error:  # no CAP_SYS_NICE: run anyway, but say so
            self.log.warning("rt_priority_refused", priority=priority, error=str(error))
        else:
            self.log.info("rt_priority", policy="SCHED_FIFO", priority=priority)

    def _loop_exception(self, loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        """An exception escaped a protocol callback: a bug, so the run ends (exit 1)."""
        error = context.get("exception")
        self.log.error(
            "internal_error", message=context.get("message"), error=repr(error), k=self.rig.k
        )
        self.stop("internal_error", code=1)

    def _stats(self) -> None:
        assert self._loop is not None
        self.log.info("stats", **self._summary())
        self._stats_handle = self._loop.call_later(self.config.stats_interval, self._stats)

    def _summary(self) -> dict[str, Any]:
        snap = self.rig.snapshot()
        return {
            "k": snap["k"],
            "sim_time": snap["sim_time"],
            "mode": snap["mode"],
            "status": snap["status"],
            "states_sent": snap["states_sent"],
            "applied": snap["applied"],
            "dropped": snap["dropped"],
            "network": snap["network"],
            "lockstep_timeouts": snap["lockstep_timeouts"],
            "answers_lost": snap["answers_lost"],
            "started": snap["started"],
            "first_answer_k": snap["first_answer_k"],
            "start_resends": snap["start_resends"],
            "start_wait": self.start_wait,
            "overruns": snap["overruns"],
            "socket_errors": self.socket_errors,
        }

    def _log_ready(self) -> None:
        config = self.config
        assert self._data is not None
        bound = self._data.get_extra_info("sockname")
        control_bound = None if self._control is None else self._control.get_extra_info("sockname")
        if config.key_file is not None and not _private(config.key_file):
            self.log.warning("key_file_readable_by_others", key_file=config.key_file)
        if control_bound is not None and not is_loopback(control_bound[0]):
            self.log.warning("control_socket_not_loopback", control=control_bound[0])
        self.log.info(
            "ready",
            machine=self.machine.name,
            machine_digest=self.machine.digest,
            bind=format_address(bound[:2]),
            port=bound[1],
            controller=format_address(config.controller),
            control=None if control_bound is None else format_address(control_bound[:2]),
            control_port=None if control_bound is None else control_bound[1],
            pacing=config.pacing,
            epoch=self.epoch,
            seed=config.seed,
            auth="hmac" if self._auth else "off",
            key_file=config.key_file,
            faults=self._faults,
            record=config.record,
            operator_enable=config.operator_enable,
            estop=config.estop,
            duration=config.duration,
        )

    def _open_recorder(self, resolved: Resolved) -> Recorder:
        assert self.config.record is not None
        joints = self.machine.joint_names
        fields = record_fields(joints, DROP_REASONS)
        metadata = {
            "format": "revnm-hil record",
            "format_version": 1,
            "machine": self.machine.name,
            "machine_digest": self.machine.digest,
            "machine_source": self.machine.source,
            "joints": list(joints),
            "period": self.period,
            "seed": self.config.seed,
            "epoch": self.epoch,
            "pacing": self.config.pacing,
            "started_at": _utc_now(),
            "config": self.config.public(),
            "faults": [f.describe() for f in resolved.faults],
            "sensor_channels": list(sensor_channels(joints)),
            "drop_reasons": list(DROP_REASONS),
            "fields": {name: {"unit": unit, "meaning": text} for name, _, unit, text in fields},
        }
        path = self.config.record
        if os.path.exists(path):
            self.log.warning("record_overwritten", record=path)
        try:
            return Recorder(
                path, record_dtype(joints, DROP_REASONS), self.config.record_chunk, metadata
            )
        except OSError as error:
            reason = f"cannot write {path}: {error.strerror or error}"
            raise self.config.origin("record").error(reason) from None


def _utc_now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")


def _family_of(host: str, origin: Any) -> socket.AddressFamily:
    try:
        info = socket.getaddrinfo(host, None, type=socket.SOCK_DGRAM)
    except socket.gaierror as error:
        raise origin.error(f"cannot resolve {host!r}: {error.strerror}") from None
    return info[0][0]


def _resolve(address: tuple[str, int], family: socket.AddressFamily, origin: Any) -> Any:
    """The controller's socket address in the bind address's family (IPv4 or IPv6)."""
    host, port = address
    try:
        info = socket.getaddrinfo(host, port, family=family, type=socket.SOCK_DGRAM)
    except socket.gaierror as error:
        kind = "IPv6" if family == socket.AF_INET6 else "IPv4"
        raise origin.error(
            f"cannot resolve {host!r} as {kind} (the bind address's family): {error.strerror}"
        ) from None
    return info[0][4]
