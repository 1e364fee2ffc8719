"""The shipped systemd unit: valid for systemd, and hardened to an exposure of 2.5 or less."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

UNIT = Path(__file__).parents[2] / "systemd" / "revnm-daemon.service"

pytestmark = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed"
)


def _offline_copy(tmp_path: Path) -> Path:
    # verify checks that ExecStart exists on this machine: point it at a binary that does
    text = UNIT.read_text().replace("/opt/revnm/venv/bin/revnm-daemon", "/bin/true")
    copy = tmp_path / UNIT.name
    copy.write_text(text)
    return copy


def test_unit_verifies(tmp_path: Path) -> None:
    unit = _offline_copy(tmp_path)
    result = subprocess.run(
        ["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, check=False
    )
    problems = [
        line
        for line in (result.stdout + result.stderr).splitlines()
        if UNIT.name in line or "Unknown" in line or "Invalid" in line
    ]
    assert result.returncode == 0 and not problems, problems


def test_unit_exposure_at_most_2_5(tmp_path: Path) -> None:
    unit = _offline_copy(tmp_path)
    result = subprocess.run(
        ["systemd-analyze", "security", "--offline=true", str(unit)],
        capture_output=True,
        text=True,
        check=False,
    )
    match = re.search(r"Overall exposure level for \S+: ([0-9.]+)", result.stdout)
    assert match, result.stdout[-2000:] + result.stderr
    assert float(match.group(1)) <= 2.5


def test_unit_is_notify_with_watchdog_and_restart() -> None:
    text = UNIT.read_text()
    for line in ("Type=notify", "WatchdogSec=", "Restart=on-failure", "NoNewPrivileges=yes"):
        assert line in text


def test_unit_runs_the_daemon_real_time_and_locks_the_policy() -> None:
    # SCHED_FIFO set by systemd (what tools/bench_daemon.py measures with), and the daemon
    # cannot change it afterwards
    text = UNIT.read_text()
    for line in ("CPUSchedulingPolicy=fifo", "RestrictRealtime=yes"):
        assert re.search(rf"^{line}$", text, re.M), line
    priority = re.search(r"^CPUSchedulingPriority=(\d+)$", text, re.M)
    assert priority and 1 <= int(priority.group(1)) <= 99
