"""The emulated network, one direction, with a fake clock: the statistics are what the
scenario says, and every draw is reproducible from the seed."""

from __future__ import annotations

import math

import pytest

from revnm_hil.faults import Direction, Scenario, parse_scenario
from revnm_hil.network import LinkChannel

PERIOD = 0.05
N = 20_000


def channel(*faults: dict, seed: int = 1, direction: str = "command") -> LinkChannel:
    specs = parse_scenario({"faults": list(faults)}, "s.yaml", ("boom", "arm"), PERIOD)
    scenario = Scenario(specs, PERIOD, seed)
    scenario.update(0)
    return LinkChannel(Direction(direction), scenario, seed)


def within(observed: float, p: float, n: int, sigmas: float = 4.5) -> bool:
    return abs(observed - p) <= sigmas * math.sqrt(p * (1 - p) / n)


def datagram(i: int) -> bytes:
    return i.to_bytes(4, "big") * 8


def test_no_fault_passes_everything_straight_through() -> None:
    link = channel()
    assert link.transmit(b"abc", 0.0) == [b"abc"]
    assert link.next_due() is None
    assert link.counters.delivered == 1


def test_random_loss_rate_is_the_probability() -> None:
    link = channel({"target": "link.command", "type": "intermittent", "probability": 0.2})
    delivered = sum(len(link.transmit(datagram(i), i * 0.05)) for i in range(N))
    assert within(1 - delivered / N, 0.2, N)
    assert link.counters.lost == N - delivered


def test_a_fault_of_the_other_direction_does_nothing() -> None:
    link = channel({"target": "link.state", "type": "off"}, direction="command")
    assert link.transmit(b"x", 0.0) == [b"x"]


def test_off_loses_everything() -> None:
    link = channel({"target": "link.both", "type": "off"}, direction="state")
    assert all(link.transmit(datagram(i), 0.0) == [] for i in range(100))
    assert link.counters.lost == 100


def test_gilbert_elliott_loss_comes_in_bursts_of_the_configured_length() -> None:
    p_enter, p_exit = 0.02, 0.25
    link = channel(
        {"target": "link.command", "type": "burst", "p_enter": p_enter, "p_exit": p_exit}
    )
    lost = [not link.transmit(datagram(i), 0.0) for i in range(N * 5)]
    stationary = p_enter / (p_enter + p_exit)
    assert abs(sum(lost) / len(lost) - stationary) < 0.2 * stationary
    bursts, run = [], 0
    for is_lost in lost:
        if is_lost:
            run += 1
        elif run:
            bursts.append(run)
            run = 0
    mean_burst = sum(bursts) / len(bursts)
    assert mean_burst == pytest.approx(1 / p_exit, rel=0.15)
    # Random loss at the same rate would give bursts of 1 / (1 - rate) ~ 1.08.
    assert mean_burst > 3


def test_delay_and_jitter_hold_datagrams_within_bounds_and_reorder_them() -> None:
    link = channel({"target": "link.command", "type": "delayed", "delay": 0.01, "jitter": 0.008})
    sent_at = {}
    for i in range(1000):
        now = i * 0.001
        assert link.transmit(datagram(i), now) == []
        sent_at[datagram(i)] = now
    order, delays = [], []
    now = 0.0
    while link.next_due() is not None:
        now = link.next_due()
        for data in link.due(now):
            order.append(int.from_bytes(data[:4], "big"))
            delays.append(now - sent_at[data])
    assert sorted(order) == list(range(1000))
    assert order != sorted(order)  # jitter larger than the spacing reorders
    assert min(delays) >= 0.002 - 1e-12
    assert max(delays) <= 0.018 + 1e-12
    assert link.counters.delayed == 1000


def test_duplication_rate_and_copies_are_identical() -> None:
    link = channel(
        {"target": "link.state", "type": "duplicate", "probability": 0.1}, direction="state"
    )
    copies = [link.transmit(datagram(i), 0.0) for i in range(N)]
    doubled = [c for c in copies if len(c) == 2]
    assert within(len(doubled) / N, 0.1, N)
    assert all(a == b for a, b in doubled)


def test_reorder_holds_some_back_behind_later_ones() -> None:
    link = channel({"target": "link.command", "type": "reorder", "probability": 0.1, "hold": 0.075})
    out = []
    for i in range(400):
        now = i * 0.05
        out += link.due(now)
        out += link.transmit(datagram(i), now)
    out += link.due(math.inf)
    numbers = [int.from_bytes(d[:4], "big") for d in out]
    assert sorted(numbers) == list(range(400))
    position = {n: i for i, n in enumerate(numbers)}
    # A held datagram comes out after its successor, unless that one was held too.
    overtaken = [n for n in range(399) if position[n] > position[n + 1]]
    assert 10 < len(overtaken) <= link.counters.reordered
    assert within(link.counters.reordered / 400, 0.1, 400)


def test_garbage_flips_the_configured_number_of_bits() -> None:
    link = channel({"target": "link.command", "type": "garbage", "probability": 1.0, "bits": 1})
    for i in range(200):
        (out,) = link.transmit(datagram(i), 0.0)
        flipped = sum(bin(a ^ b).count("1") for a, b in zip(out, datagram(i), strict=True))
        assert flipped == 1
    assert link.counters.corrupted == 200


def test_draws_are_reproducible_from_the_seed() -> None:
    fault = {"target": "link.command", "type": "intermittent", "probability": 0.5}

    def pattern(seed: int) -> list[int]:
        link = channel(fault, seed=seed)
        return [len(link.transmit(b"x", 0.0)) for _ in range(200)]

    assert pattern(3) == pattern(3)
    assert pattern(3) != pattern(4)


def test_faults_act_only_inside_their_window() -> None:
    specs = parse_scenario(
        {"faults": [{"target": "link.command", "type": "off", "start": 0.1, "end": 0.2}]},
        "s.yaml",
        ("boom", "arm"),
        PERIOD,
    )
    scenario = Scenario(specs, PERIOD, 0)
    link = LinkChannel(Direction.COMMAND, scenario, 0)
    through = []
    for k in range(6):
        scenario.update(k)
        through.append(bool(link.transmit(b"x", k * PERIOD)))
    assert through == [True, True, False, False, True, True]
