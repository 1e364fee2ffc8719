"""revnm-evaluate against a cab somebody else runs (``--cab``): a lockstep revnm-hil started
by the test on loopback, one revnm-daemon per run, results from the daemon's telemetry; and
the paths placed in each shipped machine's workspace."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest
import yaml

from revnm.commissioning import Commissioning, JointCommissioning, save_commissioning
from revnm.control.trajectory import EXPERIMENT_CIRCLE, SIMULATION_CIRCLE
from revnm.machine import available_machines, load_machine
from revnm_hil.harness import HilProcess
from revnm_tools import evaluation as ev
from revnm_tools.closed_loop import SHIPPED, _free_udp_port


@contextlib.asynccontextmanager
async def running_cab(*args: str) -> AsyncIterator[tuple[HilProcess, list[str]]]:
    """A lockstep revnm-hil on loopback (ephemeral ports) with operator enable held, and the
    ``--cab`` / ``--listen`` options that reach it."""
    listen = _free_udp_port()
    hil = HilProcess(
        "--bind", "127.0.0.1:0", "--controller", f"127.0.0.1:{listen}", "--control",
        "127.0.0.1:0", "--pacing", "lockstep", "--operator-enable",
        "--stats-interval", "0", *args,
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


@pytest.mark.parametrize("name", available_machines())
def test_workspace_paths_lie_inside_the_soft_limits(name: str) -> None:
    ctx = ev.MachineContext.load(name)
    paths = ev.workspace_paths(ctx)
    assert list(paths) == list(ev.PATHS)  # the same names as the bench's
    lo, hi = ctx.kin.soft_joint_limits()
    for path, cfg in paths.items():
        task = ev.build_task(cfg, ctx)  # the daemon's own checks (soft limits, reach)
        q = np.array([task.sample(float(s)).q for s in np.linspace(0.0, task.duration, 400)])
        inside = np.minimum(q - lo, hi - q) / (hi - lo)
        assert inside.min() >= ev.WORKSPACE_MARGIN - 1e-3, (name, path, inside.min())
    reach = float(np.sum(ctx.kin.link_length[:2]))
    assert paths["simulation_circle"]["radius"] == pytest.approx(reach / 10.1, abs=1e-3)


def test_on_the_39t_the_workspace_circles_are_the_papers() -> None:
    paths = ev.workspace_paths(ev.default_context())
    for key, preset in (("simulation_circle", SIMULATION_CIRCLE),
                        ("experiment_circle", EXPERIMENT_CIRCLE)):  # fmt: skip
        np.testing.assert_allclose(paths[key]["center"], preset["center"], atol=0.01)
        assert paths[key]["radius"] == pytest.approx(1.0, abs=0.005)
    # without --cab the bench keeps the shipped paths exactly
    assert ev.paths_for(ev.default_context(), workspace=False) is ev.PATHS


def test_the_start_rule_reads_the_commissioned_angle_resolution(tmp_path: Path) -> None:
    """The evaluation's boom-start threshold comes from the commissioning file when given
    (never from the plant section); without one, the description-only default."""
    machine = load_machine()
    joint = JointCommissioning(dead_zone=(-0.1, 0.1), rate_at_full=(-0.3, 0.3),
                               start_delay=(0.3, 0.3), angle_noise=2e-4, angle_quantum=5e-4,
                               pressure_range=(1e5, 2e7))  # fmt: skip
    path = save_commissioning(
        Commissioning(machine.name, machine.digest, "2026-12-17T10:00:00Z",
                      dict.fromkeys(machine.joint_names, joint)),
        tmp_path / "commissioning.yaml",
    )  # fmt: skip
    ctx = ev.MachineContext.load(machine.name, path)
    assert ctx.angle_quantum == dict.fromkeys(machine.joint_names, 5e-4)
    assert ev.default_context().angle_quantum["boom"] != 5e-4


def test_another_machine_needs_a_cab(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        ev.main(["--commissioning", "x.yaml", "--controllers", "pd"])
    assert exc.value.code == 2 and "need --cab" in capsys.readouterr().err


def test_a_cab_that_never_arms_gives_an_empty_report_and_exit_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A cab port where nobody answers: the session stops on the arm timeout before its first
    run; the report says so (no runs) instead of a traceback, and the exit code is 1."""
    import socket  # noqa: PLC0415

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        port = silent.getsockname()[1]
        out = tmp_path / "out"
        code = ev.main(["--cab", f"127.0.0.1:{port}", "--listen", "127.0.0.1:0",
                        "--machine", "excavator-39t", "--controllers", "pd", "--paths", "line",
                        "--arm-timeout", "1", "--out", str(out)])  # fmt: skip
    assert code == 1
    assert json.loads((out / "report.json").read_text())["runs"] == []
    assert "not armed within 1 s" in capsys.readouterr().out


async def test_evaluate_against_a_cab_from_the_daemons_telemetry(tmp_path: Path) -> None:
    """One short path, one controller, through --cab: finite eq 33 numbers computed from the
    daemon's telemetry (the cab keeps no record here: there is none to read)."""
    out = tmp_path / "out"
    async with running_cab() as (_, cab):
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "revnm_tools.evaluation", *cab, "--controllers", "pd",
            "--paths", "line", "--out", str(out), "--base-config",
            str(busy_machine_config(tmp_path)),
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
        )  # fmt: skip
        output, _ = await proc.communicate()
    assert proc.returncode == 0, output.decode(errors="replace")
    report = json.loads((out / "report.json").read_text())
    (run,) = report["runs"]
    assert run["ok"] and run["final_state"] == "done" and run["faults"] == "cab", run
    m = run["metrics"]
    assert all(math.isfinite(m[k]) for k in ("path", "trajectory", "max_tip_error"))
    assert 0.0 < m["path"] <= m["trajectory"] < 0.5 and m["rows"] > 40
    assert 6.0 < run["machine_s"] < 60.0  # the telemetry's t span: approach + 6 s line
    folder = Path(run["folder"])
    assert (folder / "telemetry-0.csv").exists() and not (folder / "run.npy").exists()
    assert report["paths"]["line"] == ev.workspace_paths(ev.default_context())["line"]
    assert report["machine"]["name"] == "excavator-39t"
    assert "line" in (out / "table.md").read_text()
    assert (out / "cartesian-line.png").stat().st_size > 1000
