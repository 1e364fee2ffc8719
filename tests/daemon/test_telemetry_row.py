"""The daemon's telemetry row: every column holds what the tick's record holds (the row is
built by position in the writer thread, without the record dict: issue 13), and a value the
column list did not foresee is counted, not written and not silently lost."""

from __future__ import annotations

import asyncio
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from revnm.control import Ready
from revnm.protocol import CabLink, StatusBits
from revnm.protocol.events import StateAccepted
from revnm_daemon.config import EXAMPLE_CONFIG, OPTIONS, build_config, resolve
from revnm_daemon.service import DaemonService

TUNED = EXAMPLE_CONFIG.parent / "tuned"


class _Transport:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def sendto(self, data: bytes, addr: object) -> None:
        self.sent.append(data)


class _Telemetry:
    """Keeps what the tick hands over (the writer thread's items)."""

    def __init__(self) -> None:
        self.items: list[object] = []

    def submit(self, item: object) -> None:
        self.items.append(item)


def _items(tmp: Path, controller: str, ticks: int) -> tuple[DaemonService, list]:
    """A daemon service fed ``ticks`` states that close the loop on its reference (hold
    while arming, then drive); the tick results it handed to telemetry."""
    config = yaml.safe_load(EXAMPLE_CONFIG.read_text())
    config["control"]["controller"] = yaml.safe_load((TUNED / f"{controller}.yaml").read_text())[
        "controller"
    ]
    config["watchdog"] = 1e6
    path = tmp / "c.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    svc = DaemonService(resolve(build_config({o.name: None for o in OPTIONS}, {}, str(path))))
    svc._loop = asyncio.new_event_loop()
    svc.transport = _Transport()
    svc._columns = svc._telemetry_columns()
    svc.telemetry = telemetry = _Telemetry()
    svc.control.handle(Ready())
    joints = svc.joints
    cab = CabLink(joints, 11, watchdog=1e9)
    rng = np.random.default_rng(3)
    q = np.array([0.1, -1.7])
    try:
        for k in range(ticks):
            t = k * 0.05
            plan = svc.control.plan
            target = plan.sample(svc.control.clock.tau).q if plan is not None else q
            q = q + 0.35 * (target - q) + rng.normal(0.0, 3e-4, q.size)
            u = cab.valve_command
            datagram = cab.state_datagram(
                t=t,
                q={j: float(q[i]) for i, j in enumerate(joints)},
                p={j: (8e6 + rng.normal(0, 1e5), 6e6) for j in joints[:1]},  # one joint only
                pump=(2.5e7, 0.5),
                u=dict(u),
                status=int(StatusBits.OPERATOR_ENABLE),
                now=t,
            )
            svc.datagram_received(datagram, ("127.0.0.1", 1))
            cab.receive_datagram(svc.transport.sent[-1], t + 0.001)
    finally:
        svc._loop.close()
    return svc, telemetry.items


def _from_record(svc: DaemonService, item: tuple) -> list[object]:
    """The row as the record dict gives it (the definition the row must keep)."""
    tick, accepted, now, tick_us = item
    state = accepted.state
    rec = tick.record(svc.joints)
    rec.update(t_recv=now, epoch=state.epoch, seq=state.seq, status=int(state.status))
    rec.update(armed=int(accepted.armed), tick_us=round(tick_us, 1))
    if state.pump is not None:
        rec["pump_p"], rec["pump_disp"] = state.pump.p, state.pump.disp
    for j, pressures in (state.p or {}).items():
        rec[f"p_cap.{j}"], rec[f"p_rod.{j}"] = pressures.cap, pressures.rod
    return [rec.get(c) for c in svc._columns]


@pytest.mark.parametrize("controller", ["pd_compensated", "hybrid_damped", "hybrid_contour"])
def test_every_column_of_the_row_holds_what_the_record_holds(
    tmp_path: Path, controller: str
) -> None:
    svc, items = _items(tmp_path, controller, 60)
    modes = {str(item[0].mode) for item in items}
    assert modes == {"hold", "drive"}, modes  # arming ticks (no controller) and driving ones
    for item in items:
        row = svc._telemetry_row(item)
        expected = _from_record(svc, item)
        assert len(row) == len(svc._columns)
        # repr: the same type and the same bits in every cell (NaN included)
        assert list(map(repr, row)) == list(map(repr, expected))
    assert svc.counters["telemetry_unknown_columns"] == 0
    assert isinstance(items[0][1], StateAccepted)


def test_a_component_the_columns_did_not_foresee_is_counted(tmp_path: Path) -> None:
    svc, items = _items(tmp_path, "pd_compensated", 30)
    tick = items[-1][0]
    assert str(tick.mode) == "drive"
    parts = {**tick.output.components, "surprise": np.ones(len(svc.joints))}
    odd = dataclasses.replace(tick, output=dataclasses.replace(tick.output, components=parts))
    row = svc._telemetry_row((odd, *items[-1][1:]))
    assert svc.counters["telemetry_unknown_columns"] == 1
    assert row == svc._telemetry_row(items[-1])  # the known columns as before
