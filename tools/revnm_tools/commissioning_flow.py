"""The commissioning flow, step by step, as the commands a user runs (docs/NEW_MACHINE.md).

describe -> identify -> collect -> train -> export -> tune -> evaluate. Every step is one of the
project's commands run as a subprocess, exactly as docs/NEW_MACHINE.md writes it, against one
cab at ``HOST:PORT``; each writes the file the next one reads, in one work folder:

    WORK/identify/             probe telemetry          (revnm-identify run)
    WORK/commissioning.yaml    what identification measured   (revnm-identify analyse)
    WORK/daemon.yaml           the user's daemon config + machine + commissioning (+ model)
    WORK/data/                 closed-loop telemetry, manifest.json    (revnm-collect --cab)
    WORK/model/                checkpoint and training report          (tools/train.py --telemetry)
    WORK/models/<machine>.onnx the deployed model                      (tools/export_onnx.py)
    WORK/tuned/                one tuned controller file per kind       (tools/tune_gains.py --cab)
                               (a damped variant: --start tuned, from its kind's file there)
    WORK/evaluation/           Table 2 on the machine                  (revnm-evaluate --cab)

On the bench (no ``--cab``) the flow starts the cab itself: one ``revnm-hil`` in lockstep on
free loopback ports, emulating the machine from its own copy of the description; the
controller side is given a copy of the description with the ``plant`` section removed, so no
step can lean on the emulator's truth. `run_flow` returns (and ``flow.json`` records) every
step's command line, exit code, wall time and log file; a step that fails ends the flow with
that step named. The benchmark (``tools/bench_commissioning.py``) and the end-to-end test use
this module; a user runs the same commands one by one.
"""

from __future__ import annotations

import asyncio
import json
import shlex
import socket
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from revnm.machine import load_machine
from revnm_tools.tuning import parent_of

ROOT = Path(__file__).parents[2]
SHIPPED_DAEMON = ROOT / "daemon/revnm_daemon/configs/daemon.yaml"
CONTROLLERS = ("pd", "pd_compensated", "hybrid")
"""Every controller the flow tunes and evaluates, in Table 2's order."""


@dataclass(frozen=True)
class Budgets:
    """How much machine time each step may use (simulated time on the bench)."""

    collect_hours: float = 1.9  #: h of spline task time (approach and arming add ~4 %)
    session_minutes: float = 10.0  #: min per collection session
    train_seconds: float = 540.0  #: s of training (wall clock, this computer)
    tune_minutes: float = 30.0  #: machine min per controller
    sampler: str = "sobol"  #: tools/tune_gains.py --sampler (the default: see revnm_tools.tuning)
    tune_evaluations: int = 100_000  #: at most this many closed-loop evaluations, too
    evaluate_paths: tuple[str, ...] = ()  #: revnm-evaluate --paths (none: all of them)
    seed: int = 0

    @classmethod
    def quick(cls) -> Budgets:
        """The CI size: minutes in all."""
        return cls(
            collect_hours=0.03, session_minutes=3.0, train_seconds=5.0, tune_minutes=1.0,
            tune_evaluations=1, evaluate_paths=("simulation_circle",),
        )  # fmt: skip


@dataclass
class StepResult:
    name: str
    argv: list[str]
    exit_code: int
    wall_s: float
    log: str
    outputs: dict[str, str] = field(default_factory=dict)


class StepFailedError(RuntimeError):
    """A step of the flow exited non-zero; its log says why."""

    def __init__(self, step: StepResult) -> None:
        tail = Path(step.log).read_text(errors="replace")[-3000:] if step.log else ""
        super().__init__(
            f"step {step.name!r} exited {step.exit_code}: {shlex.join(step.argv)}\n{tail}"
        )
        self.step = step


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def lockstep_bench_overrides(period: float) -> dict[str, Any]:
    """What the daemon config changes against a lockstep bench cab (seconds). That cab waits
    for each answer (up to its lockstep wait, 1 s) and runs its own watchdog on simulated
    time, so wall-clock delays that a loaded workstation adds cost the simulated machine
    nothing. Overruns are then counted against the sampling period, a stall is a tick of half
    a second, only half the ticks of a second late is a fault, and the daemon's link watchdog
    (wall clock) waits 2 s as the bench sessions' do (revnm_tools.closed_loop): what still
    means a daemon or a cab that stopped. A real cab keeps the user's config (the shipped
    one: 20 ms budget, the period a stall, 3 overruns in 20 ticks, 250 ms watchdog)."""
    return {
        "tick_budget": period, "tick_stall": 0.5, "overrun_limit": 10, "overrun_window": 20,
        "watchdog": 2.0,
    }  # fmt: skip


def controller_copy(machine_file: Path, out: Path) -> Path:
    """The description as the controller side gets it: without the emulator's `plant` truth."""
    data = yaml.safe_load(machine_file.read_text(encoding="utf-8"))
    data.pop("plant", None)
    out.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return out


def tool(name: str) -> list[str]:
    """argv prefix of one of the project's commands, in this interpreter's environment."""
    scripts = Path(sys.executable).parent
    return [str(scripts / name)]


