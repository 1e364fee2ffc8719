"""Fault scenarios: what goes wrong in the emulated cab, when, and how often.

Modelled on PX4's failure injection (``failure <component> <type>``): each fault names a
``target`` (the component) and a ``type`` (PX4's vocabulary: off, stuck, garbage, wrong, slow,
delayed, intermittent, plus the network's duplicate / reorder / burst and the cab's nan /
out_of_range). A scenario is a list of faults in a YAML mapping ``{faults: [...]}``, given as a
file (``--scenario``) or inline under ``scenario:`` in the HIL config.

=================  ============  =====================================  =========================
target             type          parameters                             effect
=================  ============  =====================================  =========================
link.state         off           --                                     every datagram lost
link.command       intermittent  probability                            random (Bernoulli) loss
link.both          burst         p_enter, p_exit, loss_good, loss_bad   Gilbert-Elliott loss
                   delayed       delay (s), jitter (s)                  held delay +- jitter
                   duplicate     probability                            sent twice
                   reorder       probability, hold (s)                  held back by ``hold``
                   garbage       probability, bits                      ``bits`` random bit flips
sensors            off           --                                     dropout: no state sent
sensor.<glob>      stuck         --                                     frozen at its value
                   garbage       std (channel unit)                     noise burst
                   nan / off     --                                     no reading: bit 4
                   out_of_range  value (optional)                       beyond range: bit 4
                   wrong         offset or value                        plausible but wrong
                   slow          periods                                updated every N periods
                   delayed       periods                                N periods old
valve.<joint>      stuck         position (optional, -1..1)             spool frozen
pump               off           --                                     no flow (max_flow = 0)
=================  ============  =====================================  =========================

Every fault also takes ``start`` and ``end`` (s of simulated time, i.e. sample index times the
sampling period; default 0 and never), ``duty`` (PX4's *intermittent* for any fault: the
fraction of periods inside the window in which it is active, drawn per period; default 1) and
an optional ``name`` for logs. Sensor channels are ``q.<joint>`` (rad), ``p.<joint>.cap`` and
``p.<joint>.rod`` (Pa), ``pump.p`` (Pa) and ``pump.disp`` (fraction); ``<glob>`` is a shell
pattern over them (``q.*``, ``p.boom.*``, ``*``).

Determinism: each fault draws from its own generators, seeded from (run seed, fault index,
purpose), so a run is reproducible from its seed; the per-period draws (duty, sensor noise)
are independent of the network traffic.
"""

from __future__ import annotations

import fnmatch
import math
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Final

import numpy as np

from revnm.config import Section, load_yaml

__all__ = [
    "MAX_SENSOR_HISTORY",
    "Component",
    "Direction",
    "FaultSpec",
    "FaultType",
    "Scenario",
    "derive_rng",
    "load_scenario",
    "parse_scenario",
    "sensor_channels",
]


class FaultType(StrEnum):
    """The ``type`` of a fault (PX4's words, plus a few the network and cab need)."""

    OFF = "off"
    STUCK = "stuck"
    GARBAGE = "garbage"
    WRONG = "wrong"
    SLOW = "slow"
    DELAYED = "delayed"
    INTERMITTENT = "intermittent"
    BURST = "burst"
    DUPLICATE = "duplicate"
    REORDER = "reorder"
    NAN = "nan"
    OUT_OF_RANGE = "out_of_range"


class Direction(StrEnum):
    """A network direction, named after the messages it carries."""

    STATE = "state"
    """Cab to controller (the uplink)."""
    COMMAND = "command"
    """Controller to cab (the downlink)."""


class Component(StrEnum):
    LINK = "link"
    SENSORS = "sensors"  # the whole sensor bus (dropout)
    SENSOR = "sensor"  # some channels
    VALVE = "valve"
    PUMP = "pump"


