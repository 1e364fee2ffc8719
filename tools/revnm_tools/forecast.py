"""Multi-period forecasts with the forward model, and eta over a horizon (issue 5, "Metrics").

The paper validates the prediction model as one that "forecasts the state for a future time
period by using the current state and input signal", and judges the predicted change of the
joint angle over that period against the actual one (eta, Fig. "prediction"). A one-period
prediction (:func:`revnm_tools.train.evaluate_eta`) is the special case ``horizon=1``.

The forecast from sample k0 over ``horizon`` = H periods, for all joints together:
  * start: the channel history up to k0 exactly as measured (the raw angles, the causal
    Savitzky-Golay rate and acceleration, everything the state set h reads);
  * each step k = k0 .. k0 + H - 1: build h at k as training did (the core's
    :class:`~revnm.control.features.FeatureLayout` on the channel matrix), apply the recorded
    command u[k] (the input signal), and advance every joint's states by the forward model's
    one-period change, x[k+1] = x[k] + (dx1, dx2, dx3) (eq 14 over one period, "if a stable
    step exists"; a continuous-form model's dx is a rate, times the period); the lagged
    columns of h and the other joint's states are the forecast ones once k passes k0;
  * all three states are carried, not the angle alone: in eq 14 the command enters only
    dx3, so a forecast that re-estimated the rate and acceleration from forecast angles would
    never see the input signal at all (the integrator chain is the model's structure);
  * pressures and pump channels, which the forecast cannot know ahead, are held at their
    value at k0 (only state sets that read them are affected; the default reads none); past
    commands in h are the recorded ones (they are the input signal).
Nothing measured after k0 enters the forecast but the commands. With ``horizon=1`` it is the
one-period prediction exactly (a test checks this).

The actual change is the target's: xf[k0 + H] - xf[k0] of the zero-phase filtered angle, the
same definition as the one-period target, so both ends share one convention.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np
import torch

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from revnm.control.features import JOINT_CHANNELS, MACHINE_CHANNELS
from revnm_tools.dataset import Preprocessing, Recording, StateSet, TrainingSet, preprocess
from revnm_tools.metrics import EtaResult, prediction_accuracy
from revnm_tools.revnm_model import JointRevNM

__all__ = ["Forecast", "evaluate_eta_horizons", "forecast_changes", "forecast_eta", "plot_forecast"]

_PER = len(JOINT_CHANNELS)
_X1, _X2, _X3, _U = (JOINT_CHANNELS.index(c) for c in ("x1", "x2", "x3", "u"))


@dataclass(frozen=True)
class Forecast:
    """Forecast and actual angle changes over one horizon, per joint (rad).

    ``dq_hat[joint]`` and ``dq[joint]``: (N,) over the N start samples; ``unit`` and ``k0``:
    (N,) the training-set unit (run or block) and sample index of each start.
    """

    horizon: int
    dq_hat: dict[str, np.ndarray]
    dq: dict[str, np.ndarray]
    unit: np.ndarray
    k0: np.ndarray


def _unit_recording(name: str, recordings: Mapping[str, Recording]) -> Recording:
    """The recording a training-set unit came from (units of long recordings are blocks)."""
    base = name.split("/block", maxsplit=1)[0] if name not in recordings else name
    try:
        return recordings[base]
    except KeyError:
        raise KeyError(f"unit {name!r}: no recording named {base!r}") from None


@torch.no_grad()
def _one_period(
    model: JointRevNM, ts: TrainingSet, joint: str, h: np.ndarray, x: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """(B, 3) the forward model's change of x1, x2, x3 over one period, physical units."""
    norm = ts.normaliser
    t = {
        n: torch.as_tensor(norm.transform(f"{joint}.{n}", a), dtype=torch.float32)
        for n, a in (("h", h), ("x", x), ("u", u))
    }
    out = model(t["h"], t["x"][:, 1], t["x"][:, 2], t["u"])
    dx = norm.inverse(f"{joint}.dx", torch.stack(out, dim=1).double().numpy())
    return dx * ts.period if ts.meta["form"] == "continuous" else dx


