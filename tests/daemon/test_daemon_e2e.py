"""End to end: real revnm-hil and revnm-daemon processes over loopback UDP.

Each test starts the bench rig (lockstep pacing, so a run goes as fast as both processes
allow; the cab watchdog and every fault window run on simulated time) and the controller
daemon with the shipped configuration, then reads what happened from the HIL's record (true
plant state, valve command applied each period) and the daemon's telemetry CSV.
"""

from __future__ import annotations

import asyncio
import signal
from pathlib import Path

import numpy as np
import pytest
import yaml

from revnm_tools.campaign import first_period_after
from revnm_tools.closed_loop import SHIPPED
from revnm_tools.closed_loop import ClosedLoopSession as _Session
from revnm_tools.closed_loop import read_telemetry as _telemetry
from revnm_tools.closed_loop import tip_errors as _tip_errors

PERIOD = 0.05


class Session(_Session):
    """The closed loop, every process required to end cleanly."""

    async def __aexit__(self, *exc: object) -> None:
        await super().__aexit__(*exc)
        assert self.exit_codes and all(code == 0 for code in self.exit_codes), self.exit_codes


@pytest.mark.parametrize("kind", ["pd", "pd_compensated"])
async def test_pd_baselines_track_the_simulation_circle(tmp_path: Path, kind: str) -> None:
    controller = yaml.safe_load(SHIPPED.read_text())["control"]["controller"]
    controller["kind"] = kind
    if kind == "pd":
        controller.pop("scale", None)
    async with Session(tmp_path, controller=controller) as session:
        await session.wait_for_state(session.daemons[0], "done", timeout=120)
        await asyncio.sleep(0.3)  # a few hundred lockstep periods of holding
    tel = _telemetry(session.telemetry())
    traj, path = _tip_errors(tel)
    # the telemetry carries all that crossed the wire (the training pipeline reads it)
    for column in ("p_capboom", "p_rodboom", "p_caparm", "p_rodarm", "pump_p", "pump_disp"):
        assert np.all(np.isfinite(tel[column])), column
    assert np.all(tel["p_capboom"] > 1e5) and set(tel["status"]) >= {1}
    print(f"{kind}: trajectory RMSE {traj * 100:.1f} cm, path RMSE {path * 100:.1f} cm")
    # m (trajectory, path); measured here: pd 15.1 / 5.0 cm, pd_compensated 10.4 / 2.7 cm
    limits = {"pd": (0.2, 0.08), "pd_compensated": (0.15, 0.05)}[kind]
    assert traj < limits[0] and path < limits[1]
    rows = session.rows()
    # after the task the daemon holds: the last periods apply neutral valves
    assert np.all(rows["u_boom"][-5:] == 0.0) and np.all(rows["u_arm"][-5:] == 0.0)


async def test_link_loss_and_sensor_fault_end_in_neutral_and_rearm(tmp_path: Path) -> None:
    """Commands lost for 1 s, then a NaN boom angle for 0.5 s, while the circle runs."""
    scenario = tmp_path / "faults.yaml"
    scenario.write_text(
        yaml.safe_dump(
            {
                "faults": [
                    {"target": "link.command", "type": "off", "start": 30.0, "end": 31.0},
                    {"target": "sensor.q.boom", "type": "nan", "start": 36.0, "end": 36.5},
                ]
            }
        )
    )
    task = {"kind": "circle", "preset": "simulation", "laps": 4}
    async with Session(tmp_path, hil_args=("--scenario", str(scenario)), task=task) as session:
        await session.wait_for_state(session.daemons[0], "running")
        async with asyncio.timeout(120):
            while (rows := session.rows()).size == 0 or rows["sim_time"][-1] < 42.0:
                await asyncio.sleep(0.1)
    rows = session.rows()
    tel = _telemetry(session.telemetry())
    # link loss: the cab watchdog (250 ms) brings the valves to neutral within 300 ms
    k0 = first_period_after(rows, 30.0)
    neutral = (rows["u_boom"] == 0.0) & (rows["u_arm"] == 0.0)
    assert not neutral[k0 - 1]  # it was driving
    k_neutral = k0 + int(np.argmax(neutral[k0:]))
    assert (k_neutral - k0) * PERIOD <= 0.3
    assert np.all(neutral[k_neutral : first_period_after(rows, 31.0)])
    assert rows["status"][k_neutral + 1] & 8  # cab watchdog bit raised
    # after the link is back the daemon re-arms (20 good states) and drives again
    k1 = first_period_after(rows, 31.0)
    k_drive = k1 + int(np.argmax(~neutral[k1:]))
    assert (k_drive - k1) >= 20
    # sensor fault: bit 4 from the cab, the daemon answers hold at once
    k2 = first_period_after(rows, 36.0)
    assert rows["status"][k2] & 4
    assert np.all(neutral[k2 + 1 : first_period_after(rows, 36.5)])
    assert "cab_fault" in set(tel["state"])