_ALLOWED: Final[Mapping[Component, frozenset[FaultType]]] = {
    Component.LINK: frozenset(
        {
            FaultType.OFF,
            FaultType.INTERMITTENT,
            FaultType.BURST,
            FaultType.DELAYED,
            FaultType.DUPLICATE,
            FaultType.REORDER,
            FaultType.GARBAGE,
        }
    ),
    Component.SENSORS: frozenset({FaultType.OFF}),
    Component.SENSOR: frozenset(
        {
            FaultType.OFF,
            FaultType.STUCK,
            FaultType.GARBAGE,
            FaultType.NAN,
            FaultType.OUT_OF_RANGE,
            FaultType.WRONG,
            FaultType.SLOW,
            FaultType.DELAYED,
        }
    ),
    Component.VALVE: frozenset({FaultType.STUCK}),
    Component.PUMP: frozenset({FaultType.OFF}),
}

MAX_SENSOR_HISTORY: Final = 200
"""Largest ``periods`` of a delayed / slow sensor (10 s at 20 Hz): bounds the history kept."""


def sensor_channels(joints: Sequence[str]) -> tuple[str, ...]:
    """The cab's sensor channel names, in the order the rig stores readings."""
    names = [f"q.{j}" for j in joints]
    for j in joints:
        names += [f"p.{j}.cap", f"p.{j}.rod"]
    return (*names, "pump.p", "pump.disp")


@dataclass(frozen=True)
class FaultSpec:
    """One validated fault of a scenario. Times in s of simulated time."""

    index: int  #: position in the scenario (bit of the record's fault_mask)
    name: str  #: label for logs and the record's sidecar
    component: Component
    type: FaultType
    start: float  #: s
    end: float  #: s (math.inf: never)
    duty: float  #: fraction of periods active inside the window, (0, 1]
    directions: tuple[Direction, ...] = ()  #: link faults
    channels: tuple[int, ...] = ()  #: sensor faults: indices into `sensor_channels`
    joint: int = -1  #: valve faults: joint index
    params: Mapping[str, float] = field(default_factory=dict)  #: type-specific, see module doc

    def first_period(self, period: float) -> int:
        """The first sample index inside the window (start rounded up to the grid)."""
        return math.ceil(self.start / period - 1e-9)

    def end_period(self, period: float) -> float:
        """The first sample index past the window (math.inf for an open window)."""
        return math.inf if math.isinf(self.end) else math.ceil(self.end / period - 1e-9)

    def describe(self) -> dict[str, Any]:
        """A JSON-ready summary (for the record's sidecar)."""
        out: dict[str, Any] = {
            "index": self.index,
            "name": self.name,
            "target": self.component.value,
            "type": self.type.value,
            "start": self.start,
            "end": None if math.isinf(self.end) else self.end,
            "duty": self.duty,
        }
        if self.directions:
            out["directions"] = [d.value for d in self.directions]
        if self.joint >= 0:
            out["joint"] = self.joint
        if self.channels:
            out["channels"] = list(self.channels)
        out.update(self.params)
        return out


def derive_rng(seed: int, *purpose: int) -> random.Random:
    """A generator of its own for (run seed, purpose...): independent streams, reproducible."""
    state = np.random.SeedSequence([seed, *purpose]).generate_state(2, dtype=np.uint64)
    return random.Random(int(state[0]) << 64 | int(state[1]))


# --- parsing -------------------------------------------------------------------------------


MAX_FAULTS = 64
"""Faults per scenario: the record's ``fault_mask`` is one uint64, a bit per fault."""


def load_scenario(path: str | Path, joints: Sequence[str], period: float) -> tuple[FaultSpec, ...]:
    """Read a scenario file ``{faults: [...]}``; errors name the file, key and reason."""
    return parse_scenario(load_yaml(path), path, joints, period)


