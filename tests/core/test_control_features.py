"""The online feature history (revnm.control.features.FeatureHistory): what the hybrid reads
each tick is exactly what FeatureLayout.gather (the offline implementation) reads from the
same ring of channel rows."""

from __future__ import annotations

import numpy as np
import pytest

from revnm.control.estimation import Measurement
from revnm.control.features import FeatureHistory, FeatureLayout

JOINTS = ("boom", "arm")
NAMES = [
    [f"{j}.{c}[k-{lag}]" for j in JOINTS for c in ("x1", "x2", "x3") for lag in (0, 1, 3)]
    + ["boom.u[k-1]", "arm.u[k-2]", "boom.p_cap[k]", "arm.p_rod[k-1]", "supply_pressure[k]"],
    ["arm.x1[k]", "arm.x2[k-2]", "boom.u[k-3]", "displacement[k-1]", "arm.p_cap[k]"],
]


def _history() -> tuple[FeatureHistory, list[FeatureLayout]]:
    layouts = [FeatureLayout.parse(names, JOINTS) for names in NAMES]
    return FeatureHistory(layouts, period=0.05), layouts


def _push(history: FeatureHistory, rng: np.random.Generator, k: int) -> None:
    history.push(
        Measurement(
            t=0.05 * k,
            q=rng.normal(0.0, 1.0, 2),
            qd=np.zeros(2),
            qdd=np.zeros(2),
            u_applied=rng.uniform(-1.0, 1.0, 2),
            pressures=rng.uniform(1e6, 2e7, (2, 2)),
            supply_pressure=float(rng.uniform(1e7, 3e7)),
            displacement=float(rng.uniform(0.0, 1.0)),
        )
    )


def test_gather_reads_what_the_layouts_gather_reads_from_the_ring() -> None:
    history, layouts = _history()
    rng = np.random.default_rng(3)
    for k in range(12):
        _push(history, rng, k)
        rows = history._rows
        newest = len(rows) - 1
        expected = [lay.gather(rows, newest) for lay in layouts]
        for i, want in enumerate(expected):
            np.testing.assert_array_equal(history.gather(i), want)
        together, splits = history.gather_all()
        np.testing.assert_array_equal(together, np.concatenate(expected))
        for (start, end), want in zip(splits, expected, strict=True):
            np.testing.assert_array_equal(together[start:end], want)
        states = history.newest_states()
        np.testing.assert_array_equal(states, rows[-1, :12].reshape(2, 6)[:, :3])
    assert history.ready


def test_the_command_reported_now_is_filed_in_the_period_before() -> None:
    history, _ = _history()
    rng = np.random.default_rng(4)
    for k in range(8):
        _push(history, rng, k)
    u_now = np.array([0.25, -0.5])
    history.push(
        Measurement(t=0.4, q=np.zeros(2), qd=np.zeros(2), qdd=np.zeros(2), u_applied=u_now)
    )
    rows = history._rows
    np.testing.assert_array_equal(rows[-2, [3, 9]], u_now)  # u of boom, arm: previous row
    assert np.isnan(rows[-1, [3, 9]]).all()  # not known yet for the newest period
    assert np.isnan(rows[-1, [4, 5, 10, 11, 12, 13]]).all()  # no pressures, no pump


def test_a_history_in_a_callers_ring_is_the_history_in_its_own() -> None:
    """The hybrid keeps its two histories' rings side by side in one buffer (one gather reads
    both): a history on such a ring holds and gathers what one on its own ring does, and
    the ring is checked."""
    layouts = [FeatureLayout.parse(names, JOINTS) for names in NAMES]
    shape = FeatureHistory.ring_shape(layouts)
    rings = np.zeros((2, *shape))
    own = FeatureHistory(layouts, period=0.05)
    shared = [FeatureHistory(layouts, period=0.05, rows=rings[i]) for i in range(2)]
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    for k in range(12):
        if k == 8:
            shared[0].reset()
            own.reset()
        _push(own, rng_a, k)
        _push(shared[0], rng_b, k)
        np.testing.assert_array_equal(rings[0], own._rows)
        assert np.isnan(rings[1]).all()  # the other history's ring is left alone
        flat = rings.reshape(-1)
        for i, index in enumerate(shared[0].gather_index):
            np.testing.assert_array_equal(flat[index], own.gather(i))
    for bad in (
        np.zeros(shape[::-1]),
        np.zeros(shape, np.float32),
        np.zeros((shape[0], 40))[:, : shape[1]],
    ):
        with pytest.raises(ValueError, match="rows must be"):
            FeatureHistory(layouts, period=0.05, rows=bad)
