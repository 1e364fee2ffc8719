"""Learned feedforward of a repeated task: a valve command per joint against task time.

A grading stroke, a trench wall or a loading cycle is driven again and again on one machine.
What the controller gets wrong on such a task comes back in the same place on every pass
where the machine's response is repeatable (the joints' coupling through the pump and its
open-centre bypass, the feedforward's mismatch, the resonance the task's accelerations
excite). Iterative learning control (Arimoto, Kawamura and Miyazaki, "Bettering operation of
robots by learning", J. Robotic Systems 1, 1984; Bristow, Tharayil and Alleyne, "A survey of
iterative learning control", IEEE Control Systems 26(3), 2006) learns that part from the
passes themselves and adds it, as a feedforward, on the next pass::

    du_{k+1}(s) = Q[ du_k(s) + L e_k(s + lead) ]

with s the task time, e_k the k-th pass's error, L a gain, ``lead`` the time the loop takes
to answer a command, and Q a zero-phase low pass that keeps what repeats and drops what does
not (sensor noise, a burst of ringing the noise started). The update runs offline, between
passes (:mod:`revnm_tools.pass_learning`, ``tools/learn_pass.py``); this module is what the
daemon needs: the table and its file.

The table is tied to what it was learned on: the machine (name and description digest), the
task (the daemon's ``control.task`` section, compared value by value) and, since the
feedforward answers one controller's errors, the controller section's digest. The daemon
refuses a file made for anything else (:class:`revnm.config.ConfigError` naming the file, the
key and the reason). Each value is bounded by the file's ``limit``; the command limiter still
applies after it. The loop applies the table on the task only (not on the approach), only
while the plan's task time is known (a re-planned resume after a hold drops it for the rest
of the run) and never on a tick whose model output was rejected (the PD fallback runs
without it). Format (schema 1, SI units, JSON)::

    {"schema": 1, "machine": "excavator-39t", "machine_digest": "<hex>",
     "controller_digest": "<hex>", "task": {...}, "period": 0.05, "limit": 0.3,
     "joints": {"boom": [...], "arm": [...]},       # valve command at s = 0, period, ...
     "passes": 3, "history": [{...}, ...]}          # what each update saw (free form)

Reading and writing a file is all the I/O here: no clock.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from revnm.config import ConfigError, Section
from revnm.machine import MachineDescription

__all__ = [
    "LEARNED_SCHEMA",
    "MAX_LIMIT",
    "LearnedFeedforward",
    "canonical",
    "config_digest",
    "load_learned",
    "parse_learned",
    "save_learned",
]

LEARNED_SCHEMA = 1
MAX_LIMIT = 0.5
"""The largest ``limit`` a file may carry (normalised command): half the valve's range."""

FloatArray = np.ndarray