def script(path: str) -> list[str]:
    return [sys.executable, str(ROOT / path)]


class Flow:
    """One run of the flow into `work` against `cab` (``HOST:PORT``); see the module docstring."""

    def __init__(
        self,
        work: Path,
        machine: Path,
        *,
        cab: str,
        listen: str,
        budgets: Budgets,
        base_config: Path = SHIPPED_DAEMON,
        controllers: Sequence[str] = CONTROLLERS,
        overrides: dict[str, Any] | None = None,
    ) -> None:
        # absolute: every step runs with the work folder as its working directory
        self.work = work.resolve()
        self.machine = machine.resolve()
        self.cab = cab
        self.listen = listen
        self.budgets = budgets
        self.base_config = base_config.resolve()
        self.controllers = tuple(controllers)
        for n, kind in enumerate(self.controllers):
            parent = parent_of(kind)
            if parent is not None and parent not in self.controllers[:n]:
                raise ValueError(
                    f"controllers: {kind} starts from the tuned gains of {parent}: "
                    f"list {parent} before it"
                )
        self.overrides = dict(overrides or {})
        self.steps: list[StepResult] = []
        (work / "logs").mkdir(parents=True, exist_ok=True)

    # -- files the steps hand on -----------------------------------------------------------
    @property
    def commissioning(self) -> Path:
        return self.work / "commissioning.yaml"

    @property
    def daemon_config(self) -> Path:
        return self.work / "daemon.yaml"

    @property
    def machine_name(self) -> str:
        return load_machine(self.machine).name

    @property
    def model(self) -> Path:
        return self.work / "models" / f"{self.machine_name}.onnx"

    def tuned(self, kind: str) -> Path:
        return self.work / "tuned" / f"{kind}.yaml"

    def write_daemon_config(self, *, model: bool) -> Path:
        """The user's daemon config with the machine, the commissioning file and (after the
        export) the model: what docs/NEW_MACHINE.md has the user write by hand."""
        data = yaml.safe_load(self.base_config.read_text(encoding="utf-8"))
        data["machine"] = str(self.machine.resolve())
        data["cab"] = self.cab
        data["listen"] = self.listen
        data["commissioning"] = str(self.commissioning.resolve())
        data["model"] = str(self.model.resolve()) if model else "none"
        self.daemon_config.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
        return self.daemon_config

    # -- running one command ---------------------------------------------------------------
    async def step(self, name: str, argv: list[str], timeout: float, **outputs: Path) -> StepResult:
        log = self.work / "logs" / f"{len(self.steps):02d}-{name}.log"
        start = time.monotonic()
        with log.open("wb") as out:
            out.write(f"$ {shlex.join(argv)}\n".encode())
            out.flush()
            proc = await asyncio.create_subprocess_exec(
                *argv, stdin=asyncio.subprocess.DEVNULL, stdout=out, stderr=out, cwd=self.work
            )
            try:
                code = await asyncio.wait_for(proc.wait(), timeout)
            except TimeoutError:
                proc.kill()
                await proc.wait()
                code = -9
        result = StepResult(
            name, argv, code, time.monotonic() - start, str(log),
            {k: str(v) for k, v in outputs.items()},
        )  # fmt: skip
        self.steps.append(result)
        self.save()
        if code != 0:
            raise StepFailedError(result)
        return result

    def save(self) -> None:
        data = {
            "machine": str(self.machine),
            "cab": self.cab,
            "listen": self.listen,
            "budgets": asdict(self.budgets),
            "controllers": list(self.controllers),
            "steps": [asdict(s) for s in self.steps],
        }
        (self.work / "flow.json").write_text(json.dumps(data, indent=2))

    @classmethod
    def load(cls, work: Path) -> Flow:
        """A flow run before, from its ``flow.json`` (to report on it again)."""
        data = json.loads((work / "flow.json").read_text())
        flow = cls(
            work, Path(data["machine"]), cab=data["cab"], listen=data["listen"],
            budgets=Budgets(**{**data["budgets"],
                               "evaluate_paths": tuple(data["budgets"]["evaluate_paths"])}),
            controllers=data["controllers"],
        )  # fmt: skip
        flow.steps = [StepResult(**s) for s in data["steps"]]
        return flow

    def cab_args(self) -> list[str]:
        return ["--cab", self.cab, "--listen", self.listen]

    def write_base_config(self) -> Path:
        """The user's first daemon config for a new machine (docs/NEW_MACHINE.md step 1): the
        given one with the manufacturer's PD, which needs nothing identified."""
        data = yaml.safe_load(self.base_config.read_text(encoding="utf-8"))
        controller = data["control"]["controller"]
        data["control"]["controller"] = {
            "kind": "pd", "kp": controller["kp"], "kd": controller["kd"]
        }  # fmt: skip
        data.update(self.overrides)
        path = self.work / "base-daemon.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
        self.base_config = path
        return path

    # -- the flow ------------------------------------------------------------------------
    async def run(self) -> list[StepResult]:
        b = self.budgets
        m = str(self.machine)
        self.write_base_config()
        await self.step(
            "describe",
            [*tool("revnm-daemon"), "--config", str(self.base_config), "--machine", m,
             "--print-config"],
            120,
        )  # fmt: skip
        await self.step(
            "identify-run",
            [*tool("revnm-identify"), "run", *self.cab_args(), "--machine", m,
             "--base-config", str(self.base_config), "--out", str(self.work / "identify")],
            3600, telemetry=self.work / "identify",
        )  # fmt: skip
        await self.step(
            "identify-analyse",
            [*tool("revnm-identify"), "analyse", str(self.work / "identify"), "--machine", m,
             "--out", str(self.commissioning)],
            600, commissioning=self.commissioning,
        )  # fmt: skip
        self.write_daemon_config(model=False)
        await self.step(
            "check-config",
            [*tool("revnm-daemon"), "--config", str(self.daemon_config), "--print-config"],
            120,
        )  # fmt: skip
        await self.step(
            "collect",
            [*tool("revnm-collect"), *self.cab_args(), "--machine", m,
             "--commissioning", str(self.commissioning),
             "--base-config", str(self.daemon_config), "--out", str(self.work / "data"),
             "--hours", str(b.collect_hours), "--session-minutes", str(b.session_minutes),
             "--seed", str(b.seed), "--acknowledge", "auto", "--quiet"],
            4 * 3600, data=self.work / "data",
        )  # fmt: skip
        prefix = self.work / "model" / self.machine_name
        prefix.parent.mkdir(parents=True, exist_ok=True)
        await self.step(
            "train",
            [*script("tools/train.py"), "--telemetry", str(self.work / "data"), "--machine", m,
             "--commissioning", str(self.commissioning), "--time-budget", str(b.train_seconds),
             "--seed", str(b.seed), "--ceiling", "--out", str(prefix)],
            4 * b.train_seconds + 900, checkpoint=prefix.with_suffix(".pt"),
        )  # fmt: skip
        await self.step(
            "export",
            [*script("tools/export_onnx.py"), "--checkpoint", str(prefix.with_suffix(".pt")),
             "--out", str(self.model.parent)],
            600, model=self.model,
        )  # fmt: skip
        self.write_daemon_config(model=True)
        (self.work / "tuned").mkdir(exist_ok=True)
        for kind in self.controllers:
            # a variant (damped, contour: revnm_tools.tuning.parent_of) starts from its
            # parent's gains as tuned on this machine a step before (the extra search is its
            # option alone): from the shipped 39 t gains its larger box was a worse search at
            # equal budget
            warm = ["--start", "tuned"] if parent_of(kind) is not None else []
            await self.step(
                f"tune-{kind}",
                [*script("tools/tune_gains.py"), kind, *warm, *self.cab_args(), "--machine", m,
                 "--base-config", str(self.daemon_config),
                 "--commissioning", str(self.commissioning),
                 "--budget", str(b.tune_evaluations), "--budget-minutes", str(b.tune_minutes),
                 "--sampler", b.sampler, "--seed", str(b.seed),
                 "--out-dir", str(self.tuned(kind).parent),
                 "--work", str(self.work / "tuning")],
                4 * 3600, tuned=self.tuned(kind),
            )  # fmt: skip
        await self.step(
            "evaluate",
            [*tool("revnm-evaluate"), *self.cab_args(), "--machine", m,
             "--base-config", str(self.daemon_config),
             "--commissioning", str(self.commissioning),
             "--controllers", *(str(self.tuned(k)) for k in self.controllers),
             *(["--paths", *b.evaluate_paths] if b.evaluate_paths else []),
             "--seed", str(b.seed), "--out", str(self.work / "evaluation")],
            4 * 3600, report=self.work / "evaluation" / "report.json",
        )  # fmt: skip
        return self.steps


