"""The RevNM state set h (Fig. "RevNM"), built by one implementation offline and online.

A model's inputs are named in its metadata (``revnm.inputs``): one name per column of h, e.g.
``boom.x1[k]``, ``arm.x2[k-1]``, ``boom.p_cap[k]``, ``supply_pressure[k]``, ``boom.u[k-2]``.
:class:`FeatureLayout` parses such names once and gathers the columns from a time series of
channels (:class:`ChannelSeries`) with one fancy index. Training (``revnm_tools.dataset``)
gathers whole recordings; the hybrid controller keeps a short ring of the same channels
(:class:`FeatureHistory`) and gathers its newest row every tick. Both call
:meth:`FeatureLayout.gather` on the same channel matrix, so h at run time is built exactly as
it was for training.

Channels per joint, in the machine's joint order:

=========  =======  ==========================================================================
channel    unit     meaning at sample k
=========  =======  ==========================================================================
x1         rad      the measured angle q (the inclinometer reading, unfiltered)
x2         rad/s    the causal rate estimate (Savitzky-Golay, :mod:`revnm.control.estimation`)
x3         rad/s^2  the causal acceleration estimate (same filter)
u          -1..1    the valve command in force over the period after sample k
p_cap      Pa       cap-side chamber pressure
p_rod      Pa       rod-side chamber pressure
=========  =======  ==========================================================================

plus ``supply_pressure`` (Pa) and ``displacement`` (pump fraction 0..1) per machine.

Causality: every column of h must be known when the controller builds h at sample k, so the
x channels are the *causal* estimates the daemon computes (never a zero-phase filtered signal,
which would hand the model a look at sample k+1), and ``u`` appears only with a lag of at
least 1: u[k] is what the inverse model solves for. At sample k the cab reports the command it
is applying at that instant (PROTOCOL.md State ``u``), which is the answer to state k-1: the
command in force over period k-1. :class:`FeatureHistory` files it there.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from revnm.control._floats import floats
from revnm.control.estimation import DerivativeEstimator, Measurement, uniform_weights

__all__ = [
    "JOINT_CHANNELS",
    "MACHINE_CHANNELS",
    "ChannelSeries",
    "FeatureError",
    "FeatureHistory",
    "FeatureLayout",
    "causal_derivatives",
]

FloatArray = np.ndarray

JOINT_CHANNELS = ("x1", "x2", "x3", "u", "p_cap", "p_rod")
MACHINE_CHANNELS = ("supply_pressure", "displacement")
_NAME = re.compile(
    r"^(?:(?P<joint>[A-Za-z_][A-Za-z0-9_]*)\.)?(?P<channel>\w+)\[k(?:-(?P<lag>\d+))?\]$"
)


class FeatureError(ValueError):
    """A feature name this module cannot build (``name`` and ``reason``)."""

    def __init__(self, name: str, reason: str) -> None:
        super().__init__(f"feature {name!r}: {reason}")
        self.name = name
        self.reason = reason


def channel_count(n_joints: int) -> int:
    """Columns of the channel matrix: the joint channels of every joint, then the machine's."""
    return len(JOINT_CHANNELS) * n_joints + len(MACHINE_CHANNELS)


@dataclass(frozen=True)
class ChannelSeries:
    """Channels over T samples on a uniform grid (units: module docstring).

    x: (T, J, 3); u: (T, J), the command in force over the period after each sample;
    pressures: (T, J, 2) [cap, rod] or None; supply_pressure, displacement: (T,) or None.
    """

    x: FloatArray
    u: FloatArray
    pressures: FloatArray | None = None
    supply_pressure: FloatArray | None = None
    displacement: FloatArray | None = None

    def matrix(self) -> FloatArray:
        """(T, :func:`channel_count`) float64; NaN where a channel is absent."""
        t, n = self.u.shape
        out = np.full((t, channel_count(n)), np.nan)
        per = len(JOINT_CHANNELS)
        for j in range(n):
            out[:, per * j : per * j + 3] = self.x[:, j, :]
            out[:, per * j + 3] = self.u[:, j]
            if self.pressures is not None:
                out[:, per * j + 4 : per * j + 6] = self.pressures[:, j, :]
        if self.supply_pressure is not None:
            out[:, per * n] = self.supply_pressure
        if self.displacement is not None:
            out[:, per * n + 1] = self.displacement
        return out


