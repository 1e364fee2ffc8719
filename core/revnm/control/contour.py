"""Cross-coupled contour control: feedback of the arm tip's error *across* the path.

Beyond the paper (issue 14). Path RMSE (eq 33) counts the tip's distance to the path, not
its lag along it, but a joint-space PD sees both only as two joint errors: on a straight
stroke whose tip lags 3 cm along the path while standing 1 cm off it, the PD pulls mostly on
the lag. What is left of the path error below 0.2 Hz is such a slow cross-track drift (the
feedforward's mismatch near the joints' rate limits, a load that changes along the path:
docs/PRECISION.md). Koren's cross-coupled controller (Koren, "Cross-coupled biaxial computer
control for manufacturing systems", ASME J. Dyn. Sys. Meas. Control 102, 1980) closes a loop
on that error alone. Here, with the reference tip p_ref and its velocity pd_ref (m, m/s, the
task's own: :class:`revnm.control.trajectory.Reference`) and the tip p = f(q) of the measured
joints (:meth:`revnm.kinematics.Kinematics.tip_position`):

    n   = (-pd_y, pd_x) / |pd_ref|                 unit normal of the path at the reference
    e_n = n . (p_ref - p)                          m, the cross-track error (+ left of travel)
    dq  = J(q)^-1 n e_n                            rad, the joint move that cancels it
    w_c = gain * LP(dq) + ki * integral(dq) dt     u per joint, joint space (+ raises q)

J the tip Jacobian (m/rad); LP a first-order low pass of corner ``cutoff`` (Hz; 0: none).
Why the low pass: the drift this loop is for lies below 1 Hz, while the loop gain it adds at
1-3 Hz is what makes the oil column's resonance ring (on the 39 t's experiment circle a gain
of 5 u/rad on both joints took the path from 1.2 to 1.6 cm without it, integral off, and
held it at 1.1 cm with a 1 Hz corner and an integral, seed 0): the classical lag
compensator, low-frequency gain without a higher crossover. n . (p_ref - p) is the distance
to the path's tangent at p_ref: it differs from the distance to the path by about L^2 / 2R
for a lag L along a path of radius R (3 cm on a 1 m circle: 0.05 cm). Like the integral
action of :mod:`revnm.control.damping` it is added on the PD's side (through the dead-zone
inverse); its integral is frozen while the start logic holds integrators, across a gap of
lost states and while the reference stands (|pd_ref| below ``min_speed``: no path
direction), and is clamped to ``limit``; the low pass restarts (at dq) after a gap and where
the path had no direction. Off by default (gain and ki 0); its component is ``contour``.

Two joints (boom and arm, the planar tip of the paper's eq 33). Real-time path:
:meth:`ContourFeedback.update`, Python floats only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from revnm.config import Section
from revnm.control._config import per_joint_values
from revnm.control.damping import MAX_GAP_PERIODS
from revnm.kinematics import Kinematics
from revnm.machine import MachineDescription

__all__ = ["CONTOUR_KEYS", "ContourFeedback", "contour_feedback_from_config"]

FloatArray = np.ndarray

CONTOUR_KEYS = {
    "contour_gain": "u per rad of the joint move that cancels the cross-track error (0: off)",
    "contour_ki": "u per rad s of its integral (0: off), per joint",
    "contour_limit": "command units, the bound of the integral's share of u, per joint",
    "contour_cutoff": "Hz, the low pass on the proportional part's joint move (0: none)",
    "contour_min_speed": "m/s, the reference tip speed below which the path has no direction",
}
"""The controller section's contour keys (module docstring)."""

MIN_SINE = 0.1
"""|sin q_arm| below which the arm is too near straight for J^-1 (the tip moves little across
the arm's line): no contour action there. The 39 t's arm works at |sin q_arm| >= 0.5."""


