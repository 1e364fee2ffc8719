"""One direction of the emulated network: loss, bursts, delay, duplication, reordering,
corruption (sans-IO, aioquic-style: the shell passes `now` in and moves the bytes).

`transmit(data, now)` takes a datagram offered to the network and returns the copies to put
on the wire at once; held copies (delayed, reordered) come out of `due(now)` once their time
has come, and `next_due()` tells the shell when to ask. `now` is the shell's monotonic wall
clock, s, in both pacing modes: a delayed datagram really is late, so lockstep sees the
delay exactly as real time does. Which faults are active is read from the `Scenario`, whose
clock is the simulated one (sample index times period).
"""

from __future__ import annotations

import heapq
from collections.abc import Sequence
from dataclasses import asdict, dataclass

from revnm_hil.faults import Component, Direction, FaultSpec, FaultType, Scenario, derive_rng

__all__ = ["ChannelCounters", "LinkChannel"]


@dataclass
class ChannelCounters:
    """Datagrams through one direction, cumulative."""

    offered: int = 0  #: handed to the network
    delivered: int = 0  #: copies put on the wire (duplicates count twice)
    lost: int = 0  #: dropped by off / intermittent / burst
    corrupted: int = 0  #: bits flipped (garbage)
    duplicated: int = 0  #: extra copies made
    delayed: int = 0  #: held for some time (delayed or reorder)
    reordered: int = 0  #: held back by a reorder fault

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class _Effect:
    """A link fault's run-time state in one direction."""

    __slots__ = ("bad", "rng", "spec")

    def __init__(self, spec: FaultSpec, seed: int, direction: Direction) -> None:
        self.spec = spec
        # Each direction of a link.both fault draws from its own stream.
        self.rng = derive_rng(seed, spec.index, 1, 0 if direction is Direction.STATE else 1)
        self.bad = False  # Gilbert-Elliott channel state


class LinkChannel:
    """One direction of the network with the scenario's link faults applied, in file order.

    Per datagram and active fault: off and intermittent / burst losses end its journey; garbage
    flips bits; duplicate adds a copy; delayed and reorder add holding time. Real-time path:
    with no active link fault a datagram goes straight through.
    """

    def __init__(self, direction: Direction, scenario: Scenario, seed: int) -> None:
        self.direction = direction
        self.counters = ChannelCounters()
        self._scenario = scenario
        self._effects = [
            _Effect(f, seed, direction)
            for f in scenario.of(Component.LINK)
            if direction in f.directions
        ]
        self._held: list[tuple[float, int, bytes]] = []  # heap of (due, order, datagram)
        self._order = 0

    def transmit(self, data: bytes, now: float) -> list[bytes]:
        """Offer `data` at `now` (s, wall); return the copies to send now. Real-time path."""
        counters = self.counters
        counters.offered += 1
        copies = 1
        delay = 0.0
        active = self._scenario.active
        for effect in self._effects:
            spec = effect.spec
            if not active[spec.index]:
                continue
            kind = spec.type
            rng = effect.rng
            if kind is FaultType.OFF:
                counters.lost += 1
                return []
            if kind is FaultType.INTERMITTENT:
                if rng.random() < spec.params["probability"]:
                    counters.lost += 1
                    return []
            elif kind is FaultType.BURST:
                if _gilbert_elliott_loses(effect):
                    counters.lost += 1
                    return []
            elif kind is FaultType.GARBAGE:
                if rng.random() < spec.params["probability"]:
                    data = _flip_bits(data, int(spec.params["bits"]), effect)
                    counters.corrupted += 1
            elif kind is FaultType.DUPLICATE:
                if rng.random() < spec.params["probability"]:
                    copies += 1
                    counters.duplicated += 1
            elif kind is FaultType.DELAYED:
                jitter = spec.params["jitter"]
                delay += max(0.0, spec.params["delay"] + jitter * (2.0 * rng.random() - 1.0))
            elif kind is FaultType.REORDER and rng.random() < spec.params["probability"]:
                delay += spec.params["hold"]
                counters.reordered += 1
        if delay <= 0.0:
            counters.delivered += copies
            return [data] * copies
        counters.delayed += 1
        for _ in range(copies):
            heapq.heappush(self._held, (now + delay, self._order, data))
            self._order += 1
        return []

    def due(self, now: float) -> list[bytes]:
        """Held copies whose time has come, in order of due time. Real-time path."""
        out: list[bytes] = []
        held = self._held
        while held and held[0][0] <= now:
            out.append(heapq.heappop(held)[2])
        self.counters.delivered += len(out)
        return out

    def next_due(self) -> float | None:
        """When the next held copy is due (s, wall), or None."""
        return self._held[0][0] if self._held else None

    def pending(self) -> int:
        return len(self._held)

    @property
    def effects(self) -> Sequence[FaultSpec]:
        return [e.spec for e in self._effects]


def _gilbert_elliott_loses(effect: _Effect) -> bool:
    """One step of the two-state Gilbert-Elliott channel: move, then lose with the new state's
    probability. Mean burst length is 1 / p_exit datagrams; stationary loss is
    (p_enter loss_bad + p_exit loss_good) / (p_enter + p_exit)."""
    p = effect.spec.params
    rng = effect.rng
    if effect.bad:
        effect.bad = rng.random() >= p["p_exit"]
    else:
        effect.bad = rng.random() < p["p_enter"]
    return rng.random() < (p["loss_bad"] if effect.bad else p["loss_good"])


def _flip_bits(data: bytes, bits: int, effect: _Effect) -> bytes:
    if not data:
        return data
    buffer = bytearray(data)
    rng = effect.rng
    for _ in range(bits):
        position = rng.randrange(len(buffer) * 8)
        buffer[position >> 3] ^= 1 << (position & 7)
    return bytes(buffer)
