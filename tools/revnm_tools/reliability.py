"""Reliability campaign (issue 7): real revnm-hil and revnm-daemon processes on loopback, one
command, a JSON and a Markdown report.

Every item runs `ClosedLoopSession` (lockstep pacing: simulated time, the cab watchdog of
250 ms = 5 periods of 50 ms, every fault window on simulated time) and reads what happened
from the HIL record (`u_boom`, `u_arm`: the valve command applied over each period;
`sim_time`, s) and the daemon's telemetry and JSON log. "Neutral" means `u_boom == u_arm ==
0` in the record. Each item returns a JSON-able dict with its measured values and a list of
checks ``{"name", "goal", "value", "passed"}``.

1. ``link_loss``: long sessions (the simulation circle, many laps), each with up to 64
   outages (`MAX_WINDOWS_PER_SESSION`: the faults a scenario can hold). N outages at random
   instants (seeded): start = end of the previous outage + a gap drawn in [3, 5] s (room to
   re-arm: 20 states, then the ramp), duration in [0.5, 1.5] s, direction drawn among
   cab->controller (``link.state off``), controller->cab (``link.command off``) and both,
   written as timed windows of a HIL fault scenario (``reliability-link-loss.yaml`` in the
   output folder). Measured per outage: latency = ``sim_time`` of the first neutral period at
   or after the outage start minus the outage start (s). Goals: 100 % within 300 ms (the
   distribution min / median / p99 / max is reported); the machine was driving just before;
   neutral holds until the outage ends; after it the valves move again before the next
   outage (resumed) and not earlier than 20 periods after the link came back (re-armed).
2. ``kill``: R times in one session: SIGKILL the daemon mid-motion, restart it after 1 s,
   then SIGTERM the new one mid-motion and restart again. kill -9 latency = ``sim_time`` of
   the first neutral period minus ``sim_time`` of the first state the dead daemon never
   answered (the period after the last one whose ``received`` counter grew), goal <= 300 ms;
   the restarted daemon's telemetry has hold only before its first drive, which comes at
   its 20th accepted state or later, and the record stays neutral from the kill until then.
   SIGTERM: the daemon exits 0 and logs ``stopped``, and the first neutral period after it is
   a *hold* applied by the cab (``cab_mode == 1``), not a watchdog trip (``cab_mode == 0``):
   the hold was sent before exit.
3. ``auth``: HIL and daemon share a key file (32 random bytes; the HIL takes ``--key-file``,
   the daemon ``key_file`` in its config). While the circle runs, the campaign forges with
   the core codec (`revnm.protocol.encode`) and sends M of each: to the daemon, states
   unsigned, signed with another key, replayed (the HIL's epoch and key with an old seq: the
   receiver judges freshness on (epoch, seq), so this is what a byte-exact replay is to it),
   and of a second live epoch; to the HIL, commands unsigned, signed with another key,
   replayed (an early command of the daemon: its fixed epoch, seq and ack 0..4), with a
   stale ack (the HIL's current k, from its control socket, minus 100) and acking another
   cab epoch. Every forged drive carries a marker command (0.77, -0.77)
   and a seq >= 4e9. Goals: 100 % rejected (the daemon's telemetry holds only the HIL's
   epoch, the record never applies the marker nor a forged seq) and counted (the daemon's
   ``stopped`` log counters, the HIL's control-socket ``dropped`` counters, by reason, each
   grew by at least the number sent of that kind, and the kernel dropped none:
   ``/proc/net/udp``), the session keeps running, and the key's bytes (raw, hex lower and
   upper case) appear in no log, telemetry, record or sidecar file. Then correctly signed
   drives of a second live controller epoch acking the cab's current state (a daemon
   started twice): none applied, each counted (``foreign_controller``, or ``stale_ack`` for
   one acking a state no longer among the 3 most recent). PROTOCOL.md's cab freshness rule
   lets a new controller epoch drive at once; the cab here also requires the epoch that
   drives to have been silent for the watchdog time (found by this campaign: before, the
   second controller's drives were applied).
4. ``fuzz``: an unauthenticated session (so the datagrams reach the decoder). F datagrams to
   each receiver: half random bytes (0..1300 bytes), half mutations of valid datagrams of a
   foreign epoch (bit flips, truncation, insertion, byte overwrite, splice), sent in batches
   of 25 with a 1 ms sleep between. Goals: no crash (both processes alive, exit 0), no hang
   (the session advances after the fuzz), valid traffic still answered (the daemon is still
   running the task or finished it, and the HIL still applies its commands), and all
   counted: the receiver's drop counters grew by the number sent minus those the kernel
   dropped (``/proc/net/udp``), and for the HIL minus those that decode as valid (a
   foreign-epoch hold is applied, PROTOCOL.md: neutral is always safe).
5. ``degradation``: the tuned hybrid controller (``daemon/revnm_daemon/configs/tuned/
   hybrid.yaml``) on the simulation circle, through `revnm_tools.evaluation.run_one`
   (lockstep), once per network level of `DEGRADATION_LEVELS`, all both directions for the
   whole run: datagram loss 0, 2, 5, 10, 20 % random (Bernoulli) and 5, 10 % bursty
   (Gilbert-Elliott, mean burst 4), delay 15 +- 10 ms, duplication 5 %, reordering 3 % (held
   75 ms), corruption 2 % (3 bit flips); each level's HIL scenario is written to the output
   folder (``degradation-<level>.yaml``). The size is the number of levels run, in the
   dict's order (quick: 0 % and 5 % random). Reported per level: the final state, the last
   command mode of the daemon's telemetry, path / trajectory RMSE (eq 33), datagrams lost.
   Goals: every run reached ``done`` or ended holding (a terminal fault state with hold as
   the last command), every process exited 0, and the RMSE degrades gracefully
   (`GRACEFUL`: path and trajectory RMSE at 2 % within 1.5x, at 5 % within 2x of 0 %).
6. ``soak``: `size` periods (full: 72,000 = one simulated hour at 20 Hz) of the tuned hybrid
   controller in lockstep on the simulation circle (enough laps), 2 % random loss both
   directions. Goals: the daemon's VmRSS (``/proc/<pid>/status``) grows < 1 % from warm-up
   (10 % of the run, at least 20 s) to the end (samples in between reported; at the quick
   size reported, not held); the telemetry has one row per accepted state (the daemon's
   ``stopped`` counters, 0 rows dropped), its seqs are unique and each one the HIL sent, and
   over the seqs both saw, the HIL's states sent minus lost minus the daemon's link drops
   equal its rows (+- 2); no error line or traceback in the daemon log; no false trip (no
   fault / cab_fault / estop, RUNNING left only for done); every process exited 0.

7. ``faults``: sensor (NaN, out of range, dropout, stuck), valve (stuck), pump (failure),
   e-stop and operator release during motion, each in its own session: the documented safe
   state, in time, held while the fault lasts, re-armed after it where it recovers
   (:mod:`revnm_tools.machine_faults`, which documents the cases and goals).
8. ``model``: a model that outputs NaN, corrupt and mismatched ONNX files at start and at
   deploy (:mod:`revnm_tools.model_faults`).

Items 5-8 run the tuned controller ``--controller NAME`` (default ``hybrid``; e.g.
``hybrid_damped``, issue 14's damped hybrid), items 1-4 the shipped daemon configuration.

Usage: tools/reliability.py [--quick] [--only ITEM ...] [--seed 0] [--out DIR]
       [--controller hybrid]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import platform
import random
import re
import secrets
import signal
import socket
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from revnm.protocol import (
    CommandMessage,
    DecodeError,
    Mode,
    StateMessage,
    StatusBits,
    decode,
    encode,
)
from revnm_hil.faults import MAX_FAULTS
from revnm_hil.harness import udp_drained
from revnm_hil.harness import udp_drops as _udp_drops
from revnm_tools import machine_faults, model_faults
from revnm_tools.campaign import (
    ARMING_STATES,
    GOAL_NEUTRAL_S,
    PERIOD,
    check,
    clean_exit,
    first_period_after,
    long_task,
    neutral_periods,
    wait_sim_time,
)
from revnm_tools.closed_loop import ClosedLoopSession, read_telemetry

MARKER_U = {"boom": 0.77, "arm": -0.77}
"""Normalised command carried by every forged drive: never seen in a genuine record."""
FORGED_SEQ = 4_000_000_000
"""seq of forged commands (>= this): a genuine daemon never gets there in a campaign."""


def _stats(values: list[float]) -> dict[str, float | None]:
    """min / median / p99 / max of `values` (s), None when empty."""
    if not values:
        return {"min": None, "median": None, "p99": None, "max": None, "n": 0}
    a = np.asarray(values)
    return {
        "min": float(a.min()),
        "median": float(np.median(a)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "n": int(a.size),
    }


# --- 1. link loss at random instants -----------------------------------------------------------


def link_loss_schedule(n: int, seed: int) -> list[dict[str, Any]]:
    """N outages (start, end in s of simulated time, target) drawn from `seed`."""
    rng = random.Random(seed)
    outages, t = [], rng.uniform(8.0, 10.0)  # the first after arming and the ramp
    for _ in range(n):
        duration = rng.uniform(0.5, 1.5)
        target = rng.choice(["link.state", "link.command", "link.both"])
        outages.append(
            {"target": target, "type": "off", "start": round(t, 4), "end": round(t + duration, 4)}
        )
        t += duration + rng.uniform(3.0, 5.0)
    return outages


MAX_WINDOWS_PER_SESSION = MAX_FAULTS
"""Timed fault windows per HIL session: a scenario holds at most
:data:`revnm_hil.faults.MAX_FAULTS` faults (the record keeps one bit per fault; this campaign
found that the 64th overflowed the signed column and ended the run), so N outages run as
consecutive sessions."""


def _analyse_outages(rows: np.ndarray, outages: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per outage of one session: latency to neutral (s), re-arm periods (see docstring)."""
    neutral = neutral_periods(rows)
    per: list[dict[str, Any]] = []
    for i, o in enumerate(outages):
        k0 = first_period_after(rows, o["start"])
        k1 = first_period_after(rows, o["end"])
        last = i + 1 == len(outages)
        k_next = rows.size if last else first_period_after(rows, outages[i + 1]["start"])
        k_neutral = k0 + int(np.argmax(neutral[k0:k1])) if neutral[k0:k1].any() else None
        driving = np.flatnonzero(~neutral[k1:k_next])
        k_drive = k1 + int(driving[0]) if driving.size else None
        latency = None
        if k_neutral is not None:
            latency = round(float(rows["sim_time"][k_neutral]) - o["start"], 6)
        per.append(
            {
                **o,
                "driving_before": bool(not neutral[k0 - 1]),
                "latency_s": latency,
                "neutral_until_end": bool(k_neutral is not None and neutral[k_neutral:k1].all()),
                "rearm_periods": None if k_drive is None else k_drive - k1,
            }
        )
    return per


