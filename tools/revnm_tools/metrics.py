"""Evaluation metrics: the paper's prediction accuracy eta (issue 5), the RMSEs of eq 33 (issue 6).

Prediction accuracy (paper, "Simulation"): eta = 1 - |(dx_hat - dx) / dx| per sample, where dx
is the actual change of the joint angle over one sampling period and dx_hat the model's
prediction of it. The per-sample values are categorised into 1 % intervals on a histogram
and the expected value over the histogram is the accuracy.

Conventions (ours; the paper does not state them):
  * Small changes: eta divides by dx, so samples where the joint barely moves would dominate
    with arbitrary values. Samples with |dx| < ``min_change`` are excluded and counted
    (``EtaResult.excluded``). The default threshold is a few sensor quanta of the angle
    (:func:`default_min_change`: 4 x the angle quantum, 4 x 1.75e-4 rad = 7e-4 rad per
    period on ``excavator-39t``, i.e. 0.014 rad/s; the angle noise is 3.5e-4 rad).
  * Clipping: eta is clipped to [0, 1] per sample before binning, so a prediction off by
    more than the change itself counts as 0, not as a negative accuracy.
  * Bins: 101 bins of 1 % width centred on 0.00, 0.01, ..., 1.00 (each eta rounded to the
    nearest percent; the two end bins are half-width because of the clipping). The expected
    value is sum(count * centre) / count; a perfect predictor scores exactly 1.0 and the
    rounding changes the plain mean by at most 0.005 (``EtaResult.mean`` is the unbinned mean).

What dx_hat is for a trained RevNM (:func:`revnm_tools.train.evaluate_eta`): the forward model
(eq 14) evaluated at the recorded h, x2, x3 and u of sample k, one-step ahead:
  * ``form="discrete"``: the model's dx1 is the one-period change x1[k+1] - x1[k] directly.
  * ``form="continuous"``: the model's dx1 is the angular velocity; it is integrated over one
    period with the explicit Euler rule (dx_hat = period * dx1_hat), and the actual change
    is taken the same way from the target (period * qd, the central-difference velocity of
    the filtered angle). eta is scale-invariant, so this is eta of the velocity prediction.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

BIN_WIDTH = 0.01
CENTRES = np.round(np.arange(0, 101) * BIN_WIDTH, 2)
"""Histogram bin centres 0.00 .. 1.00 (1 % intervals)."""
QUANTA = 4.0
"""Default small-change threshold, in angle sensor quanta."""


def default_min_change(angle_quantum: float, quanta: float = QUANTA) -> float:
    """The small-|dx| threshold: ``quanta`` sensor quanta of the angle (rad per period)."""
    return quanta * angle_quantum


@dataclass(frozen=True)
class EtaResult:
    """eta over one set of samples.

    ``eta``: the expected value over the 1 % histogram; ``mean``: the plain mean of the clipped
    per-sample values; ``counts``: (101,) samples per bin (centres ``CENTRES``); ``used`` and
    ``excluded``: samples kept and dropped for |dx| < ``min_change``.
    """

    eta: float
    mean: float
    median: float
    counts: np.ndarray
    used: int
    excluded: int
    min_change: float

    def to_dict(self) -> dict:
        d = asdict(self)
        d["counts"] = self.counts.tolist()
        return d


def eta_samples(
    dx_hat: np.ndarray, dx: np.ndarray, min_change: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """(eta per kept sample, clipped to [0, 1]; boolean mask of kept samples)."""
    dx_hat = np.asarray(dx_hat, dtype=np.float64).ravel()
    dx = np.asarray(dx, dtype=np.float64).ravel()
    if dx_hat.shape != dx.shape:
        raise ValueError(f"dx_hat {dx_hat.shape} and dx {dx.shape} differ")
    keep = np.abs(dx) >= max(min_change, np.finfo(np.float64).tiny)
    keep &= np.isfinite(dx) & np.isfinite(dx_hat)
    eta = 1.0 - np.abs((dx_hat[keep] - dx[keep]) / dx[keep])
    return np.clip(eta, 0.0, 1.0), keep


def prediction_accuracy(dx_hat: np.ndarray, dx: np.ndarray, min_change: float = 0.0) -> EtaResult:
    """The paper's eta, binned at 1 % and averaged (conventions in the module docstring)."""
    eta, keep = eta_samples(dx_hat, dx, min_change)
    if eta.size == 0:
        raise ValueError(f"no sample with |dx| >= {min_change}")
    bins = np.rint(eta / BIN_WIDTH).astype(np.int64)
    counts = np.bincount(bins, minlength=len(CENTRES))
    return EtaResult(
        eta=float(counts @ CENTRES / counts.sum()),
        mean=float(eta.mean()),
        median=float(np.median(eta)),
        counts=counts,
        used=int(keep.sum()),
        excluded=int((~keep).sum()),
        min_change=float(min_change),
    )


