"""Joint <-> cylinder kinematics (eq 2) and arm-tip kinematics, vectorised with numpy.

Conventions (see the machine description): ``q[..., 0]`` is the boom angle above the horizontal,
``q[..., 1]`` the arm angle relative to the boom, rad; arm-tip positions ``(x, y)`` are metres
relative to the boom foot, x forward and y up. Every function takes arrays whose last axis is
the joint (or Cartesian) axis and broadcasts over any leading batch axes.

Each cylinder drives exactly one joint, so the Jacobian J = dy/dq of eq 2 is diagonal; it is
returned as its diagonal (shape ``(..., n)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from revnm.machine import MachineDescription

FloatArray = np.ndarray


def piston_geometry(a, b, offset, sign, closed_length, q):
    """(y, J) of eq 2 for one cylinder: piston position y = L - closed_length (m) and moment
    arm J = dy/dq (m/rad), with L = sqrt(a^2 + b^2 - 2 a b cos(offset + sign q)).

    Arithmetic and ufuncs only: works element-wise on arrays and on floats, and the emulator
    compiles this same function for its integrator.
    """
    theta = offset + sign * q
    length = np.sqrt(a * a + b * b - 2.0 * a * b * np.cos(theta))
    return length - closed_length, sign * a * b * np.sin(theta) / length


@dataclass(frozen=True)
class Kinematics:
    """Per-joint geometry as arrays of shape ``(n_joints,)``, built from a description."""

    link_length: FloatArray  #: m
    parent_pin: FloatArray  #: a, m
    child_pin: FloatArray  #: b, m
    angle_offset: FloatArray  #: rad
    sign: FloatArray  #: +1 or -1
    closed_length: FloatArray  #: m
    stroke: FloatArray  #: m
    soft_margin: FloatArray  #: m

    @classmethod
    def from_machine(cls, machine: MachineDescription) -> Kinematics:
        def arr(get) -> FloatArray:
            return np.array([get(j) for j in machine.joints], dtype=float)

        return cls(
            link_length=arr(lambda j: j.link_length),
            parent_pin=arr(lambda j: j.cylinder.parent_pin),
            child_pin=arr(lambda j: j.cylinder.child_pin),
            angle_offset=arr(lambda j: j.cylinder.angle_offset),
            sign=arr(lambda j: j.cylinder.sign),
            closed_length=arr(lambda j: j.cylinder.closed_length),
            stroke=arr(lambda j: j.cylinder.stroke),
            soft_margin=arr(lambda j: j.soft_limit_margin),
        )

    # --- eq 2: joint space <-> actuator space -------------------------------------------

    def pin_angle(self, q: FloatArray) -> FloatArray:
        """theta, rad: the angle at the joint between the two cylinder pins."""
        return self.angle_offset + self.sign * np.asarray(q, dtype=float)

    def cylinder_length(self, q: FloatArray) -> FloatArray:
        """L, m: pin-to-pin length by the law of cosines."""
        return self.piston_position(q) + self.closed_length

    def piston_position(self, q: FloatArray) -> FloatArray:
        """y, m: piston position from full retraction, in [0, stroke] inside the joint limits."""
        return self.piston_position_and_jacobian(q)[0]

    def piston_jacobian(self, q: FloatArray) -> FloatArray:
        """J = dy/dq, m/rad (the diagonal of eq 2's J): the cylinder's effective moment arm."""
        return self.piston_position_and_jacobian(q)[1]

    def piston_position_and_jacobian(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(y, J) together, sharing the trigonometry."""
        return piston_geometry(
            self.parent_pin,
            self.child_pin,
            self.angle_offset,
            self.sign,
            self.closed_length,
            np.asarray(q, dtype=float),
        )

    def piston_positions(self, q: list[float]) -> list[float]:
        """:meth:`piston_position` of one pose in Python floats (``q``: rad per joint, as a
        list): piston_geometry's operations in its order, math's cos and sqrt (sqrt is
        correctly rounded in both; cos agrees with numpy's float64 cos on the platforms
        tested). Real-time path (the limiter's soft limits, every tick)."""
        return [
            math.sqrt(a * a + b * b - 2.0 * a * b * math.cos(offset + sign * qi)) - closed
            for qi, (a, b, offset, sign, closed) in zip(q, self._geometry, strict=True)
        ]

    def moment_arms(self, q: list[float]) -> list[float]:
        """:meth:`piston_jacobian` of one pose in Python floats (``q``: rad per joint, as a
        list; m/rad): piston_geometry's J in math's sin, cos and sqrt. Real-time path (the
        feedback's gain schedule, :mod:`revnm.control.schedule`)."""
        out = []
        for qi, (a, b, offset, sign, _) in zip(q, self._geometry, strict=True):
            theta = offset + sign * qi
            length = math.sqrt(a * a + b * b - 2.0 * a * b * math.cos(theta))
            out.append(sign * a * b * math.sin(theta) / length)
        return out

    @property
    def lengths(self) -> tuple[float, ...]:
        """:attr:`link_length` as Python floats, m (cached: the real-time path's form)."""
        cached = self.__dict__.get("_lengths")
        if cached is None:
            cached = tuple(self.link_length.tolist())
            object.__setattr__(self, "_lengths", cached)
        return cached

    @property
    def _geometry(self) -> tuple[tuple[float, float, float, float, float], ...]:
        """Per joint (a, b, offset, sign, closed_length) as Python floats (cached)."""
        cached = self.__dict__.get("_geometry_floats")
        if cached is None:
            cached = tuple(
                zip(
                    self.parent_pin.tolist(),
                    self.child_pin.tolist(),
                    self.angle_offset.tolist(),
                    self.sign.tolist(),
                    self.closed_length.tolist(),
                    strict=True,
                )
            )
            object.__setattr__(self, "_geometry_floats", cached)
        return cached

    def piston_jacobian_slope(self, q: FloatArray) -> FloatArray:
        """dJ/dq, m/rad^2; then Jdot = dJ/dq * qdot (eq 2 and 4)."""
        a, b = self.parent_pin, self.child_pin
        theta = self.pin_angle(q)
        length = np.sqrt(a * a + b * b - 2.0 * a * b * np.cos(theta))
        ab = a * b
        return ab * np.cos(theta) / length - (ab * np.sin(theta)) ** 2 / length**3

    def joint_from_piston(self, y: FloatArray) -> FloatArray:
        """q = phi(y), rad: the inverse of :meth:`piston_position` (eq 2)."""
        a, b = self.parent_pin, self.child_pin
        length = np.asarray(y, dtype=float) + self.closed_length
        cos_theta = np.clip((a * a + b * b - length**2) / (2.0 * a * b), -1.0, 1.0)
        return (np.arccos(cos_theta) - self.angle_offset) * self.sign

    def joint_limits(self) -> tuple[FloatArray, FloatArray]:
        """(q_min, q_max), rad: the joint angles at the two ends of each stroke."""
        ends = np.stack(
            [self.joint_from_piston(0.0 * self.stroke), self.joint_from_piston(self.stroke)]
        )
        return ends.min(axis=0), ends.max(axis=0)

    def soft_joint_limits(self) -> tuple[FloatArray, FloatArray]:
        """(q_min, q_max), rad: the joint angles ``soft_margin`` inside each stroke end."""
        ends = np.stack(
            [
                self.joint_from_piston(self.soft_margin),
                self.joint_from_piston(self.stroke - self.soft_margin),
            ]
        )
        return ends.min(axis=0), ends.max(axis=0)

    # --- arm tip ----------------------------------------------------------------------------

    def tip_position(self, q: FloatArray) -> FloatArray:
        """(x, y), m: arm-tip position relative to the boom foot."""
        q = np.asarray(q, dtype=float)
        absolute = np.cumsum(q, axis=-1)
        x = np.sum(self.link_length * np.cos(absolute), axis=-1)
        y = np.sum(self.link_length * np.sin(absolute), axis=-1)
        return np.stack([x, y], axis=-1)

    def tip_jacobian(self, q: FloatArray) -> FloatArray:
        """d(x, y)/dq, m/rad, shape ``(..., 2, n)``."""
        q = np.asarray(q, dtype=float)
        absolute = np.cumsum(q, axis=-1)
        dx = -self.link_length * np.sin(absolute)
        dy = self.link_length * np.cos(absolute)
        # joint j moves every link from j outwards: reverse cumulative sums
        jx = np.flip(np.cumsum(np.flip(dx, -1), -1), -1)
        jy = np.flip(np.cumsum(np.flip(dy, -1), -1), -1)
        return np.stack([jx, jy], axis=-2)

    def inverse_kinematics(self, p: FloatArray) -> FloatArray:
        """q, rad, for an arm-tip position p = (x, y) in m, elbow down (arm folded, q_arm < 0).

        Raises ValueError where a point is out of reach of the two links.
        """
        p = np.asarray(p, dtype=float)
        x, y = p[..., 0], p[..., 1]
        l1, l2 = self.link_length[0], self.link_length[1]
        cos_q2 = (x * x + y * y - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        if np.any(np.abs(cos_q2) > 1.0):
            raise ValueError("arm-tip position out of reach of boom and arm")
        q2 = -np.arccos(cos_q2)
        q1 = np.arctan2(y, x) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
        return np.stack([q1, q2], axis=-1)