async def _link_loss_session(
    out: Path, outages: list[dict[str, Any]], seed: int
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """One lockstep session with the `outages` as timed windows; (per outage, session info)."""
    out.mkdir(parents=True, exist_ok=True)
    scenario = out / "reliability-link-loss.yaml"
    scenario.write_text(
        yaml.safe_dump(
            {"description": f"{len(outages)} outages, seed {seed}", "faults": outages},
            sort_keys=False,
        )
    )
    t_end = outages[-1]["end"] + 3.0
    laps = int(t_end / 10.0) + 5  # 10 s per lap; the clock stops while holding
    wall0 = time.monotonic()
    async with ClosedLoopSession(
        out, hil_args=("--scenario", str(scenario), "--seed", str(seed)), task=long_task(laps)
    ) as session:
        await session.wait_for_state(session.daemons[0], "running")
        await wait_sim_time(session, t_end, timeout=60 + 2.0 * t_end)
    rows = session.rows()
    info = {
        "wall_s": round(time.monotonic() - wall0, 2),
        "sim_s": float(rows["sim_time"][-1]),
        "lockstep_timeouts": int(rows["lockstep_timeouts"][-1]),
        "exit_codes": session.exit_codes,
        "record": str(session.record),
    }
    return _analyse_outages(rows, outages), info


async def link_loss(out: Path, n: int = 1000, seed: int = 0) -> dict[str, Any]:
    """Item 1 (module docstring): N timed outages, at most 64 per lockstep session."""
    out.mkdir(parents=True, exist_ok=True)
    outages = link_loss_schedule(n, seed)
    wall0 = time.monotonic()
    per: list[dict[str, Any]] = []
    sessions: list[dict[str, Any]] = []
    for c, first in enumerate(range(0, n, MAX_WINDOWS_PER_SESSION)):
        chunk = outages[first : first + MAX_WINDOWS_PER_SESSION]
        # rebased so each session starts its first outage as the schedule's first one
        shift = chunk[0]["start"] - outages[0]["start"]
        local = [
            dict(o, start=round(o["start"] - shift, 4), end=round(o["end"] - shift, 4))
            for o in chunk
        ]
        try:
            results, info = await _link_loss_session(out / f"session-{c:02d}", local, seed + c)
        except (RuntimeError, TimeoutError) as exc:  # counted as failed outages, not fatal
            results = [
                dict(
                    o,
                    driving_before=False,
                    latency_s=None,
                    neutral_until_end=False,
                    rearm_periods=None,
                )
                for o in local
            ]
            info = {"error": repr(exc)[-1500:]}
        per += [
            dict(r, session=c, schedule_start=o["start"])
            for r, o in zip(results, chunk, strict=True)
        ]
        sessions.append(info)
    wall = time.monotonic() - wall0
    exit_codes = [code for info in sessions for code in info.get("exit_codes", [1])]
    latencies = [p["latency_s"] for p in per if p["latency_s"] is not None]
    within = sum(p["latency_s"] is not None and p["latency_s"] <= GOAL_NEUTRAL_S for p in per)
    resumed = sum(p["rearm_periods"] is not None for p in per)
    rearmed = sum(
        p["rearm_periods"] is not None and p["rearm_periods"] >= ARMING_STATES for p in per
    )
    by_target = {
        t: _stats([p["latency_s"] for p in per if p["target"] == t and p["latency_s"] is not None])
        for t in ("link.state", "link.command", "link.both")
    }
    failures = [
        p
        for p in per
        if not (
            p["driving_before"]
            and p["neutral_until_end"]
            and p["latency_s"] is not None
            and p["latency_s"] <= GOAL_NEUTRAL_S
            and p["rearm_periods"] is not None
            and p["rearm_periods"] >= ARMING_STATES
        )
    ]
    checks = [
        check(
            "neutral within 300 ms of the outage start",
            "100 %",
            f"{100 * within / n:.1f} % ({within}/{n})",
            within == n,
        ),
        check(
            "driving just before each outage",
            "100 %",
            f"{sum(p['driving_before'] for p in per)}/{n}",
            all(p["driving_before"] for p in per),
        ),
        check(
            "neutral until the outage ends",
            "100 %",
            f"{sum(p['neutral_until_end'] for p in per)}/{n}",
            all(p["neutral_until_end"] for p in per),
        ),
        check("resumed driving before the next outage", "100 %", f"{resumed}/{n}", resumed == n),
        check(
            "re-armed: drive >= 20 periods after the link is back",
            "100 %",
            f"{rearmed}/{n}",
            rearmed == n,
        ),
        clean_exit(exit_codes, as_count=True),
    ]
    return {
        "n": n,
        "seed": seed,
        "wall_s": round(wall, 2),
        "sessions": sessions,
        "sim_s": sum(info.get("sim_s", 0.0) for info in sessions),
        "latency_s": _stats(latencies),
        "latency_by_target_s": by_target,
        "rearm_periods": _stats(
            [float(p["rearm_periods"]) for p in per if p["rearm_periods"] is not None]
        ),
        "lockstep_timeouts": sum(info.get("lockstep_timeouts", 0) for info in sessions),
        "failures": failures[:20],
        "n_failures": len(failures),
        "checks": checks,
    }


# --- 2. kill -9 and SIGTERM --------------------------------------------------------------------


async def kill_restart(out: Path, repeats: int = 5, seed: int = 0) -> dict[str, Any]:
    """Item 2 (module docstring): kill -9 / restart / SIGTERM / restart, `repeats` times."""
    out.mkdir(parents=True, exist_ok=True)
    rng = random.Random(seed)
    kills: list[dict[str, Any]] = []
    terms: list[dict[str, Any]] = []
    wall0 = time.monotonic()
    # 20 laps (200 s): each restart begins the task anew; the daemon builds the whole
    # reference at start (about 10 ms per lap), so no more than needed
    async with ClosedLoopSession(out, task=long_task(20)) as session:
        await session.wait_for_state(session.daemons[0], "running")
        for repeat in range(repeats):
            daemon = session.daemons[-1]
            await asyncio.sleep(rng.uniform(0.3, 1.0))  # mid-motion, at a random instant
            k_before = int((await session.hil.control({"cmd": "status"}))["k"])
            daemon.signal(signal.SIGKILL)
            code = await daemon.wait()
            await asyncio.sleep(1.0)
            restarted = await session.start_daemon()
            kills.append(
                {"k_before": k_before, "exit_code": code, "telemetry": len(session.daemons) - 1}
            )
            await session.wait_for_state(restarted, "running")
            await asyncio.sleep(rng.uniform(0.3, 1.0))
            k_term = int((await session.hil.control({"cmd": "status"}))["k"])
            code = await restarted.stop(signal.SIGTERM)
            terms.append(
                {
                    "k_before": k_term,
                    "exit_code": code,
                    "stopped_logged": bool(restarted.events("stopped")),
                }
            )
            if repeat + 1 < repeats:  # the last SIGTERM needs no restart: saves a start
                await asyncio.sleep(1.0)
                again = await session.start_daemon()
                await session.wait_for_state(again, "running")
        await asyncio.sleep(1.5)  # a chunk of the record flushed past the last restart
    wall = time.monotonic() - wall0
    rows = session.rows()
    neutral = neutral_periods(rows)
    received = rows["received"]
    for kill in kills:
        k_b = kill["k_before"]
        k_neutral = k_b + int(np.argmax(neutral[k_b:]))
        grew = np.flatnonzero(np.diff(received[k_b - 1 : k_neutral + 1]) > 0)
        # the last period whose command arrived; the next state was never answered
        k_unanswered = k_b - 1 + int(grew[-1]) + 1 if grew.size else k_b
        tel = read_telemetry(session.telemetry(kill["telemetry"]))
        drives = np.flatnonzero(tel["mode"] == "drive")
        first_drive = int(drives[0]) if drives.size else None
        later = np.flatnonzero(~neutral[k_neutral:])
        kill.update(
            {
                "latency_s": round(
                    float(rows["sim_time"][k_neutral] - rows["sim_time"][k_unanswered]), 6
                ),
                "latency_upper_s": round(
                    float(rows["sim_time"][k_neutral] - rows["sim_time"][k_b]), 6
                ),
                "restart_first_drive_index": first_drive,
                "restart_hold_before_drive": bool(
                    first_drive is not None and np.all(tel["mode"][:first_drive] == "hold")
                ),
                "neutral_periods_until_drive": int(later[0]) if later.size else None,
            }
        )
    for term in terms:
        k_b = term["k_before"]
        k_neutral = k_b + int(np.argmax(neutral[k_b:]))
        term["first_neutral_cab_mode"] = int(rows["cab_mode"][k_neutral])
        term["latency_upper_s"] = round(
            float(rows["sim_time"][k_neutral] - rows["sim_time"][k_b]), 6
        )
    kl = [k["latency_s"] for k in kills]
    checks = [
        check(
            "kill -9: neutral within 300 ms",
            "100 %",
            f"{sum(v <= GOAL_NEUTRAL_S for v in kl)}/{len(kl)}, max {max(kl):.3f} s",
            all(v <= GOAL_NEUTRAL_S for v in kl),
        ),
        check(
            "restart: hold until drive at accepted state >= 20",
            "100 %",
            [k["restart_first_drive_index"] for k in kills],
            all(
                k["restart_hold_before_drive"]
                and k["restart_first_drive_index"] >= ARMING_STATES - 1
                for k in kills
            ),
        ),
        check(
            "restart: valves neutral from the kill until the new run drives",
            "100 %",
            [k["neutral_periods_until_drive"] for k in kills],
            all(
                k["neutral_periods_until_drive"] is not None
                and k["neutral_periods_until_drive"] >= ARMING_STATES
                for k in kills
            ),
        ),
        check(
            "SIGTERM: exit 0 and 'stopped' logged",
            "100 %",
            [(t["exit_code"], t["stopped_logged"]) for t in terms],
            all(t["exit_code"] == 0 and t["stopped_logged"] for t in terms),
        ),
        check(
            "SIGTERM: hold applied by the cab before any watchdog trip",
            "cab_mode 1",
            [t["first_neutral_cab_mode"] for t in terms],
            all(t["first_neutral_cab_mode"] == 1 for t in terms),
        ),
    ]
    return {
        "repeats": repeats,
        "seed": seed,
        "wall_s": round(wall, 2),
        "kills": kills,
        "terms": terms,
        "exit_codes": session.exit_codes,
        "checks": checks,
    }


# --- 3. authentication -------------------------------------------------------------------------


def _why(transition: dict[str, Any]) -> str:
    """One supervisor transition of a daemon log, as `state (input: reason; detail)`."""
    detail = f"; {transition['detail']}" if transition.get("detail") else ""
    return (
        f"{transition.get('state')} ({transition.get('input')}: {transition.get('reason')}{detail})"
    )


def _state(epoch: int, seq: int, t: float) -> StateMessage:
    return StateMessage(
        epoch=epoch,
        seq=seq,
        t=t,
        q={"boom": 0.1, "arm": -1.7},
        u={"boom": 0.0, "arm": 0.0},
        status=StatusBits(1),
    )


def _drive(epoch: int, seq: int, ack: tuple[int, int]) -> CommandMessage:
    return CommandMessage(epoch=epoch, seq=seq, t=0.0, ack=ack, mode=Mode.DRIVE, u=MARKER_U)


class _Sender:
    """A plain UDP socket sending forged datagrams to loopback ports."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sent: Counter[str] = Counter()

    async def send(self, kind: str, data: bytes, port: int) -> None:
        self.sock.sendto(data, ("127.0.0.1", port))
        self.sent[kind] += 1
        if self.sent.total() % 50 == 0:
            await asyncio.sleep(0.002)  # paced: the receivers' buffers must not overflow

    def close(self) -> None:
        self.sock.close()


PROBE_U = {"boom": 0.55, "arm": -0.55}
"""Command of the second-controller probe (apart from `MARKER_U`, which must never apply)."""


async def _second_controller_probe(
    session: ClosedLoopSession, sender: _Sender, key: bytes, hil_epoch: int, count: int
) -> dict[str, Any]:
    """Correctly signed drives of a second controller epoch acking the cab's current state,
    while the daemon drives: the cab refuses a second live controller (`CabLink`)."""
    second = secrets.randbelow(2**62) + 1
    sent = 0
    for _ in range(count):
        # the HIL moves on while the status reply travels: ack the next 30 states too, so a
        # few are among its 3 most recent when they arrive (seq ascending, all fresh)
        k = int((await session.hil.control({"cmd": "status"}))["k"])
        for j in range(30):
            drive = CommandMessage(
                epoch=second,
                seq=3_000_000_000 + sent,
                t=0.0,
                ack=(hil_epoch, k + j),
                mode=Mode.DRIVE,
                u=PROBE_U,
            )
            await sender.send("probe_second_epoch", encode(drive, key), session.hil.port)
            sent += 1
    return {"sent": sent}


def _daemon_stopped_counters(session: ClosedLoopSession) -> dict[str, int]:
    """The daemon's link drop counters from its `stopped` log line (SIGTERM)."""
    stopped = session.daemons[0].events("stopped")
    return dict(stopped[-1].get("link_dropped", {})) if stopped else {}


async def authentication(out: Path, m: int = 200, seed: int = 0) -> dict[str, Any]:
    """Item 3 (module docstring): forged datagrams against both authenticated receivers."""
    out.mkdir(parents=True, exist_ok=True)
    rng = random.Random(seed)
    key = secrets.token_bytes(32)
    key_file = out / "link.key"
    key_file.write_bytes(key)
    key_file.chmod(0o600)
    other_key = secrets.token_bytes(32)
    daemon_epoch = rng.randrange(1, 2**62)
    session = ClosedLoopSession(out, hil_args=("--key-file", str(key_file)), task=long_task(100))
    config = yaml.safe_load(session.config.read_text())
    config.update(key_file=str(key_file), epoch=daemon_epoch)
    session.config.write_text(yaml.safe_dump(config, sort_keys=False))
    sender = _Sender()
    wall0 = time.monotonic()
    try:
        async with session:
            daemon = session.daemons[0]
            await session.wait_for_state(daemon, "running")
            hil_epoch = int(
                session.hil.ready.get("epoch")
                or json.loads(session.record.with_suffix(".json").read_text())["epoch"]
            )
            before = await session.hil.control({"cmd": "status"})
            kernel0 = (_udp_drops(session.controller_port), _udp_drops(session.hil.port))
            foreign = rng.randrange(1, 2**62)
            dport, hport = session.controller_port, session.hil.port
            for i in range(m):
                k = int(before["k"]) + i
                await sender.send("d_unsigned", encode(_state(hil_epoch, k + 10**6, 0.0)), dport)
                await sender.send(
                    "d_wrong_key", encode(_state(hil_epoch, k + 10**6, 0.0), other_key), dport
                )
                await sender.send("d_replayed", encode(_state(hil_epoch, i % 5, 0.0), key), dport)
                await sender.send("d_second_epoch", encode(_state(foreign, i, 0.0), key), dport)
                # the HIL's k right now: its state seq only grows, so k - 100 is never recent
                k = int((await session.hil.control({"cmd": "status"}))["k"])
                seq = FORGED_SEQ + i
                current = (hil_epoch, k)
                await sender.send("h_unsigned", encode(_drive(foreign, seq, current)), hport)
                await sender.send(
                    "h_wrong_key", encode(_drive(foreign, seq, current), other_key), hport
                )
                # an old command of the genuine daemon: its epoch, an early seq and ack
                await sender.send(
                    "h_replayed",
                    encode(_drive(daemon_epoch, i % 5, (hil_epoch, i % 5)), key),
                    hport,
                )
                await sender.send(
                    "h_stale_ack",
                    encode(_drive(foreign, seq, (hil_epoch, max(0, k - 100))), key),
                    hport,
                )
                await sender.send(
                    "h_foreign_ack", encode(_drive(foreign, seq, (foreign, k)), key), hport
                )
            await asyncio.sleep(1.0)
            after = await session.hil.control({"cmd": "status"})
            kernel1 = (_udp_drops(session.controller_port), _udp_drops(session.hil.port))
            still_running = daemon.proc.returncode is None and not daemon.events("stopped")
            sup_state = [e.get("state") for e in daemon.events("supervisor")][-1]
            probe = await _second_controller_probe(session, sender, key, hil_epoch, m // 10 + 1)
            await asyncio.sleep(1.5)  # the probe's periods flushed to the record
            probed = await session.hil.control({"cmd": "status"})
    finally:
        sender.close()
    wall = time.monotonic() - wall0
    d_drop = Counter(_daemon_stopped_counters(session))
    h_drop = Counter(after["dropped"]) - Counter(before["dropped"])
    sent = sender.sent
    expect_daemon = {
        "bad_tag|missing_tag (unsigned, wrong key)": (
            d_drop["bad_tag"] + d_drop["missing_tag"],
            sent["d_unsigned"] + sent["d_wrong_key"],
        ),
        "stale|duplicate (replayed)": (d_drop["stale"] + d_drop["duplicate"], sent["d_replayed"]),
        "foreign_epoch (second live epoch)": (d_drop["foreign_epoch"], sent["d_second_epoch"]),
    }
    # a replayed command acking a current state is dropped as stale/duplicate or stale_ack
    expect_hil = {
        "bad_tag|missing_tag (unsigned, wrong key)": (
            h_drop["bad_tag"] + h_drop["missing_tag"],
            sent["h_unsigned"] + sent["h_wrong_key"],
        ),
        "stale|duplicate|stale_ack|awaiting_hold (replayed, stale ack)": (
            h_drop["stale"] + h_drop["duplicate"] + h_drop["stale_ack"] + h_drop["awaiting_hold"],
            sent["h_replayed"] + sent["h_stale_ack"],
        ),
        "foreign_ack": (h_drop["foreign_ack"], sent["h_foreign_ack"]),
    }
    tel = read_telemetry(session.telemetry())
    rows = session.rows()
    marker = (rows["u_boom"] == MARKER_U["boom"]) | (rows["u_arm"] == MARKER_U["arm"])
    forged_applied = int(marker.sum() + (rows["command_seq"] >= FORGED_SEQ).sum())
    probe["applied_periods"] = int(
        ((rows["u_boom"] == PROBE_U["boom"]) & (rows["u_arm"] == PROBE_U["arm"])).sum()
    )
    probe["refused"] = dict(Counter(probed["dropped"]) - Counter(after["dropped"]))
    leaks = _key_leaks(key, out, session)
    checks = [
        *(
            check(f"daemon counted {name}", f">= {want}", got, got >= want)
            for name, (got, want) in expect_daemon.items()
        ),
        *(
            check(f"HIL counted {name}", f">= {want}", got, got >= want)
            for name, (got, want) in expect_hil.items()
        ),
        check(
            "daemon accepted no forged state (telemetry epochs)",
            "only the HIL's",
            sorted({int(e) for e in tel["epoch"]} - {hil_epoch}),
            set(tel["epoch"]) == {hil_epoch},
        ),
        check(
            "HIL applied no forged drive (record)", "0 periods", forged_applied, forged_applied == 0
        ),
        check(
            "kernel dropped none of the forged datagrams",
            "0",
            [b - a for a, b in zip(kernel0, kernel1, strict=True)],
            kernel1 == kernel0,
        ),
        check(
            "session kept running (task running or done)",
            "running / done",
            sup_state,
            still_running and sup_state in ("running", "done"),
        ),
        check(
            "HIL applied no drive of a second live controller epoch (record)",
            "0 periods",
            probe["applied_periods"],
            probe["applied_periods"] == 0,
        ),
        check(
            "HIL counted the second controller's drives (foreign_controller, stale_ack)",
            f"= {probe['sent']}",
            sum(probe["refused"].values()),
            sum(probe["refused"].values()) >= probe["sent"],
        ),
        check("key bytes in no log / telemetry / record", "0 files", leaks, not leaks),
        clean_exit(session.exit_codes),
    ]
    return {
        "per_kind_sent": dict(sent),
        "seed": seed,
        "wall_s": round(wall, 2),
        "daemon_dropped": dict(d_drop),
        "hil_dropped_delta": dict(h_drop),
        "second_controller_epoch": probe,
        "checks": checks,
    }


def _key_leaks(key: bytes, out: Path, session: ClosedLoopSession) -> list[str]:
    """Files / streams (never the key file itself) containing the key raw or as hex."""
    needles = [key, key.hex().encode(), key.hex().upper().encode()]
    blobs = {
        f"{p.name}": p.read_bytes() for p in out.rglob("*") if p.is_file() and p.name != "link.key"
    }
    for i, proc in enumerate([session.hil, *session.daemons]):
        blobs[f"stderr:{proc.name}:{i}"] = proc.stderr_text().encode()
        blobs[f"stdout:{proc.name}:{i}"] = proc.stdout.encode()
    return sorted(name for name, blob in blobs.items() if any(n in blob for n in needles))


# --- 4. fuzzing --------------------------------------------------------------------------------


def _mutate(rng: random.Random, data: bytes, pool: list[bytes]) -> bytes:
    """One random mutation of `data`: bit flips, truncation, insertion, overwrite, splice."""
    b = bytearray(data)
    op = rng.randrange(5)
    if op == 0:
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    elif op == 1:
        del b[rng.randrange(len(b)) :]
    elif op == 2:
        i = rng.randrange(len(b) + 1)
        b[i:i] = rng.randbytes(rng.randint(1, 16))
    elif op == 3:
        i = rng.randrange(len(b))
        b[i] = rng.choice([0x00, 0x7F, 0x80, 0xC0, 0xC1, 0xCA, 0xCB, 0xD4, 0xDE, 0xDF, 0xFF])
    else:
        other = rng.choice(pool)
        b = b[: rng.randrange(len(b) + 1)] + other[rng.randrange(len(other)) :]
    return bytes(b)


def fuzz_datagrams(rng: random.Random, n: int, valid: list[bytes]) -> list[bytes]:
    """N fuzz datagrams: half random bytes, half mutations of `valid`."""
    result = []
    for i in range(n):
        if i % 2 == 0:
            result.append(rng.randbytes(rng.randint(0, 1300)))
        else:
            result.append(_mutate(rng, rng.choice(valid), valid))
    return result


def _decodes(data: bytes) -> bool:
    """Whether `data` is a valid unauthenticated datagram (the receiver may accept it)."""
    try:
        decode(data)
    except DecodeError:
        return False
    return True


FUZZ_BACKLOG = 32_768
"""bytes: the fuzzer waits while the receiver has more than this queued (a few ms of work).
A parser test, not a flood: an unpaced sender on a loaded machine had queued the cab's real
states behind enough fuzz that the daemon's link watchdog fired; the daemon then (rightly,
unauthenticated) followed a fuzz stream and latched a sensor fault on its mutated values."""


async def _drained(port: int) -> None:
    """Yield at least 1 ms, then until the socket at `port` holds <= FUZZ_BACKLOG bytes."""
    await udp_drained(port, FUZZ_BACKLOG)


async def fuzzing(out: Path, n: int = 10**6, seed: int = 0) -> dict[str, Any]:
    """Item 4 (module docstring): `n` fuzz datagrams to each of the daemon and the HIL."""
    out.mkdir(parents=True, exist_ok=True)
    rng = random.Random(seed)
    foreign = rng.randrange(1, 2**62)
    valid_states = [encode(_state(foreign, s, s * PERIOD)) for s in range(20)]
    valid_cmds = [encode(_drive(foreign, FORGED_SEQ + s, (foreign, s))) for s in range(20)]
    valid_cmds += [
        encode(CommandMessage(epoch=foreign, seq=s, t=0.0, ack=(foreign, s), mode=Mode.HOLD))
        for s in range(5)
    ]
    sender = _Sender()
    wall0 = time.monotonic()
    fuzz_wall: dict[str, float] = {}
    # strict=False: the flood may stall either process past the daemon's watchdog (reported
    # as daemon_link_lost); the item measures survival, not a reproducible run
    async with ClosedLoopSession(out, strict=False, task=long_task(100)) as session:
        daemon = session.daemons[0]
        await session.wait_for_state(daemon, "running")
        dport, hport = session.controller_port, session.hil.port
        before = await session.hil.control({"cmd": "status"})
        kernel0 = (_udp_drops(dport), _udp_drops(hport))
        chunk = 10_000  # generated in chunks: 10^6 datagrams of up to 1.3 kB do not fit memory
        decodable: Counter[str] = Counter()
        for target, port, valid in (("daemon", dport, valid_states), ("hil", hport, valid_cmds)):
            t0 = time.monotonic()
            for start in range(0, n, chunk):
                for j, data in enumerate(fuzz_datagrams(rng, min(chunk, n - start), valid)):
                    sender.sock.sendto(data, ("127.0.0.1", port))
                    sender.sent[target] += 1
                    decodable[target] += _decodes(data)
                    if j % 25 == 24:
                        await _drained(port)
            fuzz_wall[target] = round(time.monotonic() - t0, 2)
        await asyncio.sleep(1.0)
        mid = await session.hil.control({"cmd": "status"})
        await asyncio.sleep(1.0)
        after = await session.hil.control({"cmd": "status"})
        kernel1 = (_udp_drops(dport), _udp_drops(hport))
        alive = daemon.proc.returncode is None and session.hil.proc.returncode is None
        transitions = daemon.events("supervisor")
        sup_state = transitions[-1].get("state")
        link_lost = len(daemon.events("link lost: holding"))
    sender.close()
    wall = time.monotonic() - wall0
    d_drop = _daemon_stopped_counters(session)
    h_drop = Counter(after["dropped"]) - Counter(before["dropped"])
    kernel = [b - a for a, b in zip(kernel0, kernel1, strict=True)]
    d_counted, h_counted = sum(d_drop.values()), h_drop.total()
    # a fuzz datagram that decodes may pass (a foreign hold is always applied): not a drop
    d_valid, h_valid = decodable["daemon"], decodable["hil"]
    checks = [
        check("no crash: both processes alive after the fuzz", "alive", alive, alive),
        check(
            "no hang: the HIL still advances and applies commands",
            "> 0 periods in 1 s",
            int(after["k"]) - int(mid["k"]),
            int(after["k"]) > int(mid["k"]) and int(after["applied"]) > int(mid["applied"]),
        ),
        check(
            "valid traffic still answered: the daemon runs or finished the task",
            "running / done",
            sup_state if sup_state in ("running", "done") else _why(transitions[-1]),
            sup_state in ("running", "done"),
        ),
        check(
            "daemon: every fuzz datagram counted",
            f">= {n} - kernel drops {kernel[0]}",
            d_counted,
            d_counted >= n - kernel[0],
        ),
        check(
            "HIL: every fuzz datagram counted (but decodable ones)",
            f">= {n} - kernel drops {kernel[1]} - decodable {h_valid}",
            h_counted,
            h_counted >= n - kernel[1] - h_valid,
        ),
        clean_exit(session.exit_codes),
    ]
    return {
        "n_per_receiver": n,
        "seed": seed,
        "wall_s": round(wall, 2),
        "fuzz_wall_s": fuzz_wall,
        "daemon_dropped": d_drop,
        "hil_dropped_delta": dict(h_drop),
        "kernel_drops": kernel,
        "decodable": {"daemon": d_valid, "hil": h_valid},
        "supervisor": [_why(e) for e in transitions],
        "daemon_link_lost": link_lost,
        "checks": checks,
    }


# --- 5. graceful degradation over network levels -----------------------------------------------

DEGRADATION_LEVELS: dict[str, list[dict[str, Any]]] = {
    # the order is the run order: the first `size` levels run (quick: 0 % and 5 % random)
    "loss 0 %": [{"target": "link.both", "type": "intermittent", "probability": 0.0}],
    "loss 5 %": [{"target": "link.both", "type": "intermittent", "probability": 0.05}],
    "loss 2 %": [{"target": "link.both", "type": "intermittent", "probability": 0.02}],
    "loss 10 %": [{"target": "link.both", "type": "intermittent", "probability": 0.10}],
    "loss 20 %": [{"target": "link.both", "type": "intermittent", "probability": 0.20}],
    # Gilbert-Elliott: mean burst 1 / p_exit = 4 datagrams, stationary loss
    # p_enter / (p_enter + p_exit)
    "bursty 5 %": [
        {"target": "link.both", "type": "burst", "p_enter": round(0.25 * 5 / 95, 6), "p_exit": 0.25}
    ],
    "bursty 10 %": [
        {
            "target": "link.both",
            "type": "burst",
            "p_enter": round(0.25 * 10 / 90, 6),
            "p_exit": 0.25,
        }
    ],
    "delay 15 +- 10 ms": [
        {"target": "link.both", "type": "delayed", "delay": 0.015, "jitter": 0.010}
    ],
    "duplicate 5 %": [{"target": "link.both", "type": "duplicate", "probability": 0.05}],
    "reorder 3 % (75 ms)": [
        {"target": "link.both", "type": "reorder", "probability": 0.03, "hold": 0.075}
    ],
    "corrupt 2 % (3 bits)": [
        {"target": "link.both", "type": "garbage", "probability": 0.02, "bits": 3}
    ],
}
"""Network levels of item 5, both directions for the whole run (HIL fault scenario faults)."""
DEGRADATION_PATH = "simulation_circle"
GRACEFUL = {"loss 2 %": 1.5, "loss 5 %": 2.0}
"""Level -> the most its path and trajectory RMSE may be, as a multiple of loss 0 %'s."""
SAFE_END = {"done", "fault", "cab_fault"}


def _last_telemetry_mode(path: Path) -> str | None:
    """The `mode` of the telemetry's last row (drive / hold), None when it has none."""
    import csv  # noqa: PLC0415

    last = None
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            last = row["mode"]
    return last


def _slug(level: str) -> str:
    """A file name for `level`: ``loss 5 %`` -> ``loss-5``."""
    return re.sub(r"[^0-9a-z]+", "-", level.lower()).strip("-")


async def degradation(
    out: Path, size: int = len(DEGRADATION_LEVELS), seed: int = 0, controller: str = "hybrid"
) -> dict[str, Any]:
    """Item 5 (module docstring): the tuned `controller` at each network level."""
    from revnm_tools import evaluation  # noqa: PLC0415 (loads the machine and the models)

    out.mkdir(parents=True, exist_ok=True)
    spec = evaluation.load_controller(controller)
    levels = list(DEGRADATION_LEVELS)[:size]
    wall0 = time.monotonic()
    per: dict[str, dict[str, Any]] = {}
    for level in levels:
        slug = _slug(level)
        scenario = out / f"degradation-{slug}.yaml"
        scenario.write_text(
            yaml.safe_dump(
                {"description": f"{level}, both directions", "faults": DEGRADATION_LEVELS[level]},
                sort_keys=False,
            )
        )
        key = f"reliability-{slug}"
        evaluation.FAULTS[key] = scenario  # run_one takes a network condition by name
        try:
            result = await evaluation.run_one(
                spec,
                DEGRADATION_PATH,
                evaluation.PATHS[DEGRADATION_PATH],
                out / slug,
                faults=key,
                seed=seed,
            )
        finally:
            evaluation.FAULTS.pop(key, None)
        record = result.folder / "run.npy"
        rows = np.load(record) if record.exists() else np.empty(0)
        # held safely: the daemon's last tick commanded hold (its telemetry's last row)
        tel_path = result.folder / "telemetry-0.csv"
        last_mode = _last_telemetry_mode(tel_path) if tel_path.exists() else None
        lost = {
            d: int(rows[f"net_{d}_lost"][-1]) if rows.size else None for d in ("state", "command")
        }
        per[level] = {
            "scenario": scenario.name,
            "final_state": result.final_state,
            "last_mode": last_mode,
            "ok": result.ok,
            "error": result.error,
            "path_m": result.metrics.get("path"),
            "trajectory_m": result.metrics.get("trajectory"),
            "max_tip_error_m": result.metrics.get("max_tip_error"),
            "holds": result.metrics.get("holds"),
            "exit_codes": result.exit_codes,
            "attempts": result.attempts,
            "wall_s": round(result.wall_s, 2),
            "sim_s": float(rows["sim_time"][-1]) if rows.size else None,
            "lost": lost,
            "lockstep_timeouts": int(rows["lockstep_timeouts"][-1]) if rows.size else None,
        }
    wall = time.monotonic() - wall0
    safe = {
        lv: p["final_state"] == "done"
        or (p["final_state"] in SAFE_END and p["last_mode"] == "hold")
        for lv, p in per.items()
    }
    base = per.get("loss 0 %", {})
    checks = [
        check(
            "every run reached done or ended holding",
            "100 %",
            {lv: p["final_state"] for lv, p in per.items()},
            all(safe.values()),
        ),
        check(
            "no unhandled crash: every process exit 0",
            "exit 0",
            {lv: p["exit_codes"] for lv, p in per.items() if any(p["exit_codes"])} or "all 0",
            all(p["exit_codes"] and not any(p["exit_codes"]) for p in per.values()),
        ),
    ]
    for level, factor in GRACEFUL.items():
        if level not in per:
            continue
        p = per[level]
        ratios = {
            m: (p[f"{m}_m"] / base[f"{m}_m"] if p[f"{m}_m"] and base.get(f"{m}_m") else None)
            for m in ("path", "trajectory")
        }
        check_value = {m: None if r is None else round(r, 3) for m, r in ratios.items()}
        checks.append(
            check(
                f"RMSE at {level} within {factor}x of loss 0 %",
                f"<= {factor}",
                check_value,
                all(r is not None and r <= factor for r in ratios.values()),
            )
        )
    table = [
        f"{lv}: {p['final_state']}, path "
        + ("--" if p["path_m"] is None else f"{100 * p['path_m']:.2f} cm")
        + ", trajectory "
        + ("--" if p["trajectory_m"] is None else f"{100 * p['trajectory_m']:.2f} cm")
        for lv, p in per.items()
    ]
    return {
        "levels": per,
        "controller": spec.source,
        "path": DEGRADATION_PATH,
        "seed": seed,
        "wall_s": round(wall, 2),
        "summary": table,
        "checks": checks,
    }


# --- 6. one-hour soak ----------------------------------------------------------------------------

SOAK_LOSS = 0.02
"""Random datagram loss of the soak, both directions."""
SOAK_RSS_GROWTH = 0.01
"""Goal: the daemon's VmRSS grows by less than this fraction from warm-up to the end."""
SOAK_FULL_TICKS = 72_000
"""One simulated hour at 20 Hz; below this (quick) the memory check is reported, not held."""
_FALSE_TRIPS = {"fault", "cab_fault", "estop"}


def _vm_rss_kb(pid: int) -> int | None:
    """VmRSS of `pid` (kB) from /proc/<pid>/status; None when it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _telemetry_seq_modes(path: Path) -> tuple[list[int], Counter[str], list[float]]:
    """The `seq` of every telemetry row, the count of each `mode` and every `tick_us`
    (only what soak needs)."""
    import csv  # noqa: PLC0415

    seqs: list[int] = []
    modes: Counter[str] = Counter()
    tick_us: list[float] = []
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            seqs.append(int(row["seq"]))
            modes[row["mode"]] += 1
            tick_us.append(float(row["tick_us"]))
    return seqs, modes, tick_us


SOAK_NO_OVERRUN_TRIP: dict[str, Any] = {
    "tick_budget": PERIOD,
    "overrun_limit": 10_000,
    "overrun_window": 10_000,
    "tick_stall": 0.25,  # s: the link watchdog's; a longer stall is the session's BenchStallError
}
"""Daemon overrides that keep tick overruns from tripping within a soak (each is still counted,
and the tick times are reported): for a lockstep soak on a shared computer, where the wall-clock
time of a tick is the other processes' doing and the checks are about behaviour (the lockstep
cab waits for each answer, so a late one changes nothing of the run). The overrun
policy itself has its own tests (tests/core/test_control_overrun.py, the daemon's e2e test)."""


async def soak(
    out: Path,
    ticks: int = SOAK_FULL_TICKS,
    seed: int = 0,
    controller: str = "hybrid",
    *,
    overruns_trip: bool = True,
) -> dict[str, Any]:
    """Item 6 (module docstring): `ticks` periods of the tuned `controller`, 2 % loss.

    ``overruns_trip=False`` applies :data:`SOAK_NO_OVERRUN_TRIP` (the test suite's soak)."""
    from revnm_tools import evaluation  # noqa: PLC0415 (loads the machine and the models)

    out.mkdir(parents=True, exist_ok=True)
    spec = evaluation.load_controller(controller)
    scenario = out / "soak.yaml"
    scenario.write_text(
        yaml.safe_dump(
            {
                "description": f"soak: {100 * SOAK_LOSS:.0f} % random loss, both directions",
                "faults": [
                    {"target": "link.both", "type": "intermittent", "probability": SOAK_LOSS}
                ],
            },
            sort_keys=False,
        )
    )
    t_end = ticks * PERIOD
    t_warm = max(20.0, 0.1 * t_end)
    laps = int(t_end / 10.0) + 3  # 10 s per lap; the approach and ramps come first
    session = ClosedLoopSession(
        out,
        hil_args=("--scenario", str(scenario), "--seed", str(seed)),
        task=long_task(laps),
        controller=dict(spec.controller),
    )
    evaluation.patch_daemon_config(session.config, spec.daemon)
    if not overruns_trip:
        evaluation.patch_daemon_config(session.config, SOAK_NO_OVERRUN_TRIP)
    samples: list[tuple[float, int | None]] = []
    rss_warm = rss_end = None
    wall0 = time.monotonic()
    async with session:
        daemon = session.daemons[0]
        pid = daemon.proc.pid
        await session.wait_for_state(daemon, "running")
        await wait_sim_time(session, t_warm, timeout=60 + t_warm)
        rss_warm = _vm_rss_kb(pid)
        samples.append((t_warm, rss_warm))
        t_next, step = t_warm, max(60.0, (t_end - t_warm) / 20)
        while t_next + step < t_end:
            t_next += step
            await wait_sim_time(session, t_next, timeout=60 + step)
            samples.append((t_next, _vm_rss_kb(pid)))
        await wait_sim_time(session, t_end, timeout=60 + t_end)
        rss_end = _vm_rss_kb(pid)
        samples.append((t_end, rss_end))
        sim_wall = time.monotonic() - wall0
    wall = time.monotonic() - wall0
    rows = session.rows()
    stopped = daemon.events("stopped")
    counters = stopped[-1].get("counters", {}) if stopped else {}
    accepted = int(counters.get("sent.drive", 0)) + int(counters.get("sent.hold", 0))
    accepted -= int(counters.get("supervisor_error", 0))  # answered, but no tick record
    seqs, modes, tick_us = _telemetry_seq_modes(session.telemetry())
    ticks_ms = np.asarray(tick_us) / 1e3
    sent_seqs = set(rows["seq"][rows["sent"] == 1].tolist())
    unknown = [s for s in seqs if s not in sent_seqs]
    # the HIL's view over the seqs both saw (the daemon starts after the HIL and stops before
    # it; the record's last chunk may be unwritten): states sent minus those the network lost,
    # minus those the daemon's link dropped, should be the telemetry's rows
    link_dropped = dict(stopped[-1].get("link_dropped", {})) if stopped else {}
    lo, hi = (
        (min(seqs), min(max(seqs), int(rows["seq"][rows["sent"] == 1].max()))) if seqs else (0, -1)
    )
    in_range = (rows["sent"] == 1) & (rows["seq"] >= lo) & (rows["seq"] <= hi)
    k = np.flatnonzero(in_range)
    # lost within the range: the counter after its last period less the one before its first
    # (none before period 0: lockstep now starts its clock with the daemon's first answer)
    before = int(rows["net_state_lost"][k[0] - 1]) if k.size and k[0] > 0 else 0
    net_lost = int(rows["net_state_lost"][k[-1]]) - before if k.size else 0
    hil_delivered = int(in_range.sum()) - net_lost
    tel_in_range = sum(lo <= s <= hi for s in seqs)
    tel_dropped = stopped[-1].get("telemetry_dropped") if stopped else None
    transitions = daemon.events("supervisor")
    trips = [e for e in transitions if e.get("state") in _FALSE_TRIPS]
    left_running = [
        e
        for e in transitions
        if e.get("previous") == "running" and e.get("state") not in {"done", *_FALSE_TRIPS}
    ]
    log_text = daemon.stderr_text()
    problems = [
        e
        for e in daemon.logs
        if e.get("level") in ("error", "critical") or "exception" in e or "exc_info" in e
    ]
    tracebacks = log_text.count("Traceback")
    growth = None if not (rss_warm and rss_end) else (rss_end - rss_warm) / rss_warm
    full = ticks >= SOAK_FULL_TICKS
    checks = [
        check(
            f"daemon VmRSS growth from warm-up ({t_warm:.0f} s) to the end"
            + ("" if full else " (reported; quick size not held)"),
            f"< {100 * SOAK_RSS_GROWTH:.0f} %",
            None if growth is None else f"{100 * growth:+.2f} % ({rss_warm} -> {rss_end} kB)",
            growth is not None and (growth < SOAK_RSS_GROWTH or not full),
        ),
        check(
            "telemetry: one row per accepted state (daemon counters)",
            f"{accepted} rows, 0 dropped",
            f"{len(seqs)} rows, {tel_dropped} dropped",
            bool(stopped) and len(seqs) == accepted and tel_dropped == 0,
        ),
        check(
            "telemetry: seqs unique, each a state the HIL sent",
            "0 duplicates, 0 unknown",
            f"{len(seqs) - len(set(seqs))} duplicates, {len(unknown)} unknown",
            len(seqs) == len(set(seqs)) and not unknown,
        ),
        check(
            "telemetry rows vs the HIL's states sent - lost - daemon link drops (same seqs)",
            f"{hil_delivered} - {sum(link_dropped.values())} (+- 2)",
            tel_in_range,
            abs(hil_delivered - sum(link_dropped.values()) - tel_in_range) <= 2,
        ),
        check(
            "no unhandled exception / error in the daemon log",
            "0",
            f"{len(problems)} error lines, {tracebacks} tracebacks",
            not problems and not tracebacks,
        ),
        check(
            "no false trip (no fault / cab_fault / estop, running left only for done)",
            "0",
            [(e.get("previous"), e.get("state"), e.get("input")) for e in trips + left_running][
                :10
            ],
            not trips and not left_running,
        ),
        clean_exit(session.exit_codes),
    ]
    return {
        "ticks": ticks,
        "overruns_trip": overruns_trip,
        "sim_s": float(rows["sim_time"][-1]),
        "loss": SOAK_LOSS,
        "seed": seed,
        "laps": laps,
        "wall_s": round(wall, 2),
        "periods_per_wall_s": round(rows.size / sim_wall, 1),
        "rss_kb": {"warm_up": rss_warm, "end": rss_end, "growth": growth, "samples": samples},
        "telemetry_rows": len(seqs),
        "telemetry_modes": dict(modes),
        # a tick beyond the daemon's budget (20 ms) is a tick_overrun fault (a trip)
        "tick_ms": {
            "median": float(np.median(ticks_ms)) if seqs else None,
            "p99.9": float(np.percentile(ticks_ms, 99.9)) if seqs else None,
            "max": float(ticks_ms.max()) if seqs else None,
            "over_10_ms": int((ticks_ms > 10.0).sum()),
        },
        "accepted_states": accepted,
        "hil_delivered_states": hil_delivered,
        "lost": {d: int(rows[f"net_{d}_lost"][-1]) for d in ("state", "command")},
        "lockstep_timeouts": int(rows["lockstep_timeouts"][-1]),
        "daemon_counters": counters,
        "link_dropped": link_dropped,
        "telemetry_rows_in_hil_range": tel_in_range,
        "supervisor_transitions": [(e.get("previous"), e.get("state")) for e in transitions],
        "checks": checks,
    }


# --- campaign and report -----------------------------------------------------------------------

SIZES = {  # (full, quick)
    "link_loss": (1000, 12),
    "kill": (5, 1),
    "auth": (500, 40),
    "fuzz": (10**6, 10**4),
    "degradation": (len(DEGRADATION_LEVELS), 2),
    "soak": (SOAK_FULL_TICKS, 2_000),
    "faults": (len(machine_faults.CASES), len(machine_faults.QUICK_CASES)),
    "model": (1, 1),  # one run of every case (model_faults: the size is not used)
}
ITEMS: dict[str, Callable[[Path, int, int], Awaitable[dict[str, Any]]]] = {
    "link_loss": link_loss,
    "kill": kill_restart,
    "auth": authentication,
    "fuzz": fuzzing,
    "degradation": degradation,
    "soak": soak,
    "faults": machine_faults.machine_faults,
    "model": model_faults.model_faults,
}


CONTROLLER_ITEMS = ("degradation", "soak", "faults", "model")
"""Items that run a tuned controller (``--controller``, default the shipped ``hybrid``); the
link items (1-4) run the shipped daemon configuration: they test the link, not the law."""


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version  # noqa: PLC0415

    result = {"python": sys.version.split()[0], "platform": platform.platform()}
    for name in ("revnm", "revnm-hil", "revnm-daemon", "revnm-tools", "numpy", "msgpack"):
        with contextlib.suppress(PackageNotFoundError):  # not every package is installed
            result[name] = version(name)
    return result


async def run_campaign(
    out: Path,
    *,
    quick: bool = False,
    only: list[str] | None = None,
    seed: int = 0,
    controller: str = "hybrid",
) -> dict[str, Any]:
    """Run the selected items into `out` and write report.json / report.md there; the items
    of :data:`CONTROLLER_ITEMS` run the tuned `controller`."""
    # absolute: the daemon resolves a config's paths (key_file, model) against the config's
    # folder, so a relative --out would be applied twice
    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {
        "seed": seed,
        "quick": quick,
        "controller": controller,
        "versions": _versions(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "items": {},
    }
    wall0 = time.monotonic()
    for name in only or list(ITEMS):
        size = SIZES[name][1 if quick else 0]
        t0 = time.monotonic()
        try:
            if name in CONTROLLER_ITEMS:
                result = await ITEMS[name](out / name, size, seed, controller)
            else:
                result = await ITEMS[name](out / name, size, seed)
        except Exception as exc:  # an item failing is a result, not the end of the campaign
            result = {
                "error": repr(exc),
                "checks": [check("item ran to the end", "no error", repr(exc)[:200], False)],
            }
        result["item_wall_s"] = round(time.monotonic() - t0, 2)
        report["items"][name] = result
    report["wall_s"] = round(time.monotonic() - wall0, 2)
    report["passed"] = all(c["passed"] for r in report["items"].values() for c in r["checks"])
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str))
    (out / "report.md").write_text(markdown(report))
    return report


def markdown(report: dict[str, Any]) -> str:
    """The report's table: item, check, goal, measured, pass/fail."""
    lines = [
        f"# Reliability campaign (seed {report['seed']}, "
        f"{'quick' if report['quick'] else 'full'}, controller "
        f"{report.get('controller', 'hybrid')}, {report['wall_s']:.0f} s)",
        "",
        "| item | check | goal | measured | result |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, result in report["items"].items():
        for c in result["checks"]:
            value = str(c["value"]).replace("|", "/")
            if len(value) > 80:
                value = value[:77] + "..."
            lines.append(
                f"| {name} | {c['name']} | {c['goal']} | {value} | "
                f"{'pass' if c['passed'] else '**FAIL**'} |"
            )
    findings = [(n, f) for n, r in report["items"].items() for f in r.get("findings", [])]
    lines += [""] * bool(findings) + [f"- finding ({n}): {f}" for n, f in findings]
    ll = report["items"].get("link_loss", {}).get("latency_s")
    if ll and ll.get("n"):
        lines += [
            "",
            f"link loss latency to neutral, s: min {ll['min']:.3f}, median "
            f"{ll['median']:.3f}, p99 {ll['p99']:.3f}, max {ll['max']:.3f} (n {ll['n']})",
        ]
    lines += machine_faults.markdown_cases(report["items"].get("faults", {}).get("cases", {}))
    walls = ", ".join(f"{n} {r.get('item_wall_s', 0):.0f} s" for n, r in report["items"].items())
    lines += ["", f"wall time per item: {walls}", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """CLI: run the campaign, print the Markdown table; exit 1 if any check failed."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="CI size (about a minute)")
    parser.add_argument("--only", nargs="+", choices=list(ITEMS), help="items to run")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    parser.add_argument("--out", type=Path, default=None, help="folder for report and runs")
    parser.add_argument(
        "--controller",
        default="hybrid",
        help="tuned controller of items 5-8: a name in daemon/revnm_daemon/configs/tuned "
        "(hybrid, hybrid_damped, ...) or a path to a tuned file",
    )
    args = parser.parse_args(argv)
    try:
        from revnm_tools.evaluation import load_controller  # noqa: PLC0415 (loads models)

        load_controller(args.controller)
    except (OSError, ValueError) as error:
        parser.error(f"--controller {args.controller}: {error}")
    out = args.out or Path(tempfile.mkdtemp(prefix="revnm-reliability-"))
    campaign = run_campaign(
        out, quick=args.quick, only=args.only, seed=args.seed, controller=args.controller
    )
    report = asyncio.run(campaign)
    print(markdown(report))
    print(f"report.json, report.md and the runs in {out}")
    sys.exit(0 if report["passed"] else 1)


if __name__ == "__main__":
    main()
