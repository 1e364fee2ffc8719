"""The CI-sized reliability campaign (issue 7): real revnm-hil and revnm-daemon processes.

Each test runs one campaign item of `revnm_tools.reliability` at its `--quick` size and
asserts its checks: the safety bounds of PROTOCOL.md (neutral within 300 ms of simulated
time, re-arming after 20 good states, hold before exit, every bad datagram rejected and
counted), never wall-clock timings, so a loaded machine only makes them slower.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import random
import signal
from pathlib import Path

import pytest
import yaml

from revnm.config import ConfigError
from revnm_hil.faults import MAX_FAULTS, load_scenario
from revnm_hil.harness import HilProcess
from revnm_tools import reliability as rel


def _failed(result: dict) -> list[dict]:
    return [c for c in result["checks"] if not c["passed"]]


def test_link_loss_schedule_is_seeded_and_leaves_room_to_rearm() -> None:
    a, b = rel.link_loss_schedule(50, seed=3), rel.link_loss_schedule(50, seed=3)
    assert a == b and a != rel.link_loss_schedule(50, seed=4)
    for prev, nxt in itertools.pairwise(a):
        assert 0.5 <= prev["end"] - prev["start"] <= 1.5
        assert nxt["start"] - prev["end"] >= 3.0  # > 20 states of re-arming and the ramp
    assert {o["target"] for o in a} == {"link.state", "link.command", "link.both"}


def test_fuzz_mutations_are_seeded_and_bounded() -> None:
    valid = [bytes(range(40)), b"\x80" * 10]
    one = rel.fuzz_datagrams(random.Random(1), 200, valid)
    assert one == rel.fuzz_datagrams(random.Random(1), 200, valid)
    assert all(len(d) <= 1300 + 16 + 40 for d in one) and len(set(one)) > 150


async def test_link_loss_at_random_instants_ends_in_neutral_and_rearms(tmp_path: Path) -> None:
    n = rel.SIZES["link_loss"][1]
    result = await rel.link_loss(tmp_path, n=n, seed=0)
    assert not _failed(result), _failed(result)
    assert result["latency_s"]["n"] == n and result["latency_s"]["max"] <= rel.GOAL_NEUTRAL_S


async def test_kill_9_and_sigterm(tmp_path: Path) -> None:
    result = await rel.kill_restart(tmp_path, repeats=rel.SIZES["kill"][1], seed=0)
    assert not _failed(result), _failed(result)
    assert all(k["exit_code"] == -9 for k in result["kills"])


async def test_authentication_via_the_campaign_report(tmp_path: Path, monkeypatch) -> None:
    # a relative --out, as a user types it (the key file's path once went in twice)
    monkeypatch.chdir(tmp_path)
    report = await rel.run_campaign(Path("campaign"), quick=True, only=["auth"], seed=0)
    result = report["items"]["auth"]
    assert "error" not in result, result.get("error")
    assert not _failed(result), _failed(result)
    out = tmp_path / "campaign"
    saved = json.loads((out / "report.json").read_text())
    assert saved["items"]["auth"]["per_kind_sent"] == result["per_kind_sent"]
    assert "| auth |" in (out / "report.md").read_text() and report["passed"]


async def test_fuzzing_both_receivers(tmp_path: Path) -> None:
    result = await rel.fuzzing(tmp_path, n=rel.SIZES["fuzz"][1], seed=0)
    assert not _failed(result), _failed(result)


async def _hil_alive_with_faults(tmp_path: Path, count: int) -> tuple[bool, int, str]:
    """A lockstep HIL alone with `count` harmless faults active from the start: (alive after
    1 s of wall time, exit code after SIGTERM, log tail)."""
    scenario = tmp_path / f"faults-{count}.yaml"
    fault = {"target": "link.command", "type": "intermittent", "probability": 0.0}
    scenario.write_text(yaml.safe_dump({"faults": [fault] * count}))
    hil = HilProcess(
        "--bind", "127.0.0.1:0", "--controller", "127.0.0.1:9", "--control", "off",
        "--pacing", "lockstep", "--lockstep-wait", "0.01", "--stats-interval", "0",
        "--record", str(tmp_path / f"run-{count}.npy"), "--scenario", str(scenario),
    )  # fmt: skip
    await hil.start()
    await asyncio.sleep(1.0)
    alive = hil.proc is not None and hil.proc.returncode is None
    code = await hil.stop(signal.SIGTERM)
    return alive, code, hil.stderr_text()[-600:]


async def test_hil_runs_scenarios_of_63_and_64_faults(tmp_path: Path) -> None:
    # 64: found by the link-loss campaign: the record's fault_mask was a signed int64, and
    # when fault 63 became active record.append raised OverflowError and the HIL stopped
    # (exit 1). The two HILs run side by side (their own files, ports and records).
    for alive, code, log in await asyncio.gather(
        _hil_alive_with_faults(tmp_path, 63), _hil_alive_with_faults(tmp_path, 64)
    ):
        assert alive and code == 0, log


def test_a_scenario_of_more_faults_than_the_record_holds_is_refused_at_load(
    tmp_path: Path,
) -> None:
    scenario = tmp_path / "many.yaml"
    fault = {"target": "link.command", "type": "intermittent", "probability": 0.0}
    scenario.write_text(yaml.safe_dump({"faults": [fault] * (MAX_FAULTS + 1)}))
    with pytest.raises(ConfigError, match="at most 64"):
        load_scenario(scenario, ("boom", "arm"), 0.05)


def test_degradation_levels_are_valid_scenarios(tmp_path: Path) -> None:
    for level, faults in rel.DEGRADATION_LEVELS.items():
        path = tmp_path / f"{rel._slug(level)}.yaml"
        path.write_text(yaml.safe_dump({"faults": faults}))
        scenario = load_scenario(path, ("boom", "arm"), 0.05)
        assert scenario is not None and all(f["target"] == "link.both" for f in faults)
    assert list(rel.DEGRADATION_LEVELS)[: rel.SIZES["degradation"][1]] == ["loss 0 %", "loss 5 %"]
    assert len({rel._slug(level) for level in rel.DEGRADATION_LEVELS}) == len(
        rel.DEGRADATION_LEVELS
    )


async def test_degradation_hybrid_at_0_and_5_percent_loss(tmp_path: Path) -> None:
    result = await rel.degradation(tmp_path, size=rel.SIZES["degradation"][1], seed=0)
    assert not _failed(result), _failed(result)
    assert set(result["levels"]) == {"loss 0 %", "loss 5 %"}
    assert (tmp_path / "degradation-loss-5.yaml").exists()
    assert result["levels"]["loss 5 %"]["lost"]["state"] > 0


async def test_soak_quick_has_one_telemetry_row_per_accepted_state(tmp_path: Path) -> None:
    # lockstep, and tick overruns counted but not tripping: the wall-clock time of a tick is
    # the other processes' doing on a shared computer; what is checked here is behaviour
    result = await rel.soak(tmp_path, ticks=rel.SIZES["soak"][1], seed=0, overruns_trip=False)
    assert not _failed(result), _failed(result)
    assert result["sim_s"] >= rel.SIZES["soak"][1] * rel.PERIOD
    assert result["rss_kb"]["warm_up"] and result["rss_kb"]["end"]
    assert result["telemetry_rows"] == result["accepted_states"] > 0


def test_an_unknown_controller_is_refused_before_any_item_runs(tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        rel.main(["--controller", "no_such_controller", "--out", str(tmp_path)])
    assert exit_.value.code == 2
    assert "no_such_controller" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing ran
