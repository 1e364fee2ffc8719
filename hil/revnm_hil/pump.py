"""Variable-displacement pump with negative flow control, and its open-centre bypass.

The valve block is open-centre: at rest the pump's standby flow returns to tank through the
centre bypass, which each spool throttles as it opens (the bypasses of the spools are in
series). Negative flow control strokes the pump up as the bypass flow falls below the standby
flow, through a pilot line and a regulator (a first-order lag) and a swashplate whose angle
changes at a limited rate. This is the paper's start phase: a spool step from rest first
closes the bypass and builds pressure on the standby flow, and the cylinder moves only as the
swashplate catches up (paper, Fig. 9 and the Table 2 discussion).
"""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable as jitable

FloatArray = np.ndarray


@jitable
def bypass_opening(spool: FloatArray, closed_at: float) -> FloatArray:
    """Open fraction (0..1) of one spool's section of the centre bypass; the sections are in
    series, so the bypass opening is the product over the spools."""
    return np.maximum(1.0 - np.abs(spool) * (1.0 / closed_at), 0.0)


@jitable
def displacement_demand(
    bypass_ratio: FloatArray, min_displacement: float, full_below: float, min_above: float
) -> FloatArray:
    """Displacement fraction the regulator asks for, from the (lagged) ratio of bypass flow to
    standby flow: the negative-control characteristic is flat at minimum displacement above
    ``min_above`` and at full displacement below ``full_below``, linear in between (the
    negative-control pressure vs flow curve of an NFC pump regulator)."""
    x = (min_above - bypass_ratio) / (min_above - full_below)
    return min_displacement + (1.0 - min_displacement) * np.minimum(np.maximum(x, 0.0), 1.0)


@jitable
def swashplate_step(
    displacement: FloatArray, demand: FloatArray, max_rate: float, dt: float
) -> FloatArray:
    """Move the displacement fraction toward ``demand`` at most ``max_rate`` (1/s) for ``dt`` s."""
    limit = max_rate * dt
    return displacement + np.minimum(np.maximum(demand - displacement, -limit), limit)


@jitable
def relief_flow(pressure: FloatArray, setting: float, conductance: float):
    """Flow through a relief valve (m^3/s) and its slope (m^3/(s Pa)): linear above the setting."""
    over = pressure - setting
    return conductance * np.maximum(over, 0.0), conductance * (over > 0.0)
