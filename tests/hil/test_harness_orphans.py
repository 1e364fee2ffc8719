"""A tool killed without its own cleanup leaves no service behind: the harness asks the kernel
to SIGTERM its HIL and daemon when the process that started them dies (PR_SET_PDEATHSIG).

Found when a reliability campaign stopped by SIGTERM left its soak's HIL and daemon running
(a tuning run's HIL then received 12 datagrams it could not decode, most likely from them).
Real processes: a parent that starts ``revnm-hil`` or ``revnm-daemon`` through the harness,
then SIGKILL or SIGTERM (the parent's cleanup never runs). The service's stderr is a pipe to
the dead parent: when the SIGTERM is handled after the pipe closed, every log line fails
(EPIPE). A daemon case failed so in a clean-clone CI run (its stop raised at the "stopped" line
and never ended) until a refused log line was counted instead of raised (:mod:`revnm.logs`).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

PARENT = """
import asyncio, json, sys
from revnm_daemon.config import EXAMPLE_CONFIG
from revnm_hil.harness import DaemonProcess, HilProcess

SERVICES = {
    "hil": lambda: HilProcess("--bind", "127.0.0.1:0", "--control", "127.0.0.1:0",
                              "--controller", "127.0.0.1:9", "--stats-interval", "0"),
    "daemon": lambda: DaemonProcess("--config", str(EXAMPLE_CONFIG), "--listen",
                                    "127.0.0.1:0", "--cab", "127.0.0.1:9"),
}

async def main():
    service = SERVICES[sys.argv[1]]()
    await service.start()
    print(json.dumps({"pid": service.proc.pid}), flush=True)
    await asyncio.sleep(600)

asyncio.run(main())
"""


def running(pid: int) -> bool:
    """True while `pid` exists and is not a zombie (an orphan's reaper may be slow)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.skipif(sys.platform != "linux", reason="PR_SET_PDEATHSIG is Linux's")
@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
@pytest.mark.parametrize("service", ["hil", "daemon"])
def test_a_killed_tool_leaves_no_service_running(service: str, signum: signal.Signals) -> None:
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT, service], stdout=subprocess.PIPE, text=True
    )
    child = None
    try:
        assert parent.stdout is not None
        child = json.loads(parent.stdout.readline())["pid"]
        assert running(child)
        parent.send_signal(signum)  # the parent's cleanup never runs (SIGTERM: default action)
        parent.wait(timeout=30)
        deadline = time.monotonic() + 30.0  # the service's clean stop, on a busy machine
        while running(child) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not running(child), f"the {service} outlived the process that started it"
    finally:
        parent.kill()
        parent.wait(timeout=30)
        if child is not None and running(child):
            os.kill(child, signal.SIGKILL)
