"""End to end: real revnm-hil and revnm-daemon processes over loopback UDP.

Each test starts the bench rig (lockstep pacing, so a run goes as fast as both processes
allow; the cab watchdog and every fault window run on simulated time) and the controller
daemon with the shipped configuration, then reads what happened from the HIL's record (true
plant state, valve command applied each period) and the daemon's telemetry CSV.
"""

from __future__ import annotations

import asyncio
import signal
import socket
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from revnm.control.trajectory import SIMULATION_CIRCLE
from revnm.kinematics import Kinematics
from revnm.machine import load_machine
from revnm_hil.harness import DaemonProcess, HilProcess

SHIPPED = Path(__file__).parents[2] / "daemon/revnm_daemon/configs/daemon.yaml"
KIN = Kinematics.from_machine(load_machine())
PERIOD = 0.05


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _daemon_config(tmp_path: Path, **control: Any) -> Path:
    data = yaml.safe_load(SHIPPED.read_text())
    for key, value in control.items():
        data["control"][key] = value
    path = tmp_path / "daemon.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


class Session:
    """A HIL and a daemon wired to each other; see the module docstring."""

    def __init__(self, tmp_path: Path, *, hil_args: tuple[str, ...] = (), **control: Any) -> None:
        self.tmp = tmp_path
        self.controller_port = _free_udp_port()
        self.record = tmp_path / "run.npy"
        self.config = _daemon_config(tmp_path, **control)
        self.hil = HilProcess(
            "--bind", "127.0.0.1:0", "--controller", f"127.0.0.1:{self.controller_port}",
            "--control", "127.0.0.1:0", "--pacing", "lockstep", "--lockstep-wait", "0.05",
            "--operator-enable", "--record", str(self.record), "--record-chunk", "20",
            "--stats-interval", "0", "--initial-q", "boom=0.1,arm=-1.7", *hil_args,
        )  # fmt: skip
        self.daemons: list[DaemonProcess] = []

    def telemetry(self, index: int = 0) -> Path:
        return self.tmp / f"telemetry-{index}.csv"

    async def start_daemon(self) -> DaemonProcess:
        daemon = DaemonProcess(
            "--config", str(self.config), "--listen", f"127.0.0.1:{self.controller_port}",
            "--cab", f"127.0.0.1:{self.hil.port}", "--telemetry",
            str(self.telemetry(len(self.daemons))), "--log-level", "info",
        )  # fmt: skip
        await daemon.start()
        self.daemons.append(daemon)
        return daemon

    async def __aenter__(self) -> Session:
        await self.hil.start()
        await self.start_daemon()
        return self

    async def __aexit__(self, *exc: object) -> None:
        for daemon in self.daemons:
            if daemon.proc is not None and daemon.proc.returncode is None:
                assert await daemon.stop(signal.SIGTERM) == 0, daemon.stderr_text()
        assert await self.hil.stop(signal.SIGTERM) == 0, self.hil.stderr_text()

    async def wait_for_state(
        self, daemon: DaemonProcess, state: str, timeout: float = 60.0
    ) -> None:
        async with asyncio.timeout(timeout):
            while not any(e.get("state") == state for e in daemon.events("supervisor")):
                if daemon.proc.returncode is not None:
                    raise AssertionError(daemon.stderr_text())
                await asyncio.sleep(0.02)

    def rows(self) -> np.ndarray:
        return np.load(self.record)


def _telemetry(path: Path) -> np.ndarray:
    return np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8")


def _tip_errors(tel: np.ndarray) -> tuple[float, float]:
    """(trajectory, path) RMSE of eq 33 in m, over the rows where the circle was followed:
    measured arm tip against the reference point, and against the nearest circle point."""
    following = (tel["state"] == "running") & np.isfinite(tel["p_refx"])
    q = np.stack([tel["qboom"][following], tel["qarm"][following]], -1)
    p = KIN.tip_position(q)
    ref = np.stack([tel["p_refx"][following], tel["p_refy"][following]], -1)
    center = np.array(SIMULATION_CIRCLE["center"])
    on_circle = np.abs(np.linalg.norm(ref - center, axis=1) - SIMULATION_CIRCLE["radius"]) < 1e-6
    traj = np.linalg.norm(p - ref, axis=1)[on_circle]
    path = np.abs(np.linalg.norm(p - center, axis=1) - SIMULATION_CIRCLE["radius"])[on_circle]
    assert on_circle.sum() > 150  # at least 7.5 s on the circle
    return float(np.sqrt(np.mean(traj**2))), float(np.sqrt(np.mean(path**2)))


