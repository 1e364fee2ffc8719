"""End to end: the real `revnm-hil` process over real UDP sockets on 127.0.0.1.

Each test starts ``python -m revnm_hil.cli`` on ephemeral ports (the "ready" log line gives
them) and drives it from a scripted controller built on the core's `ControllerLink`.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import random
import signal
import sys
import warnings
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from revnm.protocol import CommandMessage, StateMessage, StatusBits, encode
from revnm_hil.harness import (
    HilProcess,
    ScriptedController,
    drive_when_armed,
    hold_always,
    udp_drained,
    udp_drops,
)

JOINTS = ("boom", "arm")
PERIOD = 0.05
DRIVE = {"boom": 0.6, "arm": 0.0}
WATCHDOG_BIT = StatusBits.CAB_WATCHDOG


@contextlib.asynccontextmanager
async def hil_with(
    controller: ScriptedController, *args: str, **kw: Any
) -> AsyncIterator[HilProcess]:
    host, port = await controller.open()
    hil = HilProcess(
        "--bind",
        "127.0.0.1:0",
        "--control",
        "127.0.0.1:0",
        "--controller",
        f"{host}:{port}",
        "--stats-interval",
        "0",
        *args,
        **kw,
    )
    try:
        await hil.start()
        yield hil
    finally:
        await hil.kill()
        controller.close()
    assert not hil.events("internal_error"), hil.stderr_text()


def command(
    seq: int,
    ack: StateMessage,
    mode: str = "drive",
    *,
    epoch: int = 424242,
    key: bytes | None = None,
) -> bytes:
    u = {"boom": 0.3, "arm": 0.0} if mode == "drive" else None
    return encode(
        CommandMessage(epoch=epoch, seq=seq, t=0.0, ack=(ack.epoch, ack.seq), mode=mode, u=u), key
    )


async def next_states(controller: ScriptedController, count: int, timeout: float = 5.0) -> list:
    start = len(controller.states)
    await controller.wait_until(lambda: len(controller.states) >= start + count, timeout)
    return controller.states[start:]


def driving(controller: ScriptedController) -> Callable[[], bool]:
    return lambda: bool(controller.states) and controller.states[-1].u["boom"] == DRIVE["boom"]


# --- the basic loop ------------------------------------------------------------------------


async def test_a_scripted_controller_drives_the_hil_and_sigterm_ends_cleanly(
    tmp_path: Path,
) -> None:
    record = tmp_path / "run.npy"
    controller = ScriptedController(JOINTS, policy=drive_when_armed(DRIVE))
    async with hil_with(
        controller, "--operator-enable", "--record", str(record), "--record-chunk", "7"
    ) as hil:
        await controller.wait_until(lambda: len(controller.states) >= 40, timeout=10)
        states = list(controller.states)
        assert states[0].status & WATCHDOG_BIT and states[0].status & StatusBits.OPERATOR_ENABLE
        # absolute deadlines: t = t0 + k * period exactly, on the same monotonic clock as ours
        t = np.array([s.t for s in states])
        assert np.allclose(np.diff(t), PERIOD, rtol=0, atol=1e-9)
        # and sent on them: arrival minus deadline stays small and does not drift (the median;
        # a loaded machine may wake this process late for a state or two, counted, not luck)
        late = np.abs(np.array(controller.state_times[:40]) - t)
        assert np.median(late) < 0.01 and np.count_nonzero(late >= 0.02) <= 2, late
        first_drive = next(i for i, s in enumerate(states) if s.u["boom"] != 0.0)
        assert states[first_drive].u == DRIVE
        assert states[-1].q["boom"] > states[first_drive].q["boom"] + 0.01
        status = await hil.control({"cmd": "status"})
        assert status["ok"] and status["dropped"] == {} and status["applied"] >= 35
        assert await hil.stop(signal.SIGTERM) == 0
    stopped = hil.events("stopped")[0]
    assert stopped["reason"] == "SIGTERM"
    assert hil.events("valves_neutral")
    rows = np.load(record)
    assert len(rows) == stopped["k"] >= 40  # the partial last chunk was flushed
    by_seq = {s.seq: s for s in controller.states}
    assert all(
        row["q_boom"] == by_seq[row["seq"]].q["boom"] for row in rows if row["seq"] in by_seq
    )
    sidecar = json.loads(record.with_suffix(".json").read_text())
    assert sidecar["exit_reason"] == "SIGTERM" and sidecar["rows"] == len(rows)
    assert set(sidecar["fields"]) == set(rows.dtype.names)


async def test_a_stop_asked_again_while_stopping_still_ends_cleanly(tmp_path: Path) -> None:
    """`timeout` sends SIGTERM to the process and to its group: the HIL must count that as one
    stop (exit 0), at whatever point of its shutdown the repeats arrive, not die of the
    default action (143)."""
    controller = ScriptedController(JOINTS, policy=drive_when_armed(DRIVE))
    async with hil_with(controller, "--operator-enable") as hil:
        await controller.wait_until(lambda: len(controller.states) >= 10, timeout=10)
        assert hil.proc is not None
        hil.proc.send_signal(signal.SIGTERM)
        while hil.proc.returncode is None:  # repeats all through the shutdown
            with contextlib.suppress(ProcessLookupError):
                hil.proc.send_signal(signal.SIGTERM)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(asyncio.shield(hil.proc.wait()), 0.002)
        assert hil.proc.returncode == 0
    assert [e["reason"] for e in hil.events("stopped")] == ["SIGTERM"]


async def test_lockstep_and_realtime_give_the_same_trajectory(tmp_path: Path) -> None:
    def policy(state: StateMessage, armed: bool):
        if not armed:
            return "hold", None
        return "drive", {
            "boom": 0.7 * math.sin(state.seq / 9),
            "arm": 0.5 * math.cos(state.seq / 5),
        }

    async def run(pacing: str, attempt: int) -> tuple[np.ndarray, dict]:
        record = tmp_path / f"{pacing}-{attempt}.npy"
        controller = ScriptedController(JOINTS, policy=policy)
        async with hil_with(
            controller, "--operator-enable", "--pacing", pacing, "--duration", "3.5",
            "--record", str(record), "--seed", "3",
        ) as hil:  # fmt: skip
            assert await hil.wait(timeout=20) == 0
        return np.load(record), json.loads(record.with_suffix(".json").read_text())["final"]

    lockstep, final = await run("lockstep", 0)
    assert final["late_answers"] == 0 and final["lockstep_timeouts"] == 0
    assert len(lockstep) == 70 and np.any(lockstep["u_boom"] != 0.0)
    # Real time equals lockstep while every answer arrives within the cab's 5 ms apply delay.
    # On a loaded computer one may not: period L is then integrated on the old command (as on
    # the machine), the HIL counts it and names the first, and the records may differ from
    # row L + 1 on (row L's sensors were read before period L). The rows before must still
    # be identical, in every attempt. One that went late before 10 rows of driving (arming
    # takes 20) shows too little of that and is repeated; if every attempt does (a computer
    # too busy to answer within 5 ms), what is left to check is that the prefixes agree and
    # that the HIL counted the late answers that cut them short.
    names = ("u_boom", "u_arm", "q_boom", "q_arm", "true_q_boom", "true_q_arm", "true_p_boom_cap")
    best = 0
    for attempt in range(5):
        realtime, final = await run("realtime", attempt)
        assert len(realtime) == 70
        late = final["first_late_answer_k"]
        same = len(lockstep) if late is None else late + 1
        for name in names:
            assert np.array_equal(lockstep[name][:same], realtime[name][:same]), (attempt, name)
        # real time records how late each tick ran (lockstep has no deadline: NaN below)
        assert np.all(np.isfinite(realtime["lateness"]))
        best = max(best, same)
        if same >= 30:
            assert np.any(realtime["u_boom"][:same] != 0.0)  # it drove
            break
        assert final["late_answers"] > 0  # cut short by a late answer the HIL counted
    else:
        warnings.warn(
            f"every real-time attempt was late before row 30 (the longest agreed {best} rows): "
            "the equality was checked on those rows only",
            stacklevel=1,
        )
    assert np.array_equal(lockstep["sim_time"], lockstep["t"])  # lockstep t is simulated time
    assert np.all(np.isnan(lockstep["lateness"]))


# --- the cab watchdog and the freshness rules over sockets ----------------------------------


async def test_watchdog_trips_within_250_ms_plus_a_period_and_needs_a_hold_to_rearm() -> None:
    controller = ScriptedController(JOINTS, policy=drive_when_armed(DRIVE))
    async with hil_with(controller, "--operator-enable") as hil:
        await controller.wait_until(driving(controller), timeout=10)
        controller.answering = False
        last_sent = controller.commands[-1][0]
        await controller.wait_until(lambda: controller.states[-1].status & WATCHDOG_BIT, 2)
        tripped = controller.states[-1]
        # t is the tick's deadline on our shared monotonic clock
        assert 0.25 - 0.005 <= tripped.t - last_sent <= 0.25 + PERIOD + 0.01
        assert tripped.u == {"boom": 0.0, "arm": 0.0}

        controller.send_raw(command(1, controller.states[-1]), hil.address)  # drive, no hold
        later = await next_states(controller, 2)
        assert all(s.status & WATCHDOG_BIT and s.u["boom"] == 0.0 for s in later)
        assert (await hil.control({"cmd": "status"}))["dropped"] == {"awaiting_hold": 1}

        controller.send_raw(command(2, controller.states[-1], "hold"), hil.address)
        later = await next_states(controller, 2)
        assert not later[-1].status & WATCHDOG_BIT and later[-1].u["boom"] == 0.0
        controller.send_raw(command(3, controller.states[-1]), hil.address)
        later = await next_states(controller, 2)
        assert later[-1].u == {"boom": 0.3, "arm": 0.0}

        controller.answering = True  # the full protocol path: hold, 20 clean states, drive
        await controller.wait_until(driving(controller), timeout=5)


async def test_stale_duplicate_replayed_forged_and_oversized_datagrams_are_dropped_and_counted(
    tmp_path: Path,
) -> None:
    key = os.urandom(32)
    key_file = tmp_path / "hil.key"
    key_file.write_bytes(key)
    key_file.chmod(0o600)
    controller = ScriptedController(JOINTS, policy=drive_when_armed(DRIVE), key=key)
    async with hil_with(controller, "--operator-enable", "--key-file", str(key_file)) as hil:
        assert hil.ready["auth"] == "hmac"
        assert key.hex() not in hil.stderr_text()
        await controller.wait_until(driving(controller), timeout=10)
        await next_states(controller, 6)  # so that the first drive acks a long-gone state
        controller.answering = False
        await asyncio.sleep(0.01)
        first_drive = next(c for _, c in controller.commands if c.mode == "drive")
        last = controller.commands[-1][1]
        assert last.mode == "drive"
        latest = controller.states[-1]
        send = lambda data: controller.send_raw(data, hil.address)  # noqa: E731
        send(encode(last, key))  # duplicated
        send(command(last.seq - 1, latest, epoch=last.epoch, key=key))  # reordered
        send(encode(first_drive, key))  # replayed: acks a long-gone state
        send(command(99, latest, key=os.urandom(32)))  # signed with another key
        send(command(99, latest))  # not signed
        send(b"\x81\xa1v\x01" + b"tag?")  # too short to hold a tag
        send(encode(latest, key))  # a state sent to the cab
        send(b"\x00" * 1500)  # oversized
        await next_states(controller, 2)
        status = await hil.control({"cmd": "status"})
        assert status["dropped"] == {
            "duplicate": 1,
            "stale": 1,
            "stale_ack": 1,
            "bad_tag": 2,
            "missing_tag": 1,
            "unexpected_kind": 1,
            "oversize": 1,
        }
        controller.answering = True  # and it keeps serving
        await controller.wait_until(driving(controller), timeout=5)


def fuzz_datagrams(count: int, base: list[bytes], seed: int = 0) -> list[bytes]:
    """Random bytes, mutated and truncated valid datagrams, and hostile MessagePack."""
    rng = random.Random(seed)
    values: list[Any] = [
        0,
        -1,
        2**64 - 1,
        1.5,
        math.nan,
        math.inf,
        "drive",
        b"\x00",
        None,
        True,
        [],
        {},
    ]
    keys = ["v", "type", "epoch", "seq", "t", "ack", "mode", "u", "q", "boom", "x"]
    out = []
    for i in range(count):
        kind = i % 6
        if kind == 0:
            data = rng.randbytes(rng.randrange(0, 1300))
        elif kind == 1:
            buffer = bytearray(rng.choice(base))
            for _ in range(rng.randrange(1, 6)):
                buffer[rng.randrange(len(buffer))] ^= 1 << rng.randrange(8)
            data = bytes(buffer)
        elif kind == 2:
            valid = rng.choice(base)
            data = valid[: rng.randrange(len(valid))]
        elif kind == 3:
            data = msgpack.packb(
                {rng.choice(keys): rng.choice(values) for _ in range(rng.randrange(8))}
            )
        elif kind == 4:  # a well-formed command with one field made wrong
            wire = msgpack.unpackb(rng.choice(base))
            wire[rng.choice(keys)] = rng.choice(values)
            data = msgpack.packb(wire)
        else:  # extension types, deep nesting, trailing bytes
            data = rng.choice(
                [
                    msgpack.packb({"v": msgpack.ExtType(1, b"xx")}),
                    msgpack.packb({"v": msgpack.Timestamp(1, 0)}),
                    b"\x91" * 500,
                    rng.choice(base) + b"\x00",
                ]
            )
        out.append(data)
    return out


async def test_the_hil_survives_100k_fuzzed_datagrams_and_keeps_serving() -> None:
    controller = ScriptedController(JOINTS, policy=drive_when_armed(DRIVE))
    async with hil_with(controller, "--operator-enable") as hil:
        await controller.wait_until(driving(controller), timeout=10)
        old = controller.states[0]
        base = [
            command(7, old, "drive"),
            command(8, old, "hold"),
            encode(controller.states[-1]),
        ]
        datagrams = fuzz_datagrams(100_000, base)
        before = await hil.control({"cmd": "status"})
        kernel_before = udp_drops(hil.port)
        for i in range(0, len(datagrams), 25):
            for data in datagrams[i : i + 25]:
                controller.send_raw(data, hil.address)
            # paced by the receiver's backlog, not by a sleep: a loaded machine reads slower
            await udp_drained(hil.port)
        status = await hil.control({"cmd": "status"})
        for _ in range(200):  # until every datagram sent is read or counted by the kernel
            received = status["received"] - before["received"]
            if received + udp_drops(hil.port) - kernel_before >= len(datagrams):
                break
            await asyncio.sleep(0.05)
            status = await hil.control({"cmd": "status"})
        kernel = udp_drops(hil.port) - kernel_before
        print(f"\nfuzz: {received} of {len(datagrams)} reached the link, kernel dropped {kernel}")
        # every fuzz datagram reached the link or was counted by the kernel (received also
        # holds the controller's own commands of the time)
        assert received + kernel >= len(datagrams), (received, kernel)
        assert received > 50_000, (received, kernel)
        assert sum(status["dropped"].values()) > 0.9 * received
        states_before = len(controller.states)
        await controller.wait_until(
            lambda: len(controller.states) > states_before + 25 and driving(controller)(), 10
        )
        assert await hil.stop() == 0


# --- fault scenarios -----------------------------------------------------------------------


def scenario_file(tmp_path: Path, *faults: str) -> str:
    path = tmp_path / "scenario.yaml"
    path.write_text("faults:\n" + "".join(f"  - {fault}\n" for fault in faults))
    return str(path)


async def test_scenario_loss_rates_are_statistically_right(tmp_path: Path) -> None:
    scenario = scenario_file(
        tmp_path,
        "{target: link.command, type: intermittent, probability: 0.25}",
        "{target: link.state, type: intermittent, probability: 0.1}",
    )
    record = tmp_path / "run.npy"
    controller = ScriptedController(JOINTS, policy=hold_always)
    async with hil_with(
        controller, "--pacing", "lockstep", "--duration", "20",
        "--scenario", scenario, "--record", str(record), "--seed", "5",
    ) as hil:  # fmt: skip
        assert await hil.wait(timeout=30) == 0
    rows = np.load(record)
    final = rows[-1]
    states_sent = len(rows)
    state_lost = int(final["net_state_lost"])
    assert abs(state_lost / states_sent - 0.1) < 4.5 * math.sqrt(0.1 * 0.9 / states_sent)
    assert len(controller.states) == states_sent - state_lost
    commands = len(controller.commands)
    # The last answer arrives as the run ends: the record's counters stop one period earlier.
    command_lost = int(hil.events("stopped")[0]["network"]["command"]["lost"])
    assert abs(command_lost / commands - 0.25) < 4.5 * math.sqrt(0.25 * 0.75 / commands)
    # Lockstep moved on at once for every lost command (the cab's own fault lost it: no
    # wait, no timeout), and for every lost state; only a silent controller times out.
    stopped = hil.events("stopped")[0]
    assert stopped["answers_lost"] == command_lost and stopped["started"]
    assert stopped["lockstep_timeouts"] <= 2  # 1 s waits: only a badly stalled test process


async def test_network_faults_go_through_the_shell_timers_in_real_time(tmp_path: Path) -> None:
    scenario = scenario_file(
        tmp_path,
        "{target: link.both, type: delayed, delay: 0.01, jitter: 0.008}",
        "{target: link.command, type: duplicate, probability: 0.2}",
        "{target: link.state, type: reorder, probability: 0.1, hold: 0.075}",
    )
    controller = ScriptedController(JOINTS, policy=drive_when_armed(DRIVE))
    async with hil_with(
        controller, "--operator-enable", "--duration", "3", "--scenario", scenario
    ) as hil:
        assert await hil.wait(timeout=20) == 0
    stopped = hil.events("stopped")[0]
    up, down = stopped["network"]["state"], stopped["network"]["command"]
    assert up["delayed"] == up["offered"] == 60 and up["reordered"] > 0
    # A state held back behind a later one is stale at the controller: dropped, not answered
    # (one held past the end of the run never arrives at all).
    assert 0 < controller.link.dropped["stale"] <= up["reordered"]
    assert down["duplicated"] > 0 and stopped["dropped"].get("duplicate", 0) > 0
    assert stopped["applied"] + sum(stopped["dropped"].values()) == down["delivered"]
    assert any(s.u == DRIVE for s in controller.states)  # and the loop still drives


async def test_a_stuck_valve_freezes_that_joint(tmp_path: Path) -> None:
    scenario = scenario_file(
        tmp_path, "{target: valve.boom, type: stuck, position: 0.0, start: 2.5}"
    )
    rows = await run_lockstep(tmp_path, scenario)
    stuck = rows[rows["sim_time"] >= 2.5]
    assert np.all(stuck["valve_stuck"] == 0b01) and np.all(stuck["true_spool_boom"][1:] == 0.0)
    window = rows[(rows["sim_time"] >= 2.6) & (rows["sim_time"] < 4.5)]
    assert np.ptp(window["true_q_boom"]) < 0.02
    assert np.ptp(window["true_q_arm"]) > 0.2  # the other joint still moves


async def test_a_pump_failure_stops_motion(tmp_path: Path) -> None:
    scenario = scenario_file(tmp_path, "{target: pump, type: off, start: 2.5}")
    rows = await run_lockstep(tmp_path, scenario)
    # Judged from the record, not from when driving should have begun: on a loaded machine the
    # link may arm late (once it armed 0.5 s late and half the usual second of motion was left).
    driving_from = rows["sim_time"][np.argmax(rows["cab_mode"] == 2)]
    timeouts = int(rows["lockstep_timeouts"][-1])
    assert 0.0 < driving_from <= 2.0, (driving_from, timeouts)  # half a second of driving at least
    before = rows[(rows["sim_time"] >= driving_from + 0.2) & (rows["sim_time"] < 2.5)]
    after = rows[rows["sim_time"] >= 2.8]
    assert np.all(after["pump_failed"] == 1)
    for joint in JOINTS:
        q = before[f"true_q_{joint}"]
        speed = np.ptp(q) / (before["sim_time"][-1] - before["sim_time"][0])  # rad/s, driven
        assert speed > 0.05, (joint, speed, driving_from, timeouts)
        # after the failure the joint moves less in 1.7 s than it did in 0.2 s of driving
        assert np.ptp(after[f"true_q_{joint}"]) < 0.2 * speed, (joint, speed, timeouts)


async def run_lockstep(tmp_path: Path, scenario: str) -> np.ndarray:
    record = tmp_path / "run.npy"
    controller = ScriptedController(JOINTS, policy=drive_when_armed({"boom": 0.8, "arm": -0.6}))
    async with hil_with(
        controller, "--pacing", "lockstep", "--duration", "4.5", "--operator-enable",
        "--scenario", scenario, "--record", str(record),
    ) as hil:  # fmt: skip
        assert await hil.wait(timeout=30) == 0
    return np.load(record)


# --- operator bits at run time, configuration errors, signals and the record ----------------


async def test_operator_bits_from_the_control_socket_and_signals() -> None:
    controller = ScriptedController(JOINTS)
    enable, estop = StatusBits.OPERATOR_ENABLE, StatusBits.EMERGENCY_STOP
    async with hil_with(controller) as hil:
        assert not (await next_states(controller, 2))[-1].status & enable
        reply = await hil.control({"cmd": "set", "operator_enable": True})
        assert reply["ok"] and reply["operator_enable"]
        await controller.wait_until(lambda: controller.states[-1].status & enable, 2)
        hil.signal(signal.SIGUSR2)
        await controller.wait_until(lambda: controller.states[-1].status & estop, 2)
        assert (await hil.control({"cmd": "status"}))["estop"] is True
        await hil.control({"cmd": "set", "estop": False})
        await controller.wait_until(lambda: not controller.states[-1].status & estop, 2)
        hil.signal(signal.SIGUSR1)
        await controller.wait_until(lambda: not controller.states[-1].status & enable, 2)
        assert (await hil.control({"cmd": "bogus"}))["ok"] is False
        assert hil.events("estop") and hil.events("operator_enable")


async def run_to_exit(*args: str, env: dict[str, str] | None = None) -> tuple[int, str]:
    environment = {k: v for k, v in os.environ.items() if not k.startswith("REVNM_HIL_")}
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "revnm_hil.cli", *args,
        env={**environment, **(env or {})},
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    _, err = await asyncio.wait_for(proc.communicate(), 60)
    assert proc.returncode is not None
    return proc.returncode, err.decode()


async def test_bad_configuration_exits_2_naming_file_key_and_reason(tmp_path: Path) -> None:
    config = tmp_path / "hil.yaml"
    config.write_text("pacing: lockstep\nlockstep_wiat: 0.1\n")
    code, err = await run_to_exit("--config", str(config))
    assert code == 2 and f"{config}: lockstep_wiat: unknown key" in err
    code, err = await run_to_exit(env={"REVNM_HIL_WATCHDOG": "-1"})
    assert code == 2 and "environment: REVNM_HIL_WATCHDOG: must be > 0.0" in err
    code, err = await run_to_exit("--key-file", str(tmp_path / "none.key"), "--bind", "127.0.0.1:0")
    assert code == 2 and "--key-file: cannot read" in err
    scenario = tmp_path / "s.yaml"
    scenario.write_text("faults:\n  - {target: valve.boom, type: stuck, position: 2}\n")
    code, err = await run_to_exit("--scenario", str(scenario), "--bind", "127.0.0.1:0")
    assert code == 2 and f"{scenario}: faults[0].position: must be <= 1.0" in err


async def test_sigint_flushes_the_record_and_sigkill_loses_at_most_a_chunk(tmp_path: Path) -> None:
    for signum in (signal.SIGINT, signal.SIGKILL):
        record = tmp_path / f"{signum.name}.npy"
        controller = ScriptedController(JOINTS)
        async with hil_with(controller, "--record", str(record), "--record-chunk", "7") as hil:
            await next_states(controller, 30)
            code = await hil.stop(signum)
        rows = np.load(record)
        assert list(rows["k"]) == list(range(len(rows)))
        if signum is signal.SIGINT:
            assert code == 0
            assert len(rows) == hil.events("stopped")[0]["k"]
            assert json.loads(record.with_suffix(".json").read_text())["exit_reason"] == "SIGINT"
        else:
            assert code == -signal.SIGKILL
            assert len(rows) % 7 == 0 and len(rows) >= 28
            assert "rows" not in json.loads(record.with_suffix(".json").read_text())


async def test_an_overrun_skips_ticks_and_never_bursts(tmp_path: Path) -> None:
    record = tmp_path / "run.npy"
    controller = ScriptedController(JOINTS, policy=drive_when_armed(DRIVE))
    async with hil_with(controller, "--operator-enable", "--record", str(record)) as hil:
        await controller.wait_until(driving(controller), timeout=10)
        assert hil.proc is not None
        hil.signal(signal.SIGSTOP)  # the cab computer freezes for 0.3 s
        await asyncio.sleep(0.3)
        frozen_at = len(controller.states)
        hil.signal(signal.SIGCONT)
        after = await next_states(controller, 5)
        assert await hil.stop() == 0
    states, times = controller.states, controller.state_times
    gap = after[0].t - states[frozen_at - 1].t
    assert gap >= 0.3 - PERIOD  # the missed deadlines were skipped ...
    # ... and not caught up in a burst: states keep coming one period apart.
    assert np.all(np.diff(times[frozen_at:]) > 0.6 * PERIOD)
    # The frozen cab's own watchdog expired: it went neutral by itself.
    assert after[0].status & WATCHDOG_BIT and after[0].u["boom"] == 0.0
    rows = np.load(record)
    assert list(rows["k"]) == list(range(len(rows)))  # every period is still in the record
    skipped = rows[rows["skipped"] == 1]
    assert len(skipped) == rows["overruns"][-1] >= round(gap / PERIOD) - 1
    assert np.all(skipped["seq"] == -1)