def canonical(value: Any) -> Any:
    """``value`` (parsed YAML or JSON) with numbers as floats and sequences as lists, so that
    a task written ``duration: 10`` in one file and ``10.0`` in another compares equal."""
    if isinstance(value, Mapping):
        return {str(k): canonical(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [canonical(v) for v in value]
    if isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    return value


def config_digest(section: Any) -> str:
    """sha256 of a config section's canonical JSON (keys sorted)."""
    text = json.dumps(canonical(section), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True, eq=False)
class LearnedFeedforward:
    """A learned feedforward table; see the module docstring.

    values: (N, n) valve command (normalised, + extends the cylinder) at task time
        ``i * period`` s, joints in the machine's order; period: s; limit: the bound on
        |value| the file promises (and :func:`parse_learned` checks).
    """

    machine: str
    machine_digest: str
    controller_digest: str
    task: Mapping[str, Any]
    joints: tuple[str, ...]
    period: float
    limit: float
    values: FloatArray
    passes: int = 0
    history: tuple[Mapping[str, Any], ...] = ()
    source: str = "<learned>"  #: the file read
    _columns: list[list[float]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        values = np.array(self.values, dtype=float)
        values.setflags(write=False)
        object.__setattr__(self, "values", values)
        # the columns as Python floats: what the real-time lookup reads
        object.__setattr__(
            self, "_columns", [values[:, k].tolist() for k in range(values.shape[1])]
        )

    @classmethod
    def empty(
        cls,
        machine: MachineDescription,
        controller: Mapping[str, Any],
        task: Mapping[str, Any],
        duration: float,
        *,
        limit: float = 0.3,
        period: float | None = None,
    ) -> LearnedFeedforward:
        """No correction yet, over ``duration`` s of task (pass 0 of a learning run)."""
        period = machine.sampling_period if period is None else period
        rows = math.ceil(duration / period - 1e-9) + 1
        return cls(
            machine.name,
            machine.digest,
            config_digest(controller),
            canonical(task),
            tuple(machine.joint_names),
            period,
            limit,
            np.zeros((rows, len(machine.joint_names))),
        )

    @property
    def duration(self) -> float:
        """The task time the table spans, s."""
        return (len(self.values) - 1) * self.period

    @property
    def times(self) -> FloatArray:
        """The table's task times, s."""
        return np.arange(len(self.values)) * self.period

    def at(self, s: float) -> list[float]:
        """The command per joint at task time ``s`` (s): linear between the table's rows, the
        last row beyond its end, nothing (zeros) before the task. Real-time path."""
        columns = self._columns
        if not s >= 0.0:  # before the task (NaN included)
            return [0.0] * len(columns)
        x = s / self.period
        i = int(x)
        if i >= len(columns[0]) - 1:
            return [c[-1] for c in columns]
        w = x - i
        return [c[i] + w * (c[i + 1] - c[i]) for c in columns]

    def check_machine(self, machine: MachineDescription) -> None:
        """Raise ConfigError unless this table was learned on ``machine`` (name, description
        digest and joints)."""
        machine.check_made_for(
            self.source, self.machine, self.machine_digest, "learned on",
            "learn it again on this description from pass 0",
        )  # fmt: skip
        if self.joints != tuple(machine.joint_names):
            raise ConfigError(
                self.source, "joints",
                f"must list the machine's joints {list(machine.joint_names)}, got "
                f"{list(self.joints)}",
            )  # fmt: skip

    def check_config(self, controller: Mapping[str, Any], task: Any) -> None:
        """Raise ConfigError unless this table was learned with this ``controller`` section
        and on this ``task`` section (the daemon's ``control.controller``, ``control.task``)."""
        if canonical(task) != canonical(self.task):
            raise ConfigError(
                self.source, "task",
                f"learned on another task ({json.dumps(canonical(self.task))}); this "
                f"configuration's is {json.dumps(canonical(task))}: learn it again from pass 0",
            )  # fmt: skip
        digest = config_digest(controller)
        if digest != self.controller_digest:
            raise ConfigError(
                self.source, "controller_digest",
                f"learned with another controller section (digest {self.controller_digest[:12]}"
                f"..., this configuration's is {digest[:12]}...): the table answers one "
                "controller's errors; learn it again from pass 0",
            )  # fmt: skip

    def with_values(
        self, values: FloatArray, history: Mapping[str, Any] | None = None
    ) -> LearnedFeedforward:
        """The next pass's table: ``values`` (clipped to ``limit``), passes + 1, ``history``
        appended."""
        values = np.clip(np.asarray(values, float), -self.limit, self.limit)
        if values.shape != self.values.shape:
            raise ValueError(f"values must have shape {self.values.shape}, got {values.shape}")
        extra = (dict(history),) if history is not None else ()
        return replace(self, values=values, passes=self.passes + 1, history=(*self.history, *extra))

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": LEARNED_SCHEMA,
            "machine": self.machine,
            "machine_digest": self.machine_digest,
            "controller_digest": self.controller_digest,
            "task": canonical(self.task),
            "period": self.period,
            "limit": self.limit,
            "joints": {j: self.values[:, k].tolist() for k, j in enumerate(self.joints)},
            "passes": self.passes,
            "history": [dict(h) for h in self.history],
        }


def parse_learned(
    data: Any,
    source: str | Path,
    machine: MachineDescription,
    controller: Mapping[str, Any] | None = None,
    task: Mapping[str, Any] | None = None,
) -> LearnedFeedforward:
    """Check ``data`` (a parsed JSON mapping) against the schema and ``machine`` and, when
    either is given, the configuration's ``controller`` and ``task`` sections
    (:meth:`LearnedFeedforward.check_config`)."""
    root = Section(data, source)
    schema = root.integer("schema")
    if schema != LEARNED_SCHEMA:
        raise root.error("schema", f"this software reads schema {LEARNED_SCHEMA}, got {schema}")
    head = {
        "machine": root.string("machine"),
        "machine_digest": root.string("machine_digest"),
        "controller_digest": root.string("controller_digest"),
    }
    task_raw = root.raw("task")
    if not isinstance(task_raw, Mapping):
        raise root.error("task", f"must be a mapping (the control.task section), got {task_raw!r}")
    period = root.number("period", gt=0.0)
    limit = root.number("limit", gt=0.0, le=MAX_LIMIT)
    joints_sec = root.section("joints")
    names = tuple(joints_sec.names())
    columns = [_column(joints_sec, name, limit) for name in names]
    joints_sec.done()
    if not columns or len({len(c) for c in columns}) != 1:
        raise root.error("joints", "must give every joint a list of the same length")
    passes = root.integer("passes", 0, ge=0)
    history = root.raw("history", [])
    if not isinstance(history, list) or not all(isinstance(h, Mapping) for h in history):
        raise root.error("history", "must be a list of mappings")
    root.done()
    table = LearnedFeedforward(
        **head,
        task=canonical(task_raw),
        joints=names,
        period=period,
        limit=limit,
        values=np.stack(columns, axis=1),
        passes=passes,
        history=tuple(history),
        source=str(source),
    )
    table.check_machine(machine)
    if controller is not None or task is not None:
        table.check_config(controller or {}, task)
    return table


def _column(sec: Section, name: str, limit: float) -> list[float]:
    values = sec.raw(name)
    if not isinstance(values, list) or len(values) < 2:
        raise sec.error(name, "must be a list of at least two numbers")
    inner = Section({str(i): v for i, v in enumerate(values)}, sec.file, sec.key(name))
    out = [inner.number(str(i), ge=-limit, le=limit) for i in range(len(values))]
    inner.done()
    return out


def load_learned(
    path: str | Path,
    machine: MachineDescription,
    controller: Mapping[str, Any] | None = None,
    task: Mapping[str, Any] | None = None,
) -> LearnedFeedforward:
    """Read and check a learned-feedforward file (:func:`parse_learned`).

    Raises :class:`ConfigError` naming the file, the key and the reason.
    """
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(path, "", f"cannot read: {exc.strerror or exc}") from None
    try:
        data = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(path, "", f"not valid JSON: {exc}") from None
    return parse_learned(data, path, machine, controller, task)


def save_learned(table: LearnedFeedforward, path: str | Path) -> Path:
    """Write ``table`` to ``path`` (folders created, atomically); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(table.to_dict(), indent=1) + "\n", encoding="utf-8")
    tmp.replace(path)  # atomic: a daemon reading it never sees half a file
    return path
