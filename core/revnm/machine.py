"""The machine description: one YAML file per machine, loaded and validated here only.

A description has two parts (see ``machines/excavator-39t.yaml``):

- ``joints``, ``command``, ``sampling_period`` and the optional ``hydraulics``: what the
  controller needs (joint names in state order, link lengths, cylinder pin geometry and count,
  strokes, soft-limit margins, command limits; the relief settings, the pressure
  transducers' range and, optionally, the main control valve's dead zones and hysteresis from
  the machine's spec sheet). The daemon reads only this part.
- ``plant``: what only the emulator needs (masses, hydraulics, pump, sensors, numerics). It is
  optional, so a description of a real machine for the controller may leave it out.

All quantities are SI. Every error names the file, the key and the reason.

The digest (:attr:`MachineDescription.digest`) identifies what a model, a commissioning file
or a record was made for: the kinematics, cylinders, sampling, command limits and, on the
bench, the emulated plant. It is the sha256 of the parsed content in a canonical form: keys at
their default value are left out (``cylinder.count: 1`` written or not gives the same digest)
and the ``hydraulics`` section is not part of it (it describes the cab's instruments and the
spec sheet's relief settings for the plausibility checks, not what a model learnt; correcting
a transducer range does not invalidate a trained model). So a description that predates these
keys keeps its digest, and with it the models exported for it.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from revnm.config import ConfigError, Section, load_yaml

MACHINES_DIR = Path(__file__).parent / "machines"
DEFAULT_MACHINE = "excavator-39t"
SCHEMA_VERSION = 1


@dataclass(frozen=True)
class CylinderGeometry:
    """Pin geometry of one joint's cylinder, the law-of-cosines map of eq 2.

    L(q) = sqrt(a^2 + b^2 - 2 a b cos(theta)), theta = angle_offset + sign * q, and the piston
    position is y = L - closed_length, in [0, stroke].
    """

    parent_pin: float  #: a, m: joint to the cylinder pin on the parent link
    child_pin: float  #: b, m: joint to the cylinder pin on the moving link
    angle_offset: float  #: rad
    sign: int  #: +1 if extending the cylinder increases q, -1 if it decreases q
    closed_length: float  #: m, pin to pin when fully retracted
    stroke: float  #: m
    bore: float  #: m, piston diameter
    rod: float  #: m, rod diameter
    count: int = 1  #: identical cylinders in parallel on this joint (two boom cylinders: 2)

    @property
    def cap_area(self) -> float:
        """A1, m^2: piston area facing the extend (cap) chamber, all ``count`` cylinders."""
        return self.count * math.pi / 4.0 * self.bore**2

    @property
    def rod_area(self) -> float:
        """A2, m^2: annulus area facing the retract (rod) chamber, all ``count`` cylinders."""
        return self.count * math.pi / 4.0 * (self.bore**2 - self.rod**2)


@dataclass(frozen=True)
class JointSpec:
    name: str
    link_length: float  #: m, joint to the next joint (or to the arm tip)
    cylinder: CylinderGeometry
    soft_limit_margin: float  #: m of stroke at each end where the controller decelerates


@dataclass(frozen=True)
class CommandLimits:
    max_abs: float  #: normalised spool command bound, in (0, 1]
    max_rate: float  #: 1/s, slew-rate limit of the command


@dataclass(frozen=True)
class ValveDataSheet:
    """What the main control valve's data sheet tells about one joint's spool (eq 10), in
    command units: the overlap where the joint does not move, and the hysteresis width."""

    dead_zone: tuple[float, float]  #: (D_l <= 0, D_r >= 0), command units
    hysteresis: float  #: D_w >= 0, command units


@dataclass(frozen=True)
class HydraulicsSpec:
    """What the spec sheet and the cab's instruments tell the controller about the hydraulics.

    Controller-visible (unlike ``plant``): the sensor checks derive their pressure
    plausibility range from it; the dead-zone compensation and the start logic take the
    valves' dead zones from ``valves`` when neither the config nor a commissioning file
    gives them.
    """

    main_relief: float  #: Pa, main relief valve setting (the highest working pressure)
    port_relief: float | None  #: Pa, the service ports' anti-shock relief setting, if known
    pressure_sensor_range: tuple[float, float]  #: Pa (lo, hi): what the transducers can report
    #: per joint in ``joints`` order (``hydraulics.valves.<joint>``), None when not given
    valves: tuple[ValveDataSheet, ...] | None = None


@dataclass(frozen=True)
class LinkInertia:
    mass: float  #: kg
    inertia: float  #: kg m^2 about the centre of mass
    com_distance: float  #: m from the joint along the link
    joint_damping: float  #: N m s/rad, rotary damping at the joint


@dataclass(frozen=True)
class FluidSpec:
    bulk_modulus: float  #: Pa, effective beta_e
    density: float  #: kg/m^3
    tank_pressure: float  #: Pa, P0
    transition_pressure: float  #: Pa, laminar/turbulent regularisation of the orifice law


@dataclass(frozen=True)
class CylinderHydraulics:
    """One cylinder's hydraulics; a joint with ``cylinder.count`` n has n of them in parallel
    (the emulator multiplies friction, leakage and hose volume by n)."""

    viscous_friction: float  #: N/(m/s), F_v of eq 5
    coulomb_friction: float  #: N
    leakage: float  #: m^3/(s Pa), C_t of eq 6
    dead_length: float  #: m; dead volume = dead_length * piston area
    hose_volume: float  #: m^3 per chamber
    port_relief: float  #: Pa


@dataclass(frozen=True)
class ValveSpec:
    rated_flow: float  #: m^3/s at full opening and rated_pressure_drop per metering edge
    rated_pressure_drop: float  #: Pa
    time_constant: float  #: s, T_v of eq 9
    gain: float  #: k_v of eq 9
    dead_zone: tuple[float, float]  #: (D_l, D_r) of eq 10
    hysteresis: float  #: D_w of eq 10


@dataclass(frozen=True)
class PumpSpec:
    max_flow: float  #: m^3/s at full displacement
    min_displacement: float  #: fraction of full displacement at rest (standby)
    stroke_time: float  #: s from min to max displacement (slew limit)
    control_lag: float  #: s, first-order lag of the negative-control signal
    control_band: tuple[float, float]  #: bypass/standby flow ratios of full and minimum stroke
    relief_pressure: float  #: Pa, P_s
    relief_override: float  #: Pa above P_s where the relief passes the full pump flow
    supply_volume: float  #: m^3 between pump and valve block
    standby_pressure: float  #: Pa at rest with standby flow through the open centre
    bypass_closed_at: float  #: spool fraction that closes the centre bypass


@dataclass(frozen=True)
class SensorSpec:
    angle_noise: float  #: rad, standard deviation
    angle_quantum: float  #: rad
    angle_lag: float  #: s
    pressure_noise: float  #: Pa
    pressure_quantum: float  #: Pa
    pressure_lag: float  #: s
    displacement_noise: float  #: fraction
    displacement_quantum: float  #: fraction


@dataclass(frozen=True)
class PlantSpec:
    """Everything only the emulator needs. Per-joint tuples follow the order of ``joints``."""

    gravity: float  #: m/s^2
    links: tuple[LinkInertia, ...]
    payload_mass: float  #: kg, lumped at the arm tip
    fluid: FluidSpec
    cylinders: tuple[CylinderHydraulics, ...]
    valves: tuple[ValveSpec, ...]
    pump: PumpSpec
    sensors: SensorSpec
    integrator_step: float  #: s


@dataclass(frozen=True)
class MachineDescription:
    name: str
    description: str
    source: str  #: the file it was read from
    digest: str  #: sha256 of the parsed content (stable under comment and layout changes)
    sampling_period: float  #: s
    joints: tuple[JointSpec, ...]
    command: CommandLimits
    plant: PlantSpec | None
    hydraulics: HydraulicsSpec | None = None  #: None when the description has no section

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    def require_plant(self) -> PlantSpec:
        if self.plant is None:
            raise ConfigError(self.source, "plant", "required by the emulator but missing")
        return self.plant

    def check_made_for(
        self, source: str | Path, name: str, digest: str, made: str, remedy: str
    ) -> None:
        """Raise ConfigError (file ``source``, key ``machine`` or ``machine_digest``) unless a
        file that says it was ``made`` ("made for", "learned on") machine ``name`` with
        description ``digest`` was made for this description; ``remedy`` ends the message."""
        if name != self.name:
            raise ConfigError(
                source, "machine", f"{made} machine {name!r}, not {self.name!r} ({self.source})"
            )
        if digest != self.digest:
            raise ConfigError(
                source, "machine_digest",
                f"{made} another description of {self.name!r} (digest {digest[:12]}..., "
                f"{self.source} has {self.digest[:12]}...): {remedy}",
            )  # fmt: skip


def is_machine_path(text: str) -> bool:
    """True when `text` is a path (has a ``/`` or ends in ``.yaml`` / ``.yml``), False for a
    bare name (``excavator-39t``), which means a shipped description."""
    return "/" in text or text.endswith((".yaml", ".yml"))


def resolve_machine_path(name_or_path: str | Path) -> Path:
    """A bare name (``excavator-39t``) means a shipped description; anything else is a path."""
    text = str(name_or_path)
    if not is_machine_path(text):
        return MACHINES_DIR / f"{text}.yaml"
    return Path(text)


def available_machines() -> list[str]:
    return sorted(p.stem for p in MACHINES_DIR.glob("*.yaml"))


def load_machine(name_or_path: str | Path = DEFAULT_MACHINE) -> MachineDescription:
    """Load and validate a machine description; raises :class:`ConfigError` naming the key."""
    path = resolve_machine_path(name_or_path)
    data = load_yaml(path)
    return parse_machine(data, path)


def parse_machine(data: Any, source: str | Path) -> MachineDescription:
    root = Section(data, source)
    schema = root.integer("schema")
    if schema != SCHEMA_VERSION:
        raise root.error("schema", f"this software reads schema {SCHEMA_VERSION}, got {schema}")
    name = root.string("name")
    description = root.string("description") if root.has("description") else ""
    period = root.number("sampling_period", gt=0.0, le=1.0)

    joints_sec = root.section("joints")
    names = joints_sec.names()
    for required in ("boom", "arm"):
        if required not in names:
            raise ConfigError(source, "joints", f"joint {required!r} is required (PROTOCOL.md)")
    if names[:2] != ["boom", "arm"]:
        raise ConfigError(source, "joints", "boom and arm must come first, in that order")
    if len(names) > 2:
        raise joints_sec.error(names[2], "only boom and arm are emulated and controlled so far")
    joints = tuple(_parse_joint(joints_sec.section(n), n) for n in names)
    joints_sec.done()

    cmd = root.section("command")
    command = CommandLimits(
        max_abs=cmd.number("max_abs", gt=0.0, le=1.0),
        max_rate=cmd.number("max_rate", gt=0.0),
    )
    cmd.done()

    hydraulics = (
        _parse_hydraulics(root.section("hydraulics"), names) if root.has("hydraulics") else None
    )
    plant = _parse_plant(root.section("plant"), names) if root.has("plant") else None
    root.done()

    return MachineDescription(
        name=name,
        description=description,
        source=str(source),
        digest=description_digest(data),
        sampling_period=period,
        joints=joints,
        command=command,
        plant=plant,
        hydraulics=hydraulics,
    )


def description_digest(data: Mapping[str, Any]) -> str:
    """sha256 (hex) of a parsed description in canonical form (module docstring): without
    the ``hydraulics`` section and without keys at their default value. Stable under comments,
    layout and key order."""
    canonical = {k: v for k, v in data.items() if k != "hydraulics"}
    joints = canonical.get("joints")
    if isinstance(joints, Mapping):
        canonical["joints"] = {
            name: _without_defaults(joint, "cylinder", _CYLINDER_DEFAULTS)
            for name, joint in joints.items()
        }
    return hashlib.sha256(
        json.dumps(canonical, sort_keys=True, separators=(",", ":"), default=str).encode()
    ).hexdigest()


_CYLINDER_DEFAULTS: dict[str, Any] = {"count": 1}
"""Keys of ``joints.<j>.cylinder`` added after schema 1's first release, at their defaults."""


