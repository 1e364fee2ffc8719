"""Valves and single-rod cylinders (eq 5-10), as pure element-wise functions.

Each function works on numpy arrays (any broadcastable shapes) and on plain floats, and is
written with arithmetic and numpy ufuncs only, so that :mod:`revnm_hil.kernel` compiles the
very same code for the integrator with numba.

Sign conventions: a positive spool position y_v opens supply -> cap (chamber 1) and
rod (chamber 2) -> tank, extending the cylinder; a negative one opens supply -> rod and
cap -> tank. Pressures are gauge, Pa; flows m^3/s.
"""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable as jitable

FloatArray = np.ndarray


# --- eq 10: the input nonlinearity sigma = sigma2(sigma1(u)) ------------------------------


@jitable
def dead_zone(u: FloatArray, left: FloatArray, right: FloatArray) -> FloatArray:
    """sigma1 of eq 10: zero inside [D_l, D_r], shifted by the edge outside it (D_l <= 0 <= D_r)."""
    return np.maximum(u - right, 0.0) + np.minimum(u - left, 0.0)


@jitable
def hysteresis(v: FloatArray, previous: FloatArray, width: FloatArray) -> FloatArray:
    """sigma2 of eq 10 as a play (backlash) operator of total width D_w.

    The output follows ``v - D_w/2 * sign(vdot)`` while the input keeps its direction, and
    holds its value after a reversal until the input has moved D_w back: exactly eq 10's cases.
    Starting from ``previous = 0`` it stays 0 for |v| < D_w/2. Call once per input sample.
    """
    half = 0.5 * width
    played = np.minimum(np.maximum(previous, v - half), v + half)
    # eq 10's first case: inside +-D_w/2 the output is 0 whatever the history (centring springs)
    return played * (np.abs(v) >= half)


# --- eq 7-8: orifice flows ---------------------------------------------------------------


@jitable
def orifice(coefficient: FloatArray, opening: FloatArray, dp: FloatArray, dp_laminar: float):
    """Turbulent orifice flow Q = k x sign(dp) sqrt(|dp|) (eq 7-8), m^3/s, with its slope.

    Below ``dp_laminar`` (Pa) the law turns linear, Q = k x dp / (dp^2 + dp_l^2)^(1/4), as
    real orifices do at low Reynolds number; this also keeps dQ/ddp finite at dp = 0, which the
    stiff pressure integration needs. Returns ``(Q, dQ/ddp)``.
    """
    r = dp * dp + dp_laminar * dp_laminar
    root4 = np.sqrt(np.sqrt(r))
    gain = coefficient * opening
    flow = gain * dp / root4
    slope = gain * (0.5 * dp * dp + dp_laminar * dp_laminar) / (r * root4)
    return flow, slope


@jitable
def check_orifice(coefficient, opening, dp, dp_laminar):
    """:func:`orifice` behind a load-holding check valve: flows only for dp > 0."""
    flow, slope = orifice(coefficient, opening, np.maximum(dp, 0.0), dp_laminar)
    return flow, slope * (dp > 0.0)


# --- eq 5-6: the cylinder ----------------------------------------------------------------


@jitable
def chamber_volume(area, travel, dead_length, hose_volume):
    """V, m^3, of one chamber: V1 = V01 + A1 y (cap, travel = y) or V2 = V02 - A2 y (rod,
    travel = stroke - y) of eq 6; the dead volume is ``dead_length`` of travel plus the hose."""
    return area * (travel + dead_length) + hose_volume


@jitable
def cylinder_force(p1, p2, cap_area, rod_area, velocity, viscous, coulomb, coulomb_speed):
    """F, N: eq 5, F = P1 A1 - P2 A2 - F_f, with F_f = F_v ydot plus smooth Coulomb friction.

    The Coulomb part (seal friction) is ``coulomb * tanh(ydot / coulomb_speed)``: smooth, so
    the integrator stays well behaved through velocity reversals.
    """
    friction = viscous * velocity + coulomb * np.tanh(velocity / coulomb_speed)
    return p1 * cap_area - p2 * rod_area - friction
