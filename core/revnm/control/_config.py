"""Small helpers shared by the control modules' ``from_config`` readers (not public API)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from revnm.config import Section

FloatArray = np.ndarray


def checked_gains(name: str, value: FloatArray, *, positive: bool = False) -> FloatArray:
    """``value`` as a float array, finite and >= 0 (``positive``: > 0), else ValueError naming
    the key ``name``."""
    out = np.asarray(value, dtype=float)
    bad = ~np.isfinite(out) | ((out <= 0.0) if positive else (out < 0.0))
    if np.any(bad):
        raise ValueError(f"{name} must be finite and {'> 0' if positive else '>= 0'}, got {out}")
    return out


def per_joint_values(
    sec: Section,
    name: str,
    joints: Sequence[str],
    default: FloatArray | Sequence[float],
    **bounds: float,
) -> FloatArray:
    """A per-joint number: one number for every joint, or a map joint -> number (joints left
    out keep their default). ``bounds`` are :meth:`Section.number`'s ``gt``/``ge``/``lt``/``le``.
    """
    default = np.asarray(default, dtype=float)
    if not sec.has(name):
        return default.copy()
    raw = sec.raw(name)
    if isinstance(raw, Mapping):
        inner = sec.section(name)
        out = np.array(
            [inner.number(j, float(default[i]), **bounds) for i, j in enumerate(joints)], float
        )
        inner.done()
        return out
    return np.full(len(joints), sec.number(name, **bounds))


def per_joint_pairs(
    sec: Section,
    name: str,
    joints: Sequence[str],
    default: FloatArray | Sequence[Sequence[float]],
) -> FloatArray:
    """A per-joint pair (shape (n, 2)): a map joint -> [a, b]; joints left out keep defaults."""
    out = np.array(default, dtype=float).copy()
    if not sec.has(name):
        return out
    inner = sec.section(name)
    for i, j in enumerate(joints):
        if inner.has(j):
            out[i] = inner.number_pair(j)
    inner.done()
    return out