async def run_on_bench(
    work: Path,
    machine: Path,
    budgets: Budgets,
    *,
    seed: int = 0,
    controllers: Sequence[str] = CONTROLLERS,
) -> Flow:
    """The flow against a lockstep ``revnm-hil`` emulating `machine` (the HIL reads the whole
    description; every step gets the copy without `plant`)."""
    from revnm_hil.harness import HilProcess  # noqa: PLC0415 (the bench only)

    work.mkdir(parents=True, exist_ok=True)
    controller_side = controller_copy(machine, work / f"{load_machine(machine).name}.yaml")
    listen = f"127.0.0.1:{_free_udp_port()}"
    hil = HilProcess(
        "--machine", str(machine), "--bind", "127.0.0.1:0", "--controller", listen,
        "--control", "127.0.0.1:0", "--pacing", "lockstep", "--operator-enable",
        "--seed", str(seed), "--stats-interval", "0",
    )  # fmt: skip
    await hil.start()
    flow = Flow(
        work, controller_side, cab=f"127.0.0.1:{hil.port}", listen=listen, budgets=budgets,
        controllers=controllers,
        overrides=lockstep_bench_overrides(load_machine(machine).sampling_period),
    )  # fmt: skip
    try:
        await flow.run()
    finally:
        await hil.stop()
        (work / "logs" / "hil.log").write_text(hil.stderr_text())
    return flow


def load_json(path: Path) -> Any:
    return json.loads(path.read_text())
