"""The cab computer's sensor chain: readings -> injected sensor faults -> validity check.

Channels are those of `faults.sensor_channels` (angles rad, pressures Pa, displacement
fraction). After the scenario's sensor faults are applied, the cab checks every reading the
way a real cab checks its 4-20 mA inputs: a reading that is not finite or lies outside the
channel's measuring range is *invalid*. Any invalid channel raises status bit 4 (sensor
fault) for that state; the bit is live (cleared as soon as every channel reads valid again,
the controller's 20-state arming rule then gates recovery).

What goes on the wire (PROTOCOL.md forbids NaN and infinity, a datagram carrying them is
invalid as a whole): an invalid finite reading is sent as read, flagged by bit 4; a
non-finite one is replaced by that channel's last valid reading (the initial clean reading
before the first), also flagged by bit 4. So the controller never sees a NaN, and always
sees bit 4 when a value is not to be trusted.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from revnm_hil.faults import Component, FaultSpec, FaultType, Scenario, derive_rng, sensor_channels

__all__ = ["PRESSURE_RANGE", "SensorChain", "channel_ranges"]

PRESSURE_RANGE = (-5.0e5, 5.0e7)
"""Pa: a 0-500 bar transducer; below -5 bar (4 mA minus tolerance) reads as a wire fault."""
DISPLACEMENT_RANGE = (-0.05, 1.05)
"""Swashplate angle sensor range, fraction of full displacement, with 5 % tolerance."""
ANGLE_MARGIN = 0.1
"""rad beyond the mechanical joint range still accepted (sensor mounting tolerance)."""


def channel_ranges(
    joints: Sequence[str], q_min: np.ndarray, q_max: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) valid range per channel, in the order of `sensor_channels`."""
    low = [float(q) - ANGLE_MARGIN for q in q_min]
    high = [float(q) + ANGLE_MARGIN for q in q_max]
    for _ in joints:
        low += [PRESSURE_RANGE[0]] * 2
        high += [PRESSURE_RANGE[1]] * 2
    low += [PRESSURE_RANGE[0], DISPLACEMENT_RANGE[0]]
    high += [PRESSURE_RANGE[1], DISPLACEMENT_RANGE[1]]
    return np.array(low), np.array(high)


class SensorChain:
    """Applies the active sensor faults to one period's readings and checks them.

    Parameters:
        joints: the machine's joint names.
        low, high: valid range per channel (see `channel_ranges`).
        scenario: the run's scenario (faults of component ``sensor``).
        seed: run seed (noise draws).
        initial: the clean reading at sample 0, the first "last valid" values.
    """

    def __init__(
        self,
        joints: Sequence[str],
        low: np.ndarray,
        high: np.ndarray,
        scenario: Scenario,
        seed: int,
        initial: np.ndarray,
    ) -> None:
        self.names = sensor_channels(joints)
        self.low = np.asarray(low, dtype=float)
        self.high = np.asarray(high, dtype=float)
        self._scenario = scenario
        self._faults = scenario.of(Component.SENSOR)
        self._rng = {f.index: derive_rng(seed, f.index, 2) for f in self._faults}
        depth = 1 + max(
            (int(f.params["periods"]) for f in self._faults if "periods" in f.params), default=0
        )
        self._history = np.repeat(np.asarray(initial, dtype=float)[None, :], depth, axis=0)
        self._last_good = np.array(initial, dtype=float)
        self._frozen = {f.index: np.zeros(len(self.names)) for f in self._faults}
        self._activated_at = dict.fromkeys(self._frozen, -1)  # k of the current activation
        self._was_active = dict.fromkeys(self._frozen, False)
        self.invalid_mask = 0  #: bit c set when channel c was invalid in the last period

    def process(self, raw: np.ndarray, k: int) -> tuple[np.ndarray, int]:
        """Readings of period k as the cab sends them, and the invalid-channel bit mask.

        `raw` is the clean reading per channel. Real-time path (arrays of a few floats).
        """
        depth = self._history.shape[0]
        self._history[k % depth] = raw
        values = np.array(raw, dtype=float)
        active = self._scenario.active
        for fault in self._faults:
            on = active[fault.index]
            if on and not self._was_active[fault.index]:
                self._activated_at[fault.index] = k
                self._frozen[fault.index][:] = values  # stuck / slow start from here
            self._was_active[fault.index] = on
            if on:
                self._apply(fault, values, k, depth)
        invalid = ~(np.isfinite(values) & (values >= self.low) & (values <= self.high))
        mask = 0
        if invalid.any():
            for c in np.flatnonzero(invalid):
                mask |= 1 << int(c)
                if not math.isfinite(values[c]):
                    values[c] = self._last_good[c]  # the wire forbids NaN / inf
            valid = ~invalid
            self._last_good[valid] = values[valid]
        else:
            self._last_good[:] = values
        self.invalid_mask = mask
        return values, mask

    def _apply(self, fault: FaultSpec, values: np.ndarray, k: int, depth: int) -> None:
        channels = fault.channels
        kind = fault.type
        p = fault.params
        if kind is FaultType.STUCK:
            for c in channels:
                values[c] = self._frozen[fault.index][c]
        elif kind is FaultType.GARBAGE:
            rng = self._rng[fault.index]
            for c in channels:
                values[c] += p["std"] * rng.gauss(0.0, 1.0)
        elif kind in (FaultType.NAN, FaultType.OFF):
            for c in channels:
                values[c] = math.nan
        elif kind is FaultType.OUT_OF_RANGE:
            for c in channels:
                span = self.high[c] - self.low[c]
                values[c] = p.get("value", self.high[c] + 0.1 * span)
        elif kind is FaultType.WRONG:
            for c in channels:
                values[c] = p["value"] if "value" in p else values[c] + p["offset"]
        elif kind is FaultType.DELAYED:
            age = min(int(p["periods"]), k)  # before sample 0 there is only sample 0
            old = self._history[(k - age) % depth]
            for c in channels:
                values[c] = old[c]
        elif kind is FaultType.SLOW:
            frozen = self._frozen[fault.index]
            if (k - self._activated_at[fault.index]) % int(p["periods"]) == 0:
                frozen[:] = values  # a fresh reading this period
            for c in channels:
                values[c] = frozen[c]
