"""The two links back to back over in-memory channels with a fake clock (aioquic style).

A small discrete-event simulation: the cab sends a state every 50 ms, the controller answers
each accepted state at once (drive when armed, hold otherwise) and sends its watchdog holds,
and each direction goes through a channel that can lose, duplicate, delay (reorder) or cut
datagrams. Checks PROTOCOL.md, Rules, end to end.
"""

from __future__ import annotations

import heapq
import itertools
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import pytest

from revnm.protocol import (
    CabLink,
    CabMode,
    CommandApplied,
    CommandMessage,
    ControllerLink,
    Disarmed,
    LinkLost,
    LinkResumed,
    Mode,
    SendHold,
    StateAccepted,
    StatusBits,
    StreamStarted,
    WatchdogCleared,
    WatchdogTripped,
)

JOINTS = ("boom", "arm", "bucket", "swing")
PERIOD = 0.05
LATENCY = 0.002
ENABLED = StatusBits.OPERATOR_ENABLE
DRIVE_U = {"boom": 0.4, "arm": -0.2, "bucket": 0.1, "swing": 0.0}
KEY = b"back-to-back-loop-key-32-bytes!!"


@dataclass
class Channel:
    """One direction of the network. Deterministic for a given seed.

    loss / duplicate / reorder are probabilities per datagram; `cut(now)` drops everything
    while it returns True; a reordered datagram is delayed by 1.5 periods.
    """

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    cut: Callable[[float], bool] = lambda now: False
    seed: int = 0
    sent: list[bytes] = field(default_factory=list)
    _rng: random.Random = field(init=False)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)

    def transmit(self, data: bytes, now: float) -> list[tuple[float, bytes]]:
        """(arrival time, datagram) for each copy that gets through."""
        self.sent.append(data)
        if self.cut(now) or self._rng.random() < self.loss:
            return []
        delay = LATENCY + (1.5 * PERIOD if self._rng.random() < self.reorder else 0.0)
        copies = [(now + delay, data)]
        if self._rng.random() < self.duplicate:
            copies.append((now + delay + 0.001, data))
        return copies


@dataclass
class Trace:
    """What happened, for the assertions."""

    controller: list[tuple[float, Any]] = field(default_factory=list)
    cab: list[tuple[float, Any]] = field(default_factory=list)
    applied: list[tuple[float, CommandMessage]] = field(default_factory=list)

    def controller_events(self, kind: type) -> list[tuple[float, Any]]:
        return [(now, event) for now, event in self.controller if isinstance(event, kind)]

    def cab_events(self, kind: type) -> list[tuple[float, Any]]:
        return [(now, event) for now, event in self.cab if isinstance(event, kind)]


