"""Excitation data from the batch emulator: random sinusoidal valve signals (the paper's
simulation study: 10,000 runs, about 50 simulated hours).

Each run starts at rest at random joint angles inside the soft limits and drives each valve
with a sum of sinusoids of random amplitude, frequency and phase around a random offset,
clipped to [-1, 1]. What is recorded is what crosses the wire (PROTOCOL.md state fields): the
sensor readings and the command applied, one row per sampling period.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from revnm_hil import sensors
from revnm_hil.plant import PlantParams, advance, initial_state, measure

COMPONENTS = 3
"""Sinusoids per valve signal."""
FREQUENCY_RANGE = (0.05, 1.2)
"""Hz: from slow sweeps across the workspace to the valve's and pump's fast dynamics."""
DITHER = 0.08
"""Amplitude of the random steps on top of the sinusoids (command units, uniform +-)."""
DITHER_HOLD = (1, 4)
"""Periods each dither step is held (uniform, inclusive).

Why: the inverse model solves for the command of *this* period, u_k, given the previous ones
in h. Sinusoids below 1.2 Hz sampled at 20 Hz make u_k nearly a linear function of u_k-1 and
u_k-2 (the change per period is a few hundredths), so the training data cannot tell the
effect of u_k from that of its lags, and exp(S), the gain the inverse divides by, is poorly
determined. Steps held for 1-4 periods decorrelate them (persistent excitation) while the
sinusoids still sweep the workspace."""


@dataclass(frozen=True)
class ExcitationRuns:
    """Recorded runs; the recordings are float32 arrays with axes (run, period, ...)."""

    t: np.ndarray  #: (P,) sample instants from the start of each run, s (float64)
    q: np.ndarray  #: (R, P, 2) measured joint angles, rad
    pressure: np.ndarray  #: (R, P, 2, 2) measured chamber pressures [joint, (cap, rod)], Pa
    supply_pressure: np.ndarray  #: (R, P) measured supply pressure, Pa
    displacement: np.ndarray  #: (R, P) measured pump displacement fraction
    u: np.ndarray  #: (R, P, 2) valve command applied over the period that follows the sample
    q_clean: np.ndarray | None = None
    """(R, P, 2) the angle a perfect inclinometer would read (the sensed, lagged true angle
    without noise and quantisation), rad. The emulator's truth: for judging predictions only
    (eta), never part of a training set, which uses only what crosses the wire."""

    @property
    def simulated_hours(self) -> float:
        runs, periods = self.u.shape[:2]
        return runs * periods * float(self.t[1] - self.t[0]) / 3600.0


def valve_signals(rng: np.random.Generator, runs: int, periods: int, period: float) -> np.ndarray:
    """(periods, runs, 2) random multi-sine commands in [-1, 1], zero-order held per period."""
    t = np.arange(periods) * period
    freq = rng.uniform(*FREQUENCY_RANGE, (runs, 2, COMPONENTS))
    amp = rng.uniform(0.1, 0.6, (runs, 2, COMPONENTS))
    phase = rng.uniform(0.0, 2 * np.pi, (runs, 2, COMPONENTS))
    offset = rng.uniform(-0.3, 0.3, (runs, 2, 1))
    waves = amp[..., None] * np.sin(2 * np.pi * freq[..., None] * t + phase[..., None])
    dither = _held_steps(rng, (runs, 2), periods)
    u = np.clip(offset + waves.sum(axis=2) + dither, -1.0, 1.0)  # (runs, 2, periods)
    return np.ascontiguousarray(u.transpose(2, 0, 1))


def _held_steps(rng: np.random.Generator, shape: tuple[int, ...], periods: int) -> np.ndarray:
    """(*shape, periods) uniform +-DITHER values, each held for DITHER_HOLD periods."""
    lo, hi = DITHER_HOLD
    steps = periods // lo + 1
    holds = rng.integers(lo, hi + 1, (*shape, steps))
    values = rng.uniform(-DITHER, DITHER, (*shape, steps))
    starts = np.cumsum(holds, axis=-1) - holds  # period at which each step begins
    k = np.arange(periods)
    index = np.apply_along_axis(lambda s: np.searchsorted(s, k, side="right") - 1, -1, starts)
    return np.take_along_axis(values, index, axis=-1)


def generate(
    params: PlantParams,
    runs: int,
    duration: float,
    seed: int,
    *,
    chunk: int = 2000,
    progress: Callable[[int], None] | None = None,
) -> ExcitationRuns:
    """Simulate ``runs`` runs of ``duration`` s each; deterministic from ``seed``.

    ``progress`` is called with the number of runs finished after each chunk.
    """
    periods = round(duration / params.period)
    out = {
        "q": np.empty((runs, periods, 2), np.float32),
        "pressure": np.empty((runs, periods, 2, 2), np.float32),
        "supply_pressure": np.empty((runs, periods), np.float32),
        "displacement": np.empty((runs, periods), np.float32),
        "u": np.empty((runs, periods, 2), np.float32),
        "q_clean": np.empty((runs, periods, 2), np.float32),
    }
    spec = params.sensor_spec
    perfect = replace(spec, angle_noise=0.0, angle_quantum=0.0)
    soft_lo, soft_hi = params.kinematics.soft_joint_limits()
    root = np.random.SeedSequence(seed)
    for start, child in zip(
        range(0, runs, chunk), root.spawn((runs + chunk - 1) // chunk), strict=True
    ):
        rng = np.random.default_rng(child)
        n = min(chunk, runs - start)
        state = initial_state(params, rng.uniform(soft_lo, soft_hi, (n, 2)))
        sensor_seed = rng.integers(0, 2**63, n, dtype=np.uint64)
        u = valve_signals(rng, n, periods, params.period)
        rows = slice(start, start + n)
        for k in range(periods):
            reading = measure(params, state, sensor_seed, k)
            out["q"][rows, k] = reading.q
            out["pressure"][rows, k] = reading.pressure
            out["supply_pressure"][rows, k] = reading.supply_pressure
            out["displacement"][rows, k] = reading.displacement
            out["u"][rows, k] = u[k]
            out["q_clean"][rows, k] = sensors.read(
                perfect, state.sensed_inclination, state.sensed_p, state.sensed_supply,
                state.sensed_displacement, sensor_seed, k,
            ).q  # fmt: skip
            state = advance(params, state, u[k])
        if progress is not None:
            progress(start + n)
    return ExcitationRuns(t=np.arange(periods) * params.period, **out)
