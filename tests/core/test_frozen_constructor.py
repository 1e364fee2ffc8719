"""revnm._frozen.constructor (issue 13: the tick's objects built through their slots): the
same object as the class's constructor, and refused for classes it cannot build that way."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from revnm._frozen import constructor
from revnm.control.controllers import ControlOutput
from revnm.control.estimation import Measurement, make_measurement
from revnm.control.limits import LimitedCommand
from revnm.control.loop import TickResult
from revnm.control.start_logic import StartPhase, StartStatus
from revnm.control.supervisor import State
from revnm.control.trajectory import Reference
from revnm.protocol.messages import Mode


def _values(cls: type) -> list[object]:
    rng = np.random.default_rng(len(cls.__name__))
    return [rng.normal(size=2) for f in dataclasses.fields(cls) if f.init]


@pytest.mark.parametrize(
    "cls", [Measurement, LimitedCommand, StartStatus, ControlOutput, TickResult, Reference]
)
def test_it_builds_what_the_class_builds(cls: type) -> None:
    values = _values(cls)
    made, expected = constructor(cls)(*values), cls(*values)
    assert type(made) is cls
    for f in dataclasses.fields(cls):
        assert getattr(made, f.name) is getattr(expected, f.name)  # the same objects
    with pytest.raises(dataclasses.FrozenInstanceError):
        made.__setattr__(dataclasses.fields(cls)[0].name, 1.0)  # still frozen
    with pytest.raises(TypeError):
        constructor(cls)(*values[:-1])  # every field given


def test_the_ticks_objects_compare_equal_to_the_constructors() -> None:
    status = StartStatus(StartPhase.FOLLOWING, 0.5, 1.0, False, np.zeros(2, bool))
    fields = [getattr(status, f.name) for f in dataclasses.fields(status)]
    made_status = constructor(StartStatus)(*fields)
    made_fields = [getattr(made_status, f.name) for f in dataclasses.fields(status)]
    assert made_fields == [*fields[:4], status.waiting, False]
    assert repr(made_status) == repr(status)
    m = Measurement(1.0, np.zeros(2), np.ones(2), np.zeros(2), np.zeros(2))
    made = make_measurement(1.0, m.q, m.qd, m.qdd, m.u_applied, None, None, None)
    assert dataclasses.fields(made) == dataclasses.fields(m)
    assert all(getattr(made, f.name) is getattr(m, f.name) for f in dataclasses.fields(m))
    ref = constructor(Reference)(*(np.zeros(2) for _ in range(6)))
    assert ref.as_floats is None  # an init=False field at its default
    tick = constructor(TickResult)(Mode.HOLD, None, State.START, (), m, (), 0.0, 0.0, *[None] * 4)
    assert tick.record(("boom", "arm"))["mode"] == "hold"


def test_classes_it_cannot_build_the_same_way_are_refused() -> None:
    @dataclasses.dataclass(frozen=True, slots=True)
    class Checked:
        x: float

        def __post_init__(self) -> None:
            if self.x < 0:
                raise ValueError

    @dataclasses.dataclass(slots=True)
    class Thawed:
        x: float

    @dataclasses.dataclass(frozen=True)
    class NoSlots:
        x: float

    @dataclasses.dataclass(frozen=True, slots=True)
    class Factory:
        x: float
        y: list = dataclasses.field(init=False, default_factory=list)

    for cls in (Checked, Thawed, NoSlots, Factory):
        with pytest.raises(TypeError):
            constructor(cls)
