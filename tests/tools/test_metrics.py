"""Prediction accuracy eta (binned at 1 %, clipped, small-|dx| excluded) and eq 33 RMSEs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from revnm_tools.metrics import (
    CENTRES,
    default_min_change,
    eta_samples,
    plot_eta_histograms,
    polyline_distance,
    prediction_accuracy,
    rmse_path,
    rmse_trajectory,
)


def test_perfect_predictor_scores_exactly_one() -> None:
    dx = np.random.default_rng(0).normal(size=1000)
    r = prediction_accuracy(dx.copy(), dx)
    assert r.eta == 1.0 and r.mean == 1.0
    assert r.counts[-1] == 1000 and r.counts.sum() == 1000 and len(r.counts) == len(CENTRES)


def test_known_bad_predictor_matches_hand_computation() -> None:
    dx = np.array([1.0, 2.0, -1.0, 4.0, 1.0, 0.5])
    dx_hat = np.array([1.5, 2.0, -0.5, 0.0, 3.0, 0.4])
    # per sample: 1-0.5, 1, 1-0.5, 1-1, 1-2 -> clipped 0, 1-0.2
    expected = np.array([0.5, 1.0, 0.5, 0.0, 0.0, 0.8])
    eta, keep = eta_samples(dx_hat, dx)
    np.testing.assert_allclose(eta, expected)
    assert keep.all()
    r = prediction_accuracy(dx_hat, dx)
    assert r.eta == pytest.approx(expected.mean())
    assert r.counts[0] == 2 and r.counts[50] == 2 and r.counts[80] == 1 and r.counts[100] == 1


def test_binning_rounds_to_the_nearest_percent() -> None:
    dx = np.ones(2)
    r = prediction_accuracy(np.array([1.0 - 0.9731, 1.0 - 0.9768]), dx)  # eta 0.0269, 0.0232
    assert r.counts[3] == 1 and r.counts[2] == 1
    assert r.eta == pytest.approx(0.025)
    assert r.mean == pytest.approx((0.0269 + 0.0232) / 2)


def test_small_changes_are_excluded_and_counted() -> None:
    dx = np.array([1e-4, -2e-4, 1e-2, -1e-2, 0.0])
    dx_hat = np.array([5.0, 5.0, 1e-2, -0.5e-2, 0.0])
    threshold = default_min_change(1.75e-4)  # 4 quanta = 7e-4
    assert threshold == pytest.approx(7e-4)
    r = prediction_accuracy(dx_hat, dx, threshold)
    assert (r.used, r.excluded) == (2, 3)
    assert r.eta == pytest.approx(0.75)
    # without a threshold only the exact zero is dropped (no division by zero)
    r0 = prediction_accuracy(dx_hat, dx)
    assert (r0.used, r0.excluded) == (4, 1)
    with pytest.raises(ValueError, match="no sample"):
        prediction_accuracy(dx_hat[:2], dx[:2], threshold)


def test_rmse_trajectory_and_path() -> None:
    t = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    ref = np.stack([np.cos(t), np.sin(t)], axis=1)
    assert rmse_trajectory(ref, ref) == 0.0
    # radius 1.1 on the same circle, lagging in time: path error 0.1, trajectory error larger
    lag = np.roll(ref, 100, axis=0) * 1.1
    assert rmse_path(lag, ref) == pytest.approx(0.1, abs=1e-5)
    assert rmse_trajectory(lag, ref) > 0.2
    assert rmse_trajectory(np.array([[3.0, 4.0], [0.0, 0.0]]), np.zeros((2, 2))) == pytest.approx(
        np.sqrt(25 / 2)
    )


def test_histogram_png(tmp_path) -> None:
    dx = np.linspace(0.1, 1, 50)
    r = prediction_accuracy(dx * 1.05, dx)
    plot_eta_histograms({"boom": r, "arm": r}, str(tmp_path / "eta.png"))
    assert (tmp_path / "eta.png").stat().st_size > 1000


def _circle(n: int, center=(0.0, 0.0), radius=1.0, phase=0.0) -> np.ndarray:
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False) + phase
    return np.stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)], -1)


def test_offset_circle_path_and_trajectory() -> None:
    """A circle of the same radius shifted by d: trajectory error d everywhere; path error
    |d cos(angle)| to first order (the nearest point), whose RMS is d / sqrt(2)."""
    d = 0.01
    ref = _circle(2000)
    p = ref + np.array([d, 0.0])
    closed = np.vstack([ref, ref[:1]])
    assert rmse_trajectory(p, ref) == pytest.approx(d, rel=1e-9)
    assert rmse_path(p, closed) == pytest.approx(d / math.sqrt(2), rel=1e-3)


def test_concentric_circle_path_error_is_radial() -> None:
    ref = _circle(4000)
    p = _circle(300, radius=1.05, phase=0.001)
    assert rmse_path(p, np.vstack([ref, ref[:1]])) == pytest.approx(0.05, abs=1e-5)


def test_time_shifted_reference() -> None:
    """On the path but late by dt: path error ~0, trajectory error the chord 2 r sin(w dt / 2)."""
    w, dt, t = 0.2 * np.pi, 0.5, np.linspace(0, 10, 400)
    ref = np.stack([np.cos(w * t), np.sin(w * t)], -1)
    p = np.stack([np.cos(w * (t - dt)), np.sin(w * (t - dt))], -1)
    dense = _circle(20000)
    assert rmse_path(p, np.vstack([dense, dense[:1]])) < 1e-6
    assert rmse_trajectory(p, ref) == pytest.approx(2 * math.sin(w * dt / 2), rel=1e-9)


def test_polyline_distance_uses_segments_not_vertices() -> None:
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0]])
    pts = np.array([[5.0, 0.3], [-1.0, 0.0], [12.0, 2.5], [11.0, 7.0], [10.0, 0.0]])
    expected = [0.3, 1.0, 2.0, math.hypot(1.0, 2.0), 0.0]
    np.testing.assert_allclose(polyline_distance(pts, line), expected, atol=1e-12)
