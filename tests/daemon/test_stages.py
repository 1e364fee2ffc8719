"""The daemon's per-stage tick timer (revnm_daemon.stages): rows per tick in a ring."""

from __future__ import annotations

import tracemalloc

from revnm_daemon.stages import STAGES, StageTimer


def test_each_mark_files_the_time_since_the_previous_one_under_its_stage() -> None:
    timer = StageTimer(capacity=4)
    for _ in range(6):
        timer.start(0.0)  # a start long ago: the first mark takes all of it
        timer("decode")
        timer("model")
        timer("model")  # a stage marked twice in a tick adds up
        timer.end()
    out = timer.summary()
    assert out["ticks"] == 6 and out["summarised"] == 4  # the ring keeps the last 4
    stages = out["stages_us"]
    assert set(stages) == set(STAGES)
    assert stages["decode"]["p50"] > 1e3  # perf_counter's epoch is far from 0.0
    assert stages["checks"]["max"] == 0.0  # never marked
    assert out["total_us"]["max"] >= stages["decode"]["max"]


def test_reset_starts_the_record_over() -> None:
    timer = StageTimer(capacity=8)
    timer.start(0.0)
    timer("send")
    timer.end()
    timer.reset()
    assert timer.summary() == {"ticks": 0, "summarised": 0}


def test_the_ring_allocates_nothing_as_it_fills() -> None:
    # a daemon's memory must be flat from warm-up on (the reliability soak's < 1 % RSS)
    timer = StageTimer(capacity=2000)
    t = 0.0
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for _ in range(2000):
            t += 1e-3
            timer.start(t)
            for stage in STAGES:
                timer.mark(stage)
            timer.end()
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert grown < 20_000, grown  # bytes; a float object per mark would be ~600 kB here