def _without_defaults(joint: Any, name: str, defaults: Mapping[str, Any]) -> Any:
    """``joint`` with the keys of its ``name`` mapping that equal ``defaults`` removed."""
    if not isinstance(joint, Mapping) or not isinstance(joint.get(name), Mapping):
        return joint
    inner = {
        k: v
        for k, v in joint[name].items()
        if not (k in defaults and type(v) is type(defaults[k]) and v == defaults[k])
    }
    return {**joint, name: inner}


def _parse_hydraulics(sec: Section, names: list[str]) -> HydraulicsSpec:
    main = sec.number("main_relief", gt=0.0)
    port = sec.number("port_relief", None, gt=0.0) if sec.has("port_relief") else None
    if port is not None and port < main:
        raise sec.error("port_relief", f"must be >= main_relief {main} Pa (it guards the ports)")
    lo, hi = sec.number_pair("pressure_sensor_range")
    if not lo < hi:
        raise sec.error("pressure_sensor_range", f"must be [lo, hi] with lo < hi, got {[lo, hi]}")
    if not hi > main:
        raise sec.error(
            "pressure_sensor_range",
            f"hi {hi} Pa must exceed main_relief {main} Pa (the transducers read working pressure)",
        )
    if not lo <= 0.0:
        raise sec.error(
            "pressure_sensor_range", f"lo must be <= 0 Pa (gauge; tank pressure is ~0), got {lo}"
        )
    valves = (
        _per_joint(sec.section("valves"), names, _parse_told_valve) if sec.has("valves") else None
    )
    sec.done()
    return HydraulicsSpec(
        main_relief=main, port_relief=port, pressure_sensor_range=(lo, hi), valves=valves
    )