def plot_eta_histograms(results: dict[str, EtaResult], path: str) -> None:
    """A PNG with one eta histogram per joint (percent of samples per 1 % bin)."""
    fig, axes = plt.subplots(1, len(results), figsize=(5 * len(results), 3.5), squeeze=False)
    for ax, (joint, r) in zip(axes[0], results.items(), strict=True):
        ax.bar(CENTRES, 100 * r.counts / r.counts.sum(), width=BIN_WIDTH, align="center")
        ax.set_title(f"{joint}: eta = {r.eta:.3f} ({r.used} samples, {r.excluded} excluded)")
        ax.set_xlabel("eta")
        ax.set_ylabel("% of samples")
        ax.set_xlim(0, 1.01)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# --------------------------------------------------------------------------- eq 33


def polyline_projection(points: np.ndarray, polyline: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(signed distance m, arc length m) of each of ``points`` (n, 2) to and along the nearest
    point of ``polyline`` (m, 2), segments included. The distance is positive to the left of
    the polyline's direction (the z of segment x offset), so it keeps its sign along a path
    and a cross-track oscillation shows as one; the arc length is that of the nearest point,
    from the polyline's first vertex."""
    points = np.asarray(points, float)
    polyline = np.asarray(polyline, float)
    if len(polyline) == 1:
        return np.linalg.norm(points - polyline[0], axis=1), np.zeros(len(points))
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    length2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    s0 = np.concatenate([[0.0], np.cumsum(np.sqrt(length2))])[:-1]
    signed, arc = np.empty(len(points)), np.empty(len(points))
    for start in range(0, len(points), 256):  # chunks bound the (n, m, 2) temporary
        p = points[start : start + 256, None, :]
        s = np.clip(np.einsum("nmk,mk->nm", p - a, ab) / length2, 0.0, 1.0)
        offset = p - (a + s[..., None] * ab)
        k = np.argmin(np.sum(offset**2, axis=-1), axis=1)
        rows = np.arange(len(k))
        off = offset[rows, k]
        cross = ab[k, 0] * off[:, 1] - ab[k, 1] * off[:, 0]
        dist = np.linalg.norm(off, axis=1)
        signed[start : start + 256] = np.where(cross < 0.0, -dist, dist)
        arc[start : start + 256] = s0[k] + s[rows, k] * np.sqrt(length2[k])
    return signed, arc


def polyline_distance(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance (m) from each of ``points`` (n, 2) to the nearest point of ``polyline`` (m, 2),
    segments included (not only its vertices)."""
    return np.abs(polyline_projection(points, polyline)[0])


def rmse_trajectory(p: np.ndarray, p_ref: np.ndarray) -> float:
    """Eq 33, trajectory: sqrt(mean_t ||p_t - p_ref_t||^2), m; ``p`` and ``p_ref`` (n, 2) m at
    the same instants."""
    p, p_ref = np.atleast_2d(np.asarray(p, float)), np.atleast_2d(np.asarray(p_ref, float))
    if p.shape != p_ref.shape:
        raise ValueError(f"p {p.shape} and p_ref {p_ref.shape} differ")
    return float(np.sqrt(np.mean(np.sum((p - p_ref) ** 2, axis=1))))


def rmse_path(p: np.ndarray, path: np.ndarray) -> float:
    """Eq 33, path: sqrt(mean_t min_tau ||p_t - p_ref_tau||^2), m: each p_t (n, 2) against the
    nearest point of the reference path, the polyline ``path`` (m, 2), segments included."""
    return float(np.sqrt(np.mean(polyline_distance(p, path) ** 2)))


# --------------------------------------------------------------------------- path error spectrum

RINGING_BAND = "1-3 Hz"
"""The key of :data:`BANDS`' band where the boom and arm oscillate (issue 14)."""
BANDS: dict[str, tuple[float, float]] = {"0.2-1 Hz": (0.2, 1.0), RINGING_BAND: (1.0, 3.0)}
"""Frequency bands (Hz, [low, high)) of the path error's power: 0.2-1 Hz, the slow drift of
the hydraulic response, and 1-3 Hz, where the boom and arm oscillate (issue 14)."""
WELCH_SEGMENT = 10.0
"""s per Welch segment (0.1 Hz resolution); a shorter series is one segment."""


def band_powers(
    x: np.ndarray, rate: float, bands: dict[str, tuple[float, float]] | None = None
) -> dict[str, float]:
    """Power of the signal ``x`` (any unit u, sampled at ``rate`` Hz) in each band, u^2: the
    Welch power spectral density (Hann window, half-overlapping segments of
    :data:`WELCH_SEGMENT` s or the whole series when shorter, mean removed per segment)
    integrated over [low, high) Hz. A sine of amplitude A well inside a band puts A^2 / 2
    there (Parseval); NaN for a series of fewer than 8 samples."""
    from scipy.signal import welch  # noqa: PLC0415 (scipy: the tools' dependency, not the core's)

    bands = BANDS if bands is None else bands
    x = np.asarray(x, float)
    if x.size < 8:
        return dict.fromkeys(bands, math.nan)
    nperseg = min(x.size, round(WELCH_SEGMENT * rate))
    f, pxx = welch(x, fs=rate, window="hann", nperseg=nperseg, detrend="constant")
    df = f[1] - f[0]
    return {k: float(np.sum(pxx[(f >= lo) & (f < hi)]) * df) for k, (lo, hi) in bands.items()}
