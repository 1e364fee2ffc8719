"""Per-stage times of the daemon's tick (issue 13): where the reaction latency goes.

The sans-IO core never reads a clock; it calls an injected ``mark(stage)`` at the end of
each stage (:meth:`revnm.control.ControlLoop.set_stage_timer`), and this shell-side timer
reads ``time.perf_counter`` and files the time since the previous mark under that stage.
A tick's row of stage times goes into a preallocated ring of the last ``capacity`` ticks;
:meth:`StageTimer.summary` (not real-time) reports p50 / p99 / max / mean per stage in us,
logged with the daemon's ``stopped`` line (and the debug ``stats`` lines), which is where
``tools/bench_daemon.py`` reads them.

Cost: one ``perf_counter`` call, a dict lookup and a float add per mark, about a dozen
marks a tick (a few us of a tick of hundreds of us).

Stages, in tick order:

============  ===================================================================
decode        datagram to accepted state (codec, HMAC, freshness, arming: the link)
estimation    state message to :class:`~revnm.control.estimation.Measurement` (rates)
checks        plausibility checks
supervisor    the supervisor's transition (and everything of a tick that is not RUNNING)
reference     start logic, motion monitor, trajectory clock, reference sample
features      the hybrid's feature histories and model inputs (h)
model         the ONNX runs of the model
controller    the control law's arithmetic (PD, compensation, eq 16-21)
limiting      command limiter and the tick's result
encode        the command datagram
send          the socket's sendto
telemetry     the telemetry row handed to the writer thread
other         the tick's bookkeeping (transition logs, overrun monitor, watchdog)
============  ===================================================================
"""

from __future__ import annotations

import time
from array import array

import numpy as np

__all__ = ["STAGES", "StageTimer"]

STAGES = (
    "decode",
    "estimation",
    "checks",
    "supervisor",
    "reference",
    "features",
    "model",
    "controller",
    "limiting",
    "encode",
    "send",
    "telemetry",
    "other",
)


class StageTimer:
    """Stage times (s) of the last ``capacity`` ticks; see the module docstring.

    Real-time path: :meth:`start`, :meth:`__call__` (a mark), :meth:`end`.
    """

    def __init__(self, capacity: int = 16_384) -> None:
        self.capacity = capacity
        self._index = {name: i for i, name in enumerate(STAGES)}
        # C doubles, written here: a ring of Python float lists grew by a new float object per
        # mark until it wrapped (16k ticks, 14 min at 20 Hz: +4 % RSS in the reliability soak)
        self._zero = array("d", [0.0] * len(STAGES))
        self._rows = [array("d", self._zero) for _ in range(capacity)]
        self._row = self._rows[0]
        self._ticks = 0
        self._last = 0.0

    def start(self, t: float) -> None:
        """A tick begins at ``t`` (perf_counter s, read by the caller at the datagram's
        arrival). Real-time path."""
        self._row = self._rows[self._ticks % self.capacity]
        self._row[:] = self._zero
        self._last = t

    def mark(self, stage: str) -> None:
        """The stage ``stage`` ends now. Real-time path (hand the bound method to the loop:
        a call through it is cheaper than one through ``__call__``)."""
        t = time.perf_counter()
        self._row[self._index[stage]] += t - self._last
        self._last = t

    __call__ = mark

    def end(self) -> None:
        """The tick is complete: keep its row. Real-time path."""
        self._ticks += 1

    @property
    def ticks(self) -> int:
        """Ticks timed since the start (the summary covers the last ``capacity``)."""
        return self._ticks

    def reset(self) -> None:
        """Forget the ticks timed so far (e.g. after a warm-up). Not real-time."""
        self._ticks = 0

    def summary(self) -> dict[str, object]:
        """{ticks, stages: {stage: {p50, p99, max, mean} us}, total: the same for the sum}.
        Not real-time (numpy over the ring)."""
        n = min(self._ticks, self.capacity)
        out: dict[str, object] = {"ticks": self._ticks, "summarised": n}
        if n == 0:
            return out
        us = np.array(self._rows[:n]) * 1e6
        stats = {name: _stats(us[:, i]) for i, name in enumerate(STAGES)}
        out["stages_us"] = stats
        out["total_us"] = _stats(us.sum(axis=1))
        return out


def _stats(values: np.ndarray) -> dict[str, float]:
    return {
        "p50": round(float(np.percentile(values, 50)), 1),
        "p99": round(float(np.percentile(values, 99)), 1),
        "max": round(float(values.max()), 1),
        "mean": round(float(values.mean()), 1),
    }
