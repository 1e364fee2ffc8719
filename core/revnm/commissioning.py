"""The commissioning file: what ``revnm-identify`` measured on one machine (sans-IO).

A machine description says what a spec sheet says (geometry, strokes, relief pressures); the
commissioning file adds what only the machine itself can tell, measured through the wire by
probing it (``revnm-identify run`` + ``analyse``, :mod:`revnm_tools.identify`). The controller
side derives its defaults from both (:func:`revnm.control.derived.derive_defaults`), never
from the emulator's ``plant`` section. Format (schema 1, SI units)::

    schema: 1
    machine: excavator-22t          # the description's name ...
    machine_digest: <hex>           # ... and digest: a file for another description is refused
    created: 2026-12-17T10:00:00Z
    joints:
      boom:
        dead_zone: [-0.18, 0.12]    # command fraction at which the joint starts to move
        rate_at_full: [-0.35, 0.30] # rad/s at full command, each command direction (signed)
        start_delay: [0.4, 0.5]     # s from a command step to motion, each direction
        angle_noise: 3.5e-4         # rad, std at rest
        angle_quantum: 1.75e-4      # rad, the reading's resolution
        pressure_range: [2.0e5, 2.6e7]   # Pa, min/max seen in either chamber
      arm: {...}
    supply_pressure_range: [2.0e6, 3.0e7]  # Pa (optional: only if the cab sends `pump`)

Each pair is (negative command direction, positive command direction). ``rate_at_full`` is
signed as the joint moves (``dq/dt`` at u = -1 and at u = +1), so its signs also record the
valve-to-joint direction the commissioning saw.

Every error names the file, the key and the reason (:class:`revnm.config.ConfigError`).
Reading and writing a file is all the I/O here: no clock (``created`` is the caller's).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from revnm.config import ConfigError, Section, load_yaml
from revnm.machine import MachineDescription

__all__ = [
    "COMMISSIONING_SCHEMA",
    "Commissioning",
    "JointCommissioning",
    "load_commissioning",
    "parse_commissioning",
    "save_commissioning",
]

COMMISSIONING_SCHEMA = 1

Pair = tuple[float, float]


@dataclass(frozen=True)
class JointCommissioning:
    """One joint's measured values (see the module docstring for units and signs)."""

    dead_zone: Pair  #: (D_l <= 0, D_r >= 0), command units: where motion starts
    rate_at_full: Pair  #: rad/s at u = -1 and at u = +1 (signed)
    start_delay: Pair  #: s from a command step to motion, u < 0 and u > 0
    angle_noise: float  #: rad, standard deviation at rest
    angle_quantum: float  #: rad, resolution of the reading (0: none seen)
    pressure_range: Pair  #: Pa, min and max seen in either chamber

    def __post_init__(self) -> None:
        lo, hi = self.dead_zone
        if not (-1.0 < lo <= 0.0 <= hi < 1.0):
            raise ValueError(f"dead_zone must satisfy -1 < D_l <= 0 <= D_r < 1, got {[lo, hi]}")
        if not all(math.isfinite(v) and v != 0.0 for v in self.rate_at_full):
            raise ValueError(f"rate_at_full must be finite and non-zero, got {self.rate_at_full}")
        if not all(math.isfinite(v) and v >= 0.0 for v in self.start_delay):
            raise ValueError(f"start_delay must be >= 0, got {self.start_delay}")
        if not (self.angle_noise >= 0.0 and self.angle_quantum >= 0.0):
            raise ValueError("angle_noise and angle_quantum must be >= 0")
        if not self.pressure_range[0] <= self.pressure_range[1]:
            raise ValueError(f"pressure_range must be [min, max], got {self.pressure_range}")

    @property
    def max_rate(self) -> float:
        """rad/s: the larger |rate_at_full| of the two directions."""
        return max(abs(v) for v in self.rate_at_full)

    def to_dict(self) -> dict[str, Any]:
        return {
            "dead_zone": [float(v) for v in self.dead_zone],
            "rate_at_full": [float(v) for v in self.rate_at_full],
            "start_delay": [float(v) for v in self.start_delay],
            "angle_noise": float(self.angle_noise),
            "angle_quantum": float(self.angle_quantum),
            "pressure_range": [float(v) for v in self.pressure_range],
        }


