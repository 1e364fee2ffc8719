"""Supply-deficit feedforward: close the open-centre bypass when a joint has no pressure to move.

Beyond the paper (issue 14). On an open-centre valve block with negative flow control the
supply pressure is not the pump's to hold: the pump's standby flow returns to tank through
the centre bypass, which every spool throttles as it opens (in series), and the pump strokes
up only as the bypass flow falls. So a joint commanded a little past its valve's dead zone
moves only if *another* spool has closed the bypass, or once its own has closed it far
enough to lift the supply above the pressure its inlet chamber holds. The emulated 39 t shows
this as the largest boom errors of the slow paths (docs/PRECISION.md): when the arm's
command crosses neutral (a reversal of a figure eight, the end of a grading stroke) with the
boom's spool only slightly open, the supply falls from 200 to 30 bar, under the boom's 100
bar cap pressure, the boom stalls until its PD error has grown the command to 0.7 (10-15
mrad behind), and then surges once the pump has stroked up. A per-joint model of the
motion alone (the shipped RevNM reads no pressures and not the other joints' commands)
cannot see it coming, and a PD sees it only as the error it leaves.

The measured pressures show it directly. Per joint, with the valve direction s the reference
asks for (s = sign(d qd_ref), d the joint's valve direction; 0 while |qd_ref| <= ``speed``:
a standing joint asks for no flow) and the pressure of the chamber that direction feeds,
p_in = p_cap for s > 0 (supply -> cap, extending) and p_rod for s < 0:

    deficit = max(0, p_in + margin - p_supply)                      Pa
    u_s     = s * min(gain * deficit / P_REF, limit)                valve side

(``gain`` command per 100 bar; ``margin`` Pa, the pressure drop the inlet's metering edge
needs to pass flow). While the supply stands below what the joint needs, the spool is opened
further in the direction it must move; this closes more of the bypass, the supply rises, and
the term fades as the deficit closes: the spool stands where the load can be lifted, which is
the load-dependent breakaway an open-centre valve has (the 39 t boom's ~0.24-0.3 against its
valve's D_r of 0.1). A joint moved by its load (the boom lowering, an arm swung down by
gravity: p_in near tank) has no deficit and gets nothing. Valve side, after the dead-zone
inverse, like :class:`revnm.control.damping.PressureFeedback`: the term is in command units of
the spool, not a joint-space demand. A state without the supply pressure or a joint without
its chamber pressures gets no term (its value is NaN: nothing is guessed).

Off by default (gain 0); its component is ``supply``. It needs the cab's pressure channels
(PROTOCOL.md State ``p``, ``pump_p``), which every machine the project runs on sends.

Real-time path: :meth:`SupplyAssist.update`, Python floats only.
"""

from __future__ import annotations

import math

import numpy as np

from revnm.config import Section
from revnm.control._config import checked_gains, per_joint_values
from revnm.control.damping import P_REF
from revnm.machine import MachineDescription

__all__ = ["SUPPLY_KEYS", "SupplyAssist", "supply_assist_from_config"]

FloatArray = np.ndarray

SUPPLY_KEYS = {
    "supply_gain": "command per 100 bar of supply below the inlet chamber (0: off), per joint",
    "supply_margin": "Pa, the supply's margin over the inlet chamber's pressure, per joint",
    "supply_limit": "command units, the bound of the term, per joint",
    "supply_speed": "rad/s, the reference rate below which a joint asks for no flow",
}
"""The controller section's supply-deficit keys (module docstring)."""


class SupplyAssist:
    """The supply-deficit feedforward per joint, valve side (module docstring).

    gain: (n,) command per :data:`~revnm.control.damping.P_REF` Pa of deficit; margin: (n,)
    Pa; limit: (n,) command units (> 0); direction: (n,) the joints' valve directions (+1 or
    -1: the valve sign that raises q); speed: rad/s (> 0)."""

    def __init__(
        self,
        gain: FloatArray,
        margin: FloatArray,
        limit: FloatArray,
        direction: FloatArray,
        *,
        speed: float,
    ) -> None:
        self.gain = checked_gains("supply_gain", gain)
        self.margin = checked_gains("supply_margin", margin)
        self.limit = checked_gains("supply_limit", limit, positive=True)
        self.direction = np.asarray(direction, dtype=float)
        self.speed = float(checked_gains("supply_speed", speed, positive=True))
        shape = self.direction.shape
        # update's per-joint constants as Python floats
        self._gain = (np.broadcast_to(self.gain, shape) / P_REF).tolist()
        self._margin = np.broadcast_to(self.margin, shape).tolist()
        self._limit = np.broadcast_to(self.limit, shape).tolist()
        self._direction = self.direction.tolist()

    @property
    def active(self) -> bool:
        return bool(np.any(self.gain > 0.0))

    def update(
        self,
        qd_ref: list[float],
        pressures: FloatArray | None,
        supply_pressure: float | None,
    ) -> list[float]:
        """u_s per joint (valve side) for the reference rates ``qd_ref`` (rad/s) and this
        tick's [cap, rod] pressures (Pa, (n, 2) or None) and supply pressure (Pa or None).
        Real-time path."""
        n = len(self._direction)
        if pressures is None or supply_pressure is None or not math.isfinite(supply_pressure):
            return [0.0] * n
        out = []
        sides = np.asarray(pressures, dtype=float).tolist()
        speed = self.speed
        for rate, d, (cap, rod), gain, margin, limit in zip(
            qd_ref, self._direction, sides, self._gain, self._margin, self._limit, strict=True
        ):
            valve = d * rate
            if not abs(valve) > speed:  # a standing joint asks for no flow
                out.append(0.0)
                continue
            deficit = (cap if valve > 0.0 else rod) + margin - supply_pressure
            if not deficit > 0.0:  # enough supply, or no pressure for the joint (NaN)
                out.append(0.0)
                continue
            term = min(gain * deficit, limit)
            out.append(term if valve > 0.0 else -term)
        return out


def supply_assist_from_config(
    sec: Section, machine: MachineDescription, direction: FloatArray
) -> SupplyAssist | None:
    """The controller section's supply keys (:data:`SUPPLY_KEYS`; defaults: gain 0, margin
    10 bar, limit 0.3, speed 0.005 rad/s), or None when the gain is 0 for every joint."""
    joints = machine.joint_names
    n = len(joints)
    gain = per_joint_values(sec, "supply_gain", joints, np.zeros(n), ge=0.0, le=10.0)
    margin = per_joint_values(sec, "supply_margin", joints, np.full(n, 1.0e6), ge=0.0, le=1.0e8)
    limit = per_joint_values(sec, "supply_limit", joints, np.full(n, 0.3), gt=0.0, le=1.0)
    speed = sec.number("supply_speed", 0.005, gt=0.0, le=1.0)
    if not np.any(gain > 0.0):
        return None
    return SupplyAssist(gain, margin, limit, direction, speed=speed)