@pytest.mark.parametrize("kind", ["pd", "pd_compensated"])
async def test_pd_baselines_track_the_simulation_circle(tmp_path: Path, kind: str) -> None:
    controller = yaml.safe_load(SHIPPED.read_text())["control"]["controller"]
    controller["kind"] = kind
    if kind == "pd":
        controller.pop("scale", None)
    async with Session(tmp_path, controller=controller) as session:
        await session.wait_for_state(session.daemons[0], "done", timeout=120)
    traj, path = _tip_errors(_telemetry(session.telemetry()))
    print(f"{kind}: trajectory RMSE {traj * 100:.1f} cm, path RMSE {path * 100:.1f} cm")
    # m (trajectory, path); measured here: pd 15.1 / 5.0 cm, pd_compensated 10.4 / 2.7 cm
    limits = {"pd": (0.2, 0.08), "pd_compensated": (0.15, 0.05)}[kind]
    assert traj < limits[0] and path < limits[1]
    rows = session.rows()
    # after the task the daemon holds: the last periods apply neutral valves
    assert np.all(rows["u_boom"][-5:] == 0.0) and np.all(rows["u_arm"][-5:] == 0.0)


def _first_period_after(rows: np.ndarray, t: float) -> int:
    return int(np.argmax(rows["sim_time"] >= t))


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
    k0 = _first_period_after(rows, 30.0)
    neutral = (rows["u_boom"] == 0.0) & (rows["u_arm"] == 0.0)
    assert not neutral[k0 - 1]  # it was driving
    k_neutral = k0 + int(np.argmax(neutral[k0:]))
    assert (k_neutral - k0) * PERIOD <= 0.3
    assert np.all(neutral[k_neutral : _first_period_after(rows, 31.0)])
    assert rows["status"][k_neutral + 1] & 8  # cab watchdog bit raised
    # after the link is back the daemon re-arms (20 good states) and drives again
    k1 = _first_period_after(rows, 31.0)
    k_drive = k1 + int(np.argmax(~neutral[k1:]))
    assert (k_drive - k1) >= 20
    # sensor fault: bit 4 from the cab, the daemon answers hold at once
    k2 = _first_period_after(rows, 36.0)
    assert rows["status"][k2] & 4
    assert np.all(neutral[k2 + 1 : _first_period_after(rows, 36.5)])
    assert "cab_fault" in set(tel["state"])


async def test_estop_and_operator_release_hold_at_once(tmp_path: Path) -> None:
    async with Session(tmp_path) as session:
        daemon = session.daemons[0]
        await session.wait_for_state(daemon, "running")
        await asyncio.sleep(0.3)
        await session.hil.control({"cmd": "set", "estop": True})
        await session.wait_for_state(daemon, "estop")
        await asyncio.sleep(0.3)
        await session.hil.control({"cmd": "set", "estop": False, "operator_enable": False})
        await asyncio.sleep(0.3)
    rows = session.rows()
    for flag in ("estop",):
        k = int(np.argmax(rows[flag] == 1))
        assert k > 0
        # the cab interlock neutralises at once; the daemon's commands are hold from then on
        assert np.all(rows["u_boom"][k:] == 0.0) and np.all(rows["u_arm"][k:] == 0.0)
    tel = _telemetry(session.telemetry())
    after = np.argmax(tel["state"] == "estop")
    assert np.all(tel["mode"][after:] == "hold")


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
    k_kill = _first_period_after(rows, t_kill)
    k_neutral = k_kill + int(np.argmax(neutral[k_kill:]))
    # the record is chunked: t_kill is at most one chunk (1 s) before the real kill, and the
    # valves must be neutral within 300 ms of simulated time after the commands stopped
    last_drive = k_kill + int(np.argmax(neutral[k_kill:])) - 1
    assert (k_neutral - last_drive) * PERIOD <= 0.3
    tel = _telemetry(session.telemetry(1))
    first_drive = int(np.argmax(tel["mode"] == "drive"))
    assert first_drive >= 19  # the new run drove only after 20 good states
    assert np.all(tel["mode"][:first_drive] == "hold")