def parse_scenario(
    data: Any, file: str | Path, joints: Sequence[str], period: float, path: str = ""
) -> tuple[FaultSpec, ...]:
    """Validate a scenario mapping (``faults`` list, optional ``description``).

    ``period`` (s) is the machine's sampling period: a window must hold a sample instant.
    """
    root = Section(data, file, path)
    if root.has("description"):
        root.string("description")
    raw = root.raw("faults", [])
    if raw is None:
        raw = []
    if not isinstance(raw, list):
        raise root.error("faults", f"must be a list of faults, got {type(raw).__name__}")
    if len(raw) > MAX_FAULTS:
        raise root.error(
            "faults",
            f"{len(raw)} faults, at most {MAX_FAULTS} per scenario (the record keeps one bit "
            "per fault): split the run into sessions",
        )
    root.done()
    prefix = root.key("faults")
    return tuple(
        _parse_fault(Section(item, file, f"{prefix}[{i}]"), i, joints, period)
        for i, item in enumerate(raw)
    )


def _parse_target(sec: Section) -> tuple[Component, str]:
    target = sec.string("target")
    head, _, rest = target.partition(".")
    try:
        component = Component(head)
    except ValueError:
        raise sec.error(
            "target", f"unknown component {head!r}: link.*, sensors, sensor.*, valve.*, pump"
        ) from None
    needs_rest = component in (Component.LINK, Component.SENSOR, Component.VALVE)
    if needs_rest and not rest:
        raise sec.error("target", f"{head} needs a part, e.g. {head}.{_example(component)}")
    if not needs_rest and rest:
        raise sec.error("target", f"{head} takes no part, got {target!r}")
    return component, rest


def _example(component: Component) -> str:
    return {Component.LINK: "command", Component.SENSOR: "q.boom", Component.VALVE: "boom"}[
        component
    ]


def _parse_fault(sec: Section, index: int, joints: Sequence[str], period: float) -> FaultSpec:
    component, rest = _parse_target(sec)
    allowed = _ALLOWED[component]
    # PyYAML reads YAML 1.1, where a bare `off` is the boolean false: take it as meant.
    kind_text = "off" if sec.raw("type") is False else sec.string("type")
    try:
        kind = FaultType(kind_text)
    except ValueError:
        kind = None
    if kind is None or kind not in allowed:
        names = ", ".join(sorted(t.value for t in allowed))
        raise sec.error("type", f"{kind_text!r} is not a fault of {component.value}: {names}")
    start = sec.number("start", 0.0, ge=0.0)
    end_raw = sec.raw("end", None)
    end = math.inf if end_raw is None else sec.number("end", gt=start)
    duty = sec.number("duty", 1.0, gt=0.0, le=1.0)
    name = sec.string("name", f"{sec.raw('target')} {kind.value}")

    directions: tuple[Direction, ...] = ()
    channels: tuple[int, ...] = ()
    joint = -1
    if component is Component.LINK:
        if rest == "both":
            directions = (Direction.STATE, Direction.COMMAND)
        else:
            try:
                directions = (Direction(rest),)
            except ValueError:
                raise sec.error("target", "link.state, link.command or link.both") from None
    elif component is Component.SENSOR:
        names = sensor_channels(joints)
        channels = tuple(i for i, n in enumerate(names) if fnmatch.fnmatchcase(n, rest))
        if not channels:
            raise sec.error("target", f"{rest!r} matches no sensor channel of {list(names)}")
    elif component is Component.VALVE:
        if rest not in joints:
            raise sec.error("target", f"unknown joint {rest!r}, expected one of {list(joints)}")
        joint = list(joints).index(rest)

    params = _parse_params(sec, component, kind)
    sec.done()
    spec = FaultSpec(
        index=index,
        name=name,
        component=component,
        type=kind,
        start=start,
        end=end,
        duty=duty,
        directions=directions,
        channels=channels,
        joint=joint,
        params=params,
    )
    if spec.end_period(period) <= spec.first_period(period):
        raise sec.error("end", f"the window {start}..{end} s holds no sample instant ({period} s)")
    return spec