@dataclass(frozen=True)
class Commissioning:
    """A commissioning file's content; ``joints`` in the description's joint order."""

    machine: str
    machine_digest: str
    created: str  #: ISO 8601 UTC, as written
    joints: Mapping[str, JointCommissioning]
    supply_pressure_range: Pair | None = None  #: Pa
    source: str = field(default="<commissioning>", compare=False)  #: the file read

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "schema": COMMISSIONING_SCHEMA,
            "machine": self.machine,
            "machine_digest": self.machine_digest,
            "created": self.created,
            "joints": {name: j.to_dict() for name, j in self.joints.items()},
        }
        if self.supply_pressure_range is not None:
            out["supply_pressure_range"] = [float(v) for v in self.supply_pressure_range]
        return out

    def to_yaml(self) -> str:
        """The file's text (block style, keys in schema order)."""
        head = (
            "# RevNM commissioning file (revnm-identify analyse): measured on the machine;\n"
            "# pairs are (negative command, positive command); SI units.\n"
        )
        return head + yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None)

    def check_machine(self, machine: MachineDescription) -> None:
        """Raise ConfigError unless this file was made for `machine` (name and digest)."""
        machine.check_made_for(
            self.source, self.machine, self.machine_digest, "made for",
            "rerun revnm-identify for this description",
        )  # fmt: skip


def parse_commissioning(
    data: Any, source: str | Path, machine: MachineDescription
) -> Commissioning:
    """Check `data` (a parsed YAML mapping) against the schema and `machine`."""
    root = Section(data, source)
    schema = root.integer("schema")
    if schema != COMMISSIONING_SCHEMA:
        raise root.error(
            "schema", f"this software reads schema {COMMISSIONING_SCHEMA}, got {schema}"
        )
    out_machine = root.string("machine")
    digest = root.string("machine_digest")
    # The machine first: a file for another machine is refused as such, not for its joints.
    Commissioning(out_machine, digest, "", {}, None, str(source)).check_machine(machine)
    created = root.raw("created")
    if not isinstance(created, str):  # YAML reads an unquoted timestamp as a datetime
        created = str(created)
    joints_sec = root.section("joints")
    names = joints_sec.names()
    expected = list(machine.joint_names)
    if sorted(names) != sorted(expected):
        raise ConfigError(
            source, "joints", f"must list the machine's joints {expected}, got {names}"
        )
    joints = {name: _parse_joint(joints_sec.section(name)) for name in expected}
    joints_sec.done()
    supply = None
    if root.has("supply_pressure_range") and root.raw("supply_pressure_range") is not None:
        supply = root.number_pair("supply_pressure_range")
        if not supply[0] <= supply[1]:
            raise root.error("supply_pressure_range", f"must be [min, max], got {list(supply)}")
    root.done()
    return Commissioning(out_machine, digest, created, joints, supply, str(source))


def _parse_joint(sec: Section) -> JointCommissioning:
    values = {
        "dead_zone": sec.number_pair("dead_zone"),
        "rate_at_full": sec.number_pair("rate_at_full"),
        "start_delay": sec.number_pair("start_delay"),
        "angle_noise": sec.number("angle_noise", ge=0.0),
        "angle_quantum": sec.number("angle_quantum", ge=0.0),
        "pressure_range": sec.number_pair("pressure_range"),
    }
    sec.done()
    try:
        return JointCommissioning(**values)
    except ValueError as exc:
        text = str(exc)
        key = next((k for k in values if text.startswith(k)), "dead_zone")
        raise sec.error(key, text) from None


def load_commissioning(path: str | Path, machine: MachineDescription) -> Commissioning:
    """Read and check a commissioning file; refuses a file made for another description.

    Raises :class:`ConfigError` naming the file, the key and the reason.
    """
    return parse_commissioning(load_yaml(path), path, machine)


def save_commissioning(commissioning: Commissioning, path: str | Path) -> Path:
    """Write `commissioning` to `path` (folders created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(commissioning.to_yaml(), encoding="utf-8")
    tmp.replace(path)  # atomic: a daemon reading it never sees half a file
    return path