def _parse_told_valve(sec: Section) -> ValveDataSheet:
    """``hydraulics.valves.<joint>``: ``dead_zone: [D_l, D_r]`` and optional ``hysteresis``
    (D_w, default 0), command units."""
    d_l, d_r = sec.number_pair("dead_zone")
    if not (-1.0 < d_l <= 0.0 <= d_r < 1.0):
        raise sec.error("dead_zone", f"must satisfy -1 < D_l <= 0 <= D_r < 1, got {[d_l, d_r]}")
    out = ValveDataSheet(
        dead_zone=(d_l, d_r), hysteresis=sec.number("hysteresis", 0.0, ge=0.0, lt=1.0)
    )
    sec.done()
    return out


def _parse_joint(sec: Section, name: str) -> JointSpec:
    link_length = sec.number("link_length", gt=0.0)
    cyl = sec.section("cylinder")
    sign = cyl.integer("sign")
    if sign not in (-1, 1):
        raise cyl.error("sign", f"must be 1 or -1, got {sign}")
    geometry = CylinderGeometry(
        parent_pin=cyl.number("parent_pin", gt=0.0),
        child_pin=cyl.number("child_pin", gt=0.0),
        angle_offset=cyl.number("angle_offset", ge=-2 * math.pi, le=2 * math.pi),
        sign=sign,
        closed_length=cyl.number("closed_length", gt=0.0),
        stroke=cyl.number("stroke", gt=0.0),
        bore=cyl.number("bore", gt=0.0),
        rod=cyl.number("rod", gt=0.0),
        count=cyl.integer("count", 1, ge=1),
    )
    if geometry.rod >= geometry.bore:
        raise cyl.error("rod", f"must be smaller than the bore {geometry.bore} m")
    a, b = geometry.parent_pin, geometry.child_pin
    shortest, longest = abs(a - b), a + b
    extended = geometry.closed_length + geometry.stroke
    if not shortest < geometry.closed_length:
        raise cyl.error("closed_length", f"must exceed |a - b| = {shortest:.4f} m")
    if not extended < longest:
        raise cyl.error("stroke", f"closed_length + stroke must stay below a + b = {longest} m")
    cyl.done()
    margin = sec.number("soft_limit_margin", ge=0.0)
    if not 2 * margin < geometry.stroke:
        raise sec.error("soft_limit_margin", "two margins must fit inside the stroke")
    sec.done()
    return JointSpec(name, link_length, geometry, margin)


