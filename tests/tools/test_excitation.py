"""Excitation data generation from the batch emulator."""

from __future__ import annotations

import numpy as np
import pytest

from revnm.machine import load_machine
from revnm_hil.plant import PlantParams
from revnm_tools.excitation import generate


def test_runs_are_deterministic_finite_and_exciting() -> None:
    params = PlantParams.from_machine(load_machine())
    done: list[int] = []
    a = generate(params, 12, 6.0, seed=42, chunk=5, progress=done.append)
    b = generate(params, 12, 6.0, seed=42, chunk=5)
    assert done == [5, 10, 12]
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.u, b.u)
    assert a.q.shape == (12, 120, 2) and a.pressure.shape == (12, 120, 2, 2)
    assert a.simulated_hours == pytest.approx(12 * 6.0 / 3600)
    for arr in (a.q, a.pressure, a.supply_pressure, a.displacement, a.u):
        assert np.all(np.isfinite(arr))
    assert np.all(np.abs(a.u) <= 1.0)
    # the joints really move, and the runs differ from each other
    assert np.all(np.ptp(a.q, axis=1).max(axis=1) > np.radians(1.0))
    assert not np.allclose(a.q[0], a.q[1])
    c = generate(params, 12, 6.0, seed=43, chunk=5)
    assert not np.allclose(a.u, c.u)