class Loop:
    """The cab and the controller, their shells reduced to what PROTOCOL.md asks of them."""

    def __init__(
        self,
        *,
        to_controller: Channel | None = None,
        to_cab: Channel | None = None,
        status: Callable[[float], int] = lambda now: ENABLED,
        key: bytes | None = None,
        cab_epoch: int = 1001,
        controller_epoch: int = 2002,
    ) -> None:
        self.key = key
        self.cab = CabLink(JOINTS, cab_epoch, key=key)
        self.controller = ControllerLink(JOINTS, controller_epoch, key=key)
        self.to_controller = to_controller or Channel()
        self.to_cab = to_cab or Channel()
        self.status = status
        self.trace = Trace()
        self.now = 0.0
        self._next_tick = 0
        self._queue: list[tuple[float, int, str, bytes]] = []
        self._order = 0
        self.cab_silent: Callable[[float], bool] = lambda now: False

    # --- plumbing ---

    def _post(self, copies: list[tuple[float, bytes]], destination: str) -> None:
        for arrival, data in copies:
            heapq.heappush(self._queue, (arrival, self._order, destination, data))
            self._order += 1

    def inject(self, data: bytes, destination: str, at: float) -> None:
        """Put an arbitrary datagram (a replay, a forgery) on the wire."""
        self._post([(at, data)], destination)

    def run_until(self, end: float) -> None:
        while True:
            candidates = [self._next_tick * PERIOD]
            if self._queue:
                candidates.append(self._queue[0][0])
            for timer in (self.controller.get_timer(), self.cab.get_timer()):
                if timer is not None:
                    candidates.append(timer)
            now = min(candidates)
            if now > end:
                self.now = end
                return
            self.now = now
            self._controller_timer(now)
            self._cab_timer(now)
            while self._queue and self._queue[0][0] <= now:
                _, _, destination, data = heapq.heappop(self._queue)
                if destination == "controller":
                    self._controller_receive(data, now)
                else:
                    self._cab_receive(data, now)
            if self._next_tick * PERIOD <= now:
                self._cab_tick(now)
                self._next_tick += 1

    # --- the controller shell ---

    def _controller_timer(self, now: float) -> None:
        for event in self.controller.handle_timer(now):
            self.trace.controller.append((now, event))
            if isinstance(event, SendHold):
                self._post(self.to_cab.transmit(event.datagram, now), "cab")

    def _controller_receive(self, data: bytes, now: float) -> None:
        for event in self.controller.receive_datagram(data, now):
            self.trace.controller.append((now, event))
            if isinstance(event, StateAccepted):
                mode = Mode.DRIVE if event.armed else Mode.HOLD
                answer = self.controller.command_for(event.state, mode, DRIVE_U, now)
                self._post(self.to_cab.transmit(answer, now), "cab")

    # --- the cab shell ---

    def _cab_timer(self, now: float) -> None:
        self.trace.cab.extend((now, event) for event in self.cab.handle_timer(now))

    def _cab_receive(self, data: bytes, now: float) -> None:
        for event in self.cab.receive_datagram(data, now):
            self.trace.cab.append((now, event))
            if isinstance(event, CommandApplied):
                self.trace.applied.append((now, event.command))

    def _cab_tick(self, now: float) -> None:
        self._cab_timer(now)
        if self.cab_silent(now):
            return
        data = self.cab.state_datagram(
            t=now,
            q=dict.fromkeys(JOINTS, 0.0),
            u=dict(self.cab.valve_command),
            status=self.status(now),
            now=now,
        )
        self._post(self.to_controller.transmit(data, now), "controller")


def between(start: float, end: float) -> Callable[[float], bool]:
    return lambda now: start <= now < end


def drives(trace: Trace) -> list[tuple[float, CommandMessage]]:
    return [(now, command) for now, command in trace.applied if command.mode is Mode.DRIVE]


# --- arming ---


def test_clean_link_arms_after_exactly_20_good_states() -> None:
    loop = Loop()
    loop.run_until(2.0)
    accepted = [event for _, event in loop.trace.controller_events(StateAccepted)]
    # State 0 carries bit 8 (the cab starts tripped until its first hold); 1..20 are good.
    assert accepted[0].state.status == ENABLED | StatusBits.CAB_WATCHDOG
    assert [event.armed for event in accepted[:21]] == [False] * 20 + [True]
    assert loop.trace.cab_events(WatchdogCleared)[0][0] == LATENCY * 2
    first_drive_at, first_drive = drives(loop.trace)[0]
    assert first_drive.ack == (1001, 20)
    assert first_drive_at == 20 * PERIOD + 2 * LATENCY
    assert loop.cab.mode is CabMode.DRIVING and dict(loop.cab.valve_command) == DRIVE_U
    assert not loop.controller.dropped and not loop.cab.dropped


def run_with_fault(bit: StatusBits) -> Loop:
    """Fault bits (or enable released) between 2.0 and 2.5 s."""

    def status(now: float) -> int:
        if 2.0 <= now < 2.5:
            return (ENABLED | bit) if bit != ENABLED else 0
        return ENABLED

    loop = Loop(status=status)
    loop.run_until(5.0)
    return loop


