"""Per-joint values as Python floats, for the tick's scalar arithmetic (issue 13).

On (n,) arrays every numpy operation costs about a microsecond, the same operation on
Python floats tens of nanoseconds, with the same IEEE result: the real-time path converts
its inputs once (``tolist``) and computes per joint.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["floats"]


def floats(values: Any) -> list[float]:
    """(n,) values as a list of Python floats: a float64 array's ``tolist`` (the fast case),
    a list as it is (the tick's own float results), anything else through numpy."""
    kind = type(values)
    if kind is list:
        return values
    if kind is np.ndarray and values.dtype is _FLOAT64:  # (identity: numpy's own float64)
        return values.tolist()
    return np.asarray(values, dtype=float).tolist()


_FLOAT64 = np.dtype(np.float64)