def _per_joint(sec: Section, names: list[str], parse) -> tuple:
    items = tuple(parse(sec.section(n)) for n in names)
    sec.done()
    return items


def _parse_plant(sec: Section, names: list[str]) -> PlantSpec:
    gravity = sec.number("gravity", gt=0.0)

    def link(s: Section) -> LinkInertia:
        out = LinkInertia(
            mass=s.number("mass", gt=0.0),
            inertia=s.number("inertia", ge=0.0),
            com_distance=s.number("com_distance", ge=0.0),
            joint_damping=s.number("joint_damping", ge=0.0),
        )
        s.done()
        return out

    def cylinder(s: Section) -> CylinderHydraulics:
        out = CylinderHydraulics(
            viscous_friction=s.number("viscous_friction", ge=0.0),
            coulomb_friction=s.number("coulomb_friction", ge=0.0),
            leakage=s.number("leakage", ge=0.0),
            dead_length=s.number("dead_length", gt=0.0),
            hose_volume=s.number("hose_volume", ge=0.0),
            port_relief=s.number("port_relief", gt=0.0),
        )
        s.done()
        return out

    def valve(s: Section) -> ValveSpec:
        d_l, d_r = s.number_pair("dead_zone")
        if not (-1.0 < d_l <= 0.0 <= d_r < 1.0):
            raise s.error("dead_zone", f"must satisfy -1 < D_l <= 0 <= D_r < 1, got {[d_l, d_r]}")
        out = ValveSpec(
            rated_flow=s.number("rated_flow", gt=0.0),
            rated_pressure_drop=s.number("rated_pressure_drop", gt=0.0),
            time_constant=s.number("time_constant", gt=0.0),
            gain=s.number("gain", gt=0.0),
            dead_zone=(d_l, d_r),
            hysteresis=s.number("hysteresis", ge=0.0, lt=1.0),
        )
        s.done()
        return out

    links = _per_joint(sec.section("links"), names, link)
    payload = sec.number("payload_mass", ge=0.0)

    f = sec.section("fluid")
    fluid = FluidSpec(
        bulk_modulus=f.number("bulk_modulus", gt=0.0),
        density=f.number("density", gt=0.0),
        tank_pressure=f.number("tank_pressure", ge=0.0),
        transition_pressure=f.number("transition_pressure", gt=0.0),
    )
    f.done()
    cylinders = _per_joint(sec.section("cylinders"), names, cylinder)
    valves = _per_joint(sec.section("valves"), names, valve)

    p = sec.section("pump")
    pump = PumpSpec(
        max_flow=p.number("max_flow", gt=0.0),
        min_displacement=p.number("min_displacement", gt=0.0, lt=1.0),
        stroke_time=p.number("stroke_time", gt=0.0),
        control_lag=p.number("control_lag", gt=0.0),
        control_band=p.number_pair("control_band"),
        relief_pressure=p.number("relief_pressure", gt=0.0),
        relief_override=p.number("relief_override", gt=0.0),
        supply_volume=p.number("supply_volume", gt=0.0),
        standby_pressure=p.number("standby_pressure", gt=0.0),
        bypass_closed_at=p.number("bypass_closed_at", gt=0.0, le=1.0),
    )
    if not 0.0 <= pump.control_band[0] < pump.control_band[1] <= 1.0:
        raise p.error(
            "control_band", f"must satisfy 0 <= full < min <= 1, got {list(pump.control_band)}"
        )
    if not pump.standby_pressure < pump.relief_pressure:
        raise p.error("standby_pressure", "must be below relief_pressure")
    p.done()

    s = sec.section("sensors")
    sensors = SensorSpec(
        angle_noise=s.number("angle_noise", ge=0.0),
        angle_quantum=s.number("angle_quantum", ge=0.0),
        angle_lag=s.number("angle_lag", ge=0.0),
        pressure_noise=s.number("pressure_noise", ge=0.0),
        pressure_quantum=s.number("pressure_quantum", ge=0.0),
        pressure_lag=s.number("pressure_lag", ge=0.0),
        displacement_noise=s.number("displacement_noise", ge=0.0),
        displacement_quantum=s.number("displacement_quantum", ge=0.0),
    )
    s.done()

    integ = sec.section("integrator")
    step = integ.number("step", gt=0.0, le=0.01)
    integ.done()
    sec.done()
    return PlantSpec(
        gravity=gravity,
        links=links,
        payload_mass=payload,
        fluid=fluid,
        cylinders=cylinders,
        valves=valves,
        pump=pump,
        sensors=sensors,
        integrator_step=step,
    )