class ContourFeedback:
    """Cross-track error feedback through the tip Jacobian (module docstring).

    links: (l1, l2) m, boom and arm lengths; gain: (2,) u/rad; ki: (2,) u/(rad s); limit:
    (2,) command units (> 0); cutoff: (2,) Hz (0: no low pass); min_speed: m/s (> 0); period:
    s, the nominal sampling period (a longer gap than
    :data:`~revnm.control.damping.MAX_GAP_PERIODS` periods is not integrated and restarts the
    low pass)."""

    def __init__(
        self,
        links: Sequence[float],
        gain: FloatArray,
        ki: FloatArray,
        limit: FloatArray,
        *,
        cutoff: FloatArray | None = None,
        min_speed: float = 0.01,
        period: float,
    ) -> None:
        if len(links) != 2:
            raise ValueError(f"contour control needs two links (boom, arm), got {len(links)}")
        self.links = (float(links[0]), float(links[1]))
        self.gain = _non_negative("contour_gain", gain)
        self.ki = _non_negative("contour_ki", ki)
        self.limit = _non_negative("contour_limit", limit)
        self.cutoff = _non_negative("contour_cutoff", np.zeros(2) if cutoff is None else cutoff)
        if np.any(self.limit <= 0.0) or not min_speed > 0.0 or not period > 0.0:
            raise ValueError("contour_limit, contour_min_speed and the period must be > 0")
        self.min_speed = float(min_speed)
        self.period = float(period)
        self._gain, self._ki = self.gain.tolist(), self.ki.tolist()
        self._limit = self.limit.tolist()
        self._cutoff = self.cutoff.tolist()
        self._filtering = any(c > 0.0 for c in self._cutoff)
        self.reset()

    @property
    def active(self) -> bool:
        return bool(np.any(self.gain > 0.0) or np.any(self.ki > 0.0))

    def reset(self) -> None:
        self.integral = [0.0, 0.0]  #: ki * integral(dq) dt per joint, u (clamped)
        self.filtered: list[float] | None = None  #: LP(dq) per joint, rad (None: restart)
        self.error = 0.0  #: e_n of the last tick, m (0 without a path direction)

    def joint_move(
        self, q: Sequence[float], p_ref: Sequence[float], pd_ref: Sequence[float]
    ) -> tuple[float, float] | None:
        """dq (rad, boom and arm) that moves the tip of joints ``q`` (rad) onto the path's
        tangent at ``p_ref`` (m) along its normal, or None where the path has no direction
        (|pd_ref| < min_speed, m/s) or J is near singular. Sets :attr:`error` (e_n, m)."""
        vx, vy = float(pd_ref[0]), float(pd_ref[1])
        speed = math.hypot(vx, vy)
        q1, q2 = float(q[0]), float(q[1])
        s2 = math.sin(q2)
        if not speed >= self.min_speed or abs(s2) < MIN_SINE:
            self.error = 0.0
            return None
        nx, ny = -vy / speed, vx / speed
        l1, l2 = self.links
        a1, a12 = q1, q1 + q2
        c1, s1, c12, s12 = math.cos(a1), math.sin(a1), math.cos(a12), math.sin(a12)
        x, y = l1 * c1 + l2 * c12, l1 * s1 + l2 * s12
        e = nx * (float(p_ref[0]) - x) + ny * (float(p_ref[1]) - y)
        self.error = e
        # J = [[-l1 s1 - l2 s12, -l2 s12], [l1 c1 + l2 c12, l2 c12]], det J = l1 l2 sin q2
        det = l1 * l2 * s2
        dx, dy = nx * e, ny * e
        dq1 = (l2 * c12 * dx + l2 * s12 * dy) / det
        dq2 = (-(l1 * c1 + l2 * c12) * dx - (l1 * s1 + l2 * s12) * dy) / det
        return dq1, dq2

    def update(
        self,
        q: Sequence[float],
        p_ref: Sequence[float] | None,
        pd_ref: Sequence[float] | None,
        dt: float,
        *,
        hold: bool = False,
    ) -> list[float]:
        """w_c per joint (u, joint space, + raises q) for the measured joints ``q`` (rad) and
        the reference tip ``p_ref`` (m) and velocity ``pd_ref`` (m/s; None: no tip reference,
        only the integral's held value), ``dt`` s after the previous tick. Real-time path."""
        move = None if p_ref is None or pd_ref is None else self.joint_move(q, p_ref, pd_ref)
        if move is None:
            self.error = 0.0
            self.filtered = None
            return list(self.integral)
        in_stream = 0.0 < dt <= MAX_GAP_PERIODS * self.period
        if not hold and in_stream:
            self.integral = [
                min(max(i + k * d * dt, -lim), lim)
                for i, k, d, lim in zip(self.integral, self._ki, move, self._limit, strict=True)
            ]
        proportional = self._low_pass(move, dt if in_stream else 0.0)
        return [g * d + i for g, d, i in zip(self._gain, proportional, self.integral, strict=True)]

    def _low_pass(self, move: Sequence[float], dt: float) -> Sequence[float]:
        """LP(dq) per joint (a joint with cutoff 0 passes dq through); ``dt`` 0 restarts the
        filter at dq (the first tick with a path direction, after a gap)."""
        previous = self.filtered
        if not self._filtering or previous is None or dt <= 0.0:
            self.filtered = list(move)
            return move
        self.filtered = [
            # cutoff 0: dq itself, not y + (d - y)
            y + (1.0 - math.exp(-2.0 * math.pi * c * dt)) * (d - y) if c > 0.0 else d
            for y, c, d in zip(previous, self._cutoff, move, strict=True)
        ]
        return self.filtered


def _non_negative(name: str, value: FloatArray) -> FloatArray:
    out = np.asarray(value, dtype=float)
    if out.shape != (2,) or np.any(~np.isfinite(out)) or np.any(out < 0.0):
        raise ValueError(f"{name} must be two finite numbers >= 0, got {out}")
    return out


def contour_feedback_from_config(
    sec: Section, machine: MachineDescription, *, period: float
) -> ContourFeedback | None:
    """The controller section's contour keys (:data:`CONTOUR_KEYS`; defaults: gain and ki 0,
    limit 0.2, cutoff 0 (no low pass), min_speed 0.01 m/s), or None when both gains are 0 for
    every joint. A machine with other than two joints may not set them."""
    joints = machine.joint_names
    n = len(joints)
    gain = per_joint_values(sec, "contour_gain", joints, np.zeros(n), ge=0.0, le=1000.0)
    ki = per_joint_values(sec, "contour_ki", joints, np.zeros(n), ge=0.0, le=1000.0)
    limit = per_joint_values(sec, "contour_limit", joints, np.full(n, 0.2), gt=0.0, le=1.0)
    cutoff = per_joint_values(sec, "contour_cutoff", joints, np.zeros(n), ge=0.0, le=100.0)
    min_speed = sec.number("contour_min_speed", 0.01, gt=0.0, le=1.0)
    if not (np.any(gain > 0.0) or np.any(ki > 0.0)):
        return None
    if n != 2:
        raise sec.error("contour_gain", f"contour control needs two joints, {machine.name} has {n}")
    links = Kinematics.from_machine(machine).link_length
    return ContourFeedback(
        links, gain, ki, limit, cutoff=cutoff, min_speed=min_speed, period=period
    )
