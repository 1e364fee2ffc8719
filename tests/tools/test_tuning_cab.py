"""tools/tune_gains.py against a cab somebody else runs (``--cab``): a lockstep revnm-hil the
test starts on loopback; a budget in machine minutes (the telemetry's time), and a clean stop
when the operator releases enable (the HIL's control socket clears status bit 1)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import yaml

from revnm.machine import load_machine
from revnm_hil.harness import HilProcess
from revnm_tools import tuning
from revnm_tools.closed_loop import SHIPPED, _free_udp_port


@contextlib.asynccontextmanager
async def running_cab() -> AsyncIterator[tuple[HilProcess, list[str]]]:
    """A lockstep revnm-hil on loopback (ephemeral ports) with operator enable held, and the
    ``--cab`` / ``--listen`` options that reach it."""
    listen = _free_udp_port()
    hil = HilProcess(
        "--bind", "127.0.0.1:0", "--controller", f"127.0.0.1:{listen}", "--control",
        "127.0.0.1:0", "--pacing", "lockstep", "--operator-enable",
        "--stats-interval", "0",
    )  # fmt: skip
    await hil.start()
    try:
        yield hil, ["--cab", f"127.0.0.1:{hil.port}", "--listen", f"127.0.0.1:{listen}"]
    finally:
        await hil.stop()


def busy_machine_config(folder: Path) -> Path:
    """The shipped daemon config with a tick budget of the whole period, a lenient overrun
    count and a single slow tick allowed up to the link watchdog's 0.25 s (``tick_stall``):
    this test checks the tool, and a shared CI computer's scheduler must not latch a
    tick-overrun fault in the middle of it (a real cab keeps the shipped limits)."""
    data = yaml.safe_load(SHIPPED.read_text())
    data.update(tick_budget=0.05, tick_stall=0.25, overrun_limit=20, overrun_window=20)
    path = folder / "base.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


async def tune_gains(*argv: str) -> tuple[int, str]:
    """tools/tune_gains.py as a process (exit code, its output)."""
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "revnm_tools.tuning", *argv,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
    )  # fmt: skip
    output, _ = await proc.communicate()
    return proc.returncode, output.decode(errors="replace")


def test_a_machine_time_budget_stops_before_an_evaluation_it_cannot_pay() -> None:
    log = [{"machine_s": 50.0}]
    stop = tuning.MachineBudget(2.0)  # 120 s
    assert not stop([]) and not stop(log)  # 50 + 50 <= 120
    assert stop([*log, {"machine_s": 50.0}])  # 100 + 50 > 120


def test_tpe_search_spends_the_budget_and_finds_the_bowl() -> None:
    target = np.array([0.3, 0.7])

    def bowl(points):
        return [{"score": float(np.sum((x - target) ** 2))} for x in points]

    log = tuning.search_tpe(bowl, 2, 40, seed=0, base=np.array([0.5, 0.5]))
    assert len(log) == 40 and log[0]["phase"] == "base" and log[0]["x"] == [0.5, 0.5]
    assert min(e["score"] for e in log) < 0.01
    fails = tuning.search_tpe(lambda pts: [{"score": float("inf")} for _ in pts], 2, 12, 0, None)
    assert len(fails) == 12  # a failed run is told to TPE as FAILED_SCORE, the search goes on


async def test_tuning_against_a_cab_stops_on_its_machine_minutes(tmp_path: Path) -> None:
    out = tmp_path / "tuned"
    async with running_cab() as (_, cab):
        argv = ["pd", *cab, "--budget-minutes", "1.5", "--out-dir", str(out),
                "--base-config", str(busy_machine_config(tmp_path)),
                "--work", str(tmp_path / "work")]  # fmt: skip
        code, output = await tune_gains(*argv)
    assert code == 0, output
    tuned = yaml.safe_load((out / "pd.yaml").read_text())
    t = tuned["tuning"]
    machine = load_machine()
    assert t["machine"] == machine.name and t["machine_digest"] == machine.digest
    assert t["stopped"] == "budget" and t["budget_minutes"] == 1.5 and t["cab"] == cab[1]
    # an evaluation (the tuning set) is over a machine minute: a second would not fit in 1.5
    record = json.loads((out / "pd.json").read_text())
    spent = [e["machine_s"] for e in record["evaluations"]]
    assert t["evaluations"] == len(spent) >= 1 and all(s > 20.0 for s in spent), spent
    # the rule: an evaluation starts only while spent + mean cost so far fits in 90 s
    for k in range(1, len(spent)):
        assert sum(spent[:k]) + np.mean(spent[:k]) <= 90.0, spent
    assert sum(spent) + np.mean(spent) > 90.0, spent  # and the next one did not fit
    assert tuned["controller"]["kind"] == "pd" and t["objective_m"] < 1.0
    assert record["paths"]["simulation_circle"]["kind"] == "circle"


async def test_tuning_stops_cleanly_when_the_operator_releases(tmp_path: Path) -> None:
    out, work = tmp_path / "tuned", tmp_path / "work"
    async with running_cab() as (hil, cab):
        argv = ["pd", *cab, "--budget", "6", "--out-dir", str(out), "--work", str(work),
                "--base-config", str(busy_machine_config(tmp_path)),
                "--arm-timeout", "5"]  # fmt: skip
        tuner = asyncio.create_task(tune_gains(*argv))
        telemetry = work / "pd" / "002-simulation_circle" / "telemetry-0.csv"

        def driving() -> bool:  # the second evaluation's daemon is running its task
            return telemetry.exists() and ",running," in telemetry.read_text()

        async with asyncio.timeout(240):
            while not driving() and not tuner.done():
                await asyncio.sleep(0.05)
        # the operator lets go of enable mid-run: the daemon goes to armed_holding
        reply = await hil.control({"cmd": "set", "operator_enable": False})
        assert reply["ok"] and not reply["operator_enable"]
        async with asyncio.timeout(120):
            code, output = await tuner
    assert code == 0, output
    assert "stopped by the operator" in output and "Traceback" not in output, output
    tuned = yaml.safe_load((out / "pd.yaml").read_text())
    assert tuned["tuning"]["stopped"].startswith("operator: armed_holding"), tuned["tuning"]
    assert tuned["tuning"]["evaluations"] == 1  # what it had: the first evaluation's
    daemon_log = (telemetry.parent / "daemon-0.log").read_text()
    assert '"previous": "running", "state": "armed_holding"' in daemon_log
    assert '"stopped"' in daemon_log  # the released run's daemon was stopped, its log saved
