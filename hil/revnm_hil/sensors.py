"""Sensors of the cab computer: inclinometers, pressure transducers, swashplate angle.

Each channel is a first-order lag (filtered every integration step, in the plant), then at each
sample instant white noise and quantisation. The noise is counter-based: the value for machine
``seed``, sample ``k`` and channel ``c`` is a pure function of the three, so a batch of N
machines and N single machines with the same seeds read exactly the same numbers, and a run is
reproducible from its seed alone.

Inclinometers measure the absolute inclination of each link; the cab reports the arm angle
relative to the boom as the difference of the two, as a real retrofit does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from revnm.machine import SensorSpec

FloatArray = np.ndarray

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_TWO_POW_53 = float(2**53)


def _splitmix(x: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser: a bijective, well-mixed hash of uint64 values."""
    x = (x ^ (x >> np.uint64(30))) * _M1
    x = (x ^ (x >> np.uint64(27))) * _M2
    return x ^ (x >> np.uint64(31))


def counter_normal(seed: np.ndarray, sample: int, channel: np.ndarray) -> np.ndarray:
    """Standard normal numbers indexed by (seed, sample, channel), broadcast together."""
    with np.errstate(over="ignore"):
        s = np.asarray(seed, dtype=np.uint64)
        c = np.asarray(channel, dtype=np.uint64)
        key = _splitmix(_splitmix(s * _GOLDEN + np.uint64(sample)) + c * _GOLDEN)
        a = _splitmix(key)
        b = _splitmix(a + _GOLDEN)
    u1 = ((a >> np.uint64(11)).astype(np.float64) + 1.0) / (_TWO_POW_53 + 1.0)  # in (0, 1)
    u2 = (b >> np.uint64(11)).astype(np.float64) / _TWO_POW_53
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)  # Box-Muller


def quantise(value: FloatArray, quantum: float) -> FloatArray:
    return np.round(value / quantum) * quantum if quantum > 0.0 else value


@dataclass(frozen=True)
class SensorReading:
    """What the cab computer reads at one sample instant (arrays over the batch)."""

    q: FloatArray  #: (..., 2) joint angles, rad (boom absolute, arm relative to boom)
    pressure: FloatArray  #: (..., 2, 2) [joint, (cap, rod)], Pa
    supply_pressure: FloatArray  #: (...,) Pa
    displacement: FloatArray  #: (...,) pump displacement fraction 0..1


# channel numbers of the counter-based noise
_ANGLE_CHANNELS = np.array([0, 1])
_PRESSURE_CHANNELS = np.array([[2, 3], [4, 5]])
_SUPPLY_CHANNEL = 6
_DISPLACEMENT_CHANNEL = 7


def lag_factor(time_constant: float, dt: float) -> float:
    """Weight of the new value in one exact step of a first-order lag (1 = no lag)."""
    return 1.0 if time_constant <= 0.0 else float(1.0 - np.exp(-dt / time_constant))


def read(
    spec: SensorSpec,
    link_inclination: FloatArray,
    pressure: FloatArray,
    supply_pressure: FloatArray,
    displacement: FloatArray,
    seed: np.ndarray,
    sample: int,
) -> SensorReading:
    """Add noise and quantisation to the lagged true values at sample number ``sample``.

    ``link_inclination`` is (..., 2): boom and arm inclination from the horizontal, rad.
    ``seed`` has the batch shape (one seed per machine).
    """
    seed = np.asarray(seed)[..., None]
    incl = link_inclination + spec.angle_noise * counter_normal(seed, sample, _ANGLE_CHANNELS)
    incl = quantise(incl, spec.angle_quantum)
    q = np.stack([incl[..., 0], incl[..., 1] - incl[..., 0]], axis=-1)
    p_noise = counter_normal(seed[..., None], sample, _PRESSURE_CHANNELS)
    p = quantise(pressure + spec.pressure_noise * p_noise, spec.pressure_quantum)
    s = seed[..., 0]
    ps = supply_pressure + spec.pressure_noise * counter_normal(s, sample, _SUPPLY_CHANNEL)
    ps = quantise(ps, spec.pressure_quantum)
    d = displacement + spec.displacement_noise * counter_normal(s, sample, _DISPLACEMENT_CHANNEL)
    d = np.clip(quantise(d, spec.displacement_quantum), 0.0, 1.0)
    return SensorReading(q=q, pressure=p, supply_pressure=ps, displacement=d)