async def test_operator_release_and_estop_hold_at_once(tmp_path: Path) -> None:
    """Release the operator enable while driving, enable again (the daemon re-arms after 20
    good states), then the e-stop: each time the valves go neutral in the same period and the
    daemon answers hold."""
    task = {"kind": "circle", "preset": "simulation", "laps": 20}  # still running at the e-stop
    async with Session(tmp_path, task=task) as session:
        daemon = session.daemons[0]
        await session.wait_for_state(daemon, "running")
        await asyncio.sleep(0.3)
        await session.hil.control({"cmd": "set", "operator_enable": False})
        await session.wait_for_state(daemon, "armed_holding")
        await asyncio.sleep(0.2)
        await session.hil.control({"cmd": "set", "operator_enable": True})
        async with asyncio.timeout(30):
            while sum(e.get("state") == "running" for e in daemon.events("supervisor")) < 2:
                await asyncio.sleep(0.02)
        await asyncio.sleep(0.3)
        await session.hil.control({"cmd": "set", "estop": True})
        await session.wait_for_state(daemon, "estop")
        await asyncio.sleep(0.3)
    rows = session.rows()
    neutral = (rows["u_boom"] == 0.0) & (rows["u_arm"] == 0.0)
    released = np.flatnonzero(rows["operator_enable"] == 0)
    released = released[released > 0]
    k_release = int(released[0])
    assert not neutral[k_release - 1] and np.all(neutral[k_release : int(released[-1]) + 1])
    k_enable = int(released[-1]) + 1
    k_drive = k_enable + int(np.argmax(~neutral[k_enable:]))
    assert k_drive - k_enable >= 20  # re-armed only after 20 good states
    k_estop = int(np.argmax(rows["estop"] == 1))
    assert k_estop > k_drive and not neutral[k_estop - 1] and np.all(neutral[k_estop:])
    tel = _telemetry(session.telemetry())
    after = int(np.argmax(tel["state"] == "estop"))
    assert after > 0 and np.all(tel["mode"][after:] == "hold")


async def test_kill_9_ends_in_neutral_and_the_restart_rearms_after_20_states(
    tmp_path: Path,
) -> None:
    async with Session(tmp_path) as session:
        first = session.daemons[0]
        await session.wait_for_state(first, "running")
        await asyncio.sleep(0.5)
        t_kill = float(session.rows()["sim_time"][-1]) if session.rows().size else 0.0
        first.signal(signal.SIGKILL)
        assert await first.wait() == -signal.SIGKILL
        await asyncio.sleep(1.0)
        second = await session.start_daemon()
        await session.wait_for_state(second, "running")
        await asyncio.sleep(0.5)
    rows = session.rows()
    neutral = (rows["u_boom"] == 0.0) & (rows["u_arm"] == 0.0)
    k_kill = first_period_after(rows, t_kill)
    k_neutral = k_kill + int(np.argmax(neutral[k_kill:]))
    # the record is chunked: t_kill is at most one chunk (1 s) before the real kill, and the
    # valves must be neutral within 300 ms of simulated time after the commands stopped
    last_drive = k_kill + int(np.argmax(neutral[k_kill:])) - 1
    assert (k_neutral - last_drive) * PERIOD <= 0.3
    tel = _telemetry(session.telemetry(1))
    first_drive = int(np.argmax(tel["mode"] == "drive"))
    assert first_drive >= 19  # the new run drove only after 20 good states
    assert np.all(tel["mode"][:first_drive] == "hold")


@pytest.mark.parametrize(("limit", "window"), [(10_000, 10_000), (3, 20)])
async def test_tick_overruns_are_a_fault_only_when_repeated(
    tmp_path: Path, limit: int, window: int
) -> None:
    """A budget of 1 us makes every tick an overrun: counted and logged (at most a line a
    second); a fault only once `limit` of them fall within `window` ticks
    (revnm.control.overrun). A fault while arming restarts the arming count, so a daemon whose
    every tick overruns never drives."""
    session = Session(tmp_path, task={"kind": "circle", "preset": "simulation", "laps": 2})
    config = yaml.safe_load(session.config.read_text())
    config.update(tick_budget=1e-6, overrun_limit=limit, overrun_window=window)
    session.config.write_text(yaml.safe_dump(config, sort_keys=False))
    async with session:
        daemon = session.daemons[0]
        await session.wait_for_state(daemon, "armed_holding")
        await asyncio.sleep(3.0)
    counters = daemon.events("stopped")[-1]["counters"]
    states = [e["state"] for e in daemon.events("supervisor")]
    lines = daemon.events("tick overrun")
    assert counters["tick_overrun"] >= 40 and 1 <= len(lines) <= 5
    assert sum(line["overruns_since_last_line"] for line in lines) <= counters["tick_overrun"]
    rows = session.rows()
    driven = (rows["u_boom"] != 0.0) | (rows["u_arm"] != 0.0)
    if limit > window // 2:
        assert "fault" not in states and "running" in states and driven.any()
        assert "tick_overrun_fault" not in counters
    else:
        assert states[-1] == "armed_holding" and not driven.any(), states
        assert counters["tick_overrun_fault"] >= counters["tick_overrun"] - 2
        # the first line is the first overrun (1 of 3), every later one a fault
        assert not lines[0]["fault"] and all(line["fault"] for line in lines[1:])