def _parse_params(sec: Section, component: Component, kind: FaultType) -> dict[str, float]:
    """The type-specific parameters (module docstring table), validated."""
    p: dict[str, float] = {}
    if component is Component.LINK:
        if kind in (FaultType.INTERMITTENT, FaultType.DUPLICATE, FaultType.REORDER):
            p["probability"] = sec.number("probability", ge=0.0, le=1.0)
        if kind is FaultType.REORDER:
            p["hold"] = sec.number("hold", 0.075, gt=0.0, le=10.0)
        elif kind is FaultType.GARBAGE:
            p["probability"] = sec.number("probability", 1.0, ge=0.0, le=1.0)
            p["bits"] = float(sec.integer("bits", 1, ge=1, le=64))
        elif kind is FaultType.BURST:
            p["p_enter"] = sec.number("p_enter", ge=0.0, le=1.0)
            p["p_exit"] = sec.number("p_exit", gt=0.0, le=1.0)
            p["loss_good"] = sec.number("loss_good", 0.0, ge=0.0, le=1.0)
            p["loss_bad"] = sec.number("loss_bad", 1.0, ge=0.0, le=1.0)
        elif kind is FaultType.DELAYED:
            p["delay"] = sec.number("delay", ge=0.0, le=10.0)
            p["jitter"] = sec.number("jitter", 0.0, ge=0.0, le=10.0)
    elif component is Component.SENSOR:
        if kind is FaultType.GARBAGE:
            p["std"] = sec.number("std", gt=0.0)
        elif kind is FaultType.OUT_OF_RANGE:
            if sec.has("value"):
                p["value"] = sec.number("value")
        elif kind is FaultType.WRONG:
            if sec.has("value") == sec.has("offset"):
                raise sec.error("type", "wrong needs exactly one of value or offset")
            key = "value" if sec.has("value") else "offset"
            p[key] = sec.number(key)
        elif kind in (FaultType.SLOW, FaultType.DELAYED):
            p["periods"] = float(sec.integer("periods", ge=1, le=MAX_SENSOR_HISTORY))
    elif component is Component.VALVE and sec.has("position"):
        p["position"] = sec.number("position", ge=-1.0, le=1.0)
    return p


# --- activation at run time ----------------------------------------------------------------


class Scenario:
    """Which faults are active in the current sampling period.

    `update(k)` is called once per period (sample index k) before anything else of that
    period; everything else reads `active`. Real-time path: no allocation unless a window
    opens or closes.
    """

    def __init__(self, faults: Sequence[FaultSpec], period: float, seed: int) -> None:
        self.faults: tuple[FaultSpec, ...] = tuple(faults)
        self.period = period
        self.active: list[bool] = [False] * len(self.faults)
        self.mask: int = 0  #: bit i set while fault i is active
        self._windows = [(f.first_period(period), f.end_period(period)) for f in self.faults]
        self._in_window = [False] * len(self.faults)
        self._duty_rng = [derive_rng(seed, f.index, 0) for f in self.faults]
        self.k = -1

    @classmethod
    def empty(cls, period: float = 0.05) -> Scenario:
        return cls((), period, 0)

    def update(self, k: int) -> tuple[list[FaultSpec], list[FaultSpec]]:
        """Enter period k; return the faults whose window opened and closed (for logs)."""
        self.k = k
        opened: list[FaultSpec] = []
        closed: list[FaultSpec] = []
        mask = 0
        for i, fault in enumerate(self.faults):
            first, end = self._windows[i]
            inside = first <= k < end
            if inside != self._in_window[i]:
                (opened if inside else closed).append(fault)
                self._in_window[i] = inside
            # Draw every period inside the window, so the pattern depends on nothing else.
            on = inside and (fault.duty >= 1.0 or self._duty_rng[i].random() < fault.duty)
            self.active[i] = on
            if on:
                mask |= 1 << i
        self.mask = mask
        return opened, closed

    def of(self, component: Component) -> list[FaultSpec]:
        """The faults of one component (set up once, not per tick)."""
        return [f for f in self.faults if f.component is component]

    def active_names(self) -> list[str]:
        return [f.name for f, on in zip(self.faults, self.active, strict=True) if on]