def test_estop_enable_release_and_sensor_fault_stop_and_rearm_after_20() -> None:
    for bit in (StatusBits.EMERGENCY_STOP, ENABLED, StatusBits.SENSOR_FAULT):
        loop = run_with_fault(bit)
        ((disarmed_at, _),) = loop.trace.controller_events(Disarmed)
        assert disarmed_at == 2.0 + LATENCY
        # Every command applied while the fault was reported is a hold.
        during = [c for t, c in loop.trace.applied if 2.0 < t < 2.5 + 19 * PERIOD + LATENCY]
        assert during and all(command.mode is Mode.HOLD for command in during)
        # The first good state is at 2.5; the 20th good one arms again.
        after = [t for t, c in drives(loop.trace) if t > 2.0]
        assert after[0] == pytest.approx(2.5 + 19 * PERIOD + 2 * LATENCY)
        assert loop.cab.mode is CabMode.DRIVING


# --- watchdogs ---


def test_commands_cut_trip_the_cab_which_rearms_only_after_a_hold() -> None:
    loop = Loop(to_cab=Channel(cut=between(2.0, 2.4)))
    loop.run_until(5.0)
    ((tripped_at, trip),) = loop.trace.cab_events(WatchdogTripped)
    last_before = max(t for t, _ in loop.trace.applied if t < 2.0)
    assert tripped_at == last_before + 0.25
    assert trip.silent_since == last_before
    # The controller sees bit 8 in the states, disarms and holds: the hold clears the trip.
    ((cleared_at, cleared),) = [(t, e) for t, e in loop.trace.cab_events(WatchdogCleared) if t > 2]
    assert cleared.command.mode is Mode.HOLD
    assert not [t for t, _ in drives(loop.trace) if tripped_at <= t < cleared_at]
    disarmed = [e.cause for _, e in loop.trace.controller_events(Disarmed)]
    assert disarmed == ["cab_watchdog"]
    # Re-armed: 20 good states after the one that still showed bit 8.
    assert next(t for t, _ in drives(loop.trace) if t > cleared_at) > cleared_at + 19 * PERIOD
    assert loop.cab.mode is CabMode.DRIVING


def test_states_cut_make_the_controller_hold_at_the_nominal_rate() -> None:
    loop = Loop(to_controller=Channel(cut=between(2.0, 3.0)))
    loop.run_until(5.0)
    ((lost_at, lost),) = loop.trace.controller_events(LinkLost)
    assert lost.last_state.t == pytest.approx(1.95)
    assert lost_at == lost.silent_since + 0.25
    holds = [(t, e) for t, e in loop.trace.controller_events(SendHold)]
    assert all(hold.ack == (1001, lost.last_state.seq) for _, hold in holds)
    times = [t for t, _ in holds]
    assert times[0] == lost_at
    assert all(abs(b - a - PERIOD) < 1e-9 for a, b in itertools.pairwise(times))
    # The first state after the cut resumes the stream; holds stop.
    ((resumed_at, _),) = loop.trace.controller_events(LinkResumed)
    # (the last hold falls due at the very instant the first state is back)
    assert resumed_at == pytest.approx(3.0 + LATENCY) and times[-1] <= resumed_at
    assert len(times) == round((resumed_at - lost_at) / PERIOD) + 1
    # The holds reach the cab: it never trips, it sits neutral, then drives again.
    assert not loop.trace.cab_events(WatchdogTripped)
    assert next(t for t, _ in drives(loop.trace) if t > 2.0) >= 3.0 + 19 * PERIOD


def test_both_directions_cut_then_link_recovers() -> None:
    loop = Loop(to_controller=Channel(cut=between(2.0, 2.6)), to_cab=Channel(cut=between(2.0, 2.6)))
    loop.run_until(5.0)
    assert len(loop.trace.cab_events(WatchdogTripped)) == 1
    assert len(loop.trace.controller_events(LinkLost)) == 1
    assert loop.cab.mode is CabMode.DRIVING and loop.controller.armed


# --- a bad network ---