@torch.no_grad()
def forecast_changes(
    models: Mapping[str, JointRevNM],
    ts: TrainingSet,
    recordings: Sequence[Recording],
    horizon: int,
    split: str = "test",
    chunk: int = 8192,
) -> Forecast:
    """Forecast the angle change over ``horizon`` periods from every row of ``split`` whose
    next ``horizon - 1`` samples are rows of the same unit (module docstring).

    ``recordings``: the recordings ``ts`` was built from (matched by name).
    """
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1 period, got {horizon}")
    joints = ts.joints
    n_joints = len(joints)
    state_set = StateSet.from_dict(ts.meta["state_set"])
    layouts = [state_set.layout(joints, j) for j in range(n_joints)]
    pre = Preprocessing(**ts.meta["preprocessing"])
    back = max(lay.max_lag for lay in layouts)
    span = back + horizon + 1
    by_name = {r.name: r for r in recordings}
    x_cols = np.array([[_PER * j + c for c in (_X1, _X2, _X3)] for j in range(n_joints)])
    u_cols = np.array([_PER * j + _U for j in range(n_joints)])  # (J,)
    held = np.array(  # channels the forecast cannot know ahead: held at k0
        [_PER * j + c for j in range(n_joints) for c in range(_PER) if c > _U]
        + [_PER * n_joints + i for i in range(len(MACHINE_CHANNELS))]
    )
    rows = ts.data[split][joints[0]]
    dq_hat: dict[str, list[np.ndarray]] = {j: [] for j in joints}
    dq: dict[str, list[np.ndarray]] = {j: [] for j in joints}
    units, starts = [], []
    for unit in np.unique(rows["run"]):
        ks = np.sort(rows["k"][rows["run"] == unit].astype(np.int64))
        rowset = set(ks.tolist())
        k0 = np.array([k for k in ks if (k + horizon - 1) in rowset], dtype=np.int64)
        if k0.size == 0:
            continue
        p = preprocess(_unit_recording(ts.meta["runs"][unit], by_name), pre)
        channels = p.channels()
        for i in range(0, k0.size, chunk):
            ki = k0[i : i + chunk]
            local = channels[ki[:, None] + np.arange(-back, horizon + 1)[None, :]]  # (B, span, C)
            local[:, back + 1 :, held] = local[:, back : back + 1, held]
            local[:, back + 1 :, :][..., x_cols.ravel()] = np.nan  # forecast, not measured
            flat_index = np.arange(len(ki)) * span
            for s in range(horizon):
                row = back + s
                flat = local.reshape(-1, local.shape[-1])
                step = np.empty((len(ki), n_joints, 3))
                for j, joint in enumerate(joints):
                    step[:, j] = _one_period(
                        models[joint],
                        ts,
                        joint,
                        layouts[j].gather(flat, flat_index + row),
                        local[:, row][:, x_cols[j]],
                        local[:, row, u_cols[j]],
                    )
                local[:, row + 1][:, x_cols] = local[:, row][:, x_cols] + step
            for j, joint in enumerate(joints):
                q_hat = local[:, [back, back + horizon], x_cols[j, 0]]
                dq_hat[joint].append(q_hat[:, 1] - q_hat[:, 0])
                dq[joint].append(p.xf[ki + horizon, j, 0] - p.xf[ki, j, 0])
            units.append(np.full(len(ki), unit))
            starts.append(ki)
    if not units:
        raise ValueError(f"no start sample in {split!r} with {horizon} periods ahead")
    return Forecast(
        horizon=horizon,
        dq_hat={j: np.concatenate(v) for j, v in dq_hat.items()},
        dq={j: np.concatenate(v) for j, v in dq.items()},
        unit=np.concatenate(units),
        k0=np.concatenate(starts),
    )


def evaluate_eta_horizons(
    models: Mapping[str, JointRevNM],
    ts: TrainingSet,
    recordings: Sequence[Recording],
    horizons: Sequence[int],
    min_change: float,
    split: str = "test",
) -> dict[int, dict[str, EtaResult]]:
    """eta per joint for each forecast horizon (periods); samples whose actual change over the
    horizon is below ``min_change`` rad are excluded and counted, as for one period."""
    return {
        h: forecast_eta(forecast_changes(models, ts, recordings, h, split), min_change)
        for h in horizons
    }


def forecast_eta(forecast: Forecast, min_change: float) -> dict[str, EtaResult]:
    """eta per joint of one horizon's forecasts (small changes as in
    :func:`evaluate_eta_horizons`)."""
    return {
        j: prediction_accuracy(forecast.dq_hat[j], forecast.dq[j], min_change) for j in forecast.dq
    }


def plot_forecast(
    forecast: Forecast, period: float, path: str | Path, unit: int | None = None
) -> None:
    """A PNG like the paper's Fig. "prediction": the forecast and the actual angle change over
    the horizon against time, one panel per joint, on one held-out unit (default: the one with
    the most starts)."""
    if unit is None:
        units, counts = np.unique(forecast.unit, return_counts=True)
        unit = int(units[np.argmax(counts)])
    sel = forecast.unit == unit
    t = forecast.k0[sel] * period
    joints = list(forecast.dq)
    fig, axes = plt.subplots(len(joints), 1, figsize=(8, 2.6 * len(joints)), squeeze=False)
    for ax, joint in zip(axes[:, 0], joints, strict=True):
        ax.plot(t, forecast.dq[joint][sel], "k-", lw=1.2, label="actual")
        ax.plot(t, forecast.dq_hat[joint][sel], "C1--", lw=1.0, label="RevNM forecast")
        ax.set_ylabel(f"{joint} Δq, rad")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[0, 0].set_title(f"angle change over {forecast.horizon} period(s), test unit {unit}")
    axes[-1, 0].set_xlabel("start of the horizon, s")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