@dataclass(frozen=True)
class FeatureLayout:
    """The parsed column names of h: for each column, its channel matrix column and lag."""

    joints: tuple[str, ...]
    names: tuple[str, ...]
    columns: FloatArray  #: (F,) int, column of the channel matrix
    lags: FloatArray  #: (F,) int, samples back from k

    @classmethod
    def parse(cls, names: Sequence[str], joints: Sequence[str]) -> FeatureLayout:
        """Parse ``names`` for a machine with ``joints``; :class:`FeatureError` on a name that
        is malformed, unknown, for another joint, or not causal (``u[k]``)."""
        joints = tuple(joints)
        per = len(JOINT_CHANNELS)
        columns, lags = [], []
        if not names:
            raise FeatureError("", "the state set is empty")
        for name in names:
            m = _NAME.match(name)
            if m is None:
                raise FeatureError(name, "not of the form '<joint>.<channel>[k-<lag>]'")
            joint, channel, lag = m["joint"], m["channel"], int(m["lag"] or 0)
            if joint is None:
                if channel not in MACHINE_CHANNELS:
                    raise FeatureError(name, f"machine channels are {MACHINE_CHANNELS}")
                column = per * len(joints) + MACHINE_CHANNELS.index(channel)
            else:
                if joint not in joints:
                    raise FeatureError(name, f"joint {joint!r} is not one of {joints}")
                if channel not in JOINT_CHANNELS:
                    raise FeatureError(name, f"joint channels are {JOINT_CHANNELS}")
                if channel == "u" and lag == 0:
                    raise FeatureError(name, "u[k] is the inverse model's output, not an input")
                column = per * joints.index(joint) + JOINT_CHANNELS.index(channel)
            columns.append(column)
            lags.append(lag)
        return cls(joints, tuple(names), np.array(columns), np.array(lags))

    @property
    def max_lag(self) -> int:
        return int(self.lags.max())

    def uses(self, channel: str) -> bool:
        """Whether any column reads ``channel`` (e.g. ``p_cap``, ``supply_pressure``)."""
        per, n = len(JOINT_CHANNELS), len(self.joints)
        if channel in MACHINE_CHANNELS:
            return bool(np.any(self.columns == per * n + MACHINE_CHANNELS.index(channel)))
        joint_cols = self.columns[self.columns < per * n]
        return bool(np.any(joint_cols % per == JOINT_CHANNELS.index(channel)))

    def gather(self, matrix: FloatArray, k: FloatArray | int) -> FloatArray:
        """h at sample indices ``k`` of a channel matrix: (len(k), F), or (F,) for one int.

        Every k must be >= :attr:`max_lag`. Real-time path for one int (one fancy index).
        """
        if isinstance(k, int | np.integer):
            return matrix[k - self.lags, self.columns]
        k = np.asarray(k)
        return matrix[k[:, None] - self.lags[None, :], self.columns[None, :]]


def causal_derivatives(
    q: FloatArray, period: float, window: int = 7, degree: int = 2
) -> tuple[FloatArray, FloatArray]:
    """(qd rad/s, qdd rad/s^2), each shaped like ``q`` (T, ...): what
    :class:`~revnm.control.estimation.DerivativeEstimator` returns sample by sample on a
    uniform grid of ``period`` s, including its start-up (fewer samples, lower degree), for a
    whole recording at once (offline: training sets)."""
    q = np.asarray(q, dtype=np.float64)
    n = q.shape[0]
    qd, qdd = np.zeros_like(q), np.zeros_like(q)
    for k in range(1, min(window - 1, n)):  # start-up: k + 1 samples
        w = uniform_weights(k + 1, period, degree)
        qd[k], qdd[k] = np.tensordot(w, q[: k + 1], axes=1)
    if n >= window:
        w = uniform_weights(window, period, degree)
        # windows[i] = q[i : i + window], the fit at its newest sample i + window - 1
        windows = np.lib.stride_tricks.sliding_window_view(q, window, axis=0)
        est = np.einsum("dw,t...w->dt...", w, windows)
        qd[window - 1 :], qdd[window - 1 :] = est[0], est[1]
    return qd, qdd


