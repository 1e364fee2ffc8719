"""Moment-arm gain schedule: the feedback's gain follows the cylinder's lever with the pose.

Beyond the paper (issue 14). A joint-space feedback u = kp e_q acts on a cylinder, not on
the joint: the valve meters a flow Q about proportional to the spool's opening, the joint
turns at qd = Q / (A J) (A the inlet's area, J = dy/dq the cylinder's moment arm, eq 2), and
the link's inertia I reaches the cylinder as a mass I / J^2. So one kp is two loops: where the
moment arm is short the same error opens the same spool for a faster joint (the loop's
crossover ~ kp K / (A J) rises as 1 / J) on a softer hydraulic spring (the valve-cylinder-mass
resonance, ~ sqrt(k_h J^2 / I), falls as J). On the emulated 39 t the boom's moment arm falls
from 0.92 m/rad at q = 0.1 rad to 0.58 at 0.76 (the experiment circle's top), and the boom's
rate per command measured on that circle is 1.5-2 x what the same command gives on the
grading stroke, low in the workspace: a boom gain a grading stroke can take (kp 30) rings at
1 Hz on the circle (docs/PRECISION.md, "The moment arm").

The schedule multiplies the joint's feedback, its ``proportional``, ``derivative``,
``integral`` and ``contour`` components, by

    f(q_ref) = (J(q_ref) / J(q_mid)) ^ exponent                      (dimensionless)

per joint, J from the description's cylinder geometry (:meth:`revnm.kinematics.Kinematics.
moment_arms`), q_mid the middle of the joint's range (where the configured gains hold as
given). ``exponent`` 1 is feedback on the piston's error e_y = J e_q (the crossover held);
2 also holds the crossover's ratio to the resonance; 0 is off. Evaluated on the reference's
angles, not the measured ones: the gain is a function of where the joint should be, so the
sensors' noise does not modulate it. What it leaves alone: the model's inversion (the RevNM
knows its own gain), the velocity feedforward ``kff``, the dead-zone inverse and the
valve-side terms (pressure feedback, supply feedforward), which are not feedback on the
joint's error. The factor over the joint's whole range is bounded by the moment arm's range
(:attr:`MomentArmSchedule.factor_range`; the 39 t boom: 0.56-1.09 for exponent 1).

Off by default (exponent 0 for every joint). Needs only the description's ``joints`` section:
no plant truth, no identification.

Real-time path: :meth:`MomentArmSchedule.factors`, Python floats only.
"""

from __future__ import annotations

import numpy as np

from revnm.config import Section
from revnm.control._config import checked_gains, per_joint_values
from revnm.kinematics import Kinematics
from revnm.machine import MachineDescription

__all__ = ["SCHEDULE_KEYS", "MomentArmSchedule", "moment_arm_schedule_from_config"]

FloatArray = np.ndarray

SCHEDULE_KEYS = {
    "schedule_exponent": "the feedback's gain as (J(q_ref) / J(q_mid)) ^ exponent, J the "
    "cylinder's moment arm (0: off), per joint",
}
"""The controller section's gain-schedule keys (module docstring)."""

MAX_EXPONENT = 4.0
"""The largest exponent accepted: beyond it a 39 t boom's gain would span more than 10 x."""


class MomentArmSchedule:
    """The moment-arm schedule of the feedback's gain per joint (module docstring).

    exponent: (n,) >= 0, dimensionless; kinematics: the machine's (its cylinder geometry and
    joint range)."""

    def __init__(self, exponent: FloatArray, kinematics: Kinematics) -> None:
        self.exponent = checked_gains("schedule_exponent", exponent)
        if np.any(self.exponent > MAX_EXPONENT):
            raise ValueError(f"schedule_exponent must be <= {MAX_EXPONENT:g}, got {exponent}")
        self.kinematics = kinematics
        lo, hi = kinematics.joint_limits()
        #: q_mid per joint, rad: the middle of the joint's range, where the factor is 1
        self.mid = (lo + hi) / 2.0
        #: J at q_mid per joint, m/rad (the joint_directions check keeps J's sign over a stroke)
        self.reference_arm = np.abs(kinematics.piston_jacobian(self.mid))
        arms = np.abs(kinematics.piston_jacobian(np.linspace(lo, hi, 65)))
        if np.any(~(arms > 0.0)):
            raise ValueError("a cylinder's moment arm vanishes inside its stroke")
        ratios = (arms / self.reference_arm) ** self.exponent
        #: (min, max) of the factor over each joint's range, (2, n)
        self.factor_range = np.stack((ratios.min(axis=0), ratios.max(axis=0)))
        shape = self.reference_arm.shape
        # factors' constants per joint as Python floats
        self._exponent = np.broadcast_to(self.exponent, shape).tolist()
        self._inverse_arm = (1.0 / self.reference_arm).tolist()

    @property
    def active(self) -> bool:
        return bool(np.any(self.exponent > 0.0))

    def factors(self, q_ref: list[float]) -> list[float]:
        """f per joint for the reference angles ``q_ref`` (rad, as a list). Real-time path."""
        return [
            (abs(arm) * inverse) ** e if e else 1.0
            for arm, inverse, e in zip(
                self.kinematics.moment_arms(q_ref), self._inverse_arm, self._exponent, strict=True
            )
        ]


def moment_arm_schedule_from_config(
    sec: Section, machine: MachineDescription
) -> MomentArmSchedule | None:
    """The controller section's ``schedule_exponent`` (:data:`SCHEDULE_KEYS`; default 0, one
    number or per joint), or None when it is 0 for every joint."""
    joints = machine.joint_names
    exponent = per_joint_values(
        sec, "schedule_exponent", joints, np.zeros(len(joints)), ge=0.0, le=MAX_EXPONENT
    )
    if not np.any(exponent > 0.0):
        return None
    return MomentArmSchedule(exponent, Kinematics.from_machine(machine))
