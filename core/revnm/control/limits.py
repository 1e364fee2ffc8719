"""Command limiting: soft joint limits, saturation, slew rate, and the resume rule.

Applied to every controller output, in this order (each stage sees the previous one's
output):

0. a command that is not finite is replaced by neutral (and flagged);
1. soft joint limits: a command that drives a cylinder towards the end of its stroke is
   scaled by k(d) when the piston is within ``soft_limit_margin`` m (the machine
   description) of that end, with d the distance to the end:

       k = 1 for d >= margin,   k = 0 for d <= z = zero_fraction * margin,
       k = 3x^2 - 2x^3, x = (d - z) / (margin - z), between   (smooth: C1)

   Valve flow, hence piston speed, goes roughly with the command, so the piston decelerates
   as it nears the end and stops short of it (with the dead zone, before k reaches 0).
   Commands that drive away from the end are never scaled. Tasks are checked to stay inside
   the margins (:func:`revnm.control.trajectory.check_trajectory`), so this acts only on
   overshoots, faults and tasks that start from a parked machine.
2. saturation to ``command.max_abs``;
3. slew rate: the change from the previous output is at most ``command.max_rate`` (1/s) times
   dt, with dt capped at the nominal sampling period, so a gap between states never allows
   a larger step than one tick's worth.

Resume rule: :meth:`CommandLimiter.reset` sets the previous output, from which the slew limit
counts, to neutral or to the cab's reported applied command (PROTOCOL.md State ``u``). Called
whenever driving starts again after any hold, so the first drive command after a hold is
within one slew step of what the valves are doing ("resumes motion without any step in the
command beyond its rate limit", PROTOCOL.md, Controller watchdog).

Real-time path: :meth:`CommandLimiter.apply` (small numpy arithmetic only).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from revnm._frozen import constructor
from revnm.config import Section
from revnm.control._floats import floats
from revnm.kinematics import Kinematics
from revnm.machine import MachineDescription

__all__ = ["CommandLimiter", "LimitedCommand", "soft_limit_scale"]

FloatArray = np.ndarray


def soft_limit_scale(distance: FloatArray, margin: FloatArray, zero_fraction: float) -> FloatArray:
    """k(d) of the module docstring: 1 beyond ``margin`` (m), 0 within ``zero_fraction``
    of it, smooth in between. Element-wise."""
    z = zero_fraction * margin
    span = np.maximum(margin - z, 1e-12)
    x = np.minimum(np.maximum((distance - z) / span, 0.0), 1.0)  # (np.clip is slower)
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True, slots=True)
class LimitedCommand:
    """The limiter's output and which limits shaped it (per joint), for telemetry.

    u: (n,) the command to send; requested: (n,) the controller's command;
    soft_scale: (n,) k of the soft joint limits (1 = not acting);
    saturated / rate_limited: (n,) bool, the stage changed the command;
    invalid: (n,) bool, the requested command was not finite (treated as neutral).
    """

    u: FloatArray
    requested: FloatArray
    soft_scale: FloatArray
    saturated: FloatArray
    rate_limited: FloatArray
    invalid: FloatArray

    def active(self, joints: Sequence[str]) -> tuple[str, ...]:
        """Active limits as ``"<limit>:<joint>"`` (``invalid``, ``soft``, ``saturation``,
        ``rate``)."""
        out = []
        flags = zip(
            joints,
            self.invalid.tolist(),
            self.soft_scale.tolist(),
            self.saturated.tolist(),
            self.rate_limited.tolist(),
            strict=True,
        )
        for name, invalid, soft_scale, saturated, rate_limited in flags:
            if invalid:
                out.append(f"invalid:{name}")
            if soft_scale < 1.0:
                out.append(f"soft:{name}")
            if saturated:
                out.append(f"saturation:{name}")
            if rate_limited:
                out.append(f"rate:{name}")
        return tuple(out)


_limited = constructor(LimitedCommand)  # (every tick's, built through its slots)


class CommandLimiter:
    """See the module docstring.

    Parameters:
        kin: the machine's kinematics (strokes, soft-limit margins, eq 2).
        max_abs: command bound, in (0, 1].
        max_rate: slew limit, 1/s.
        period: nominal sampling period, s (caps dt of the slew limit).
        zero_fraction: where in the margin the soft-limit scale reaches 0 (0..1; default
            0.25: 15 mm before the end with the default 60 mm margin).
    """

    def __init__(
        self,
        kin: Kinematics,
        max_abs: float,
        max_rate: float,
        *,
        period: float = 0.05,
        zero_fraction: float = 0.25,
    ) -> None:
        if not 0.0 < max_abs <= 1.0 or not max_rate > 0.0 or not period > 0.0:
            raise ValueError("need 0 < max_abs <= 1, max_rate > 0 and period > 0")
        if not 0.0 <= zero_fraction < 1.0:
            raise ValueError(f"zero_fraction must be in [0, 1), got {zero_fraction}")
        self.kin = kin
        self.max_abs = max_abs
        self.max_rate = max_rate
        self.period = period
        self.zero_fraction = zero_fraction
        self._previous = np.zeros(kin.link_length.size)
        self._previous_floats = self._previous.tolist()  # (the same, for apply's loop)
        # soft_limit_scale's constants per joint, as Python floats for apply's scalar loop
        z = zero_fraction * kin.soft_margin
        span = np.maximum(kin.soft_margin - z, 1e-12)
        self._soft = tuple(zip(kin.stroke.tolist(), z.tolist(), span.tolist(), strict=True))

    @classmethod
    def from_machine(cls, machine: MachineDescription, **options: float) -> CommandLimiter:
        return cls(
            Kinematics.from_machine(machine),
            machine.command.max_abs,
            machine.command.max_rate,
            period=machine.sampling_period,
            **options,
        )

    @classmethod
    def from_config(cls, sec: Section, machine: MachineDescription) -> CommandLimiter:
        """Keys (optional): ``max_abs`` and ``max_rate`` (may only tighten the machine's
        ``command`` limits), ``zero_fraction``."""
        cmd = machine.command
        out = cls(
            Kinematics.from_machine(machine),
            sec.number("max_abs", cmd.max_abs, gt=0.0, le=cmd.max_abs),
            sec.number("max_rate", cmd.max_rate, gt=0.0, le=cmd.max_rate),
            period=machine.sampling_period,
            zero_fraction=sec.number("zero_fraction", 0.25, ge=0.0, lt=1.0),
        )
        sec.done()
        return out

    @property
    def previous(self) -> FloatArray:
        """The last output (what the slew limit counts from)."""
        return self._previous.copy()

    def reset(self, u_applied: FloatArray | None = None) -> None:
        """Count the slew limit from ``u_applied`` (the cab's applied command) or neutral."""
        n = self._previous.size
        if u_applied is None:
            self._previous = np.zeros(n)
        else:
            u = np.asarray(u_applied, dtype=float)
            self._previous = np.clip(np.where(np.isfinite(u), u, 0.0), -self.max_abs, self.max_abs)
        self._previous_floats = self._previous.tolist()

    def apply(self, u: FloatArray, q: FloatArray, dt: float) -> LimitedCommand:
        """Limit the controller's command ``u`` at measured angles ``q`` (rad), ``dt`` s after
        the previous command. Real-time path: per joint in Python floats (soft_limit_scale's
        arithmetic, and the clips as numpy's minimum / maximum decide, NaN and signed zeros
        included), without a dozen numpy calls on 2-element arrays."""
        requested = floats(u)  # (the array below is a copy: the result never changes later)
        y = self.kin.piston_positions(floats(q))
        max_abs = self.max_abs
        step = self.max_rate * min(max(dt, 0.0), self.period)
        out, invalid, scales, saturated, rate_limited = [], [], [], [], []
        columns = zip(requested, y, self._soft, self._previous_floats, strict=True)
        isnan, isfinite = math.isnan, math.isfinite
        for r, yi, (stroke, z, span), previous in columns:
            bad = not isfinite(r)
            f = 0.0 if bad else r  # never trust a NaN: that joint goes neutral
            scale = 1.0
            if f != 0.0:
                # distance to the stroke end the command drives towards (+u extends: y grows)
                x = (((stroke - yi) if f > 0.0 else yi) - z) / span
                if isnan(x):  # position unknown: do not drive
                    scale = 0.0
                else:
                    x = min(max(x, 0.0), 1.0)
                    scale = x * x * (3.0 - 2.0 * x)
            soft = f * scale
            # np.minimum(np.maximum(soft, -max_abs), max_abs), then the same within the slew
            # step around the previous output, as numpy's float64 maximum / minimum decide:
            # NaN if either is NaN, of equal values (signed zeros) the second
            low, high = -max_abs, max_abs
            a = soft if soft > low or isnan(soft) else low
            clipped = a if a < high or isnan(a) else high
            low, high = previous - step, previous + step
            a = clipped if clipped > low or isnan(clipped) else low
            value = a if a < high or isnan(a) else high
            invalid.append(bad)
            scales.append(scale)
            saturated.append(clipped != soft)
            rate_limited.append(value != clipped)
            out.append(value)
        # two array builds instead of six: the fields are rows (views) of these
        values = np.array((out, scales, requested))
        flags = np.array((invalid, saturated, rate_limited))
        self._previous, self._previous_floats = values[0], out
        # = LimitedCommand(u, requested, soft_scale, saturated, rate_limited, invalid)
        return _limited(values[0], values[2], values[1], flags[1], flags[2], flags[0])