def test_two_percent_loss_duplicates_and_reordering_for_a_minute() -> None:
    loop = Loop(
        to_controller=Channel(loss=0.02, duplicate=0.02, reorder=0.02, seed=1),
        to_cab=Channel(loss=0.02, duplicate=0.02, reorder=0.02, seed=2),
        key=KEY,
    )
    loop.run_until(60.0)
    applied = loop.trace.applied
    # Applied drives are in strictly increasing seq (no reordered or duplicated drive).
    drive_seqs = [command.seq for _, command in drives(loop.trace)]
    assert drive_seqs == sorted(set(drive_seqs))
    assert len(drive_seqs) > 0.9 * 60 / PERIOD
    assert loop.controller.dropped["duplicate"] > 0 and loop.controller.dropped["stale"] > 0
    assert loop.cab.dropped["duplicate"] + loop.cab.dropped["stale"] > 0
    assert not loop.trace.cab_events(WatchdogTripped)
    assert not loop.trace.controller_events(Disarmed)
    # About 2 % lost each way and reordered commands arriving too late to be applied.
    assert len(applied) > 0.88 * 60 / PERIOD


def test_replayed_and_forged_datagrams_are_dropped() -> None:
    loop = Loop(key=KEY)
    loop.run_until(2.0)
    old_states = list(loop.to_controller.sent[20:30])
    old_commands = list(loop.to_cab.sent[25:35])  # drives, acking states long gone
    for k, data in enumerate(old_states):
        loop.inject(data, "controller", at=2.0 + 0.003 * k)
    for k, data in enumerate(old_commands):
        loop.inject(data, "cab", at=2.0 + 0.003 * k)
    loop.inject(b"\x00" * 40, "cab", at=2.1)
    loop.inject(old_commands[0][:-1] + b"\x00", "cab", at=2.1)
    loop.run_until(3.0)
    assert loop.controller.dropped == {"stale": 10}
    assert loop.cab.dropped == {"stale_ack": 10, "bad_tag": 2}
    assert loop.cab.mode is CabMode.DRIVING and loop.controller.armed


# --- restarts ---


def test_a_restarted_cab_is_followed_after_the_old_stream_falls_silent() -> None:
    loop = Loop(cab_epoch=1001)
    loop.run_until(2.0)
    old_cab = loop.cab
    loop.cab = CabLink(JOINTS, 5005)  # new run: same port, new epoch, no overlap
    loop.run_until(5.0)
    assert old_cab.epoch != loop.cab.epoch
    started = [e for _, e in loop.trace.controller_events(StreamStarted)]
    assert started[-1] == StreamStarted(epoch=5005, previous_epoch=1001)
    ((started_at, _),) = [(t, e) for t, e in loop.trace.controller_events(StreamStarted)][1:]
    # Its states are foreign until the old stream has been silent for the watchdog time.
    assert loop.controller.dropped["foreign_epoch"] == 4
    assert started_at >= 1.95 + 0.25
    assert loop.cab.mode is CabMode.DRIVING


def test_a_restarted_controller_is_followed_by_the_cab() -> None:
    loop = Loop(controller_epoch=2002)
    loop.run_until(2.0)
    loop.controller = ControllerLink(JOINTS, 3003)
    loop.run_until(4.0)
    epochs = [command.epoch for _, command in loop.trace.applied]
    assert epochs[-1] == 3003 and 2002 in epochs
    # The new controller starts its seq at 0, which the cab accepts in the new epoch.
    first_new = next(command for _, command in loop.trace.applied if command.epoch == 3003)
    assert first_new.seq == 0 and first_new.mode is Mode.HOLD
    assert drives(loop.trace)[-1][1].epoch == 3003
    assert not loop.cab.dropped


def test_an_unkeyed_peer_gets_nothing_through() -> None:
    loop = Loop(key=KEY)
    loop.cab = CabLink(JOINTS, 1001)  # forgot its key
    loop.run_until(1.0)
    assert loop.controller.dropped["bad_tag"] == 20
    assert loop.controller.last_state is None
    assert loop.cab.tripped