class FeatureHistory:
    """The online side: a ring of the last ``depth`` channel rows, newest last.

    :meth:`push` takes each tick's measurement (angles, pressures, pump, the cab's applied
    command) and computes x2, x3 with its own :class:`DerivativeEstimator` configured like the
    training set's (``window``, ``degree``), so the daemon's PD estimator settings cannot
    drift away from the model's. :meth:`ready` is False until ``max(max_lag + 1, window)``
    consecutive samples are in (after a reset or a gap): the lags and a full estimator window,
    which is also where a training set's first sample of every run is taken.
    Real-time path: :meth:`push`, :meth:`gather`.

    ``rows``: the ring's buffer, (``ring_shape(layouts)``) float64, C-contiguous (default:
    its own), for a caller that reads several rings at once (the hybrid's two histories).
    """

    def __init__(
        self,
        layouts: Sequence[FeatureLayout],
        *,
        period: float,
        window: int = 7,
        degree: int = 2,
        rows: FloatArray | None = None,
    ) -> None:
        if not layouts:
            raise ValueError("no layouts")
        self.layouts = tuple(layouts)
        self.joints = layouts[0].joints
        n = len(self.joints)
        self.depth = max(lay.max_lag for lay in layouts) + 1
        self.estimator = DerivativeEstimator(n, period=period, window=window, degree=degree)
        self.period = period
        # one row more than the lags when there are none: the cab's report of the previous
        # period's command goes into the row before the newest
        shape = self.ring_shape(layouts)
        if rows is None:
            rows = np.empty(shape)
        elif rows.shape != shape or rows.dtype != np.float64 or not rows.flags.c_contiguous:
            raise ValueError(f"rows must be a C-contiguous float64 array of shape {shape}")
        rows[:] = np.nan
        self._rows = rows  # (rows: a caller's buffer, e.g. one of two rings side by side)
        self._per = len(JOINT_CHANNELS)
        # the newest h of each layout as one index into the flat ring (the ring is shifted in
        # place, never reallocated): gather is one fancy index (FeatureLayout.gather's)
        self._flat = self._rows.reshape(-1)
        newest, width = self._rows.shape[0] - 1, self._rows.shape[1]
        self._gather = [(newest - lay.lags) * width + lay.columns for lay in self.layouts]
        self._gather_all = np.concatenate(self._gather)
        ends = np.cumsum([len(lay.names) for lay in self.layouts]).tolist()
        self._splits = list(zip([0, *ends[:-1]], ends, strict=True))
        # the command columns (u of every joint): a basic slice of a row
        self._u_columns = slice(3, self._per * n, self._per)
        # the newest x1, x2, x3 per joint: a view of the ring's last row, made once
        self._newest_states = self._rows[-1, : self._per * n].reshape(n, self._per)[:, :3]
        self._count = 0
        self._needed = max(self.depth, window)
        self._t: float | None = None

    @staticmethod
    def ring_shape(layouts: Sequence[FeatureLayout]) -> tuple[int, int]:
        """The shape of the ring of a history of ``layouts`` (its ``rows``)."""
        depth = max(lay.max_lag for lay in layouts) + 1
        return max(depth, 2), channel_count(len(layouts[0].joints))

    @property
    def gather_index(self) -> list[FloatArray]:
        """Per layout, the indices of its h (at the newest sample) into the flat ring."""
        return list(self._gather)

    def reset(self) -> None:
        self.estimator.reset()
        self._rows[:] = np.nan
        self._count = 0
        self._t = None

    def push(self, m: Measurement) -> None:
        """Add the sample of ``m``.

        Lost states: a gap of up to :attr:`max_fill` + 1 periods (on the grid, within 10 %)
        is filled with samples interpolated linearly between the last sample and this one
        (angles, pressures, pump; the command in force is the one reported now), so one lost
        datagram does not take the model away for a whole window (at 5 % loss a restart per
        loss kept it off a third of the time). A longer or irregular gap, or time going
        backwards, restarts the history, as a gap splits a recording offline.
        """
        if self._t is not None:
            steps = (m.t - self._t) / self.period
            whole = round(steps)
            if 2 <= whole <= self.max_fill + 1 and abs(steps - whole) <= 0.1:
                self._fill(m, whole)
            elif not 0.0 < steps <= 1.5:
                self.reset()
        self._add(m)

    max_fill = 3
    """Lost states in a row that :meth:`push` fills in (3: 150 ms at 20 Hz)."""

    def _fill(self, m: Measurement, steps: int) -> None:
        last = self._rows[-1]
        per, n = self._per, len(self.joints)
        q0 = last[0 : per * n : per].copy()
        p0 = np.stack([last[per * j + 4 : per * j + 6] for j in range(n)])
        s0, d0 = last[per * n], last[per * n + 1]
        for i in range(1, steps):
            w = i / steps
            self._add(
                Measurement(
                    t=self._t + i * self.period,
                    q=q0 + w * (m.q - q0),
                    qd=m.qd,
                    qdd=m.qdd,
                    u_applied=m.u_applied,
                    pressures=None if m.pressures is None else p0 + w * (m.pressures - p0),
                    supply_pressure=None
                    if m.supply_pressure is None
                    else float(s0 + w * (m.supply_pressure - s0)),
                    displacement=None
                    if m.displacement is None
                    else float(d0 + w * (m.displacement - d0)),
                )
            )

    def _add(self, m: Measurement) -> None:
        """The sample's row (built as a list, written in one assignment). Real-time path."""
        self._t = m.t
        qd, qdd = self.estimator.estimate(m.t, m.q).tolist()
        rows, nan = self._rows, math.nan
        rows[:-1] = rows[1:]
        pressures = None if m.pressures is None else np.asarray(m.pressures, float).tolist()
        row: list[float] = []
        for j, (q, rate, accel) in enumerate(zip(floats(m.q), qd, qdd, strict=True)):
            row += (q, rate, accel, nan, *(pressures[j] if pressures is not None else (nan, nan)))
        row.append(nan if m.supply_pressure is None else m.supply_pressure)
        row.append(nan if m.displacement is None else m.displacement)
        rows[-1] = row
        rows[-2, self._u_columns] = m.u_applied  # in force over the previous period
        self._count = min(self._count + 1, self._needed)

    @property
    def ready(self) -> bool:
        return self._count >= self._needed

    @property
    def newest(self) -> FloatArray:
        """The newest channel row (x2, x3 as estimated), read-only view."""
        return self._rows[-1]

    def newest_states(self) -> FloatArray:
        """(J, 3) view of the newest x1, x2, x3 per joint (rad, rad/s, rad/s^2); it shows the
        newest sample of the moment (the next push changes what it reads)."""
        return self._newest_states

    def gather(self, index: int) -> FloatArray:
        """h (F,) of layout ``index`` at the newest sample (NaN where a channel is missing):
        ``layouts[index].gather(rows, newest)``, as one index into the flat ring."""
        return self._flat[self._gather[index]]

    def gather_all(self) -> tuple[FloatArray, list[tuple[int, int]]]:
        """Every layout's h at the newest sample in one array (layout order: the
        concatenation of ``gather(i)``, from one fancy index) and each layout's (start, end)
        in it: for a caller that checks or clips the inputs of all joints at once. A fresh
        array. Real-time path."""
        return self._flat[self._gather_all], self._splits
